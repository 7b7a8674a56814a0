from __future__ import annotations

import gzip
import json
import math
import os
from pathlib import Path

import numpy as np
import pytest
from conftest import HEADER, valid_rows
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mplib._logs import (
    COLUMNS,
    STOP_SPEED_MPS,
    bundled_log_paths,
    load_logs,
    make_track,
    observations,
    write_log,
)
from mplib.errors import DataError, ParameterError

# ----------------------------------------------------------------------------- bundled data


def test_bundled_paths_exist():
    paths = bundled_log_paths()
    assert [p.name for p in paths] == ["ngsim_dev.csv.gz", "comma2k19_i280.csv"]
    assert all(p.is_file() for p in paths)


def test_bundled_load(bundled):
    tracks, report = bundled
    assert report.n_rows == 70_334 + 579
    assert report.n_rows_skipped == {}
    # 1,435 NGSIM tracks + 1 comma track; the ones under 2 s are skipped, not dropped silently
    assert report.n_tracks + sum(report.n_tracks_skipped.values()) == 1_436
    assert report.n_tracks == len(tracks) == 1_106
    assert report.n_tracks_skipped == {"shorter than 2 s": 326, "fewer than 3 samples": 4}
    # the comma2k19 minute has 19 dropped GNSS samples (0.2 s steps): resampled to 10 Hz
    assert report.n_tracks_resampled == 1
    (comma,) = [t for t in tracks if t.location == "comma2k19_I-280"]
    assert comma.resampled and comma.n == 598 and comma.dt == pytest.approx(0.1)
    for tr in tracks:
        assert tr.n >= 3 and tr.duration >= 2.0 - 1e-9
        assert np.all(np.diff(tr.t) > 0)
        assert np.allclose(np.diff(tr.t), tr.dt, rtol=0.02)
        assert np.all(np.abs(np.diff(tr.heading)) < math.pi)
        assert -math.pi <= tr.heading[0] <= math.pi
        assert np.all(tr.speed >= 0)
    assert json.loads(json.dumps(report.to_dict()))["n_tracks"] == 1_106


def test_track_properties(bundled):
    tr = bundled[0][0]
    assert tr.key == (tr.location, tr.scenario, tr.track_id)
    assert tr.n == tr.t.shape[0] == tr.x.shape[0] == tr.heading.shape[0]
    assert tr.duration == pytest.approx(tr.t[-1] - tr.t[0])
    assert tr.source.endswith("ngsim_dev.csv.gz")


# ----------------------------------------------------------------------------- bad input, strict


def _replace_field(line: str, col: str, value: str) -> str:
    parts = line.split(",")
    parts[COLUMNS.index(col)] = value
    return ",".join(parts)


@pytest.mark.parametrize("missing", ["t_s", "speed_mps", "track_id"])
def test_missing_column_named(write_csv, missing):
    cols = [c for c in COLUMNS if c != missing]
    lines = [",".join("1" for _ in cols)] * 5
    path = write_csv(lines, header=",".join(cols))
    with pytest.raises(DataError, match=missing) as exc:
        load_logs([path])
    msg = str(exc.value)
    assert str(path) in msg and "row 1" in msg and "\n" not in msg


def test_two_missing_columns_both_named(write_csv):
    path = write_csv(["a,b,c,1,2,3"], header="location,scenario,track_id,t_s,x_m,y_m")
    with pytest.raises(DataError, match="heading_rad, speed_mps"):
        load_logs([path])


def test_extra_columns_and_order_are_free(write_csv):
    cols = ["speed_mps", "extra", *COLUMNS[:-1]]
    lines = [f"5.0,zz,L,S,1,{i / 10:.1f},{i * 0.5},0,0.2" for i in range(30)]
    tracks, _ = load_logs([write_csv(lines, header=",".join(cols))])
    assert len(tracks) == 1
    assert np.allclose(tracks[0].speed, 5.0) and np.allclose(tracks[0].heading, 0.2)


@pytest.mark.parametrize("col, value", [("x_m", "abc"), ("t_s", ""), ("speed_mps", "1.2.3"),
                                        ("heading_rad", "north")])
