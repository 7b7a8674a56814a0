"""Safety by construction: RSS distances, IDM prediction, WorldState validation and regression scenes.

The regression scenes rebuild the three failure kinds of the issue on a highway-fast-v0 road: a braking leader,
a lane change into a short gap (cut-in), and a lane change that must be aborted. Each checks that the returned
plan passes the planner's own RSS check against its prediction, and the property test checks the same on
random scenes.
"""

from __future__ import annotations

import dataclasses
import math
import types
import warnings

import gymnasium as gym
import highway_env  # noqa: F401  (registers the envs)
import numpy as np
import pytest
from conftest import IDM, road_network
from conftest import car as _car
from conftest import scene as _scene
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mplib import bundled_library
from mplib.errors import ParameterError
from planner import PlannerConfig, PrimitivePlanner, WorldState
from planner._prediction import predict_constant_speed, predict_idm
from planner._safety import rss_safe_distance, stopping_distance
from planner._search import _plan_collides, build_context
from planner._world import OtherVehicle

warnings.filterwarnings("ignore", category=DeprecationWarning)

# exit-v0's preset until mplib 0.6.26: the plain defaults (one heading goal per primitive, a 4 s horizon of two
# edges). The exit-v0 seeds below were found and fixed under it, and pin it so that each still shows its own
# mechanism; the preset since mplib 0.6.27 passes them all (test_planner.py,
# test_the_exit_preset_passes_the_wreck_and_pile_seeds_of_earlier_releases).
EXIT_0626 = PlannerConfig()


@pytest.fixture(scope="module")
def library():
    return bundled_library()


def _passes_rss(state: WorldState, plan: np.ndarray, cfg: PlannerConfig) -> bool:
    t_max = cfg.horizon_s + 3.0 + cfg.dt
    ctx = build_context(state, cfg, t_max)
    return not _plan_collides(ctx, cfg, plan)


# --- the RSS distance ---------------------------------------------------------------------------
def test_rss_distance_analytic():
    # equal braking: only the response distance and the standstill gap remain
    d = rss_safe_distance(np.array(20.0), np.array(0.0), stopping_distance(np.array(20.0), 6.0), response_s=0.4,
                          rear_brake=6.0, min_gap=1.0)
    assert float(d) == pytest.approx(20.0 * 0.4 + 1.0)
    # Definition 1: v ρ + ½ a ρ² + (v + a ρ)² / (2 b_min) − v_f² / (2 b_max) + d0
    v, a, vf, rho, bmin, bmax = 30.0, 2.0, 20.0, 0.5, 5.0, 6.0
    expect = v * rho + 0.5 * a * rho**2 + (v + a * rho) ** 2 / (2 * bmin) - vf**2 / (2 * bmax) + 1.0
    d = rss_safe_distance(np.array(v), np.array(a), stopping_distance(np.array(vf), bmax), response_s=rho,
                          rear_brake=bmin, min_gap=1.0)
    assert float(d) == pytest.approx(expect)
    # a rear vehicle that stops within its response time: its stopping distance at its own deceleration
    d = rss_safe_distance(np.array(2.0), np.array(-8.0), np.array(0.0), response_s=0.4, rear_brake=5.0, min_gap=0.0)
    assert float(d) == pytest.approx(2.0**2 / 16.0)
    # never negative; crashed vehicles stop within v * 1 s
    assert float(rss_safe_distance(np.array(5.0), np.array(0.0), np.array(100.0), response_s=0.4,
                                   rear_brake=5.0, min_gap=1.0)) == pytest.approx(1.0)
    assert float(stopping_distance(np.array(30.0), 6.0, np.array(True))) == pytest.approx(30.0)


def test_scalar_rss_formulas_match_the_array_forms():
    """The compiled one-pair formulas of the interaction kernel give the array forms' values bit for bit."""
    from planner._safety import rss_safe_distance_one, stopping_distance_one

    rng = np.random.default_rng(0)
    v, a, d = rng.uniform(-2.0, 40.0, 500), rng.uniform(-9.0, 6.0, 500), rng.uniform(0.0, 80.0, 500)
    crashed = rng.random(500) < 0.3
    want = rss_safe_distance(v, a, d, response_s=0.4, rear_brake=5.0, min_gap=1.0)
    got = np.array([rss_safe_distance_one(x, y, z, 0.4, 5.0, 1.0) for x, y, z in zip(v, a, d, strict=True)])
    assert np.array_equal(got, want)
    want = stopping_distance(v, 6.0, crashed)
    got = np.array([stopping_distance_one(x, 6.0, bool(c)) for x, c in zip(v, crashed, strict=True)])
    assert np.array_equal(got, want)
    assert np.any(crashed & (v > 12.0)) and np.any(a * 0.4 + np.maximum(v, 0.0) < 0.0)  # both branches hit


# --- prediction -----------------------------------------------------------------------------------
def test_idm_prediction_brakes_behind_a_stopped_car(base_state):
    x0 = float(base_state.ego[0]) + 100.0
    follower = _car(x0, 1, 25.0)
    stopped = _car(x0 + 60.0, 1, 0.0, target_speed=0.0)
    state = _scene(base_state, (x0 - 200.0, 8.0, 0.0, 20.0), [follower, stopped])
    times = np.arange(0, 8.01, 0.1)
    idm = predict_idm(state, times)
    cv = predict_constant_speed(state, times)
    gap = idm.xy[1, :, 0] - idm.xy[0, :, 0] - 5.0
    assert np.all(gap > 0.0), "IDM prediction runs into the stopped car"
    speed = idm.speed_t[0]
    stop = int(np.argmax(speed <= 0.0))  # it brakes to a stop, then backs up a little towards IDM's standstill gap
    assert stop > 0 and np.all(np.diff(speed[:stop + 1]) <= 1e-9) and abs(speed[-1]) < 0.5
    assert np.all(speed >= -1.0) and np.all(np.abs(np.diff(speed)) <= 6.0 * 0.1 + 1e-9)
    assert cv.xy[0, -1, 0] > idm.xy[1, -1, 0], "constant speed drives through it"
    # free road: the first step follows IDM's free-road term a (1 − (v / v0)^δ)
    free = _car(x0, 1, 20.0, target_speed=30.0)
    state = _scene(base_state, (x0 - 200.0, 8.0, 0.0, 20.0), [free])
    pred = predict_idm(state, np.array([0.0, 0.25]))
    assert pred.speed_t[0, 1] == pytest.approx(20.0 + 0.25 * 3.0 * (1 - (20.0 / 30.0) ** 4))


def _integrate_idm_arrays(v0, v_ego, lead, has, off, act, until, params, tgt, tgt_after, t_switch, sqrt_ab, is_idm,
                          crashed, n_q, step):
    """The array form of the IDM integration (mplib 0.5's loop body), the reference of the compiled loop; the target
    speeds switch to ``tgt_after`` from ``t_switch`` (mplib 0.6.14: the junction rules' next enforcement)."""
    n = v0.shape[0]
    acc_max, a_c, _, d0, t_w, delta = (c[:, None] for c in params.T)
    sqrt_ab, tgt_before, tgt_after = sqrt_ab[:, None], tgt[:, None], tgt_after[:, None]
    grid = np.arange(n_q + 1) * step
    dist_g, speed_g = np.zeros((n + 1, n_q + 1)), np.zeros((n + 1, n_q + 1))
    speed_g[n], dist_g[n] = v_ego, v_ego * grid
    speed_g[:n, 0] = v0
    for q in range(1, n_q + 1):
        v = speed_g[:n, q - 1:q]
        tgt = tgt_before if (q - 1) * step < t_switch - 1e-9 else tgt_after
        free = a_c * (1.0 - (np.maximum(v, 0.0) / tgt) ** delta)
        gap = off + dist_g[lead, q - 1] - dist_g[:n, q - 1:q]
        gap = np.where(np.abs(gap) < 1e-9, 1e-9, gap)
        d_star = d0 + v * t_w + v * (v - speed_g[lead, q - 1]) / (2.0 * sqrt_ab)
        live = has & (dist_g[:n, q - 1:q] >= act) & ((q - 1) * step < until)
        inter = np.where(live, free - a_c * (d_star / gap) ** 2, np.inf)
        inter_min = inter.min(axis=1, keepdims=True)
        acc = np.minimum(np.maximum(np.minimum(free, inter_min), -acc_max), acc_max)
        acc = np.where(crashed[:, None], -v, np.where(is_idm[:, None], acc, 0.0))
        d_new = dist_g[:n, q - 1:q] + v * step + 0.5 * acc * step**2
        v_new = v + acc * step
        # mplib 0.6.1: an IDM vehicle closer to its leader than its standstill gap backs up, as highway-env's do
        back = (is_idm & ~crashed)[:, None] & ((v < 0.0) | ((v_new < 0.0) & (inter_min < free)))
        speed_g[:n, q:q + 1] = np.where(back, np.maximum(v_new, -40.0), np.maximum(v_new, 0.0))
        dist_g[:n, q:q + 1] = np.where(back, d_new, np.maximum(d_new, dist_g[:n, q - 1:q]))
    return dist_g, speed_g


