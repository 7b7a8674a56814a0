"""Hostile logs through every command that reads logs: exit 2 with one line naming the file, or counted skips.

Unit mistakes (degrees, km/h, position jumps), magnitudes (1e308 m, 1e305 s), an unterminated quote, and
hypothesis-generated corruptions of a valid log, through inspect, learn, segment, score and split, in-process via
``mplib.cli.main``.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mplib import make_track, planted_tracks, write_log
from mplib._conventions import wrap_angle
from mplib._logs import COLUMNS, load_logs, unit_problem
from mplib.cli import main
from mplib.errors import DataError

HEADER = ",".join(COLUMNS)


@pytest.fixture(scope="module")
def lib(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("fuzzlib")
    train = root / "train.csv"
    write_log(train, planted_tracks(8, seed=1).tracks)
    path = root / "lib.json"
    assert main(["learn", str(train), "-o", str(path), "--primitives", "3", "--quiet"]) == 0
    return path


def _drive(n: int = 60, dt: float = 0.1, v: float = 12.0, heading: float = 0.4) -> dict[str, np.ndarray]:
    """A gentle curve driven at speed v, positions consistent with heading and speed."""
    t = np.arange(n) * dt
    h = heading + 0.2 * np.sin(t / 3)
    x = np.r_[0.0, np.cumsum(v * np.cos(h[:-1]) * dt)]
    y = np.r_[0.0, np.cumsum(v * np.sin(h[:-1]) * dt)]
    return {"t": t, "x": x, "y": y, "h": h, "v": np.full(n, v)}


def _lines(d: dict[str, np.ndarray], track: str = "1") -> list[str]:
    cols = [np.asarray(c, dtype=float).tolist() for c in (d["t"], d["x"], d["y"], wrap_angle(d["h"]), d["v"])]
    return [f"L,S,{track},{t!r},{x!r},{y!r},{h!r},{v!r}" for t, x, y, h, v in zip(*cols, strict=True)]


def _write(tmp_path: Path, lines: list[str], name: str = "log.csv") -> Path:
    p = tmp_path / name
    p.write_text("\n".join([HEADER, *lines]) + "\n")
    return p


def _log_commands(log: Path, lib: Path, out: Path, skip: bool) -> list[list[str]]:
    extra = ["--skip-bad-rows"] if skip else []
    return [["inspect", str(log), *extra], ["learn", str(log), "-o", str(out / "l.json"), "--primitives", "2",
                                            "--quiet", *extra],
            ["segment", str(log), "--library", str(lib), *extra], ["score", str(log), "--library", str(lib), *extra],
            ["split", str(log), "-o", str(out / "split"), *extra]]


def _bad_unit_log(tmp_path: Path, kind: str) -> Path:
    good, bad = _drive(), _drive()
    if kind == "degrees":
        bad["h"] = np.degrees(bad["h"])
    elif kind == "km/h":
        bad["v"] = bad["v"] * 3.6
    elif kind == "jump":
        bad["x"] = bad["x"] + 50.0 * (np.arange(bad["x"].size) >= 30)
    return _write(tmp_path, _lines(good, "good") + _lines(bad, "bad"))


REASONS = {"degrees": "headings look like degrees", "km/h": "speeds look like km/h", "jump": "position jump"}


@pytest.mark.parametrize("kind", sorted(REASONS))
def test_unit_mistakes_strict_exit_2_naming_file_and_track(kind, tmp_path, lib, capsys):
    log = _bad_unit_log(tmp_path, kind)
    for argv in _log_commands(log, lib, tmp_path, skip=False):
        assert main(argv) == 2, argv
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and str(log) in err and "track L/S/bad" in err and "Traceback" not in err, err
    with pytest.raises(DataError, match=REASONS[kind].split()[0]):
        load_logs([log])


@pytest.mark.parametrize("kind", sorted(REASONS))
def test_unit_mistakes_skip_mode_counts_the_track(kind, tmp_path, capsys):
    log = _bad_unit_log(tmp_path, kind)
    tracks, report = load_logs([log], skip_bad_rows=True)
    assert [t.track_id for t in tracks] == ["good"]
    assert report.n_tracks_skipped == {REASONS[kind]: 1}
    assert main(["inspect", str(log), "--skip-bad-rows", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["n_tracks_skipped"] == {REASONS[kind]: 1}
    assert main(["inspect", str(log), "--skip-bad-rows"]) == 0
    assert f"skipped tracks, {REASONS[kind]}: 1" in capsys.readouterr().out


def test_unit_checks_accept_the_bundled_data(bundled):
    tracks, report = bundled
    assert report.n_tracks == 1_106 and report.n_tracks_skipped == {"shorter than 2 s": 326, "fewer than 3 samples": 4}
    assert not any(unit_problem(t) for t in tracks)


def test_unit_checks_flag_the_bundled_data_in_wrong_units(bundled):
    """The thresholds separate: real data passes, the same data in wrong units fails (if it moves enough)."""
    tracks = [t for t in bundled[0] if t.speed.mean() > 5.0][:40]
    for tr in tracks:
        base = dict(t=tr.t, x=tr.x, y=tr.y, heading=wrap_angle(tr.heading), speed=tr.speed)
        kmh = make_track("L", "S", "1", **{**base, "speed": tr.speed * 3.6})
        assert unit_problem(kmh)[0] == "speeds look like km/h"
        jump = make_track("L", "S", "1", **{**base, "y": tr.y + 20.0 * (np.arange(tr.n) >= tr.n // 2)})
        assert unit_problem(jump)[0] == "position jump"
    flagged = 0
    for tr in tracks:
        deg = make_track("L", "S", "1", tr.t, tr.x, tr.y, np.degrees(wrap_angle(tr.heading)), tr.speed)
        flagged += unit_problem(deg) is not None
    assert flagged >= 0.9 * len(tracks)


def test_noisy_simulated_and_planted_tracks_pass():
    rng = np.random.default_rng(0)
    for tr in planted_tracks(10, seed=3).tracks:
        assert unit_problem(tr) is None
        noisy = make_track("L", "S", "1", tr.t, tr.x + rng.normal(0, 0.1, tr.n), tr.y + rng.normal(0, 0.1, tr.n),
                           tr.heading + rng.normal(0, 0.01, tr.n), np.abs(tr.speed + rng.normal(0, 0.1, tr.n)))
        assert unit_problem(noisy) is None


@pytest.mark.parametrize("column, value, needle", [
    ("x_m", "1e308", "x_m: value '1e308' is out of range"),
    ("t_s", "1e305", "t_s: value '1e305' is out of range"),
    ("speed_mps", "1e5", "speed_mps: value '1e5' is out of range"),
])
def test_magnitudes_are_bounded(column, value, needle, tmp_path, lib, capsys):
    lines = _lines(_drive())
    fields = lines[7].split(",")
    fields[COLUMNS.index(column)] = value
    lines[7] = ",".join(fields)
    log = _write(tmp_path, lines)
    for argv in _log_commands(log, lib, tmp_path, skip=False):
        assert main(argv) == 2, argv
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and f"{log}, row 9" in err and needle in err, err
    # skip mode: the row is dropped and counted, and learn runs to the end without a traceback
    rc = main(["learn", str(log), "-o", str(tmp_path / "l.json"), "--primitives", "1", "--skip-bad-rows",
               "--quiet", "--json"])
    out = json.loads(capsys.readouterr().out)
    assert rc == 0 and out["load"]["n_rows_skipped"] == {"value out of range": 1}


def test_every_row_of_1e305_times_skipped_then_refused(tmp_path, capsys):
    d = _drive()
    lines = [ln.replace(f",{t!r},", f",{t * 1e305 + 1e305!r},", 1) for ln, t in zip(_lines(d), d["t"].tolist(),
                                                                                    strict=True)]
    log = _write(tmp_path, lines)
    assert main(["learn", str(log), "-o", str(tmp_path / "l.json"), "--skip-bad-rows"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "No usable track" in err and "value out of range" in err


def test_unterminated_quote_named_at_its_row_and_counted(tmp_path, capsys):
    lines = _lines(_drive(n=60))
    lines[10] = lines[10].replace("L,S,1,", 'L,"S,1,', 1)  # row 12 opens a quote that never closes
    log = _write(tmp_path, lines)
    assert main(["inspect", str(log)]) == 2
    err = capsys.readouterr().err
    assert f"{log}, row 12: unterminated quote" in err and err.count("\n") == 1
    tracks, report = load_logs([log], skip_bad_rows=True)
    assert report.n_rows_skipped == {"unterminated quote": 1} and report.n_rows == 60
    assert sum(t.n for t in tracks) == 60  # the one lost row is interpolated back (resampled), nothing else lost
    # a second broken line elsewhere: both counted, each named by its own row in the messages
    lines[40] = lines[40] + '"'
    tracks, report = load_logs([_write(tmp_path, lines, "two.csv")], skip_bad_rows=True)
    assert report.n_rows_skipped == {"unterminated quote": 2}
    assert any("row 12" in m for m in report.messages)


def test_score_reports_skipped_rows(tmp_path, lib, capsys):
    """Issue 8: score dropped 283 of 300 rows without a word."""
    lines = _lines(_drive(n=300))
    for i in range(17, 300):
        lines[i] = lines[i].replace(",12.0", ",fast")
    log = _write(tmp_path, lines + _lines(_drive(n=50), "b"))
    assert main(["score", str(log), "--library", str(lib), "--skip-bad-rows"]) == 0
    out = capsys.readouterr().out
    assert "skipped rows: 283 of 350 (non-numeric value: 283)" in out
    assert "skipped tracks: 1 (shorter than 2 s: 1)" in out  # the 17 rows left of track 1
    assert main(["score", str(log), "--library", str(lib), "--skip-bad-rows", "--json"]) == 0
    payload = json.loads(capsys.readouterr().out)
    assert payload["load"]["n_rows_skipped"] == {"non-numeric value": 283} and payload["load"]["n_rows"] == 350


@pytest.mark.parametrize("command", ["inspect", "learn", "segment", "score", "split"])
def test_every_log_command_reports_skips(command, tmp_path, lib, capsys):
    lines = _lines(_drive(n=80)) + _lines(_drive(n=60), "b")
    lines[5] = lines[5].replace(",12.0", ",nan")
    log = _write(tmp_path, lines)
    argv = {c[0]: c for c in _log_commands(log, lib, tmp_path, skip=True)}[command]
    if command == "learn":
        argv = [a if a != "2" else "1" for a in argv]
    assert main(argv) == 0, capsys.readouterr().err
    text = capsys.readouterr().out
    assert "skipped rows" in text and "NaN or inf value" in text
    assert main([*argv, "--json"]) == 0
    payload = json.loads(capsys.readouterr().out)
    load = payload.get("load", payload)  # inspect puts the report at the top level
    assert load["n_rows_skipped"] == {"NaN or inf value": 1}


# ----------------------------------------------------------------------------------------------- hypothesis
_TOKENS = st.sampled_from(["", "nan", "inf", "-inf", "1e308", "-1e305", "1e309", "abc", '"', '"x"', "0x10", " ",
                           "1,2", "\t", "0", "-1", "3.6e2", "\u00e9", "1e-320", "10.0", "NaN"])


@st.composite
def corrupted_logs(draw) -> str:
    d = _drive(n=draw(st.integers(25, 60)), v=draw(st.sampled_from([0.0, 0.3, 12.0])))
    rows = [r.split(",") for r in _lines(d)]
    for _ in range(draw(st.integers(0, 6))):
        i = draw(st.integers(0, len(rows) - 1))
        action = draw(st.sampled_from(["field", "drop", "extra", "dup", "swap"]))
        if action == "field":
            rows[i][draw(st.integers(0, 7))] = draw(_TOKENS)
        elif action == "drop":
            rows[i] = rows[i][:-1]
        elif action == "extra":
            rows[i] = [*rows[i], draw(_TOKENS)]
        elif action == "dup":
            rows.insert(i, list(rows[i]))
        else:
            j = draw(st.integers(0, len(rows) - 1))
            rows[i], rows[j] = rows[j], rows[i]
    newline = draw(st.sampled_from(["\n", "\r\n"]))
    bom = draw(st.sampled_from(["", "\ufeff"]))
    return bom + newline.join([HEADER, *(",".join(r) for r in rows)]) + newline


def _check_outcome(rc: int, err: str, log: Path) -> None:
    assert "Traceback" not in err
    if rc != 0:
        assert rc == 2 and err.count("\n") == 1 and str(log) in err, err


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(text=corrupted_logs(), skip=st.booleans())
def test_hypothesis_logs_inspect(text, skip, tmp_path, capsys):
    log = tmp_path / "h.csv"
    log.write_text(text, encoding="utf-8", newline="")
    rc = main(["inspect", str(log), "--json", *(["--skip-bad-rows"] if skip else [])])
    out, err = capsys.readouterr()
    _check_outcome(rc, err, log)
    payload = json.loads(out, parse_constant=lambda c: pytest.fail(f"non-strict JSON {c}"))
    if rc == 0:
        assert sum(payload["n_rows_skipped"].values()) <= payload["n_rows"]
        assert skip or not payload["n_rows_skipped"]  # strict mode never drops a row silently
    else:
        assert payload["error"]["command"] == "inspect" and str(log) in payload["error"]["message"]


@settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(text=corrupted_logs(), skip=st.booleans())
def test_hypothesis_logs_every_command(text, skip, tmp_path, lib, capsys):
    log = tmp_path / "h.csv"
    log.write_text(text, encoding="utf-8", newline="")
    for argv in _log_commands(log, lib, tmp_path, skip):
        rc = main(argv)
        _check_outcome(rc, capsys.readouterr().err, log)


def test_skip_mode_counts_add_up(tmp_path):
    """Every data row is either kept in a track or counted as skipped (rows of skipped tracks aside)."""
    lines = _lines(_drive(n=50))
    lines[3] = lines[3].replace("L,S,1,", "L,S,1,oops,", 1)  # wrong field count
    lines[9] = lines[9].replace(",12.0", ",-3")  # negative speed
    lines[20] = lines[19]  # duplicated timestamp
    tracks, report = load_logs([_write(tmp_path, lines)], skip_bad_rows=True)
    assert report.n_rows == 50
    assert report.n_rows_skipped == {"wrong number of fields": 1, "negative speed": 1, "duplicated timestamp": 1}
    assert tracks[0].n == 50 and tracks[0].resampled  # three rows lost, interpolated onto the 0.1 s grid
    assert math.isclose(tracks[0].duration, 4.9)
