"""highway-env integration for mplib: the driver, the ego vehicle, the envs, recording, video and evaluation.

The top of the layer stack (``mplib`` < ``planner`` < ``sim``). Names are imported lazily, so ``import sim``
costs nothing until one is used; the ``mplib/Primitive*-v0`` gymnasium ids are registered as soon as gymnasium
is imported (:mod:`sim._registration`).
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from sim._registration import ENV_IDS, register_envs, register_when_gymnasium_loads
from sim._scenarios import ENVS, POLICIES, SCENARIOS, Scenario

if TYPE_CHECKING:
    from sim._driver import SUPPORTED_ENVS, FollowResult, TrajectoryDriver, lane_following_trajectory
    from sim._envs import PrimitiveEnv, ResetNeeded
    from sim._evaluate import (
        TIMING_KEYS,
        EpisodeResult,
        EpisodeRunner,
        evaluate,
        human_likeness,
        human_samples,
        summarize,
    )
    from sim._reward import RewardConfig
    from sim._sb3 import SemiMDPCallback, SemiMDPReplayBuffer, SemiMDPRolloutBuffer, semi_mdp_kwargs
    from sim._sweep import SweepResult, SweepSpec, load_spec, local_cluster, parse_spec, read_table, run_sweep
    from sim._vehicle import TrackingController, TrajectoryVehicle
    from sim._video import annotate_frame, save_video
    from sim._wrappers import DiscretePrimitiveActions, FlatBoxActions, TimeFeatureObservation

_LAZY: dict[str, str] = {
    "SUPPORTED_ENVS": "sim._driver",
    "FollowResult": "sim._driver",
    "TrajectoryDriver": "sim._driver",
    "lane_following_trajectory": "sim._driver",
    "PrimitiveEnv": "sim._envs",
    "ResetNeeded": "sim._envs",
    "RewardConfig": "sim._reward",
    **dict.fromkeys(("SemiMDPCallback", "SemiMDPReplayBuffer", "SemiMDPRolloutBuffer", "semi_mdp_kwargs"),
                    "sim._sb3"),  # needs the rl extra (stable-baselines3)
    **dict.fromkeys(("TIMING_KEYS", "EpisodeResult", "EpisodeRunner", "evaluate", "summarize"), "sim._evaluate"),
    "human_likeness": "sim._evaluate",
    "human_samples": "sim._evaluate",
    **dict.fromkeys(("SweepResult", "SweepSpec", "load_spec", "local_cluster", "parse_spec", "read_table",
                     "run_sweep"), "sim._sweep"),
    **dict.fromkeys(("annotate_frame", "save_video"), "sim._video"),
    "TrackingController": "sim._vehicle",
    "TrajectoryVehicle": "sim._vehicle",
    "DiscretePrimitiveActions": "sim._wrappers",
    "FlatBoxActions": "sim._wrappers",
    "TimeFeatureObservation": "sim._wrappers",
}

__all__ = [
    "DiscretePrimitiveActions",
    "ENVS",
    "ENV_IDS",
    "EpisodeResult",
    "EpisodeRunner",
    "FlatBoxActions",
    "FollowResult",
    "POLICIES",
    "PrimitiveEnv",
    "ResetNeeded",
    "RewardConfig",
    "SCENARIOS",
    "SUPPORTED_ENVS",
    "Scenario",
    "SemiMDPCallback",
    "SemiMDPReplayBuffer",
    "SemiMDPRolloutBuffer",
    "SweepResult",
    "SweepSpec",
    "TIMING_KEYS",
    "TimeFeatureObservation",
    "TrackingController",
    "TrajectoryDriver",
    "TrajectoryVehicle",
    "annotate_frame",
    "evaluate",
    "human_likeness",
    "human_samples",
    "lane_following_trajectory",
    "load_spec",
    "local_cluster",
    "parse_spec",
    "read_table",
    "register_envs",
    "run_sweep",
    "save_video",
    "semi_mdp_kwargs",
    "summarize",
]


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'sim' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return __all__


register_when_gymnasium_loads()
