"""Recording highway-env episodes into the log schema, and the `mplib record` CLI."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from mplib._logs import load_logs
from mplib.cli import main
from mplib.errors import ParameterError
from sim._record import SensorNoise, record_episodes, record_log


def test_recorded_log_loads_back(tmp_path: Path) -> None:
    path = tmp_path / "rec.csv.gz"
    result = record_log(path, "highway-fast-v0", episodes=2, seed=4, duration_s=3.0)
    tracks, report = load_logs([path], min_duration_s=0.0)
    assert report.n_tracks == len(result.tracks) == 2 * 21  # 20 others + the ego per episode
    assert result.simulation_frequency == 10 and result.sample_rate_hz == 10.0
    keys = {tr.key for tr in tracks}
    assert ("highway-fast-v0", "seed4_ep0", "0") in keys and ("highway-fast-v0", "seed4_ep1", "20") in keys
    for tr in tracks:
        assert tr.dt == pytest.approx(0.1) and tr.n == 31 and tr.t[0] == 0.0
        assert np.all(tr.speed >= 0)
    ego = next(tr for tr in tracks if tr.key == ("highway-fast-v0", "seed4_ep0", "0"))
    # highway-env's ego starts at 25 m/s and drives (IDM) along +x
    assert ego.speed[0] == pytest.approx(25.0) and np.all(np.diff(ego.x) > 0)
    mem = next(tr for tr in result.tracks if tr.key == ego.key)
    np.testing.assert_allclose(ego.x, mem.x, rtol=0, atol=1e-9)


def test_recording_is_deterministic_and_noise_is_seeded() -> None:
    a = record_episodes("highway-fast-v0", 1, seed=1, duration_s=2.0)
    b = record_episodes("highway-fast-v0", 1, seed=1, duration_s=2.0)
    na = record_episodes("highway-fast-v0", 1, seed=1, duration_s=2.0, noise=SensorNoise())
    nb = record_episodes("highway-fast-v0", 1, seed=1, duration_s=2.0, noise=SensorNoise())
    for ta, tb, tna, tnb in zip(a.tracks, b.tracks, na.tracks, nb.tracks, strict=True):
        np.testing.assert_array_equal(ta.x, tb.x)
        np.testing.assert_array_equal(tna.x, tnb.x)
    dx = np.concatenate([tn.x - t.x for tn, t in zip(na.tracks, a.tracks, strict=True)])
    assert 0.07 < dx.std() < 0.13  # position noise 0.1 m


def test_intersection_recording_includes_spawned_vehicles() -> None:
    result = record_episodes("intersection-v0", 1, seed=0, duration_s=6.0, sample_rate_hz=5.0)
    assert result.simulation_frequency == 15
    assert result.episodes[0]["n_vehicles"] >= len(result.tracks) > 1
    assert len({tr.track_id for tr in result.tracks}) == len(result.tracks)


@pytest.mark.parametrize("kwargs", [{"episodes": 0}, {"seed": -1}, {"duration_s": 0.0},
                                    {"sample_rate_hz": float("nan")}, {"ego": "robot"}])
def test_bad_arguments(kwargs: dict[str, object]) -> None:
    args = {"episodes": 1, "seed": 0, **kwargs}
    with pytest.raises(ParameterError):
        record_episodes("highway-fast-v0", **args)  # type: ignore[arg-type]
    with pytest.raises(ParameterError):
        SensorNoise(position_std=-1.0)


def test_cli_record(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "log.csv"
    rc = main(["record", "highway-fast-v0", "--episodes", "1", "--seed", "2", "-o", str(out), "--duration", "2",
               "--noise", "--json", "--quiet"])
    assert rc == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["n_tracks"] == 21 and summary["noise"]["position_std"] == 0.1
    tracks, _ = load_logs([out], min_duration_s=0.0)
    assert len(tracks) == 21


@pytest.mark.parametrize("argv", [["record", "no-such-env-v0", "-o", "x.csv"],
                                  ["record", "highway-fast-v0", "--episodes", "0", "-o", "x.csv"],
                                  ["record", "highway-fast-v0", "-o", "x.txt"]])
def test_cli_record_errors(argv: list[str], tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    argv = [a if a not in ("x.csv", "x.txt") else str(tmp_path / a) for a in argv]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("mplib record: error:")
