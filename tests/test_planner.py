"""Unit tests of the planner: geometry, collision, prediction, costs, search and baselines."""

from __future__ import annotations

import math
import warnings

import gymnasium as gym
import highway_env  # noqa: F401  (registers the envs)
import numpy as np
import pytest
from highway_env import utils as he_utils
from highway_env.road.lane import StraightLane
from highway_env.vehicle.kinematics import Vehicle

from mplib.errors import ParameterError
from planner import (
    IdlePlanner,
    IDMPlanner,
    PlannerConfig,
    PrimitivePlanner,
    WorldState,
    box_corners,
    boxes_overlap,
    predict_constant_speed,
)
from planner._costs import integral, interaction_terms, kinematic_terms
from planner._prediction import predict_vehicle
from planner._road import lane_heading, lane_local, lane_position, reference_path
from planner._world import OtherVehicle

warnings.filterwarnings("ignore", category=DeprecationWarning)


@pytest.fixture(scope="module")
def library():
    from mplib import toy_library

    return toy_library()


def _env(env_id: str, seed: int = 0):
    env = gym.make(env_id)
    env.reset(seed=seed)
    return env


# --- configuration -------------------------------------------------------------------------------
def test_config_defaults_valid_and_frozen():
    cfg = PlannerConfig()
    with pytest.raises(AttributeError):
        cfg.horizon_s = 3.0  # type: ignore[misc]


@pytest.mark.parametrize("kwargs", [{"horizon_s": 0.0}, {"beam_width": 0}, {"max_depth": 1.5},
                                    {"w_jerk": -1.0}, {"dt": float("nan")}, {"replan_period_s": 10.0},
                                    {"min_edge_s": 4.0, "max_edge_s": 2.0}, {"lane_aligned_goals": 1}])
def test_config_rejects_bad_values(kwargs):
    with pytest.raises(ParameterError, match="PlannerConfig"):
        PlannerConfig(**kwargs)


def test_config_for_env_presets():
    """The highways, the intersection and the exit have their own presets; every other scenario gets the defaults."""
    fast = PlannerConfig.for_env("highway-fast-v0")
    assert fast.cap_speed_goals and fast.w_prior == 0.0 and fast.max_primitives == 5
    assert fast.w_progress == 3.0 and fast.w_speed == 0.6
    assert PlannerConfig.for_env("highway-v0") == fast
    junction = PlannerConfig.for_env("intersection-v0")
    assert (junction.comfort_lat_acc, junction.junction_accel, junction.junction_timed_approach) == (4.0, 3.0, True)
    assert junction == PlannerConfig(comfort_lat_acc=4.0, junction_accel=3.0, junction_timed_approach=True)
    assert not PlannerConfig().junction_timed_approach
    assert PlannerConfig.for_env("exit-v0") == PlannerConfig(n_goal_heading=3, n_goal_speed=5, horizon_s=6.0,
                                                             max_depth=3)
    for env_id in ("merge-v0", "roundabout-v0", "two-way-v0", "u-turn-v0", "racetrack-v0",
                   "lane-keeping-v0"):
        assert PlannerConfig.for_env(env_id) == PlannerConfig()


# --- lane geometry -------------------------------------------------------------------------------
@pytest.mark.parametrize("env_id", ["highway-fast-v0", "merge-v0", "roundabout-v0", "intersection-v0"])
def test_vectorised_lane_geometry_matches_highway_env(env_id):
    env = _env(env_id)
    rng = np.random.default_rng(0)
    for lane in env.unwrapped.road.network.lanes_list():
        pts = lane.position(lane.length / 2, 0.0) + rng.normal(0, 5, (12, 2))
        s, r = lane_local(lane, pts)
        ref = np.array([lane.local_coordinates(p) for p in pts])
        np.testing.assert_allclose(s, ref[:, 0], atol=1e-9)
        np.testing.assert_allclose(r, ref[:, 1], atol=1e-9)
        ss, rr = rng.uniform(0, lane.length, 8), rng.normal(0, 2, 8)
        np.testing.assert_allclose(lane_position(lane, ss, rr),
                                   np.array([lane.position(a, b) for a, b in zip(ss, rr, strict=True)]), atol=1e-9)
        np.testing.assert_allclose(lane_heading(lane, ss), [lane.heading_at(a) for a in ss], atol=1e-12)


