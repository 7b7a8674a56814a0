"""``mplib record`` and ``mplib evaluate``: the simulator's side of the command line.

``mplib record`` simulates highway-env episodes and writes every vehicle's track as a log.

The log uses the project's CSV schema (``location`` = env id, ``scenario`` =
``seed{S}_ep{k}``, ``track_id`` = vehicle index), so ``mplib inspect`` and the learner read it
like real data (see :mod:`sim._record`).
"""

from __future__ import annotations

import argparse
import json
from typing import Any

from mplib._cliutil import add_json_arg, check_output_file, emit, float_arg, int_arg
from mplib.errors import ParameterError
from sim._scenarios import ENVS, POLICIES

__all__ = ["register", "run_evaluate", "run_record"]

_SHOWN = ("collision_rate", "collision_ego_caused_rate", "collision_other_rate", "offroad_rate", "success_rate",
          "arrived_rate", "mean_speed_mps", "distance_m", "lane_changes", "plan_ms_p50", "plan_ms_p99", "acc_p95",
          "acc_max", "jerk_p95", "lat_acc_p95", "min_ttc_s_p5", "human_likeness")


def _load_library(path: str | None, policy: str) -> Any:
    if policy != "primitives":
        return None
    from mplib import MotionPrimitiveLibrary, bundled_library

    return bundled_library() if path is None else MotionPrimitiveLibrary.load(path)


def _json_object(text: str | None, flag: str) -> dict[str, Any] | None:
    """Parse a command-line JSON object, given inline or as the path of a JSON file; None when absent."""
    if text is None:
        return None
    import os

    source = "inline JSON"
    if not text.lstrip().startswith("{") and os.path.isfile(text):
        source = text
        try:
            with open(text, encoding="utf-8-sig") as fh:
                text = fh.read()
        except OSError as exc:
            raise ParameterError(f"{flag}: cannot read {source}: {exc.strerror}.") from None
    try:
        value = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ParameterError(f"{flag}: {source} is not valid JSON ({exc.msg} at line {exc.lineno} column "
                             f"{exc.colno}).") from None
    except RecursionError:
        raise ParameterError(f"{flag}: {source} is nested too deeply.") from None
    if not isinstance(value, dict):
        raise ParameterError(f"{flag}: expected a JSON object, or the path of a file holding one. "
                             f"Got {type(value).__name__} from {source}.")
    return value


def run_evaluate(args: argparse.Namespace) -> int:
    """Entry point of ``mplib evaluate``; returns the exit code."""
    if args.episodes < 1:
        raise ParameterError(f"--episodes must be an int >= 1. Got {args.episodes} instead.")
    if args.video is not None:
        check_output_file(args.video, "--video", (".gif", ".mp4"))  # before any episode runs
    env_config = _json_object(args.env_config, "--env-config")
    planner_overrides = _json_object(args.planner_config, "--planner-config")
    from planner import PlannerConfig
    from sim._evaluate import evaluate

    config = PlannerConfig.for_env(args.env)
    if planner_overrides:
        try:
            config = config.with_overrides(planner_overrides)
        except ParameterError as exc:
            raise ParameterError(f"--planner-config: {exc}") from None
    library = _load_library(args.library, args.policy)
    result = evaluate(args.env, args.policy, library, episodes=args.episodes, seed=args.seed, video=args.video,
                      progress=not args.quiet, config=config, env_config=env_config)
    result["planner_config_overrides"] = planner_overrides
    lines = [f"{result['env']}  policy={result['policy']}  episodes={result['episodes']}  seed={result['seed']}"]
    if env_config:
        lines.append(f"  env_config       {json.dumps(env_config, sort_keys=True)}")
    if planner_overrides:
        lines.append(f"  planner_config   {json.dumps(planner_overrides, sort_keys=True)}")
    for key in _SHOWN:
        value = result[key]
        text = "n/a" if value is None else (f"{value:.3f}" if isinstance(value, float) else str(value))
        lines.append(f"  {key:25s} {text}")
    emit(args, result, "\n".join(lines))  # strict JSON with --json (NaN -> null), dependency notes in words
    return 0


