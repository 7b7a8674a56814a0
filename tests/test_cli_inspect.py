from __future__ import annotations

import json
import subprocess
import sys

import pytest
from conftest import valid_rows

from mplib.cli import main


def _json(capsys, argv):
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert out.count("\n") == 1  # exactly one JSON object
    return json.loads(out)


def test_inspect_bundled_json(capsys):
    s = _json(capsys, ["inspect", "--json"])
    assert s["n_tracks"] == 1_106 == len(s["tracks"])
    assert s["n_tracks_skipped"] == {"shorter than 2 s": 326, "fewer than 3 samples": 4}
    assert s["n_tracks_resampled"] == 1 and s["resampled_tracks"] == ["comma2k19_I-280/Example_1/0"]
    assert s["sample_rates_hz"] == [10.0]
    assert set(s["tracks"][0]) == {"location", "scenario", "track_id", "n_states", "duration_s", "n1"}
    assert s["n1"] == sum(t["n1"] for t in s["tracks"])
    assert s["n_states"] == sum(t["n_states"] for t in s["tracks"])
    assert s["cuts_per_10s"] == pytest.approx(10 * s["n1"] / s["duration_s"], rel=1e-3)
    assert 2.5 <= s["cuts_per_10s"] <= 6.0 and 1.2 <= s["median_segment_s"] <= 3.0
    locs = {loc["location"]: loc for loc in s["locations"]}
    assert sum(loc["n_tracks"] for loc in locs.values()) == s["n_tracks"]
    assert locs["comma2k19_I-280"]["n_resampled"] == 1


def test_inspect_human_summary(capsys):
    assert main(["inspect"]) == 0
    out = capsys.readouterr().out
    assert "tracks: 1106 kept, 330 skipped, 1 resampled" in out
    assert "shorter than 2 s: 326" in out and "initial cuts n1:" in out and "per 10 s" in out
    assert "USA_US101-3" in out and "comma2k19_I-280" in out
    assert len(out.splitlines()) < 60  # per location, not per track


def test_inspect_tracks_listing_and_options(capsys, write_csv):
    path = write_csv(valid_rows(n_tracks=3, n=25))
    assert main(["inspect", str(path), "--tracks"]) == 0
    out = capsys.readouterr().out
    rows = [ln.split() for ln in out.splitlines() if ln.startswith("LOC")]
    assert len(rows) == 1 + 3  # the location table row, then one row per track
    assert [r[2] for r in rows[1:]] == ["0", "1", "2"] and all(r[3] == "25" for r in rows[1:])
    s = _json(capsys, ["inspect", str(path), "--json", "--min-duration", "3"])
    assert s["n_tracks"] == 0 and s["n_tracks_skipped"] == {"shorter than 3 s": 3}
    assert s["cuts_per_10s"] is None and s["median_segment_s"] is None
    s = _json(capsys, ["inspect", str(path), "--json", "--dead-band", "0", "--min-segment", "0"])
    assert s["cut_config"]["dead_band_rad_s"] == 0.0 and s["n_tracks"] == 3


def test_inspect_skip_bad_rows(capsys, write_csv):
    lines = valid_rows(n_tracks=2, n=30)
    lines[3] = lines[3].replace(",10.000", ",fast")
    lines[33] = lines[33].replace(",10.000", ",nan")
    path = write_csv(lines)
    assert main(["inspect", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"{path}, row 5" in err and "speed_mps" in err
    s = _json(capsys, ["inspect", str(path), "--json", "--skip-bad-rows"])
    assert s["n_rows_skipped"] == {"non-numeric value": 1, "NaN or inf value": 1}
    assert s["n_tracks"] == 2 and s["n_tracks_resampled"] == 2
    assert main(["inspect", str(path), "--skip-bad-rows"]) == 0
    assert "skipped rows, non-numeric value: 1" in capsys.readouterr().out


def test_inspect_bad_parameter_exit_2(capsys):
    assert main(["inspect", "--min-duration", "-1"]) == 2
    assert main(["inspect", "--dead-band", "-1"]) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 2 and all(line.startswith("mplib inspect: error:") for line in err)


@pytest.mark.parametrize("content", [b"", b"location,scenario\n1,2\n", b"\x1f\x8bgarbage"])
def test_inspect_bad_file_subprocess_exit_2_no_traceback(tmp_path, content):
    path = tmp_path / "bad.csv"
    path.write_bytes(content)
    proc = subprocess.run([sys.executable, "-m", "mplib.cli", "inspect", str(path)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    assert proc.stderr.count("\n") == 1 and str(path) in proc.stderr
    assert proc.stdout == ""


def test_inspect_missing_file_subprocess(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "mplib.cli", "inspect", str(tmp_path / "none.csv")],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr and "no such file" in proc.stderr


def test_help_defaults_match_cut_config():
    import dataclasses

    from mplib._cli_inspect import CUT_DEFAULTS
    from mplib._cuts import CutConfig

    d = CutConfig()
    assert CUT_DEFAULTS == {k: getattr(d, k) for k in CUT_DEFAULTS}
    assert set(CUT_DEFAULTS) <= {f.name for f in dataclasses.fields(CutConfig)}
