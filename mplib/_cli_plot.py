"""``mplib plot``: draw the paper's figures (:mod:`mplib._figures`) on the bundled real data."""

from __future__ import annotations

import argparse
from typing import Any

from mplib._cliutil import add_json_arg, check_output_dir, emit

__all__ = ["register"]


def _run_dmp(args: argparse.Namespace) -> int:
    import numpy as np

    from mplib._figures import plot_fig2

    check_output_dir(args.out, "--out")
    summary = plot_fig2(args.out, seed=args.seed)
    lines = [f"{name}: {seg['location']}/{seg['track_id']} samples {seg['a']}-{seg['b']}, "
             f"d_pos = {np.round(seg['d_pos'], 5).tolist()} [rad, m/s], "
             f"d_vel = {np.round(seg['d_vel'], 4).tolist()} [rad/s, m/s^2]"
             for name, seg in summary["segments"].items()]
    emit(args, summary, "\n".join([*lines, f"wrote {summary['png']}"]))
    return 0


def register(subparsers: Any) -> None:
    """Add ``mplib plot`` and its subcommands to ``subparsers``."""
    plot = subparsers.add_parser("plot", help="draw the paper's figures on the bundled data",
                                 description="Draw the paper's figures on the bundled real data.")
    sub = plot.add_subparsers(dest="figure", metavar="FIGURE", parser_class=type(plot))
    dmp = sub.add_parser("dmp", help="Fig. 2: demonstrated vs learned DMP primitives, and retargeting")
    dmp.add_argument("--out", default="results", metavar="DIR",
                     help="output folder, created if missing; an existing file is refused (default: results)")
    dmp.add_argument("--seed", type=int, default=0, help="seed of the random retargeting variants")
    add_json_arg(dmp)
    dmp.set_defaults(func=_run_dmp)
    plot.set_defaults(func=lambda args: (plot.print_help(), 0)[1])