def test_non_numeric_names_row_and_field(write_csv, col, value):
    lines = valid_rows()
    lines[3] = _replace_field(lines[3], col, value)  # line 5 of the file (header = 1)
    path = write_csv(lines)
    with pytest.raises(DataError) as exc:
        load_logs([path])
    msg = str(exc.value)
    assert f"{path}, row 5" in msg and col in msg and "non-numeric" in msg


@pytest.mark.parametrize("value", ["nan", "NaN", "inf", "-inf", "Infinity", "1e999"])
def test_nan_inf_rejected(write_csv, value):
    lines = valid_rows()
    lines[10] = _replace_field(lines[10], "y_m", value)
    path = write_csv(lines)
    with pytest.raises(DataError, match=r"row 12.*y_m.*not finite"):
        load_logs([path])


def test_negative_speed_rejected(write_csv):
    lines = valid_rows()
    lines[0] = _replace_field(lines[0], "speed_mps", "-1.0")
    with pytest.raises(DataError, match=r"row 2.*negative speed"):
        load_logs([write_csv(lines)])


def test_time_not_increasing(write_csv):
    lines = valid_rows(n_tracks=1)
    lines[7] = _replace_field(lines[7], "t_s", "0.1")  # after t=0.6
    path = write_csv(lines)
    with pytest.raises(DataError, match=r"row 9.*time not strictly increasing.*t_s=0.1 after t_s=0.6"):
        load_logs([path])


def test_duplicate_timestamp(write_csv):
    lines = valid_rows(n_tracks=1)
    lines[7] = _replace_field(lines[7], "t_s", "0.600")
    path = write_csv(lines)
    with pytest.raises(DataError, match=r"row 9.*duplicated timestamp.*also at row 8"):
        load_logs([path])


def test_interleaved_tracks_are_grouped(write_csv):
    a, b = valid_rows(n_tracks=1), [ln.replace("LOC,S1,0", "LOC,S1,7") for ln in valid_rows(n_tracks=1)]
    interleaved = [x for pair in zip(a, b, strict=True) for x in pair]
    tracks, report = load_logs([write_csv(interleaved)])
    assert [t.track_id for t in tracks] == ["0", "7"]
    assert all(t.n == 30 and not t.resampled for t in tracks)


def test_wrong_field_count(write_csv):
    lines = valid_rows()
    lines[4] = lines[4] + ",99"
    with pytest.raises(DataError, match=r"row 6: expected 8 fields, got 9"):
        load_logs([write_csv(lines)])


def test_empty_file(tmp_path):
    path = tmp_path / "empty.csv"
    path.write_text("")
    with pytest.raises(DataError, match="empty file"):
        load_logs([path])


def test_header_only(write_csv):
    with pytest.raises(DataError, match="no data rows"):
        load_logs([write_csv([])])


def test_unreadable_gzip(tmp_path):
    bad = tmp_path / "bad.csv.gz"
    bad.write_bytes(b"this is not gzip at all")
    with pytest.raises(DataError, match="unreadable gzip") as exc:
        load_logs([bad])
    assert str(bad) in str(exc.value)
    trunc = tmp_path / "trunc.csv.gz"
    trunc.write_bytes(gzip.compress(("\n".join([HEADER, *valid_rows()]) + "\n").encode())[:-12])
    with pytest.raises(DataError, match="unreadable gzip"):
        load_logs([trunc])


def test_missing_file_and_directory(tmp_path):
    with pytest.raises(DataError, match="no such file"):
        load_logs([tmp_path / "nope.csv"])
    with pytest.raises(DataError, match="directory"):
        load_logs([tmp_path])


def test_not_utf8(tmp_path):
    path = tmp_path / "latin.csv"
    path.write_bytes((HEADER + "\n").encode() + b"L\xe9,S,1,0,0,0,0,0\n")
    with pytest.raises(DataError, match=r"row 2.*UTF-8"):
        load_logs([path])


