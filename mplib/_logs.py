"""Trajectory logs: loading, validation, writing and observations.

This module is the data front end of the method of Wang et al. (ITSC 2018), "Learning
to Segment and Represent Motion Primitives from Driving Data": it turns vehicle logs
into tracks, uniformly sampled state sequences, and gives each track the observation
sequence o(t) = [Δθ(t), v(t)] that the segmentation (Sec. III of the paper) works on.

Schema (see ``mplib/data/README.md``): one CSV row per vehicle state with the columns
``location, scenario, track_id, t_s, x_m, y_m, heading_rad, speed_mps``; gzip allowed.
A track is the rows sharing ``(location, scenario, track_id)``, in file order, across
all files loaded together.

Conventions (one definition each, used by the whole project)
-------------------------------------------------------------
- Heading θ is the course angle counter-clockwise from +x [rad]. Logs give it wrapped;
  the loader unwraps it per track (:func:`numpy.unwrap`), with θ(0) in [-π, π].
- Below :data:`STOP_SPEED_MPS` the course angle is undefined (a standing car has no
  course, and headings computed from positions are pure noise there), so the heading is
  held at the last value observed while moving, or, before the first moving sample, at
  the first moving value. A track that never moves keeps its first heading throughout.
- The time step ``dt`` of a track is the median of its time differences. A track whose
  steps differ from the median by more than :data:`DT_TOLERANCE` (relative) is
  resampled onto ``t0 + k·dt`` by linear interpolation (heading interpolated
  unwrapped) and flagged ``resampled``; this is not an error.
- Observation o(t) = [Δθ(t), v(t)], Δθ(t) = θ(t) − θ(t−1) [rad per step], Δθ(0) = 0.

Unit checks
-----------
Each kept track is cross-checked against its own positions (constants ``UNIT_*`` and below, with the
statistics of the bundled data they were chosen from): its headings against the course over ground
atan2(Δy, Δx) (degrees read as radians, or another heading convention, fail), its speeds against the
position differences (km/h or mph fail), and its steps for position jumps (a step far faster than the
reported speed). In strict mode a failing track is a :class:`~mplib.errors.DataError` naming the file and
the track; with ``skip_bad_rows=True`` the track is skipped and counted by reason.

Validation
----------
Every problem raises :class:`~mplib.errors.DataError` with a one-line message naming
the file and the 1-based line (header = row 1) or the field: missing columns, wrong
field count, an unterminated quote (named at the line it starts on), non-numeric,
NaN/inf, out-of-range (``MAX_ABS_*``) or negative-speed values, time not strictly
increasing within a track, duplicated timestamps, an empty file, an unreadable gzip.
With ``skip_bad_rows=True`` bad rows are dropped instead and counted by reason in
:attr:`LoadReport.n_rows_skipped` (a duplicated timestamp keeps the first row). Valid
tracks too short to use are skipped and counted by reason in
:attr:`LoadReport.n_tracks_skipped`.
"""

from __future__ import annotations

import csv
import gzip
import io
import math
import os
import zlib
from collections.abc import Sequence
from dataclasses import dataclass, field
from importlib import resources
from os import PathLike
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from mplib._conventions import wrap_angle
from mplib.errors import DataError, ParameterError

__all__ = [
    "COLUMNS",
    "STOP_SPEED_MPS",
    "Track",
    "LoadReport",
    "bundled_log_paths",
    "load_logs",
    "observations",
    "write_log",
    "make_track",
    "unit_problem",
]

#: Required columns of the log schema, in the order :func:`write_log` writes them.
COLUMNS: tuple[str, ...] = (
    "location", "scenario", "track_id", "t_s", "x_m", "y_m", "heading_rad", "speed_mps",
)
_KEY_COLUMNS = COLUMNS[:3]
_NUM_COLUMNS = COLUMNS[3:]

#: Below this speed the course angle is undefined and the heading is held. [m/s]
STOP_SPEED_MPS = 0.5
#: Largest relative deviation of a time step from the track's median step that still
#: counts as uniform; above it the track is resampled. Covers the rounding of time
#: stamps to 1 ms at 10 Hz. [-]
DT_TOLERANCE = 0.02
#: A gap longer than this many median steps is not interpolated: strict loading raises,
#: ``skip_bad_rows`` skips the track. Guards against a corrupted time stamp turning one
#: track into millions of invented samples. [steps]
MAX_GAP_STEPS = 100
#: Fewest samples a usable track has. [-]
MIN_SAMPLES = 3

