"""Junction headroom: in the intersection episodes the planner fails, was there a gap that the gate refused?

Drives seeded intersection-v0 episodes with the primitive planner (``mplib.bundled_library()``, the scenario's
preset). At every decision where the junction gate is closed and the ego can still stop before the entry, the
episode is cloned (``copy.deepcopy`` of the driver and the planner) and, in the clone, the ego follows the go
profile (the reference path at ``junction_accel`` up to its speed profile, with no stop line:
``planner.lane_following_plan``, replanned every 0.4 s) until it is committed (it can no longer stop before the
entry), and then drives with the planner, as after any gate that opened. The clone ends ``arrived``, ``crash`` or
``time``, and records its *clearance*: the largest margin (of ``CLEARANCE_STEPS``) by which the ego's box and
every other road user's box can grow at front and back without touching at any simulated frame (−1 where they
touched as they are). Each clone runs twice:

- ``reactive``: highway-env's traffic as it is. It brakes for the ego once the ego is on its lane ahead of it.
- ``blind``: the traffic does not see the ego (``Road.neighbour_vehicles`` skips it), which is what the gate must
  assume of crossing traffic.

A failed episode has *headroom* where some forced go arrives before the time limit in the ``blind`` clone, and
*clear headroom* where it also keeps a clearance of at least ``CLEAR_M``: perfect-hindsight upper bounds on what a
gate could have gained, not gaps a gate could have known were safe.

Usage::

    python benchmarks/bench_junction_headroom.py --seeds 0-49 --json
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import sys
import time
import warnings
from collections.abc import Iterator
from typing import Any
from unittest import mock

ENV = "intersection-v0"
#: [m] margins tested per frame (the clearance reported is the largest one at which no boxes touched)
CLEARANCE_STEPS = (0.0, 0.5, 1.0, 1.5, 2.0, 3.0)
#: [m] clearance a forced go needs to count as clear headroom
CLEAR_M = 1.0


def clearance(ego: Any, others: list[Any]) -> float:
    """The largest of ``CLEARANCE_STEPS`` by which both boxes can grow at front and back without touching any other.

    Grown in length only, so that cars side by side in neighbouring lanes (2 m apart at highway-env's 4 m lanes and
    2 m widths) keep their full clearance; -1 where the boxes touch as they are.
    """
    import numpy as np

    from planner import boxes_overlap

    if not others:
        return CLEARANCE_STEPS[-1]
    xy = np.array([o.position for o in others], dtype=np.float64)
    head = np.array([o.heading for o in others], dtype=np.float64)
    half = np.array([[0.5 * o.LENGTH, 0.5 * o.WIDTH] for o in others], dtype=np.float64)
    ego_half = np.array([0.5 * ego.LENGTH, 0.5 * ego.WIDTH])
    best = -1.0
    for c in CLEARANCE_STEPS:
        grow = np.array([c, 0.0])
        if np.any(boxes_overlap(ego.position, ego.heading, ego_half + grow, xy, head, half + grow)):
            break
        best = c
    return best


@contextlib.contextmanager
def _go_world(ego: object, blind: bool, record: list[float] | None = None) -> Iterator[None]:
    """No stop line for the ego (its reference path keeps its speed profile); if ``blind``, traffic that skips it.

    With ``record``, the ego's clearance (:func:`clearance`) is appended to it after every simulated frame.
    """
    from highway_env.road.road import Road

    import planner._search as search

    original = Road.neighbour_vehicles
    original_step = Road.step

    def skip_ego(road: Road, vehicle: object, lane_index: object = None) -> tuple[object, object]:
        front, rear = original(road, vehicle, lane_index)
        return (None if front is ego else front), (None if rear is ego else rear)

    def step_and_measure(road: Road, dt: float) -> None:
        original_step(road, dt)
        if record is not None:
            record.append(clearance(ego, [v for v in road.vehicles if v is not ego]))

    with contextlib.ExitStack() as stack:
        stack.enter_context(mock.patch.object(search, "cap_at_stop_line", lambda path, s_stop, decel: path))
        if blind:
            stack.enter_context(mock.patch.object(Road, "neighbour_vehicles", skip_ego))
        if record is not None:
            stack.enter_context(mock.patch.object(Road, "step", step_and_measure))
        yield


def _episode_end(driver: Any, step: Any) -> str | None:
    """``"crash"``, ``"arrived"`` or ``"time"`` once the episode has ended after ``step``; None while it goes on."""
    if step.crashed:
        return "crash"
    if step.terminated or step.truncated:
        return "arrived" if driver.env.unwrapped.has_arrived(driver.env.unwrapped.vehicle) else "time"
    return None


def _forced_go(driver: Any, planner: Any, cfg: Any, limit_s: float, blind: bool) -> tuple[str, float, float]:
    """Go from the driver's state as if the gate had opened; return the outcome, its time [s], the clearance [m].

    Until the ego is committed (it can no longer stop before the entry) it follows the go profile; from then on it
    drives with the planner, which clears the junction as it does when committed (following a car ahead on its
    path) and then drives on with its search.
    """
    from planner import lane_following_plan
    from planner._junction import can_stop_before_entry

    ego = driver.env.unwrapped.vehicle
    frames: list[float] = []
    end = "time"
    with _go_world(ego, blind, frames):
        while driver.time < limit_s - 1e-9:
            state = driver.world_state()
            plan = planner.plan(state)
            ctx = planner._ctx
            if ctx.gate is not None and can_stop_before_entry(state, ctx.gate.s_entry, ctx.path.s_ego,
                                                              cfg.emergency_decel):
                plan = lane_following_plan(state, ctx.path, decel=0.0, horizon_s=cfg.horizon_s, dt=cfg.dt,
                                           accel=cfg.junction_accel)
            done = _episode_end(driver, driver.follow(plan, cfg.replan_period_s))
            if done is not None:
                end = done
                break
    return end, driver.time, min(frames, default=CLEARANCE_STEPS[-1])


def headroom(seeds: list[int], limit_s: float = 13.0) -> list[dict[str, Any]]:
    """One row per episode: its outcome and, for each forced go tried, its decision time and both clones' outcomes."""
    from mplib import bundled_library
    from planner import PlannerConfig, PrimitivePlanner
    from planner._junction import can_stop_before_entry
    from sim import TrajectoryDriver

    cfg = PlannerConfig.for_env(ENV)
    library = bundled_library()
    rows = []
    for seed in seeds:
        planner = PrimitivePlanner(library, cfg)
        driver = TrajectoryDriver(ENV)
        driver.reset(seed=seed)
        planner.reset()
        tries = []
        end = "time"
        while driver.time < limit_s - 1e-9:
            state = driver.world_state()
            plan = planner.plan(state)
            ctx = planner._ctx
            gate = ctx.gate
            if gate is not None and not gate.is_open and can_stop_before_entry(state, gate.s_entry, ctx.path.s_ego,
                                                                                cfg.emergency_decel):
                outcome = {}
                for mode in ("reactive", "blind"):
                    clone_driver, clone_planner = copy.deepcopy((driver, planner))
                    outcome[mode] = _forced_go(clone_driver, clone_planner, cfg, limit_s, blind=mode == "blind")
                tries.append({"t_s": round(driver.time, 2), "v_mps": round(float(state.ego[3]), 2),
                              "blocker": int(gate.blocker),
                              **{mode: {"end": e, "t_end_s": round(t, 2), "clearance_m": c}
                                 for mode, (e, t, c) in outcome.items()}})
            done = _episode_end(driver, driver.follow(plan, cfg.replan_period_s))
            if done is not None:
                end = done
                break
        rows.append({"seed": seed, "end": end, "forced_go": tries})
        driver.close()
    return rows