def test_bad_parameters():
    with pytest.raises(ParameterError, match="min_duration_s"):
        load_logs([], min_duration_s=-1.0)
    with pytest.raises(ParameterError, match="stop_speed_mps"):
        load_logs([], stop_speed_mps=-0.1)


# ----------------------------------------------------------------------------- resampling, short tracks


def test_non_uniform_dt_is_resampled(write_csv):
    # 10 Hz with two dropped samples (t = 0.3 and 1.1 s missing); x = 10 t, heading crossing +-pi
    times = [i / 10 for i in range(30) if i not in (3, 11)]
    lines = []
    for t in times:
        h = math.pi - 0.5 + 0.1 * t * 10 / 3  # unwrapped: crosses pi at t = 1.5 s
        hw = (h + math.pi) % (2 * math.pi) - math.pi
        lines.append(f"L,S,1,{t:.3f},{-10 * t:.4f},0,{hw:.6f},10")  # driving towards -x, heading near pi
    tracks, report = load_logs([write_csv(lines)])
    (tr,) = tracks
    assert tr.resampled and report.n_tracks_resampled == 1
    assert any("resampled" in m for m in report.messages)
    assert tr.dt == pytest.approx(0.1)
    assert tr.n == 30 and np.allclose(np.diff(tr.t), 0.1)
    assert np.allclose(tr.x, -10 * tr.t, atol=1e-3)
    # heading interpolated unwrapped: the missing sample at 1.1 s lies near pi, not near 0
    expected = math.pi - 0.5 + tr.t / 3
    assert np.allclose(tr.heading, expected, atol=1e-5)


def test_small_jitter_is_not_resampled(write_csv):
    rng = np.random.default_rng(0)
    times = np.arange(40) * 0.1 + rng.uniform(-0.0005, 0.0005, 40)
    lines = [f"L,S,1,{t:.4f},{t:.4f},0,0,5" for t in times]
    (tr,), report = load_logs([write_csv(lines)])
    assert not tr.resampled and report.n_tracks_resampled == 0
    assert tr.dt == pytest.approx(0.1, abs=1e-3)


def test_huge_gap_is_an_error_or_skipped(write_csv):
    times = [i / 10 for i in range(20)] + [500.0]
    lines = [f"L,S,1,{t},{t},0,0,5" for t in times]
    path = write_csv(lines)
    with pytest.raises(DataError, match="time gap"):
        load_logs([path])
    tracks, report = load_logs([path], skip_bad_rows=True)
    assert tracks == [] and report.n_tracks_skipped == {"time gap over 100 steps": 1}


def test_short_tracks_are_skipped_and_counted(write_csv):
    lines = valid_rows(n_tracks=1, n=30)                                      # 2.9 s: kept
    lines += [ln.replace("LOC,S1,0", "LOC,S1,1") for ln in valid_rows(n_tracks=1, n=15)]  # 1.4 s
    lines += [ln.replace("LOC,S1,0", "LOC,S1,2") for ln in valid_rows(n_tracks=1, n=2)]   # 2 samples
    path = write_csv(lines)
    tracks, report = load_logs([path])
    assert [t.track_id for t in tracks] == ["0"]
    assert report.n_tracks_skipped == {"shorter than 2 s": 1, "fewer than 3 samples": 1}
    tracks, report = load_logs([path], min_duration_s=1.0)
    assert [t.track_id for t in tracks] == ["0", "1"]
    assert report.n_tracks_skipped == {"fewer than 3 samples": 1}


# ----------------------------------------------------------------------------- skip_bad_rows