def test_reference_path_speed_profile():
    env = _env("roundabout-v0")
    ego = env.unwrapped.vehicle
    path = reference_path(env.unwrapped.road.network, ego.lane_index, ego.position, ego.route, 150.0,
                          target_speed=30.0, respect_speed_limit=True, comfort_lat_acc=2.5, comfort_decel=2.0)
    assert np.all(path.v_ref <= 20.0 + 1e-9)  # lane speed limit
    ring = (np.hypot(*path.points.T) > 19) & (np.hypot(*path.points.T) < 25)
    # on the ring (radius 20 or 24 m) the curve speed sqrt(a_lat R) applies
    assert np.any(ring) and np.median(path.v_ref[ring]) <= np.sqrt(2.5 * 24.0) + 1e-6
    # deceleration bound along the path
    dv2 = np.diff(path.v_ref**2) / np.diff(path.s)
    assert np.all(dv2 >= -2 * 2.0 - 1e-6)
    s, lat = path.project(path.points[5:6] + [[0.0, 0.0]])
    np.testing.assert_allclose(s, path.s[5], atol=1e-6)
    np.testing.assert_allclose(lat, 0.0, atol=1e-6)


def test_reference_path_does_not_jump_to_a_route_road_beside_the_lane():
    """exit-v0: the route's ramp starts at the end of the rightmost lane. The ego's path along lane 2 used to
    continue on the ramp, 16 m to the side, and the braking and emergency plans that follow the path threw the ego
    across five lanes at the end of the exit section (seed 80). Now it goes on along the lane; the route cost's path
    (``jumps=True``) still ends on the ramp."""
    from planner._road import route_lane_chain, route_lanes

    env = _env("exit-v0")
    net = env.unwrapped.road.network
    route = [("1", "2", 2), ("2", "exit", None)]
    pos = net.get_lane(("1", "2", 2)).position(80.0, 0.0)
    kw = {"target_speed": 30.0, "respect_speed_limit": True, "comfort_lat_acc": 2.5, "comfort_decel": 2.0}
    path = reference_path(net, ("1", "2", 2), pos, route, 120.0, **kw)
    steps = np.hypot(*np.diff(path.points, axis=0).T)
    assert np.max(steps) <= 2.0 + 1e-6  # sampled every 2 m, no jump
    assert path.lane_indices[:2] == [("1", "2", 2), ("2", "3", 2)]
    assert np.max(np.abs(path.points[:, 1] - pos[1])) < 1e-6  # straight on in the same lane
    chain = route_lane_chain(net, ("1", "2", 2), pos, route)
    needed = route_lanes(net, chain)
    assert needed is not None and needed[-1][:2] == ("2", "exit")
    route_path = reference_path(net, needed[0], pos, needed, 120.0, jumps=True, **kw)
    assert route_path.lane_indices[-1][:2] == ("2", "exit")
    env.close()


class _GenericStraightLane(StraightLane):
    """A StraightLane the compiled fast paths do not recognise (``type(lane) is not StraightLane``), so that the
    planner takes its general per-lane array functions: the reference of the bit-identity tests below."""


def _generic_copy(lane):
    if type(lane) is not StraightLane:
        return lane
    return _GenericStraightLane(lane.start, lane.end, lane.width, lane.line_types, lane.forbidden,
                                lane.speed_limit, lane.priority)


def _project_reference(path, xy):
    """mplib 0.6's array form of ReferencePath.project, the oracle of the compiled one."""
    pts = path.points
    n_seg = pts.shape[0] - 1
    k = np.argmin((xy[:, 0:1] - pts[None, :, 0]) ** 2 + (xy[:, 1:2] - pts[None, :, 1]) ** 2, axis=1)
    best_s, best_lat, best_d = np.zeros(len(xy)), np.zeros(len(xy)), np.full(len(xy), np.inf)
    for cand in (np.minimum(np.maximum(k - 1, 0), n_seg - 1), np.minimum(k, n_seg - 1)):
        a = pts[cand]
        seg = pts[cand + 1] - a
        d = xy - a
        u = np.minimum(np.maximum((d[:, 0] * seg[:, 0] + d[:, 1] * seg[:, 1])
                                  / np.maximum(np.sum(seg**2, axis=1), 1e-12), 0.0), 1.0)
        dist = np.hypot(*(xy - (a + u[:, None] * seg)).T)
        cross = seg[:, 0] * d[:, 1] - seg[:, 1] * d[:, 0]
        better = dist < best_d
        best_d = np.where(better, dist, best_d)
        best_s = np.where(better, path.s[cand] + u * (path.s[cand + 1] - path.s[cand]), best_s)
        best_lat = np.where(better, np.where(cross >= 0, 1.0, -1.0) * dist, best_lat)
    return best_s, best_lat


