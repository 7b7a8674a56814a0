"""Closed-loop tests: seeded short episodes per scenario, determinism, metrics and the CLI."""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest

from mplib.errors import ParameterError
from sim import evaluate, human_likeness
from sim._evaluate import comfort_samples, human_samples

warnings.filterwarnings("ignore", category=DeprecationWarning)


@pytest.fixture(scope="module")
def library():
    # the default library of `mplib evaluate` (learned from the bundled logs, ~5 s once per process)
    from mplib import bundled_library

    return bundled_library()


def _check_common(result, episodes):
    assert result["episodes"] == episodes
    assert len(result["per_episode"]) == episodes
    assert result["decisions"] > 0 and result["plan_ms_p50"] is not None
    for key in ("collision_rate", "offroad_rate", "success_rate"):
        assert 0.0 <= result[key] <= 1.0
    json.dumps(result)  # JSON-able


@pytest.fixture(scope="module")
def highway_fast(library):
    return evaluate("highway-fast-v0", "primitives", library, episodes=2, seed=0, progress=False)


def test_highway_fast_primitives_safe_and_fast(highway_fast):
    r = highway_fast
    _check_common(r, 2)
    assert r["collision_rate"] == 0.0 and r["offroad_rate"] == 0.0 and r["success_rate"] == 1.0
    # IDM/MOBIL drives about 21 m/s; under RSS the ego no longer overtakes through short gaps (issue 9)
    assert r["mean_speed_mps"] > 21.0
    assert r["acc_max"] <= 6.0 + 1e-6 and r["collision_ego_caused_rate"] == 0.0
    assert r["human_likeness"] is not None and r["human_likeness"] >= 0.0


def test_evaluation_is_deterministic(library, highway_fast):
    again = evaluate("highway-fast-v0", "primitives", library, episodes=2, seed=0, progress=False)
    from sim._evaluate import TIMING_KEYS as timing  # wall-clock, the only thing allowed to differ

    for a, b in zip(highway_fast["per_episode"], again["per_episode"], strict=True):
        assert {k: v for k, v in a.items() if k not in timing} == {k: v for k, v in b.items() if k not in timing}
    for key in ("mean_speed_mps", "jerk_p95", "lat_acc_p95", "human_likeness", "min_ttc_s_p5"):
        assert again[key] == highway_fast[key]


@pytest.mark.parametrize("env_id", ["merge-v0", "roundabout-v0"])
def test_other_scenarios_primitives_no_collision(library, env_id):
    r = evaluate(env_id, "primitives", library, episodes=2, seed=0, progress=False)
    _check_common(r, 2)
    assert r["collision_rate"] == 0.0
    assert r["success_rate"] == 1.0


def test_intersection_primitives_yields_without_collision(library):
    r = evaluate("intersection-v0", "primitives", library, episodes=2, seed=0, progress=False)
    _check_common(r, 2)
    assert r["arrived_rate"] is not None
    assert r["collision_rate"] == 0.0 and r["success_rate"] == 1.0  # time limit reached or arrived, no crash
    assert r["offroad_rate"] == 0.0
    assert r["distance_m"] > 60.0  # crosses the junction instead of waiting at the stop line all episode


def test_highway_fast_seed_37_no_collision(library):
    """Regression: closing on a slow leader with the next lane taken used to end in a rear-end crash at 9.4 s."""
    r = evaluate("highway-fast-v0", "primitives", library, episodes=1, seed=37, progress=False)
    assert r["collision_rate"] == 0.0 and r["success_rate"] == 1.0
    assert r["mean_speed_mps"] > 20.0


def test_highway_v0_short_no_collision(library):
    r = evaluate("highway-v0", "primitives", library, episodes=1, seed=0, progress=False, max_episode_s=8.0)
    _check_common(r, 1)
    assert r["collision_rate"] == 0.0
    assert r["mean_speed_mps"] > 20.0


def test_baselines(library):
    idm = evaluate("highway-fast-v0", "idm", None, episodes=1, seed=0, progress=False)
    assert idm["collision_rate"] == 0.0 and 15.0 < idm["mean_speed_mps"] < 26.0
    assert idm["replan_period_s"] == pytest.approx(0.2)  # every frame
    idle = evaluate("highway-fast-v0", "idle", None, episodes=1, seed=0, progress=False)
    assert idle["lane_changes"] == 0
    # constant 25 m/s; this seed ends in a rear-end crash, whose impact frame shortens the last step a little
    assert idle["per_episode"][0]["mean_speed_mps"] == pytest.approx(25.0, abs=0.05)


