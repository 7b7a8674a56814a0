"""TrajectoryVehicle and TrajectoryDriver: exact following, dynamic tracking, crashes, validation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mplib.errors import ParameterError
from sim import TrackingController, TrajectoryDriver, TrajectoryVehicle, lane_following_trajectory
from sim._vehicle import interpolate_trajectory, validate_trajectory


def lane_change(driver: TrajectoryDriver, *, shift: float = 4.0, change_s: float = 4.0, horizon_s: float = 6.0,
                dv: float = 0.0, dt: float = 0.1) -> np.ndarray:
    """Quintic lateral shift of ``shift`` m over ``change_s`` s from the ego's state (plan t from 0)."""
    x0, y0, _, v0 = driver.ego_state()
    t = np.arange(0.0, horizon_s + 1e-9, dt)
    s = np.clip(t / change_s, 0.0, 1.0)
    p = 10 * s**3 - 15 * s**4 + 6 * s**5
    v = v0 + dv * p
    xs = x0 + np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * dt)])
    ys = y0 + shift * p
    vx, vy = np.gradient(xs, t), np.gradient(ys, t)
    return np.c_[t, xs, ys, np.arctan2(vy, vx), np.hypot(vx, vy)]


def reference(traj: np.ndarray, times: np.ndarray) -> np.ndarray:
    return np.array([interpolate_trajectory(traj, float(t)) for t in times])


@pytest.fixture(scope="module")
def empty_driver() -> TrajectoryDriver:
    return TrajectoryDriver("highway-fast-v0", config={"vehicles_count": 0})


def test_kinematic_follows_plan_exactly_between_coarse_samples(empty_driver: TrajectoryDriver) -> None:
    d = empty_driver
    d.reset(seed=0)
    lane0 = d.ego.lane_index
    shift = 4.0 if lane0[2] == 0 else -4.0  # one lane (4 m) towards the road's interior
    plan = lane_change(d, shift=shift, dt=0.3)  # plan step not a multiple of the 0.2 s frame
    result = d.follow(plan, 5.0)
    absolute = plan.copy()
    absolute[:, 0] += result.executed[0, 0]
    ref = reference(absolute, result.executed[1:, 0])  # row 0 is the state before the first frame
    np.testing.assert_allclose(result.executed[1:, 1:3], ref[:, :2], atol=1e-9)
    np.testing.assert_allclose(result.executed[1:, 3], ref[:, 2], atol=1e-12)
    np.testing.assert_allclose(result.executed[1:, 4], ref[:, 3], atol=1e-12)
    assert result.tracking_error < 1e-9
    assert result.n_frames == 25 and result.executed.shape == (26, 5)
    # bookkeeping: the lane index follows the shifted position
    assert d.ego.lane_index[2] == lane0[2] + (1 if shift > 0 else -1)
    lane = d.road.network.get_lane(d.ego.lane_index)
    assert abs(lane.local_coordinates(d.ego.position)[1]) < 1e-6
    assert math.isclose(d.time, 5.0) and d.unwrapped.steps == 25 and math.isclose(d.unwrapped.time, 5.0)


@pytest.mark.parametrize("env_id", ["highway-fast-v0", "highway-v0"])
@pytest.mark.parametrize("dv", [0.0, -5.0])
def test_dynamic_mode_tracks_lane_change_within_bound(env_id: str, dv: float) -> None:
    d = TrajectoryDriver(env_id, mode="dynamic", config={"vehicles_count": 0})
    d.reset(seed=1)
    plan = lane_change(d, dv=dv)
    result = d.follow(plan, 6.0)
    assert 0.0 < result.tracking_error < 0.5  # [m]; measured 0.04-0.23 m
    assert d.ego.errors[-1] < 0.1  # converges once the manoeuvre ends
    assert result.executed[-1, 2] - result.executed[0, 2] == pytest.approx(4.0, abs=0.1)


def test_dynamic_mode_recovers_from_initial_offset(empty_driver: TrajectoryDriver) -> None:
    d = TrajectoryDriver("highway-fast-v0", mode="dynamic", config={"vehicles_count": 0})
    d.reset(seed=0)
    plan = lane_following_trajectory(d, 8.0, lateral=1.0)  # centre + 1 m: start 1 m off, plus lane offset
    start_offset = float(np.hypot(*(plan[0, 1:3] - d.ego.position)))
    result = d.follow(plan, 8.0)
    assert start_offset > 0.5
    assert d.ego.errors[-1] < 0.1 * start_offset
    assert result.tracking_error <= start_offset + 0.2


def test_crash_detected_when_plan_drives_into_vehicle_ahead() -> None:
    d = TrajectoryDriver("highway-fast-v0")
    d.reset(seed=0)
    front, _ = d.road.neighbour_vehicles(d.ego)
    assert front is not None
    gap = float(np.linalg.norm(front.position - d.ego.position))
    plan = lane_following_trajectory(d, 10.0, speed=float(d.ego.speed) + 15.0)
    result = d.follow(plan, 10.0)
    assert result.crashed and d.ego.crashed and result.terminated
    assert result.n_frames < 50  # stopped at the crash
    assert float(np.linalg.norm(front.position - d.ego.position)) < gap
    # after a crash the ego stops following the plan (brakes like highway-env vehicles)
    before = d.ego.speed
    d.follow(plan, 1.0, stop_on_crash=False)
    assert d.ego.speed < before