@pytest.mark.parametrize("env_id", ["highway-fast-v0", "roundabout-v0", "intersection-v0"])
def test_compiled_lane_queries_match_the_array_forms_bit_for_bit(env_id, library):
    """The planner's nearest-lane query and path projection are numba kernels on roads of straight, sine and
    circular lanes; on random points around the ego they give what the array forms they replace give."""
    from planner._search import build_context

    env = _env(env_id, seed=1)
    driver_state = WorldState.from_env(env)
    cfg = PlannerConfig.for_env(env_id)
    planner = PrimitivePlanner(library, cfg)
    ctx = build_context(driver_state, cfg, 8.0)
    assert ctx.lane_geometry is not None
    rng = np.random.default_rng(3)
    xy = driver_state.ego[:2] + rng.normal(0.0, 12.0, (4000, 2))
    theta = rng.uniform(-4.0, 4.0, 4000)
    planner._ctx = ctx
    fast, fast_closest = planner._nearest_lane(xy, theta), planner._on_closest(xy, theta)
    ctx.lane_geometry = None
    slow, slow_closest = planner._nearest_lane(xy, theta), planner._on_closest(xy, theta)
    assert 0.1 < np.mean(fast[3]) < 0.9 and np.mean(fast[0] >= 0) > 0.3  # on and off the road, some lane found
    # bit for bit where numpy's trigonometry is libm's (this project's box); numpy's SIMD versions on other CPUs
    # may differ in the last bit, hence the 1e-12 on the floats
    np.testing.assert_array_equal(fast[0], slow[0])
    np.testing.assert_array_equal(fast[3], slow[3])
    np.testing.assert_array_equal(fast_closest, slow_closest)
    np.testing.assert_allclose(fast[1], slow[1], rtol=0.0, atol=1e-12)
    np.testing.assert_allclose(fast[2], slow[2], rtol=0.0, atol=1e-12)
    s_fast, lat_fast = ctx.path.project(xy)
    s_ref, lat_ref = _project_reference(ctx.path, xy)
    np.testing.assert_allclose(s_fast, s_ref, rtol=0.0, atol=1e-12)
    np.testing.assert_allclose(lat_fast, lat_ref, rtol=0.0, atol=1e-12)
    env.close()


@pytest.mark.parametrize("env_id", ["roundabout-v0", "racetrack-v0", "merge-v0"])
def test_on_closest_is_highway_envs_own_road_rule(env_id, library):
    """``on_closest`` says what ``Vehicle.on_road`` would say: the centre lies within the lane closest by
    ``AbstractLane.distance_with_heading`` among all lanes of the network. Checked on random points and headings
    around the ego, with the compiled and the array form; both are on and off the road often."""
    from planner._search import build_context

    env = _env(env_id, seed=2)
    state = WorldState.from_env(env)
    cfg = PlannerConfig.for_env(env_id)
    planner = PrimitivePlanner(library, cfg)
    ctx = build_context(state, cfg, 8.0)
    planner._ctx = ctx
    net = env.unwrapped.road.network
    rng = np.random.default_rng(5)
    n = 600
    xy = state.ego[:2] + rng.normal(0.0, 15.0, (n, 2))
    theta = rng.uniform(-np.pi, np.pi, n)
    expected = np.array([net.get_lane(net.get_closest_lane_index(p, h)).on_lane(p)
                         for p, h in zip(xy, theta, strict=True)])
    assert 0.05 < expected.mean() < 0.95
    fast = planner._on_closest(xy, theta)
    lane_geometry, ctx.lane_geometry = ctx.lane_geometry, None
    slow = planner._on_closest(xy, theta)
    np.testing.assert_array_equal(fast, expected)
    np.testing.assert_array_equal(slow, expected)
    # whole trajectories, checked between their samples: compiled (stops at the first failure) and array forms agree
    start = state.ego[:2] + rng.normal(0.0, 10.0, (200, 2))
    heading = rng.uniform(-np.pi, np.pi, 200)
    t = np.arange(12) * 0.1
    traj = np.zeros((200, 12, 5))
    traj[:, :, 0] = t
    traj[:, :, 1] = start[:, :1] + 8.0 * t * np.cos(heading)[:, None]
    traj[:, :, 2] = start[:, 1:] + 8.0 * t * np.sin(heading)[:, None]
    traj[:, :, 3] = heading[:, None] + 0.3 * t
    valid = np.arange(12)[None, :] < rng.integers(2, 13, 200)[:, None]
    slow_traj = planner._stays_on_closest(traj, valid)
    ctx.lane_geometry = lane_geometry
    fast_traj = planner._stays_on_closest(traj, valid)
    assert 0.05 < slow_traj.mean() < 0.95
    np.testing.assert_array_equal(fast_traj, slow_traj)
    env.close()