# Magnitude bounds of one row: beyond them a value is out of range (a corrupted or foreign field), not data.
#: Largest |t_s|: about 300 years, so Unix-epoch time stamps pass. [s]
MAX_ABS_TIME_S = 1e10
#: Largest |x_m|, |y_m|: ten times the UTM northing range, so projected coordinates pass. [m]
MAX_ABS_POSITION_M = 1e8
#: Largest |heading_rad| (headings are wrapped; unwrapped ones of long loops still pass). [rad]
MAX_ABS_HEADING_RAD = 1e4
#: Largest speed_mps in one row (km/h logs are caught per track, see the unit checks below). [m/s]
MAX_ROW_SPEED_MPS = 1e3

# Unit cross-checks of a track, on windows of UNIT_WINDOW_STEPS steps where the vehicle moves (reported speed
# >= UNIT_MIN_SPEED_MPS and displacement >= UNIT_MIN_DISPLACEMENT_M), skipped below UNIT_MIN_WINDOWS windows.
# Measured on the bundled NGSIM + comma data (1,106 kept tracks, 834 with enough movement):
# median |heading - course| per track is 0.004 rad (median), 0.05 rad (p99), 0.075 rad (max);
# median speed / median position-difference speed is 0.84-1.16 (min-max);
# the largest step speed above the reported speed is 0.9 m/s (median track), 10 m/s (max).
# Degrees read as radians give median errors near 1.5 rad, km/h a ratio of 3.6, so the thresholds below leave a
# margin of 4x (heading), 1.4x (speed) and 3x (jumps) to the real data.
#: Window of the course and displacement-speed estimates. [steps]
UNIT_WINDOW_STEPS = 10
#: Slowest reported speed of a window used by the unit checks. [m/s]
UNIT_MIN_SPEED_MPS = 2.0
#: Shortest displacement of a window used by the unit checks (noise on positions is small against it). [m]
UNIT_MIN_DISPLACEMENT_M = 3.0
#: Fewest moving windows for the heading and speed checks. [-]
UNIT_MIN_WINDOWS = 5
#: Largest median |heading - course from positions| of a track. [rad]
HEADING_COURSE_TOLERANCE_RAD = 0.3
#: Accepted range of median(speed) / median(|Δposition| / Δt). [-]
SPEED_RATIO_RANGE = (0.6, 1.6)
#: A step whose |Δposition| / Δt exceeds the larger reported speed of its ends by this much (and moves at least
#: JUMP_MIN_M) is a position jump. [m/s]
JUMP_EXCESS_MPS = 30.0
#: Smallest step length that can be a jump. [m]
JUMP_MIN_M = 2.0

_ROW_BOUNDS = {"t_s": MAX_ABS_TIME_S, "x_m": MAX_ABS_POSITION_M, "y_m": MAX_ABS_POSITION_M,
               "heading_rad": MAX_ABS_HEADING_RAD, "speed_mps": MAX_ROW_SPEED_MPS}

_GZIP_MAGIC = b"\x1f\x8b"
_PI = math.pi


@dataclass(frozen=True, eq=False)
class Track:
    """One vehicle's uniformly sampled trajectory.

    Attributes
    ----------
    location, scenario, track_id : str
        The track's key in the log schema.
    source : str
        File the track was read from (``"<memory>"`` when built by :func:`make_track`;
        several files are joined by :data:`os.pathsep`).
    t : ndarray of shape (n,)
        Time since the recording window's start [s], strictly increasing, step ``dt``.
    x, y : ndarray of shape (n,)
        Position in a local planar frame [m].
    heading : ndarray of shape (n,)
        Course angle counter-clockwise from +x [rad], unwrapped, held while stopped.
    speed : ndarray of shape (n,)
        Speed [m/s], non-negative.
    dt : float
        Sample step [s] (median of the original steps).
    resampled : bool
        True when the original steps were not uniform and the track was resampled.
    """

    location: str
    scenario: str
    track_id: str
    source: str
    t: NDArray[np.float64]
    x: NDArray[np.float64]
    y: NDArray[np.float64]
    heading: NDArray[np.float64]
    speed: NDArray[np.float64]
    dt: float
    resampled: bool = False

    @property
    def key(self) -> tuple[str, str, str]:
        """``(location, scenario, track_id)``."""
        return (self.location, self.scenario, self.track_id)

    @property
    def n(self) -> int:
        """Number of samples."""
        return int(self.t.shape[0])

    @property
    def duration(self) -> float:
        """``t[-1] - t[0]`` [s]."""
        return float(self.t[-1] - self.t[0])

    def __repr__(self) -> str:
        return (f"Track({self.location!r}, {self.scenario!r}, {self.track_id!r}, n={self.n}, "
                f"dt={self.dt:g}, duration={self.duration:.2f}s, resampled={self.resampled})")


