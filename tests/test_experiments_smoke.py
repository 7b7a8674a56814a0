"""Smoke tests of experiments/segmentation_table.py and benchmarks/bench_learn.py on small subsets of real data,
and of benchmarks/bench_prediction.py on one intersection episode."""

from __future__ import annotations

import importlib.util
import math
import sys
from pathlib import Path
from types import ModuleType

import numpy as np
import pytest

from mplib._logs import load_logs, write_log

ROOT = Path(__file__).resolve().parents[1]


def _load(rel: str, name: str) -> ModuleType:
    spec = importlib.util.spec_from_file_location(name, ROOT / rel)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def seg_table() -> ModuleType:
    return _load("experiments/segmentation_table.py", "_smoke_segmentation_table")


@pytest.fixture(scope="module")
def bench() -> ModuleType:
    return _load("benchmarks/bench_learn.py", "_smoke_bench_learn")


@pytest.fixture(scope="module")
def subset(bundled, seg_table):
    tracks, _ = bundled
    return seg_table.quick_subset(tracks, 40, seed=0)


@pytest.fixture(scope="module")
def fits(subset, seg_table):
    return seg_table.learn_both(subset, 6, seed=0)


# ------------------------------------------------------------------------------------------------ experiment
def test_quick_subset_is_seeded_and_keeps_the_figure_tracks(bundled, seg_table, subset) -> None:
    tracks, _ = bundled
    again = seg_table.quick_subset(tracks, 40, seed=0)
    assert [t.key for t in again] == [t.key for t in subset]
    assert len(subset) == 40
    assert len({t.key for t in subset}) == 40
    n_type1_all = sum(seg_table.is_type1(t) for t in tracks)
    assert sum(seg_table.is_type1(t) for t in subset) == n_type1_all  # all type-1 tracks kept
    assert any(t.location.startswith("comma2k19") for t in subset)


def test_type_definitions(subset, seg_table) -> None:
    types = seg_table.track_types(subset)
    t1, t2 = types[seg_table.TYPE1], types[seg_table.TYPE2]
    assert t1 and t2
    assert not {t.key for t in t1} & {t.key for t in t2}
    for t in t1:
        assert t.location.startswith("USA_Lanker")
        assert abs(t.heading[-1] - t.heading[0]) >= math.radians(45.0) - 1e-12
    assert all(t.location.startswith(("USA_US101", "comma2k19")) for t in t2)


def test_table1_counts(subset, fits, seg_table) -> None:
    rows = seg_table.table1_rows(subset, fits["probs"].segmentations_, fits["emgmm"].segmentations_)
    assert [r["type"] for r in rows] == [seg_table.TYPE1, seg_table.TYPE2]
    by_key = {s.key: s for s in fits["probs"].segmentations_}
    for r, members in zip(rows, seg_table.track_types(subset).values(), strict=True):
        assert r["n_tracks"] == len(members)
        assert r["n1"] == sum(by_key[t.key].n1 for t in members)
        # Probs only deactivates initial cut points
        assert 0 <= r["n2_probs"] <= r["n1"]
        assert r["n2_emgmm"] >= 0
        assert r["n1_per_10s"] == pytest.approx(10 * r["n1"] / r["duration_s"], rel=1e-2, abs=1e-2)
    md = seg_table.table1_markdown(rows, {"cuts": {"smooth_window_s": 2.0, "dead_band_rad_s": 5e-4,
                                                   "min_segment_s": 0.4}, "n_tracks": 40, "hours": 0.1,
                                          "scope": "a subset of", "n_primitives": 6, "seed": 0, "p_c": 0.5,
                                          "max_span": 8, "n_basis": 20})
    table = [ln for ln in md.splitlines() if ln.startswith("|")]
    assert len(table) == 4 and "n2 (EM-GMM)" in table[0]  # header, rule, one row per type
    assert table[2].startswith(f"| {seg_table.TYPE1} | {rows[0]['n_tracks']} |")


def test_fig3_png(subset, fits, seg_table, tmp_path: Path) -> None:
    reps = seg_table.representative_tracks(subset)
    stems = [stem for stem, _, _ in reps]
    assert "comma_i280" in stems and "lankershim_left_turn" in stems and "lankershim_right_turn" in stems
    stem, title, trk = next(r for r in reps if r[0] == "lankershim_right_turn")
    segs = {m: {s.key: s for s in fits[m].segmentations_}[trk.key] for m in ("probs", "emgmm")}
    libs = {m: fits[m].library_ for m in ("probs", "emgmm")}
    summary = seg_table.plot_fig3(trk, title, segs, libs, tmp_path / f"fig3_{stem}.png")
    png = tmp_path / f"fig3_{stem}.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20_000
    assert summary["probs"]["n2"] == segs["probs"].n2 and summary["n1"] == segs["probs"].n1


