"""highway-env integration for mplib."""

from sim._driver import SUPPORTED_ENVS, FollowResult, TrajectoryDriver, lane_following_trajectory
from sim._envs import ENV_IDS, PrimitiveEnv, register_envs
from sim._vehicle import TrackingController, TrajectoryVehicle
from sim._wrappers import DiscretePrimitiveActions, FlatBoxActions

__all__ = [
    "ENV_IDS",
    "SUPPORTED_ENVS",
    "DiscretePrimitiveActions",
    "FlatBoxActions",
    "FollowResult",
    "PrimitiveEnv",
    "TrackingController",
    "TrajectoryDriver",
    "TrajectoryVehicle",
    "lane_following_trajectory",
    "register_envs",
]

register_envs()
