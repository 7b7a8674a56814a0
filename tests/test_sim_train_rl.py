"""experiments/train_rl.py: clear message without SB3; env factories, outcome bookkeeping, and a tiny real run."""

from __future__ import annotations

import csv
import importlib.util
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]


def load_script() -> Any:
    spec = importlib.util.spec_from_file_location("train_rl", ROOT / "experiments" / "train_rl.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.skipif(importlib.util.find_spec("stable_baselines3") is not None, reason="SB3 is installed")
def test_missing_sb3_gives_one_line_and_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    script = load_script()
    with pytest.raises(SystemExit) as exc:
        script.main(["--out", str(tmp_path / "rl")])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "stable-baselines3" in err[0]
    assert "torch" not in sys.modules


class Fixed:
    def __init__(self, action: Any) -> None:
        self.action = action

    def predict(self, obs: Any, deterministic: bool = True) -> tuple[Any, None]:
        return self.action, None


def test_both_envs_and_the_episode_outcomes() -> None:
    script = load_script()
    prim = script.make_env("primitive", "highway-fast-v0", None, (-2.0, 0.0, 2.0), {"duration": 4})
    assert prim.action_space.n == 9  # 3 lanes targets × 3 speed changes
    row = script.run_episode("primitive", prim, Fixed(1), seed=0)  # keep lane, keep speed
    assert row["length_s"] == pytest.approx(4.0) and row["truncated"] and row["end"] == "time_limit"
    assert row["mean_speed"] == pytest.approx(25.0, abs=0.5) and not row["crashed"] and not row["offroad"]
    meta = script.make_env("meta", "highway-fast-v0", config={"duration": 4})
    row = script.run_episode("meta", meta, Fixed(1), seed=0)  # IDLE
    assert row["length_s"] == pytest.approx(4.0) and row["truncated"] and row["mean_speed"] > 15.0


def test_offroad_is_reported_as_offroad_not_as_success() -> None:
    script = load_script()
    env = script.make_env("primitive", "highway-fast-v0", None, (0.0,), {"duration": 20})
    left = 1  # lanes (0, -1, 1) × (0.0,): index 1 is "lane -1", which ends on the edge lane
    inner = env.unwrapped

    class Drift:
        def predict(self, obs: Any, deterministic: bool = True) -> tuple[Any, None]:
            return (left if inner.driver.ego.lane_index[2] > 0 else -1), None

    original = env.action

    def action(index: Any) -> Any:
        if index == -1:  # keep steering out of the road, as a bad policy might
            goal = np.array([float(inner.action_space["goal"].high[0]), 0.0])
            return {"primitive": inner.fitting_primitive(goal, 2.0), "goal": goal, "duration": np.array([2.0])}
        return original(index)

    env.action = action  # type: ignore[method-assign]
    row = script.run_episode("primitive", env, Drift(), seed=0)
    assert row["offroad"] or row["crashed"]
    assert row["end"] in ("offroad", "crash") and not row["truncated"]
    summary = script.summarize([row])
    assert summary["offroad_rate"] + summary["collision_rate"] == 1.0


def test_tiny_training_run_writes_every_output(tmp_path: Path) -> None:
    pytest.importorskip("stable_baselines3")
    script = load_script()
    out = tmp_path / "rl"
    assert script.main(["--algo", "dqn", "--timesteps", "40", "--eval-episodes", "1", "--out", str(out),
                        "--speed-changes", "0"]) == 0
    for name in ("config.json", "curve.csv", "curve.png", "episodes.csv", "table.csv", "table.md", "report.json",
                 "models/dqn_primitive_seed0.zip", "models/dqn_shielded_seed0.zip", "models/dqn_meta_seed0.zip"):
        assert (out / name).is_file(), name
    table = list(csv.DictReader((out / "table.csv").open()))
    assert [r["env"] for r in table] == ["primitive", "shielded", "meta"]
    report = json.loads((out / "report.json").read_text())
    assert all(0.0 <= r["collision_rate"] <= 1.0 for r in report["table"])
