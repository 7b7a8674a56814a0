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
from sim import DiscretePrimitiveActions, FlatBoxActions, PrimitiveEnv, ResetNeeded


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


def test_full_action_range_is_the_library_union(library: MotionPrimitiveLibrary) -> None:
    env = PrimitiveEnv("highway-fast-v0", library, config={"action_range": "library", "heading_frame": "ego"})
    low, high = library.goal_bounds()
    d_low, d_high = library.duration_bounds()
    space = env.action_space
    assert space["primitive"].n == len(library)
    np.testing.assert_allclose(space["goal"].low, low, rtol=1e-6)
    np.testing.assert_allclose(space["goal"].high, high, rtol=1e-6)
    assert space["duration"].low[0] == pytest.approx(d_low, rel=1e-6)
    assert space["duration"].high[0] == pytest.approx(d_high, rel=1e-6)


def test_road_action_range_is_lane_scale_on_highways_and_turn_scale_at_junctions() -> None:
    lib = bundled_library()
    highway = PrimitiveEnv("highway-fast-v0", lib)
    v_hi = highway.reward_config.speed_range[1]
    t_max = float(highway.action_space["duration"].high[0])
    theta = 4.0 / (v_hi * t_max)  # lane width / (top speed · longest step): drift ≤ half a lane per step
    assert t_max <= 2.0 + 1e-6
    np.testing.assert_allclose(highway.action_space["goal"].high[0], theta, rtol=1e-5)
    np.testing.assert_allclose(highway.action_space["goal"].low[0], -theta, rtol=1e-5)
    assert np.all(highway.drive_bounds.goal_max[:, 0] <= theta + 1e-9)  # ego-frame clip is lane-scale too
    junction = PrimitiveEnv("intersection-v0", lib)
    g_low, g_high = lib.goal_bounds()
    assert junction.drive_bounds.goal_max[:, 0].max() == pytest.approx(g_high[0])  # up to ~1.7 rad turns
    assert junction.drive_bounds.goal_min[:, 0].min() == pytest.approx(g_low[0])
    ego_frame = PrimitiveEnv("intersection-v0", lib, config={"heading_frame": "ego"})
    assert ego_frame.action_space["goal"].high[0] == pytest.approx(g_high[0], rel=1e-6)
    ego_highway = PrimitiveEnv("highway-fast-v0", lib, config={"heading_frame": "ego"})
    assert ego_highway.action_space["goal"].high[0] == pytest.approx(theta, rel=1e-5)
    for bad in ({"action_range": "all"}, {"heading_frame": "world"}, {"max_action_duration": "2"},
                {"max_action_duration": True}, {"duration": True}, {"duration": "30"}, {"duration": -1},
                {"crash_penalty": 1.0}, {"speed_reward": "1"}, {"reward_speed_range": [30, 20]},
                {"reward_type": "sparse"}):
        with pytest.raises(ParameterError):
            PrimitiveEnv("highway-fast-v0", lib, config=bad)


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
    assert not truncated and info["end"] is None and info["time_left"] == pytest.approx(1.0)
    *_, terminated, truncated, info = env.step(action)
    assert truncated and not terminated and info["time"] == pytest.approx(3.0)  # second step cut to 1 s
    assert info["end"] == "time_limit" and info["duration"] == pytest.approx(1.0)
    assert info["action_duration"] == pytest.approx(2.0) and info["time_left"] == 0.0


def test_step_after_the_end_or_before_reset_raises(library: MotionPrimitiveLibrary) -> None:
    env = PrimitiveEnv("highway-fast-v0", library, config={"vehicles_count": 0, "duration": 1})
    with pytest.raises(ResetNeeded, match="reset"):
        env.step(straight_action(library, 1.0))
    env.reset(seed=0)
    *_, truncated, _ = env.step(straight_action(library, 1.0))
    assert truncated
    with pytest.raises(ResetNeeded, match="ended"):
        env.step(straight_action(library, 1.0))
    assert isinstance(ResetNeeded("x"), gym.error.ResetNeeded)  # gymnasium's own error class as well
    env.reset(seed=0)
    env.step(straight_action(library, 1.0))  # a reset starts a new episode


def brake_to_stop(env: PrimitiveEnv) -> dict[str, Any]:
    """Keep the lane and ask for the largest speed drop, for the longest step."""
    duration = float(env.action_space["duration"].high[0])
    goal = env.lane_goal(0, -15.0, duration)
    return {"primitive": env.fitting_primitive(goal, duration), "goal": goal, "duration": np.array([duration])}


@pytest.mark.parametrize("gym_id", sorted(sim.ENV_IDS))
def test_every_env_has_its_scenario_time_limit_and_truncates_a_stopped_ego(gym_id: str) -> None:
    env_id = sim.ENV_IDS[gym_id]
    limit = sim.SCENARIOS[env_id].time_limit_s
    default = gym.make(gym_id).unwrapped
    assert default.time_limit == pytest.approx(limit) and np.isfinite(default.time_limit)
    default.close()
    short = min(limit, 6.0)  # the same rule at a shorter limit keeps the test fast on the slow scenarios
    env = gym.make(gym_id, config={"duration": short}).unwrapped
    env.reset(seed=0)
    for _ in range(100):
        *_, terminated, truncated, info = env.step(brake_to_stop(env))
        if terminated or truncated:
            break
    assert info["end"] in ("time_limit", "crash"), info["end"]
    if info["end"] == "time_limit":  # a stopped ego can still be hit at a junction
        assert truncated and not terminated and info["time"] == pytest.approx(short)
    env.close()


