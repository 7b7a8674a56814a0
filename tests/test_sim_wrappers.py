"""Wrappers of PrimitiveEnv: lane choices, the time feature, and SB3's own env checker when SB3 is installed."""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from mplib.errors import ParameterError
from sim import DiscretePrimitiveActions, FlatBoxActions, PrimitiveEnv, TimeFeatureObservation


def lane_env(**config: Any) -> DiscretePrimitiveActions:
    env = PrimitiveEnv("highway-fast-v0", config={"vehicles_count": 0, **config})
    return DiscretePrimitiveActions(env, lanes=(0, -1, 1), speed_changes=(-2.0, 0.0, 2.0), primitives=())


def lateral(env: Any) -> tuple[int, float]:
    ego = env.unwrapped.driver.ego
    _, lat = ego.lane.local_coordinates(ego.position)
    return int(ego.lane_index[2]), float(lat)


@pytest.mark.parametrize("frame", ["lane", "ego"])
def test_lane_choices_change_lane_and_keep_it(frame: str) -> None:
    env = lane_env(heading_frame=frame)
    assert env.action_space.n == 9 and env.labels[1] == "keep lane, dv +0.0 m/s, 1.0 s"
    keep, left = 1, 4  # (lane 0, dv 0), (lane -1, dv 0)
    env.reset(seed=3)
    start_lane, _ = lateral(env)
    assert start_lane > 0  # there is a lane with a lower index to go to
    for _ in range(2):
        env.step(left)
    for _ in range(8):
        *_, info = env.step(keep)
    lane, lat = lateral(env)
    assert lane == start_lane - 1 and abs(lat) < 0.3
    assert not info["offroad"] and abs(info["speed"] - 25.0) < 0.5


def test_lane_choice_towards_a_missing_lane_keeps_the_lane() -> None:
    env = lane_env()
    env.reset(seed=3)
    right = 7  # (lane +1, dv 0)
    for _ in range(12):
        *_, info = env.step(right)
    lane, lat = lateral(env)
    assert lane == len(env.unwrapped.driver.road.network.graph["0"]["1"]) - 1 and abs(lat) < 0.3
    assert not info["offroad"]


def test_speed_changes_of_the_lane_choices() -> None:
    env = lane_env()
    env.reset(seed=0)
    faster, slower = 2, 0
    *_, info = env.step(faster)  # a 1 s DMP reaches its speed goal to within a few tenths of a m/s
    assert info["speed"] == pytest.approx(27.0, abs=0.3)
    v = info["speed"]
    *_, info = env.step(slower)
    assert info["speed"] == pytest.approx(v - 2.0, abs=0.3)


def test_wrapper_parameters_are_checked() -> None:
    base = PrimitiveEnv("highway-fast-v0")
    for kwargs in ({"n_goal": 0}, {"n_duration": True}, {"lanes": (2,)}, {"primitives": (99,)},
                   {"speed_changes": (np.nan,)}, {"lane_duration": 0}, {"lane_duration": "1"},
                   {"keep_lane": False, "primitives": ()}):
        with pytest.raises(ParameterError):
            DiscretePrimitiveActions(base, **kwargs)
    env = DiscretePrimitiveActions(base, primitives=())
    env.reset(seed=0)
    for bad in (1.5, True, "0", -1, 1):
        with pytest.raises(ParameterError):
            env.step(bad)


def test_time_feature_counts_down_to_zero() -> None:
    env = TimeFeatureObservation(FlatBoxActions(PrimitiveEnv("highway-fast-v0", config={"duration": 2})))
    obs, _ = env.reset(seed=0)
    assert obs.shape == (26,) and obs[-1] == 1.0 and env.observation_space.contains(obs)
    obs, *_ = env.step(np.array([0.0, 0.0, 0.0, -1.0], np.float32))
    assert 0.0 < obs[-1] < 1.0
    done = False
    while not done:
        obs, _, terminated, truncated, _ = env.step(np.array([0.0, 0.0, 0.0, 1.0], np.float32))
        done = terminated or truncated
    assert truncated and obs[-1] == 0.0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        check_env(env, skip_render_check=True)


def test_sb3_check_env_on_the_env_and_its_wrappers() -> None:
    sb3_checker = pytest.importorskip("stable_baselines3.common.env_checker")

    def base() -> PrimitiveEnv:
        return PrimitiveEnv("highway-fast-v0", config={"duration": 3})

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # Dict action space and (5, 5) observation advice
        for env in (base(), DiscretePrimitiveActions(base()), DiscretePrimitiveActions(base(), primitives=()),
                    FlatBoxActions(base()), TimeFeatureObservation(FlatBoxActions(base()))):
            sb3_checker.check_env(env, warn=True)
