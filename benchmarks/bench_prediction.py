"""Prediction accuracy: the planner's IDM prediction of other road users against what highway-env then does.

Drives seeded episodes with the primitive planner (``mplib.bundled_library()``, the scenario's preset) and,
at every decision, predicts every other road user with :func:`planner._prediction.predict_idm` three ways:

- ``controller_model`` (the planner's default): highway-env's lane controller and kinematic bicycle integrated
  frame by frame (lane changes, offsets, heading), body heading behind the course by the slip angle in curves;
- ``exponential_lateral``: mplib 0.6.4's lateral model, the offset to the lane decaying with a 1 s time
  constant (``tau_lateral=1.0``), otherwise the same;
- ``centre_line`` (``body=False``): mplib 0.4's centre-line course in curves;
- ``no_next_leaders`` (``next_leaders=False``): mplib 0.6.6's leaders, on the road user's current lane only (not
  the leader it meets on the next lane of its route).

Each prediction is compared with the same road user's state at later decisions (matched by object identity), at
horizons of 0.4, 0.8 and 1.2 s.

Reported per horizon, for road users turning (predicted |heading rate| ≥ 0.2 rad/s), changing lanes (0.5 m or
more off the centre of their target lane at the decision) and the rest: sample count, |heading error| p50 / p95
[rad], |lateral error| p95 [m] (across the predicted heading) and |longitudinal error| p95 [m].

Usage::

    python benchmarks/bench_prediction.py --env intersection-v0 --seeds 0-11 --json
    python benchmarks/bench_prediction.py --env highway-fast-v0 --seeds 0-11 --duration 30 --json
    python benchmarks/bench_prediction.py --env roundabout-v0 --seeds 0-23 --duration 11 --horizons 0.4,1.2,2.0,2.8

Horizons are multiples of the planner's 0.4 s replanning period (predictions are scored at later decisions).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import warnings
from typing import Any

import numpy as np

HORIZONS = (0.4, 0.8, 1.2)  # [s] the default horizons (``--horizons``)
TURNING = 0.2  # [rad/s] predicted heading rate above which a road user counts as turning
CHANGING = 0.5  # [m] offset to the target lane's centre at the decision above which a road user changes lanes
#: the compared models: predict_idm keyword arguments
MODELS: dict[str, dict[str, Any]] = {"controller_model": {}, "exponential_lateral": {"tau_lateral": 1.0},
                                     "centre_line": {"body": False}, "no_next_leaders": {"next_leaders": False}}


def _errors(env_id: str, seeds: list[int], duration: float, horizons: tuple[float, ...] = HORIZONS
            ) -> dict[str, list[tuple[float, ...]]]:
    from mplib import bundled_library
    from mplib._conventions import wrap_angle
    from planner import PlannerConfig, PrimitivePlanner
    from planner._prediction import predict_idm
    from planner._road import lane_local
    from sim import TrajectoryDriver

    cfg = PlannerConfig.for_env(env_id)
    planner = PrimitivePlanner(bundled_library(), cfg)
    driver = TrajectoryDriver(env_id)
    rows: dict[str, list[tuple[float, ...]]] = {name: [] for name in MODELS}
    try:
        for seed in seeds:
            driver.reset(seed=seed)
            planner.reset()
            pending: list[tuple[float, dict[str, dict[int, tuple[np.ndarray, np.ndarray, bool]]]]] = []
            while driver.time < duration - 1e-9:
                state = driver.world_state()
                road, ego = driver.unwrapped.road, driver.unwrapped.vehicle
                by_pos = {(float(v.position[0]), float(v.position[1])): id(v) for v in road.vehicles if v is not ego}
                ids = [by_pos.get((float(o.state[0]), float(o.state[1]))) for o in state.others]
                now = {int(i): o.state for i, o in zip(ids, state.others, strict=True) if i is not None}
                t = driver.time
                for t0, preds in pending:  # score earlier predictions against where everyone is now
                    k = int(round((t - t0) / cfg.dt))
                    for model, table in preds.items():
                        for vid, (xy, h, changing) in table.items():
                            if vid not in now or k >= h.shape[0]:
                                continue
                            lo, hi = max(k - 2, 0), min(k + 2, h.shape[0] - 1)
                            # wrapped: a heading near ±π crosses over (mplib 0.6.4 counted those as turning)
                            rate = abs(float(wrap_angle(h[hi] - h[lo]))) / (cfg.dt * (hi - lo))
                            st = now[vid]
                            d = st[:2] - xy[k]
                            c, s = np.cos(h[k]), np.sin(h[k])
                            rows[model].append((k * cfg.dt, rate, abs(float(wrap_angle(st[2] - h[k]))),
                                                abs(float(-d[0] * s + d[1] * c)), abs(float(d[0] * c + d[1] * s)),
                                                float(changing)))
                times = np.arange(int(round(max(horizons) / cfg.dt)) + 3) * cfg.dt
                changing = []
                for o in state.others:
                    index = o.target_lane_index or o.lane_index
                    off = 0.0 if index is None or o.static else float(
                        lane_local(road.network.get_lane(index), o.state[:2])[1])
                    changing.append(abs(off) >= CHANGING)
                preds = {}
                for model, kwargs in MODELS.items():
                    p = predict_idm(state, times, **kwargs)
                    preds[model] = {int(i): (p.xy[j], p.heading[j], changing[j])
                                    for j, i in enumerate(ids) if i is not None}
                pending = [(t0, pr) for t0, pr in pending if t - t0 < max(horizons) + 1e-6] + [(t, preds)]
                res = driver.follow(planner.plan(state), cfg.replan_period_s)
                if res.crashed or res.terminated or res.truncated:
                    break
    finally:
        driver.close()
    return rows


def _summary(rows: list[tuple[float, ...]], horizons: tuple[float, ...] = HORIZONS) -> dict[str, Any]:
    a = np.array(rows, dtype=np.float64).reshape(-1, 6)
    out: dict[str, Any] = {}
    turning, changing = a[:, 1] >= TURNING, a[:, 5] > 0.5
    for hz in horizons:
        for name, sel in (("turning", turning), ("changing_lanes", changing), ("other", ~turning & ~changing)):
            m = (np.abs(a[:, 0] - hz) < 1e-6) & sel
            if not np.any(m):
                continue
            out[f"{name}@{hz}s"] = {
                "n": int(m.sum()),
                "heading_p50_rad": round(float(np.percentile(a[m, 2], 50)), 4),
                "heading_p95_rad": round(float(np.percentile(a[m, 2], 95)), 4),
                "lateral_p95_m": round(float(np.percentile(a[m, 3], 95)), 3),
                "longitudinal_p95_m": round(float(np.percentile(a[m, 4], 95)), 3),
            }
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="intersection-v0")
    parser.add_argument("--seeds", default="0-11", help='"0-11", "12" (= 0-11) or "3,7,9"')
    parser.add_argument("--duration", type=float, default=13.0, help="seconds per episode at most")
    parser.add_argument("--horizons", default=",".join(str(h) for h in HORIZONS),
                        help='prediction horizons scored [s], e.g. "0.4,1.2,2.0,3.0"')
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    try:
        horizons = tuple(float(h) for h in args.horizons.split(","))
    except ValueError:
        parser.error(f"--horizons: expected comma-separated seconds, got {args.horizons!r}")
    if not horizons or min(horizons) <= 0.0:
        parser.error(f"--horizons: every horizon must be positive, got {args.horizons!r}")
    from planner import PlannerConfig

    period = PlannerConfig.for_env(args.env).replan_period_s
    off_grid = [h for h in horizons if abs(h / period - round(h / period)) > 1e-6]
    if off_grid:  # scored at later decisions only: such a horizon would get no samples
        parser.error(f"--horizons: {off_grid} not a multiple of the {period} s replanning period")
    warnings.filterwarnings("ignore")
    # the benchmarks' seed syntax; run as a script, this folder is on the path
    from bench_closed_loop import parse_seeds, run_info

    t0 = time.perf_counter()
    rows = _errors(args.env, parse_seeds(args.seeds), args.duration, horizons)
    out = {"benchmark": "prediction", "env": args.env, "seeds": args.seeds, "horizons_s": list(horizons),
           **{model: _summary(r, horizons) for model, r in rows.items()}, **run_info(t0)}
    if args.json:
        print(json.dumps(out))
    else:
        for model in MODELS:
            print(model)
            for key, val in out[model].items():
                print(f"  {key}: {val}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
