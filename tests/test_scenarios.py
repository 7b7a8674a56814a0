"""Every scenario: a documented time limit, and a short closed-loop smoke episode through the driver."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from conftest import road_network

from mplib import toy_library
from sim import SCENARIOS
from sim._evaluate import EpisodeRunner, time_limit

warnings.filterwarnings("ignore", category=DeprecationWarning)

NEW = ("exit-v0", "two-way-v0", "u-turn-v0", "racetrack-v0", "lane-keeping-v0")


def test_every_scenario_has_a_time_limit_and_a_success_definition():
    assert set(NEW) <= set(SCENARIOS)
    for sc in SCENARIOS.values():
        assert math.isfinite(sc.time_limit_s) and sc.time_limit_s > 0
        assert sc.success and sc.gym_id.startswith("mplib/Primitive")
    # merge-v0 and two-way-v0 have no duration of their own: a fixed cap, which a 'duration' override cannot move
    for env_id in ("merge-v0", "two-way-v0", "lane-keeping-v0"):
        assert not SCENARIOS[env_id].uses_duration
        assert time_limit(env_id, {"duration": 5}) == SCENARIOS[env_id].time_limit_s
    assert time_limit("highway-fast-v0", {"duration": 5}) == 5.0
    assert SCENARIOS["exit-v0"].has_destination and SCENARIOS["intersection-v0"].has_destination


@pytest.mark.parametrize("env_id", NEW)
@pytest.mark.parametrize("policy", ["primitives", "idm"])
def test_smoke_episode(env_id, policy):
    """Three seconds of driving: the substitute ego satisfies each env's reward, observation and termination."""
    runner = EpisodeRunner(env_id, policy, toy_library() if policy == "primitives" else None, max_episode_s=3.0)
    try:
        res = runner.run(0)
        assert runner.driver.observe() is not None
        assert math.isfinite(runner.driver.reward())
    finally:
        runner.close()
    m = res.metrics
    assert m["duration_s"] > 0 and m["decisions"] >= 1
    assert (m["arrived"] is None) == (not SCENARIOS[env_id].has_destination)
    for key in ("collision_ego_caused", "collision_other", "acc_p95", "acc_max", "plan_cpu_ms_p50"):
        assert key in m
    if policy == "primitives" and res.acc.size:
        assert float(np.max(res.acc)) <= 6.0 + 1e-6  # the vehicle's longitudinal limits, frame to frame


def test_env_config_reaches_highway_env():
    runner = EpisodeRunner("highway-fast-v0", "idm", env_config={"lanes_count": 2, "vehicles_count": 5,
                                                                 "duration": 2})
    try:
        assert runner.driver.config["lanes_count"] == 2 and runner.limit == 2.0
        res = runner.run(1)
        assert {tuple(v.lane_index)[2] for v in runner.driver.road.vehicles} <= {0, 1}
        assert res.metrics["duration_s"] == pytest.approx(2.0, abs=0.25)
    finally:
        runner.close()


def test_exit_route_leads_to_the_exit_lane():
    """exit-v0's ego gets the exit as destination, and the route cost pulls it towards the exit lane."""
    import gymnasium as gym

    from planner import PlannerConfig, WorldState
    from planner._road import route_lane_chain, route_lanes
    from planner._search import build_context

    env = gym.make("exit-v0")
    env.reset(seed=0)
    u = env.unwrapped
    u.vehicle.position = np.array([380.0, 0.0])
    u.vehicle.on_state_update()
    state = WorldState.from_env(env)
    assert state.route is not None and state.route[-1][:2] == ("2", "exit")
    ctx = build_context(state, PlannerConfig(), 8.0)
    chain = route_lane_chain(state.road.network, state.ego_lane_index, state.ego[:2], state.route)
    lanes = route_lanes(state.road.network, chain)
    assert lanes is not None and lanes[-2] == ("1", "2", int(u.config["lanes_count"]))
    assert ctx.route_path is not ctx.path
    assert ctx.route_path.lane_indices[-1][:2] == ("2", "exit")  # the route cost's path ends on the ramp ...
    assert all(li[1] != "exit" for li in ctx.path.lane_indices)  # ... the ego's own path stays on its lane
    env.close()


