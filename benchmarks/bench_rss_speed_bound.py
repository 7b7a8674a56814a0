"""How fast can a planner that keeps the RSS distance drive in highway-env's traffic? An upper bound.

Drives seeded highway episodes with the primitive planner (``mplib.bundled_library()``, the scenario's preset) and,
at every decision, finds in each lane the leader (the nearest road user ahead, bumper to bumper) and the highest
speed at which the ego, driving steadily (no acceleration during its response time), would still keep the RSS
distance to it (:func:`planner._safety.rss_safe_distance` with the planner's ``rss_*`` bounds), capped at the
lane's speed limit. Reported per episode and pooled, as time means over the decisions:

- ``ego_mps``: the ego's speed;
- ``own_lane_bound_mps``: the bound in the ego's lane;
- ``best_lane_bound_mps``: the largest bound over all lanes, as if the ego could be in the best lane at every
  decision without changing lanes. No RSS-keeping driver can average more than this in the traffic met, unless
  driving differently would have met easier traffic: the gaps around the ego depend on where it is.

Usage::

    python benchmarks/bench_rss_speed_bound.py --env highway-fast-v0 --seeds 0-24 --json
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings
from typing import Any

import numpy as np

#: the scenarios whose road is one segment of straight parallel lanes, where "the leader of each lane" is defined
HIGHWAYS = ("highway-v0", "highway-fast-v0")


def rss_speed_bound(gap: float, v_leader: float, cfg: Any, v_max: float) -> float:
    """Highest speed in [0, v_max] at which a steady ego keeps the RSS distance ``gap`` [m] to a leader at ``v_leader``.

    Bisection on :func:`planner._safety.rss_safe_distance`, which grows with the rear speed (to 1 mm/s).
    """
    from planner._safety import rss_safe_distance, stopping_distance

    d_front = float(stopping_distance(np.array(v_leader), cfg.rss_other_brake))

    def needed(v: float) -> float:
        return float(rss_safe_distance(np.array(v), np.array(0.0), np.array(d_front), response_s=cfg.rss_response_s,
                                       rear_brake=cfg.rss_ego_brake, min_gap=cfg.rss_min_gap))

    if needed(0.0) > gap:
        return 0.0
    if needed(v_max) <= gap:
        return v_max
    lo, hi = 0.0, v_max
    while hi - lo > 1e-3:
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if needed(mid) <= gap else (lo, mid)
    return lo


def lane_bounds(road: Any, ego: Any, cfg: Any) -> list[float]:
    """The RSS speed bound of every lane of the ego's road segment, at the ego's position."""
    from planner._road import lane_local

    network = road.network
    frm, to, _ = ego.lane_index
    out = []
    for index, lane in enumerate(network.graph[frm][to]):
        s_ego, _ = lane_local(lane, ego.position)
        limit = float(lane.speed_limit or 40.0)
        gaps = []
        for v in road.vehicles:
            if v is ego or v.lane_index[:2] != (frm, to) or v.lane_index[2] != index:
                continue
            s_v, _ = lane_local(lane, v.position)
            gap = float(s_v - s_ego) - 0.5 * (v.LENGTH + ego.LENGTH)
            if gap > 0.0:
                gaps.append((gap, float(v.speed)))
        if gaps:
            gap, v_lead = min(gaps)
            out.append(rss_speed_bound(gap, v_lead, cfg, limit))
        else:
            out.append(limit)
    return out


def speed_bound(env_id: str, seeds: list[int], duration: float) -> list[dict[str, Any]]:
    """One row per episode: time means of the ego's speed and of its own and the best lane's RSS bound [m/s]."""
    from mplib import bundled_library
    from planner import PlannerConfig, PrimitivePlanner
    from sim import TrajectoryDriver

    cfg = PlannerConfig.for_env(env_id)
    planner = PrimitivePlanner(bundled_library(), cfg)
    driver = TrajectoryDriver(env_id)
    rows = []
    for seed in seeds:
        driver.reset(seed=seed)
        planner.reset()
        ego_v, own, best = [], [], []
        while driver.time < duration - 1e-9:
            state = driver.world_state()
            plan = planner.plan(state)
            ego = driver.env.unwrapped.vehicle
            bounds = lane_bounds(driver.env.unwrapped.road, ego, cfg)
            ego_v.append(float(ego.speed))
            own.append(bounds[ego.lane_index[2]])
            best.append(max(bounds))
            step = driver.follow(plan, cfg.replan_period_s)
            if step.crashed or step.terminated or step.truncated:
                break
        rows.append({"seed": seed, "decisions": len(ego_v), "ego_mps": float(np.mean(ego_v)),
                     "own_lane_bound_mps": float(np.mean(own)), "best_lane_bound_mps": float(np.mean(best))})
    driver.close()
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="highway-fast-v0", help=" or ".join(HIGHWAYS))
    parser.add_argument("--seeds", default="0-24", help='"0-24", "25" (= 0-24) or "3,7,9"')
    parser.add_argument("--duration", type=float, default=30.0, help="seconds per episode at most")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    if args.env not in HIGHWAYS:
        parser.error(f"--env: the bound needs straight parallel lanes, one of {', '.join(HIGHWAYS)}; got {args.env!r}")
    warnings.filterwarnings("ignore")
    # the benchmarks' seed syntax; run as a script, this folder is on the path
    from bench_closed_loop import parse_seeds, print_report, run_info

    t0 = time.perf_counter()
    rows = speed_bound(args.env, parse_seeds(args.seeds), args.duration)
    keys = ("ego_mps", "own_lane_bound_mps", "best_lane_bound_mps")
    pooled = {k: round(float(np.mean([r[k] for r in rows])), 2) for k in keys}
    spread = {k: [round(float(np.min([r[k] for r in rows])), 2), round(float(np.max([r[k] for r in rows])), 2)]
              for k in keys}
    out = {"benchmark": "rss_speed_bound", "env": args.env, "seeds": args.seeds, "mean": pooled,
           "episode_min_max": spread, **run_info(t0)}
    print_report(out, args.json, {"episodes": rows})
    return 0


if __name__ == "__main__":
    sys.exit(main())