def summarise(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Counts of failed episodes with headroom in each mode (and clear headroom, blind), and the earliest such go."""
    failed = [r for r in rows if r["end"] != "arrived"]
    out: dict[str, Any] = {"episodes": len(rows), "arrived": len(rows) - len(failed), "failed": len(failed),
                           "clear_m": CLEAR_M}
    for name, mode, need in (("reactive", "reactive", -1.0), ("blind", "blind", -1.0),
                             ("blind_clear", "blind", CLEAR_M)):
        first = {}
        for r in failed:
            ok = [g for g in r["forced_go"] if g[mode]["end"] == "arrived" and g[mode]["clearance_m"] >= need]
            if ok:
                first[r["seed"]] = {"t_s": ok[0]["t_s"], "arrives_s": ok[0][mode]["t_end_s"],
                                    "clearance_m": ok[0][mode]["clearance_m"]}
        out[f"failed_with_headroom_{name}"] = len(first)
        out[f"earliest_go_{name}"] = first
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", default="0-49", help='"0-49", "50" (= 0-49) or "3,7,9"')
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    warnings.filterwarnings("ignore")
    # the benchmarks' seed syntax; run as a script, this folder is on the path
    from bench_closed_loop import parse_seeds, print_report, run_info

    t0 = time.perf_counter()
    rows = headroom(parse_seeds(args.seeds))
    out = {"benchmark": "junction_headroom", "env": ENV, "seeds": args.seeds, **summarise(rows), **run_info(t0)}
    print_report(out, args.json, {"episodes_detail": rows})
    return 0


if __name__ == "__main__":
    sys.exit(main())
