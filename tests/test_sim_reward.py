"""The PrimitiveEnv reward: pays for driving inside the speed band, never for standing still."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from mplib.errors import ParameterError
from sim import PrimitiveEnv
from sim._reward import REWARD_DEFAULTS, RewardConfig, speed_score, step_reward


def test_speed_score_knots() -> None:
    v = np.array([-5.0, 0.0, 10.0, 20.0, 25.0, 30.0, 35.0, 40.0, 50.0])
    np.testing.assert_allclose(speed_score(v, 20.0, 30.0), [0, 0, 0.25, 0.5, 0.75, 1.0, 0.5, 0.0, 0.0])
    np.testing.assert_allclose(speed_score(np.array([0.0, 10.0, 20.0]), 0.0, 20.0), [0.0, 0.5, 1.0])


@pytest.fixture(scope="module")
def road() -> Any:
    env = PrimitiveEnv("highway-fast-v0", config={"vehicles_count": 0})
    env.reset(seed=0)
    return env.driver.road, np.asarray(env.driver.ego.position), float(env.driver.ego.heading)


def straight(road_fixture: Any, speed: float, seconds: float = 2.0, dt: float = 0.2, lateral: float = 0.0
             ) -> np.ndarray:
    _, start, heading = road_fixture
    t = np.arange(0.0, seconds + 1e-9, dt)
    x = start[0] + speed * t
    y = np.full_like(t, start[1] + lateral)
    return np.column_stack([t, x, y, np.full_like(t, heading), np.full_like(t, speed)])


def test_stopped_ego_earns_nothing_and_driving_in_the_band_earns_its_rate(road: Any) -> None:
    cfg = RewardConfig(speed_range=(20.0, 30.0))
    stopped, _ = step_reward(cfg, road[0], straight(road, 0.0), crashed=False, offroad=False, arrived=False,
                             previous_acceleration=None)
    at_20, _ = step_reward(cfg, road[0], straight(road, 20.0), crashed=False, offroad=False, arrived=False,
                           previous_acceleration=None)
    at_30, _ = step_reward(cfg, road[0], straight(road, 30.0), crashed=False, offroad=False, arrived=False,
                           previous_acceleration=None)
    assert stopped.total <= 0.0
    assert at_20.total == pytest.approx(0.5 * 2.0, abs=1e-6)  # 0.5 per second at v_lo, for 2 s
    assert at_30.total == pytest.approx(1.0 * 2.0, abs=1e-6)
    assert at_20.lane == pytest.approx(0.0, abs=1e-9) and at_20.comfort == 0.0


def test_penalties_for_crash_offroad_lane_offset_and_jerk(road: Any) -> None:
    cfg = RewardConfig(speed_range=(20.0, 30.0))
    crash, _ = step_reward(cfg, road[0], straight(road, 25.0), crashed=True, offroad=False, arrived=False,
                           previous_acceleration=None)
    assert crash.crash == REWARD_DEFAULTS["crash_penalty"] and crash.total < 0
    off, _ = step_reward(cfg, road[0], straight(road, 25.0), crashed=False, offroad=True, arrived=False,
                         previous_acceleration=None)
    assert off.offroad == REWARD_DEFAULTS["offroad_penalty"]
    offset, _ = step_reward(cfg, road[0], straight(road, 25.0, lateral=1.0), crashed=False, offroad=False,
                            arrived=False, previous_acceleration=None)
    # (1 m / 2 m)² of the weight, for 2 s
    assert offset.lane == pytest.approx(-REWARD_DEFAULTS["lane_centering_reward"] * 0.25 * 2.0, rel=1e-6)
    executed = straight(road, 25.0)
    executed[:, 4] = 25.0 + np.where(np.arange(len(executed)) % 2, 1.0, -1.0)  # ±5 m/s² flips every frame
    jerky, _ = step_reward(cfg, road[0], executed, crashed=False, offroad=False, arrived=False,
                           previous_acceleration=None)
    assert jerky.comfort < -0.5 * REWARD_DEFAULTS["comfort_reward"] * 2.0


def test_reward_config_rejects_bad_values() -> None:
    good = RewardConfig.from_config({}, (20.0, 30.0))
    assert good.speed_range == (20.0, 30.0) and good.reward_type == "mplib"
    for bad in ({"speed_reward": -1.0}, {"speed_reward": True}, {"comfort_reward": "0.1"},
                {"crash_penalty": 5.0}, {"offroad_penalty": float("nan")}, {"reward_speed_range": [10]},
                {"reward_speed_range": ["20", "30"]}, {"reward_speed_range": [-1, 3]}, {"reward_type": None}):
        with pytest.raises(ParameterError):
            RewardConfig.from_config(bad, (20.0, 30.0))


def rollout(env: PrimitiveEnv, seed: int, target_speed: float | None) -> tuple[float, float]:
    """Return and final speed of a lane-keeping policy that holds ``target_speed`` (None: brake and stop)."""
    env.reset(seed=seed)
    total = 0.0
    info: dict[str, Any] = {}
    while True:
        v = env.driver.ego.speed
        dv = -15.0 if target_speed is None else target_speed - v
        goal = env.lane_goal(0, dv, 1.0)
        action = {"primitive": env.fitting_primitive(goal, 1.0), "goal": goal, "duration": np.array([1.0])}
        _, reward, terminated, truncated, info = env.step(action)
        total += reward
        if terminated or truncated:
            return total, float(info["speed"])


def test_a_stopped_ego_earns_less_than_one_driving_at_traffic_speed() -> None:
    """Traffic on highway-fast-v0 drives at about 20 m/s; highway-env's own reward paid more for stopping."""
    env = PrimitiveEnv("highway-fast-v0", config={"duration": 10})
    for seed in range(3):
        stop_return, stop_speed = rollout(env, seed, None)
        drive_return, _ = rollout(env, seed, 21.0)
        assert stop_speed < 1.0
        assert stop_return < drive_return, (seed, stop_return, drive_return)
        assert stop_return < 0.3 * drive_return


def test_highway_env_reward_is_still_available() -> None:
    env = PrimitiveEnv("highway-fast-v0", config={"reward_type": "highway-env", "vehicles_count": 0, "duration": 2})
    env.reset(seed=0)
    goal = env.lane_goal(0, 0.0, 1.0)
    _, reward, *_, info = env.step({"primitive": env.fitting_primitive(goal, 1.0), "goal": goal,
                                    "duration": np.array([1.0])})
    assert set(info["reward_terms"]) == {"highway-env"} and info["reward_terms"]["highway-env"] == reward
    assert 0.0 < reward <= 1.0 + 1e-9  # highway-env's own reward is normalised to [0, 1] per decision
