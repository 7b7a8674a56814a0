"""``mplib sweep``: run a grid of closed-loop episodes on Dask and write a tidy table (see :mod:`sim._sweep`).

Building the parser imports nothing heavy; Dask, highway-env and pyarrow load in the handler.
"""

from __future__ import annotations

import argparse
from typing import Any

from mplib._cliutil import int_arg
from mplib.errors import ParameterError

__all__ = ["register", "run_sweep_command"]


def run_sweep_command(args: argparse.Namespace) -> int:
    """Entry point of ``mplib sweep``; returns the exit code."""
    from mplib._cliutil import check_output_dir, emit
    from sim._sweep import load_spec, run_sweep

    spec = load_spec(args.spec)  # a bad spec fails before the output folder is created
    if args.scheduler is not None and not args.scheduler.strip():
        raise ParameterError("--scheduler needs an address such as tcp://host:8786.")
    check_output_dir(args.output)
    result = run_sweep(spec, args.output, workers=args.workers, scheduler=args.scheduler,
                       table_format=args.format, progress=not args.quiet, plots=not args.no_plots)
    payload: dict[str, Any] = {"spec": args.spec, **result.to_dict()}
    lines = [f"{result.episodes_total} episodes: {result.episodes_run} run ({result.episodes_failed} with an error), "
             f"{result.episodes_skipped} already in the table; {result.seconds:.1f} s",
             f"  episodes: {result.episodes_table}", f"  summary:  {result.summary_table}"]
    lines += [f"  plot:     {p}" for p in result.plots]
    emit(args, payload, "\n".join(lines))
    return 0


def register(subparsers: Any) -> None:
    """Add ``sweep`` to the ``mplib`` parser."""
    p = subparsers.add_parser(
        "sweep", help="run a grid of closed-loop episodes on Dask (resumable)",
        description="Run every (cell, seed) episode of a TOML spec (envs × policies × env_configs × "
                    "planner_configs × libraries, seeds = {start, count}) as Dask tasks, streaming one row per "
                    "episode into DIR/episodes.parquet; then write DIR/summary.csv (95%% intervals per cell) and "
                    "plots. Rerunning skips episodes already in the table.")
    p.add_argument("spec", metavar="SPEC.toml", help="sweep spec (TOML)")
    p.add_argument("-o", "--output", required=True, metavar="DIR", help="output folder")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--workers", type=int_arg(0), default=None, metavar="N",
                       help="local cluster of N worker processes (default: one per core; 0: in this process)")
    where.add_argument("--scheduler", default=None, metavar="ADDRESS",
                       help="use a running Dask scheduler, e.g. tcp://host:8786")
    p.add_argument("--format", choices=("parquet", "csv"), default="parquet", help="episodes table format")
    p.add_argument("--no-plots", action="store_true", help="do not write the plots")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--quiet", "-q", action="store_true", help="no progress bar")
    p.set_defaults(func=run_sweep_command)
