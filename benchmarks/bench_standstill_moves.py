"""Does the ego move only as a car can? Turns on the spot and moves while standing, per scenario.

Drives seeded episodes with the primitive planner (``mplib.bundled_library()``, the scenario's preset) through
``sim.EpisodeRunner``'s driver and planner, and checks every decision step (one replanning period) of the ego's
simulated pose:

- ``turn_on_spot``: the heading changed by more than ``max_curvature`` times the distance travelled, plus
  ``--tol-rad`` (0.02 rad). A car turns only as it moves on; the planner's kinematic check holds its curvature limit
  above 1 m/s only, so edges from near standstill can turn the ego (mplib 0.6.12: up to 7.7 degrees while it moved
  3 mm, intersection-v0 seeds 3, 5, 17 and 36 of 0-40);
- ``standing_move``: the ego stood (below 0.05 m/s) and its plan kept it standing over the step, yet it moved
  more than 2 cm or turned more than 0.01 rad (mplib 0.6.11: intersection-v0 seed 3526, 1.16 m and 1.10 rad, from a
  braking plan centred on its lane over time; since 0.6.12 lane-following plans stand still, and what is left is
  the edges' turning on the spot, a few hundredths of a radian).

Per episode: the number of flagged steps of each kind and the worst excess; pooled: the episodes with any, and the
steps. Collisions and arrivals are reported too, so that a change that removes a move can be checked for what it
costs.

Usage::

    python benchmarks/bench_standstill_moves.py --env intersection-v0 --seeds 0-49 --json
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings
from typing import Any

import numpy as np

#: [m] and [rad]: a standing step that moves or turns more than this is flagged
STANDING_MOVE_M = 0.02
STANDING_TURN_RAD = 0.01
#: [m/s] below this the ego is standing
STANDING_MPS = 0.05


def step_flags(d: float, dtheta: float, v_start: float, planned_max_v: float, max_curvature: float,
               tol_rad: float) -> tuple[float, bool]:
    """Classify one step: ``(turn excess [rad], standing move)``.

    ``d`` [m] and ``dtheta`` [rad, wrapped] are the ego's displacement and heading change over the step, ``v_start``
    its speed at the start [m/s], ``planned_max_v`` the plan's highest speed over the step [m/s]. The turn excess
    is ``|dtheta| - max_curvature * d``, flagged by the caller where it exceeds ``tol_rad``.
    """
    excess = abs(dtheta) - max_curvature * d
    standing = v_start < STANDING_MPS and planned_max_v < STANDING_MPS
    moved = standing and (d > STANDING_MOVE_M or abs(dtheta) > STANDING_TURN_RAD)
    return (excess if excess > tol_rad else 0.0), moved


def run(env_id: str, seeds: list[int], tol_rad: float) -> list[dict[str, Any]]:
    """One row per episode: flagged steps of each kind, the worst turn excess, crashed and arrived."""
    from mplib import bundled_library
    from sim import EpisodeRunner
    from sim._evaluate import _arrived

    runner = EpisodeRunner(env_id, "primitives", bundled_library())
    driver, planner = runner.driver, runner.planner
    kmax = planner.config.max_curvature
    rows = []
    for seed in seeds:
        driver.reset(seed=seed)
        planner.reset()
        turns: list[tuple[float, float, float]] = []
        moves: list[tuple[float, float, float]] = []
        crashed = False
        while driver.time < runner.limit - 1e-9:
            state = driver.world_state()
            plan = planner.plan(state)
            t0 = driver.time
            result = driver.follow(plan, runner.period)
            after = driver.world_state().ego
            d = float(np.hypot(*(after[:2] - state.ego[:2])))
            dtheta = float((after[2] - state.ego[2] + np.pi) % (2.0 * np.pi) - np.pi)
            held = plan[plan[:, 0] <= runner.period + 1e-9]
            excess, moved = step_flags(d, dtheta, float(state.ego[3]), float(np.max(held[:, 4])), kmax, tol_rad)
            if excess > 0.0:
                turns.append((round(t0, 2), round(d, 3), round(abs(dtheta), 3)))
            if moved:
                moves.append((round(t0, 2), round(d, 3), round(abs(dtheta), 3)))
            crashed |= bool(result.crashed)
            if result.crashed or result.terminated or result.truncated:
                break
        worst = max((th - kmax * d for _, d, th in turns), default=0.0)
        rows.append({"seed": seed, "turn_on_spot_steps": len(turns), "standing_move_steps": len(moves),
                     "worst_turn_excess_rad": round(float(worst), 3), "crashed": crashed,
                     "arrived": _arrived(driver, env_id), "turns": turns[:5], "moves": moves[:5]})
    runner.close()
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="intersection-v0", help="a scenario of sim.SCENARIOS")
    parser.add_argument("--seeds", default="0-9", help='"0-9", "10" (= 0-9) or "3,7,9"')
    parser.add_argument("--tol-rad", type=float, default=0.02, help="turn excess that is flagged [rad]")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    from sim import SCENARIOS

    if args.env not in SCENARIOS:
        parser.error(f"--env: one of {', '.join(SCENARIOS)}; got {args.env!r}")
    warnings.filterwarnings("ignore")
    # the benchmarks' seed syntax; run as a script, this folder is on the path
    from bench_closed_loop import parse_seeds, print_report, run_info

    t0 = time.perf_counter()
    rows = run(args.env, parse_seeds(args.seeds), args.tol_rad)
    out = {"benchmark": "standstill_moves", "env": args.env, "seeds": args.seeds, "episodes": len(rows),
           "episodes_turning_on_spot": sum(r["turn_on_spot_steps"] > 0 for r in rows),
           "turn_on_spot_steps": sum(r["turn_on_spot_steps"] for r in rows),
           "episodes_moving_while_standing": sum(r["standing_move_steps"] > 0 for r in rows),
           "standing_move_steps": sum(r["standing_move_steps"] for r in rows),
           "crashed": sum(r["crashed"] for r in rows), "arrived": sum(bool(r["arrived"]) for r in rows),
           **run_info(t0)}
    print_report(out, args.json, {"per_episode": rows})
    return 0


if __name__ == "__main__":
    sys.exit(main())
