"""Tests of the rollout cache, the junction gate (yield-then-go) and the planner's use of the learned library."""

from __future__ import annotations

import dataclasses
import warnings

import gymnasium as gym
import highway_env  # noqa: F401  (registers the envs)
import numpy as np
import pytest

from planner import PlannerConfig, PrimitivePlanner, WorldState
from planner._junction import cap_at_stop_line, junction_gate, junction_span
from planner._road import reference_path
from planner._rollout import RolloutCache
from planner._world import OtherVehicle

warnings.filterwarnings("ignore", category=DeprecationWarning)


@pytest.fixture(scope="module")
def toy():
    from mplib import toy_library

    return toy_library()


def _cache_and_batch(toy, seed, b=64):
    """A rollout cache on the durations 1.0, 1.7 and 3.0 s, and a random batch of b (primitive, goal, rate) rows."""
    rng = np.random.default_rng(seed)
    cache = RolloutCache(toy, [np.array([1.0, 1.7, 3.0])] * len(toy), 0.1, 31)
    idx = rng.integers(0, len(toy), b)
    goal = rng.normal(size=(b, 2)) * [0.3, 3.0]
    yd0 = rng.normal(size=(b, 2))
    return rng, cache, idx, goal, yd0


def test_rollout_cache_reproduces_library_rollout(toy):
    rng, cache, idx, goal, yd0 = _cache_and_batch(toy, 3)
    dur = rng.choice([1.0, 1.7, 3.0], idx.shape[0])
    for n in (31, 18):
        y, yd = cache.rollout(idx, goal, dur, yd0, n)
        _, y_ref, yd_ref = toy.rollout(idx, goal, dur, 0.1, yd0=yd0, n_steps=n)
        np.testing.assert_allclose(y, y_ref, atol=1e-10)
        np.testing.assert_allclose(yd, yd_ref, atol=1e-9)
    # off-grid durations fall back to the library
    y, _ = cache.rollout(idx[:3], goal[:3], np.array([1.3, 2.2, 0.8]), yd0[:3], 25)
    _, y_ref, _ = toy.rollout(idx[:3], goal[:3], np.array([1.3, 2.2, 0.8]), 0.1, yd0=yd0[:3], n_steps=25)
    np.testing.assert_allclose(y, y_ref, atol=1e-12)


def test_compiled_rollout_to_kinematic_matches_rollout_then_to_kinematic(toy):
    """The planner's one-pass rollout + to_kinematic kernel gives what the two array steps give (bit for bit where
    numpy's sin / cos are libm's; 1e-12 allows for SIMD trigonometry elsewhere), also on the off-grid fallback and
    where speeds clip at 0."""
    from mplib import to_kinematic

    rng, cache, idx, goal, yd0 = _cache_and_batch(toy, 4)
    b = idx.shape[0]
    x0, y0, th0 = rng.normal(0, 50, b), rng.normal(0, 5, b), rng.uniform(-np.pi, np.pi, b)
    v0 = rng.uniform(0.0, 30.0, b)
    v0[:8] = 0.2  # with goal speeds below -0.2: clipped at 0
    goal[:8, 1] = -3.0
    for dur in (rng.choice([1.0, 1.7, 3.0], b), np.full(b, 1.3)):  # on the grid, then the fallback
        for n in (31, 18):
            traj, yd = cache.rollout_kinematic(idx, goal, dur, yd0, n, x0, y0, th0, v0)
            y_ref, yd_ref = cache.rollout(idx, goal, dur, yd0, n)
            ref = to_kinematic(y_ref, 0.1, x0, y0, th0, v0)
            np.testing.assert_array_equal(yd, yd_ref)
            np.testing.assert_allclose(traj, ref, rtol=0.0, atol=1e-12)
            assert np.any(traj[:8, :, 4] == 0.0)


def test_planner_log_prior_matches_library(toy):
    planner = PrimitivePlanner(toy)
    for v in (0.0, 4.5, 13.0, 31.0):
        ours = planner._lp_c + planner._lp_b * v - planner._lp_a * v * v
        np.testing.assert_allclose(ours, toy.log_prior_speed(np.arange(len(toy)), v), atol=1e-9)


def _intersection_state(seed: int = 0):
    env = gym.make("intersection-v0")
    env.reset(seed=seed)
    return env, WorldState.from_env(env)


def _path(state):
    cfg = PlannerConfig()
    return reference_path(state.road.network, state.ego_lane_index, state.ego[:2], state.route, 120.0,
                          target_speed=cfg.target_speed, respect_speed_limit=True,
                          comfort_lat_acc=cfg.comfort_lat_acc, comfort_decel=cfg.comfort_decel)


#: the route of the priority car these tests put on the horizontal road (o1 -> ir1), turning right across the ego
CROSSING_ROUTE = [("o1", "ir1", 0), ("ir1", "il3", None), ("il3", "o3", None)]


def _car_on(state, lane_index, s_other, speed, route=None):
    """An ``OtherVehicle`` (5 m x 2 m) on the centre line of ``lane_index`` at arc length ``s_other``, along it."""
    lane = state.road.network.get_lane(lane_index)
    pos = lane.position(s_other, 0.0)
    return OtherVehicle(state=np.array([pos[0], pos[1], lane.heading_at(s_other), speed]), length=5.0, width=2.0,
                        lane_index=lane_index, target_lane_index=lane_index, route=route)


def test_junction_span_on_intersection_and_none_on_highway():
    env, state = _intersection_state()
    path = _path(state)
    span = junction_span(state, path)
    assert span is not None
    s_entry, s_exit = span
    # the ego's incoming lane o0 -> ir0 ends at the junction: entry is that lane's end, 100 m long
    lane = state.road.network.get_lane(state.ego_lane_index)
    s_lane_end, _ = path.project(np.array([lane.position(lane.length, 0.0)]))
    assert s_entry == pytest.approx(float(s_lane_end[0]), abs=0.5)
    assert s_exit > s_entry + 15.0  # a left turn of radius 13 m: about 20 m of arc
    env.close()
    hw = gym.make("highway-fast-v0")
    hw.reset(seed=0)
    st = WorldState.from_env(hw)
    assert junction_span(st, _path(st)) is None
    hw.close()


def test_gate_closes_for_a_crossing_vehicle_and_opens_without_traffic():
    env, state = _intersection_state()
    path = _path(state)
    empty = dataclasses.replace(state, others=[])
    gate = junction_gate(empty, path, gap_s=1.0, accel=2.5, margin=0.3, emergency_decel=6.0)
    assert gate is not None and gate.is_open and gate.blocker == -1
    s_entry, _ = junction_span(state, path)
    # a priority vehicle on the horizontal road, timed to be in the crossing when the ego gets there
    lane_index = ("o1", "ir1", 0)
    lane = state.road.network.get_lane(lane_index)
    t_ego = (s_entry - path.s_ego) / max(float(state.ego[3]), 1.0)
    crossing = _car_on(state, lane_index, lane.length - 8.0 * t_ego, 8.0, CROSSING_ROUTE)
    busy = dataclasses.replace(state, others=[crossing])
    gate = junction_gate(busy, path, gap_s=1.0, accel=2.5, margin=0.3, emergency_decel=6.0)
    assert gate is not None and not gate.is_open and gate.blocker == 0 and gate.conflict_t > 0
    # the same vehicle standing still (yielding) does not block
    parked = dataclasses.replace(crossing, state=np.array([*crossing.state[:3], 0.0]))
    assert junction_gate(dataclasses.replace(state, others=[parked]), path, gap_s=1.0, accel=2.5, margin=0.3,
                         emergency_decel=6.0).is_open
    env.close()


