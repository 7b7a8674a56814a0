"""``mplib inspect``: load logs, validate them and count the initial cut points.

A quick look at a data set before learning (the input side of Wang et al., ITSC 2018,
Sec. III): how many tracks and states, at which sample rates, what the loader skipped
or resampled and why, and how many initial cut points n1 (robust zero crossings of
Δθ, :mod:`mplib._cuts`) each track gets.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

from mplib._cliutil import add_json_arg, emit, float_arg, notes

if TYPE_CHECKING:  # imported when the command runs: building the parser (``mplib --help``) loads no numpy
    from mplib._cuts import CutConfig
    from mplib._logs import Track

#: ``CutConfig()`` defaults shown in the help without importing numpy; ``tests/test_cli_inspect.py`` checks that
#: they equal the dataclass's own.
CUT_DEFAULTS: dict[str, float] = {"smooth_window_s": 2.0, "dead_band_rad_s": 0.0005, "min_segment_s": 0.4}

__all__ = ["register", "inspect_logs", "run"]


def inspect_logs(paths: Sequence[str] | None = None, *, skip_bad_rows: bool = False,
                 min_duration_s: float = 2.0, config: CutConfig | None = None) -> dict[str, Any]:
    """Load logs and summarise them.

    Parameters
    ----------
    paths : sequence of str, optional
        Log files; ``None`` or empty uses the bundled data.
    skip_bad_rows : bool, optional
        Passed to :func:`mplib._logs.load_logs`.
    min_duration_s : float, optional
        Shortest track kept [s].
    config : CutConfig, optional
        Cut-point parameters; defaults to ``CutConfig()``.

    Returns
    -------
    dict
        JSON-able summary: the load report, totals (``n_states``, ``duration_s`` [s],
        ``sample_rates_hz``, ``n1``, ``cuts_per_10s``, ``median_segment_s`` [s]), one
        entry per location and one per track (``location, scenario, track_id, n_states,
        duration_s, n1``).
    """
    import numpy as np

    from mplib._cuts import CutConfig, initial_cuts, segment_bounds
    from mplib._logs import STOP_SPEED_MPS, load_logs

    cfg = config if config is not None else CutConfig()
    tracks, report = load_logs(list(paths) if paths else None, skip_bad_rows=skip_bad_rows,
                               min_duration_s=min_duration_s)
    rows: list[dict[str, Any]] = []
    seg_all: list[float] = []
    by_loc: dict[str, dict[str, Any]] = {}
    for tr in tracks:
        cuts = initial_cuts(tr, cfg)
        segs = segment_bounds(cuts, tr.n)
        seg_dur = ((segs[:, 1] - segs[:, 0]) * tr.dt).tolist()
        seg_all.extend(seg_dur)
        rows.append({"location": tr.location, "scenario": tr.scenario, "track_id": tr.track_id,
                     "n_states": tr.n, "duration_s": round(tr.duration, 6), "n1": int(cuts.size)})
        loc = by_loc.setdefault(tr.location, {"location": tr.location, "n_tracks": 0, "n_states": 0,
                                              "duration_s": 0.0, "n1": 0, "n_resampled": 0, "_segs": []})
        loc["n_tracks"] += 1
        loc["n_states"] += tr.n
        loc["duration_s"] += tr.duration
        loc["n1"] += int(cuts.size)
        loc["n_resampled"] += int(tr.resampled)
        loc["_segs"].extend(seg_dur)
    locations = []
    for loc in sorted(by_loc.values(), key=lambda d: d["location"]):
        segs_l = loc.pop("_segs")
        loc["duration_s"] = round(loc["duration_s"], 3)
        loc["cuts_per_10s"] = _per_10s(loc["n1"], loc["duration_s"])
        loc["median_segment_s"] = round(float(np.median(segs_l)), 3) if segs_l else None
        locations.append(loc)
    duration = float(sum(tr.duration for tr in tracks))
    n1 = int(sum(r["n1"] for r in rows))
    rates = sorted({round(1.0 / tr.dt, 3) for tr in tracks})
    return {
        **report.to_dict(),
        "n_states": int(sum(tr.n for tr in tracks)),
        "duration_s": round(duration, 3),
        "sample_rates_hz": rates,
        "resampled_tracks": [_key(tr) for tr in tracks if tr.resampled],
        "stop_speed_mps": STOP_SPEED_MPS,
        "cut_config": {"smooth_window_s": cfg.smooth_window_s, "polyorder": cfg.polyorder,
                       "dead_band_rad_s": cfg.dead_band_rad_s, "min_segment_s": cfg.min_segment_s},
        "n1": n1,
        "cuts_per_10s": _per_10s(n1, duration),
        "median_segment_s": round(float(np.median(seg_all)), 3) if seg_all else None,
        "locations": locations,
        "tracks": rows,
    }


def _per_10s(n1: int, duration: float) -> float | None:
    return round(10.0 * n1 / duration, 3) if duration > 0 else None


def _key(tr: Track) -> str:
    return f"{tr.location}/{tr.scenario}/{tr.track_id}"


def _print_human(s: dict[str, Any], show_tracks: bool) -> None:
    out = sys.stdout
    out.write(f"files: {', '.join(s['files'])}\n")
    out.write(f"rows: {s['n_rows']} read, {sum(s['n_rows_skipped'].values())} skipped\n")
    for reason, k in s["n_rows_skipped"].items():
        out.write(f"  skipped rows, {reason}: {k}\n")
    out.write(f"tracks: {s['n_tracks']} kept, {sum(s['n_tracks_skipped'].values())} skipped, "
              f"{s['n_tracks_resampled']} resampled\n")
    for reason, k in s["n_tracks_skipped"].items():
        out.write(f"  skipped tracks, {reason}: {k}\n")
    for key in s["resampled_tracks"][:10]:
        out.write(f"  resampled: {key}\n")
    if len(s["resampled_tracks"]) > 10:
        out.write(f"  ... and {len(s['resampled_tracks']) - 10} more resampled\n")
    rates = ", ".join(f"{r:g}" for r in s["sample_rates_hz"]) or "-"
    out.write(f"states: {s['n_states']}, duration: {s['duration_s']:.1f} s, sample rate(s): {rates} Hz\n")
    c = s["cut_config"]
    out.write(f"initial cuts n1: {s['n1']} ({_fmt(s['cuts_per_10s'])} per 10 s, median segment "
              f"{_fmt(s['median_segment_s'])} s; window {c['smooth_window_s']:g} s, dead band "
              f"{c['dead_band_rad_s']:g} rad/s, min segment {c['min_segment_s']:g} s)\n")
    if s["locations"]:
        w = max(len("location"), *(len(loc["location"]) for loc in s["locations"]))
        out.write(f"\n{'location':<{w}}  {'tracks':>6}  {'states':>7}  {'duration_s':>10}  {'n1':>6}  "
                  f"{'cuts/10s':>8}  {'med_seg_s':>9}\n")
        for loc in s["locations"]:
            out.write(f"{loc['location']:<{w}}  {loc['n_tracks']:>6}  {loc['n_states']:>7}  "
                      f"{loc['duration_s']:>10.1f}  {loc['n1']:>6}  {_fmt(loc['cuts_per_10s']):>8}  "
                      f"{_fmt(loc['median_segment_s']):>9}\n")
    if show_tracks and s["tracks"]:
        out.write(f"\n{'location':<18} {'scenario':<28} {'track_id':>8} {'n_states':>8} {'duration_s':>10} "
                  f"{'n1':>4}\n")
        for r in s["tracks"]:
            out.write(f"{r['location']:<18} {r['scenario']:<28} {r['track_id']:>8} {r['n_states']:>8} "
                      f"{r['duration_s']:>10.1f} {r['n1']:>4}\n")


def _fmt(v: float | None) -> str:
    return "-" if v is None else f"{v:.2f}"


def run(args: argparse.Namespace) -> int:
    """Run ``mplib inspect`` from parsed arguments; returns the exit code."""
    from mplib._cuts import CutConfig

    cfg = CutConfig(smooth_window_s=args.smooth_window, dead_band_rad_s=args.dead_band,
                    min_segment_s=args.min_segment)
    summary = inspect_logs(args.logs, skip_bad_rows=args.skip_bad_rows, min_duration_s=args.min_duration,
                           config=cfg)
    if args.json:
        emit(args, summary, "")  # strict JSON, dependency notes under "notes"
    else:
        _print_human(summary, args.tracks)
        for line in notes():
            sys.stdout.write(f"note: {line}\n")
    return 0


def register(subparsers: Any) -> None:
    """Add the ``inspect`` subcommand to the ``mplib`` parser."""
    d = argparse.Namespace(**CUT_DEFAULTS)
    p = subparsers.add_parser(
        "inspect", help="validate logs and count initial cut points",
        description="Load trajectory logs (the bundled data when no LOG is given), validate them and report "
                    "tracks, states, sample rates, skipped rows/tracks, resampled tracks and the initial cut "
                    "points n1 (robust zero crossings of the course deviation).")
    p.add_argument("logs", nargs="*", metavar="LOG",
                   help="CSV or .csv.gz log files in the mplib schema (default: the bundled data)")
    add_json_arg(p)
    p.add_argument("--skip-bad-rows", action="store_true",
                   help="skip and count bad rows, and tracks that fail the unit checks, instead of failing")
    p.add_argument("--min-duration", type=float_arg(0.0), default=2.0, metavar="S",
                   help="skip tracks shorter than S seconds (default: 2.0)")
    p.add_argument("--tracks", "--verbose", "-v", dest="tracks", action="store_true",
                   help="list every track (human output)")
    p.add_argument("--smooth-window", type=float_arg(0.0, low_open=True), default=d.smooth_window_s, metavar="S",
                   help=f"Savitzky-Golay window for the heading rate [s] (default: {d.smooth_window_s:g})")
    p.add_argument("--dead-band", type=float_arg(0.0), default=d.dead_band_rad_s, metavar="RAD_S",
                   help=f"heading-rate dead band [rad/s] (default: {d.dead_band_rad_s:g})")
    p.add_argument("--min-segment", type=float_arg(0.0), default=d.min_segment_s, metavar="S",
                   help=f"shortest segment kept [s] (default: {d.min_segment_s:g})")
    p.set_defaults(func=run)
