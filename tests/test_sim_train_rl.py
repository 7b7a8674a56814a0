"""experiments/train_rl.py without stable-baselines3: clear message; env factory and evaluation work."""

from __future__ import annotations

import importlib.util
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


def test_env_factory_and_evaluation_with_a_fixed_policy() -> None:
    script = load_script()
    env = script.make_env("mplib/PrimitiveHighwayFast-v0", None, 0, 1, 1)
    assert env.action_space.n == len(env.unwrapped.library)

    class Fixed:
        def predict(self, obs: Any, deterministic: bool = True) -> tuple[int, None]:
            return 1, None

    env.unwrapped.driver.config["duration"] = 3
    report = script.evaluate(Fixed(), env, episodes=1, seed=0)
    assert report["episodes"] == 1 and np.isfinite(report["mean_return"]) and report["mean_speed_mps"] > 0