def test_generalisation_metrics(subset, seg_table) -> None:
    res = seg_table.generalisation(subset, 0.25, 6, seed=0)
    assert res["n_train"] + res["n_test"] == len(subset) and res["n_test"] >= 5
    for key in ("probs", "emgmm", "emgmm_own_cuts"):
        r = res["methods"][key]
        for k in seg_table.SCORE_KEYS:
            assert np.isfinite(r[k]), (key, k)
        assert r["d_pos_ratio"] == pytest.approx(r["d_pos_m"] / r["d_pos_shapefree_m"])
        assert 0 < r["n_segments"] <= r["n_segments_all"]
        assert r["d_pos_m"] <= r["d_pos_p95_m"] * 10  # the mean cannot be far above the 95th percentile
    md = seg_table.generalisation_markdown(res)
    assert "| Probs |" in md and "Target d_pos / shape-free" in md


def test_parser_rejects_bad_fraction(seg_table) -> None:
    parser = seg_table.build_parser()
    assert parser.parse_args([]).test_fraction == 0.25
    with pytest.raises(SystemExit):
        parser.parse_args(["--test-fraction", "1.5"])


# ------------------------------------------------------------------------------------------------ benchmark
def test_replicate_perturbs_copies_only(bundled, bench) -> None:
    tracks = bundled[0][:5]
    rep = bench.replicate(tracks, 3, seed=1)
    assert len(rep) == 15 and len({t.key for t in rep}) == 15
    for orig, same in zip(tracks, rep[:5], strict=True):
        assert same is orig
    for k in (1, 2):
        for orig, cp in zip(tracks, rep[5 * k:5 * (k + 1)], strict=True):
            assert cp.scenario == f"{orig.scenario}~rep{k}" and cp.n == orig.n
            d = cp.heading - orig.heading
            moving = orig.speed > 1.0  # the heading is held (not perturbed) while stopped
            if moving.sum() > 10:
                assert 1e-4 < np.std(d[moving]) < 2e-3
            assert 0 < np.max(np.abs(cp.x - orig.x)) < 0.1
    again = bench.replicate(tracks, 3, seed=1)
    assert all(np.array_equal(a.heading, b.heading) for a, b in zip(rep, again, strict=True))


def test_fit_scaling_recovers_planted_laws(bench) -> None:
    n = np.array([1e4, 4e4, 1.6e5])
    seconds = 2e-4 * n**1.3
    rss = 150.0 + 1e-3 * n
    out = bench.fit_scaling(n, seconds, rss, 1e6)
    assert out["time_exponent"] == pytest.approx(1.3, abs=1e-3)
    assert out["time_seconds"] == pytest.approx(2e-4 * 1e6**1.3, rel=1e-3)
    assert out["rss_intercept_mib"] == pytest.approx(150.0, abs=0.1)
    assert out["rss_mib"] == pytest.approx(150.0 + 1e3, rel=1e-3)
    assert out["rss_marginal_mib_per_million_states"] == pytest.approx([1e3, 1e3], rel=1e-3)


def test_run_learn_measures_one_child(bundled, bench, tmp_path: Path) -> None:
    tracks = bundled[0][:12]
    path = tmp_path / "small.csv.gz"
    write_log(path, bench.replicate(tracks, 2, seed=0))
    n_states = sum(t.n for t in load_logs([path])[0])
    res = bench.run_learn(path, tmp_path, seed=0, primitives=4, blas_threads=1)
    assert res["n_tracks"] == 24 and res["n_states"] == n_states
    assert 30.0 < res["peak_rss_mib"] < 4096.0  # an interpreter with numpy, far from the whole machine
    assert 0.0 < res["learn_seconds"] < res["seconds"]
    assert 0 <= res["n2"] <= res["n1"]