@pytest.mark.parametrize("env_id", ["highway-fast-v0", "merge-v0"])
def test_braking_to_a_stop_ends_at_the_default_time_limit(env_id: str) -> None:
    env = PrimitiveEnv(env_id)
    env.reset(seed=0)
    speeds = []
    for _ in range(500):
        *_, terminated, truncated, info = env.step(brake_to_stop(env))
        speeds.append(info["speed"])
        if terminated or truncated:
            break
    assert truncated and not terminated and info["end"] == "time_limit"
    assert info["time"] == pytest.approx(sim.SCENARIOS[env_id].time_limit_s)
    assert min(speeds) < 1.0  # it did stop


def on_road(road: Any, xy: np.ndarray, theta: np.ndarray) -> bool:
    network = road.network
    for p, h in zip(xy, theta, strict=True):
        if not network.get_lane(network.get_closest_lane_index(p, h)).on_lane(p):
            return False
    return True


@pytest.mark.parametrize("gym_id", sorted(sim.ENV_IDS))
def test_most_sampled_actions_keep_the_ego_on_the_road_for_one_step(gym_id: str) -> None:
    """In kinematic mode the ego drives its plan exactly, so a plan on the road is a step on the road."""
    env = gym.make(gym_id).unwrapped
    env.action_space.seed(0)
    kept = []
    for seed in (0, 1):
        env.reset(seed=seed)
        for _ in range(30):
            m, goal, duration, _ = env.resolve_action(env.action_space.sample())
            plan = env.plan(m, goal, duration)
            kept.append(on_road(env.driver.road, plan[:, 1:3], plan[:, 3]))
    assert np.mean(kept) >= 0.8, f"{gym_id}: {np.mean(kept):.0%} of sampled actions stay on the road"
    env.close()


def test_sampled_actions_stay_on_the_road_when_driven() -> None:
    env = PrimitiveEnv("highway-fast-v0")
    env.action_space.seed(1)
    offroad = []
    for seed in range(10):
        env.reset(seed=seed)
        offroad.append(env.step(env.action_space.sample())[-1]["offroad"])
    assert np.mean(offroad) <= 0.2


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
    assert info["end"] == ("crash" if info["crashed"] else "offroad")
    assert info["reward_terms"]["crash" if info["crashed"] else "offroad"] < 0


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
        {**good, "primitive": True},
        {**good, "primitive": "0"},
        {**good, "goal": ["0", "0"]},
        {**good, "goal": np.array([True, False])},
        {**good, "goal": "00"},
        {**good, "duration": True},
        {**good, "duration": np.array([True])},
        {**good, "duration": "1.0"},
        {**good, "duration": ["1.0"]},
        {**good, "duration": None},
    ]
    for action in bad_actions:
        with pytest.raises(ParameterError):
            env.step(action)  # type: ignore[arg-type]
    assert env.driver.time == 0.0  # nothing was simulated


def test_out_of_range_parameters_are_clipped_to_the_primitive(library: MotionPrimitiveLibrary) -> None:
    env = PrimitiveEnv("highway-fast-v0", library, config={"vehicles_count": 0, "heading_frame": "ego"})
    env.reset(seed=0)
    m = 0
    b = env.bounds
    action = {"primitive": m, "goal": np.array([b.goal_max[m, 0] + 1.0, b.goal_min[m, 1] - 5.0]),
              "duration": np.array([b.duration_max[m] + 50.0])}
    *_, info = env.step(action)
    assert info["clipped"]
    v0 = 25.0  # the ego's speed at reset; the target speed is also held at 0 or above
    np.testing.assert_allclose(info["goal"], [b.goal_max[m, 0], max(b.goal_min[m, 1], -v0)])
    assert info["action_duration"] == pytest.approx(b.duration_max[m])
    np.testing.assert_allclose(info["requested"]["goal"], action["goal"])
    assert info["requested"]["duration"] == pytest.approx(b.duration_max[m] + 50.0)
    # sampled actions are always accepted
    env.reset(seed=1)
    env.action_space.seed(0)
    for _ in range(3):
        *_, terminated, truncated, info = env.step(env.action_space.sample())
        if terminated or truncated:
            break


def test_discrete_wrapper_grid(library: MotionPrimitiveLibrary) -> None:
    env = DiscretePrimitiveActions(PrimitiveEnv("highway-fast-v0", library), n_goal=3, n_duration=2)
    assert env.action_space.n == 1 + len(library) * 18  # "keep lane" first, then the grid
    assert env.actions[0] == {"lane": 0, "speed_change": 0.0, "duration": 1.0}
    b = env.unwrapped.bounds
    for a in env.actions[1:]:
        m = a["primitive"]
        assert np.all(a["goal"] >= np.float32(b.goal_min[m]) - 1e-6)
        assert np.all(a["goal"] <= np.float32(b.goal_max[m]) + 1e-6)
    assert len(env.labels) == env.action_space.n
    env.reset(seed=0)
    *_, info = env.step(np.int64(5))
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
    for bad in (np.array(["1", "0", "0", "0"]), np.array([True, False, True, False]), np.zeros(3)):
        with pytest.raises(ParameterError):
            env.action(bad)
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
