"""``mplib learn``, ``mplib segment``, ``mplib score`` and ``mplib library show``.

The learning side of the command line: learn a library from logs (probabilistic segmentation or the
EM-GMM baseline), segment logs with a library, score a library on held-out logs, and show a library file.
Every command takes ``--json`` and then prints exactly one JSON object on stdout (strict JSON, see
:mod:`mplib._cliutil`, which also holds the rest of the contract: exit codes, skip counts, ``-o`` checks).
"""

from __future__ import annotations

import argparse
import sys
import time
from typing import TYPE_CHECKING, Any

from mplib._cliutil import add_json_arg, check_output_dir, check_output_file, emit, float_arg, int_arg, skip_lines
from mplib.errors import ParameterError

if TYPE_CHECKING:  # imported in the handlers: building the parser (``mplib --help``) loads no numpy
    from mplib._library import MotionPrimitiveLibrary
    from mplib._logs import LoadReport, Track

__all__ = ["register"]


def _add_log_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("logs", nargs="*", metavar="LOG", help="trajectory logs (CSV or .csv.gz); bundled data if none")
    p.add_argument("--skip-bad-rows", action="store_true",
                   help="skip malformed rows and tracks that fail the unit checks (each counted by reason) instead "
                        "of failing")
    p.add_argument("--min-duration", type=float_arg(0.0), default=2.0, metavar="S",
                   help="skip tracks shorter than S seconds (counted) [default: 2.0]")
    add_json_arg(p)
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def _load(args: argparse.Namespace) -> tuple[list[Track], LoadReport]:
    from mplib._logs import load_logs

    tracks, report = load_logs(args.logs or None, skip_bad_rows=args.skip_bad_rows,
                               min_duration_s=args.min_duration)
    if not tracks:
        why = "; ".join(skip_lines(report)) or "no tracks"
        raise ParameterError(f"No usable track in {', '.join(report.files)} ({why}).")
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


def _emit(args: argparse.Namespace, payload: dict[str, Any], text: str, report: LoadReport | None = None) -> None:
    """Print through :func:`mplib._cliutil.emit`, with the load report (JSON ``"load"``, text skip lines)."""
    if report is not None:
        payload = {**payload, "load": report.to_dict()}
        text = "\n".join([text.rstrip(), *skip_lines(report)])
    emit(args, payload, text)


def _check_enough_segments(args: argparse.Namespace, tracks: list[Track], report: LoadReport) -> None:
    """Refuse before learning when the logs cannot fill the asked-for library (EM-GMM: too few states)."""
    if args.method == "emgmm" and args.primitives is not None:
        n_states = int(sum(t.n for t in tracks))
        if n_states < args.primitives:
            raise ParameterError(f"--primitives {args.primitives}: {', '.join(report.files)} hold only {n_states} "
                                 f"states ({len(tracks)} tracks), fewer than the primitives asked for")


# ------------------------------------------------------------------------------------------------ commands
def _cmd_learn(args: argparse.Namespace) -> int:
    check_output_file(args.output, "-o")  # before any work: a folder is refused, missing parents are created
    distributed = args.workers is not None or args.scheduler is not None
    try:
        if distributed:  # map-reduce on Dask: the logs are read on the workers (mplib._distributed)
            from mplib._distributed import learn_cli

            lib, seg, report, seconds = learn_cli(args)
            n_tracks, n_states = int(lib.provenance["n_tracks"]), int(lib.provenance["n_states"])
        else:
            tracks, report = _load(args)
            _check_enough_segments(args, tracks, report)
            started = time.perf_counter()
            prov = {"data": report.files, "n_rows": report.n_rows, "rows_skipped": report.n_rows_skipped,
                    "tracks_skipped": report.n_tracks_skipped}
            from mplib._learn import learn

            lib, seg = learn(tracks, method=args.method, n_primitives=args.primitives, seed=args.seed,
                             p_c=args.p_c, max_span=args.max_span, likelihood=args.likelihood,
                             noise=args.noise, provenance=prov,
                             progress=not args.quiet and not args.json and sys.stderr.isatty())
            seconds = time.perf_counter() - started
            n_tracks, n_states = len(tracks), int(sum(t.n for t in tracks))
    except ParameterError as exc:
        if "primitives were asked for" in str(exc):  # the segmenter's count of initial segments
            where = ", ".join(args.logs) if args.logs else "the bundled logs"
            raise ParameterError(f"--primitives {args.primitives}: {str(exc).rstrip('.')} in {where}") from None
        raise
    path = lib.save(args.output)
    segs = seg.segmentations_
    payload = {
        "library": str(path), "method": args.method, "n_primitives": len(lib), "seed": args.seed,
        "n_tracks": n_tracks, "n_states": n_states,
        "n1": int(sum(s.n1 for s in segs)), "n2": int(sum(s.n2 for s in segs)),
        "log_likelihood": lib.provenance.get("log_likelihood"), "n_iter": lib.provenance.get("n_iter"),
        "seconds": round(seconds, 3), "primitives": [p.description for p in lib.primitives],
    }
    if distributed:
        payload.update(workers=args.workers, scheduler=args.scheduler, n_partitions=lib.provenance.get("n_partitions"))
    lines = [f"learned {len(lib)} primitives ({args.method}) from {n_tracks} tracks, "
             f"{payload['n_states']} states in {seconds:.1f} s -> {path}",
             f"cut points: n1 = {payload['n1']} initial, n2 = {payload['n2']} active"]
    lines += lib.describe()
    _emit(args, payload, "\n".join(lines), report)
    return 0