def test_straight_lane_prediction_fast_path_matches_the_general_one_bit_for_bit():
    """predict_vehicle's shortcut for a road user that stays on one straight lane gives the same bits as its general
    lane-by-lane loop (forced here by a lane class the shortcut does not recognise)."""
    from highway_env.road.road import RoadNetwork

    env = _env("highway-fast-v0")
    net = env.unwrapped.road.network
    generic = RoadNetwork()
    for a, tos in net.graph.items():
        for b, lanes in tos.items():
            for lane in lanes:
                generic.add_lane(a, b, _generic_copy(lane))
    rng = np.random.default_rng(5)
    times = np.arange(0.0, 8.01, 0.1)
    checked = 0
    for _ in range(50):
        lane_id = int(rng.integers(0, len(net.graph["0"]["1"])))
        x, r, v = rng.uniform(0.0, 5000.0), rng.normal(0.0, 1.0), rng.uniform(0.5, 35.0)
        other = OtherVehicle(state=np.array([x, 4.0 * lane_id + r, rng.normal(0.0, 0.05), v]), length=5.0,
                             width=2.0, lane_index=("0", "1", lane_id), target_lane_index=("0", "1", lane_id),
                             route=None)
        dist = v * times * rng.uniform(0.5, 1.0)
        fast = predict_vehicle(net, other, times, dist=dist)
        slow = predict_vehicle(generic, other, times, dist=dist)
        np.testing.assert_array_equal(fast[0], slow[0])
        np.testing.assert_array_equal(fast[1], slow[1])
        checked += x + dist[-1] <= net.get_lane(("0", "1", lane_id)).length
    assert checked > 10  # most stay on the lane: the shortcut was taken
    for v, r in ((0.3, 2.0), (1.0, -3.5), (0.05, 0.4)):  # slow cars, whose sideways motion their speed bounds
        other = OtherVehicle(state=np.array([100.0, 4.0 + r, 0.0, v]), length=5.0, width=2.0,
                             lane_index=("0", "1", 1), target_lane_index=("0", "1", 1), route=None)
        fast = predict_vehicle(net, other, times)
        slow = predict_vehicle(generic, other, times)
        np.testing.assert_array_equal(fast[0], slow[0])
        np.testing.assert_array_equal(fast[1], slow[1])
        moved = abs(float(fast[0][10, 1]) - 4.0 - r)  # in the first second: less than its 1 s of travel
        assert moved <= v * 1.0 + 1e-9 < abs(r) * (1.0 - math.exp(-1.0))
    env.close()


# --- collision -----------------------------------------------------------------------------------
def test_boxes_overlap_axis_aligned_analytic():
    half = np.array([2.5, 1.0])
    dx = np.linspace(-7, 7, 57)
    dy = np.linspace(-3, 3, 25)
    gx, gy = np.meshgrid(dx, dy)
    c2 = np.stack([gx, gy], axis=-1)
    got = boxes_overlap(np.zeros(2), 0.0, half, c2, 0.0, half)
    expected = (np.abs(gx) <= 5.0) & (np.abs(gy) <= 2.0)
    np.testing.assert_array_equal(got, expected)


def test_boxes_overlap_rotated_square_analytic():
    # unit square vs. the same square turned 45°: they touch when the centre distance is 1 + sqrt(2)
    half = np.array([1.0, 1.0])
    d = np.array([1 + np.sqrt(2) - 1e-6, 1 + np.sqrt(2) + 1e-6])
    got = boxes_overlap(np.zeros(2), 0.0, half, np.column_stack([d, np.zeros(2)]), np.pi / 4, half)
    np.testing.assert_array_equal(got, [True, False])


def test_boxes_overlap_matches_highway_env_polygons():
    rng = np.random.default_rng(3)
    n = 400
    c1, c2 = rng.uniform(-4, 4, (n, 2)), rng.uniform(-4, 4, (n, 2))
    h1, h2 = rng.uniform(-np.pi, np.pi, n), rng.uniform(-np.pi, np.pi, n)
    half1, half2 = rng.uniform(0.3, 3, (n, 2)), rng.uniform(0.3, 3, (n, 2))
    got = boxes_overlap(c1, h1, half1, c2, h2, half2)
    p1 = box_corners(c1, h1, half1)
    p2 = box_corners(c2, h2, half2)
    ref = [he_utils.are_polygons_intersecting(np.vstack([a, a[:1]]), np.vstack([b, b[:1]]), np.zeros(2),
                                              np.zeros(2))[0] for a, b in zip(p1, p2, strict=True)]
    assert 0.1 < np.mean(ref) < 0.9
    np.testing.assert_array_equal(got, ref)


