"""Planning time per decision of PrimitivePlanner on highway-v0 traffic.

Drives a few seeded highway-v0 episodes (library: ``mplib.bundled_library()`` unless ``--library``) in
closed loop and times every ``plan()`` call (snapshot included), wall clock and CPU (``time.process_time``:
less sensitive to other processes on a shared machine). The planner uses the scenario's preset with the IDM
prediction, MOBIL's lane changes and the RSS check (the defaults); ``--prediction constant_speed``,
``--no-lane-changes`` and ``--no-rss`` time the older variants. Prints plan_ms_p50, plan_ms_p99, their CPU
counterparts and the number of decisions (one JSON object with --json).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
import warnings

import numpy as np


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--env", default="highway-v0")
    parser.add_argument("--episodes", type=int, default=2)
    parser.add_argument("--duration", type=float, default=10.0, help="seconds of driving per episode")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--library", default=None, help="library JSON (default: mplib.bundled_library())")
    parser.add_argument("--prediction", default="idm", choices=("idm", "constant_speed"))
    parser.add_argument("--no-rss", action="store_true", help="time the planner without the RSS check")
    parser.add_argument("--no-lane-changes", action="store_true",
                        help="time the planner without predicting MOBIL's lane changes (mplib <= 0.6.14)")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    warnings.filterwarnings("ignore")
    from mplib import MotionPrimitiveLibrary, bundled_library
    from planner import PlannerConfig, PrimitivePlanner
    from sim import TrajectoryDriver

    cfg = PlannerConfig.for_env(args.env).with_overrides(  # what `mplib evaluate` uses on that scenario
        {"prediction": args.prediction, "rss": not args.no_rss, "predict_lane_changes": not args.no_lane_changes})
    library = bundled_library() if args.library is None else MotionPrimitiveLibrary.load(args.library)
    planner = PrimitivePlanner(library, cfg)
    driver = TrajectoryDriver(args.env)
    times: list[float] = []
    cpu: list[float] = []
    edges: list[int] = []
    for ep in range(args.episodes):
        driver.reset(seed=args.seed + ep)
        planner.reset()
        while driver.time < args.duration - 1e-9:
            t0, c0 = time.perf_counter(), time.process_time()
            state = driver.world_state()
            traj = planner.plan(state)
            times.append((time.perf_counter() - t0) * 1e3)
            cpu.append((time.process_time() - c0) * 1e3)
            edges.append(planner.info.edges)
            res = driver.follow(traj, cfg.replan_period_s)
            if res.crashed or res.terminated or res.truncated:
                break
    out = {
        "benchmark": "planner",
        "env": args.env,
        "plan_ms_p50": float(np.percentile(times, 50)),
        "plan_ms_p99": float(np.percentile(times, 99)),
        "plan_ms_mean": float(np.mean(times)),
        "plan_cpu_ms_p50": float(np.percentile(cpu, 50)),
        "plan_cpu_ms_p99": float(np.percentile(cpu, 99)),
        "prediction": args.prediction,
        "rss": not args.no_rss,
        "predict_lane_changes": not args.no_lane_changes,
        "decisions": len(times),
        "library": "bundled" if args.library is None else args.library,
        "edges_mean": float(np.mean(edges)),
        "machine": {"python": platform.python_version(), "cpu_count": os.cpu_count(),
                    "processor": platform.processor() or platform.machine(), "numpy": np.__version__},
    }
    if args.json:
        print(json.dumps(out))
    else:
        for k, v in out.items():
            print(f"{k}: {v}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
