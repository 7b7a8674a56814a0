"""``mplib learn``, ``mplib segment``, ``mplib score`` and ``mplib library show``.

The learning side of the command line: learn a library from logs (probabilistic segmentation or the
EM-GMM baseline), segment logs with a library, score a library on held-out logs, and show a library file.
Every command takes ``--json`` and then prints exactly one JSON object on stdout.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from typing import Any

import numpy as np

from mplib._learn import learn, split_tracks
from mplib._library import MotionPrimitiveLibrary, _json_default
from mplib._logs import LoadReport, Track, load_logs
from mplib.errors import ParameterError

__all__ = ["register"]


def _add_log_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("logs", nargs="*", metavar="LOG", help="trajectory logs (CSV or .csv.gz); bundled data if none")
    p.add_argument("--skip-bad-rows", action="store_true", help="skip malformed rows (counted) instead of failing")
    p.add_argument("--min-duration", type=float, default=2.0, metavar="S",
                   help="skip tracks shorter than S seconds (counted) [default: 2.0]")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def _load(args: argparse.Namespace) -> tuple[list[Track], LoadReport]:
    tracks, report = load_logs(args.logs or None, skip_bad_rows=args.skip_bad_rows,
                               min_duration_s=args.min_duration)
    if not tracks:
        raise ParameterError(f"No usable track in {', '.join(report.files)} (skipped: {report.n_tracks_skipped}).")
    return tracks, report


def _primitives_arg(text: str) -> int | None:
    if text == "auto":
        return None
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an int >= 1 or 'auto', got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected an int >= 1 or 'auto', got {value}")
    return value


def _prob_arg(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number in (0, 1], got {text!r}") from None
    if not 0.0 < value <= 1.0:
        raise argparse.ArgumentTypeError(f"expected a number in (0, 1], got {value}")
    return value


def _emit(args: argparse.Namespace, payload: dict[str, Any], text: str) -> None:
    if args.json:
        sys.stdout.write(json.dumps(payload, default=_json_default) + "\n")
    else:
        sys.stdout.write(text.rstrip() + "\n")


# ------------------------------------------------------------------------------------------------ commands
def _cmd_learn(args: argparse.Namespace) -> int:
    tracks, report = _load(args)
    started = time.perf_counter()
    prov = {"data": report.files, "n_rows": report.n_rows, "rows_skipped": report.n_rows_skipped,
            "tracks_skipped": report.n_tracks_skipped}
    lib, seg = learn(tracks, method=args.method, n_primitives=args.primitives, seed=args.seed, p_c=args.p_c,
                     max_span=args.max_span, progress=not args.quiet and not args.json and sys.stderr.isatty(),
                     provenance=prov)
    seconds = time.perf_counter() - started
    path = lib.save(args.output)
    segs = seg.segmentations_
    payload = {
        "library": str(path), "method": args.method, "n_primitives": len(lib), "seed": args.seed,
        "n_tracks": len(tracks), "n_states": int(sum(t.n for t in tracks)),
        "n1": int(sum(s.n1 for s in segs)), "n2": int(sum(s.n2 for s in segs)),
        "log_likelihood": lib.provenance.get("log_likelihood"), "n_iter": lib.provenance.get("n_iter"),
        "seconds": round(seconds, 3), "primitives": [p.description for p in lib.primitives],
        "load": report.to_dict(),
    }
    lines = [f"learned {len(lib)} primitives ({args.method}) from {len(tracks)} tracks, "
             f"{payload['n_states']} states in {seconds:.1f} s -> {path}",
             f"cut points: n1 = {payload['n1']} initial, n2 = {payload['n2']} active"]
    if report.n_tracks_skipped or report.n_rows_skipped:
        lines.append(f"skipped tracks: {report.n_tracks_skipped}; skipped rows: {report.n_rows_skipped}")
    lines += lib.describe()
    _emit(args, payload, "\n".join(lines))
    return 0


def _load_library(path: str) -> MotionPrimitiveLibrary:
    return MotionPrimitiveLibrary.load(path)


def _cmd_segment(args: argparse.Namespace) -> int:
    tracks, report = _load(args)
    if args.library is None and args.method != "emgmm":
        raise ParameterError("mplib segment needs --library LIB or --method emgmm.")
    if args.library is not None:
        from mplib._segment import segment_with_library

        lib = _load_library(args.library)
        segs = segment_with_library(lib, tracks)
        method = "probs"
    else:
        from mplib._emgmm import EMGMMSegmenter

        segs = EMGMMSegmenter(args.primitives, seed=args.seed).fit(tracks).segmentations_
        method = "emgmm"
    per_track = [s.to_dict() if args.cuts else {k: v for k, v in s.to_dict().items()
                                                  if k in ("location", "scenario", "track_id", "n_states",
                                                           "n1", "n2")} for s in segs]
    n1, n2 = int(sum(s.n1 for s in segs)), int(sum(s.n2 for s in segs))
    payload = {"method": method, "library": args.library, "n_tracks": len(tracks), "n1": n1, "n2": n2,
               "tracks": per_track, "load": report.to_dict()}
    by_loc: dict[str, list[int]] = {}
    for s in segs:
        acc = by_loc.setdefault(s.key[0], [0, 0, 0])
        acc[0] += 1
        acc[1] += s.n1
        acc[2] += s.n2
    lines = [f"{method}: {len(tracks)} tracks, n1 = {n1}, n2 = {n2}",
             f"{'location':<22}{'tracks':>8}{'n1':>8}{'n2':>8}"]
    lines += [f"{loc:<22}{v[0]:>8}{v[1]:>8}{v[2]:>8}" for loc, v in sorted(by_loc.items())]
    _emit(args, payload, "\n".join(lines))
    return 0


def _cmd_score(args: argparse.Namespace) -> int:
    from mplib._score import score_library

    tracks, report = _load(args)
    lib = _load_library(args.library)
    result = score_library(lib, tracks)
    result["library"] = args.library
    text = "\n".join([
        f"scored {result['n_segments']} segments of {result['n_tracks']} tracks with {args.library}",
        f"d_pos  {result['d_pos_m']:.3f} m (p95 {result['d_pos_p95_m']:.3f} m)   shape-free "
        f"{result['d_pos_shapefree_m']:.3f} m (p95 {result['d_pos_p95_shapefree_m']:.3f} m)   "
        f"ratio {result['d_pos_ratio']:.2f}",
        f"d_vel  {result['d_vel_mps']:.3f} m/s   shape-free {result['d_vel_shapefree_mps']:.3f} m/s",
        f"log-likelihood per point {result['loglik_per_point']:.3f}",
    ])
    _emit(args, result, text)
    return 0


def _cmd_library_show(args: argparse.Namespace) -> int:
    lib = _load_library(args.library)
    prims = []
    for m, p in enumerate(lib.primitives):
        prims.append({"index": m, "prior": float(lib.prior[m]), "description": p.description,
                      "v_init_mps": [p.v_init_mean, p.v_init_std], "goal_mean": p.goal_mean.tolist(),
                      "goal_min": p.goal_min.tolist(), "goal_max": p.goal_max.tolist(),
                      "duration_s": [p.duration_min, p.duration_mean, p.duration_max],
                      "n_segments": p.n_segments})
    payload = {"library": args.library, "n_primitives": len(lib), "n_basis": lib.config.n_basis, "dt": lib.dt,
               "provenance": lib.provenance, "primitives": prims}
    head = [f"{args.library}: {len(lib)} primitives, {lib.config.n_basis} basis functions, dt {lib.dt} s, "
            f"method {lib.provenance.get('method', '?')}, seed {lib.provenance.get('seed')}"]
    rows = [f"{m:2d}  λ={lib.prior[m]:.3f}  {p.description:<58} "
            f"g∈[{np.degrees(p.goal_min[0]):.0f}°, {np.degrees(p.goal_max[0]):.0f}°]×"
            f"[{p.goal_min[1]:.1f}, {p.goal_max[1]:.1f}] m/s  T∈[{p.duration_min:.1f}, {p.duration_max:.1f}] s"
            for m, p in enumerate(lib.primitives)]
    _emit(args, payload, "\n".join(head + rows))
    return 0


def _cmd_split(args: argparse.Namespace) -> int:
    from pathlib import Path

    from mplib._logs import write_log

    tracks, report = _load(args)
    train, held = split_tracks(tracks, args.holdout, args.seed)
    out = Path(args.output)
    paths = {"train": out / "train.csv", "held_out": out / "held_out.csv"}
    write_log(paths["train"], train)
    write_log(paths["held_out"], held)
    payload = {"train": str(paths["train"]), "held_out": str(paths["held_out"]), "n_train": len(train),
               "n_held_out": len(held), "holdout": args.holdout, "seed": args.seed, "load": report.to_dict()}
    _emit(args, payload, f"split {len(tracks)} tracks (stratified by location, seed {args.seed}): "
                         f"{len(train)} -> {paths['train']}, {len(held)} -> {paths['held_out']}")
    return 0


def _fraction_arg(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number in [0, 1), got {text!r}") from None
    if not 0.0 <= value < 1.0:
        raise argparse.ArgumentTypeError(f"expected a number in [0, 1), got {value}")
    return value


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``learn``, ``segment``, ``score``, ``split`` and ``library`` to the CLI."""
    p = sub.add_parser("split", help="split logs into train and held-out logs",
                       description="Split the tracks of logs (bundled data when no LOG) into DIR/train.csv and "
                                   "DIR/held_out.csv, seeded and stratified by location. The tracks are written "
                                   "as loaded: resampled to a uniform step, headings held while stopped.")
    _add_log_args(p)
    p.add_argument("--holdout", type=_fraction_arg, default=0.25, metavar="F",
                   help="share of each location's tracks held out, in [0, 1) [default: 0.25]")
    p.add_argument("--seed", type=int, default=0, help="random seed of the split [default: 0]")
    p.add_argument("-o", "--output", required=True, metavar="DIR", help="output folder")
    p.set_defaults(func=_cmd_split)

    p = sub.add_parser("learn", help="learn a motion-primitive library from logs",
                       description="Learn a library of motion primitives (probabilistic segmentation, or the "
                                   "EM-GMM baseline) from logs; bundled data when no LOG.")
    _add_log_args(p)
    p.add_argument("-o", "--output", required=True, metavar="LIB", help="library file to write (.json)")
    p.add_argument("--primitives", type=_primitives_arg, default=16, metavar="M",
                   help="library size, or 'auto' for BIC [default: 16]")
    p.add_argument("--method", choices=("probs", "emgmm"), default="probs", help="segmentation method")
    p.add_argument("--seed", type=int, default=0, help="random seed [default: 0]")
    p.add_argument("--p-c", type=_prob_arg, default=None, help="segment prior p_c in (0, 1] [default: 0.5]")
    p.add_argument("--max-span", type=int, default=None, help="longest candidate segment, in initial segments")
    p.set_defaults(func=_cmd_learn)

    p = sub.add_parser("segment", help="segment logs with a library or EM-GMM",
                       description="Segment logs (bundled data when no LOG) and report n1 and n2 per track.")
    _add_log_args(p)
    p.add_argument("--library", metavar="LIB", help="library file learned by 'mplib learn'")
    p.add_argument("--method", choices=("probs", "emgmm"), default="probs")
    p.add_argument("--primitives", type=int, default=16, metavar="M", help="EM-GMM components [default: 16]")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--cuts", action="store_true", help="include cut points, labels and posteriors per track")
    p.set_defaults(func=_cmd_segment)

    p = sub.add_parser("score", help="score a library on held-out logs",
                       description="Segment logs with a library and reconstruct every segment with its most "
                                   "likely primitive retargeted to the segment's own start, g and T.")
    _add_log_args(p)
    p.add_argument("--library", metavar="LIB", required=True)
    p.set_defaults(func=_cmd_score)

    p = sub.add_parser("library", help="inspect library files")
    lsub = p.add_subparsers(dest="library_command", metavar="ACTION", parser_class=type(p))
    p.set_defaults(func=lambda a: (p.print_help(), 0)[1])
    q = lsub.add_parser("show", help="list a library's primitives")
    q.add_argument("library", metavar="LIB")
    q.add_argument("--json", action="store_true")
    q.set_defaults(func=_cmd_library_show)