def _load_library(path: str) -> MotionPrimitiveLibrary:
    from mplib._library import MotionPrimitiveLibrary

    return MotionPrimitiveLibrary.load(path)


def _cmd_segment(args: argparse.Namespace) -> int:
    if args.library is None and args.method != "emgmm":
        raise ParameterError("mplib segment needs --library LIB or --method emgmm.")
    lib = _load_library(args.library) if args.library is not None else None  # a bad library fails first, fast
    tracks, report = _load(args)
    if lib is not None:
        from mplib._segment import segment_with_library

        segs = segment_with_library(lib, tracks)
        method = "probs"
    else:
        from mplib._emgmm import EMGMMSegmenter

        _check_enough_segments(args, tracks, report)
        segs = EMGMMSegmenter(args.primitives, seed=args.seed).fit(tracks).segmentations_
        method = "emgmm"
    per_track = [s.to_dict() if args.cuts else {k: v for k, v in s.to_dict().items()
                                                  if k in ("location", "scenario", "track_id", "n_states",
                                                           "n1", "n2")} for s in segs]
    n1, n2 = int(sum(s.n1 for s in segs)), int(sum(s.n2 for s in segs))
    payload = {"method": method, "library": args.library, "n_tracks": len(tracks), "n1": n1, "n2": n2,
               "tracks": per_track}
    by_loc: dict[str, list[int]] = {}
    for s in segs:
        acc = by_loc.setdefault(s.key[0], [0, 0, 0])
        acc[0] += 1
        acc[1] += s.n1
        acc[2] += s.n2
    lines = [f"{method}: {len(tracks)} tracks, n1 = {n1}, n2 = {n2}",
             f"{'location':<22}{'tracks':>8}{'n1':>8}{'n2':>8}"]
    lines += [f"{loc:<22}{v[0]:>8}{v[1]:>8}{v[2]:>8}" for loc, v in sorted(by_loc.items())]
    _emit(args, payload, "\n".join(lines), report)
    return 0


def _cmd_score(args: argparse.Namespace) -> int:
    from mplib._score import score_library

    lib = _load_library(args.library)
    tracks, report = _load(args)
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
    _emit(args, result, text, report)
    return 0