def test_skip_bad_rows_counts_by_reason(write_csv):
    lines = valid_rows(n_tracks=2, n=30)
    lines[2] = _replace_field(lines[2], "x_m", "oops")        # non-numeric
    lines[4] = _replace_field(lines[4], "speed_mps", "nan")   # NaN
    lines[5] = _replace_field(lines[5], "heading_rad", "inf")  # inf
    lines[8] = _replace_field(_replace_field(lines[7], "x_m", "999"), "y_m", "0")  # duplicate of t=0.7
    lines[12] = _replace_field(lines[12], "t_s", "0.05")      # goes back in time
    lines[40] = lines[40] + ",extra"                          # wrong field count (track 1)
    lines[50] = _replace_field(lines[50], "track_id", "")     # empty key
    path = write_csv(lines)
    with pytest.raises(DataError, match="row 4"):
        load_logs([path])
    tracks, report = load_logs([path], skip_bad_rows=True)
    assert report.n_rows == 60
    assert report.n_rows_skipped == {
        "wrong number of fields": 1,
        "non-numeric value": 1,
        "NaN or inf value": 2,
        "empty key field": 1,
        "duplicated timestamp": 1,
        "time not increasing": 1,
    }
    t0, t1 = tracks
    # 25 and 28 rows remain, with holes: both tracks are resampled back to 30 samples at 10 Hz
    assert t0.resampled and t1.resampled and report.n_tracks_resampled == 2
    assert t0.n == t1.n == 30
    # the duplicate keeps the first row: x at t = 0.7 is the original 7.0, not 999
    i = int(np.argmin(np.abs(t0.t - 0.7)))
    assert t0.x[i] == pytest.approx(7.0)
    assert np.all(np.diff(t0.t) > 0)
    assert len(report.messages) >= 6


def test_skip_bad_rows_empty_result(write_csv):
    lines = [_replace_field(ln, "t_s", "x") for ln in valid_rows()]
    tracks, report = load_logs([write_csv(lines)], skip_bad_rows=True)
    assert tracks == [] and report.n_rows_skipped == {"non-numeric value": 60}


# ----------------------------------------------------------------------------- several files, formats


def test_many_files_and_split_track(tmp_path, write_csv):
    a = valid_rows(n_tracks=2, n=30)
    b = [ln.replace("LOC,S1,0", "LOC,S1,9") for ln in valid_rows(n_tracks=1, n=30)]
    later = [f"LOC,S1,1,{3.0 + i / 10:.3f},{30 + i:.3f},3.5,0.01,10" for i in range(10)]
    tracks, report = load_logs([write_csv(a), write_csv(b + later)])
    assert len(report.files) == 2 and report.n_rows == 100
    keys = [t.track_id for t in tracks]
    assert keys == ["0", "1", "9"]
    (t1,) = [t for t in tracks if t.track_id == "1"]
    assert t1.n == 40 and not t1.resampled
    assert t1.source.split(os.pathsep) == [str(p) for p in report.files]
    # going back in time across files names the second file's row
    back = [f"LOC,S1,0,{i / 10:.3f},0,0,0,1" for i in range(3)]
    p2 = write_csv(back, name="second.csv")
    with pytest.raises(DataError, match=r"second\.csv, row 2.*time not strictly increasing"):
        load_logs([write_csv(a), p2])


def test_crlf_and_quoted_fields(tmp_path):
    lines = valid_rows()
    plain = tmp_path / "plain.csv"
    plain.write_text("\n".join([HEADER, *lines]) + "\n")
    crlf = tmp_path / "crlf.csv"
    crlf.write_bytes(("\r\n".join([HEADER, *lines]) + "\r\n").encode())
    quoted = tmp_path / "quoted.csv"
    quoted.write_text("\n".join([HEADER, *[f'"{ln.split(",")[0]}",' + ",".join(ln.split(",")[1:])
                                           for ln in lines]]) + "\n")
    ref, _ = load_logs([plain])
    for p in (crlf, quoted):
        got, _ = load_logs([p])
        assert [t.key for t in got] == [t.key for t in ref]
        for g, r in zip(got, ref, strict=True):
            assert np.array_equal(g.x, r.x) and np.array_equal(g.t, r.t)
    bad = list(lines)
    bad[3] = '"LOC,S1,0,0.3,3,0,0.01,10'  # unterminated quote swallows the rest
    quoted.write_text("\n".join([HEADER, *bad]) + "\n")
    with pytest.raises(DataError):
        load_logs([quoted])