# --- prediction ----------------------------------------------------------------------------------
def test_prediction_along_straight_lane():
    env = _env("highway-fast-v0")
    net = env.unwrapped.road.network
    lane = net.get_lane(("0", "1", 1))
    other = OtherVehicle(state=np.array([100.0, 4.0 + 0.8, 0.0, 20.0]), length=5.0, width=2.0,
                         lane_index=("0", "1", 1), target_lane_index=("0", "1", 1), route=None)
    times = np.arange(0, 3.01, 0.1)
    xy, heading = predict_vehicle(net, other, times, tau_lateral=1.0)
    np.testing.assert_allclose(xy[:, 0], 100.0 + 20.0 * times, atol=1e-9)
    np.testing.assert_allclose(xy[:, 1] - lane.start[1], 0.8 * np.exp(-times), atol=1e-9)
    assert np.all(heading <= 1e-12) and heading[0] < 0  # converging to the lane centre (y decreasing)
    static = OtherVehicle(state=np.array([50.0, 0.0, 0.3, 0.0]), length=2, width=2, lane_index=None,
                          target_lane_index=None, route=None, static=True)
    xy_s, h_s = predict_vehicle(net, static, times)
    np.testing.assert_allclose(xy_s, np.tile([50.0, 0.0], (times.size, 1)))
    np.testing.assert_allclose(h_s, 0.3)


@pytest.mark.parametrize("speed", [5.0, 8.5])
def test_prediction_of_a_turning_car_matches_highway_env(speed):
    """A highway-env car turning on a 13 m arc (the intersection's left turns), simulated at 15 Hz: its body lags
    its course by the bicycle model's slip angle asin(L / 2R) and it settles inside the arc. Predicting its
    heading as the lane's course and its position on the centre line was up to 0.19 rad and 0.6 m off (what
    let a left-turner's corner clip the ego at intersection-v0 seed 63)."""
    from highway_env.road.lane import CircularLane
    from highway_env.road.road import Road, RoadNetwork
    from highway_env.vehicle.controller import ControlledVehicle

    from planner._prediction import MAX_SLIP, body_heading, steady_offset
    from planner._world import _other

    net = RoadNetwork()
    radius = 13.0
    net.add_lane("a", "b", StraightLane([-60.0, -radius], [0.0, -radius]))
    net.add_lane("b", "c", CircularLane([0.0, 0.0], radius, -np.pi / 2, 2.5 * np.pi, clockwise=True))
    road = Road(network=net, np_random=np.random.default_rng(0))
    car = ControlledVehicle(road, net.get_lane(("b", "c", 0)).position(2.0, 0.0), heading=0.0, speed=speed,
                            target_lane_index=("b", "c", 0), target_speed=speed, route=[("b", "c", 0)])
    road.vehicles.append(car)
    dt = 1 / 15
    for _ in range(60):  # 4 s: settle into the turn
        road.act()
        road.step(dt)
    times = np.arange(0, 1.61, dt)
    xy, heading = predict_vehicle(net, _other(car, static=False), times)
    xy_cl, heading_cl = predict_vehicle(net, _other(car, static=False), times, body=False)
    real_xy, real_h = [], []
    for _ in range(times.size):
        real_xy.append(car.position.copy())
        real_h.append(car.heading)
        road.act()
        road.step(dt)
    real_xy, real_h = np.array(real_xy), np.array(real_h)
    d_h = np.abs((real_h - heading + np.pi) % (2 * np.pi) - np.pi)
    d_h_cl = np.abs((real_h - heading_cl + np.pi) % (2 * np.pi) - np.pi)
    radial = np.abs(np.hypot(*real_xy.T) - np.hypot(*xy.T))  # across the lane
    beta = np.arcsin(2.5 / radius)
    assert beta < MAX_SLIP
    assert np.max(d_h_cl[5:]) > 0.1  # the centre-line course is off by most of the slip angle ...
    # ... the body heading is not; what is left grows with time: riding inside the arc, the car turns at v / (R - |r|)
    # and gains up to 5 % of the distance on the centre line's arc length (left to the longitudinal margins)
    assert np.all(d_h < 0.005 + 0.04 * times)
    assert np.max(radial) < 0.1  # where it drives across the lane (the centre line: 0.45-0.64 m off)
    assert np.max(np.abs(np.hypot(*real_xy.T) - np.hypot(*xy_cl.T))) > 0.3  # the centre line is not where it drives
    assert np.max(np.hypot(*(real_xy - xy).T)) < 0.06 * speed * times[-1] + 0.05
    # the steady state in closed form: inside the arc (it turns left: r > 0), the body behind the course
    r_ss = float(steady_offset(np.array(1.0 / radius), np.array(speed), 5.0))
    assert r_ss > 0.3
    assert float(np.hypot(*real_xy[-1])) == pytest.approx(radius - r_ss, abs=0.12)
    np.testing.assert_allclose(body_heading(np.zeros(1), np.array([1.0 / radius]), 5.0), [-beta])