def test_cap_at_stop_line_is_a_braking_parabola():
    env, state = _intersection_state()
    path = _path(state)
    capped = cap_at_stop_line(path, s_stop=40.0, decel=2.0)
    assert np.all(capped.v_ref <= path.v_ref + 1e-12)
    assert np.all(capped.v_ref[path.s >= 40.0] == 0.0)
    before = path.s < 30.0
    expect = np.minimum(path.v_ref[before], np.sqrt(4.0 * (40.0 - path.s[before])))
    np.testing.assert_allclose(capped.v_ref[before], expect)
    env.close()


def test_closed_gate_keeps_plans_behind_the_stop_line(toy):
    env, state = _intersection_state()
    path = _path(state)
    s_entry, _ = junction_span(state, path)
    lane_index = ("o1", "ir1", 0)
    lane = state.road.network.get_lane(lane_index)
    crossing = _car_on(state, lane_index, lane.length - 25.0, 8.0, CROSSING_ROUTE)
    busy = dataclasses.replace(state, others=[crossing])
    planner = PrimitivePlanner(toy)
    traj = planner.plan(busy)
    assert planner._ctx.gate is not None and not planner._ctx.gate.is_open
    s_plan, _ = path.project(traj[:, 1:3])
    assert np.all(s_plan + 0.5 * state.ego_length <= s_entry + 0.5)
    assert traj.shape[1] == 5 and np.all(np.isfinite(traj))
    env.close()


def test_accelerating_lane_following_plan_reaches_and_keeps_the_reference_speed():
    from planner._search import lane_following_plan

    env, state = _intersection_state()
    path = _path(state)
    slow = dataclasses.replace(state, ego=np.array([*state.ego[:3], 1.0]))
    plan = lane_following_plan(slow, path, decel=0.0, horizon_s=4.0, dt=0.1, accel=2.5)
    v = plan[:, 4]
    np.testing.assert_allclose(plan[0, 1:3], slow.ego[:2], atol=1e-9)
    assert v[0] == pytest.approx(1.0)
    assert np.all(np.diff(v) <= 2.5 * 0.1 + 1e-9)  # never faster than the acceleration
    s_plan, _ = path.project(plan[:, 1:3])
    assert np.all(v <= np.maximum(path.speed_at(s_plan), v[0]) + 2.5 * 0.1 + 1e-6)  # capped by v_ref
    assert v[10] == pytest.approx(min(1.0 + 2.5, float(path.speed_at(s_plan[10]))), abs=0.3)
    # distance is the integral of speed (trapezoid), along the path
    dist = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * 0.1)])
    np.testing.assert_allclose(s_plan - s_plan[0], dist, atol=0.5)
    env.close()


def test_open_gate_on_an_empty_junction_goes_at_once(toy):
    env, state = _intersection_state()
    empty = dataclasses.replace(state, others=[], ego=np.array([*state.ego[:3], 0.5]))
    planner = PrimitivePlanner(toy)
    traj = planner.plan(empty)
    assert planner._ctx.gate is not None and planner._ctx.gate.is_open
    assert planner._ctx.go_plan is not None
    # whatever wins (search or go profile), it travels at least as far as the go profile less 1 m
    d = float(np.sum(np.hypot(*np.diff(traj[:41, 1:3], axis=0).T)))
    d_go = float(np.sum(np.hypot(*np.diff(planner._ctx.go_plan[:41, 1:3], axis=0).T)))
    assert d >= d_go - 1.0 - 1e-9
    assert d > 10.0  # from 0.5 m/s it actually moves off (2.5 m/s² for 4 s, capped by the turn speed)
    env.close()


@pytest.mark.parametrize("seed", [23, 25, 103])
def test_committed_ego_clears_the_junction(seed):
    """intersection-v0 seeds 23 and 25 (seeds of the closed-loop benchmark): the ego used to brake past the stop
    line into the junction (the braking fallback ignored the line), then stop inside it when its go plan failed
    against road users behind it, and be rear-ended by a car from its own entry that does not see it. Now it
    stops before the line, and once inside it drives on. Seed 103 (seeds 80-119): the ego could no longer stop at
    the line, its go plan failed only the RSS check against crossing traffic 30 m away, and the search crept into
    the junction at 2 m/s and stopped there; a committed ego now drives on as one inside does."""
    from mplib import bundled_library
    from sim import EpisodeRunner

    result = EpisodeRunner("intersection-v0", "primitives", bundled_library()).run(seed)
    assert not result.metrics["crashed"], result.metrics


def test_left_turner_passing_the_ego_is_predicted_with_its_body_heading():
    """intersection-v0 seed 63 (first seen on seeds 50-79, never used for tuning): the ego, creeping out of its
    entry, drove on as a left-turner from the east passed in front of it, and the turner's corner hit it. Its
    predicted box was turned by the lane's course; highway-env's bicycle turns its body 0.19 rad behind the course
    on that arc and rides 0.5 m inside it, so the go plan's checked clearance (0.3 m) was not there."""
    from mplib import bundled_library
    from sim import EpisodeRunner

    result = EpisodeRunner("intersection-v0", "primitives", bundled_library()).run(63)
    assert not result.metrics["crashed"], result.metrics


def test_exit_section_end_does_not_throw_the_ego_sideways():
    """exit-v0 seed 80 (seeds 80-119, never used before): braking near the end of the exit section, the ego's
    emergency plan followed a reference path that jumped onto the exit ramp 16 m to its side, the kinematic ego
    moved 5.6 m sideways in 0.4 s and hit a car in lane 4. The path now goes on along the lane."""
    from mplib import bundled_library
    from sim import EpisodeRunner

    result = EpisodeRunner("exit-v0", "primitives", bundled_library()).run(80)
    assert not result.metrics["crashed"], result.metrics


def test_roundabout_entrant_merging_ahead_is_predicted_through_the_merge():
    """roundabout-v0 seed 12 (closed-loop benchmark): an entrant at 12 m/s merged into the ring just ahead of the
    ego. Its predicted path restarted at the ring lane's s = 0 when it left the entry lane, jumping 4-5 m over the
    place the ego drove into, so the ego's plan looked clear. The prediction now goes on from where the entrant is."""
    from mplib import bundled_library
    from sim import EpisodeRunner

    result = EpisodeRunner("roundabout-v0", "primitives", bundled_library()).run(12)
    assert not result.metrics["crashed"], result.metrics


def test_roundabout_seed_1914_drives_through_the_ring_without_stopping():
    """roundabout-v0 seed 1914 (unseen): with highway-env's lane controller also predicted on curved lanes, a car
    whose body pointed 0.4 rad off the ring where its entry joins it was widened in the RSS check, the ego made
    emergency stops in the ring and an entering car hit it there at 11 s. In curves the prediction keeps the decay
    (planner._prediction.CURVE_TAU_LATERAL): no collision, and no emergency plan, as in mplib 0.6.4."""
    from mplib import bundled_library
    from sim import EpisodeRunner

    result = EpisodeRunner("roundabout-v0", "primitives", bundled_library()).run(1914)
    assert not result.metrics["crashed"], result.metrics
    assert result.metrics["emergency_plans"] == 0
    assert result.metrics["mean_speed_mps"] > 7.5


