"""PrimitiveEnv: registration, env checker, determinism, vector envs, action validation, wrappers."""

from __future__ import annotations

import warnings
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import sim
from mplib import MotionPrimitiveLibrary, bundled_library, toy_library
from mplib.errors import ParameterError
from sim import DiscretePrimitiveActions, FlatBoxActions, PrimitiveEnv


@pytest.fixture(scope="module")
def library() -> MotionPrimitiveLibrary:
    return toy_library()


def straight_action(lib: MotionPrimitiveLibrary, duration: float = 1.0) -> dict[str, Any]:
    """The primitive whose goal range contains [0, 0] and whose duration range contains ``duration``."""
    for m, p in enumerate(lib.primitives):
        if np.all(p.goal_min <= 0) and np.all(p.goal_max >= 0) and p.duration_min <= duration <= p.duration_max:
            return {"primitive": m, "goal": np.zeros(2, np.float32), "duration": np.array([duration], np.float32)}
    raise AssertionError("toy library has no straight primitive")


@pytest.mark.parametrize("gym_id", sorted(sim.ENV_IDS))
def test_check_env_on_every_registered_id(gym_id: str, library: MotionPrimitiveLibrary) -> None:
    env = gym.make(gym_id, library=library, config={"duration": 4})
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # Box-space style advice (goal ranges are physical, not [-1, 1])
        check_env(env.unwrapped, skip_render_check=True)
    assert env.unwrapped.driver.env_id == sim.ENV_IDS[gym_id]
    env.close()


def test_module_colon_id_form_finds_the_registration(library: MotionPrimitiveLibrary) -> None:
    for name in ("sim:PrimitiveHighwayFast-v0", "sim:mplib/PrimitiveHighwayFast-v0"):
        env = gym.make(name, library=library)
        assert isinstance(env.unwrapped, PrimitiveEnv)
        env.close()


def test_action_space_bounds_come_from_the_library(library: MotionPrimitiveLibrary) -> None:
    env = PrimitiveEnv("highway-fast-v0", library)
    low, high = library.goal_bounds()
    d_low, d_high = library.duration_bounds()
    space = env.action_space
    assert space["primitive"].n == len(library)
    np.testing.assert_allclose(space["goal"].low, low, rtol=1e-6)
    np.testing.assert_allclose(space["goal"].high, high, rtol=1e-6)
    assert space["duration"].low[0] == pytest.approx(d_low, rel=1e-6)
    assert space["duration"].high[0] == pytest.approx(d_high, rel=1e-6)


def rollout(env: gym.Env[Any, Any], seed: int, actions: list[dict[str, Any]]) -> list[Any]:
    obs, _ = env.reset(seed=seed)
    out = [obs]
    for a in actions:
        obs, reward, terminated, truncated, info = env.step(a)
        out += [obs, reward, terminated, truncated, np.asarray(info["executed"])]
        if terminated or truncated:
            break
    return out


def test_same_seed_and_actions_give_identical_rollouts(library: MotionPrimitiveLibrary) -> None:
    env = PrimitiveEnv("highway-fast-v0", library)
    env.action_space.seed(3)
    actions = [env.action_space.sample() for _ in range(4)]
    first = rollout(env, 11, actions)
    second = rollout(PrimitiveEnv("highway-fast-v0", library), 11, actions)
    assert len(first) == len(second)
    for a, b in zip(first, second, strict=True):
        np.testing.assert_array_equal(a, b)
    other = rollout(env, 12, actions)
    assert not np.array_equal(first[0], other[0])


def test_step_drives_the_primitive_for_its_duration(library: MotionPrimitiveLibrary) -> None:
    env = PrimitiveEnv("highway-fast-v0", library, config={"vehicles_count": 0})
    env.reset(seed=0)
    action = straight_action(library, 2.0)
    v0 = env.driver.ego.speed
    obs, reward, terminated, truncated, info = env.step(action)
    assert info["time"] == pytest.approx(2.0) and info["executed"].shape == (11, 5)
    assert not terminated and not truncated and not info["clipped"]
    assert info["speed"] == pytest.approx(info["plan"][-1, 4], abs=1e-6)
    # executed = plan in kinematic mode (plan sampled at 0.1 s, frames at 0.2 s)
    np.testing.assert_allclose(info["executed"][1:, 1:3], info["plan"][2::2, 1:3], atol=1e-9)
    assert abs(info["speed"] - v0) < 2.0 and 0.0 < reward <= 2.0 + 1e-9
    assert obs.shape == env.observation_space.shape