@dataclass
class LoadReport:
    """What :func:`load_logs` read, skipped and changed.

    Attributes
    ----------
    files : list of str
        Files read, in order.
    n_rows : int
        Data rows read (header and blank lines excluded), kept or not.
    n_rows_skipped : dict of str to int
        Rows dropped with ``skip_bad_rows=True``, by reason.
    n_tracks : int
        Tracks returned.
    n_tracks_skipped : dict of str to int
        Valid tracks not returned, by reason (e.g. too short).
    n_tracks_resampled : int
        Returned tracks that were resampled to a uniform step.
    messages : list of str
        Human-readable notes (first bad row per reason, resampled tracks, ...).
    """

    files: list[str] = field(default_factory=list)
    n_rows: int = 0
    n_rows_skipped: dict[str, int] = field(default_factory=dict)
    n_tracks: int = 0
    n_tracks_skipped: dict[str, int] = field(default_factory=dict)
    n_tracks_resampled: int = 0
    messages: list[str] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        """Return the report as a JSON-able dict."""
        return {
            "files": list(self.files),
            "n_rows": int(self.n_rows),
            "n_rows_skipped": {k: int(v) for k, v in self.n_rows_skipped.items()},
            "n_tracks": int(self.n_tracks),
            "n_tracks_skipped": {k: int(v) for k, v in self.n_tracks_skipped.items()},
            "n_tracks_resampled": int(self.n_tracks_resampled),
            "messages": list(self.messages),
        }

    def _skip_rows(self, reason: str, count: int, example: str) -> None:
        if count <= 0:
            return
        if reason not in self.n_rows_skipped:
            self.messages.append(f"skipped rows ({reason}), first: {example}")
        self.n_rows_skipped[reason] = self.n_rows_skipped.get(reason, 0) + int(count)

    def _skip_track(self, reason: str) -> None:
        self.n_tracks_skipped[reason] = self.n_tracks_skipped.get(reason, 0) + 1


def bundled_log_paths() -> list[Path]:
    """Return the bundled logs: NGSIM dev set and the comma2k19 I-280 minute.

    Returns
    -------
    list of pathlib.Path
        ``[ngsim_dev.csv.gz, comma2k19_i280.csv]`` inside the installed ``mplib.data``.
    """
    root = resources.files("mplib.data")
    return [Path(str(root.joinpath(name))) for name in ("ngsim_dev.csv.gz", "comma2k19_i280.csv")]


# --------------------------------------------------------------------------- reading


@dataclass
class _FileRows:
    """Parsed rows of one file (after row-level validation)."""

    path: str
    keys: list[tuple[str, str, str]]
    lines: NDArray[np.int64]      # (m,) 1-based line number of each row
    values: NDArray[np.float64]   # (m, 5) t, x, y, heading, speed


def _read_text(path: str) -> str:
    try:
        if "://" in path:  # an fsspec URL (s3://, gs://, https://, file://, memory://, ...): read it where it is
            import fsspec

            with fsspec.open(path, "rb") as fh:
                raw = fh.read()
        else:
            with open(path, "rb") as fh:
                raw = fh.read()
    except ImportError as exc:  # the URL's filesystem needs a package fsspec does not bring (s3fs, gcsfs, ...)
        raise DataError(f"cannot read this URL ({exc})", path=path) from exc
    except IsADirectoryError as exc:
        raise DataError("is a directory, not a log file", path=path) from exc
    except FileNotFoundError as exc:
        raise DataError("no such file", path=path) from exc
    except OSError as exc:
        raise DataError(f"cannot read file ({exc.strerror or exc})", path=path) from exc
    if raw[:2] == _GZIP_MAGIC or path.endswith(".gz"):
        try:
            raw = gzip.decompress(raw)
        except (OSError, EOFError, zlib.error) as exc:
            raise DataError(f"unreadable gzip file ({exc})", path=path) from exc
    try:
        return raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        line = raw[: exc.start].count(b"\n") + 1
        raise DataError("not UTF-8 text", path=path, row=line) from exc