@pytest.mark.parametrize("seed", range(5))
def test_compiled_idm_integration_matches_the_array_form(seed):
    """Random road users with leaders (own, target and next lane), crashed, non-IDM and stopping ones, whose target
    speeds switch at a random step (seeds 1-4; seed 0 never switches).

    Same operations in the same order, so the two agree to rounding. Not bit for bit on every host: on an AVX-512
    CPU NumPy's SIMD ``power`` (the free-road term's ``** delta``) differs from the C library's ``pow``, which the
    compiled loop calls, in the last bit of about 5% of its results (seed 1 then differs by 3.6e-15 m/s)."""
    from planner._prediction import IDM_DEFAULTS, IDM_STEP, _integrate_idm

    rng = np.random.default_rng(seed)
    n, n_q = int(rng.integers(1, 25)), 24
    v0 = rng.uniform(0.0, 35.0, n)
    v0[rng.random(n) < 0.2] = 0.0
    lead = rng.integers(0, n + 1, (n, 3))
    has = rng.random((n, 3)) < 0.6
    lead = np.where(has, lead, n)
    off = np.where(has, rng.uniform(-3.0, 60.0, (n, 3)), 1.0)
    # the next lane's leader counts once the follower has travelled to its lane's end
    act = np.column_stack([np.full((n, 2), -np.inf), rng.uniform(0.0, 40.0, n)])
    until = np.column_stack([np.full((n, 2), np.inf), rng.uniform(0.0, 8.0, n)])  # ... while the leader is on it
    params = np.tile(np.array(IDM_DEFAULTS), (n, 1)) * rng.uniform(0.7, 1.3, (n, 6))
    tgt = np.maximum(rng.uniform(0.0, 35.0, n), 1e-9)
    # from a random step on, a random fifth of them yield (target 1e-9) and the rest keep or change their target
    tgt_after = np.where(rng.random(n) < 0.2, 1e-9, np.where(rng.random(n) < 0.5, tgt, rng.uniform(1.0, 35.0, n)))
    t_switch = float(rng.integers(0, n_q)) * IDM_STEP if seed else np.inf
    sqrt_ab = np.sqrt(np.maximum(-params[:, 1] * params[:, 2], 1e-9))
    is_idm, crashed = rng.random(n) < 0.8, rng.random(n) < 0.1
    args = (v0, 22.0, lead, has, off, act, until, params, tgt, tgt_after, t_switch, sqrt_ab, is_idm, crashed, n_q,
            IDM_STEP)
    dist, speed = _integrate_idm(*args)
    ref_dist, ref_speed = _integrate_idm_arrays(*args)
    np.testing.assert_allclose(dist, ref_dist, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(speed, ref_speed, rtol=1e-12, atol=1e-12)
    # only a vehicle moving backwards (at the start or the end of a step) loses distance
    back = (speed[:, :-1] < 0.0) | (speed[:, 1:] < 0.0)
    assert np.all(speed >= -40.0) and np.all((np.diff(dist, axis=1) >= 0.0) | back)
    assert np.all(speed[:-1][~(is_idm & ~crashed)] >= 0.0)


def _use_idm_defaults(monkeypatch) -> None:
    """Put highway-env's own IDM values on the class (intersection-v0, built by other tests of this process,
    overwrites them)."""
    from highway_env.vehicle.behavior import IDMVehicle

    from planner._prediction import IDM_DEFAULTS

    for name, value in zip(("ACC_MAX", "COMFORT_ACC_MAX", "COMFORT_ACC_MIN", "DISTANCE_WANTED", "TIME_WANTED",
                            "DELTA"), IDM_DEFAULTS, strict=True):
        monkeypatch.setattr(IDMVehicle, name, value)


def _highway_with_idm_defaults(monkeypatch, env_id: str = "highway-fast-v0"):
    """A highway env with highway-env's own IDM values on the class, the ego stopped far behind, and its lane 1; the
    caller fills ``road.vehicles``."""
    _use_idm_defaults(monkeypatch)
    env = gym.make(env_id)
    env.reset(seed=0)
    road = env.unwrapped.road
    ego = env.unwrapped.vehicle
    ego.position, ego.speed = np.array([50.0, 0.0]), 0.0
    return env, road, ego, road.network.get_lane(("0", "1", 1))


def _simulate(env, vehicles, seconds: float, coordinate: int | None) -> tuple[np.ndarray, np.ndarray]:
    """highway-env's own simulation of ``vehicles`` at the env's frequency; times and the last vehicle's position
    ``coordinate`` (0: x, 1: y, None: both, shape (F, 2)) at every frame."""
    freq = int(env.unwrapped.config["simulation_frequency"])
    pick = slice(None) if coordinate is None else coordinate
    track = [np.array(vehicles[-1].position[pick], dtype=float)]
    for _ in range(int(round(seconds * freq))):
        for v in vehicles:
            v.act()
        for v in vehicles:
            v.step(1.0 / freq)
        track.append(np.array(vehicles[-1].position[pick], dtype=float))
    return np.arange(len(track)) / freq, np.array(track)


def test_idm_prediction_backs_up_a_squeezed_car_as_highway_env_does(monkeypatch):
    """highway-env's IDM vehicles do not stop at v = 0 (``Vehicle.MIN_SPEED`` = −40 m/s): one standing closer to its
    leader than IDM's standstill gap (10 m, centre to centre) backs up. A car that had cut in at low speed backed into
    the stopped ego at vehicles_density 2.5 (seed 141) and 3.0 (seed 317), found on seeds never used before; the
    prediction held it at 0. Here a car stands 7 m behind a stopped one, and highway-env's own simulation (15 Hz)
    is the reference."""
    from highway_env.vehicle.behavior import IDMVehicle

    env, road, ego, lane = _highway_with_idm_defaults(monkeypatch)
    front = IDMVehicle(road, lane.position(300.0, 0.0), 0.0, 0.0, target_speed=0.0)
    back = IDMVehicle(road, lane.position(293.0, 0.0), 0.0, 0.0, target_speed=20.0)
    for v in (front, back):
        v.enable_lane_change = False
    road.vehicles = [ego, front, back]
    state = WorldState.from_env(env)
    times = np.arange(0.0, 4.01, 0.1)
    pred = predict_idm(state, times)
    i = next(k for k, o in enumerate(state.others) if abs(float(o.state[0]) - 293.0) < 1e-6)
    t_sim, xs = _simulate(env, (front, back), 4.0, 0)
    at = np.array([1.0, 2.0, 3.0, 4.0])
    sim_x = np.interp(at, t_sim, xs)
    pred_x = np.interp(at, times, pred.xy[i, :, 0])
    assert 293.0 - sim_x[-1] > 3.0  # highway-env's car backs up 3.6 m, to about its standstill gap
    np.testing.assert_allclose(pred_x, sim_x, atol=0.6)
    assert float(np.min(pred.speed_t[i])) < -1.0
    env.close()


def test_a_crashed_car_is_predicted_to_slide_straight_on_as_highway_env_moves_it():
    """highway-env steers a crashed vehicle at 0 and brakes it with a = −v: it slides straight on along its heading.
    Two cars that crashed inside intersection-v0 slid towards the ego waiting at its entry (seed 192, seeds
    160-199), while the prediction turned them along their lane into the exit lane beside it."""
    from highway_env.vehicle.behavior import IDMVehicle

    env = gym.make("intersection-v0")
    env.reset(seed=0)
    road = env.unwrapped.road
    lane = road.network.get_lane(("ir1", "il0", 0))  # a turn: the lane curves away from the straight line
    car = IDMVehicle(road, lane.position(3.0, 0.0), float(lane.heading_at(3.0)), 6.0)
    car.crashed = True
    ego = env.unwrapped.vehicle
    ego.position = np.array([2.0, 60.0])
    road.vehicles = [ego, car]
    state = WorldState.from_env(env)
    i = next(k for k, o in enumerate(state.others) if o.crashed)
    times = np.arange(0.0, 2.01, 0.1)
    pred = predict_idm(state, times)
    freq = int(env.unwrapped.config["simulation_frequency"])
    start = car.position.copy()
    for _ in range(2 * freq):
        car.act()
        car.step(1.0 / freq)
    direction = np.array([np.cos(state.others[i].state[2]), np.sin(state.others[i].state[2])])
    moved = car.position - start
    assert np.hypot(*moved) > 4.0 and abs(moved @ np.array([-direction[1], direction[0]])) < 1e-6  # straight on
    np.testing.assert_allclose(pred.xy[i, -1], car.position, atol=0.5)
    lat = (pred.xy[i] - start) @ np.array([-direction[1], direction[0]])
    np.testing.assert_allclose(lat, 0.0, atol=1e-9)
    env.close()


def _ego_standing_short_of_its_entry(front_gap_m: float):
    """intersection-v0 with the ego standing on its entry lane, its front ``front_gap_m`` short of the lane's end;
    the road's vehicles are left to the caller."""
    env = gym.make("intersection-v0")
    env.reset(seed=0)
    road = env.unwrapped.road
    lane = road.network.get_lane(("o0", "ir0", 0))
    ego = env.unwrapped.vehicle
    s_ego = lane.length - front_gap_m - 0.5 * ego.LENGTH
    ego.position, ego.heading, ego.speed = lane.position(s_ego, 0.0), float(lane.heading_at(s_ego)), 0.0
    ego.lane_index, ego.lane = ("o0", "ir0", 0), lane
    return env, road, ego


def _wreck_before_the_waiting_ego(follower_gap_m: float | None = None, follower_speed: float = 0.0):
    """intersection-v0: the ego stands 3 m short of its entry lane's end, and a wreck slides at it head-on at 6 m/s
    from 9 m ahead (centre to centre), as the wrecks of the open kind did (seeds 192, 554, 16080). Optionally an IDM
    car follows in the ego's lane, ``follower_gap_m`` behind it (bumper to bumper), at ``follower_speed``."""
    from highway_env.vehicle.behavior import IDMVehicle

    env, road, ego = _ego_standing_short_of_its_entry(0.5)  # its centre 3 m short
    lane = ego.lane
    s_ego = float(lane.local_coordinates(ego.position)[0])
    wreck = IDMVehicle(road, lane.position(s_ego + 9.0, 0.0), ego.heading + math.pi, 6.0)
    wreck.crashed = True
    road.vehicles = [ego, wreck]
    if follower_gap_m is not None:
        s_f = s_ego - follower_gap_m - ego.LENGTH
        follower = IDMVehicle(road, lane.position(s_f, 0.0), ego.heading, follower_speed, target_speed=follower_speed,
                              route=[("o0", "ir0", 0)])
        follower.enable_lane_change = False
        road.vehicles.append(follower)
    return env, road, ego


def _plan_meets(env, road, ego, plan: np.ndarray, seconds: float = 4.0) -> list[bool]:
    """highway-env's own simulation (15 Hz) of the road users, the ego moved along ``plan`` (position, heading and
    speed, which the IDM cars read); per road user, whether its box ever overlaps the ego's."""
    from planner._collision import boxes_overlap

    others = [v for v in road.vehicles if v is not ego]
    freq = int(env.unwrapped.config["simulation_frequency"])
    met = [False] * len(others)
    for f in range(1, int(round(seconds * freq)) + 1):
        for v in others:
            v.act()
        for v in others:
            v.step(1.0 / freq)
        t = f / freq
        x, y, heading, speed = (float(np.interp(t, plan[:, 0], plan[:, c])) for c in range(1, 5))
        ego.position, ego.heading, ego.speed = np.array([x, y]), heading, speed
        for k, v in enumerate(others):
            met[k] |= bool(boxes_overlap(ego.position, ego.heading, np.array([ego.LENGTH, ego.WIDTH]) / 2, v.position,
                                         v.heading, np.array([v.LENGTH, v.WIDTH]) / 2))
    return met


@pytest.mark.parametrize(("v0", "back_m", "accel"),
                         [(0.0, 2.0, 2.0), (0.0, 8.0, 4.0), (1.5, 1.0, 6.0), (-2.0, 0.0, 4.0), (-1.0, 3.0, 2.0)])
def test_a_reverse_plan_backs_by_its_distance_and_stands(v0, back_m, accel):
    """``reverse_plan``: from rolling forward, standing or backing, it ends standing ``back_m`` behind where its speed
    turns negative (at once, for ``back_m`` 0 while backing), straight along the heading, within ``accel`` and the
    top reversing speed, and continuous in speed."""
    from planner._search import reverse_plan

    heading = 0.7
    state = types.SimpleNamespace(ego=np.array([10.0, 2.0, heading, v0]))  # reverse_plan reads the ego state only
    dt = 0.1
    plan = reverse_plan(state, accel=accel, back_m=back_m, max_speed=2.5, horizon_s=12.0, dt=dt)
    np.testing.assert_allclose(plan[0, 1:], [10.0, 2.0, heading, v0])
    assert plan[-1, 4] == 0.0 and float(plan[:, 4].min()) >= -2.5
    assert np.all(np.abs(np.diff(plan[:, 4])) <= accel * dt + 1e-9)
    along = (plan[:, 1:3] - plan[0, 1:3]) @ np.array([math.cos(heading), math.sin(heading)])
    np.testing.assert_allclose(np.hypot(*(plan[:, 1:3] - plan[0, 1:3]).T), np.abs(along), atol=1e-9)  # on the line
    np.testing.assert_allclose(plan[:, 3], heading)
    forward = max(v0, 0.0) ** 2 / (2.0 * accel)  # [m] rolled on before backing
    stop_back = max(-v0, 0.0) ** 2 / (2.0 * accel)  # [m] backing already: the shortest stop
    assert float(along[-1]) == pytest.approx(forward - max(back_m, stop_back), abs=0.02)


def test_the_ego_backs_away_from_a_wreck_that_would_hit_it_standing(library):
    """The open wreck kind (intersection-v0 seeds 192, 554, 16080 at spawn_probability 0.9): the slide of a wreck
    meets every stop, the standing one included. The emergency plan backs the ego away in its lane
    (``planner._search.reverse_escape``), and in highway-env's own simulation the wreck then misses it, where it
    hits the ego standing; with ``max_reverse_speed`` 0 the ego stands, as before."""
    from planner._search import REVERSE_BACK_M

    env, road, ego = _wreck_before_the_waiting_ego()
    state = WorldState.from_env(env)
    planner = PrimitivePlanner(library, PlannerConfig.for_env("intersection-v0"))
    plan = planner.plan(state)
    assert planner.info.emergency and planner.info.reverse
    assert float(plan[:, 4].min()) == pytest.approx(-PlannerConfig().max_reverse_speed)
    back = float(np.hypot(*(plan[-1, 1:3] - plan[0, 1:3])))
    assert back == pytest.approx(max(REVERSE_BACK_M)) and plan[-1, 4] == 0.0  # the farthest, to a stand (4.2 s)
    np.testing.assert_allclose(plan[:, 3], ego.heading)  # straight back, along its heading
    assert np.all(np.abs(np.diff(plan[:, 4])) <= 2.0 * 0.1 + 1e-9)  # at the gentlest acceleration, 2 m/s^2
    standing = PrimitivePlanner(library, PlannerConfig.for_env("intersection-v0").with_overrides(
        {"max_reverse_speed": 0.0})).plan(state)
    assert float(standing[:, 4].min()) >= 0.0
    assert _plan_meets(*_wreck_before_the_waiting_ego(), standing) == [True]
    assert _plan_meets(*_wreck_before_the_waiting_ego(), plan) == [False]
    env.close()


def _wreck_sliding_past_the_waiting_ego():
    """intersection-v0 seed 31496 at spawn_probability 0.8 (unseen), 6.8 s in: the ego stands with its front 0.9 m
    short of its entry lane's end, and a wreck slides at 6.4 m/s from ahead and to its left, out of the junction
    and along the road out beside the ego's lane, towards the ego's rear corner (positions, heading and speed as
    in the episode, relative to the ego). highway-env's crashed cars stop within ``v · 1 s``: this one came to rest
    2 cm into the ego's box."""
    from highway_env.vehicle.behavior import IDMVehicle

    env, road, ego = _ego_standing_short_of_its_entry(0.92)
    wreck = IDMVehicle(road, ego.position + np.array([-4.58, -3.89]), ego.heading + math.pi - 0.375, 6.43)
    wreck.crashed = True
    road.vehicles = [ego, wreck]
    return env, road, ego


def _wreck_sliding_up_behind_the_waiting_ego():
    """intersection-v0: the ego stands with its front 3 m short of its entry lane's end, and a wreck slides up behind
    it along its lane at 3.5 m/s from 8 m back (centre to centre). highway-env's crashed cars stop within
    ``v · 1 s``, so it comes to rest 4.5 m behind the ego's centre, in its body."""
    from highway_env.vehicle.behavior import IDMVehicle

    env, road, ego = _ego_standing_short_of_its_entry(3.0)
    s_ego = float(ego.lane.local_coordinates(ego.position)[0])
    wreck = IDMVehicle(road, ego.lane.position(s_ego - 8.0, 0.0), ego.heading, 3.5)
    wreck.crashed = True
    road.vehicles = [ego, wreck]
    return env, road, ego


@pytest.mark.parametrize("scene", [_wreck_sliding_past_the_waiting_ego, _wreck_sliding_up_behind_the_waiting_ego])
def test_the_ego_rolls_on_out_of_a_wreck_that_backing_would_meet(scene):
    """intersection-v0 seed 31496 at spawn_probability 0.8 (unseen, mplib 0.6.27 collides): a wreck slid on towards
    the rear of the ego standing at its line, where standing and backing both meet it. The emergency manoeuvre rolls
    the ego on a little along its lane (``planner._search.forward_escape``), its front at most 0.5 m past the lane's
    end, and stands; in highway-env's own simulation the wreck then misses it, where it hits the ego standing. With
    ``max_reverse_speed`` 0 (no escapes at walking pace) the ego stands, as before. The same for a wreck sliding up
    behind the ego in its own lane, which until mplib 0.6.28 was exempt from the box check as the ego's follower
    (followers brake for the ego; a wreck does not), so that standing counted as clear of it."""
    from planner._junction import ENTRY_TOLERANCE_M
    from planner._search import build_context, emergency_manoeuvre

    env, road, ego = scene()
    state = WorldState.from_env(env)
    lane = road.network.get_lane(("o0", "ir0", 0))
    cfg = PlannerConfig.for_env("intersection-v0")
    ctx = build_context(state, cfg, cfg.horizon_s + 4.0)
    assert not np.any(ctx.exempt_follower)
    plan, kind = emergency_manoeuvre(ctx, cfg)
    assert kind == "forward"
    along = (plan[:, 1:3] - plan[0, 1:3]) @ np.array([math.cos(ego.heading), math.sin(ego.heading)])
    assert float(along[-1]) > 0.0 and float(plan[:, 4].min()) >= 0.0 and plan[-1, 4] == 0.0
    np.testing.assert_allclose(plan[:, 3], ego.heading)  # straight on, along its heading
    s_front = float(lane.local_coordinates(plan[-1, 1:3])[0]) + 0.5 * ego.LENGTH
    assert s_front <= lane.length + ENTRY_TOLERANCE_M + 1e-6
    still = cfg.with_overrides({"max_reverse_speed": 0.0})
    standing, kind = emergency_manoeuvre(build_context(state, still, still.horizon_s + 4.0), still)
    assert kind == "fallback" and float(np.hypot(*(standing[-1, 1:3] - standing[0, 1:3]))) < 0.01
    assert _plan_meets(*scene(), standing) == [True]
    assert _plan_meets(*scene(), plan) == [False]
    env.close()


@pytest.mark.parametrize(("gap_m", "speed", "most_m"), [(10.0, 5.0, 3.0), (3.0, 0.0, 2.0), (1.0, 0.0, None)])
def test_backing_away_leaves_a_follower_its_rss_distance(library, gap_m, speed, most_m):
    """Backing away, the ego must leave each follower in its lane the RSS distance of a new follower (0.5 s response,
    4 m/s² braking, 1 m at standstill): 10 m behind at 5 m/s leaves 3.4 m of room, 3 m behind standing 2 m, 1 m
    behind none, and then the ego stands. Where it backs, highway-env's own IDM follower stops clear of it."""
    env, road, ego = _wreck_before_the_waiting_ego(gap_m, speed)
    state = WorldState.from_env(env)
    planner = PrimitivePlanner(library, PlannerConfig.for_env("intersection-v0"))
    plan = planner.plan(state)
    back = float(np.hypot(*(plan[-1, 1:3] - plan[0, 1:3])))
    if most_m is None:
        assert not planner.info.reverse and float(plan[:, 4].min()) >= 0.0
    else:
        assert planner.info.reverse and back == pytest.approx(most_m)
        assert _plan_meets(env, road, ego, plan) == [False, False]
    env.close()


@pytest.mark.parametrize(("density", "seed"), [(2.5, 141), (3.0, 317), (3.0, 1128), (3.0, 13232)])
def test_a_car_backing_up_in_a_jam_does_not_hit_the_stopped_ego(density, seed):
    """The closed-loop collisions of dense traffic on unseen seeds (see the tests above): the ego stopped in the
    queue and a car ahead of it, squeezed in, backed into it (141, 317). With the reversal predicted the ego stops
    farther back. In 1128 the car backed up while changing lanes, and the prediction moved it out of the ego's lane
    at the usual rate, so the ego crept on into it. In 13232 (mplib 0.6.18) a car in the next lane backed out of a
    lane change at up to 4.3 m/s and, as highway-env's bicycle does in reverse, veered across into the ego's lane,
    45° to it; held sideways in the prediction, it hit the ego braking to a stop beside it (ego-caused by the rule)."""
    from sim import EpisodeRunner

    runner = EpisodeRunner("highway-fast-v0", "primitives", bundled_library(), max_episode_s=14.0,
                           env_config={"vehicles_density": density})
    result = runner.run(seed)
    runner.close()
    assert not result.metrics["crashed"], result.metrics["crash"]


@pytest.mark.parametrize("v0", [-4.0, -1.2, 0.0, 0.5])
def test_a_slow_car_changing_lanes_moves_sideways_no_faster_than_highway_env_lets_it(monkeypatch, v0):
    """A car that crawls, stands or backs up in a jam hardly leaves its lane: its sideways motion is bounded by its
    travel. The prediction decayed the offset to the target lane with a 1 s time constant whatever the speed, and
    cleared the ego's lane 1 s early (highway-fast-v0, vehicles_density 3.0, seed 1128, unseen: a car backing up
    while changing lanes). Backing up, highway-env's controller and bicycle move the car away from the lane it steers
    for (here 1.1 m the other way at -4 m/s), which the prediction held sideways until mplib 0.6.18 (seed 13232 at
    3.0, unseen: such a car veered into the ego standing in the next lane). Reference: highway-env's own simulation
    of the car (the env's 5 Hz)."""
    from highway_env.vehicle.behavior import IDMVehicle

    env, road, ego, lane = _highway_with_idm_defaults(monkeypatch)
    car = IDMVehicle(road, lane.position(200.0, 0.0), 0.0, v0, target_speed=max(v0, 0.0) + 1.0)
    car.enable_lane_change = False
    car.target_lane_index = ("0", "1", 2)  # 4 m to the side
    road.vehicles = [ego, car]
    state = WorldState.from_env(env)
    times = np.arange(0.0, 3.01, 0.1)
    pred = predict_idm(state, times)
    t_sim, ys = _simulate(env, (car,), 3.0, 1)
    at = np.array([0.5, 1.0, 2.0, 3.0])
    sim_y = np.interp(at, t_sim, ys)
    pred_y = np.interp(at, times, pred.xy[0, :, 1])
    np.testing.assert_allclose(pred_y, sim_y, atol=0.6)
    if v0 < 0.0:  # backing up: frame by frame, including the move away from the target lane
        err = np.abs(np.interp(t_sim, times, pred.xy[0, :, 1]) - ys)
        assert np.max(err) < 0.1, np.max(err)
        assert np.min(ys) < 3.9 and np.min(pred.xy[0, :, 1]) < 3.9  # it does move away first, and is predicted to
    v = np.abs(pred.speed_t[0])
    reach = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * np.diff(times))])  # travel, either way [m]
    assert np.all(np.abs(pred.xy[0, :, 1] - 4.0) <= reach + 0.1)
    env.close()