def test_bad_arguments_raise_parameter_error(library):
    with pytest.raises(ParameterError, match="env_id"):
        evaluate("nope-v0", "idm", None, episodes=1)
    with pytest.raises(ParameterError, match="policy"):
        evaluate("merge-v0", "greedy", None, episodes=1)
    with pytest.raises(ParameterError, match="episodes"):
        evaluate("merge-v0", "idm", None, episodes=0)
    with pytest.raises(ParameterError, match="library"):
        evaluate("merge-v0", "primitives", None, episodes=1)


def test_comfort_samples_and_human_likeness():
    t = np.arange(0, 10, 0.05)
    v = 10.0 + 0.5 * t  # constant acceleration 0.5 m/s², no jerk
    theta = 0.1 * t  # ω = 0.1 rad/s -> lateral acceleration 0.1 v
    s = comfort_samples(t, theta, v)
    np.testing.assert_allclose(s["acc"], 0.5, atol=1e-9)
    np.testing.assert_allclose(s["jerk"], 0.0, atol=1e-9)
    grid = np.arange(t[0], t[-1] + 1e-9, 0.1)
    np.testing.assert_allclose(s["lat_acc"], 0.1 * np.interp(grid, t, v), atol=1e-9)
    human = human_samples()
    assert human_likeness(human) == pytest.approx(0.0, abs=1e-12)
    assert human_likeness({k: np.zeros(10) for k in human}) > 0.0


def test_cli_evaluate_json(capsys):
    from mplib.cli import main

    assert main(["evaluate", "--env", "highway-fast-v0", "--policy", "idm", "--episodes", "1", "--json",
                 "--quiet"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["env"] == "highway-fast-v0" and out["policy"] == "idm"
    assert main(["evaluate", "--env", "merge-v0", "--policy", "idm", "--episodes", "0"]) == 2
    assert main(["evaluate", "--env", "merge-v0", "--policy", "primitives", "--library", "/no/such.json",
                 "-n", "1"]) == 2
    try:  # usage errors exit 2 (returned, or raised by argparse)
        code = main(["evaluate", "--env", "nope", "--policy", "idm"])
    except SystemExit as exc:
        code = exc.code
    assert code == 2


def test_cli_evaluate_configs(tmp_path, capsys):
    from mplib.cli import main

    cfg = tmp_path / "planner.json"
    cfg.write_text('{"prediction": "constant_speed"}')
    assert main(["evaluate", "--env", "highway-fast-v0", "--policy", "idm", "--episodes", "1", "--json", "--quiet",
                 "--env-config", '{"duration": 2, "vehicles_density": 1.5}', "--planner-config", str(cfg)]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["env_config"] == {"duration": 2, "vehicles_density": 1.5} and out["time_limit_s"] == 2.0
    assert out["planner_config_overrides"] == {"prediction": "constant_speed"}
    assert out["per_episode"][0]["duration_s"] == pytest.approx(2.0, abs=0.25)
    for bad in (["--env-config", "{not json"], ["--env-config", "[1, 2]"], ["--planner-config", '{"nope": 1}'],
                ["--planner-config", '{"rss_ego_brake": -1}'], ["--env-config", str(tmp_path / "missing.json")]):
        capsys.readouterr()
        assert main(["evaluate", "--env", "merge-v0", "--policy", "idm", "--episodes", "1", *bad]) == 2
        err = capsys.readouterr().err.strip()
        assert err.count("\n") == 0 and bad[0] in err and "Traceback" not in err


@pytest.mark.parametrize(("ego_speed", "partner_heading", "ego_caused"),
                         [(3.0, 0.0, False), (0.0, 0.2, False), (-1.5, 0.0, True), (3.0, 2.0, True)])
def test_the_crash_rule_blames_a_backing_ego_for_what_it_meets_behind(ego_speed, partner_heading, ego_caused):
    """The collision rule: a road user that runs into the ego from behind (its centre behind the ego's, heading within
    60° of the ego's) is *other*, unless the ego was backing into it (``planner._search.reverse_escape``); one that
    comes from the side counts against the ego."""
    from types import SimpleNamespace

    from sim._evaluate import _crash_report

    ego = SimpleNamespace(state=lambda: np.array([0.0, 0.0, 0.0, ego_speed]), lane_index=("a", "b", 0))
    partner = SimpleNamespace(position=np.array([-5.5, 0.3]), heading=partner_heading, crashed=True, speed=4.0,
                              lane_index=("a", "b", 0))
    driver = SimpleNamespace(ego=ego, road=SimpleNamespace(vehicles=[ego, partner], objects=[]), time=3.0)
    report = _crash_report(driver)
    assert report["ego_caused"] is ego_caused
    assert report["lon_m"] == pytest.approx(-5.5) and report["ego_speed_mps"] == pytest.approx(ego_speed)