def _parse_file(path: str, skip_bad_rows: bool, report: LoadReport) -> _FileRows:
    text = _read_text(path)
    if not text.strip():
        raise DataError("empty file (no header, no rows)", path=path)
    if "\r" in text:
        text = text.replace("\r\n", "\n")
    fast = '"' not in text and "\r" not in text  # then every row is one physical line
    rows: list[list[str]] = []
    data: list[str] = []
    lines: list[int] = []
    n_broken = 0
    if fast:
        phys = text.split("\n")
        header = phys[0].split(",") if phys[0] else []
        lines = [i for i, ln in enumerate(phys[1:], start=2) if ln]
        data = [phys[i - 1] for i in lines]
        lens = np.fromiter((ln.count(",") + 1 for ln in data), dtype=np.int64, count=len(data))
    else:
        # One physical line per row (no field of the schema holds a newline): a line with an unterminated
        # quote is bad on its own, instead of swallowing every line after it into one field.
        phys = text.split("\n")
        broken: list[tuple[int, str]] = []
        header = []
        for i, ln in enumerate(phys, start=1):
            if not ln and i > 1:
                continue
            why = "unterminated quote" if ln.count('"') % 2 else ""
            row: list[str] = []
            if not why:
                try:
                    row = next(csv.reader([ln]), [])
                except csv.Error as exc:
                    why = f"malformed CSV ({exc})"
            if i == 1:
                if why:
                    raise DataError(f"header: {why}", path=path, row=1)
                header = row
            elif why:
                broken.append((i, why))
            elif row:
                rows.append(row)
                lines.append(i)
        n_broken = len(broken)
        if broken:
            if not skip_bad_rows:
                raise DataError(broken[0][1], path=path, row=broken[0][0])
            report.n_rows += len(broken)
            for reason in dict.fromkeys(w.split(" (")[0] for _, w in broken):
                hit = [(i, w) for i, w in broken if w.split(" (")[0] == reason]
                report._skip_rows(reason, len(hit), f"{path}, row {hit[0][0]}: {hit[0][1]}")
        lens = np.fromiter((len(r) for r in rows), dtype=np.int64, count=len(rows))
    names = [h.strip() for h in header]
    missing = [c for c in COLUMNS if c not in names]
    if missing:
        raise DataError(f"missing column(s) {', '.join(missing)} in header "
                        f"(expected {','.join(COLUMNS)})", path=path, row=1)
    dup = sorted({c for c in COLUMNS if names.count(c) > 1})
    if dup:
        raise DataError(f"duplicated column(s) {', '.join(dup)} in header", path=path, row=1)
    if not lines:
        if n_broken:
            return _FileRows(path, [], np.empty(0, dtype=np.int64), np.empty((0, 5)))
        raise DataError("no data rows after the header", path=path)
    report.n_rows += len(lines)
    idx = [names.index(c) for c in COLUMNS]
    n_fields = len(names)
    line_arr = np.asarray(lines, dtype=np.int64)

    # Wrong field count: one bad row would break the column split below.
    good_len = lens == n_fields
    if not good_len.all():
        first = int(np.flatnonzero(~good_len)[0])
        msg = f"expected {n_fields} fields, got {int(lens[first])}"
        if not skip_bad_rows:
            raise DataError(msg, path=path, row=lines[first])
        report._skip_rows("wrong number of fields", int((~good_len).sum()),
                          f"{path}, row {lines[first]}: {msg}")
        keep_idx = np.flatnonzero(good_len).tolist()
        if fast:
            data = [data[i] for i in keep_idx]
        else:
            rows = [rows[i] for i in keep_idx]
        line_arr = line_arr[good_len]
    n_rows = int(line_arr.shape[0])
    if n_rows == 0:
        return _FileRows(path, [], line_arr, np.empty((0, 5)))
    cols: list[Sequence[str]]
    if fast:
        flat = ",".join(data).split(",")
        cols = [flat[j::n_fields] for j in range(n_fields)]
    else:
        cols = list(zip(*rows, strict=True))
    bad = np.zeros(n_rows, dtype=bool)
    values = np.empty((n_rows, 5))
    # (mask, reason, message) per problem, for the strict error / the skip report
    problems: list[tuple[NDArray[np.bool_], str, str]] = []
    for j, name in enumerate(_NUM_COLUMNS):
        col = cols[idx[3 + j]]
        try:
            arr = np.array(col, dtype=np.float64)
            nonnum = np.zeros(len(col), dtype=bool)
        except ValueError:
            arr = np.empty(len(col))
            nonnum = np.zeros(len(col), dtype=bool)
            for i, s in enumerate(col):
                try:
                    arr[i] = float(s)
                except ValueError:
                    arr[i] = np.nan
                    nonnum[i] = True
        if nonnum.any():
            k = int(np.flatnonzero(nonnum)[0])
            problems.append((nonnum, "non-numeric value", f"{name}: non-numeric value {col[k]!r}"))
        nonfin = ~nonnum & ~np.isfinite(arr)
        if nonfin.any():
            k = int(np.flatnonzero(nonfin)[0])
            problems.append((nonfin, "NaN or inf value", f"{name}: value {col[k]!r} is not finite"))
        bound = _ROW_BOUNDS[name]
        with np.errstate(invalid="ignore"):
            big = np.isfinite(arr) & (np.abs(arr) > bound)
        if big.any():
            k = int(np.flatnonzero(big)[0])
            problems.append((big, "value out of range", f"{name}: value {col[k]!r} is out of range "
                                                        f"(|{name}| <= {bound:g})"))
        if name == "speed_mps":
            neg = np.isfinite(arr) & (arr < 0)
            if neg.any():
                k = int(np.flatnonzero(neg)[0])
                problems.append((neg, "negative speed", f"{name}: negative speed {col[k]!r}"))
        values[:, j] = arr
    key_cols = [cols[i] for i in idx[:3]]
    for name, col in zip(_KEY_COLUMNS, key_cols, strict=True):
        if all(u.strip() for u in set(col)):
            continue
        empty = np.fromiter((not s.strip() for s in col), dtype=bool, count=len(col))
        if empty.any():
            problems.append((empty, "empty key field", f"{name}: empty value"))

    if problems:
        firsts = [int(np.flatnonzero(m)[0]) for m, _, _ in problems]
        if not skip_bad_rows:
            p = int(np.argmin(firsts))
            raise DataError(problems[p][2], path=path, row=int(line_arr[firsts[p]]))
        for mask, reason, msg in problems:
            newly = mask & ~bad  # count each row once, under its first problem
            if newly.any():
                k = int(np.flatnonzero(newly)[0])
                report._skip_rows(reason, int(newly.sum()), f"{path}, row {int(line_arr[k])}: {msg}")
            bad |= mask
    keep = ~bad
    keys = list(zip(*key_cols, strict=True))
    if bad.any():
        keys = [k for k, ok in zip(keys, keep, strict=True) if ok]
    return _FileRows(path, keys, line_arr[keep], values[keep])


