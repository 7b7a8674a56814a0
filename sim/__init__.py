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
    from sim._envs import PrimitiveEnv
    from sim._evaluate import (
        TIMING_KEYS,
        EpisodeResult,
        EpisodeRunner,
        evaluate,
        human_likeness,
        human_samples,
        summarize,
    )
    from sim._vehicle import TrackingController, TrajectoryVehicle
    from sim._wrappers import DiscretePrimitiveActions, FlatBoxActions

_LAZY: dict[str, str] = {
    "SUPPORTED_ENVS": "sim._driver",
    "FollowResult": "sim._driver",
    "TrajectoryDriver": "sim._driver",
    "lane_following_trajectory": "sim._driver",
    "PrimitiveEnv": "sim._envs",
    **dict.fromkeys(("TIMING_KEYS", "EpisodeResult", "EpisodeRunner", "evaluate", "summarize"), "sim._evaluate"),
    "human_likeness": "sim._evaluate",
    "human_samples": "sim._evaluate",
    "TrackingController": "sim._vehicle",
    "TrajectoryVehicle": "sim._vehicle",
    "DiscretePrimitiveActions": "sim._wrappers",
    "FlatBoxActions": "sim._wrappers",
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
    "SCENARIOS",
    "SUPPORTED_ENVS",
    "Scenario",
    "TIMING_KEYS",
    "TrackingController",
    "TrajectoryDriver",
    "TrajectoryVehicle",
    "evaluate",
    "human_likeness",
    "human_samples",
    "lane_following_trajectory",
    "register_envs",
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