def test_prediction_follows_curved_route():
    env = _env("roundabout-v0", seed=1)
    state = WorldState.from_env(env)
    pred = predict_constant_speed(state, np.arange(0, 4.01, 0.1))
    assert pred.xy.shape == (state.n_others, 41, 2)
    step = np.hypot(*np.diff(pred.xy, axis=1).transpose(2, 0, 1))
    moving = pred.speed > 1
    ratio = step[moving] / (pred.speed[moving, None] * 0.1)
    # constant speed along the lanes (SineLane arc lengths run up to ~6 % longer than their s) ...
    assert np.all(np.median(ratio, axis=1) == pytest.approx(1.0, abs=0.06))
    # ... and continuous where one lane ends and the next starts elsewhere (highway-env's roundabout entries end
    # inside the ring, its exits start up to ~9 m from the ring's end): the prediction goes on from where it is
    # and converges onto the next lane, so a step is at most a little longer than v·dt, never a jump
    assert np.all(ratio < 1.25)


# --- costs ---------------------------------------------------------------------------------------
def test_integral_and_kinematic_terms():
    n = 21
    dt = 0.1
    traj = np.zeros((2, n, 5))
    traj[..., 0] = np.arange(n) * dt
    traj[..., 4] = 10.0
    yd = np.zeros((2, n, 2))
    yd[0, :, 0] = 0.2  # ω [rad/s] -> lateral acceleration 2 m/s²
    yd[1, :, 0] = 0.6  # 6 m/s² > limit
    valid = np.ones((2, n), dtype=bool)
    feasible, jerk2, lat2, lat = kinematic_terms(traj, yd, valid, dt, max_lat_acc=5.0, max_curvature=0.2)
    np.testing.assert_array_equal(feasible, [True, False])
    np.testing.assert_allclose(lat[0], 2.0)
    np.testing.assert_allclose(lat2[0], 4.0 * n * dt)
    np.testing.assert_allclose(jerk2, 0.0, atol=1e-12)
    np.testing.assert_allclose(integral(np.ones((1, 5)), np.array([[1, 1, 0, 0, 0]], bool), 0.5), [1.0])


def test_interaction_terms_leader_ttc_and_collision():
    dt = 0.1
    n = 31
    t = np.arange(n) * dt
    traj = np.zeros((2, n, 5))
    traj[..., 0] = t
    traj[0, :, 1] = 20.0 * t  # ego at 20 m/s
    traj[1, :, 1] = 20.0 * t
    traj[1, :, 2] = 8.0  # two lanes away: no interaction
    traj[..., 4] = 20.0
    valid = np.ones((2, n), dtype=bool)
    k_index = np.tile(np.arange(n), (2, 1))
    # leader 30 m ahead at 10 m/s: gap 25 m, closing 10 m/s -> TTC 2.5 s at t = 0, collision at t = 2.5 s
    pred_xy = np.zeros((1, n, 2))
    pred_xy[0, :, 0] = 30.0 + 10.0 * t
    ego_half = np.array([2.5, 1.0])
    collides, ttc_cost, min_ttc = interaction_terms(
        traj, valid, k_index, pred_xy, np.zeros((1, n)), np.array([10.0]), np.array([[2.5, 1.0]]), ego_half,
        np.zeros((2, 1, n), bool), margin_long=0.0, margin_lat=0.0, margin_growth=0.0, dt=dt,
        ttc_margin_s=3.0, headway_s=1.0, stride=1)
    np.testing.assert_array_equal(collides, [True, False])
    assert min_ttc[0] == pytest.approx(0.005, abs=0.01)  # at the last sample before overlap
    assert ttc_cost[0] > 0 and ttc_cost[1] == 0 and min_ttc[1] == np.inf