@pytest.mark.parametrize("env_id", ["highway-fast-v0", "highway-v0"])
@pytest.mark.parametrize("v0", [8.0, 15.0, 25.0])
def test_a_lane_change_at_speed_is_predicted_as_highway_env_drives_it(monkeypatch, env_id, v0):
    """The prediction integrates highway-env's lane controller and kinematic bicycle with the env's own frame (5 Hz in
    highway-fast-v0, 15 Hz in highway-v0), so a lane change, from its start or half a second in, is where
    highway-env puts it. mplib 0.6.4's 1 s exponential decay of the offset lagged it by up to 0.9 m (at 25 m/s the
    change is 90% done in 1 s), and its position along the lane ignored the distance spent moving sideways."""
    from highway_env.vehicle.behavior import IDMVehicle

    env, road, ego, lane = _highway_with_idm_defaults(monkeypatch, env_id)
    freq = int(env.unwrapped.config["simulation_frequency"])
    times = np.arange(0.0, 3.01, 0.1)
    for frames_in in (0, freq // 2):
        car = IDMVehicle(road, lane.position(200.0, 0.0), 0.0, v0, target_speed=v0)
        car.enable_lane_change = False
        car.target_lane_index = ("0", "1", 2)  # 4 m to the left
        road.vehicles = [ego, car]
        _simulate(env, (car,), frames_in / freq, 1)
        state = WorldState.from_env(env)
        pred = predict_idm(state, times)
        old = predict_idm(state, times, tau_lateral=1.0)
        t_sim, xy = _simulate(env, (car,), 3.0, None)
        y_err = np.abs(np.interp(t_sim, times, pred.xy[0, :, 1]) - xy[:, 1])
        x_err = np.abs(np.interp(t_sim, times, pred.xy[0, :, 0]) - xy[:, 0])
        assert np.max(y_err) < 0.05, (frames_in, np.max(y_err))
        assert np.max(x_err) < 0.25, (frames_in, np.max(x_err))  # what is left: IDM's speed on its 0.25 s grid
        if frames_in == 0:
            assert np.max(np.abs(np.interp(t_sim, times, old.xy[0, :, 1]) - xy[:, 1])) > 0.5
    env.close()


@pytest.mark.parametrize("seed", range(12))
def test_compiled_interaction_check_matches_the_array_form(seed):
    """Collisions, TTC cost and minimum TTC of random edges against random road users: with and without RSS,
    oncoming checks, follower allowances, crashed road users and speed profiles."""
    from interaction_reference import interaction_terms_arrays

    from planner._costs import interaction_terms
    from planner._safety import RSSParams

    rng = np.random.default_rng(seed)
    b, n, n_other, k = int(rng.integers(1, 40)), 21, int(rng.integers(1, 9)), 45
    dt = 0.1
    t = np.arange(n) * dt
    heading = rng.normal(0.0, 0.15, (b, 1)) + rng.normal(0.0, 0.02, (b, n)).cumsum(axis=1)
    speed = np.maximum(rng.uniform(0.0, 30.0, (b, 1)) + rng.normal(0.0, 0.3, (b, n)).cumsum(axis=1), 0.0)
    x = np.cumsum(speed * np.cos(heading) * dt, axis=1)
    y = rng.uniform(-4.0, 4.0, (b, 1)) + np.cumsum(speed * np.sin(heading) * dt, axis=1)
    traj = np.stack([np.broadcast_to(t, (b, n)), x, y, heading, speed], axis=-1)
    valid = np.arange(n)[None, :] < rng.integers(3, n + 1, b)[:, None]
    k_index = np.minimum(rng.integers(0, 4, (b, 1)) + np.arange(n)[None, :], k - 1)
    o_v = rng.uniform(0.0, 30.0, n_other)
    o_h = np.repeat(rng.choice([0.0, np.pi, 0.1, -0.2], n_other)[:, None] + rng.normal(0.0, 0.05, (n_other, 1)), k,
                    axis=1)
    start = np.column_stack([rng.uniform(-40.0, 80.0, n_other), rng.choice([-4.0, 0.0, 4.0], n_other)])
    tk = np.arange(k) * dt
    pred_xy = start[:, None, :] + (o_v[:, None] * tk)[..., None] * np.stack([np.cos(o_h), np.sin(o_h)], axis=-1)
    half = np.column_stack([rng.uniform(2.0, 3.0, n_other), rng.uniform(0.8, 1.1, n_other)])
    exempt = rng.random((b, n_other, n)) < 0.1
    speed_t = np.maximum(o_v[:, None] - rng.uniform(0.0, 6.0, (n_other, 1)) * tk, 0.0) if seed % 3 else None
    crashed = rng.random(n_other) < 0.2 if seed % 2 else None
    allow = rng.uniform(0.0, 5.0, n_other) if seed % 4 < 2 else None
    rss = None if seed % 5 == 4 else RSSParams(0.4, 5.0, 6.0, 0.5, 4.0, 6.0, 1.0, 1.5, oncoming=seed % 2 == 0)
    kw = dict(margin_long=1.0, margin_lat=0.3, margin_growth=0.3, dt=dt, ttc_margin_s=2.0, headway_s=0.6,
              pred_speed_t=speed_t, pred_crashed=crashed, rss=rss, rss_allow=allow,
              margin_pass=0.1 if seed % 3 != 1 else 0.0)
    args = (traj, valid, k_index, pred_xy, o_h, o_v, half, np.array([2.5, 1.0]), exempt)
    got = interaction_terms(*args, **kw)
    want = interaction_terms_arrays(*args, **kw)
    # bit-identical where numpy's sin / cos / hypot are libm's (this project's box); numpy's SIMD versions on other
    # CPUs may differ in the last bit, hence the tolerance on the costs
    assert np.array_equal(got[0], want[0])
    np.testing.assert_allclose(got[1], want[1], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(got[2], want[2], rtol=1e-12, atol=1e-12)
    # a subset of the edges gets exactly its rows of the whole batch's result (the pre-filters see every edge)
    rows = np.flatnonzero(rng.random(b) < 0.5)
    part = interaction_terms(*args[:-1], exempt[rows], **kw, rows=rows)
    for g, p in zip(got, part, strict=True):
        assert np.array_equal(g[rows], p)
    if seed == 0:
        assert np.any(want[0]) and not np.all(want[0]), "the scene should have both colliding and free edges"


def _crossing(heading, x0, ox0, v_ego=12.0, v_other=12.0, n=21, k=45, dt=0.1):
    """An edge at constant heading and speed from (x0, -8) and a road user along +x from (ox0, 0)."""
    t = np.arange(n) * dt
    traj = np.stack([t, x0 + v_ego * math.cos(heading) * t, -8.0 + v_ego * math.sin(heading) * t,
                     np.full(n, heading), np.full(n, v_ego)], axis=-1)[None]
    tk = np.arange(k) * dt
    pred_xy = np.stack([ox0 + v_other * tk, np.zeros(k)], axis=-1)[None]
    return traj, pred_xy


def _raw_contact(traj, pred_xy, v_ego, v_other, dt=0.1):
    """Whether the two 5 m x 2 m boxes touch at any time on a 0.005 s grid (both move in straight lines)."""
    from planner._collision import boxes_overlap

    tf = np.arange(0.0, (traj.shape[1] - 1) * dt + 1e-9, 0.005)
    h = float(traj[0, 0, 3])
    ego = traj[0, 0, 1:3] + v_ego * np.outer(tf, [math.cos(h), math.sin(h)])
    other = pred_xy[0, 0] + v_other * np.outer(tf, [1.0, 0.0])
    return bool(np.any(boxes_overlap(ego, np.full(tf.size, h), np.array([2.5, 1.0]), other, np.zeros(tf.size),
                                     np.array([2.5, 1.0]))))


def _check(traj, pred_xy, v_other, dt=0.1):
    from planner._costs import interaction_terms

    n, k = traj.shape[1], pred_xy.shape[1]
    return bool(interaction_terms(traj, np.ones((1, n), dtype=bool), np.arange(n)[None], pred_xy, np.zeros((1, k)),
                                  np.array([v_other]), np.array([[2.5, 1.0]]), np.array([2.5, 1.0]),
                                  np.zeros((1, 1, n), dtype=bool), margin_long=1.0, margin_lat=0.3,
                                  margin_growth=0.3, dt=dt, ttc_margin_s=2.0, headway_s=0.6)[0][0])


def test_box_check_sees_a_crossing_contact_between_its_checked_samples():
    """The box test looks at every second 0.1 s sample. A car crossing at 12 m/s clips the corner of an edge at
    12 m/s for 0.03 s between two of them, where the margins (1.0 m along, 0.3 m across) do not reach: the check
    missed it until mplib 0.6.13. The boxes are now inflated by the relative motion over half the time between
    checked samples where that is larger than the margin (found at the intersection: seed 6025 with 6.0 m/s² curve
    speeds, a clip of the inflated boxes between samples)."""
    from planner._collision import boxes_overlap

    traj, pred_xy = _crossing(1.5, 0.0, -14.0)
    assert _raw_contact(traj, pred_xy, 12.0, 12.0)
    even = np.arange(0, traj.shape[1], 2)
    half_margin = np.stack([2.5 + 1.0 + 0.3 * even * 0.1, np.full(even.size, 1.3)], axis=-1)
    assert not np.any(boxes_overlap(traj[0, even, 1:3], traj[0, even, 3], np.array([2.5, 1.0]), pred_xy[0, even],
                                    np.zeros(even.size), half_margin)), "the margins alone miss it"
    assert _check(traj, pred_xy, 12.0)


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(heading=st.floats(0.2, math.pi - 0.2), x0=st.floats(-6.0, 6.0), ox0=st.floats(-30.0, 5.0),
       v_ego=st.floats(0.0, 20.0), v_other=st.floats(0.0, 20.0))
def test_box_check_misses_no_contact_of_straight_line_motion(heading, x0, ox0, v_ego, v_other):
    """Whenever the two boxes touch at some time within the edge (straight lines, constant speeds), the check says
    the edge collides, whatever falls between its checked samples."""
    traj, pred_xy = _crossing(heading, x0, ox0, v_ego, v_other)
    if _raw_contact(traj, pred_xy, v_ego, v_other):
        assert _check(traj, pred_xy, v_other)


def _parallel(v_ego, v_other, heading_other, x_other, y_other, margin_pass, n=41, k=45, dt=0.1):
    """Whether an edge along +x from the origin at ``v_ego`` collides with a road user at constant speed and heading
    from (``x_other``, ``y_other``), both 5 m x 2 m, under the passing margin ``margin_pass`` [s]."""
    from planner._costs import interaction_terms

    t = np.arange(n) * dt
    traj = np.stack([t, v_ego * t, np.zeros(n), np.zeros(n), np.full(n, v_ego)], axis=-1)[None]
    tk = np.arange(k) * dt
    pred_xy = np.stack([x_other + v_other * math.cos(heading_other) * tk,
                        y_other + v_other * math.sin(heading_other) * tk], axis=-1)[None]
    return bool(interaction_terms(traj, np.ones((1, n), dtype=bool), np.arange(n)[None], pred_xy,
                                  np.full((1, k), heading_other), np.array([v_other]), np.array([[2.5, 1.0]]),
                                  np.array([2.5, 1.0]), np.zeros((1, 1, n), dtype=bool), margin_long=1.0,
                                  margin_lat=0.3, margin_growth=0.3, dt=dt, ttc_margin_s=2.0, headway_s=0.6,
                                  margin_pass=margin_pass)[0][0])


def test_passing_margin_grows_with_the_speed_difference_to_a_slower_car_alongside():
    """Passing a car in the next lane at 15 m/s more, with 0.9 m between the bodies, the edge is beside it 0.5–0.9 s
    on (it starts 10 m behind). The lateral margin 0.3 m + 0.1 s × 15 m/s, ramped in over the first second (1.05–
    1.65 m there), rejects it; the plain 0.3 m margin does not. It applies to a car the ego passes, driving its way,
    and to nobody else: not to an oncoming car, not to a faster car passing the ego."""
    slower = dict(v_ego=20.0, v_other=5.0, heading_other=0.0, x_other=10.0, y_other=2.9)
    assert not _parallel(**slower, margin_pass=0.0)
    assert _parallel(**slower, margin_pass=0.1)
    assert not _parallel(**(slower | {"y_other": 2.0 + 0.3 + 0.1 * 15.0 + 0.05}), margin_pass=0.1)
    # oncoming at 5 m/s (closing at 25 m/s), alongside 0.4 s on
    assert not _parallel(v_ego=20.0, v_other=5.0, heading_other=math.pi, x_other=10.0, y_other=2.9, margin_pass=0.1)
    # a faster car passing the ego, alongside 0.67 s on
    assert not _parallel(v_ego=5.0, v_other=20.0, heading_other=0.0, x_other=-10.0, y_other=2.9, margin_pass=0.1)
    # alongside at the decision: the margin starts at the plain 0.3 m, so an ego already close can still move away
    assert not _parallel(v_ego=20.0, v_other=5.0, heading_other=0.0, x_other=0.0, y_other=3.0, margin_pass=0.1)


def _passing_the_exit_queue(library, offset: float, margin_pass: float):
    """exit-v0 with ``lanes_count`` 3: the ego at 21 m/s in lane 1, ``offset`` m right of its centre (towards the
    exit), beside a queue at 5 m/s in lane 2. Returns the plan, its PlanInfo, and the smallest clearance to the cars
    alongside less 0.3 m + 0.1 s × the speed difference, as predicted, over the samples from 1.2 s on (the margin's
    1 s ramp and one spacing of the checked samples)."""
    from highway_env.vehicle.behavior import IDMVehicle

    env = gym.make("exit-v0", config={"lanes_count": 3})
    env.reset(seed=0)
    road, ego = env.unwrapped.road, env.unwrapped.vehicle
    lane = road.network.get_lane(("0", "1", 1))
    ego.position, ego.heading, ego.speed = lane.position(250.0, offset), 0.0, 21.0
    ego.lane_index, ego.lane = ("0", "1", 1), lane
    road.vehicles = [ego]
    for x in (236.0, 250.0, 264.0, 278.0, 292.0, 306.0):
        car = IDMVehicle(road, road.network.get_lane(("0", "1", 2)).position(x, 0.0), 0.0, 5.0, target_speed=5.0)
        car.enable_lane_change = False
        road.vehicles.append(car)
    state = WorldState.from_env(env)
    env.close()
    cfg = dataclasses.replace(EXIT_0626, margin_pass=margin_pass)
    planner = PrimitivePlanner(library, cfg)
    plan = planner.plan(state)
    pred = build_context(state, cfg, float(plan[-1, 0])).prediction
    worst = np.inf
    for t, x, y, _, v in plan[plan[:, 0] >= 1.2 - 1e-9]:
        k = int(np.argmin(np.abs(pred.times - t)))
        beside = np.abs(pred.xy[:, k, 0] - x) < 0.5 * (pred.length + state.ego_length)
        gap = np.abs(pred.xy[beside, k, 1] - y) - 0.5 * (pred.width[beside] + state.ego_width)
        need = 0.3 + 0.1 * np.maximum(v - pred.speed_t[beside, k], 0.0)
        worst = min(worst, float(np.min(gap - need, initial=np.inf)))
    return plan, planner.info, worst


@pytest.mark.parametrize("offset", [0.0, 1.0])
def test_passing_a_slow_exit_queue_the_ego_keeps_a_margin_that_grows_with_the_speed_difference(library, offset):
    """The route cost pulls an ego bound for the exit within its lane towards the exit queue beside it. With the
    plain 0.3 m lateral margin its plan passes the queue at 21–24 m/s, 0.66–0.89 m from the queue's bodies, where a
    car pushed out of the queue by a crash in it, or moving over, hits it (exit-v0 ``lanes_count`` 3, unseen: 14712,
    19136, and 17447 with three heading goals). With the passing margin (``margin_pass`` 0.1 s), from the lane's
    centre the search's plan keeps it (to within 0.06 m: the check looks at every second sample, and the margin
    changes by up to 0.04 m between two as the ego slows); from 1 m right of the centre no edge can move away in
    time, and the gentlest in-lane braking takes the ego back to its lane's centre and slows it down."""
    plain_plan, plain_info, plain = _passing_the_exit_queue(library, offset, 0.0)
    assert not plain_info.braking and plain < -0.3, plain  # without the margin the plan hugs the queue
    plan, info, kept = _passing_the_exit_queue(library, offset, 0.1)
    assert not info.emergency
    if offset == 0.0:
        assert not info.braking and kept >= -0.06, kept
        assert float(plan[-1, 4]) > 15.0  # it passes the queue, slower, and does not stop beside it
    else:
        assert info.braking
        assert abs(float(plan[-1, 2]) - 4.0) < 0.1  # lane 1's centre line is y = 4 m
        assert 10.0 < float(plan[-1, 4]) < float(plain_plan[-1, 4]) - 5.0


def test_rss_bound_covers_an_edge_accelerating_towards_a_standing_leader():
    """An edge accelerating at 5 m/s² reaches 25 m/s with a standing car 80 m (bumper to bumper) ahead in lane.
    RSS needs 84.3 m: the ego keeps accelerating for its 0.4 s response, then brakes at 5 m/s² from 27 m/s.
    mplib 0.5's pre-selection bound left out that acceleration (83.7 m between centres, here 85 m), so the pair
    went unchecked and the edge passed."""
    from interaction_reference import interaction_terms_arrays

    from planner._costs import interaction_terms
    from planner._safety import RSSParams

    dt, n = 0.1, 11
    t = np.arange(n) * dt
    v = 20.0 + 5.0 * t
    x = 20.0 * t + 2.5 * t**2
    traj = np.stack([t, x, np.zeros(n), np.zeros(n), v], axis=-1)[None]
    lead_x = x[-1] + 85.0  # centre distance: 80 m bumper gap plus two half-lengths of 2.5 m
    k = 20
    pred_xy = np.tile([lead_x, 0.0], (1, k, 1))
    rss = RSSParams(0.4, 5.0, 6.0, 0.5, 4.0, 6.0, 1.0, 1.5)
    need = float(rss_safe_distance(np.array(25.0), np.array(5.0), np.array(0.0), response_s=0.4, rear_brake=5.0,
                                   min_gap=1.0))
    assert need == pytest.approx(84.3, abs=0.05) and need > 80.0
    args = (traj, np.ones((1, n), dtype=bool), np.arange(n)[None], pred_xy, np.zeros((1, k)), np.zeros(1),
            np.array([[2.5, 1.0]]), np.array([2.5, 1.0]), np.zeros((1, 1, n), dtype=bool))
    kw = dict(margin_long=1.0, margin_lat=0.3, margin_growth=0.3, dt=dt, ttc_margin_s=2.0, headway_s=0.6,
              pred_speed_t=np.zeros((1, k)), rss=rss)
    assert interaction_terms(*args, **kw)[0][0], "the RSS violation must be found"
    assert not interaction_terms_arrays(*args, **kw, bounds="0.5")[0][0], "mplib 0.5 missed it"
    assert interaction_terms_arrays(*args, **kw)[0][0]
    far = (traj, *args[1:3], pred_xy + np.array([10.0, 0.0]), *args[4:])  # 90 m: safe under both
    assert not interaction_terms(*far, **kw)[0][0]


# --- WorldState validation ----------------------------------------------------------------------
@pytest.mark.parametrize("ego, field", [((np.nan, 4.0, 0.0, 20.0), "x"), ((100.0, 4.0, np.nan, 20.0), "theta"),
                                        ((100.0, 4.0, 0.0, np.inf), "v"), ((100.0, 4.0, 0.0, 1e6), "v")])
def test_plan_rejects_non_finite_ego(base_state, library, ego, field):
    state = dataclasses.replace(base_state, ego=np.array(ego))
    with pytest.raises(ParameterError, match=f"WorldState.ego {field}"):
        PrimitivePlanner(library, PlannerConfig()).plan(state)


def test_plan_rejects_non_finite_other(base_state, library):
    bad = dataclasses.replace(base_state.others[0], state=np.array([np.nan, 0.0, 0.0, 20.0]))
    state = dataclasses.replace(base_state, others=[bad, *base_state.others[1:]])
    with pytest.raises(ParameterError, match=r"WorldState.others\[0\]"):
        PrimitivePlanner(library).plan(state)


# --- regression scenes --------------------------------------------------------------------------
def test_braking_leader(base_state, library):
    """A leader 30 m ahead braking to a stop: constant-speed prediction without RSS sees no danger."""
    x = float(base_state.ego[0])
    leader = _car(x + 30.0, 1, 20.0, target_speed=0.0)  # IDM target 0: it brakes at up to 6 m/s^2
    left, right = _car(x + 2.0, 0, 26.0), _car(x + 2.0, 2, 26.0)  # both neighbour lanes taken
    state = _scene(base_state, (x, 4.0, 0.0, 26.0), [leader, left, right])
    cfg = PlannerConfig.for_env("highway-fast-v0")
    planner = PrimitivePlanner(library, cfg)
    plan = planner.plan(state)
    assert _passes_rss(state, plan, cfg) or planner.info.emergency
    assert plan[10, 4] < 26.0 - 3.0  # braking within the first second
    # against the leader's worst case (6 m/s^2 from now on), the plan, then 5 m/s^2 braking, stays behind
    t = plan[:, 0]
    lead_x = x + 30.0 + np.where(t < 20 / 6, 20 * t - 3 * t**2, 20**2 / 12)
    assert np.all(lead_x - plan[:, 1] - 5.0 > 0.0)


def test_cut_in_into_a_short_gap_is_refused(base_state, library):
    """A slow leader ahead, and a gap in the next lane that is short to its follower: stay in lane."""
    x = float(base_state.ego[0])
    slow = _car(x + 70.0, 1, 20.0)  # beyond the RSS distance (58 m) at t = 0
    gap_leader, gap_follower = _car(x + 12.0, 0, 25.0), _car(x - 9.0, 0, 30.0)
    blocked = _car(x + 1.0, 2, 28.0)
    state = _scene(base_state, (x, 4.0, 0.0, 28.0), [slow, gap_leader, gap_follower, blocked])
    cfg = PlannerConfig.for_env("highway-fast-v0")
    plan = PrimitivePlanner(library, cfg).plan(state)
    assert np.all(plan[:, 2] > 2.0), "the plan enters the short gap in lane 0"
    assert _passes_rss(state, plan, cfg)
    # the same scene without RSS and with constant-speed prediction takes the gap (what used to happen)
    loose = cfg.with_overrides({"rss": False, "prediction": "constant_speed"})
    assert not _passes_rss(state, PrimitivePlanner(library, loose).plan(state), cfg)


def test_aborted_lane_change(base_state, library):
    """Half-way into lane 0 when a fast car closes in there from behind: the plan stays safe to both lanes."""
    x = float(base_state.ego[0])
    closing = _car(x - 14.0, 0, 33.0)
    leader = _car(x + 40.0, 1, 24.0)
    state = _scene(base_state, (x, 2.2, -0.08, 25.0), [closing, leader])
    cfg = PlannerConfig.for_env("highway-fast-v0")
    planner = PrimitivePlanner(library, cfg)
    plan = planner.plan(state)
    assert _passes_rss(state, plan, cfg) or planner.info.emergency
    assert plan[-1, 2] > 3.0, "the plan does not abort the lane change in front of the closing car"
    # and the closing car (constant speed, it brakes only once the ego is on its lane) never reaches the ego
    cx = x - 14.0 + 33.0 * plan[:, 0]
    beside = plan[:, 2] < 2.0 + 0.3  # boxes overlap laterally (half widths 1 m each, 0.3 m margin)
    assert np.all(~beside | (plan[:, 1] - cx > 5.0))


# --- property: every returned plan passes the safe-distance check against its prediction -------------
scene = st.tuples(
    st.floats(10.0, 30.0),  # ego speed
    st.sampled_from([0, 1, 2]),  # ego lane
    st.lists(st.tuples(st.floats(-60.0, 90.0), st.sampled_from([0, 1, 2]), st.floats(0.0, 30.0),
                       st.floats(0.0, 30.0)), min_size=0, max_size=6),
)


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(scene)
def test_every_returned_plan_passes_the_rss_check(base_state, library, params):
    v, lane, cars = params
    x = float(base_state.ego[0])
    others = [_car(x + dx, ln, vo, target_speed=tv) for dx, ln, vo, tv in cars
              if abs(dx) > 6.0 or ln != lane]  # no car overlapping the ego at t = 0
    state = _scene(base_state, (x, 4.0 * lane, 0.0, v), others)
    cfg = PlannerConfig.for_env("highway-fast-v0")
    planner = PrimitivePlanner(library, cfg)
    plan = planner.plan(state)
    assert plan.shape[1] == 5 and np.all(np.isfinite(plan))
    if not planner.info.emergency:  # search and braking plans are checked; the last resort is the hardest braking
        assert _passes_rss(state, plan, cfg)
    else:
        decel = -float((plan[1, 4] - plan[0, 4]) / (plan[1, 0] - plan[0, 0])) if v > 0 else cfg.emergency_decel
        assert decel == pytest.approx(cfg.emergency_decel) or decel == pytest.approx(cfg.max_brake)
        np.testing.assert_allclose(plan[:, 4], np.maximum(v - decel * plan[:, 0], 0.0), atol=1e-9)
    acc = np.diff(plan[:, 4]) / np.diff(plan[:, 0])
    limit = cfg.max_brake if planner.info.emergency else cfg.emergency_decel
    assert np.all(acc <= cfg.max_accel + 1e-6) and np.all(acc >= -limit - 1e-6)


def test_oncoming_traffic_in_the_overtaking_lane(library):
    """two-way-v0: in the other carriageway's lane with an oncoming car, the plan returns to its own lane."""
    env = gym.make("two-way-v0")
    env.reset(seed=0)
    base = WorldState.from_env(env)
    x = 200.0
    oncoming = OtherVehicle(state=np.array([x + 150.0, 0.0, np.pi, 20.0]), length=5.0, width=2.0,
                            lane_index=("b", "a", 0), target_lane_index=("b", "a", 0), route=None,
                            target_speed=20.0, idm=IDM)
    state = dataclasses.replace(base, ego=np.array([x, 0.0, 0.0, 20.0]), ego_lane_index=("a", "b", 0),
                                others=[oncoming], route=None)
    cfg = PlannerConfig.for_env("two-way-v0")
    planner = PrimitivePlanner(library, cfg)
    plan = planner.plan(state)
    assert _passes_rss(state, plan, cfg) or planner.info.emergency
    # it leaves the shared lane or slows down: the oncoming car closes at 40 m/s from 150 m
    assert plan[-1, 2] > 2.0 or plan[-1, 4] < 20.0 - 2.0
    # without the check the same scene keeps going (sanity of the test)
    loose = PrimitivePlanner(library, cfg.with_overrides({"rss": False})).plan(state)
    assert not _passes_rss(state, loose, cfg)
    env.close()


def _boxed_in_behind(base_state, library, gap_m, front_speed):
    """The ego at 25 m/s in the middle lane, ``gap_m`` (centre to centre) behind a car braking at IDM's limit
    (target speed 0: clipped at -ACC_MAX = -6 m/s²), both neighbour lanes taken beside it; the highway-fast-v0
    preset plans once. Returns the state, config, planner, plan and the context without RSS (boxes only)."""
    x = float(base_state.ego[0])
    front = _car(x + gap_m, 1, front_speed, target_speed=0.0)
    side = [_car(x + 1.0, 0, 25.0), _car(x + 1.0, 2, 25.0)]
    state = _scene(base_state, (x, 4.0, 0.0, 25.0), [front, *side])
    cfg = PlannerConfig.for_env("highway-fast-v0")
    planner = PrimitivePlanner(library, cfg)
    plan = planner.plan(state)
    ctx = dataclasses.replace(build_context(state, cfg, cfg.horizon_s + cfg.dt), rss=None)
    return state, cfg, planner, plan, ctx


def test_spawn_behind_a_car_braking_at_the_idm_limit(base_state, library):
    """highway-fast-v0 @2.5 seeds 15/16/30: the ego starts at 25 m/s 8.5 m behind a 22 m/s car that already brakes
    at 6 m/s² (IDM's limit). No checked plan passes; braking at 6 m/s² still hits it, so the fallback brakes at
    the vehicle's limit (max_brake) and stays clear of the predicted car."""
    state, cfg, planner, plan, ctx = _boxed_in_behind(base_state, library, 8.5, 22.0)
    assert planner.info.emergency
    assert float(plan[0, 4] - plan[1, 4]) / cfg.dt == pytest.approx(cfg.max_brake)
    assert not _plan_collides(ctx, cfg, plan), "the hardest braking still hits the predicted leader"
    soft = cfg.with_overrides({"max_brake": cfg.emergency_decel})
    soft_plan = PrimitivePlanner(library, soft).plan(state)
    assert _plan_collides(ctx, soft, soft_plan), "the scene does not need the vehicle's braking limit"


def test_when_every_braking_plan_hits_the_fallback_brakes_at_the_vehicle_limit(base_state, library):
    """A car 6 m ahead, 10 m/s slower and braking at IDM's limit: braking at 6 m/s² and at 9 m/s² both reach its
    predicted box, and the fallback takes the harder one, the later and slower contact (mplib 0.6.1 kept 6 m/s²)."""
    _, cfg, planner, plan, ctx = _boxed_in_behind(base_state, library, 6.0, 15.0)
    assert planner.info.emergency
    assert _plan_collides(ctx, cfg, plan), "the scene is meant to be unavoidable"
    assert float(plan[0, 4] - plan[1, 4]) / cfg.dt == pytest.approx(cfg.max_brake)


def test_a_spawn_that_only_the_vehicle_limit_avoids():
    """highway-fast-v0 @2.5 seed 525 (seeds 500-539, unseen): the ego starts at 25 m/s 3.3 m (bumper to bumper)
    behind a 21 m/s car, which then brakes at about 3.8 m/s². Both in-lane braking plans hit its prediction, and the
    softer one was kept: contact after 1.2 s at 6 m/s². At the vehicle's 9 m/s² it stays clear."""
    from mplib import bundled_library
    from sim import EpisodeRunner

    runner = EpisodeRunner("highway-fast-v0", "primitives", bundled_library(), env_config={"vehicles_density": 2.5},
                           max_episode_s=6.0)
    try:
        m = runner.run(525).metrics
    finally:
        runner.close()
    assert not m["crashed"], m["crash"]
    assert m["emergency_plans"] >= 1  # the fallback did the work


def test_a_follower_on_the_previous_road_segment_is_a_follower(library):
    """exit-v0 seed 20: the lanes of consecutive road segments share their numbers, and a car behind the ego in its
    lane but still on the previous segment was not taken for a follower. Its prediction does not react to the ego,
    so every in-lane braking plan "hit" it: when the leader slowed, the ego found no plan, stopped dead at
    ``emergency_decel`` in a moving lane and was rear-ended. It is a follower like one on the ego's segment."""
    from planner._search import braking_plan

    env = gym.make("exit-v0")
    env.reset(seed=0)
    base = WorldState.from_env(env)
    env.close()
    follower = _car(387.0, 2, 16.0, lanes=("0", "1"))
    other_lane = _car(395.0, 3, 14.0, lanes=("0", "1"))
    leader = _car(436.0, 2, 16.0, target_speed=8.0, lanes=("1", "2"))  # slowing down
    state = _scene(base, (420.0, 8.0, 0.0, 16.5), [follower, other_lane, leader])
    assert state.ego_lane_index == ("1", "2", 2)
    cfg = EXIT_0626
    ctx = build_context(state, cfg, cfg.horizon_s + cfg.dt)
    assert ctx.exempt_follower.tolist() == [True, False, False]
    assert braking_plan(ctx, cfg) is not None
    not_exempt = dataclasses.replace(ctx, exempt_follower=np.zeros(3, dtype=bool))
    assert braking_plan(not_exempt, cfg) is None, "the scene does not need the follower rule"
    planner = PrimitivePlanner(library, cfg)
    planner.plan(state)
    assert not planner.info.emergency


def test_a_follower_before_an_s_bend_is_a_follower():
    """racetrack-v0 seed 926 (seeds 900-929, unseen): the ego entered the S-bend's second curve with a car 10 m
    behind it on the first. Measured in the ego's lane, whose curvature has the other sign, that car was neither
    along nor inside it, so it was not recognised as a follower (which brakes for the ego). Every slowing plan then
    ran into its prediction, the search was left with plans too fast for the curve, and the ego made an emergency
    stop in front of it and was rear-ended. A car on the lane that runs into the ego's, along it and behind the ego,
    is now a follower; two-way-v0's oncoming lane, which also ends where the ego's starts, is not."""
    from mplib import bundled_library
    from planner._search import _follows_into
    from sim._evaluate import EpisodeRunner

    net = road_network("racetrack-v0")
    before, ego_lane = net.get_lane(("d", "e", 1)), net.get_lane(("e", "f", 1))
    behind = before.position(before.length - 10.0, 0.0)
    heading = float(before.heading_at(before.length - 10.0))
    assert _follows_into(before, ego_lane, behind, heading, 2.0)
    assert not _follows_into(before, ego_lane, behind, heading + np.pi, 2.0)  # driving the other way
    assert not _follows_into(before, ego_lane, before.position(before.length - 1.0, 0.0), heading, -5.0)  # ahead
    assert not _follows_into(before, net.get_lane(("e", "f", 0)), behind, heading, 2.0)  # runs into lane 0 elsewhere
    net = road_network("two-way-v0")
    oncoming, ego_lane = net.get_lane(("b", "a", 0)), net.get_lane(("a", "b", 0))
    at = oncoming.position(oncoming.length - 10.0, 0.0)
    assert not _follows_into(oncoming, ego_lane, at, float(oncoming.heading_at(0.0)), 2.0)

    runner = EpisodeRunner("racetrack-v0", "primitives", bundled_library(), env_config={"duration": 30})
    try:
        m = runner.run(926).metrics
    finally:
        runner.close()
    assert not m["crashed"] and not m["offroad"] and m["emergency_plans"] == 0


@pytest.mark.parametrize("toward_ego", [False, True])
def test_a_car_changing_lanes_is_an_rss_leader_only_where_its_lane_change_takes_it(base_state, toward_ego):
    """highway-v0 seed 6 at 1.2 s: the ego at 30 m/s in its lane, a 19 m/s car 11 m ahead a lane over, halfway
    through a lane change *away* from the ego, its body turned 0.24 rad off the lane. Taking its heading for the
    direction of its lane put the ego inside that lane (its centre line drawn back along the heading passes 2.5 m from
    the ego): every plan broke RSS to it and the ego braked at 6 m/s² for nothing. The RSS frame is now its lane's
    direction (``Prediction.frame``). Turned the other way, the same car cuts into the ego's lane, and there it is
    the ego's leader: the plan must slow down."""
    from dataclasses import replace

    sign = -1.0 if toward_ego else 1.0
    y = 4.0 + sign * 1.25  # lane 1's centre is at 4 m; it changes to lane 0 (toward) or lane 2 (away)
    other = replace(_car(111.2, 1, 19.3), state=np.array([111.2, y, sign * 0.236, 19.3]),
                    target_lane_index=("0", "1", 0 if toward_ego else 2))
    state = _scene(base_state, (100.0, 0.0, 0.0, 30.0), [other])  # the ego in lane 0
    cfg = PlannerConfig.for_env("highway-fast-v0")
    planner = PrimitivePlanner(bundled_library(), cfg)
    plan = planner.plan(state)
    pred = predict_idm(state, np.arange(0.0, 4.01, 0.1))
    assert pred.frame is not None and abs(float(pred.frame[0, 0])) < 1e-12  # the lane's direction
    assert abs(float(pred.heading[0, 0]) - sign * 0.236) < 1e-9  # the box stays turned as the car's body is
    speed_2s = float(np.interp(2.0, plan[:, 0], plan[:, 4]))
    if toward_ego:  # it comes into the ego's lane 11 m ahead at 11 m/s less: brake
        assert speed_2s < 25.0
    else:  # it leaves lane 1, and the ego's lane 0 was never its lane: keep going
        assert not planner.info.emergency
        assert speed_2s > 28.0


def _two_lane_segments(branch: float | None = None):
    """Lane a -> b (0..100 m) and its continuation b -> c (to 300 m), both at 10 m/s, and, for ``branch`` [rad], a lane
    b -> d leaving b at that angle; the ego stands far behind at x = 5 m. Returns the network, the road and the ego."""
    from highway_env.road.lane import StraightLane
    from highway_env.road.road import Road, RoadNetwork
    from highway_env.vehicle.behavior import IDMVehicle

    net = RoadNetwork()
    net.add_lane("a", "b", StraightLane([0.0, 0.0], [100.0, 0.0], speed_limit=10.0))
    net.add_lane("b", "c", StraightLane([100.0, 0.0], [300.0, 0.0], speed_limit=10.0))
    if branch is not None:
        net.add_lane("b", "d", StraightLane([100.0, 0.0], [100.0 + 200.0 * np.cos(branch), 200.0 * np.sin(branch)],
                                            speed_limit=10.0))
    road = Road(network=net, np_random=np.random.default_rng(0))
    return net, road, IDMVehicle(road, [5.0, 0.0], 0.0, 0.0, target_speed=0.0)


def _next_lane_scene(road, ego, car, other):
    """Put the three vehicles on the road (no lane changes); the snapshot, the 4 s prediction grid and ``car``'s row."""
    for v in (ego, car, other):
        v.enable_lane_change = False
    road.vehicles = [ego, car, other]
    state = WorldState.from_vehicles(road, ego, time=0.0, dt_sim=1 / 15)
    i = next(k for k, o in enumerate(state.others) if abs(float(o.state[0]) - float(car.position[0])) < 1e-6)
    return state, np.arange(0.0, 4.01, 0.1), i


def _simulated_x(road, car, times: np.ndarray) -> np.ndarray:
    """``car``'s x in highway-env's own simulation of the whole road at 15 Hz, at ``times``."""
    frames = int(round(float(times[-1]) * 15))
    track = [car.position[0]]
    for _ in range(frames):
        road.act()
        road.step(1 / 15)
        track.append(car.position[0])
    return np.interp(times, np.arange(frames + 1) / 15, np.array(track))


@pytest.mark.parametrize("gap_m", [12.0, 20.0])
def test_a_car_brakes_for_a_stopped_car_on_the_next_lane_once_it_gets_there_as_highway_env_does(monkeypatch, gap_m):
    """highway-env's IDM looks for its leader on its current lane only: a car 20 m before its lane's end does not see a
    car standing on the next lane of its route until it takes that lane as its target, then brakes hard. The
    prediction kept it at its speed and drove it into the standing car (on the roundabout's short ring lanes, the
    longitudinal error p95 at 2.8 s of road users neither turning nor changing lanes was 3.9 m; 1.8 m with the next
    lane's leaders). Two straight lane segments, highway-env's own simulation at 15 Hz as the reference (within 1 m
    over 4 s; mplib 0.6.6: 10 m and more)."""
    from highway_env.vehicle.behavior import IDMVehicle

    _use_idm_defaults(monkeypatch)
    net, road, ego = _two_lane_segments()
    car = IDMVehicle(road, [80.0, 0.0], 0.0, 10.0, target_speed=10.0, route=[("a", "b", 0), ("b", "c", 0)])
    stopped = IDMVehicle(road, [100.0 + gap_m, 0.0], 0.0, 0.0, target_speed=0.0, route=[("b", "c", 0)])
    state, times, i = _next_lane_scene(road, ego, car, stopped)
    pred = predict_idm(state, times)
    old = predict_idm(state, times, next_leaders=False)
    sim_x = _simulated_x(road, car, times)
    # it brakes only once it takes the next lane as its target (2.5 m before the end): until then, both
    # predictions are its free run
    np.testing.assert_allclose(pred.xy[i, times <= 1.7, 0], old.xy[i, times <= 1.7, 0], atol=1e-9)
    assert float(sim_x[-1]) < 100.0 + gap_m - 4.0  # highway-env's car stops behind the standing one
    np.testing.assert_allclose(pred.xy[i, :, 0], sim_x, atol=1.0)
    assert float(old.xy[i, -1, 0]) >= 100.0 + gap_m - 1e-6  # the current-lane leader alone drives it into the car


def test_a_car_on_the_next_lane_that_turns_off_it_is_a_leader_only_while_it_is_there(monkeypatch):
    """A car creeping onto a branch that leaves the next lane at 0.3 rad is on that lane (within its half width plus
    1 m) for its first 1.5 s: highway-env's car brakes for it once it takes the next lane as its target, then drives
    on. Taking it for the leader over the whole horizon would hold the follower behind a 1.5 m/s car for 4 s; its
    constant-speed prediction bounds the time it is one (``_next_leaders``' ``until``)."""
    from highway_env.vehicle.behavior import IDMVehicle

    import planner._prediction as prediction_module

    _use_idm_defaults(monkeypatch)
    ang = 0.3
    net, road, ego = _two_lane_segments(branch=ang)
    car = IDMVehicle(road, [92.0, 0.0], 0.0, 10.0, target_speed=10.0, route=[("a", "b", 0), ("b", "c", 0)])
    turner = IDMVehicle(road, net.get_lane(("b", "d", 0)).position(8.0, 0.0), ang, 1.5, target_speed=1.5,
                        route=[("b", "d", 0)])
    state, times, i = _next_lane_scene(road, ego, car, turner)
    pred = predict_idm(state, times)
    old = predict_idm(state, times, next_leaders=False)
    found = prediction_module._next_leaders

    def unbounded(*args):
        leader, offset, switch, until = found(*args)
        return leader, offset, switch, np.full_like(until, np.inf)

    monkeypatch.setattr(prediction_module, "_next_leaders", unbounded)
    held = predict_idm(state, times)
    sim_x = _simulated_x(road, car, times)
    assert np.max(np.abs(pred.xy[i, :, 0] - sim_x)) < 2.5
    assert float(np.min(pred.speed_t[i])) < 7.0 and float(pred.speed_t[i, -1]) > 9.0  # brakes, then drives on
    assert np.max(np.abs(old.xy[i, :, 0] - sim_x)) > 5.0  # no braking at all
    assert np.max(np.abs(held.xy[i, :, 0] - sim_x)) > 5.0  # held behind the turner for the whole horizon


def test_wreck_zone_widens_a_car_running_into_a_wreck_and_the_wreck():
    """Planted prediction, exit-v0's 0.2 s frame: a car closing at 10 m/s on a wreck 10 m ahead in its lane touches it
    within the horizon, where the penetration along the lane (one frame's closing, up to two frames: 4 m) exceeds
    the 2 m of overlap across it, so highway-env may push them apart sideways: both get the sum of the half-widths
    (2 m) on each side. A car in the next lane that never touches it, and a wreck nobody reaches, keep their 2 m.
    Without a wreck the prediction is returned as it is; so it is at highway-env's 15 Hz frame, where 10 m/s
    closes only 0.67 m per frame and the push is along the lane; and so it is for two wrecks in line, one sliding
    into the other at 5 m/s (exit-v0 seed 8263), unless the wreck in front touches a third: then the overlap grows
    towards two frames' closing, and the pair is widened (seed 12053); so it is if a car not yet crashed runs into the
    back of the sliding one. A road user whose wider box would already overlap the ego's keeps its own, the overlap
    judged with the collision check's margins where they are given."""
    from planner._prediction import Prediction, widen_wreck_zone

    times = np.arange(0.0, 2.05, 0.1)
    k = times.shape[0]
    xy = np.zeros((4, k, 2))
    xy[0, :, 0] = 10.0 + 10.0 * times  # the striker: reaches the wreck's box after 0.5 s
    xy[1, :, 0] = 20.0  # the wreck it runs into
    xy[2, :, 0], xy[2, :, 1] = 10.0 + 10.0 * times, 4.0  # next lane, parallel
    xy[3, :, 0] = 200.0  # a wreck far ahead
    pred = Prediction(times=times, xy=xy, heading=np.zeros((4, k)), speed=np.array([10.0, 0.0, 10.0, 0.0]),
                      length=np.full(4, 5.0), width=np.full(4, 2.0), lane_index=[None] * 4,
                      crashed=np.array([False, True, False, True]))
    wide = widen_wreck_zone(pred, dt_sim=0.2)
    np.testing.assert_allclose(wide.width, [6.0, 6.0, 2.0, 2.0])
    assert widen_wreck_zone(pred, dt_sim=1.0 / 15.0) is pred, "10 m/s closes 0.67 m per 15 Hz frame: along the lane"
    calm = dataclasses.replace(pred, crashed=np.zeros(4, dtype=bool))
    assert widen_wreck_zone(calm, dt_sim=0.2) is calm
    far = dataclasses.replace(pred, xy=np.concatenate([xy[:1] - np.array([100.0, 0.0]), xy[1:]]))
    assert widen_wreck_zone(far, dt_sim=0.2) is far, "a wreck nobody touches keeps its box"
    # two wrecks in line and in contact, the one behind sliding at 5 m/s: 1 m per frame along the lane, 2 m across
    pile_xy = far.xy.copy()
    pile_xy[0, :, 0] = 15.0 + 5.0 * -np.expm1(-times)
    pile = dataclasses.replace(far, xy=pile_xy, crashed=np.array([True, True, False, True]),
                               speed_t=np.vstack([5.0 * np.exp(-times)] + [np.zeros(k)] * 3))
    assert widen_wreck_zone(pile, dt_sim=0.2) is pile
    # the same slide at 8 m/s: one frame's closing (1.6 m) is still short of the 2 m across, so the pair is pushed
    # apart along the lane; but if the wreck it slides into touches a third (row 3 moved up against it), highway-env
    # keeps only one impact per car and frame, the overlap left over grows towards two frames' closing, and the pair
    # goes across: both are widened; the third, standing against a standing wreck, is not (seed 12053)
    slide_xy = pile_xy.copy()
    slide_xy[0, :, 0] = 15.0 + 8.0 * -np.expm1(-times)
    slide = dataclasses.replace(pile, xy=slide_xy, speed_t=np.vstack([8.0 * np.exp(-times)] + [np.zeros(k)] * 3))
    assert widen_wreck_zone(slide, dt_sim=0.2) is slide
    in_pile_xy = slide_xy.copy()
    in_pile_xy[3, :, 0] = 24.9  # touching the wreck at 20 m from ahead
    in_pile = dataclasses.replace(slide, xy=in_pile_xy)
    np.testing.assert_allclose(widen_wreck_zone(in_pile, dt_sim=0.2).width, [6.0, 6.0, 2.0, 2.0])
    # so it is when the third is a car not yet crashed, running into the back of the sliding wreck at its speed (row
    # 2 moved into the lane behind it, overlapping it by 0.1 m; its own push is along the lane, so it keeps its box).
    # The code counts only the wrecks that the road user running in touches, but two wrecks make a pair both ways
    # round, and the car behind is counted on the sliding wreck as the wreck run into
    hit_xy = slide_xy.copy()
    hit_xy[2, :, 0], hit_xy[2, :, 1] = slide_xy[0, :, 0] - 4.9, 0.0
    hit = dataclasses.replace(slide, xy=hit_xy, speed_t=np.vstack([8.0 * np.exp(-times), np.zeros(k),
                                                                   8.0 * np.exp(-times), np.zeros(k)]))
    np.testing.assert_allclose(widen_wreck_zone(hit, dt_sim=0.2).width, [6.0, 6.0, 2.0, 2.0])
    # a car already beside the wreck, touching it: nothing is left to push it across (seed 3950)
    beside_xy = far.xy.copy()  # the striker out of the way
    beside_xy[2, :, 0], beside_xy[2, :, 1] = 20.0, 2.0  # standing alongside the wreck, sides touching
    beside = dataclasses.replace(pred, xy=beside_xy)
    assert widen_wreck_zone(beside, dt_sim=0.2) is beside
    beside_xy[2, :, 1] = 1.5  # 0.5 m of overlap left across the lane: 0.5 m on each side, for both
    np.testing.assert_allclose(widen_wreck_zone(dataclasses.replace(pred, xy=beside_xy), dt_sim=0.2).width,
                               [2.0, 3.0, 3.0, 2.0])
    # an ego 3 m beside the striker: its wider box would already overlap the ego's, so it keeps its own (seed 3910)
    near_ego = widen_wreck_zone(pred, np.array([10.0, 3.0]), 0.0, np.array([2.5, 1.0]), dt_sim=0.2)
    np.testing.assert_allclose(near_ego.width, [2.0, 6.0, 2.0, 2.0])
    # 4.1 m beside it, its wider box 0.1 m from the ego's side: widened, unless the overlap is judged with the
    # collision check's margins (1.0 m along, 0.3 m across), as build_context does (seed 17886: every plan met it at
    # the decision's own sample)
    side = (np.array([10.0, 4.1]), 0.0, np.array([2.5, 1.0]))
    np.testing.assert_allclose(widen_wreck_zone(pred, *side, dt_sim=0.2).width, [6.0, 6.0, 2.0, 2.0])
    np.testing.assert_allclose(widen_wreck_zone(pred, *side, dt_sim=0.2, margin=(1.0, 0.3)).width,
                               [2.0, 6.0, 2.0, 2.0])


def test_exit_seed_8263_passes_two_wrecks_in_line_in_the_next_lane():
    """exit-v0 with ``lanes_count`` 3, seed 8263 (unseen), three heading goals per primitive (an option): two wrecks in
    the right-hand lane, one still sliding into the other, 30 m ahead of the ego in the middle lane. Widened as if
    either could be pushed across the lane, they closed part of the ego's lane; every plan failed, the emergency
    stop left the ego standing beside them and a follower in its lane ran into it (*other*). highway-env pushes
    two wrecks in line apart along the lane: the ego drives past."""
    from sim import EpisodeRunner

    wide = EXIT_0626.with_overrides({"n_goal_heading": 3})
    metrics = EpisodeRunner("exit-v0", "primitives", bundled_library(), config=wide,
                            env_config={"lanes_count": 3}).run(8263).metrics
    assert not metrics["crashed"] and not metrics["offroad"]


def test_exit_seed_9709_four_lanes_drives_past_a_pile_that_a_push_will_reach():
    """exit-v0 with ``lanes_count`` 4, seed 9709 (unseen), the preset: a car slides into a pile of wrecks in the next
    lane ahead and is pushed half into the ego's lane. Widened from each predicted touch on only (tried in mplib
    0.6.16 and 0.6.17, not kept), the zone let the cheapest plan slow behind the pile, clear of the push as
    predicted; the wreck slid further, no plan passed, and the ego, standing in its lane, was run into by a follower
    that highway-env's IDM had not seen across the road segment's end. Widened over the whole horizon, the zone
    keeps the ego driving past."""
    from sim import EpisodeRunner

    metrics = EpisodeRunner("exit-v0", "primitives", bundled_library(), config=EXIT_0626,
                            env_config={"lanes_count": 4}).run(9709).metrics
    assert not metrics["crashed"] and not metrics["offroad"]


def test_exit_seed_12053_brakes_behind_a_pile_that_pushes_a_car_across():
    """exit-v0 with ``lanes_count`` 3, seed 12053 (unseen), the preset: a car runs into the back of a pile of two
    wrecks in the next lane, 15-30 m ahead of the ego, and highway-env pushes it across into the ego's lane (the
    wreck it hit also touches the one in front, so it is separated by half its overlap per frame only). A plan that
    drove on towards the pile on the predicted touch time (a second search with the zone from the touch on, tried
    in mplib 0.6.17 and not kept) was hit; the ego brakes behind the pile."""
    from sim import EpisodeRunner

    metrics = EpisodeRunner("exit-v0", "primitives", bundled_library(), config=EXIT_0626,
                            env_config={"lanes_count": 3}).run(12053).metrics
    assert not metrics["crashed"] and not metrics["offroad"]


def test_exit_seed_3926_four_lanes_passes_a_car_pushed_off_a_wreck():
    """exit-v0 with ``lanes_count`` 4, seed 3926 (unseen, found with three heading goals per primitive, which take the
    ego into the crowded right-hand lanes; not the preset): two cars crashed in
    the ego's right-hand lane; a third, 1.3 m behind them at 10 m/s, ran into them and highway-env pushed it 1.0,
    0.5 and 0.25 m sideways in three frames, into the ego passing 1.3 m right of its lane's centre (*other*). With
    the wreck zone the ego keeps clear of where the push can put it: no collision."""
    from sim import EpisodeRunner

    wide = EXIT_0626.with_overrides({"n_goal_heading": 3})
    metrics = EpisodeRunner("exit-v0", "primitives", bundled_library(), config=wide,
                            env_config={"lanes_count": 4}).run(3926).metrics
    assert not metrics["crashed"] and not metrics["offroad"]


def test_mobil_lane_changes_are_those_highway_env_would_start():
    """A car closing on a slow leader, with free lanes on both sides: highway-env's MOBIL accepts both, and the
    prediction adds one road user per side lane, aimed at it, beside the car's own prediction in lane, which does
    not change (the two copies of one car must not see each other: the one behind would brake to a stop); the
    road's own vehicle is not touched. With the ego beside it in one of those lanes MOBIL refuses that lane, and
    so does the prediction; the other lane, two from the ego's, cannot meet its plans and is not asked. A scene
    whose road users are not the road's own vehicles gets none."""
    from highway_env.vehicle.behavior import IDMVehicle

    from planner._prediction import mobil_lane_changes, with_lane_changes

    env = gym.make("highway-fast-v0")
    try:
        env.reset(seed=0)
        u = env.unwrapped
        road, ego, net = u.road, u.vehicle, u.road.network

        def idm(x: float, lane: int, v: float, target: float) -> IDMVehicle:
            index = ("0", "1", lane)
            car = IDMVehicle(road, net.get_lane(index).position(x, 0.0), 0.0, v, target_lane_index=index,
                             target_speed=target)
            car.timer = 0.0
            return car

        stuck, slow = idm(145.0, 1, 20.0, 25.0), idm(160.0, 1, 10.0, 10.0)

        def place(lane: int, x: float) -> WorldState:
            ego.position, ego.heading, ego.speed = net.get_lane(("0", "1", lane)).position(x, 0.0), 0.0, 20.0
            ego.on_state_update()
            road.vehicles = [ego, stuck, slow]
            return WorldState.from_env(env)

        state = place(1, 100.0)
        far = mobil_lane_changes(state)
        assert sorted(g.target_lane_index for _, g in far) == [("0", "1", 0), ("0", "1", 2)]
        assert all(i == 0 and g.lane_index == ("0", "1", 1) and np.array_equal(g.state, [145.0, 4.0, 0.0, 20.0])
                   for i, g in far)
        assert stuck.target_lane_index == ("0", "1", 1)  # highway-env's own decision is left to highway-env
        times = np.arange(31) * 0.2
        alone = predict_idm(state, times)
        both = with_lane_changes(alone, state, times, predict_idm)
        assert both.n == alone.n + 2
        np.testing.assert_array_equal(both.xy[:alone.n], alone.xy)  # nobody in lane brakes for a lane change
        np.testing.assert_array_equal(both.speed_t[:alone.n], alone.speed_t)
        assert sorted(np.round(both.xy[alone.n:, -1, 1]).tolist()) == [0.0, 8.0]  # settled in lanes 0 and 2
        assert with_lane_changes(alone, state, times, predict_idm) is not alone
        assert mobil_lane_changes(place(0, 140.0)) == []
        assert not stuck.mobil(("0", "1", 0)) and stuck.mobil(("0", "1", 2))  # the ego beside it blocks lane 0
        assert [g.target_lane_index for _, g in mobil_lane_changes(place(2, 100.0))] == [("0", "1", 2)]
        state = place(1, 100.0)
        assert mobil_lane_changes(dataclasses.replace(state, others=state.others[:1])) == []
        assert mobil_lane_changes(state, max_range=10.0) == []
        # the decision due before the ego plans again (its timer: LANE_CHANGE_DELAY = 1 s between decisions), and a
        # car ahead of the ego: the lane changes that the fallback without lane changes keeps (seed 13704)
        assert mobil_lane_changes(state, due_s=0.4) == []  # the timer at 0: due in 1 s
        stuck.timer = 0.7
        assert len(mobil_lane_changes(place(1, 100.0), due_s=0.4, ahead=True)) == 2
        assert mobil_lane_changes(place(1, 170.0), due_s=0.4, ahead=True) == []  # the ego ahead of it
        assert len(mobil_lane_changes(place(1, 170.0), due_s=0.4)) == 2
    finally:
        env.close()


def test_merge_seed_13704_aggressive_brakes_for_a_cut_in_that_mobil_decides_now():
    """merge-v0 with ``AggressiveVehicle`` traffic, seed 13704 (unseen, mplib 0.6.18): a car 4.8 m ahead in the next
    lane and 4.8 m/s slower, whose MOBIL decision was due (its timer), cut into the ego's lane. MOBIL had it, but no
    plan and no braking cleared it with RSS, and the planner's fallback, which plans as if no lane change comes,
    drove on into it at 18 m/s (ego-caused). The fallback now keeps the lane changes ahead of the ego that MOBIL
    decides before the next plan, and the ego brakes."""
    from sim import EpisodeRunner

    runner = EpisodeRunner("merge-v0", "primitives", bundled_library(), max_episode_s=16.0,
                           env_config={"other_vehicles_type": "highway_env.vehicle.behavior.AggressiveVehicle"})
    result = runner.run(13704)
    runner.close()
    assert not result.metrics["crashed"], result.metrics["crash"]


@pytest.mark.parametrize("env_id", ["highway-fast-v0", "merge-v0", "roundabout-v0"])
def test_the_vectorised_neighbour_search_finds_highway_envs_neighbours(env_id):
    """``_NeighbourView.neighbour_vehicles`` returns the same front and rear vehicle as highway-env's
    ``Road.neighbour_vehicles``, for every vehicle on its own lane and on each side lane, over 3 s of traffic
    (merge-v0: its sine-shaped merging lane and the obstacle at its end; roundabout-v0: its circular ring, which
    goes to highway-env's own search). MOBIL run on a probe (a shallow copy of the vehicle whose road is the view)
    decides as on the vehicle itself: the view leaves out the vehicle the probe stands for."""
    import copy

    from planner._prediction import _NeighbourView

    env = gym.make(env_id, config={"vehicles_density": 2.0} if env_id == "highway-fast-v0" else None)
    try:
        env.reset(seed=5)
        road = env.unwrapped.road
        asked = 0
        for _ in range(6):
            view = _NeighbourView(road)
            for v in road.vehicles:
                for lane in [v.lane_index, *road.network.side_lanes(v.lane_index)]:
                    view.skip = None
                    got, want = view.neighbour_vehicles(v, lane), road.neighbour_vehicles(v, lane)
                    assert got[0] is want[0] and got[1] is want[1]
                    asked += 1
                    if lane != v.lane_index and hasattr(v, "mobil"):
                        probe = copy.copy(v)
                        probe.road, view.skip = view, v
                        assert probe.mobil(lane) == v.mobil(lane)
            env.step(1)  # IDLE
        assert asked >= 40
    finally:
        env.close()


def test_highway_density_25_seed_9043_sees_the_lane_change_into_its_target_lane():
    """highway-fast-v0 at ``vehicles_density`` 2.5, seed 9043 (unseen, ego-caused): changing from lane 2 into lane
    1 at 14 m/s, the ego met a car from lane 0 that MOBIL sent into lane 1 at the same time, braking hard behind a
    slow leader, while highway-env still had the ego in lane 2; it struck the ego's side at 0.65 rad. The prediction
    had no lane change that had not started. With MOBIL's lane changes predicted the ego stays in its lane."""
    from sim import EpisodeRunner

    metrics = EpisodeRunner("highway-fast-v0", "primitives", bundled_library(),
                            env_config={"vehicles_density": 2.5}).run(9043).metrics
    assert not metrics["crashed"] and not metrics["offroad"]


def test_a_lane_change_that_no_plan_clears_does_not_force_an_emergency_stop():
    """highway-fast-v0 at ``vehicles_density`` 1.5, seed 28: at 2.8 s a car beside the ego and just behind it, 18 m/s
    slower, may change into the ego's lane (it did, behind it). Every plan and every braking in lane met the
    predicted lane change's box, and the emergency stop braked at 9 m/s² for nothing. Now the planner then plans
    for the road users as they drive: no emergency plan, no step beyond 6 m/s²."""
    from sim import EpisodeRunner

    metrics = EpisodeRunner("highway-fast-v0", "primitives", bundled_library(),
                            env_config={"vehicles_density": 1.5}).run(28).metrics
    assert not metrics["crashed"] and metrics["emergency_plans"] == 0 and metrics["acc_max"] <= 6.0 + 1e-6


def _where_both_in_lane_stops_collide(state: WorldState, cfg: PlannerConfig, t_max: float):
    """The context of ``state`` and its box-only check, asserting that braking along the nearest lane at
    ``emergency_decel`` and at ``max_brake`` both run into a predicted box (the emergency plan's first two tries)."""
    from planner._search import lane_following_plan

    ctx = build_context(state, cfg, t_max)
    boxes = dataclasses.replace(ctx, rss=None)
    for decel in (cfg.emergency_decel, cfg.max_brake):
        assert _plan_collides(boxes, cfg, lane_following_plan(state, ctx.path, decel=decel, horizon_s=cfg.horizon_s,
                                                              dt=cfg.dt))
    return ctx, boxes


def test_the_emergency_stop_mid_lane_change_brakes_in_the_lane_that_stays_clear(base_state):
    """Mid lane change the ego's body overlaps two lanes. Where braking along the nearest lane runs into a predicted
    box at both decelerations (here a wreck standing in it), the emergency plan brakes along the other lane, the
    lane change aborted (exit-v0 seed 3905 with ``lanes_count`` 4 and three heading goals). Centred in a lane, or
    with nothing in the way, it brakes along the nearest lane as before."""
    from planner._search import emergency_plan, lane_following_plan, straddled_lanes

    cfg = PlannerConfig()
    wreck = dataclasses.replace(_car(115.0, 2, 0.0), crashed=True, idm=None, target_speed=None)
    # 2.3 m into a change from lane 1 (y = 4) to lane 2 (y = 8): lane 2 is the nearest, lane 1 is straddled
    mid = _scene(base_state, (100.0, 6.3, 0.04, 15.0), [wreck])
    assert mid.ego_lane_index[2] == 2 and straddled_lanes(mid) == [("0", "1", 1)]
    assert straddled_lanes(_scene(base_state, (100.0, 8.0, 0.0, 15.0), [wreck])) == []
    t_max = cfg.horizon_s + 3.0 + cfg.dt
    ctx, boxes = _where_both_in_lane_stops_collide(mid, cfg, t_max)
    plan = emergency_plan(ctx, cfg)
    assert plan[-1, 4] == 0.0 and plan[-1, 2] < 6.0 - 0.5 * mid.ego_width  # stopped, wholly back in lane 1
    assert not _plan_collides(boxes, cfg, plan)
    np.testing.assert_allclose(plan[0, 1:5], mid.ego, atol=1e-9)
    # nothing in the way: the nearest lane, as before
    free = _scene(base_state, (100.0, 6.3, 0.04, 15.0), [])
    ctx_free = build_context(free, cfg, t_max)
    np.testing.assert_array_equal(emergency_plan(ctx_free, cfg), lane_following_plan(
        free, ctx_free.path, decel=cfg.emergency_decel, horizon_s=cfg.horizon_s, dt=cfg.dt))


def test_the_emergency_stop_brakes_into_a_free_neighbour_lane_where_every_stop_in_lane_meets_a_box(base_state):
    """Where braking in the ego's lane runs into a predicted box at both decelerations and its body overlaps no
    other lane, the emergency plan brakes into a neighbouring lane that stays clear of every box
    (``planner._search._swerve_plan``; exit-v0 with ``lanes_count`` 3, seeds 14715, 14918, 14919, 14931 and 16118,
    unseen: the widened boxes of a pile of wrecks closed the ego's lane beside it). Here a wreck stands in lane 1
    20 m ahead of the ego's front at 20 m/s (a stop at 9 m/s² takes 22 m), and a car drives beside the ego in
    lane 2: the plan brakes at ``emergency_decel`` into lane 0 and stands wholly in it. With lane 0 taken as well,
    the ego brakes in its lane at ``max_brake``, as before."""
    from planner._search import emergency_plan, lane_following_plan, straddled_lanes

    cfg = PlannerConfig()
    wreck = dataclasses.replace(_car(125.0, 1, 0.0), crashed=True, idm=None, target_speed=None)
    beside = _car(100.0, 2, 20.0)
    state = _scene(base_state, (100.0, 4.0, 0.0, 20.0), [wreck, beside])
    assert state.ego_lane_index[2] == 1 and straddled_lanes(state) == []
    t_max = cfg.horizon_s + 3.0 + cfg.dt
    ctx, boxes = _where_both_in_lane_stops_collide(state, cfg, t_max)
    plan = emergency_plan(ctx, cfg)
    np.testing.assert_allclose(plan[0, 1:5], state.ego, atol=1e-9)
    assert not _plan_collides(boxes, cfg, plan)
    assert plan[-1, 4] == 0.0 and plan[-1, 2] + 0.5 * state.ego_width < 2.0  # stopped, wholly in lane 0 (y < 2)
    dv = np.diff(plan[:, 4])
    np.testing.assert_allclose(dv[plan[1:, 4] > 0.0], -cfg.emergency_decel * cfg.dt, atol=1e-9)
    assert float(np.abs(plan[:, 3]).max()) < 0.25  # a swerve of at most 14 degrees of heading
    blocked = _scene(base_state, (100.0, 4.0, 0.0, 20.0), [wreck, beside, _car(100.0, 0, 20.0)])
    ctx_blocked = build_context(blocked, cfg, t_max)
    np.testing.assert_array_equal(emergency_plan(ctx_blocked, cfg), lane_following_plan(
        blocked, ctx_blocked.path, decel=cfg.max_brake, horizon_s=cfg.horizon_s, dt=cfg.dt))


def _wreck_sliding_at_the_standing_ego(blocked: bool = False):
    """highway-fast-v0: the ego stands in lane 1 (y = 4) at x = 100, and a wreck slides at it from lane 2, 12 m
    behind, at 10 m/s and 0.25 rad towards lane 1 (a car pushed off a pile, as in exit-v0 seed 18079). With
    ``blocked``, cars stand in lanes 0 and 2 ahead of the ego, where it would creep."""
    from highway_env.vehicle.behavior import IDMVehicle

    env = gym.make("highway-fast-v0")
    env.reset(seed=0)
    road = env.unwrapped.road
    ego = env.unwrapped.vehicle
    ego.position, ego.heading, ego.speed = np.array([100.0, 4.0]), 0.0, 0.0
    ego.lane_index, ego.lane = ("0", "1", 1), road.network.get_lane(("0", "1", 1))
    wreck = IDMVehicle(road, np.array([88.0, 8.0]), -0.25, 10.0)
    wreck.crashed = True
    road.vehicles = [ego, wreck]
    for y in (0.0, 8.0) if blocked else ():
        parked = IDMVehicle(road, np.array([104.0, y]), 0.0, 0.0, target_speed=0.0)
        parked.enable_lane_change = False
        road.vehicles.append(parked)
    return env, road, ego


def test_a_standing_ego_creeps_into_a_free_neighbour_lane_out_of_a_sliding_wreck_s_way():
    """Where every stop, the standing one included, meets a predicted box and braking moves the ego too little to
    leave its lane, the emergency plan rolls it into a free neighbouring lane and stands there
    (``planner._search._creep_plan``; exit-v0 with ``lanes_count`` 3, seed 18079, unseen: stopped behind wrecks in
    lane 1, the ego was hit by a car pushed off a pile in lane 2). It creeps the farthest distance that clears every
    box, within ``CREEP_MPS`` and ``CREEP_ACCEL``, and in highway-env's own simulation the wreck then misses it,
    where it hits the ego standing. With both neighbouring lanes taken, it does not creep: since mplib 0.6.28 it
    rolls on along its own lane instead (``planner._search.forward_escape``), and the wreck misses it there too."""
    from planner._search import CREEP_ACCEL, CREEP_DIST_M, CREEP_MPS, emergency_manoeuvre, emergency_plan

    cfg = PlannerConfig()
    env, _, _ = _wreck_sliding_at_the_standing_ego()
    state = WorldState.from_env(env)
    t_max = cfg.horizon_s + 3.0 + cfg.dt
    ctx, boxes = _where_both_in_lane_stops_collide(state, cfg, t_max)
    plan = emergency_plan(ctx, cfg)
    assert emergency_manoeuvre(ctx, cfg)[1] == "creep"
    np.testing.assert_allclose(plan[0, 1:5], state.ego, atol=1e-9)
    assert not _plan_collides(boxes, cfg, plan)
    assert float(plan[:, 4].max()) == pytest.approx(CREEP_MPS) and float(plan[:, 4].min()) >= 0.0
    assert np.all(np.abs(np.diff(plan[:, 4])) <= CREEP_ACCEL * cfg.dt + 1e-9)
    assert plan[-1, 4] == 0.0 and plan[-1, 2] + 0.5 * state.ego_width < 2.0  # standing, wholly in lane 0 (y < 2)
    assert plan[-1, 1] - plan[0, 1] == pytest.approx(max(CREEP_DIST_M), abs=0.1)  # the farthest, along the lane
    standing = np.column_stack([plan[:, 0], np.tile(state.ego, (plan.shape[0], 1))])
    assert _plan_meets(*_wreck_sliding_at_the_standing_ego(), standing, 6.0) == [True]
    assert _plan_meets(*_wreck_sliding_at_the_standing_ego(), plan, 6.0) == [False]
    env.close()
    env, _, _ = _wreck_sliding_at_the_standing_ego(blocked=True)
    blocked = WorldState.from_env(env)
    kept, kind = emergency_manoeuvre(build_context(blocked, cfg, t_max), cfg)
    # in lane 1, no creep: since mplib 0.6.28 it rolls on along lane 1 (forward_escape), and the wreck misses it
    assert kind == "forward" and float(np.abs(kept[:, 2] - 4.0).max()) < 1e-6
    assert _plan_meets(*_wreck_sliding_at_the_standing_ego(blocked=True), kept, 6.0) == [False, False, False]
    env.close()


@pytest.mark.parametrize(("v0", "dist"), [(0.0, 12.0), (0.0, 4.0), (1.0, 8.0), (2.5, 4.0), (3.0, 1.0)])
def test_a_creep_profile_rolls_its_distance_and_stands(v0, dist):
    """``creep_profile``: from ``v0`` it rolls ``dist`` (trapezoidal, or triangular where 3 m/s is not reached) and
    stands, within 3 m/s and 2 m/s² and continuous in speed; an ego too fast to stop within ``dist`` brakes at once
    and rolls its stopping distance."""
    from planner._search import creep_profile

    dt = 0.1
    t, v = creep_profile(v0, dist, top=3.0, accel=2.0, horizon_s=4.0, dt=dt)
    np.testing.assert_allclose(np.diff(t), dt)
    assert t[-1] >= 4.0 - 1e-9 and v[0] == v0 and v[-1] == 0.0 and float(v.max()) <= 3.0 + 1e-12
    assert np.all(np.abs(np.diff(v)) <= 2.0 * dt + 1e-9)
    rolled = float(np.sum(0.5 * (v[1:] + v[:-1])) * dt)
    assert rolled == pytest.approx(max(dist, v0 * v0 / 4.0), abs=0.01)


@pytest.mark.parametrize("seed", [18079, 19099])
def test_exit_wrecks_ahead_the_ego_creeps_into_the_free_lane(seed):
    """exit-v0 with ``lanes_count`` 3 (unseen, mplib 0.6.22; *other*). 18079: two wrecks ahead in lane 1 stopped the
    ego by in-lane braking; a pile then formed beside it in lane 2, every plan met a predicted box, and a car pushed
    off the pile hit the ego standing. 19099: wrecks in lanes 1 and 2 stopped it at 3.5 m/s just past the end of a
    road segment, where a follower on the segment before could not see it; every stop met that follower, and it ran
    into the ego. Creeping into the free lane beside (lane 0; the exit lane), and going on with the creep to its
    stand, the ego is not hit. In 19099 the search, taking over after one creep decision, steered it back into the
    follower's lane, and a follower hit it there."""
    from sim import EpisodeRunner

    metrics = EpisodeRunner("exit-v0", "primitives", bundled_library(), config=EXIT_0626,
                            env_config={"lanes_count": 3}).run(seed).metrics
    assert metrics["emergency_plans"] >= 1  # the pile still closes every plan
    assert not metrics["crashed"] and not metrics["offroad"], metrics["crash"]


def test_dense_seed_19758_backs_away_before_it_would_creep():
    """highway-fast-v0 at ``vehicles_density`` 3.5, seed 19758 (unseen, mplib 0.6.23): in a jam every stop met a
    predicted box at 1.7 m/s. With the creep tried before backing, the ego crept into lane 2 past the car ahead,
    which then backed up (highway-env's IDM reverses a squeezed car, its heading swinging) and hit the ego standing
    beside it. Backing is tried first, as mplib 0.6.22 did, and the ego is not hit."""
    from sim import EpisodeRunner

    metrics = EpisodeRunner("highway-fast-v0", "primitives", bundled_library(),
                            env_config={"vehicles_density": 3.5}).run(19758).metrics
    assert metrics["emergency_plans"] >= 1
    assert not metrics["crashed"] and not metrics["offroad"], metrics["crash"]


@pytest.mark.parametrize("margin_pass", [0.0, None])
@pytest.mark.parametrize("seed", [14715, 14918, 16118, 17886])
def test_passing_a_pile_in_the_exit_lane_the_ego_brakes_into_the_free_lane(seed, margin_pass):
    """exit-v0 with ``lanes_count`` 3 (unseen, mplib 0.6.19 and 0.6.21; the open pile kind until mplib 0.6.22): cars
    queueing in the exit lane ran into each other, and the ego, changing into lane 1 for the exit, met the widened
    boxes of the pile at every plan. The emergency stop in lane 1 left it standing beside the pile, where a car
    pushed off the pile (14918; *other*) or a follower coming off the previous road segment, which highway-env's
    IDM does not let see it (14715, 16118), ran into it. Braking into the free lane 0 it passes. In 17886 (unseen,
    mplib 0.6.22) that swerve too met a car in the next lane whose wider box, 0.02 m from the ego's side at the
    decision, was within the collision check's margin; that overlap is now judged with the margins, so the car
    keeps its own box (``widen_wreck_zone``). That is mplib 0.6.23's check (``margin_pass`` 0). Since mplib 0.6.24
    the passing margin keeps the ego away from the slow exit queue and slows it beside it, and it passes all four
    without an emergency plan."""
    from sim import EpisodeRunner

    config = EXIT_0626
    if margin_pass is not None:
        config = dataclasses.replace(config, margin_pass=margin_pass)
    metrics = EpisodeRunner("exit-v0", "primitives", bundled_library(), config=config,
                            env_config={"lanes_count": 3}).run(seed).metrics
    if margin_pass == 0.0:
        assert metrics["emergency_plans"] >= 1  # the pile still closes the ego's lane
    assert not metrics["crashed"] and not metrics["offroad"], metrics["crash"]


def test_exit_seed_21179_swerves_gently_out_of_a_blind_followers_lane():
    """exit-v0 with ``lanes_count`` 3, seed 21179 (unseen, found with mplib 0.6.24's passing margin; *other*). Slowed
    beside the exit queue, the ego came into lane 1 at 10 m/s just past the end of a road segment, where a follower
    on the segment before could not see it, as a crash ahead in lane 2 widened the box of a car about to run into
    it. Every plan and every stop met one of them. The swerve into lane 0 at 6 or 9 m/s² stands the ego straddling
    lanes 0 and 1, still in the follower's path, and the follower ran into the emergency stop. Braking at 3 m/s²
    (``SWERVE_GENTLE_DECEL``, tried after the harder two) takes it into lane 0, and it drives on."""
    from sim import EpisodeRunner

    metrics = EpisodeRunner("exit-v0", "primitives", bundled_library(), config=EXIT_0626,
                            env_config={"lanes_count": 3}).run(21179).metrics
    assert metrics["emergency_plans"] >= 1
    assert not metrics["crashed"] and not metrics["offroad"], metrics["crash"]


def test_where_nothing_clears_the_fallback_stop_beside_a_wreck_brakes_to_the_far_side_of_its_lane(base_state):
    """Where every emergency answer meets a predicted box (here a wreck ahead in the ego's lane 1 within its stopping
    distance, a wreck in lane 2 beside the stand, a car beside the ego in lane 0) the fallback brakes at
    ``max_brake`` as before, but to the far side of the lane from the wreck beside it: the least exposed stand
    (exit-v0 ``lanes_count`` 3, seed 19822 with three heading goals, unseen: the centred fallback stood the ego
    where a car pushed off the pile next to it hit it)."""
    from planner._search import ASIDE_EDGE_M, ASIDE_TAU_S, emergency_manoeuvre, lane_following_plan

    def wreck(x: float, lane: int):
        return dataclasses.replace(_car(x, lane, 0.0), crashed=True, idm=None, target_speed=None)

    cfg = PlannerConfig()
    state = _scene(base_state, (100.0, 4.0, 0.0, 14.0), [wreck(112.0, 1), wreck(115.0, 2), _car(100.0, 0, 14.0)])
    ctx = build_context(state, cfg, cfg.horizon_s + 3.0 + cfg.dt)
    plan, kind = emergency_manoeuvre(ctx, cfg)
    assert kind == "fallback"
    room = 2.0 - 0.5 * state.ego_width - ASIDE_EDGE_M
    np.testing.assert_array_equal(plan, lane_following_plan(state, ctx.path, decel=cfg.max_brake,
                                                            horizon_s=cfg.horizon_s, dt=cfg.dt,
                                                            tau_lateral=ASIDE_TAU_S, offset=-room))
    without = _scene(base_state, (100.0, 4.0, 0.0, 14.0), [wreck(112.0, 1), _car(100.0, 0, 14.0), _car(115.0, 2, 0.0)])
    ctx = build_context(without, cfg, cfg.horizon_s + 3.0 + cfg.dt)
    plan, kind = emergency_manoeuvre(ctx, cfg)  # the car in lane 2 has not crashed: centred, as before
    assert kind == "fallback"
    np.testing.assert_array_equal(plan, lane_following_plan(without, ctx.path, decel=cfg.max_brake,
                                                            horizon_s=cfg.horizon_s, dt=cfg.dt))


@pytest.mark.parametrize("seed", [21592, 22512])
def test_exit_seeds_stop_at_the_far_side_of_their_lane_beside_a_forming_pile(monkeypatch, seed):
    """exit-v0 with ``lanes_count`` 3, seeds 21592 (unseen, found with mplib 0.6.24) and 22512 (unseen, found in
    mplib 0.6.25's batches with 0.6.24's code), both *other*. In 21592, slowed beside the exit queue, the ego drove
    in lane 0 at 14.7 m/s when two cars crashed in lane 1 8.6 m ahead of it; every plan met a box, the emergency
    stop stood it on its lane's centre line beside the pile, and a car that ran into the pile's rear was pushed
    1.75 m across into it. In 22512 the ego crept in lane 1 beside a pile in lane 2, 1 m off its centre towards it,
    and a car pushed off the pile's rear by one backing into it hit the ego. Braking to the far side of the lane
    (``planner._search._aside_offset``: away from the pile, towards smaller y) both drive on."""
    import planner._search as search
    from sim import EpisodeRunner

    offsets: list[float] = []
    aside_offset = search._aside_offset

    def recorded(ctx, plan):
        offsets.append(aside_offset(ctx, plan))
        return offsets[-1]

    monkeypatch.setattr(search, "_aside_offset", recorded)
    metrics = EpisodeRunner("exit-v0", "primitives", bundled_library(), config=EXIT_0626,
                            env_config={"lanes_count": 3}).run(seed).metrics
    assert metrics["emergency_plans"] >= 1
    assert any(o < 0.0 for o in offsets)
    assert not metrics["crashed"] and not metrics["offroad"], metrics["crash"]


def test_exit_seed_8267_three_goals_brakes_into_the_free_lane_beside_a_crash():
    """exit-v0 with ``lanes_count`` 3, seed 8267 (unseen, mplib 0.6.15), three heading goals per primitive (an option,
    not the preset): heading for lane 2 at 19 m/s in lane 1, the ego met a crash in lane 2 some 20 m ahead whose
    widened boxes covered the right part of lane 1; every plan failed, the emergency stop left it standing in lane 1
    beside the wrecks, and a follower that could not see it across the road segment's end ran into it (*other*; open
    until mplib 0.6.22). Braking into the free lane 0 it passes."""
    from sim import EpisodeRunner

    wide = EXIT_0626.with_overrides({"n_goal_heading": 3})
    metrics = EpisodeRunner("exit-v0", "primitives", bundled_library(), config=wide,
                            env_config={"lanes_count": 3}).run(8267).metrics
    assert metrics["emergency_plans"] >= 1
    assert not metrics["crashed"] and not metrics["offroad"], metrics["crash"]


def test_exit_seed_3905_four_lanes_three_goals_stops_clear_of_the_wreck_pile():
    """exit-v0 with ``lanes_count`` 4, seed 3905 (unseen), three heading goals per primitive (not the preset): 2.3 m
    into a lane change towards a pile of wrecks, a car ran into the pile and every plan failed; the emergency stop
    along the nearest lane left the ego standing beside the pile, and the next car pushed off it hit the ego
    (*other*). Braking back in the lane it came from, the ego stays clear, and takes the exit."""
    from sim import EpisodeRunner

    wide = EXIT_0626.with_overrides({"n_goal_heading": 3})
    metrics = EpisodeRunner("exit-v0", "primitives", bundled_library(), config=wide,
                            env_config={"lanes_count": 4}).run(3905).metrics
    assert not metrics["crashed"] and not metrics["offroad"]


def test_a_lane_following_plan_converges_to_its_offset_over_distance(base_state):
    """With ``offset``, the lateral offset decays towards it instead of the centre line: r(s) = r_off + (r0 - r_off)
    exp(-s / L) over the distance s travelled, L = max(v0 · tau_lateral, CENTRING_MIN_M), and the heading follows
    that curve's slope (the aside stop, ``planner._search._aside_offset``)."""
    from planner._search import CENTRING_MIN_M, lane_following_plan

    state = _scene(base_state, (100.0, 4.3, 0.0, 14.0), [])
    cfg = PlannerConfig()
    ctx = build_context(state, cfg, cfg.horizon_s + cfg.dt)
    plan = lane_following_plan(state, ctx.path, decel=6.0, horizon_s=4.0, dt=0.1, tau_lateral=0.5, offset=-0.8)
    np.testing.assert_allclose(plan[0, 1:4], state.ego[:3], atol=1e-9)
    travelled = plan[:, 1] - plan[0, 1]
    np.testing.assert_allclose(travelled[-1], 14.0**2 / 12.0, atol=1e-6)
    reach = max(0.5 * 14.0, CENTRING_MIN_M)
    np.testing.assert_allclose(plan[:, 2] - 4.0, -0.8 + 1.1 * np.exp(-travelled / reach), atol=1e-9)
    slope = np.arctan(-(plan[:, 2] - 4.0 + 0.8) / reach)
    np.testing.assert_allclose(plan[:, 3], slope - slope[0] * np.exp(-travelled / (0.5 * reach)), atol=1e-9)
    np.testing.assert_array_equal(  # offset 0 is the centre line, as before
        lane_following_plan(state, ctx.path, decel=6.0, horizon_s=4.0, dt=0.1, offset=0.0),
        lane_following_plan(state, ctx.path, decel=6.0, horizon_s=4.0, dt=0.1))


@pytest.mark.parametrize("where", ["beside", "behind the rear", "both sides", "far ahead", "far behind"])
def test_an_emergency_stop_beside_a_wreck_stands_at_the_far_side_of_its_lane(base_state, where):
    """A car that runs into a wreck's rear can be pushed across by the sum of the half-widths, to 1 m from the
    neighbouring lane's centre line, where an ego standing on it is (exit-v0 ``lanes_count`` 3, seed 21592,
    unseen). So where the emergency stop would stand the ego beside a wreck in a neighbouring lane, or within a car
    length behind its rear, it brakes to the far side of its lane instead, ``ASIDE_EDGE_M`` inside the edge
    (``planner._search._aside_offset``). Here the ego brakes from 14 m/s in lane 1 (y = 4) and stops 16.3 m on;
    with wrecks on both sides, or none beside the stop, it brakes along the centre line, as before; a plan that
    ends beside the wreck still moving is not offset."""
    from planner._search import (
        ASIDE_EDGE_M,
        ASIDE_REACH_M,
        ASIDE_TAU_S,
        _aside_offset,
        emergency_manoeuvre,
        lane_following_plan,
    )

    def wreck(x: float, lane: int):
        return dataclasses.replace(_car(x, lane, 0.0), crashed=True, idm=None, target_speed=None)

    stand = 100.0 + 14.0**2 / 12.0  # [m] where the centre of the ego stands
    wrecks = {"beside": [wreck(stand + 1.0, 2)], "behind the rear": [wreck(stand + 2.5 + 2.5 + ASIDE_REACH_M - 0.5, 2)],
              "both sides": [wreck(stand, 2), wreck(stand - 2.0, 0)], "far ahead": [wreck(stand + 2.5 + 2.5
                                                                                           + ASIDE_REACH_M + 0.5, 2)],
              "far behind": [wreck(stand - 5.5, 2)]}[where]
    cfg = PlannerConfig()
    state = _scene(base_state, (100.0, 4.0, 0.0, 14.0), wrecks)
    ctx = build_context(state, cfg, cfg.horizon_s + 3.0 + cfg.dt)
    plan, kind = emergency_manoeuvre(ctx, cfg)
    np.testing.assert_allclose(plan[0, 1:5], state.ego, atol=1e-9)
    assert plan[-1, 4] == 0.0 and plan[-1, 1] == pytest.approx(stand, abs=1e-6)
    assert not _plan_collides(dataclasses.replace(ctx, rss=None), cfg, plan)
    if where in ("beside", "behind the rear"):
        assert kind == "aside"
        room = 2.0 - 0.5 * state.ego_width - ASIDE_EDGE_M  # [m] from the centre line to ASIDE_EDGE_M inside the edge
        np.testing.assert_array_equal(plan, lane_following_plan(state, ctx.path, decel=cfg.emergency_decel,
                                                                horizon_s=cfg.horizon_s, dt=cfg.dt,
                                                                tau_lateral=ASIDE_TAU_S, offset=-room))
        assert 4.0 - room <= plan[-1, 2] < 4.0 - 0.9 * room  # 90% of the way to the far side (away from lane 2)
        assert plan[-1, 2] - 0.5 * state.ego_width > 2.0  # and wholly in its lane
        moving = plan.copy()
        moving[-1, 4] = 0.5  # a plan that ends there still moving is not offset (exit-v0 seed 22522)
        assert _aside_offset(ctx, plan) == -room and _aside_offset(ctx, moving) == 0.0
    else:
        assert kind == "stop"
        np.testing.assert_array_equal(plan, lane_following_plan(state, ctx.path, decel=cfg.emergency_decel,
                                                                horizon_s=cfg.horizon_s, dt=cfg.dt))


@pytest.mark.parametrize("v0", [0.0, 1.5, 4.0, 20.0])
def test_a_braking_plan_centres_over_distance_not_time(base_state, v0):
    """A lane-following plan moves sideways and turns only as it moves on. Centred over time, a plan from standstill
    turned a standing ego 63 degrees and slid it 1.16 m in 0.4 s (intersection-v0 seed 3526), and an emergency stop
    at walking pace swung the nose by up to 33 degrees (exit-v0 seed 3905). Analytically, the offset decays as
    exp(-s / L) over the distance s travelled, L = max(v0 · 1 s, CENTRING_MIN_M), and the heading blends from the
    ego's into the offset curve's slope over L / 2."""
    from planner._search import CENTRING_MIN_M, lane_following_plan

    offset = 1.2  # [m] left of lane 1's centre line (y = 4)
    state = _scene(base_state, (100.0, 4.0 + offset, 0.0, v0), [])
    cfg = PlannerConfig()
    ctx = build_context(state, cfg, cfg.horizon_s + cfg.dt)
    plan = lane_following_plan(state, ctx.path, decel=6.0, horizon_s=4.0, dt=0.1)
    np.testing.assert_allclose(plan[0, 1:4], state.ego[:3], atol=1e-9)  # starts at the ego state
    travelled = plan[:, 1] - plan[0, 1]
    np.testing.assert_allclose(travelled[-1], v0 * v0 / 12.0, atol=1e-6)  # straight road: stops after v0²/2a
    reach = max(1.0 * v0, CENTRING_MIN_M)
    np.testing.assert_allclose(plan[:, 2] - 4.0, offset * np.exp(-travelled / reach), atol=1e-9)
    slope = np.arctan(-(plan[:, 2] - 4.0) / reach)
    np.testing.assert_allclose(plan[:, 3], slope - slope[0] * np.exp(-travelled / (0.5 * reach)), atol=1e-9)
    stopped = plan[:, 4] == 0.0
    assert np.ptp(plan[stopped, 1]) == 0.0 and np.ptp(plan[stopped, 2]) == 0.0 and np.ptp(plan[stopped, 3]) == 0.0
    if v0 == 0.0:  # standing: the plan stands still
        np.testing.assert_array_equal(plan[:, 1:4], np.broadcast_to(state.ego[:3], (plan.shape[0], 3)))


def test_a_constant_speed_plan_centres_as_over_time(base_state):
    """At a constant speed v0 >= CENTRING_MIN_M / tau_lateral, centring over distance is the old decay over time:
    offset r0 · exp(-t / tau_lateral)."""
    from planner._search import lane_following_plan

    state = _scene(base_state, (100.0, 4.0 - 0.8, 0.0, 20.0), [])
    cfg = PlannerConfig()
    ctx = build_context(state, cfg, cfg.horizon_s + cfg.dt)
    plan = lane_following_plan(state, ctx.path, decel=0.0, horizon_s=4.0, dt=0.1, tau_lateral=1.0)
    np.testing.assert_allclose(plan[:, 1] - plan[0, 1], 20.0 * plan[:, 0], atol=1e-9)
    np.testing.assert_allclose(plan[:, 2] - 4.0, -0.8 * np.exp(-plan[:, 0]), atol=1e-9)


def _blind_scene(x_ego: float, y_ego: float = 0.0, heading: float = 0.0):
    """Lane a -> b (0..100 m), its continuation b -> c, an ego standing at (``x_ego``, ``y_ego``) with ``heading``
    (by default on the road's axis, along it) and an IDM car at 80 m, 6 m/s, bound along both lanes (target
    10 m/s). Returns the road, the ego and the car."""
    from highway_env.vehicle.behavior import IDMVehicle
    from highway_env.vehicle.kinematics import Vehicle

    _, road, _ = _two_lane_segments()
    ego = Vehicle(road, [x_ego, y_ego], heading, 0.0)
    car = IDMVehicle(road, [80.0, 0.0], 0.0, 6.0, target_speed=10.0, route=[("a", "b", 0), ("b", "c", 0)])
    car.enable_lane_change = False
    road.vehicles = [ego, car]
    return road, ego, car


def _ego_crashes_within_10_s(road, ego) -> bool:
    """Run highway-env's own simulation of the road for 10 s (15 Hz); whether the ego crashes."""
    crashed = False
    for _ in range(150):
        road.act()
        road.step(1 / 15)
        crashed = crashed or bool(ego.crashed)
    return crashed


@pytest.mark.parametrize(("x_ego", "hit"), [(103.0, False), (104.5, False), (105.5, True), (107.0, True),
                                              (109.0, True), (116.0, False)])
def test_a_follower_loses_sight_of_an_ego_standing_past_its_lanes_end_as_highway_env_does(monkeypatch, x_ego, hit):
    """highway-env's IDM takes for its leader only a road user on its own lane: centre at most 5 m past the lane's end
    (``on_lane``), until its own centre is 2.5 m short of the end and it looks at the next lane too. An ego standing
    5.0-5.2 m past the end of its follower's lane, stopped in the junction by two wrecks, was run into at
    intersection-v0 seeds 14107 and 14192 (unseen): the car braked for it, lost sight of it when it crept 0.2 m on,
    sped up and saw it again too late. ``blind_threat`` runs the car's IDM against a plan with that rule; here against
    highway-env's own simulation of the same scene for 10 s, and, driving away at 3 m/s², the ego is no threat."""
    from planner._blind import blind_followers, blind_threat

    _use_idm_defaults(monkeypatch)
    road, ego, car = _blind_scene(x_ego)
    state = WorldState.from_vehicles(road, ego, time=0.0, dt_sim=1 / 15)
    followers = blind_followers(state, 4.0)
    assert len(followers) == 1 and followers[0].s0 == pytest.approx(80.0)
    t = np.arange(41) * 0.1
    standing = np.column_stack([t, np.full_like(t, x_ego), np.zeros_like(t), np.zeros_like(t), np.zeros_like(t)])
    going = standing.copy()
    going[:, 1], going[:, 4] = x_ego + 1.5 * t**2, 3.0 * t
    assert _ego_crashes_within_10_s(road, ego) is hit, "the scene is not what highway-env does"
    assert blind_threat(followers, standing, (0.5 * ego.LENGTH, 0.5 * ego.WIDTH)) is hit
    assert not blind_threat(followers, going, (0.5 * ego.LENGTH, 0.5 * ego.WIDTH))


@pytest.mark.parametrize(("pose", "hit"), [((104.0, 1.0, 1.0), False), ((106.0, 1.0, 0.8), True),
                                          ((107.0, 1.6, 1.0), True), ((108.0, 2.0, 1.2), True)])
def test_an_ego_turned_away_from_the_lane_still_blocks_it_with_its_rear(monkeypatch, pose, hit):
    """An ego that turned left off the end of its follower's lane heads 0.8-1.2 rad away from it, but its rear still
    stands across the lane's axis, where the follower, blind to it, runs into it (intersection-v0 seed 15577 at
    ``spawn_probability`` 0.8, unseen: the plans crept on until the ego's heading was 1 rad off the lane, and the
    check, which then took the ego for crossing traffic, passed them). ``blind_threat`` now asks whether the ego's
    body is in the follower's path; it agrees with highway-env's simulation of the standing ego for 10 s. The
    follower is listed at the decision, where the ego still heads 0.3 rad off its lane, as in 15577."""
    from planner._blind import blind_followers, blind_threat

    _use_idm_defaults(monkeypatch)
    x, y, heading = pose
    road, ego, _ = _blind_scene(x, y, 0.3)  # the decision
    followers = blind_followers(WorldState.from_vehicles(road, ego, time=0.0, dt_sim=1 / 15), 4.0)
    assert len(followers) == 1
    road, ego, _ = _blind_scene(x, y, heading)  # the pose the plan stands in
    assert _ego_crashes_within_10_s(road, ego) is hit, "the scene is not what highway-env does"
    t = np.arange(41) * 0.1
    standing = np.column_stack([t, np.full_like(t, x), np.full_like(t, y), np.full_like(t, heading), 0.0 * t])
    assert blind_threat(followers, standing, (0.5 * ego.LENGTH, 0.5 * ego.WIDTH)) is hit


def test_only_the_nearest_follower_with_nobody_between_can_lose_sight_of_the_ego(monkeypatch):
    """A car with another road user between it and the ego follows that one; a car past the point where it looks at
    the next lane, or one that cannot get there within the plans' span, never loses sight of the ego."""
    from highway_env.vehicle.behavior import IDMVehicle

    from planner._blind import blind_followers

    _use_idm_defaults(monkeypatch)
    road, ego, car = _blind_scene(106.0)
    behind = IDMVehicle(road, [60.0, 0.0], 0.0, 6.0, target_speed=10.0, route=[("a", "b", 0), ("b", "c", 0)])
    far = IDMVehicle(road, [1.0, 0.0], 0.0, 0.0, target_speed=10.0, route=[("a", "b", 0), ("b", "c", 0)])
    road.vehicles += [behind, far]
    state = WorldState.from_vehicles(road, ego, time=0.0, dt_sim=1 / 15)
    assert [f.s0 for f in blind_followers(state, 4.0)] == pytest.approx([80.0])
    car.position = np.array([98.0, 0.0])  # 2 m short of the end: it looks at the next lane already
    state = WorldState.from_vehicles(road, ego, time=0.0, dt_sim=1 / 15)
    assert blind_followers(state, 4.0) == ()


def test_dense_seed_25029_predicts_the_lane_change_of_a_car_backing_away_from_the_ego():
    """highway-fast-v0 at ``vehicles_density`` 3.0, seed 25029 (unseen, found in mplib 0.6.26's batches with 0.6.25's
    code): a car backing up at 2 m/s in the lane beside the ego's was due a lane change into the lane beyond. The
    prediction left out MOBIL's lane changes into lanes two from the ego's, which a car driving forwards cannot bring
    into the ego's way; but highway-env backs a car into that lane by swinging its nose towards the ego, and its front
    corner came 1.4 m into the ego's lane. The ego, at 13 m/s, braked one decision too late and ran into it
    (ego-caused). The lane change is now predicted at the decision before MOBIL takes it; the ego stands, and the car
    passes 0.7 m from it."""
    from planner._prediction import mobil_lane_changes
    from sim import EpisodeRunner

    runner = EpisodeRunner("highway-fast-v0", "primitives", bundled_library(), max_episode_s=10.0,
                           env_config={"vehicles_density": 3.0})  # hit at 7.8 s before the fix
    driver, planner = runner.driver, runner.planner
    driver.reset(seed=25029)
    planner.reset()
    while driver.time < 6.4 - 1e-9:
        driver.follow(planner.plan(driver.world_state()), runner.period)
    state = driver.world_state()
    backing = [(i, g.target_lane_index) for i, g in mobil_lane_changes(state) if float(g.state[3]) < 0.0]
    assert [lane for _, lane in backing] == [("0", "1", 0)]  # from lane 1, away from the ego's lane 2
    assert state.ego_lane_index == ("0", "1", 2)
    assert state.others[backing[0][0]].lane_index == ("0", "1", 1)
    metrics = runner.run(25029).metrics
    assert metrics["emergency_plans"] >= 1
    assert not metrics["crashed"] and not metrics["offroad"], metrics["crash"]


def test_dense_seed_26077_swerves_at_speed_from_a_car_backing_down_its_lane():
    """highway-fast-v0 at ``vehicles_density`` 3.5, seed 26077 (unseen, found in mplib 0.6.26's batches with 0.6.25's
    code): a car 40 m ahead in the ego's lane backed towards it at 12 m/s, speeding up to 20 m/s (highway-env's IDM in
    reverse: with a negative speed, its desired gap grows with the speed squared, and it keeps accelerating backwards).
    At 5.3 m/s, every stop, every swerve braking at 3 m/s² or more and the fallback stop met its predicted box; too fast
    to creep, the ego stood and was hit (ego-caused by the rule). Driving into the next lane at its speed, braking at
    1 m/s² at most, clears every box, and is now the last answer before the fallback."""
    from sim import EpisodeRunner

    metrics = EpisodeRunner("highway-fast-v0", "primitives", bundled_library(), max_episode_s=14.0,
                            env_config={"vehicles_density": 3.5}).run(26077).metrics  # hit at 10.6 s before
    assert metrics["emergency_plans"] >= 1
    assert not metrics["crashed"] and not metrics["offroad"], metrics["crash"]