def test_the_ego_lane_at_a_branch_is_taken_from_the_route():
    """Where the junction's lanes branch (the straight lane and the turns start at the same point) highway-env's
    closest lane may be a branch that is not on the ego's route; the snapshot then names the route's branch, as long
    as the ego is on it."""
    from planner._world import _lane_along_route

    env = gym.make("intersection-v0")
    env.reset(seed=0)
    road = env.unwrapped.road
    net = road.network
    route = [("o0", "ir0", 0), ("ir0", "il1", None), ("il1", "o1", None)]  # a left turn
    straight, left = net.get_lane(("ir0", "il2", 0)), net.get_lane(("ir0", "il1", 0))
    start = straight.position(0.5, 0.0)
    assert np.hypot(*(left.position(0.5, 0.0) - start)) < 0.05  # both start here
    heading = float(straight.heading_at(0.5))
    assert _lane_along_route(road, ("ir0", "il2", 0), route, start, heading) == ("ir0", "il1", 0)
    # well past the branch point, on the straight lane and off the turn: the straight lane it is
    far = straight.position(12.0, 0.0)
    assert _lane_along_route(road, ("ir0", "il2", 0), route, far, heading) == ("ir0", "il2", 0)
    # on the route already, or without a route: unchanged
    assert _lane_along_route(road, ("o0", "ir0", 0), route, start, heading) == ("o0", "ir0", 0)
    assert _lane_along_route(road, ("ir0", "il2", 0), None, start, heading) == ("ir0", "il2", 0)
    env.close()


def test_the_ego_keeps_to_its_route_through_a_busy_junction():
    """intersection-v0 seed 211 at spawn_probability 0.9 (unseen traffic): every left-turn edge collided with
    crossing traffic, so the search took the straight lane, highway-env's closest lane at the branch point, and the
    ego left its route inside the junction; it then stopped in the crossing and a yielding left-turner crept into
    it. Edges that end off the route's lane at a junction are now rejected, and the ego's lane at a branch point
    comes from its route."""
    from mplib import bundled_library
    from sim import EpisodeRunner

    runner = EpisodeRunner("intersection-v0", "primitives", bundled_library(), env_config={"spawn_probability": 0.9})
    result = runner.run(211)
    lane = runner.driver.unwrapped.vehicle.lane_index
    runner.close()
    assert not result.metrics["crashed"], result.metrics["crash"]
    assert lane[:2] in (("ir0", "il1"), ("il1", "o1")), lane  # turned left, as the route says


def test_a_path_from_off_the_route_follows_the_egos_own_lane():
    """The reference path starts on the route's nearest lane while that lane is at most 1.5 of its widths away (a
    fork: the turn's arc 2.3 m from the straight lane 8 m past the branch point), and on the ego's own lane beyond
    (20 m up the straight exit road, 20 m from the turn's arc): a path that started on the route there started that
    far to the side (intersection-v0 seed 15446)."""
    from planner._road import OFF_ROUTE_WIDTHS, route_lane_chain

    env, state = _intersection_state()
    net = state.road.network
    cfg = PlannerConfig()
    kw = dict(target_speed=cfg.target_speed, respect_speed_limit=True, comfort_lat_acc=cfg.comfort_lat_acc,
              comfort_decel=cfg.comfort_decel)
    route = [("o0", "ir0", 0), ("ir0", "il1", None), ("il1", "o1", None)]  # a left turn
    straight, turn, exit_road = (net.get_lane(li) for li in [("ir0", "il2", 0), ("ir0", "il1", 0), ("il2", "o2", 0)])
    near = straight.position(8.0, 0.0)
    assert 2.0 < float(turn.distance(near)) < OFF_ROUTE_WIDTHS * 4.0
    path = reference_path(net, ("ir0", "il2", 0), near, route, 60.0, **kw)
    assert path.lane_indices[:2] == [("ir0", "il1", 0), ("il1", "o1", 0)]
    far = exit_road.position(20.0, 0.0)
    assert float(turn.distance(far)) > 15.0
    path = reference_path(net, ("il2", "o2", 0), far, route, 60.0, **kw)
    assert path.lane_indices[0] == ("il2", "o2", 0)
    s, r = path.project(far[None, :])
    assert abs(float(r[0])) < 1e-6 and abs(float(s[0]) - path.s_ego) < 1e-9
    assert route_lane_chain(net, ("il2", "o2", 0), far, route) == [("il2", "o2", 0)]
    assert route_lane_chain(net, ("ir0", "il2", 0), near, route)[:2] == [("ir0", "il1", 0), ("il1", "o1", 0)]
    env.close()


def test_an_ego_that_left_its_route_drives_on_along_its_own_lane():
    """intersection-v0 seed 15446 (unseen, the defaults): the off-route fallback took the ego straight on where its
    route turned left. 20 m up the straight exit road the search found no plan, and the in-lane braking plan, which
    followed a path that started on the turn's arc 20 m to the side, jumped 2.5 m sideways in its first 0.1 s step
    and took the ego across the oncoming lane, off the road. mplib 0.6.19 left the road there; now the ego drives
    out along the exit road, on the road, and arrives (by highway-env's ``has_arrived``, any exit road)."""
    from mplib import bundled_library
    from sim import EpisodeRunner

    runner = EpisodeRunner("intersection-v0", "primitives", bundled_library())
    result = runner.run(15446)
    lane = runner.driver.unwrapped.vehicle.lane_index
    runner.close()
    m = result.metrics
    assert not m["crashed"] and not m["offroad"] and m["success"] and m["arrived"], m
    assert lane[:2] == ("il2", "o2"), lane
    assert m["lat_acc_p95"] < 1.0, m  # 11 m/s² with the jump


def test_an_ego_stuck_inside_the_junction_leaves_it_rather_than_stand_in_it():
    """intersection-v0 seed 85 (seeds 50-99, unseen since the route rule above): inside the junction, every edge
    along the route and braking in lane collided with the predicted crossing traffic, so the ego stopped in the
    crossing and a straight-on car from its own entry, whose lane had branched off the ego's, ran into it. When
    neither passes at a junction, the search now runs again without the route rule before the emergency stop.
    Since mplib 0.6.6's merge gap the ego enters later and is still on its turn when the 13 s limit comes (the
    fallback search still runs, four times)."""
    from mplib import bundled_library
    from sim import EpisodeRunner

    runner = EpisodeRunner("intersection-v0", "primitives", bundled_library())
    result = runner.run(85)
    lane = runner.driver.unwrapped.vehicle.lane_index
    runner.close()
    assert not result.metrics["crashed"], result.metrics["crash"]
    assert lane[:2] in (("ir0", "il1"), ("il1", "o1")), lane  # and still took its left turn


def _gate_over_approach(state, path, lane_index, route, **kw):
    """Return the gate's outcome with a road user at 8 m/s on ``lane_index`` every 0.5 m, up to 60 m before its end."""
    lane = state.road.network.get_lane(lane_index)
    out = []
    for d in np.arange(60.0, 0.0, -0.5):
        other = _car_on(state, lane_index, lane.length - d, 8.0, route)
        gate = junction_gate(dataclasses.replace(state, others=[other]), path, gap_s=0.3, accel=2.5, margin=0.3,
                             emergency_decel=6.0, **kw)
        out.append(gate.is_open)
    return np.array(out)


def test_gate_asks_a_longer_gap_of_a_car_bound_for_the_ego_exit_road():
    """A car from the opposite entry turning right onto the road the ego's left turn leads to merges into the ego's
    lane: the gate asks it ``merge_gap_s`` instead of ``gap_s`` (intersection-v0 seeds 2119 and 2120, unseen: both
    entered 0.3 s ahead of such a car and stopped in the junction behind or beside it). The same car going straight on
    only crosses the ego's path, and keeps ``gap_s``."""
    env, state = _intersection_state()
    path = _path(state)
    assert path.lane_indices[-1][:2] == ("il1", "o1")  # the ego turns left onto il1 -> o1
    lane_index = ("o2", "ir2", 0)
    merging = [lane_index, ("ir2", "il1", 0), ("il1", "o1", 0)]
    short = _gate_over_approach(state, path, lane_index, merging)
    long = _gate_over_approach(state, path, lane_index, merging, merge_gap_s=PlannerConfig().junction_merge_gap_s)
    assert not np.any(long & ~short)  # closed for a 0.3 s gap: closed for the merge gap
    assert np.count_nonzero(short & ~long) >= 4  # and at least 2 m of approach more closed
    crossing = [lane_index, ("ir2", "il0", 0), ("il0", "o0", 0)]
    np.testing.assert_array_equal(_gate_over_approach(state, path, lane_index, crossing),
                                  _gate_over_approach(state, path, lane_index, crossing, merge_gap_s=1.0))
    assert not np.all(_gate_over_approach(state, path, lane_index, crossing))  # it does cross the ego's path
    env.close()