# --------------------------------------------------------------------------- tracks


def _hold_and_unwrap(heading: NDArray[np.float64], speed: NDArray[np.float64],
                     stop_speed: float) -> NDArray[np.float64]:
    """Hold the heading while stopped (before unwrapping, so noise cannot add turns)."""
    h = wrap_angle(heading)
    moving = speed >= stop_speed
    if not moving.all():
        if moving.any():
            idx = np.where(moving, np.arange(h.shape[0]), -1)
            np.maximum.accumulate(idx, out=idx)
            idx[idx < 0] = int(np.flatnonzero(moving)[0])
            h = h[idx]
        else:
            h = np.full_like(h, h[0])
    d = np.diff(h)
    if np.all(np.abs(d) < _PI):
        return h  # nothing to unwrap (the common case; np.unwrap is the slow path)
    return np.unwrap(h)


def _build(location: str, scenario: str, track_id: str, source: str, t: NDArray[np.float64],
           x: NDArray[np.float64], y: NDArray[np.float64], heading: NDArray[np.float64],
           speed: NDArray[np.float64], stop_speed: float) -> Track:
    """Make a track from validated, strictly increasing samples (n >= 2)."""
    h = _hold_and_unwrap(heading, speed, stop_speed)
    with np.errstate(over="ignore", invalid="ignore"):
        steps = np.diff(t)
    srt = np.sort(steps)
    mid = srt.shape[0] // 2
    dt = float(srt[mid] if srt.shape[0] % 2 else 0.5 * (srt[mid - 1] + srt[mid]))  # median
    if not (np.isfinite(dt) and dt > 0 and np.all(np.isfinite(steps))):
        raise DataError(f"track {location}/{scenario}/{track_id}: time stamps out of range",
                        path=source, field="t_s")
    resampled = bool(np.any(np.abs(steps - dt) > DT_TOLERANCE * dt))
    if resampled:
        gap = float(steps.max())
        if gap > MAX_GAP_STEPS * dt:
            raise DataError(f"track {location}/{scenario}/{track_id}: time gap of {gap:g} s is more than "
                            f"{MAX_GAP_STEPS} steps of {dt:g} s", path=source, field="t_s")
        m = int(math.floor((t[-1] - t[0]) / dt * (1.0 + 1e-9))) + 1
        tn = t[0] + dt * np.arange(m)
        x, y = np.interp(tn, t, x), np.interp(tn, t, y)
        h, speed = np.interp(tn, t, h), np.interp(tn, t, speed)
        t = tn
    return Track(location=location, scenario=scenario, track_id=track_id, source=source,
                 t=np.ascontiguousarray(t, dtype=np.float64), x=np.ascontiguousarray(x, dtype=np.float64),
                 y=np.ascontiguousarray(y, dtype=np.float64), heading=np.ascontiguousarray(h),
                 speed=np.ascontiguousarray(speed, dtype=np.float64), dt=dt, resampled=resampled)