# ------------------------------------------------------------------------------------------------ prediction
def test_bench_prediction_scores_the_controller_model_against_the_centre_line() -> None:
    """benchmarks/bench_prediction.py on one intersection episode: every road user is matched at later decisions,
    and turning road users' headings are predicted better with highway-env's controller modelled than with the
    centre-line course (the comparison the README quotes over 12 seeds)."""
    bench_pred = _load("benchmarks/bench_prediction.py", "_smoke_bench_prediction")
    rows = bench_pred._errors("intersection-v0", [0], 13.0)
    model, centre = bench_pred._summary(rows["controller_model"]), bench_pred._summary(rows["centre_line"])
    assert set(model) == set(centre) and "other@0.4s" in model
    for key in ("turning@0.4s", "turning@0.8s"):
        assert model[key]["n"] >= 5
        assert model[key]["heading_p50_rad"] < 0.7 * centre[key]["heading_p50_rad"]
        assert model[key]["lateral_p95_m"] < centre[key]["lateral_p95_m"]


def test_bench_junction_headroom_patches_only_its_clone() -> None:
    """benchmarks/bench_junction_headroom.py: inside its forced-go world the ego has no stop line and, blind,
    highway-env's traffic finds no leader in the ego; outside it both are as before. Its summary counts a failed
    episode as having headroom only where some forced go arrived in that mode."""

    import planner._search as search
    from sim import TrajectoryDriver

    bench_jh = _load("benchmarks/bench_junction_headroom.py", "_smoke_bench_junction_headroom")
    driver = TrajectoryDriver("intersection-v0")
    driver.reset(seed=0)
    road, ego = driver.env.unwrapped.road, driver.env.unwrapped.vehicle
    behind = next(v for v in road.vehicles if v is not ego)
    behind.position = ego.position - 8.0 * np.array([np.cos(ego.heading), np.sin(ego.heading)])
    behind.heading = ego.heading
    lane = road.network.get_closest_lane_index(ego.position, ego.heading)
    assert road.neighbour_vehicles(behind, lane)[0] is ego
    cap = search.cap_at_stop_line
    with bench_jh._go_world(ego, blind=True):
        assert road.neighbour_vehicles(behind, lane)[0] is not ego
        assert search.cap_at_stop_line("path", 1.0, 2.0) == "path"
    with bench_jh._go_world(ego, blind=False):
        assert road.neighbour_vehicles(behind, lane)[0] is ego
    assert road.neighbour_vehicles(behind, lane)[0] is ego and search.cap_at_stop_line is cap
    driver.close()

    def go(t: float, reactive: str, blind: str, clear: float = 2.0) -> dict:
        return {"t_s": t, "reactive": {"end": reactive, "t_end_s": 9.0, "clearance_m": clear},
                "blind": {"end": blind, "t_end_s": 10.0, "clearance_m": clear}}

    rows = [{"seed": 1, "end": "time", "forced_go": [go(0.0, "arrived", "crash"), go(2.0, "arrived", "arrived")]},
            {"seed": 2, "end": "time", "forced_go": [go(0.0, "arrived", "crash")]},
            {"seed": 4, "end": "time", "forced_go": [go(0.4, "arrived", "arrived", clear=0.5)]},
            {"seed": 3, "end": "arrived", "forced_go": [go(0.0, "arrived", "arrived")]}]
    out = bench_jh.summarise(rows)
    assert (out["episodes"], out["arrived"], out["failed"]) == (4, 1, 3)
    assert out["failed_with_headroom_reactive"] == 3 and out["failed_with_headroom_blind"] == 2
    assert out["failed_with_headroom_blind_clear"] == 1
    assert out["earliest_go_blind_clear"] == {1: {"t_s": 2.0, "arrives_s": 10.0, "clearance_m": 2.0}}

    # clearance, grown at front and back: a car 1.2 m behind another clears 0.5 m (not 1.0); one side by side in
    # the next lane (centres 4 m apart) keeps the full clearance; overlapping boxes have none
    class Box:
        def __init__(self, x: float, y: float, heading: float = 0.0) -> None:
            self.position, self.heading, self.LENGTH, self.WIDTH = np.array([x, y]), heading, 5.0, 2.0

    assert bench_jh.clearance(Box(0.0, 0.0), [Box(6.2, 0.0)]) == 0.5
    assert bench_jh.clearance(Box(0.0, 0.0), [Box(0.0, 4.0)]) == bench_jh.CLEARANCE_STEPS[-1]
    assert bench_jh.clearance(Box(0.0, 0.0), [Box(0.0, 4.0), Box(3.0, 3.6, 0.5 * math.pi)]) == 0.0
    assert bench_jh.clearance(Box(0.0, 0.0), [Box(4.0, 0.5)]) == -1.0
    assert bench_jh.clearance(Box(0.0, 0.0), []) == bench_jh.CLEARANCE_STEPS[-1]