def test_gate_takes_a_car_standing_in_the_junction_for_one_about_to_move_off():
    """A car standing inside the junction is yielding there and drives on as soon as its conflict is gone: the gate
    checks it standing and moving off. Short of the crossing it closes the gate (as standing alone it would not:
    intersection-v0 seed 2356, unseen), in the crossing too, and past the crossing not; a car standing on its own
    approach (a queue at its stop line) stays, and does not."""
    env, state = _intersection_state()
    s_entry, _ = junction_span(state, _path(state))
    path0 = _path(state)
    xy = path0.points[np.searchsorted(path0.s, s_entry - 6.0)]
    state = dataclasses.replace(state, ego=np.array([xy[0], xy[1], state.ego[2], 0.0]))  # waiting at the line
    path = _path(state)

    def gate_open(lane_index, s_other):
        other = _car_on(state, lane_index, s_other, 0.0, [lane_index, *routes[lane_index]])
        return junction_gate(dataclasses.replace(state, others=[other]), path, gap_s=0.3, accel=3.0, margin=0.3,
                             emergency_decel=6.0).is_open

    inner = ("ir2", "il0", 0)  # straight on from the opposite entry, across the ego's left turn
    routes = {inner: [("il0", "o0", 0)], ("o2", "ir2", 0): [inner, ("il0", "o0", 0)]}
    assert not gate_open(inner, 2.5)  # short of the crossing: it moves into it
    assert not gate_open(inner, 12.5)  # in the crossing: it may stay there
    assert gate_open(inner, 21.0)  # past the crossing
    assert gate_open(("o2", "ir2", 0), 95.0)  # at its own stop line
    env.close()


def test_gate_waits_for_a_yielding_car_that_may_move_off_late():
    """A car standing on its right turn onto the ego's exit road (yielding to a car ahead of it) moves off once its
    conflict is gone, which the gate cannot time. Checked moving off at once, and at the ego's 3 m/s², it was
    clear of the ego's left turn either way, and the gate opened; it moved off 1 s later and the ego stopped in the
    junction behind it (intersection-v0 seed 499 with 6.0 m/s² curve speeds, hit there). The gate now checks it
    moving off after each of ``MOVE_OFF_DELAYS``, as IDM pulls away, and stays closed; a car standing at its own
    stop line still does not close it."""
    from planner._junction import MOVE_OFF_DELAYS, _moving_off

    env, state = _intersection_state()
    env.close()
    s_entry, _ = junction_span(state, _path(state))
    path0 = _path(state)
    xy = path0.points[np.searchsorted(path0.s, s_entry - 0.5 * state.ego_length - 3.0)]
    state = dataclasses.replace(state, ego=np.array([xy[0], xy[1], state.ego[2], 0.0]))  # standing 3 m short
    path = _path(state)

    def gate_open(lane_index, s_other, route):
        other = _car_on(state, lane_index, s_other, 0.0, route)
        return junction_gate(dataclasses.replace(state, others=[other]), path, gap_s=0.3, accel=3.0, margin=0.3,
                             emergency_decel=6.0, merge_gap_s=1.0).is_open

    right_turn = ("ir2", "il1", 0)
    for s_other in (1.0, 3.0, 5.0):
        assert not gate_open(right_turn, s_other, [right_turn, ("il1", "o1", 0)])
    assert gate_open(("o2", "ir2", 0), 95.0, [("o2", "ir2", 0), right_turn, ("il1", "o1", 0)])
    # the moving-off profile is IDM's free-road term: 6 m/s² from standstill, approaching the lane's limit
    t, d = _moving_off(4.0, 0.0, 10.0)
    assert d[np.searchsorted(t, 0.5)] == pytest.approx(0.5 * 6.0 * 0.5**2, rel=0.02)
    assert np.all(np.diff(d) >= 0.0) and np.diff(d)[-1] / (t[1] - t[0]) <= 10.0
    assert MOVE_OFF_DELAYS[0] == 0.0 and max(MOVE_OFF_DELAYS) >= 2.0


@pytest.mark.parametrize("seed", [2120, 2318, 2356])
def test_intersection_seeds_that_stopped_in_the_junction_drive_through(seed):
    """intersection-v0 seeds 2119/2120, 2318 and 2356 (unseen) ended with the ego standing in the junction, hit by a
    car from its own entry or by a crossing one: it entered 0.3 s ahead of a car bound for its exit road (2120, the
    merge gap), crept in from its stop line while its go plan failed (2318, the commitment test) or took a car
    standing in the junction for one that stays (2356). None of them crashes now, and none stops in the junction for
    good (no more than two emergency plans)."""
    from mplib import bundled_library
    from sim import EpisodeRunner

    result = EpisodeRunner("intersection-v0", "primitives", bundled_library()).run(seed)
    assert not result.metrics["crashed"], result.metrics["crash"]
    assert result.metrics["emergency_plans"] <= 2


def test_following_go_plan_keeps_its_gap_to_a_slower_leader_on_the_path():
    """Inside the junction the go plan may follow the road user ahead on the ego's path instead of running into it
    (intersection-v0 seed 2511, unseen): same path, speeds capped so that the ego's front stays ``FOLLOW_GAP_M``
    behind the leader's predicted rear; no leader, no plan."""
    from planner._search import FOLLOW_GAP_M, _following_go_plan, build_context, lane_following_plan

    env, state = _intersection_state()
    cfg = PlannerConfig.for_env("intersection-v0")
    lane_index = ("ir0", "il1", 0)  # the ego's left turn
    lane = state.road.network.get_lane(lane_index)
    pos = lane.position(2.0, 0.0)
    slow = OtherVehicle(state=np.array([pos[0], pos[1], lane.heading_at(2.0), 2.0]), length=5.0, width=2.0,
                        lane_index=lane_index, target_lane_index=lane_index, route=[lane_index, ("il1", "o1", 0)])
    s_entry, _ = junction_span(state, _path(state))
    path0 = _path(state)
    xy = path0.points[np.searchsorted(path0.s, s_entry - 12.0)]  # the ego 12 m before the junction, at 8 m/s
    state = dataclasses.replace(state, ego=np.array([xy[0], xy[1], state.ego[2], 8.0]))
    path = _path(state)
    for others, leads in (([slow], True), ([], False)):
        st = dataclasses.replace(state, others=others)
        ctx = build_context(st, cfg, cfg.horizon_s + 3.0)
        go = lane_following_plan(st, path, decel=0.0, horizon_s=cfg.horizon_s, dt=cfg.dt, accel=cfg.junction_accel)
        plan = _following_go_plan(st, path, ctx.prediction, cfg, go)
        if not leads:
            assert plan is None
            continue
        assert plan is not None and plan.shape == go.shape
        np.testing.assert_allclose(plan[0], go[0])
        assert np.all(plan[:, 4] <= go[:, 4] + 1e-9)
        assert np.all(np.diff(plan[:, 4]) >= -cfg.emergency_decel * cfg.dt - 1e-9)
        s_front = path.project(plan[:, 1:3])[0] + 0.5 * st.ego_length
        k = np.minimum(np.arange(plan.shape[0]), ctx.prediction.xy.shape[1] - 1)
        s_rear = path.project(ctx.prediction.xy[0, k])[0] - 2.5
        assert np.min(s_rear - s_front) >= FOLLOW_GAP_M - 0.5  # the gap, up to one step of the leader's motion
        assert np.max(go[:, 4] - plan[:, 4]) > 1.0  # and it did slow down for the leader
    env.close()