def unit_problem(track: Track) -> tuple[str, str] | None:
    """Cross-check a track's units against its positions (see "Unit checks" in the module docstring).

    Parameters
    ----------
    track : Track

    Returns
    -------
    (reason, message) or None
        ``reason`` is the short skip reason (``"headings look like degrees"``, ``"speeds look like km/h"``,
        ``"position jump"``, ...); ``message`` gives the measured figure. None when the track passes.
    """
    x, y, v, h, dt = track.x, track.y, track.speed, track.heading, track.dt
    step = np.hypot(np.diff(x), np.diff(y))
    vmax = np.maximum(v[1:], v[:-1])
    jump = (step > JUMP_MIN_M) & (step / dt > vmax + JUMP_EXCESS_MPS)
    if jump.any():
        i = int(np.flatnonzero(jump)[0])
        return ("position jump", f"position jumps {step[i]:.3g} m in {dt:g} s at t_s={track.t[i + 1]:g} while the "
                                 f"reported speed is {vmax[i]:.3g} m/s (limit: speed + {JUMP_EXCESS_MPS:g} m/s)")
    k = UNIT_WINDOW_STEPS
    if track.n <= k:
        return None
    dx, dy = x[k:] - x[:-k], y[k:] - y[:-k]
    dist = np.hypot(dx, dy)
    mid = np.arange(track.n - k) + k // 2
    moving = (v[mid] >= UNIT_MIN_SPEED_MPS) & (dist >= UNIT_MIN_DISPLACEMENT_M)
    if int(moving.sum()) < UNIT_MIN_WINDOWS:
        return None
    ratio = float(np.median(v[mid][moving]) / np.median(dist[moving] / (k * dt)))
    lo, hi = SPEED_RATIO_RANGE
    if not lo <= ratio <= hi:
        if 3.0 <= ratio <= 4.3:
            return ("speeds look like km/h", f"speeds look like km/h: {ratio:.2f} times the speed from position "
                                             f"differences (accepted: {lo:g}-{hi:g})")
        return ("speed disagrees with positions", f"speeds are {ratio:.2f} times the speed from position "
                                                  f"differences (accepted: {lo:g}-{hi:g})")
    course = np.arctan2(dy[moving], dx[moving])
    err = float(np.median(np.abs(wrap_angle(h[mid][moving] - course))))
    if err > HEADING_COURSE_TOLERANCE_RAD:
        if err > 1.0:  # degrees read as radians scatter the heading: median error near π/2
            return ("headings look like degrees", f"headings look like degrees or another convention: median "
                                                  f"{err:.2f} rad from the course over ground (accepted: "
                                                  f"{HEADING_COURSE_TOLERANCE_RAD:g} rad)")
        return ("heading disagrees with course", f"headings are a median {err:.2f} rad from the course over ground "
                                                 f"(accepted: {HEADING_COURSE_TOLERANCE_RAD:g} rad)")
    return None