def test_bench_rss_speed_bound_inverts_the_rss_distance() -> None:
    """benchmarks/bench_rss_speed_bound.py: the bound is the speed at which the RSS distance equals the gap (the
    closed form of a steady rear vehicle), capped by the limit; with the leader placed 30 m ahead in the ego's lane
    of a highway-env road, that lane's bound is the closed form and the empty lanes get their limit."""
    from planner import PlannerConfig
    from sim import TrajectoryDriver

    bench_rss = _load("benchmarks/bench_rss_speed_bound.py", "_smoke_bench_rss_speed_bound")
    cfg = PlannerConfig.for_env("highway-fast-v0")
    rho, b_ego, b_other, d0 = cfg.rss_response_s, cfg.rss_ego_brake, cfg.rss_other_brake, cfg.rss_min_gap

    def closed_form(gap: float, v_lead: float) -> float:
        c = gap - d0 + v_lead**2 / (2.0 * b_other)  # v rho + v^2 / (2 b_ego) = c
        return (-rho + math.sqrt(rho**2 + 2.0 * c / b_ego)) * b_ego

    for gap, v_lead in ((30.0, 20.0), (8.0, 25.0), (60.0, 0.0)):
        assert bench_rss.rss_speed_bound(gap, v_lead, cfg, 100.0) == pytest.approx(closed_form(gap, v_lead), abs=2e-3)
    assert bench_rss.rss_speed_bound(500.0, 20.0, cfg, 30.0) == 30.0
    assert bench_rss.rss_speed_bound(0.5, 0.0, cfg, 30.0) == 0.0  # inside the standstill gap
    with pytest.raises(SystemExit) as refused:  # no "leader of each lane" on a junction road
        bench_rss.main(["--env", "intersection-v0"])
    assert refused.value.code == 2

    driver = TrajectoryDriver("highway-fast-v0")
    driver.reset(seed=0)
    road, ego = driver.env.unwrapped.road, driver.env.unwrapped.vehicle
    lane_id = ego.lane_index[2]
    leader = next(v for v in road.vehicles if v is not ego)
    road.vehicles[:] = [ego, leader]
    leader.lane_index, leader.lane = ego.lane_index, ego.lane
    leader.position = ego.position + np.array([30.0 + 0.5 * (leader.LENGTH + ego.LENGTH), 0.0])
    leader.speed = 20.0
    bounds = bench_rss.lane_bounds(road, ego, cfg)
    limits = [float(lane.speed_limit) for lane in road.network.graph[ego.lane_index[0]][ego.lane_index[1]]]
    assert bounds[lane_id] == pytest.approx(closed_form(30.0, 20.0), abs=2e-3)
    assert [b for i, b in enumerate(bounds) if i != lane_id] == [lim for i, lim in enumerate(limits) if i != lane_id]
    driver.close()


def test_bench_standstill_moves_flags_turns_on_the_spot_and_moves_while_standing():
    """benchmarks/bench_standstill_moves.py's step rule: a turn is flagged by how much it exceeds max_curvature times
    the distance travelled (beyond the tolerance), and a standing step (the ego and its plan below 0.05 m/s) by any
    move over 2 cm or turn over 0.01 rad; a car driving a 5 m radius at speed is neither."""
    bench_ssm = _load("benchmarks/bench_standstill_moves.py", "_smoke_bench_standstill_moves")
    flags = bench_ssm.step_flags
    # 3526 in mplib 0.6.11: standing, planned to stand, and moved 1.16 m and 1.10 rad
    excess, moved = flags(1.16, 1.10, 0.0, 0.0, 0.2, 0.02)
    assert moved and excess == pytest.approx(1.10 - 0.2 * 1.16)
    # seed 3: 0.134 rad over 3 mm, while moving off
    excess, moved = flags(0.003, -0.134, 0.02, 0.6, 0.2, 0.02)
    assert not moved and excess == pytest.approx(0.134 - 0.0006)
    # driving: 4 m along a 20 m radius turns 0.2 rad, within 0.2 /m
    assert flags(4.0, 0.2, 10.0, 10.0, 0.2, 0.02) == (0.0, False)
    # a standing step that stays within 2 cm and 0.01 rad
    assert flags(0.01, 0.005, 0.0, 0.0, 0.2, 0.02) == (0.0, False)