def test_episode_does_not_depend_on_scenarios_run_before_it() -> None:
    # highway-env's intersection-v0 overwrites the traffic class's IDM parameters when it builds its vehicles;
    # the driver restores them, so the same seed gives the same highway episode whatever ran before
    from sim import EpisodeRunner, TrajectoryDriver

    def highway() -> dict:
        runner = EpisodeRunner("highway-fast-v0", "idle")
        try:
            return {k: v for k, v in runner.run(3).metrics.items() if "ms" not in k}
        finally:
            runner.close()

    before = highway()
    junction = TrajectoryDriver("intersection-v0")
    junction.reset(seed=0)
    junction.close()
    assert highway() == before


@pytest.mark.parametrize("intersection_first", [
    # the defaults were recorded at the first reset, after ``gym.make``: with intersection-v0 as the process's first
    # env its construction had already set the intersection's IDM on the class, and every later episode used it
    "from sim import TrajectoryDriver\nd = TrajectoryDriver('intersection-v0'); d.reset(seed=0); d.close()\n",
    # an intersection-v0 made with ``gym.make`` before mplib's first driver (another test of the process, a user's
    # script) had changed the class already, and the driver recorded its values as the defaults: the CI suite's
    # in-process sweep reference then disagreed with fresh Dask workers
    "e = gym.make('intersection-v0'); e.reset(seed=0); e.close()\nfrom sim import TrajectoryDriver\n",
], ids=["through_the_driver", "with_gym_make_before_the_driver"])
def test_traffic_defaults_survive_an_intersection_as_the_first_env_of_a_process(intersection_first: str) -> None:
    """intersection-v0 writes its IDM parameters onto highway-env's traffic classes; every later episode of the
    process must drive with highway-env's own defaults again, however that intersection was made."""
    import subprocess
    import sys

    code = (
        "import warnings; warnings.filterwarnings('ignore')\n"
        "import gymnasium as gym, highway_env\n"
        "from highway_env.vehicle.behavior import IDMVehicle as I, LinearVehicle as L\n"
        "keys = ('DISTANCE_WANTED', 'COMFORT_ACC_MAX', 'COMFORT_ACC_MIN', 'TIME_WANTED')\n"
        "pristine = [getattr(c, k) for c in (I, L) for k in keys]\n"
        + intersection_first +
        "assert [getattr(c, k) for c in (I, L) for k in keys] != pristine, 'intersection-v0 no longer changes it'\n"
        "h = TrajectoryDriver('two-way-v0'); h.reset(seed=0); h.close()\n"
        "assert [getattr(c, k) for c in (I, L) for k in keys] == pristine, [getattr(I, k) for k in keys]\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]


def test_lane_gaps_find_the_racetrack_strip_and_nothing_else():
    """racetrack-v0's slant f -> g: lane centres 5.087 m apart at a width of 5 m leave 8.7 cm of non-road."""

    from planner._road import lane_gaps

    for env_id, expected in (("racetrack-v0", {(("f", "g", 0), ("f", "g", 1)), (("f", "g", 1), ("f", "g", 0))}),
                             ("highway-v0", set()), ("roundabout-v0", set()), ("exit-v0", set())):
        lanes = list(road_network(env_id).lanes_dict().items())
        gap = lane_gaps(lanes)
        assert {(lanes[i][0], lanes[j][0]) for i, j in zip(*np.nonzero(gap), strict=True)} == expected, env_id


def test_no_lane_change_across_the_racetrack_strip():
    """racetrack-v0 seed 501 (seeds 500-539, unseen): a lane change on the slant crossed the strip between its
    lanes, where highway-env finds the ego's centre in no lane. Edges may no longer move between such lanes."""
    from mplib import bundled_library

    runner = EpisodeRunner("racetrack-v0", "primitives", bundled_library(), env_config={"duration": 30})
    try:
        m = runner.run(501).metrics
    finally:
        runner.close()
    assert not m["offroad"] and not m["crashed"] and m["duration_s"] == pytest.approx(30.0, abs=0.1)


@pytest.mark.parametrize(("env_id", "seed"), [("roundabout-v0", 44), ("racetrack-v0", 4)])
def test_the_ego_stays_on_the_road_as_highway_env_judges_it(env_id, seed):
    """highway-env's ``Vehicle.on_road`` looks only at the lane closest by distance and heading. At the
    roundabout's entry (seed 44) the ego cut 0.13 m past that lane's edge while inside a neighbouring lane, and on
    the racetrack (seed 4) a plan touched a curve's inside edge by 1 cm between two 0.3 s on-road samples. Edges
    and the curve candidate plan are now checked by that rule, between their samples too."""
    from mplib import bundled_library

    config = {"duration": 30} if env_id == "racetrack-v0" else None
    runner = EpisodeRunner(env_id, "primitives", bundled_library(), env_config=config)
    try:
        m = runner.run(seed).metrics
    finally:
        runner.close()
    assert not m["offroad"] and not m["crashed"] and m["success"]


def test_a_path_across_the_strip_is_caught_between_samples():
    """Two samples 0.3 s apart on either side of the racetrack strip (each inside a lane, so both on the road)
    cross it; two samples inside lane 0 do not, nor does a crossing far beyond the slant's ends."""
    from types import SimpleNamespace

    from planner._road import lane_gaps
    from planner._search import _crosses_strips

    net = road_network("racetrack-v0")
    lanes = [(("f", "g", k), net.get_lane(("f", "g", k))) for k in (0, 1)]
    ctx = SimpleNamespace(lanes=lanes, lane_gap=lane_gaps(lanes))
    lane0 = lanes[0][1]
    in0 = [lane0.position(10.0, 0.0), lane0.position(13.0, 1.0)]  # stays in lane 0
    across = [lane0.position(10.0, 1.5), lane0.position(13.0, -1.5 - 5.087)]  # lane 0 to lane 1 (r < 0 side)
    if abs(float(lanes[1][1].local_coordinates(across[1])[1])) > 2.5:  # lane 1 lies on the other side
        across = [lane0.position(10.0, -1.5), lane0.position(13.0, 1.5 + 5.087)]
    far = [lane0.position(-60.0, 1.5), lane0.position(-57.0, 6.0)]
    pts = np.array([in0, across, far], dtype=float)
    valid = np.ones(pts.shape[:2], dtype=bool)
    got = _crosses_strips(ctx, pts[:, :1], valid[:, :1], pts[:, 1])
    assert got.tolist() == [False, True, False]
    for k in (0, 1):  # both ends of the crossing are on the road by the planner's own test
        assert lanes[k][1].on_lane(across[k]) or lanes[1 - k][1].on_lane(across[k])


def test_lanes_shared_with_oncoming_traffic_are_two_way_lane_0_and_nothing_else():
    """two-way-v0's overtaking lane lies on top of the oncoming lane; no other scenario has such lanes (the oncoming
    RSS check and the overtaking rule apply only there)."""
    from planner._search import shared_opposite_lanes

    assert shared_opposite_lanes(road_network("two-way-v0")) == {("a", "b", 0), ("b", "a", 0)}
    for env_id in ("highway-v0", "merge-v0", "roundabout-v0", "intersection-v0", "exit-v0", "u-turn-v0",
                   "racetrack-v0", "lane-keeping-v0"):
        assert shared_opposite_lanes(road_network(env_id)) == frozenset(), env_id


def test_an_overtake_on_two_way_is_finished_or_not_begun():
    """two-way-v0 seed 1003 (unseen): the ego began an overtake in the oncoming lane that it could not finish, could
    not cut back in behind the car it was passing, and stopped in the oncoming lane, nose to nose with an oncoming
    car that had stopped for it, for the rest of the episode (mean speed 6.7 m/s; 10 of seeds 1000-1011 alike). A
    plan that enters the oncoming lane must now leave it within the horizon."""
    from mplib import bundled_library

    runner = EpisodeRunner("two-way-v0", "primitives", bundled_library())
    try:
        m = runner.run(1003).metrics
    finally:
        runner.close()
    assert not m["crashed"] and not m["offroad"] and m["mean_speed_mps"] > 15.0, m["mean_speed_mps"]