def make_track(location: str, scenario: str, track_id: str, t: ArrayLike, x: ArrayLike, y: ArrayLike,
               heading: ArrayLike, speed: ArrayLike, source: str = "<memory>", *,
               stop_speed_mps: float = STOP_SPEED_MPS) -> Track:
    """Build a :class:`Track` from arrays, applying the loader's conventions.

    The heading is wrapped, held while stopped and unwrapped; a non-uniform step is
    resampled to the median step, exactly as :func:`load_logs` does.

    Parameters
    ----------
    location, scenario, track_id : str
        The track's key.
    t : array_like of shape (n,)
        Time [s], strictly increasing, n >= 2.
    x, y : array_like of shape (n,)
        Position [m].
    heading : array_like of shape (n,)
        Course angle [rad], wrapped or not.
    speed : array_like of shape (n,)
        Speed [m/s], non-negative.
    source : str, optional
        Where the samples came from.
    stop_speed_mps : float, optional
        Heading hold threshold [m/s].

    Returns
    -------
    Track

    Raises
    ------
    DataError
        Wrong shapes, non-finite values, negative speed, time not strictly increasing.
    """
    arrays = {}
    for name, a in (("t_s", t), ("x_m", x), ("y_m", y), ("heading_rad", heading), ("speed_mps", speed)):
        try:
            arr = np.asarray(a, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise DataError(f"not numeric ({exc})", path=source, field=name) from exc
        if arr.ndim != 1:
            raise DataError(f"must be 1-D, got shape {arr.shape}", path=source, field=name)
        if not np.all(np.isfinite(arr)):
            raise DataError("contains NaN or inf", path=source, field=name)
        arrays[name] = arr
    n = arrays["t_s"].shape[0]
    for name, arr in arrays.items():
        if arr.shape[0] != n:
            raise DataError(f"has {arr.shape[0]} samples, t_s has {n}", path=source, field=name)
    if n < 2:
        raise DataError(f"a track needs at least 2 samples, got {n}", path=source, field="t_s")
    if np.any(arrays["speed_mps"] < 0):
        raise DataError("negative speed", path=source, field="speed_mps")
    if np.any(np.diff(arrays["t_s"]) <= 0):
        raise DataError("time not strictly increasing", path=source, field="t_s")
    if not (isinstance(stop_speed_mps, (int, float)) and stop_speed_mps >= 0):
        raise ParameterError(f"The 'stop_speed_mps' parameter of make_track must be a float >= 0. "
                             f"Got {stop_speed_mps!r} instead.")
    return _build(str(location), str(scenario), str(track_id), source, arrays["t_s"], arrays["x_m"],
                  arrays["y_m"], arrays["heading_rad"], arrays["speed_mps"], float(stop_speed_mps))


def load_logs(paths: Sequence[str | PathLike[str]] | None = None, *, skip_bad_rows: bool = False,
              min_duration_s: float = 2.0,
              stop_speed_mps: float = STOP_SPEED_MPS) -> tuple[list[Track], LoadReport]:
    """Load and validate trajectory logs; group rows into tracks.

    Parameters
    ----------
    paths : sequence of str or path-like, optional
        CSV or gzip CSV files in the log schema; ``None`` loads :func:`bundled_log_paths`.
        Rows of one key in several files form one track (file order).
    skip_bad_rows : bool, optional
        Drop bad rows and count them by reason instead of raising. Duplicated
        timestamps keep the first row; rows going back in time are dropped. A track
        with a time gap over :data:`MAX_GAP_STEPS` steps is skipped.
    min_duration_s : float, optional
        Tracks shorter than this [s] (``t[-1] - t[0]``, after resampling) or with fewer
        than 3 samples are skipped and counted in ``report.n_tracks_skipped``.
    stop_speed_mps : float, optional
        Heading hold threshold [m/s].

    Returns
    -------
    tracks : list of Track
        In order of first appearance.
    report : LoadReport

    Raises
    ------
    DataError
        On the first problem (strict mode), naming file and row or field.
    """
    if isinstance(min_duration_s, bool) or not isinstance(min_duration_s, (int, float)) \
            or not (min_duration_s >= 0 and math.isfinite(min_duration_s)):
        raise ParameterError(f"The 'min_duration_s' parameter of load_logs must be a finite float >= 0. "
                             f"Got {min_duration_s!r} instead.")
    if not (isinstance(stop_speed_mps, (int, float)) and stop_speed_mps >= 0):
        raise ParameterError(f"The 'stop_speed_mps' parameter of load_logs must be a float >= 0. "
                             f"Got {stop_speed_mps!r} instead.")
    if paths is None:
        paths = bundled_log_paths()
    if isinstance(paths, (str, PathLike)):
        paths = [paths]
    report = LoadReport()
    parsed: list[_FileRows] = []
    for p in paths:
        path = os.fspath(p)
        report.files.append(path)
        parsed.append(_parse_file(path, skip_bad_rows, report))

    # Group rows by key across files, in order of first appearance.
    codes_d: dict[tuple[str, str, str], int] = {}
    codes = np.fromiter((codes_d.setdefault(k, len(codes_d)) for fr in parsed for k in fr.keys),
                        dtype=np.int64)
    if codes.size == 0:
        return [], report
    values = np.concatenate([fr.values for fr in parsed])
    lines = np.concatenate([fr.lines for fr in parsed])
    file_of = np.concatenate([np.full(len(fr.keys), i, dtype=np.int64) for i, fr in enumerate(parsed)])
    order = np.argsort(codes, kind="stable")
    codes, values, lines, file_of = codes[order], values[order], lines[order], file_of[order]
    t_all = values[:, 0]
    same = codes[1:] == codes[:-1]
    with np.errstate(over="ignore", invalid="ignore"):
        step = t_all[1:] - t_all[:-1]
    back = np.flatnonzero(same & (step <= 0)) + 1  # rows not after their predecessor
    keys = list(codes_d)
    keep = np.ones(codes.shape[0], dtype=bool)
    if back.size:
        if not skip_bad_rows:
            # report the earliest offending row in file order
            k = int(back[np.lexsort((lines[back], file_of[back]))[0]])
            loc, scen, tid = keys[codes[k]]
            prev = f"row {int(lines[k - 1])}" + ("" if file_of[k - 1] == file_of[k]
                                                 else f" of {parsed[file_of[k - 1]].path}")
            if step[k - 1] == 0:
                msg = f"duplicated timestamp t_s={t_all[k]:g} in track {loc}/{scen}/{tid} (also at {prev})"
            else:
                msg = (f"time not strictly increasing in track {loc}/{scen}/{tid}: t_s={t_all[k]:g} "
                       f"after t_s={t_all[k - 1]:g} at {prev}")
            raise DataError(msg, path=parsed[file_of[k]].path, row=int(lines[k]), field="t_s")
        starts = np.flatnonzero(np.r_[True, ~same])
        ends = np.r_[starts[1:], codes.shape[0]]
        for g in np.unique(codes[back]):
            a = int(starts[np.searchsorted(codes[starts], g)])
            b = int(ends[np.searchsorted(codes[starts], g)])
            tt = t_all[a:b]
            prev_max = np.maximum.accumulate(tt)[:-1]
            dup = np.r_[False, tt[1:] == prev_max]
            old = np.r_[False, tt[1:] < prev_max]
            for mask, reason in ((dup, "duplicated timestamp"), (old, "time not increasing")):
                if mask.any():
                    k = a + int(np.flatnonzero(mask)[0])
                    report._skip_rows(reason, int(mask.sum()),
                                      f"{parsed[file_of[k]].path}, row {int(lines[k])}: t_s={t_all[k]:g}")
            keep[a:b] &= ~(dup | old)
        codes, values, lines, file_of = codes[keep], values[keep], lines[keep], file_of[keep]

    starts = np.flatnonzero(np.r_[True, codes[1:] != codes[:-1]])
    ends = np.r_[starts[1:], codes.shape[0]]
    tracks: list[Track] = []
    short_reason = f"shorter than {min_duration_s:g} s"
    for a, b in zip(starts.tolist(), ends.tolist(), strict=True):
        loc, scen, tid = keys[codes[a]]
        if b - a < MIN_SAMPLES:
            report._skip_track(f"fewer than {MIN_SAMPLES} samples")
            continue
        files = sorted(set(file_of[a:b].tolist()))
        source = os.pathsep.join(parsed[i].path for i in files)
        v = values[a:b]
        try:
            tr = _build(loc, scen, tid, source, v[:, 0], v[:, 1], v[:, 2], v[:, 3], v[:, 4],
                        float(stop_speed_mps))
        except DataError:
            if not skip_bad_rows:
                raise
            report._skip_track(f"time gap over {MAX_GAP_STEPS} steps")
            continue
        if tr.n < MIN_SAMPLES:
            report._skip_track(f"fewer than {MIN_SAMPLES} samples")
            continue
        if tr.duration < min_duration_s - 1e-9:
            report._skip_track(short_reason)
            continue
        bad_units = unit_problem(tr)
        if bad_units is not None:
            reason, msg = bad_units
            if not skip_bad_rows:
                raise DataError(f"track {loc}/{scen}/{tid}: {msg}", path=source)
            report._skip_track(reason)
            if report.n_tracks_skipped[reason] == 1:
                report.messages.append(f"skipped track {loc}/{scen}/{tid} ({source}): {msg}")
            continue
        if tr.resampled:
            report.n_tracks_resampled += 1
            if report.n_tracks_resampled <= 10:
                report.messages.append(f"resampled track {loc}/{scen}/{tid} to a uniform step of "
                                       f"{tr.dt:g} s ({source})")
        tracks.append(tr)
    report.n_tracks = len(tracks)
    return tracks, report


# --------------------------------------------------------------------------- observations, writing


def observations(track: Track) -> NDArray[np.float64]:
    """Observation sequence o(t) = [Δθ(t), v(t)] of a track.

    Parameters
    ----------
    track : Track

    Returns
    -------
    ndarray of shape (n, 2)
        Column 0: Δθ(t) = θ(t) − θ(t−1) [rad per step], Δθ(0) = 0; column 1: v(t) [m/s].
    """
    obs = np.empty((track.n, 2))
    obs[0, 0] = 0.0
    obs[1:, 0] = np.diff(track.heading)
    obs[:, 1] = track.speed
    return obs


def write_log(path: str | PathLike[str], tracks: Sequence[Track]) -> None:
    """Write tracks in the log schema (gzip when the name ends in ``.gz``).

    Headings are written wrapped to [-π, π) as the schema says; floats use Python's
    shortest round-trip representation, so :func:`load_logs` reads the same values back.

    Parameters
    ----------
    path : str or path-like
        Output file; parent folders are created.
    tracks : sequence of Track
    """
    p = Path(os.fspath(path))
    p.parent.mkdir(parents=True, exist_ok=True)
    buf = io.StringIO(newline="")
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(COLUMNS)
    for tr in tracks:
        h = wrap_angle(tr.heading)
        cols = [a.tolist() for a in (tr.t, tr.x, tr.y, h, tr.speed)]
        w.writerows([tr.location, tr.scenario, tr.track_id, *map(repr, r)] for r in zip(*cols, strict=True))
    data = buf.getvalue().encode("utf-8")
    if p.name.endswith(".gz"):
        data = gzip.compress(data, compresslevel=6, mtime=0)
    from mplib._cliutil import atomic_write  # never a half-written log, even on Ctrl-C

    atomic_write(p, data)