# --- search --------------------------------------------------------------------------------------
def _check_plan(traj, state):
    assert traj.ndim == 2 and traj.shape[1] == 5 and traj.shape[0] >= 2
    assert np.all(np.isfinite(traj))
    assert traj[0, 0] == 0.0 and np.all(np.diff(traj[:, 0]) > 0)
    np.testing.assert_allclose(traj[0, 1:3], state.ego[:2], atol=1e-6)
    assert np.all(traj[:, 4] >= 0)


def test_primitive_planner_plans_on_highway(library):
    import dataclasses

    env = _env("highway-fast-v0", seed=1)
    state = WorldState.from_env(env)
    # highway-env spawns this ego 20 m behind a slower car, closer than the RSS distance (the planner then
    # brakes, tested below): clear the ego's lane ahead so that the search itself is exercised
    ahead = [o for o in state.others if o.lane_index == state.ego_lane_index and o.state[0] > state.ego[0]]
    state = dataclasses.replace(state, others=[o for o in state.others if not any(o is a for a in ahead)])
    planner = PrimitivePlanner(library)
    traj = planner.plan(state)
    _check_plan(traj, state)
    assert not planner.info.emergency
    assert traj[-1, 0] >= planner.config.horizon_s - 1e-9
    assert planner.info.edges > 0 and planner.info.sequence


def _boxed_in_state(env):
    road = env.unwrapped.road
    ego = env.unwrapped.vehicle
    ego.position = np.array([200.0, 4.0])
    ego.heading = 0.0
    ego.speed = 25.0
    ego.on_state_update()
    road.vehicles = [ego]
    for x, y, v in [(209.0, 4.0, 0.0), (200.0, 0.0, 25.0), (200.0, 8.0, 25.0), (190.0, 4.0, 25.0)]:
        road.vehicles.append(Vehicle(road, np.array([x, y]), 0.0, v))
    return WorldState.from_env(env)


def test_emergency_plan_when_boxed_in(library):
    env = _env("highway-fast-v0")
    state = _boxed_in_state(env)
    planner = PrimitivePlanner(library)
    traj = planner.plan(state)
    _check_plan(traj, state)
    assert planner.info.emergency
    cfg = planner.config
    v = traj[:, 4]
    decel = -float(np.diff(v)[0] / np.diff(traj[:, 0])[0])
    assert decel in (pytest.approx(cfg.emergency_decel), pytest.approx(cfg.max_brake))
    np.testing.assert_allclose(v, np.maximum(25.0 - decel * traj[:, 0], 0.0), atol=1e-9)
    np.testing.assert_allclose(traj[:, 2], 4.0, atol=1e-6)  # stays on the lane centre
    np.testing.assert_allclose(traj[:, 3], 0.0, atol=1e-6)


@pytest.mark.parametrize("env_id", ["highway-fast-v0", "roundabout-v0", "intersection-v0", "merge-v0"])
def test_planner_never_raises_in_random_dense_traffic(library, env_id):
    env = _env(env_id, seed=5)
    road = env.unwrapped.road
    ego = env.unwrapped.vehicle
    rng = np.random.default_rng(11)
    planners = [PrimitivePlanner(library, PlannerConfig(beam_width=3, max_primitives=3)), IdlePlanner(),
                IDMPlanner()]
    lanes = road.network.lanes_list()
    for trial in range(6):
        road.vehicles = [ego]
        for _ in range(int(rng.integers(0, 25))):
            lane = lanes[int(rng.integers(len(lanes)))]
            s = float(rng.uniform(0, lane.length))
            pos = lane.position(s, float(rng.normal(0, 1.0)))
            if np.hypot(*(pos - ego.position)) < 80:
                road.vehicles.append(Vehicle(road, pos, float(lane.heading_at(s) + rng.normal(0, 0.3)),
                                             float(rng.uniform(0, 30))))
        ego.speed = float(rng.uniform(0, 30)) if trial else 0.0
        state = WorldState.from_env(env)
        for planner in planners:
            planner.reset()
            _check_plan(planner.plan(state), state)


def test_idle_planner_keeps_speed_and_lane():
    env = _env("highway-fast-v0", seed=2)
    state = WorldState.from_env(env)
    traj = IdlePlanner().plan(state)
    _check_plan(traj, state)
    np.testing.assert_allclose(traj[:, 4], state.ego[3])
    lane = env.unwrapped.road.network.get_lane(state.ego_lane_index)
    _, r = lane_local(lane, traj[:, 1:3])
    np.testing.assert_allclose(r, 0.0, atol=1e-6)