def test_truncated_at_time_limit(library: MotionPrimitiveLibrary) -> None:
    env = PrimitiveEnv("highway-fast-v0", library, config={"vehicles_count": 0, "duration": 3})
    env.reset(seed=0)
    action = straight_action(library, 2.0)
    *_, terminated, truncated, info = env.step(action)
    assert not truncated
    *_, terminated, truncated, info = env.step(action)
    assert truncated and not terminated and info["time"] == pytest.approx(3.0)  # second step cut to 1 s


def test_crash_terminates(library: MotionPrimitiveLibrary) -> None:
    env = PrimitiveEnv("highway-fast-v0", library)
    env.reset(seed=0)
    m = int(np.argmax([p.goal_max[1] for p in library.primitives]))  # strongest speed-up into traffic
    p = library.primitives[m]
    action = {"primitive": m, "goal": np.array([0.0, p.goal_max[1]]), "duration": np.array([p.duration_max])}
    for _ in range(10):
        *_, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            break
    assert terminated and (info["crashed"] or info["offroad"])


def test_invalid_actions_are_rejected(library: MotionPrimitiveLibrary) -> None:
    env = PrimitiveEnv("highway-fast-v0", library)
    env.reset(seed=0)
    good = straight_action(library)
    bad_actions = [
        {**good, "primitive": len(library)},
        {**good, "primitive": -1},
        {**good, "primitive": 1.5},
        {**good, "goal": np.array([np.nan, 0.0])},
        {**good, "goal": np.array([0.0, np.inf])},
        {**good, "goal": np.zeros(3)},
        {**good, "duration": np.array([0.0])},
        {**good, "duration": np.array([-1.0])},
        {**good, "duration": np.array([np.nan])},
        {**good, "duration": np.array([np.inf])},
        {"primitive": 0, "goal": np.zeros(2)},
        [0, 0.0, 0.0, 1.0],
    ]
    for action in bad_actions:
        with pytest.raises(ParameterError):
            env.step(action)  # type: ignore[arg-type]
    assert env.driver.time == 0.0  # nothing was simulated


def test_out_of_range_parameters_are_clipped_to_the_primitive(library: MotionPrimitiveLibrary) -> None:
    env = PrimitiveEnv("highway-fast-v0", library, config={"vehicles_count": 0})
    env.reset(seed=0)
    m = 0
    p = library.primitives[m]
    action = {"primitive": m, "goal": np.array([p.goal_max[0] + 1.0, p.goal_min[1] - 5.0]),
              "duration": np.array([p.duration_max + 50.0])}
    *_, info = env.step(action)
    assert info["clipped"]
    np.testing.assert_allclose(info["goal"], [p.goal_max[0], p.goal_min[1]])
    assert info["duration"] == pytest.approx(p.duration_max)
    np.testing.assert_allclose(info["requested"]["goal"], action["goal"])
    assert info["requested"]["duration"] == pytest.approx(p.duration_max + 50.0)
    # sampled actions are always accepted
    env.reset(seed=1)
    env.action_space.seed(0)
    for _ in range(3):
        *_, terminated, truncated, info = env.step(env.action_space.sample())
        if terminated or truncated:
            break


def test_discrete_wrapper_grid(library: MotionPrimitiveLibrary) -> None:
    env = DiscretePrimitiveActions(PrimitiveEnv("highway-fast-v0", library), n_goal=3, n_duration=2)
    assert env.action_space.n == len(library) * 18
    for a in env.actions:
        p = library.primitives[a["primitive"]]
        assert np.all(a["goal"] >= np.float32(p.goal_min) - 1e-6) and np.all(a["goal"] <= p.goal_max + 1e-6)
    env.reset(seed=0)
    *_, info = env.step(np.int64(4))
    assert info["primitive"] == 0
    with pytest.raises(ParameterError):
        env.step(env.action_space.n)
    with pytest.raises(ParameterError):
        DiscretePrimitiveActions(PrimitiveEnv("highway-fast-v0", library), n_goal=0)


