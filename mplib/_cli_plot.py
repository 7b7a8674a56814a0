"""``mplib plot``: draw the paper's figures (:mod:`mplib._figures`) on the bundled real data."""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

__all__ = ["register"]


def _run_dmp(args: argparse.Namespace) -> int:
    import numpy as np

    from mplib._figures import plot_fig2

    summary = plot_fig2(args.out, seed=args.seed)
    if args.json:
        json.dump(summary, sys.stdout)
        sys.stdout.write("\n")
    else:
        for name, seg in summary["segments"].items():
            print(f"{name}: {seg['location']}/{seg['track_id']} samples {seg['a']}-{seg['b']}, "
                  f"d_pos = {np.round(seg['d_pos'], 5).tolist()} [rad, m/s], "
                  f"d_vel = {np.round(seg['d_vel'], 4).tolist()} [rad/s, m/s^2]")
        print(f"wrote {summary['png']}")
    return 0


def register(subparsers: Any) -> None:
    """Add ``mplib plot`` and its subcommands to ``subparsers``."""
    plot = subparsers.add_parser("plot", help="draw the paper's figures on the bundled data")
    sub = plot.add_subparsers(dest="figure", metavar="FIGURE", parser_class=type(plot))
    dmp = sub.add_parser("dmp", help="Fig. 2: demonstrated vs learned DMP primitives, and retargeting")
    dmp.add_argument("--out", default="results", help="output folder (default: results)")
    dmp.add_argument("--seed", type=int, default=0, help="seed of the random retargeting variants")
    dmp.add_argument("--json", action="store_true", help="print one JSON object")
    dmp.set_defaults(func=_run_dmp)
    plot.set_defaults(func=lambda args: (plot.print_help(), 0)[1])