def test_a_search_plan_that_ends_slower_does_not_replace_the_go_profile_at_a_junction(toy):
    """intersection-v0 seed 2758 at ``spawn_probability`` 0.8 (unseen): the gate's gap holds for the go profile's
    timing, but a short search plan that travelled within 1 m of it and ended 1.1 m/s slower was kept; the ego crept
    into the crossing at 2 m/s, stopped there and was hit from behind by a car on the same turn. At a junction the go
    profile now replaces a search plan that ends more than 1 m/s slower, even one that travels as far; elsewhere
    (no gate: the curve candidate) only distance decides."""
    from planner._search import PlanInfo, build_context, lane_following_plan

    env, state = _intersection_state()
    state = dataclasses.replace(state, others=[])
    cfg = PlannerConfig.for_env("intersection-v0")
    planner = PrimitivePlanner(toy, cfg)
    ctx = build_context(state, cfg, cfg.horizon_s + cfg.dt)
    assert ctx.gate is not None and ctx.gate.is_open and ctx.go_plan is not None
    go = ctx.go_plan
    same_path = go.copy()  # the go plan's points, so the same distance, ending slower by 1.1 m/s
    same_path[-5:, 4] = go[-5:, 4] - 1.1
    assert planner._junction_go(ctx, same_path, PlanInfo()) is go
    near = go.copy()
    near[-5:, 4] = go[-5:, 4] - 0.9
    assert planner._junction_go(ctx, near, PlanInfo()) is near
    curve = dataclasses.replace(ctx, gate=None)  # the curve candidate: distance alone
    assert planner._junction_go(curve, same_path, PlanInfo()) is same_path
    short = lane_following_plan(state, ctx.path, decel=cfg.comfort_decel, horizon_s=cfg.horizon_s, dt=cfg.dt)
    info = PlanInfo()
    assert planner._junction_go(curve, short, info) is go and info.junction_go
    env.close()


@pytest.mark.parametrize("seed", [6228, 2758])
def test_plans_before_a_closed_gate_can_stop_behind_its_line(seed):
    """intersection-v0 seed 6228 at ``spawn_probability`` 0.8 (unseen): the search returned a one-edge plan ending
    0.5 m short of a closed gate's stop line at 9.6 m/s; at the next decision the ego could not stop before the
    entry, was committed, stopped inside behind a merging car and was rear-ended by a car from its own entry. Every
    search plan before a closed gate now ends where ``emergency_decel`` stops the ego by the line (replayed over the
    whole episode), and the episode has no collision. 2758 (spawn 0.8, unseen) had run its closed gate the same way
    and got through; it now waits at its line."""
    from mplib import bundled_library
    from sim import EpisodeRunner

    runner = EpisodeRunner("intersection-v0", "primitives", bundled_library(), env_config={"spawn_probability": 0.8})
    drv, planner = runner.driver, runner.planner
    cfg = planner.config
    drv.reset(seed=seed)
    planner.reset()
    checked = 0
    crashed = False
    while drv.time < runner.limit - 1e-9:
        traj = planner.plan(drv.world_state())
        ctx, info = planner._ctx, planner.info
        if ctx.gate is not None and np.isfinite(ctx.stop_s) and not (info.junction_go or info.emergency):
            s_end = float(ctx.path.project(traj[-1:, 1:3])[0][0])
            assert s_end + traj[-1, 4] ** 2 / (2.0 * cfg.emergency_decel) <= ctx.stop_s + 0.1, drv.time
            checked += 1
        res = drv.follow(traj, runner.period)
        crashed |= res.crashed
        if res.crashed or res.terminated or res.truncated:
            break
    runner.close()
    assert checked >= 5 and not crashed


def test_an_ego_standing_just_past_the_entry_is_not_committed():
    """intersection-v0 seed 41: braked to stop its front at the entry, the ego stood 0.03 m past it, counted as
    committed, and crept in on search plans for 4 s while the go plan failed the search's check. Up to
    ``ENTRY_TOLERANCE_M`` past the entry an ego that can stop there is still waiting (the gate closes for a crossing
    car); beyond it, or too fast to stop within it, it is committed."""
    from planner._junction import ENTRY_TOLERANCE_M, can_stop_before_entry

    env, state = _intersection_state()
    path = _path(state)
    s_entry, _ = junction_span(state, path)
    half = 0.5 * state.ego_length
    lane_index = ("o1", "ir1", 0)
    lane = state.road.network.get_lane(lane_index)
    crossing = _car_on(state, lane_index, lane.length - 12.0, 8.0, CROSSING_ROUTE)
    cfg = PlannerConfig.for_env("intersection-v0")
    for past, speed, committed in ((0.05, 0.0, False), (ENTRY_TOLERANCE_M - 0.1, 0.5, False),
                                   (ENTRY_TOLERANCE_M + 0.1, 0.0, True), (0.05, 3.0, True)):
        s_ego = s_entry - half + past
        xy = [float(np.interp(s_ego, path.s, path.points[:, c])) for c in (0, 1)]
        ego = np.array([*xy, float(path.heading_at(np.array([s_ego]))[0]), speed])
        scene = dataclasses.replace(state, ego=ego, others=[crossing])
        scene_path = _path(scene)
        gate = junction_gate(scene, scene_path, gap_s=cfg.junction_gap_s, accel=cfg.junction_accel,
                             margin=cfg.margin_lat, emergency_decel=cfg.emergency_decel)
        assert gate is not None and gate.is_open == committed, (past, speed)
        assert can_stop_before_entry(scene, gate.s_entry, scene_path.s_ego, cfg.emergency_decel) == (not committed)
    env.close()


def test_yield_decisions_take_effect_at_the_next_regulation_step():
    """highway-env enforces the junction rules every seventh simulation step (twice a second), before anything moves,
    and releases every yielding car there (``YIELD_DURATION`` 0) before deciding again. Predicted yielding started at
    once: a car on the priority road's crossing was predicted braking 0.5 s before highway-env made it yield
    (intersection-v0 seed 2758, spawn 0.8). Now a car in conflict keeps its speed until the next enforcement and
    then brakes, and a car yielding with no conflict left stands until then and then drives off."""
    from planner._prediction import IDM_DEFAULTS, next_regulation_s, predict_idm

    env, state = _intersection_state()
    road = state.road
    period = int(1.0 / state.dt_sim / road.REGULATION_FREQUENCY)
    road.steps = 10 * period  # just enforced: the next enforcement is in the 7th simulation step from now
    t_tick = next_regulation_s(state)
    assert t_tick == pytest.approx((period - 1) * state.dt_sim)
    net = road.network

    def car(lane_index, before_end, speed, route, **kw):
        lane = net.get_lane(lane_index)
        xy = lane.position(lane.length - before_end, 0.0)
        return OtherVehicle(state=np.array([xy[0], xy[1], lane.heading_at(lane.length - before_end), speed]),
                            length=5.0, width=2.0, lane_index=lane_index, target_lane_index=lane_index, route=route,
                            idm=IDM_DEFAULTS, **kw)

    priority = car(("o1", "ir1", 0), 10.0, 8.0, CROSSING_ROUTE, target_speed=8.0)  # priority 3, straight on
    crossing = car(("o2", "ir2", 0), 10.0, 8.0, [("o2", "ir2", 0), ("ir2", "il0", None), ("il0", "o0", None)],
                   target_speed=8.0)  # priority 1, straight on across it
    parked = car(("o3", "ir3", 0), 2.0, 0.0, [("o3", "ir3", 0), ("ir3", "il1", None), ("il1", "o1", None)],
                 target_speed=0.0, yielding=True)  # yielding at its line, nothing left to yield to
    times = np.arange(0.0, 4.0 + 1e-9, 0.1)
    pred = predict_idm(dataclasses.replace(state, others=[priority, crossing, parked]), times)
    before, after = times < t_tick - 1e-9, times > t_tick + 1.0
    assert np.allclose(pred.speed_t[1, before], 8.0, atol=0.05)  # the crossing car keeps its speed, then brakes
    assert np.all(pred.speed_t[1, after] < 6.0)
    assert np.all(pred.speed_t[0] > 7.9)  # the priority car does not yield
    # released at the step; before it, it dithers about 0 as highway-env's IDM does for target speed 0
    assert np.all(pred.speed_t[2, before] <= 0.7) and np.all(pred.speed_t[2, after] > 1.5)
    road.steps = 10 * period - 1  # enforced in the next step: no delay
    assert next_regulation_s(state) == 0.0
    env.close()


