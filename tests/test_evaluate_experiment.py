"""Building blocks of experiments/learn_then_plan.py: arguments, episode plan, one evaluation job, table, plots."""

from __future__ import annotations

import importlib.util
import json
import sys
import warnings
from pathlib import Path
from types import ModuleType

import numpy as np
import pytest

warnings.filterwarnings("ignore", category=DeprecationWarning)

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def ltp() -> ModuleType:
    spec = importlib.util.spec_from_file_location("learn_then_plan", ROOT / "experiments" / "learn_then_plan.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules["learn_then_plan"] = mod  # ProcessPoolExecutor pickles its worker by module name
    spec.loader.exec_module(mod)
    return mod


def test_arguments_and_episode_plan(ltp):
    args = ltp.parse_args([])
    assert args.episodes == 3 and args.out == "results/learn_then_plan" and args.envs == list(ltp.ENVS)
    plan = ltp.episode_plan(args)
    assert plan["highway-v0"] == {"episodes": 2, "max_episode_s": 15.0}
    assert plan["merge-v0"] == {"episodes": 3, "max_episode_s": 60.0}
    quick = ltp.episode_plan(ltp.parse_args(["--quick", "--envs", "merge-v0"]))
    assert quick == {"merge-v0": {"episodes": 1, "max_episode_s": 5.0}}
    with pytest.raises(SystemExit):
        ltp.parse_args(["--episodes", "0"])
    with pytest.raises(SystemExit):
        ltp.parse_args(["--envs", "nope-v0"])


def test_one_job_table_and_plots(ltp, tmp_path):
    from mplib import toy_library

    lib_path = tmp_path / "library.json"
    toy_library().save(lib_path)
    video = tmp_path / "clip.gif"
    results = []
    for policy in ltp.POLICIES:
        job = {"env": "highway-fast-v0", "policy": policy, "seed": 0, "library": str(lib_path), "episodes": 1,
               "max_episode_s": 3.0, "video": str(video) if policy == "primitives" else None}
        results.append(ltp._run_one(job))
    again = ltp._run_one({**job, "video": None})
    from sim._evaluate import TIMING_KEYS

    def outcome(r):
        return [{k: v for k, v in e.items() if k not in TIMING_KEYS} for e in r["per_episode"]]

    assert outcome(again) == outcome(results[-1])  # seeded: same outcome
    for r in results:
        assert r["episodes"] == 1 and r["decisions"] > 0 and len(r["samples"]["acc"]) > 0
        assert r["collision_rate"] == 0.0
    assert video.exists() and video.stat().st_size > 1000
    import imageio.v3 as iio

    frames = iio.imread(video, index=None)
    assert frames.shape[0] >= 10 and frames.shape[-1] == 3 and frames.max() > 0  # not black
    table = ltp.markdown_table(results, "toy")
    assert table.count("| highway-fast-v0 |") == 3 and "collision" in table
    # a 3 s cap cut every episode short: success is n/a, not 0%
    assert all(r["n_capped"] == 1 for r in results) and table.count("n/a (1 capped)") == 3
    frames_v = iio.imread(video, index=None)
    assert frames_v.shape[1] == 150 + 16  # the caption bar under each frame
    ltp.plot_outcomes(results, tmp_path / "outcomes.png")
    ltp.plot_comfort(results, tmp_path / "comfort.png")
    for name in ("outcomes.png", "comfort.png"):
        data = (tmp_path / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000
    stripped = [{k: v for k, v in r.items() if k != "samples"} for r in results]
    json.dumps(stripped)
    assert np.isfinite(results[0]["mean_speed_mps"])


def test_success_is_counted_over_uncapped_episodes(ltp):
    def ep(crashed, success, capped):
        return {"crashed": crashed, "success": success, "capped": capped}

    row = {"per_episode": [ep(False, True, True), ep(True, False, False), ep(False, True, False)]}
    assert ltp.success_cell(row) == "50% (1 capped)"
    assert ltp.success_cell({"per_episode": [ep(False, True, True)] * 2}) == "n/a (2 capped)"
    assert ltp.success_cell({"per_episode": [ep(False, True, False)]}) == "100%"
    result = {"env": "highway-v0", "per_episode": [{"crashed": False, "offroad": False, "duration_s": 15.0},
                                                   {"crashed": False, "offroad": False, "duration_s": 12.0},
                                                   {"crashed": True, "offroad": False, "duration_s": 15.0}]}
    ltp.mark_capped(result, 15.0)  # highway-v0's own limit is 40 s: the first ran into the 15 s cap
    assert [e["capped"] for e in result["per_episode"]] == [True, False, False]
    ltp.mark_capped(result, 40.0)  # a cap at the env's own limit never counts
    assert not any(e["capped"] for e in result["per_episode"])
