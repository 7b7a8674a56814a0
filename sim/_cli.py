"""``mplib record`` and ``mplib evaluate``: the simulator's side of the command line.

``mplib record`` simulates highway-env episodes and writes every vehicle's track as a log.

The log uses the project's CSV schema (``location`` = env id, ``scenario`` =
``seed{S}_ep{k}``, ``track_id`` = vehicle index), so ``mplib inspect`` and the learner read it
like real data (see :mod:`sim._record`).
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from mplib.errors import ParameterError
from sim._scenarios import ENVS, POLICIES

__all__ = ["register", "run_evaluate", "run_record"]

_SHOWN = ("collision_rate", "offroad_rate", "success_rate", "arrived_rate", "mean_speed_mps", "distance_m",
          "lane_changes", "plan_ms_p50", "plan_ms_p99", "jerk_p95", "lat_acc_p95", "min_ttc_s_p5",
          "human_likeness")


def _load_library(path: str | None, policy: str) -> Any:
    if policy != "primitives":
        return None
    from mplib import MotionPrimitiveLibrary, bundled_library

    return bundled_library() if path is None else MotionPrimitiveLibrary.load(path)


def run_evaluate(args: argparse.Namespace) -> int:
    """Entry point of ``mplib evaluate``; returns the exit code."""
    if args.episodes < 1:
        raise ParameterError(f"--episodes must be an int >= 1. Got {args.episodes} instead.")
    from sim._evaluate import evaluate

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


def run_record(args: argparse.Namespace) -> int:
    """Run ``mplib record`` from parsed arguments; returns the exit code."""
    from sim._record import SensorNoise, record_log

    noise = SensorNoise(position_std=args.position_std, heading_std=args.heading_std,
                        speed_std=args.speed_std) if args.noise else None
    if not str(args.output).endswith((".csv", ".csv.gz")):
        raise ParameterError(f"The output log must end in .csv or .csv.gz. Got {args.output!r} instead.")
    result = record_log(args.output, args.env, args.episodes, args.seed, duration_s=args.duration,
                        sample_rate_hz=args.rate, noise=noise, ego=args.ego,
                        progress=not args.quiet)
    summary: dict[str, Any] = {"output": str(args.output), "env_id": args.env, "seed": args.seed,
                               "noise": None if noise is None else vars(noise).copy(), **result.to_dict()}
    if args.json:
        sys.stdout.write(json.dumps(summary) + "\n")
    else:
        sys.stdout.write(f"wrote {summary['n_tracks']} tracks ({summary['n_samples']} states, "
                         f"{len(result.episodes)} episodes at {result.sample_rate_hz:g} Hz, simulated at "
                         f"{result.simulation_frequency} Hz) to {args.output}\n")
    return 0


def _register_evaluate(subparsers: Any) -> None:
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


def register(subparsers: Any) -> None:
    """Add ``record`` and ``evaluate`` to the ``mplib`` parser."""
    _register_evaluate(subparsers)
    p = subparsers.add_parser(
        "record", help="record highway-env episodes as a vehicle log",
        description="Simulate highway-env episodes (IDM/MOBIL traffic; the ego drives like the traffic unless "
                    "--ego idle) and write every vehicle's track in the mplib log schema.")
    p.add_argument("env", metavar="ENV", help="highway-env id, e.g. highway-fast-v0, merge-v0, roundabout-v0")
    p.add_argument("--episodes", "-n", type=int, default=1, metavar="N", help="number of episodes (default: 1)")
    p.add_argument("--seed", type=int, default=0, metavar="S", help="base seed; episode k uses S+k (default: 0)")
    p.add_argument("-o", "--output", required=True, metavar="LOG", help="output log, .csv or .csv.gz")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="longest episode length [s] (default: the env's own duration)")
    p.add_argument("--rate", type=float, default=10.0, metavar="HZ", help="sample rate [Hz] (default: 10)")
    p.add_argument("--ego", choices=("idm", "idle"), default="idm",
                   help="ego behaviour: IDM/MOBIL like the traffic, or highway-env's ego holding IDLE")
    p.add_argument("--noise", action="store_true", help="add Gaussian sensor noise (seeded by --seed)")
    p.add_argument("--position-std", type=float, default=0.1, metavar="M", help="noise on x, y [m] (default 0.1)")
    p.add_argument("--heading-std", type=float, default=0.01, metavar="RAD",
                   help="noise on the heading [rad] (default 0.01)")
    p.add_argument("--speed-std", type=float, default=0.1, metavar="MPS", help="noise on the speed [m/s] (default 0.1)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--quiet", "-q", action="store_true", help="no progress bar")
    p.set_defaults(func=run_record)