@pytest.mark.parametrize("yielder_speed, brakes", [(0.0, True), (6.0, False)])
def test_a_car_yielding_beside_the_next_lane_is_a_leader_there(yielder_speed, brakes):
    """intersection-v0 seed 448: an oncoming left-turner stood yielding in the junction 3.2 m off a left-turner's
    arc, just outside highway-env's on-lane margin (half the width plus 1 m). highway-env re-decides yielding twice a
    second; it was released, moved onto the arc, and the left-turner braked there, in the ego's path. A road user
    standing on a junction's inner lane within ``YIELD_REACH`` of the margin now counts as on that lane, for the
    whole horizon. The same car driving through (6 m/s) is not on the lane and brakes nobody."""
    from planner._prediction import IDM_DEFAULTS, YIELD_REACH, predict_idm

    env, state = _intersection_state()
    net = state.road.network
    approach, arc = ("o1", "ir1", 0), ("ir1", "il2", 0)
    lane = net.get_lane(approach)
    xy = lane.position(lane.length - 6.0, 0.0)
    follower = OtherVehicle(state=np.array([xy[0], xy[1], lane.heading_at(lane.length - 6.0), 8.75]), length=5.0,
                            width=2.0, lane_index=approach, target_lane_index=approach,
                            route=[approach, arc, ("il2", "o2", 0)], target_speed=10.0, idm=IDM_DEFAULTS)
    arc_lane = net.get_lane(arc)
    # beside the arc, 3.2 m off its centre line, on the oncoming left turn
    s_y, _ = arc_lane.local_coordinates(np.array([-1.6, -8.0]))
    off = arc_lane.position(s_y, 0.0) - np.array([-1.6, -8.0])
    assert 0.5 * arc_lane.width_at(s_y) + 1.0 < float(np.hypot(*off)) < 0.5 * arc_lane.width_at(s_y) + 1.0 + YIELD_REACH
    yielder = OtherVehicle(state=np.array([-1.6, -8.0, 1.48, yielder_speed]), length=5.0, width=2.0,
                           lane_index=("ir2", "il3", 0), target_lane_index=("ir2", "il3", 0),
                           route=[("ir2", "il3", 0), ("il3", "o3", 0)], target_speed=0.0 if brakes else 10.0,
                           idm=IDM_DEFAULTS)
    st = dataclasses.replace(state, others=[follower, yielder])
    times = np.arange(0.0, 4.01, 0.1)
    pred = predict_idm(st, times)
    free = predict_idm(st, times, next_leaders=False)
    assert float(np.min(free.speed_t[0])) > 8.7  # the current lane's leaders alone: it drives on
    if brakes:
        assert float(np.min(pred.speed_t[0])) < 4.0  # it stops for the yielding car once it takes the arc
    else:
        np.testing.assert_allclose(pred.speed_t[0], free.speed_t[0])
    env.close()


def test_intersection_seed_448_waits_for_the_car_that_brakes_behind_a_yield_release():
    """intersection-v0 seed 448: the ego went 0.3 s behind a left-turner from the west, which then braked in the
    junction for an oncoming left-turner released from yielding beside its arc; the ego stopped in the crossing and
    was hit from its own entry. With the yielding car counted on the arc, the ego waits at its line."""
    from mplib import bundled_library
    from sim import EpisodeRunner

    result = EpisodeRunner("intersection-v0", "primitives", bundled_library()).run(448)
    assert not result.metrics["crashed"], result.metrics["crash"]
    assert result.metrics["emergency_plans"] == 0


def test_intersection_seed_3526_stays_on_the_road_and_moves_only_as_it_travels():
    """intersection-v0 seed 3526 (found on seeds 3500-3549 with mplib 0.6.7's code): committed to its left turn, the
    ego found every edge along the route and braking in lane colliding with predicted crossing traffic (5.2 s), took
    the off-route fallback's straight lane (``keep_route=False``) and stopped in the junction centre. At 7.2 s the
    junction go plan, then not checked by highway-env's on-road rule at a junction (the curve candidate was), steered
    it back towards the turn's arc from standstill and off the road as highway-env judges it. mplib 0.6.8 checked the
    go plan with that rule, and the ego arrived, but only because a braking plan centred over time turned it 63
    degrees and slid it 1.16 m sideways in 0.4 s while it stood. Since mplib 0.6.12 plans centre over distance and,
    off the route's lane inside the junction, the way out along the ego's own lane is a candidate too: no collision,
    on the road, it arrives, and it never moves while standing."""
    from mplib import bundled_library
    from sim import EpisodeRunner
    from sim._evaluate import _arrived

    runner = EpisodeRunner("intersection-v0", "primitives", bundled_library())
    driver, planner = runner.driver, runner.planner
    driver.reset(seed=3526)
    planner.reset()
    crashed = offroad = False
    slides = []
    while driver.time < runner.limit - 1e-9:
        state = driver.world_state()
        plan = planner.plan(state)
        result = driver.follow(plan, runner.period)
        crashed |= result.crashed
        offroad |= result.offroad
        after = driver.world_state().ego
        held = plan[plan[:, 0] <= runner.period + 1e-9]
        if state.ego[3] < 0.05 and float(np.max(held[:, 4])) < 0.05:  # standing, and planned to stand
            turn = abs(float((after[2] - state.ego[2] + np.pi) % (2.0 * np.pi) - np.pi))
            slides.append((float(np.hypot(*(after[:2] - state.ego[:2]))), turn))
        if result.crashed or result.terminated or result.truncated:
            break
    assert not crashed and not offroad
    assert _arrived(driver, "intersection-v0")
    assert all(d < 1e-6 and turn < 1e-6 for d, turn in slides), slides