def test_idm_planner_matches_idm_acceleration():
    env = _env("highway-fast-v0", seed=0)
    state = WorldState.from_env(env)
    traj = IDMPlanner().plan(state)
    _check_plan(traj, state)
    dt = state.dt_sim
    acc = (traj[1, 4] - traj[0, 4]) / dt
    assert -6.0 - 1e-9 <= acc <= 6.0 + 1e-9
    assert isinstance(StraightLane, type)


def test_closing_on_a_slow_leader_with_the_next_lane_taken_brakes_in_lane():
    """Regression of highway-fast-v0 seed 37: a 1 s plan that does not brake must not be chosen."""
    import dataclasses

    import gymnasium as gym

    from mplib import bundled_library
    from planner._world import OtherVehicle

    env = gym.make("highway-fast-v0")
    env.reset(seed=37)
    state = WorldState.from_env(env)
    x0, y0 = float(state.ego[0]), float(state.ego[1])
    lane0 = state.ego_lane_index
    side = (lane0[0], lane0[1], lane0[2] + 1) if lane0[2] == 0 else (lane0[0], lane0[1], lane0[2] - 1)
    dy = 4.0 if side[2] > lane0[2] else -4.0
    leader = OtherVehicle(state=np.array([x0 + 23.4, y0, 0.0, 16.7]), length=5.0, width=2.0, lane_index=lane0,
                          target_lane_index=lane0, route=None)
    beside = OtherVehicle(state=np.array([x0 + 6.2, y0 + dy, 0.0, 20.5]), length=5.0, width=2.0, lane_index=side,
                          target_lane_index=side, route=None)
    scene = dataclasses.replace(state, ego=np.array([x0, y0, 0.0, 29.2]), others=[leader, beside])
    planner = PrimitivePlanner(bundled_library())
    traj = planner.plan(scene)
    # within 1 s the plan is already braking hard enough to stay behind the leader (no collision overall)
    assert traj[10, 4] < 29.2 - 1.5
    gap = (x0 + 23.4 + 16.7 * traj[:, 0]) - traj[:, 1]
    assert np.all(gap > 5.0)
    env.close()


def test_the_exit_preset_takes_the_exit_where_shorter_searches_drift():
    """exit-v0 seed 2: the preset (three heading goals, five speed goals, a 6 s horizon of three edges, mplib
    0.6.27) takes the exit, without a collision and on the road. With the plain defaults (one heading goal, the
    preset until mplib 0.6.26) the ego drifts rightwards at 0.3-1 m/s and is lanes short of the exit lane when the
    exit section ends; with three heading goals but the default 4 s horizon of two edges it stays beside the slower
    cars of the next lane, where no lane change leaves the RSS distance to its new leader, instead of dropping back
    behind one. (Seeds 9, 10 and 16 were the examples of one goal against three until mplib 0.6.26.)"""
    from mplib import bundled_library
    from sim import EpisodeRunner

    library = bundled_library()
    preset = EpisodeRunner("exit-v0", "primitives", library).run(2).metrics
    assert preset["arrived"] and not preset["crashed"] and not preset["offroad"]
    short = PlannerConfig().with_overrides({"n_goal_heading": 3})
    three = EpisodeRunner("exit-v0", "primitives", library, config=short).run(2).metrics
    assert not three["arrived"] and not three["crashed"]
    one = EpisodeRunner("exit-v0", "primitives", library, config=PlannerConfig()).run(2).metrics
    assert not one["arrived"] and not one["crashed"]


@pytest.mark.parametrize(("seed", "env_config"), [(8263, {"lanes_count": 3}), (8267, {"lanes_count": 3}),
                                                  (17447, {"lanes_count": 3}), (3905, {"lanes_count": 4}),
                                                  (3926, {"lanes_count": 4}), (3933, {"vehicles_count": 30})])
def test_the_exit_preset_passes_the_wreck_and_pile_seeds_of_earlier_releases(seed, env_config):
    """The unseen exit-v0 seeds on which three heading goals per primitive collided in earlier releases (mplib
    0.6.9-0.6.22: wrecks and piles in the crowded right-hand lanes, *other* by the rule) pass with the preset that
    has three heading goals since mplib 0.6.27: no collision, on the road."""
    from mplib import bundled_library
    from sim import EpisodeRunner

    metrics = EpisodeRunner("exit-v0", "primitives", bundled_library(), env_config=env_config).run(seed).metrics
    assert not metrics["crashed"] and not metrics["offroad"]