def test_gzip_detected_by_content(tmp_path):
    path = tmp_path / "log.csv"  # no .gz suffix
    path.write_bytes(gzip.compress(("\n".join([HEADER, *valid_rows()]) + "\n").encode()))
    tracks, _ = load_logs([path])
    assert len(tracks) == 2


@pytest.mark.parametrize("name", ["out.csv.gz", "sub/out.csv"])
def test_write_log_round_trip(bundled, tmp_path, name):
    src = bundled[0][:50] + [t for t in bundled[0] if t.location.startswith("comma")]
    path = tmp_path / name
    write_log(path, src)
    if name.endswith(".gz"):
        assert path.read_bytes()[:2] == b"\x1f\x8b"
    back, report = load_logs([path])
    assert report.n_tracks_resampled == 0  # the resampled comma track is written uniform
    assert [t.key for t in back] == [t.key for t in src]
    for a, b in zip(src, back, strict=True):
        assert a.n == b.n
        for f in ("t", "x", "y", "speed"):
            assert np.array_equal(getattr(a, f), getattr(b, f))
        assert np.allclose(a.heading, b.heading, atol=1e-12)
        assert b.dt == pytest.approx(a.dt)


def test_write_log_wraps_heading(tmp_path):
    t = np.arange(30) * 0.1
    h = 0.5 * t * 10  # 15 rad in total, driven on a circle at 10 m/s (positions agree with the heading)
    x, y = np.r_[0, np.cumsum(np.cos(h[:-1]))], np.r_[0, np.cumsum(np.sin(h[:-1]))]
    tr = make_track("L", "S", "1", t, x, y, h, np.full(30, 10.0))
    path = tmp_path / "w.csv"
    write_log(path, [tr])
    col = COLUMNS.index("heading_rad")
    written = np.array([float(r.split(",")[col]) for r in path.read_text().splitlines()[1:]])
    assert np.all(np.abs(written) <= math.pi)
    (back,), _ = load_logs([path])
    assert np.allclose(back.heading, tr.heading, atol=1e-12)


# ----------------------------------------------------------------------------- heading conventions


def test_heading_unwrap_several_turns():
    t = np.arange(200) * 0.1
    true = -3.0 + 0.35 * t  # 7 rad of left turn over 20 s
    wrapped = np.arctan2(np.sin(true), np.cos(true))
    tr = make_track("L", "S", "1", t, t, t, wrapped, np.full(200, 8.0))
    assert np.allclose(tr.heading, true, atol=1e-12)
    assert tr.heading[-1] - tr.heading[0] == pytest.approx(0.35 * 19.9)


def test_first_heading_is_wrapped():
    t = np.arange(10) * 0.1
    tr = make_track("L", "S", "1", t, t, t, np.full(10, 2 * math.pi + 0.3), np.full(10, 5.0))
    assert np.allclose(tr.heading, 0.3)


def test_heading_held_while_stopped(rng):
    n = 60
    t = np.arange(n) * 0.1
    speed = np.full(n, 5.0)
    speed[:10] = 0.0        # standing at the start
    speed[25:40] = 0.2      # stopped in the middle (below the stop speed)
    speed[40] = STOP_SPEED_MPS  # exactly the stop speed counts as moving
    heading = 0.01 * np.arange(n)
    noisy = heading.copy()
    stopped = speed < STOP_SPEED_MPS
    noisy[stopped] = rng.uniform(-math.pi, math.pi, stopped.sum())  # junk course while standing
    tr = make_track("L", "S", "1", t, t, t, noisy, speed)
    assert np.allclose(tr.heading[:10], heading[10])   # first moving heading
    assert np.allclose(tr.heading[25:40], heading[24])  # last moving heading
    assert np.allclose(tr.heading[~stopped], heading[~stopped])
    d = np.abs(np.diff(tr.heading))
    assert np.all(np.delete(d, 39) < 0.02)  # no junk turns; the only jump is on moving off again
    assert d[39] == pytest.approx(heading[40] - heading[24])
    # the threshold is a parameter
    tr0 = make_track("L", "S", "1", t, t, t, noisy, speed, stop_speed_mps=0.0)
    assert np.allclose(np.mod(tr0.heading[25:40] + math.pi, 2 * math.pi) - math.pi,
                       np.mod(noisy[25:40] + math.pi, 2 * math.pi) - math.pi)


