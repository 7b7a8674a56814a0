"""``mplib record``: simulate highway-env episodes and write every vehicle's track as a log.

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

__all__ = ["register", "run_record"]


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


def register(subparsers: Any) -> None:
    """Add the ``record`` subcommand to the ``mplib`` parser."""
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
