"""Graph search over retargeted motion primitives, baselines and closed-loop evaluation."""

from planner._baselines import IdlePlanner, IDMPlanner, Planner
from planner._collision import box_corners, boxes_overlap
from planner._config import PlannerConfig
from planner._evaluate import ENVS, POLICIES, evaluate, human_likeness
from planner._prediction import Prediction, predict_constant_speed
from planner._search import PlanInfo, PrimitivePlanner, lane_following_plan
from planner._world import OtherVehicle, WorldState

__all__ = [
    "ENVS",
    "POLICIES",
    "IDMPlanner",
    "IdlePlanner",
    "OtherVehicle",
    "PlanInfo",
    "Planner",
    "PlannerConfig",
    "Prediction",
    "PrimitivePlanner",
    "WorldState",
    "box_corners",
    "boxes_overlap",
    "evaluate",
    "human_likeness",
    "lane_following_plan",
    "predict_constant_speed",
]
