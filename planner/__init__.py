"""Graph search over retargeted motion primitives, and baseline planners.

The middle layer: it imports ``mplib`` (the library) and never ``sim``. A planner plans from a
:class:`WorldState` (a snapshot of the ego and the road users on a highway-env road network) and knows nothing
of the driver that executes its plans; closed-loop evaluation lives in :mod:`sim`.
"""

from planner._baselines import IdlePlanner, IDMPlanner, Planner
from planner._collision import box_corners, boxes_overlap
from planner._config import PlannerConfig
from planner._prediction import Prediction, predict_constant_speed, predict_idm
from planner._safety import rss_safe_distance
from planner._search import PlanInfo, PrimitivePlanner, lane_following_plan
from planner._shield import SafetyShield, ShieldDecision
from planner._world import OtherVehicle, WorldState

__all__ = [
    "IDMPlanner",
    "IdlePlanner",
    "OtherVehicle",
    "PlanInfo",
    "Planner",
    "PlannerConfig",
    "Prediction",
    "PrimitivePlanner",
    "SafetyShield",
    "ShieldDecision",
    "WorldState",
    "box_corners",
    "boxes_overlap",
    "lane_following_plan",
    "predict_constant_speed",
    "predict_idm",
    "rss_safe_distance",
]