def _cmd_library_show(args: argparse.Namespace) -> int:
    import numpy as np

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
    from mplib._logs import write_log

    out = check_output_dir(args.output, "-o")  # before any work: a file is refused, a missing folder created
    tracks, report = _load(args)
    from mplib._learn import split_tracks

    train, held = split_tracks(tracks, args.holdout, args.seed)
    paths = {"train": out / "train.csv", "held_out": out / "held_out.csv"}
    write_log(paths["train"], train)
    write_log(paths["held_out"], held)
    payload = {"train": str(paths["train"]), "held_out": str(paths["held_out"]), "n_train": len(train),
               "n_held_out": len(held), "holdout": args.holdout, "seed": args.seed}
    _emit(args, payload, f"split {len(tracks)} tracks (stratified by location, seed {args.seed}): "
                         f"{len(train)} -> {paths['train']}, {len(held)} -> {paths['held_out']}", report)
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
    p.add_argument("-o", "--output", required=True, metavar="DIR",
                   help="output folder (created if missing; an existing file is refused)")
    p.set_defaults(func=_cmd_split)

    p = sub.add_parser("learn", help="learn a motion-primitive library from logs",
                       description="Learn a library of motion primitives (probabilistic segmentation, or the "
                                   "EM-GMM baseline) from logs; bundled data when no LOG.")
    _add_log_args(p)
    p.add_argument("-o", "--output", required=True, metavar="LIB",
                   help="library file to write (.json); checked before learning: a folder is refused, missing "
                        "parent folders are created, the file is replaced atomically")
    p.add_argument("--primitives", type=_primitives_arg, default=16, metavar="M",
                   help="library size, or 'auto' for BIC [default: 16]")
    p.add_argument("--method", choices=("probs", "emgmm"), default="probs",
                   help="probabilistic segmentation (probs) or the EM-GMM baseline (emgmm) [default: probs]")
    p.add_argument("--seed", type=int, default=0, help="random seed [default: 0]")
    p.add_argument("--p-c", type=_prob_arg, default=None, metavar="P",
                   help="segment prior p_c in (0, 1] [default: 0.5]")
    p.add_argument("--max-span", type=int_arg(1), default=None, metavar="K",
                   help="longest candidate segment, in initial segments (an int >= 1) [default: 8]")
    p.add_argument("--likelihood", choices=("fixed", "family"), default=None,
                   help="segment likelihood of probs: one shape per primitive (fixed) or a Gaussian over its "
                        "DMP weights, marginalised (family, Lioutikov et al. 2017; about 3x slower) "
                        "[default: fixed]")
    p.add_argument("--noise", choices=("ar1", "auto", "iid"), default=None,
                   help="residual noise of probs: AR(1) with lag-one correlations 0.9 (heading) and 0.99 (speed); "
                        "auto: AR(2) roots estimated from the data (longer segments, 2-3x slower); iid: white "
                        "[default: ar1]")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--workers", type=int_arg(1), default=None, metavar="N",
                       help="learn on a local Dask cluster of N worker processes; each LOG file (local path or "
                            "fsspec URL) is read on a worker, in partitions of whole files")
    where.add_argument("--scheduler", default=None, metavar="ADDRESS",
                       help="learn on a running Dask cluster, e.g. tcp://host:8786 (LOGs must be readable there)")
    p.set_defaults(func=_cmd_learn)

    p = sub.add_parser("segment", help="segment logs with a library or EM-GMM",
                       description="Segment logs (bundled data when no LOG) and report n1 and n2 per track.")
    _add_log_args(p)
    p.add_argument("--library", metavar="LIB", help="library file learned by 'mplib learn' (needed for probs)")
    p.add_argument("--method", choices=("probs", "emgmm"), default="probs",
                   help="segment with the library (probs) or fit EM-GMM on the logs (emgmm) [default: probs]")
    p.add_argument("--primitives", type=int_arg(1), default=16, metavar="M", help="EM-GMM components [default: 16]")
    p.add_argument("--seed", type=int, default=0, help="random seed of EM-GMM [default: 0]")
    p.add_argument("--cuts", action="store_true", help="include cut points, labels and posteriors per track")
    p.set_defaults(func=_cmd_segment)

    p = sub.add_parser("score", help="score a library on held-out logs",
                       description="Segment logs with a library and reconstruct every segment with its most "
                                   "likely primitive retargeted to the segment's own start, g and T.")
    _add_log_args(p)
    p.add_argument("--library", metavar="LIB", required=True, help="library file learned by 'mplib learn'")
    p.set_defaults(func=_cmd_score)

    p = sub.add_parser("library", help="inspect library files",
                       description="Inspect motion-primitive library files (validated on loading: see the "
                                   "README's library file rules).")
    lsub = p.add_subparsers(dest="library_command", metavar="ACTION", parser_class=type(p))
    p.set_defaults(func=lambda a: (p.print_help(), 0)[1])
    q = lsub.add_parser("show", help="list a library's primitives")
    q.add_argument("library", metavar="LIB", help="library file (.json) written by 'mplib learn'")
    add_json_arg(q)
    q.set_defaults(func=_cmd_library_show)