def run_record(args: argparse.Namespace) -> int:
    """Run ``mplib record`` from parsed arguments; returns the exit code."""
    from sim._record import SensorNoise, record_log

    noise = SensorNoise(position_std=args.position_std, heading_std=args.heading_std,
                        speed_std=args.speed_std) if args.noise else None
    check_output_file(args.output, "-o", (".csv", ".csv.gz"))  # before any episode runs
    result = record_log(args.output, args.env, args.episodes, args.seed, duration_s=args.duration,
                        sample_rate_hz=args.rate, noise=noise, ego=args.ego,
                        progress=not args.quiet)
    summary: dict[str, Any] = {"output": str(args.output), "env_id": args.env, "seed": args.seed,
                               "noise": None if noise is None else vars(noise).copy(), **result.to_dict()}
    emit(args, summary, f"wrote {summary['n_tracks']} tracks ({summary['n_samples']} states, "
                        f"{len(result.episodes)} episodes at {result.sample_rate_hz:g} Hz, simulated at "
                        f"{result.simulation_frequency} Hz) to {args.output}")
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
                   help="saved primitive library (default: the shipped one, 16 primitives learned from the "
                        "bundled logs)")
    p.add_argument("--episodes", "-n", type=int_arg(1), default=10, metavar="N",
                   help="number of episodes (default: 10)")
    p.add_argument("--seed", type=int, default=0, metavar="S", help="first seed; episode k uses S+k (default: 0)")
    p.add_argument("--video", default=None, metavar="PATH",
                   help="write the first episode as .gif or .mp4 (path checked before any episode runs)")
    p.add_argument("--env-config", default=None, metavar="JSON",
                   help="highway-env config overrides: a JSON object or the path of a JSON file, e.g. "
                        "'{\"vehicles_density\": 2.0, \"lanes_count\": 3}' (echoed in the output)")
    p.add_argument("--planner-config", default=None, metavar="JSON",
                   help="PlannerConfig overrides on top of the scenario's preset: a JSON object or the path of a "
                        "JSON file, e.g. '{\"prediction\": \"constant_speed\"}' (echoed in the output)")
    add_json_arg(p)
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
    p.add_argument("--episodes", "-n", type=int_arg(1), default=1, metavar="N",
                   help="number of episodes (default: 1)")
    p.add_argument("--seed", type=int, default=0, metavar="S", help="base seed; episode k uses S+k (default: 0)")
    p.add_argument("-o", "--output", required=True, metavar="LOG",
                   help="output log, .csv or .csv.gz (checked before simulating; parent folders are created)")
    p.add_argument("--duration", type=float_arg(0.0, 3600.0, low_open=True), default=None, metavar="S",
                   help="longest episode length [s], in (0, 3600] (default: the env's own duration)")
    p.add_argument("--rate", type=float_arg(0.0, 1000.0, low_open=True), default=10.0, metavar="HZ",
                   help="sample rate [Hz], in (0, 1000] (default: 10)")
    p.add_argument("--ego", choices=("idm", "idle"), default="idm",
                   help="ego behaviour: IDM/MOBIL like the traffic, or highway-env's ego holding IDLE")
    p.add_argument("--noise", action="store_true", help="add Gaussian sensor noise (seeded by --seed)")
    p.add_argument("--position-std", type=float_arg(0.0), default=0.1, metavar="M",
                   help="noise on x, y [m] (default 0.1)")
    p.add_argument("--heading-std", type=float_arg(0.0), default=0.01, metavar="RAD",
                   help="noise on the heading [rad] (default 0.01)")
    p.add_argument("--speed-std", type=float_arg(0.0), default=0.1, metavar="MPS",
                   help="noise on the speed [m/s] (default 0.1)")
    add_json_arg(p)
    p.add_argument("--quiet", "-q", action="store_true", help="no progress bar")
    p.set_defaults(func=run_record)