def test_never_moving_track_keeps_first_heading():
    t = np.arange(30) * 0.1
    tr = make_track("L", "S", "1", t, t * 0, t * 0, np.linspace(-3, 3, 30), np.zeros(30))
    assert np.all(tr.heading == -3.0)


def test_stop_hold_in_loaded_file(write_csv):
    lines = [f"L,S,1,{i / 10:.1f},0,0,{(0.3 if i < 20 else 2.5):.2f},{(4.0 if i < 20 else 0.1)}"
             for i in range(40)]
    (tr,), _ = load_logs([write_csv(lines)])
    assert np.allclose(tr.heading, 0.3)


def test_observations():
    t = np.arange(50) * 0.1
    heading = 0.2 * np.sin(t)
    speed = 10 + t
    tr = make_track("L", "S", "1", t, t, t, heading, speed)
    obs = observations(tr)
    assert obs.shape == (50, 2)
    assert obs[0, 0] == 0.0
    assert np.allclose(obs[1:, 0], np.diff(heading))
    assert np.allclose(np.cumsum(obs[:, 0]) + heading[0], heading)
    assert np.array_equal(obs[:, 1], speed)


@pytest.mark.parametrize("kwargs, field", [
    ({"t": [0, 0.1, 0.1]}, "t_s"),
    ({"x": [0, 1]}, "x_m"),
    ({"speed": [1, -1, 1]}, "speed_mps"),
    ({"heading": [0, np.nan, 0]}, "heading_rad"),
    ({"t": [0.0]}, "t_s"),
])
def test_make_track_validation(kwargs, field):
    args = {"t": [0, 0.1, 0.2], "x": [0, 1, 2], "y": [0, 0, 0], "heading": [0, 0, 0], "speed": [1, 1, 1]}
    args.update(kwargs)
    if field == "t_s" and len(args["t"]) == 1:
        args = {k: v[:1] for k, v in args.items()}
    with pytest.raises(DataError, match=field):
        make_track("L", "S", "1", **args)


# ----------------------------------------------------------------------------- property: corruption


_VALID_TEXT = ("\n".join([HEADER, *valid_rows(n_tracks=2, n=25)]) + "\n").encode()


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(edits=st.lists(st.tuples(st.sampled_from(["replace", "delete", "insert", "truncate"]),
                                st.integers(0, len(_VALID_TEXT) - 1),
                                st.sampled_from(list(b"0123456789.,-e\n\"\r xnaNIf\x00\xff"))),
                      min_size=1, max_size=6),
       gz=st.booleans(), skip=st.booleans())
def test_random_corruption_gives_clean_load_or_data_error(tmp_path, edits, gz, skip):
    data = bytearray(_VALID_TEXT)
    for op, pos, byte in edits:
        pos = min(pos, max(len(data) - 1, 0))
        if op == "replace" and data:
            data[pos] = byte
        elif op == "delete" and data:
            del data[pos]
        elif op == "insert":
            data.insert(pos, byte)
        else:
            del data[pos:]
    raw = bytes(data)
    if gz:
        raw = gzip.compress(raw)
        if edits[0][0] == "truncate":  # also corrupt the compressed stream itself
            raw = raw[: edits[0][1] % max(len(raw), 1)]
    path = Path(tmp_path) / ("c.csv.gz" if gz else "c.csv")
    path.write_bytes(raw)
    try:
        tracks, report = load_logs([path], skip_bad_rows=skip)
    except DataError as exc:
        msg = str(exc)
        assert str(path) in msg and "\n" not in msg
        return
    for tr in tracks:
        assert np.all(np.isfinite(tr.heading)) and np.all(np.diff(tr.t) > 0)
        assert observations(tr).shape == (tr.n, 2)
    assert report.n_tracks == len(tracks)