def test_flat_box_wrapper_never_clips(library: MotionPrimitiveLibrary) -> None:
    env = FlatBoxActions(PrimitiveEnv("highway-fast-v0", library))
    assert env.action_space.shape == (4,)
    env.reset(seed=0)
    for a in ([-1, -1, -1, -1], [1, 1, 1, 1], [0.1, 0.3, -0.2, 0.0]):
        mapped = env.action(np.array(a, np.float32))
        _, goal, duration, clipped = env.unwrapped.validate_action(mapped)
        assert not clipped
    assert env.action(np.array([1, 0, 0, 0]))["primitive"] == len(library) - 1
    assert env.action(np.array([-1, 0, 0, 0]))["primitive"] == 0


def _make_env(lib: MotionPrimitiveLibrary) -> Any:
    return lambda: gym.make("sim:PrimitiveHighwayFast-v0", library=lib, config={"duration": 6})


def test_async_vector_env_rollout(library: MotionPrimitiveLibrary) -> None:
    envs = gym.vector.AsyncVectorEnv([_make_env(library), _make_env(library)])
    try:
        obs, _ = envs.reset(seed=[5, 6])
        first_obs = obs.copy()
        assert obs.shape == (2, *envs.single_observation_space.shape)
        assert not np.array_equal(obs[0], obs[1])
        envs.action_space.seed(0)
        for _ in range(3):
            obs, reward, terminated, truncated, info = envs.step(envs.action_space.sample())
            assert obs.shape[0] == 2 and reward.shape == (2,) and np.all(np.isfinite(reward))
            assert "speed" in info and info["executed"].shape == (2,)
            for i in np.flatnonzero(info["_executed"]):  # not set on an autoreset step
                assert np.asarray(info["executed"][i]).shape[1] == 5
    finally:
        envs.close()
    # the sub-envs are seeded like single envs
    single = PrimitiveEnv("highway-fast-v0", library, config={"duration": 6})
    np.testing.assert_array_equal(single.reset(seed=6)[0], first_obs[1])


def test_render_returns_scene_with_plan(library: MotionPrimitiveLibrary) -> None:
    env = PrimitiveEnv("highway-fast-v0", library, render_mode="rgb_array")
    env.reset(seed=0)
    plain = env.render()
    env.step(straight_action(library, 1.0))
    frame = env.render()
    assert plain is not None and frame is not None and frame.dtype == np.uint8 and frame.ndim == 3
    assert frame.std() > 5.0
    assert PrimitiveEnv("highway-fast-v0", library).render() is None


def test_library_argument_forms(library: MotionPrimitiveLibrary, tmp_path: Any) -> None:
    path = tmp_path / "lib.json"
    library.save(path)
    env = PrimitiveEnv("highway-fast-v0", str(path))
    assert len(env.library) == len(library)
    assert PrimitiveEnv("highway-fast-v0", None).library is bundled_library()  # the one default library
    with pytest.raises(ParameterError):
        PrimitiveEnv("highway-fast-v0", 42)


@pytest.mark.parametrize("observation", [
    {"type": "OccupancyGrid", "features": ["presence", "vx", "vy"], "grid_size": [[-20, 20], [-20, 20]],
     "grid_step": [5, 5]},
    {"type": "TimeToCollision", "horizon": 5},
])
def test_observation_type_is_configurable(observation: dict[str, Any], library: MotionPrimitiveLibrary) -> None:
    env = PrimitiveEnv("highway-fast-v0", library, config={"observation": observation, "duration": 3})
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        check_env(env, skip_render_check=True)
    obs, _ = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    obs, *_ = env.step(straight_action(library))
    assert env.observation_space.contains(obs)