def test_approach_profile_slows_to_the_entry_then_accelerates():
    """The timed approach: speed falls at ``decel`` down to the floor while the centre is before ``s_front_entry``,
    then rises at ``accel`` up to the path's reference speed; arc lengths integrate the speeds (trapezoid)."""
    from planner._junction import APPROACH_FLOOR_MPS, approach_profile

    env, state = _intersection_state()
    path = _path(state)
    s_entry, s_exit = junction_span(state, path)
    s0 = path.s_ego
    t, s, v = approach_profile(path, s0, 9.0, s_entry - 2.5, s_exit + 5.0, 1.5, 3.0, 0.2, 12.0)
    np.testing.assert_allclose(np.diff(s), 0.5 * (v[1:] + v[:-1]) * 0.2, atol=1e-12)
    before = s[:-1] < s_entry - 2.5
    dv = np.diff(v)
    assert np.all(dv[before] <= 1e-12) and np.all(dv[before] >= -1.5 * 0.2 - 1e-12)
    assert v[np.argmax(~before)] >= APPROACH_FLOOR_MPS - 1e-12
    assert np.all(dv[~before] <= 3.0 * 0.2 + 1e-12) and v[-1] > v[np.argmax(~before)]
    assert s[-1] >= s_exit + 5.0 and t[-1] < 12.0
    # from below the floor the ego does not slow down further
    _, _, v_slow = approach_profile(path, s0, 1.2, s_entry - 2.5, s_exit + 5.0, 1.5, 3.0, 0.2, 12.0)
    assert v_slow.min() >= 1.2 - 1e-12
    # from standstill the speed rises at accel, not in one jump to the 1 m/s floor
    _, _, v_stop = approach_profile(path, s0, 0.0, s_entry - 2.5, s_exit + 5.0, 1.5, 3.0, 0.2, 12.0)
    assert np.all(np.diff(v_stop) <= 3.0 * 0.2 + 1e-12) and v_stop[1] == pytest.approx(0.6)
    # above the path's reference speed (10 m/s here) it comes down at accel, not in one step (intersection-v0 seed
    # 39: 11.2 m/s to 10 in 0.1 s, an 11.6 m/s² frame)
    assert float(path.speed_at(s0)) == pytest.approx(10.0)
    _, _, v_fast = approach_profile(path, s0, 11.2, s_entry - 2.5, s_exit + 5.0, 0.5, 3.0, 0.1, 12.0)
    assert np.all(np.diff(v_fast) >= -3.0 * 0.1 - 1e-12)
    np.testing.assert_allclose(v_fast[1:5], [10.9, 10.6, 10.3, 10.0], atol=1e-12)
    env.close()


def test_closed_gate_offers_a_timed_approach_that_lets_the_crossing_car_pass_first():
    """A priority car that reaches the crossing when the ego's go profile would: the gate is closed, and a timed
    approach (slowing at one of ``APPROACH_DECELS``) that reaches the line after the car has passed passes the same
    gap test, and it is the gentlest such deceleration of the grid. Without approach decelerations none is reported."""
    from planner._junction import APPROACH_DECELS

    env, state = _intersection_state()
    path = _path(state)
    s_entry, _ = junction_span(state, path)
    lane_index = ("o1", "ir1", 0)
    lane = state.road.network.get_lane(lane_index)
    t_ego = (s_entry - path.s_ego) / max(float(state.ego[3]), 1.0)

    def gate_with_car_at(s_other, decels):
        car = _car_on(state, lane_index, s_other, 8.0, CROSSING_ROUTE)
        return junction_gate(dataclasses.replace(state, others=[car]), path, gap_s=0.3, accel=3.0, margin=0.3,
                             emergency_decel=6.0, approach_decels=decels)

    gate = gate_with_car_at(lane.length - 8.0 * t_ego, APPROACH_DECELS)
    assert gate is not None and not gate.is_open and gate.approach_decel in APPROACH_DECELS
    # the gentlest one: every gentler deceleration of the grid still conflicts
    for d in APPROACH_DECELS[: APPROACH_DECELS.index(gate.approach_decel)]:
        assert np.isnan(gate_with_car_at(lane.length - 8.0 * t_ego, (d,)).approach_decel)
    assert np.isnan(gate_with_car_at(lane.length - 8.0 * t_ego, ()).approach_decel)
    env.close()


def test_intersection_seed_12_arrives_with_the_timed_approach_of_the_preset():
    """intersection-v0 seed 12, one of the three of seeds 0-49 the timed approach gained (12, 25, 27; none lost):
    with the gate's go profile alone the ego stops at its line for the crossing traffic and starts again from
    standstill too late; slowing down to reach the line as the gap opens, it arrives. No collision either way."""
    from mplib import bundled_library
    from sim import EpisodeRunner

    preset = PlannerConfig.for_env("intersection-v0")
    assert preset.junction_timed_approach
    timed = EpisodeRunner("intersection-v0", "primitives", bundled_library(), config=preset).run(12).metrics
    plain = EpisodeRunner("intersection-v0", "primitives", bundled_library(),
                          config=dataclasses.replace(preset, junction_timed_approach=False)).run(12).metrics
    assert not timed["crashed"] and not plain["crashed"]
    assert timed["arrived"] and not plain["arrived"]


@pytest.mark.parametrize("seed", [0, 1, 5])
def test_gate_predictions_on_the_whole_grid_slice_to_those_on_a_prefix(seed):
    """The timed approaches share their road users' predictions, made once on the gate's whole time grid and sliced
    to each profile's length: a slice must be the prediction on the shorter grid, for every road user of a real
    intersection scene (turning, straight-on, standing), to rounding."""
    from planner._junction import _hypotheses

    env, state = _intersection_state(seed)
    env.close()
    t_all = np.arange(61) * 0.2  # the gate's 12 s grid
    checked = 0
    for other in state.others:
        whole = _hypotheses(state.road.network, other, t_all, 0.3, 1.0, None, state.dt_sim)
        for k in (5, 23, 40):
            prefix = _hypotheses(state.road.network, other, t_all[:k], 0.3, 1.0, None, state.dt_sim)
            assert len(prefix) == len(whole)
            for (xy_w, h_w, s_w), (xy_p, h_p, s_p) in zip(whole, prefix, strict=True):
                np.testing.assert_allclose(xy_w[:k], xy_p, rtol=0.0, atol=1e-9)
                np.testing.assert_allclose(h_w[:k], h_p, rtol=0.0, atol=1e-12)
                assert s_w == s_p
                checked += 1
    assert checked >= 6


def test_braking_for_a_closed_gate_stops_at_the_entry_when_the_stop_line_is_out_of_reach(toy):
    """intersection-v0 seed 5148 (unseen): the ego 0.7 m short of the junction entry at 2.5 m/s when the gate
    closed needed 6.25 m/s² to stop by the stop line, more than ``emergency_decel``, and the braking plan fell back
    to 2 m/s² and rolled it into the junction. It must stop its front by the entry, the gate's own commitment
    boundary, when ``emergency_decel`` can."""
    from planner._junction import can_stop_before_entry
    from planner._search import braking_plan, build_context

    env, state = _intersection_state()
    path = _path(state)
    s_entry, _ = junction_span(state, path)
    half = 0.5 * state.ego_length
    s_ego = s_entry - half - 0.6
    xy = [float(np.interp(s_ego, path.s, path.points[:, c])) for c in (0, 1)]
    ego = np.array([*xy, float(path.heading_at(np.array([s_ego]))[0]), 2.5])
    lane_index = ("o1", "ir1", 0)
    lane = state.road.network.get_lane(lane_index)
    crossing = _car_on(state, lane_index, lane.length - 12.0, 8.0, CROSSING_ROUTE)
    scene = dataclasses.replace(state, ego=ego, others=[crossing])
    cfg = PlannerConfig.for_env("intersection-v0")
    ctx = build_context(scene, cfg, cfg.horizon_s + cfg.dt)
    assert ctx.gate is not None and not ctx.gate.is_open
    entry_room = ctx.gate.s_entry - half - ctx.path.s_ego
    assert entry_room == pytest.approx(0.6, abs=0.05)
    assert 2.5**2 / (2.0 * (ctx.stop_s - ctx.path.s_ego)) > cfg.emergency_decel  # the stop line is out of reach
    assert can_stop_before_entry(scene, ctx.gate.s_entry, ctx.path.s_ego, cfg.emergency_decel)
    plan = braking_plan(ctx, cfg)
    assert plan is not None and plan[-1, 4] == 0.0
    s_plan, _ = ctx.path.project(plan[:, 1:3])
    assert float(np.max(s_plan)) + half <= ctx.gate.s_entry + 0.02  # the front stops by the entry
    assert float(np.max(np.abs(np.diff(plan[:, 4])))) / cfg.dt <= cfg.emergency_decel + 1e-6
    env.close()