def test_offroad_flag() -> None:
    d = TrajectoryDriver("highway-fast-v0", config={"vehicles_count": 0})
    d.reset(seed=0)
    plan = lane_change(d, shift=-20.0, change_s=3.0, horizon_s=3.0)  # to the right, off the road
    result = d.follow(plan, 3.0, stop_on_offroad=True)
    assert result.offroad and not d.ego.on_road and result.n_frames < 15


def test_beyond_end_extrapolates_or_holds() -> None:
    plan = np.array([[0.0, 0.0, 0.0, 0.5, 10.0], [1.0, 10.0, 1.0, 0.5, 10.0]])
    x, y, th, v = interpolate_trajectory(plan, 3.0, "extrapolate")
    assert (x, y) == pytest.approx((10.0 + 20.0 * math.cos(0.5), 1.0 + 20.0 * math.sin(0.5)))
    assert (th, v) == (0.5, 10.0)
    assert interpolate_trajectory(plan, 3.0, "hold") == (10.0, 1.0, 0.5, 0.0)
    assert interpolate_trajectory(plan, -1.0) == (0.0, 0.0, 0.5, 10.0)
    assert interpolate_trajectory(plan, 0.5) == pytest.approx((5.0, 0.5, 0.5, 10.0))


def test_driver_follow_hold_mode_stops_after_plan() -> None:
    d = TrajectoryDriver("highway-fast-v0", config={"vehicles_count": 0}, beyond_end="hold")
    d.reset(seed=0)
    plan = lane_following_trajectory(d, 1.0)
    d.follow(plan, 2.0)
    assert d.ego.speed == 0.0
    np.testing.assert_allclose(d.ego.position, plan[-1, 1:3], atol=1e-9)


@pytest.mark.parametrize("bad", [np.zeros((3, 4)), np.zeros((0, 5)), [[0, 0, 0, 0, np.nan]],
                                 [[0, 0, 0, 0, 1], [0, 1, 0, 0, 1]], "abc"])
def test_invalid_trajectories_rejected(bad: object) -> None:
    with pytest.raises(ParameterError):
        validate_trajectory(bad)  # type: ignore[arg-type]


def test_driver_parameter_errors(empty_driver: TrajectoryDriver) -> None:
    with pytest.raises(ParameterError):
        TrajectoryDriver("highway-fast-v0", mode="teleport")  # type: ignore[arg-type]
    with pytest.raises(ParameterError, match="Unknown highway-env id"):
        TrajectoryDriver("no-such-env-v0")
    with pytest.raises(ParameterError):
        TrackingController(k_heading=-1.0)
    empty_driver.reset(seed=0)
    plan = lane_following_trajectory(empty_driver, 1.0)
    for duration in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(ParameterError):
            empty_driver.follow(plan, duration)
    with pytest.raises(ParameterError, match="rgb_array"):
        empty_driver.follow(plan, 1.0, record_frames=True)


def test_vehicle_history_and_lane_bookkeeping() -> None:
    d = TrajectoryDriver("highway-fast-v0", config={"vehicles_count": 0, "show_trajectories": True})
    d.reset(seed=0)
    d.follow(lane_following_trajectory(d, 1.0), 1.0)
    assert isinstance(d.ego, TrajectoryVehicle) and len(d.ego.history) == 5
    assert d.ego.lane is d.road.network.get_lane(d.ego.lane_index)


@pytest.mark.parametrize("env_id", ["highway-v0", "highway-fast-v0", "merge-v0", "roundabout-v0",
                                    "intersection-v0"])
@pytest.mark.parametrize("mode", ["kinematic", "dynamic"])
def test_driver_runs_on_every_env(env_id: str, mode: str) -> None:
    d = TrajectoryDriver(env_id, mode=mode)  # type: ignore[arg-type]
    d.reset(seed=2)
    assert d.road.vehicles[d.road.vehicles.index(d.ego)] is d.ego and d.unwrapped.vehicle is d.ego
    assert all(v is not d.ego for v in d.others()) and len(d.others()) == len(d.road.vehicles) - 1
    state = d.ego_state()
    plan = lane_following_trajectory(d, 1.0)
    np.testing.assert_allclose(plan[0, 1:3], state[:2])
    result = d.follow(plan, 1.0)
    assert result.n_frames == d.simulation_frequency
    assert math.isclose(d.time, 1.0) and math.isclose(d.unwrapped.time, 1.0)
    assert not result.crashed and not result.offroad
    assert 0.0 < result.reward <= 1.0 + 1e-9  # one decision's worth of highway-env reward at 1 Hz
    assert result.tracking_error < (1e-9 if mode == "kinematic" else 0.3)
    assert d.config["simulation_frequency"] == d.simulation_frequency == round(1 / d.dt_sim)
    assert d.observe().shape == d.env.observation_space.shape
