"""``mplib evaluate``: closed-loop evaluation of a policy in a highway-env scenario.

Runs :func:`planner.evaluate` and prints its summary (one JSON object with ``--json``). Without
``--library`` the primitives policy uses ``mplib.bundled_library()``: 16 primitives learned from the bundled
NGSIM and comma logs by probabilistic segmentation (about 4 s, cached per process).
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from mplib.errors import ParameterError
from planner._evaluate import ENVS, POLICIES, evaluate

__all__ = ["register", "run_evaluate"]

_SHOWN = ("collision_rate", "offroad_rate", "success_rate", "arrived_rate", "mean_speed_mps", "distance_m",
          "lane_changes", "plan_ms_p50", "plan_ms_p99", "jerk_p95", "lat_acc_p95", "min_ttc_s_p5",
          "human_likeness")


def _load_library(path: str | None, policy: str) -> Any:
    if policy != "primitives":
        return None
    from mplib._library import MotionPrimitiveLibrary, bundled_library

    return bundled_library() if path is None else MotionPrimitiveLibrary.load(path)


def run_evaluate(args: argparse.Namespace) -> int:
    """Entry point of ``mplib evaluate``; returns the exit code."""
    if args.episodes < 1:
        raise ParameterError(f"--episodes must be an int >= 1. Got {args.episodes} instead.")
    library = _load_library(args.library, args.policy)
    result = evaluate(args.env, args.policy, library, episodes=args.episodes, seed=args.seed, video=args.video,
                      progress=not args.quiet)
    if args.json:
        sys.stdout.write(json.dumps(result) + "\n")
        return 0
    print(f"{result['env']}  policy={result['policy']}  episodes={result['episodes']}  seed={result['seed']}")
    for key in _SHOWN:
        value = result[key]
        text = "n/a" if value is None else (f"{value:.3f}" if isinstance(value, float) else str(value))
        print(f"  {key:16s} {text}")
    return 0


def register(subparsers: Any) -> None:
    """Add the ``evaluate`` subcommand to an argparse subparsers object."""
    p = subparsers.add_parser(
        "evaluate", help="closed-loop evaluation of a policy in highway-env",
        description="Drive seeded highway-env episodes with a policy and report safety, progress, comfort, "
                    "planning time and human-likeness.")
    p.add_argument("--env", required=True, choices=ENVS, metavar="ENV", help=f"scenario, one of {', '.join(ENVS)}")
    p.add_argument("--policy", required=True, choices=POLICIES, metavar="POLICY",
                   help=f"one of {', '.join(POLICIES)}")
    p.add_argument("--library", default=None, metavar="LIB",
                   help="saved primitive library (default: 16 primitives learned from the bundled logs, ~4 s)")
    p.add_argument("--episodes", "-n", type=int, default=10, metavar="N", help="number of episodes (default: 10)")
    p.add_argument("--seed", type=int, default=0, metavar="S", help="first seed; episode k uses S+k (default: 0)")
    p.add_argument("--video", default=None, metavar="PATH", help="write the first episode as .gif or .mp4")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--quiet", "-q", action="store_true", help="no progress bar")
    p.set_defaults(func=run_evaluate)