@pytest.mark.parametrize("turn, exempt", [("il3", False), ("il1", True), (None, True)])
def test_a_follower_that_branches_off_at_the_ego_entry_is_not_exempt(turn, exempt):
    """intersection-v0 seed 5148 at ``spawn_probability`` 0.8 (unseen): the ego stood inside the junction at the fork,
    behind a slow car on its left turn, and a right-turner from its own entry lane clipped its rear at 7.7 m/s. As
    a follower on the lane before the ego's it was exempt from the collision check (followers brake for the ego),
    but highway-env's IDM sees only cars on its own lane's geometry, and its lane had branched off. Planted: the ego
    standing 3 m into its left turn (``ir0 -> il1``), a car 6 m before the entry at 8 m/s. Turning right it stays
    checked, in the search and in the check of plans out of the junction; going the ego's way, or without a route,
    it is exempt as before."""
    from planner._search import _ahead_only, build_context

    env, state = _intersection_state()
    network = state.road.network
    turn_lane = network.get_lane(("ir0", "il1", 0))
    pos = turn_lane.position(3.0, 0.0)
    ego = np.array([pos[0], pos[1], turn_lane.heading_at(3.0), 0.0])
    entry = ("o0", "ir0", 0)
    route = None if turn is None else [entry, ("ir0", turn, None), (turn, "o" + turn[-1], None)]
    follower = _car_on(state, entry, network.get_lane(entry).length - 6.0, 8.0, route)
    scene = dataclasses.replace(state, ego=ego, ego_lane_index=("ir0", "il1", 0), others=[follower])
    cfg = PlannerConfig.for_env("intersection-v0")
    ctx = build_context(scene, cfg, cfg.horizon_s + cfg.dt)
    assert bool(ctx.exempt_follower[0]) is exempt
    assert bool(ctx.branching[0]) is not exempt
    assert bool(_ahead_only(ctx).exempt_follower[0]) is exempt
    env.close()


def test_intersection_seed_5148_at_spawn_08_has_no_collision_at_the_fork():
    """Closed loop for the planted scene above: intersection-v0 seed 5148 at ``spawn_probability`` 0.8 (unseen, found
    in mplib 0.6.11) collided at the fork with 0.6.10's and 0.6.11's code. With the right-turner checked, the ego
    stops short of its sweep, and the right-turner slows behind it (to 0.4 m/s)."""
    from mplib import bundled_library
    from sim import EpisodeRunner

    metrics = EpisodeRunner("intersection-v0", "primitives", bundled_library(),
                            env_config={"spawn_probability": 0.8}).run(5148).metrics
    assert not metrics["crashed"], metrics["crash"]
    assert not metrics["offroad"]


@pytest.mark.parametrize(("seed", "env_config"), [(192, None), (554, None), (16080, {"spawn_probability": 0.9})])
def test_the_ego_backs_away_from_a_wreck_sliding_at_it(seed, env_config):
    """The wreck kind that backing away avoids (mplib 0.6.21, ``planner._search.reverse_escape``): two other cars
    crash on the road out beside the ego's entry lane, and a wreck slides on towards the ego standing at its line
    (192, found in mplib 0.6.1; 554, mplib 0.6.2; 16080, unseen, mplib 0.6.20). The crash comes 1.3-3.7 s before the
    wreck would reach the ego, so the ego sees it and backs away in its lane; until mplib 0.6.20 the wreck hit it
    standing in all three. It still does not arrive: the wrecks block the junction."""
    from mplib import bundled_library
    from sim import EpisodeRunner

    metrics = EpisodeRunner("intersection-v0", "primitives", bundled_library(), env_config=env_config).run(seed).metrics
    assert not metrics["crashed"], metrics["crash"]
    assert not metrics["offroad"]
    assert metrics["acc_max"] <= PlannerConfig().emergency_decel + 1e-6


def test_the_ego_rolls_on_out_of_a_wreck_sliding_past_it():
    """intersection-v0 seed 31496 at ``spawn_probability`` 0.8 (unseen; mplib 0.6.27 collides, *other*): two other
    cars crash on the road out beside the ego's entry lane, and a wreck slides on along the ego's left side towards
    its rear corner, where backing meets it too. The ego rolls on a little in its lane (mplib 0.6.28,
    ``planner._search.forward_escape``; the planted scene is in tests/test_planner_safety.py) and the wreck stops
    beside it. It does not arrive: the wrecks block the junction."""
    from mplib import bundled_library
    from sim import EpisodeRunner

    metrics = EpisodeRunner("intersection-v0", "primitives", bundled_library(),
                            env_config={"spawn_probability": 0.8}).run(31496).metrics
    assert not metrics["crashed"], metrics["crash"]
    assert not metrics["offroad"]
    assert metrics["acc_max"] <= PlannerConfig().emergency_decel + 1e-6


@pytest.mark.parametrize("seed", [13026])
def test_intersection_wreck_sliding_into_the_waiting_ego_stays_the_open_kind(seed):
    """The open kind of collision (README, Open kinds of collision): a right-turner from the west and a straight-on
    car from the north collide on the road out beside the ego's entry lane, and the turner's wreck slides on into
    the ego standing at its line (13026, unseen, found in mplib 0.6.18). The crash comes 0.6 s before the wreck hits
    the ego, too late to back away from it once seen. Until it is fixed the episode may end so, and is marked as the
    known failure; it fails if the ego collides any other way: moving, or with a road user that had not crashed
    before."""
    from mplib import bundled_library
    from sim import EpisodeRunner

    metrics = EpisodeRunner("intersection-v0", "primitives", bundled_library()).run(seed).metrics
    assert not metrics["offroad"]
    if metrics["crashed"]:
        crash = metrics["crash"]
        assert metrics["collision_other"] and crash["partner_crashed_before"], crash
        assert crash["ego_speed_mps"] < 0.5, crash
        pytest.xfail(f"open: a wreck slid into the ego waiting at its line ({crash['partner_speed_mps']:.1f} m/s)")


@pytest.mark.parametrize(("seed", "env_config"), [(14107, None), (14192, None), (15577, {"spawn_probability": 0.8})])
def test_the_ego_does_not_stand_where_its_follower_cannot_see_it(seed, env_config):
    """intersection-v0 seeds 14107 and 14192 (unseen, the defaults): two wrecks blocked the ego's left turn, and it
    stood 5.0-5.2 m past the end of its entry lane, where highway-env's IDM on that lane no longer sees it (see
    ``planner._blind``); a car behind it, bound straight on (14192) or left (14107), sped up and ran into it. The plans
    that take the ego there are rejected now, and the junction's follow plan no longer follows a wreck into the
    crossing (14192). mplib 0.6.18 collides on both. 15577 (``spawn_probability`` 0.8, unseen) is the same with the
    ego's heading 1 rad off the entry lane and its rear on the lane's axis; mplib 0.6.19 collides there."""
    from mplib import bundled_library
    from sim import EpisodeRunner

    runner = EpisodeRunner("intersection-v0", "primitives", bundled_library(), env_config=env_config)
    result = runner.run(seed)
    runner.close()
    assert not result.metrics["crashed"], result.metrics["crash"]
