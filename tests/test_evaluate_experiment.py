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
    ltp.plot_outcomes(results, tmp_path / "outcomes.png")
    ltp.plot_comfort(results, tmp_path / "comfort.png")
    for name in ("outcomes.png", "comfort.png"):
        data = (tmp_path / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000
    stripped = [{k: v for k, v in r.items() if k != "samples"} for r in results]
    json.dumps(stripped)
    assert np.isfinite(results[0]["mean_speed_mps"])
