"""Simulation throughput: our trajectory-following ego vs plain highway-env with the same traffic.

Three runners on the same env id, config and seeds, each simulating ``--seconds`` per episode
(episodes are not cut at a crash, so every runner simulates the same time):

- ``highway_env``: plain highway-env, ``env.step(IDLE)`` (DiscreteMetaAction), one decision per
  ``1 / policy_frequency`` s;
- ``driver``: :class:`sim.TrajectoryDriver` (kinematic mode) following a constant-speed
  lane-keeping trajectory, one ``follow`` per second;
- ``primitive_env``: :class:`sim.PrimitiveEnv` stepping a straight 1 s primitive of the toy
  library (rollout, closed-loop drive, observation); a crash ends a step early and the env is
  reset (timed), so its simulated time can be a little less than the others'.

The runners are interleaved per episode to share machine noise. ``overhead`` = 1 − ours / theirs
on simulated seconds per wall second (driver vs highway_env); ``primitive_env_overhead`` likewise.

Usage: ``python benchmarks/bench_sim.py [--env highway-fast-v0] [--episodes 3] [--seconds 20] --json``
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
import warnings
from typing import Any

import numpy as np


def run_highway(env_id: str, seed: int, seconds: float, config: dict[str, Any]) -> tuple[float, int, float]:
    import gymnasium as gym
    import highway_env  # noqa: F401

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        env = gym.make(env_id, config=config or None)
    env.reset(seed=seed)
    base = env.unwrapped
    idle = base.action_type.actions_indexes["IDLE"]
    steps = int(round(seconds * base.config["policy_frequency"]))
    start = time.perf_counter()
    for _ in range(steps):
        env.step(idle)
    wall = time.perf_counter() - start
    sim_s = steps / base.config["policy_frequency"]
    env.close()
    return wall, steps, sim_s


def run_driver(env_id: str, seed: int, seconds: float, config: dict[str, Any]) -> tuple[float, int, float]:
    from sim import TrajectoryDriver, lane_following_trajectory

    driver = TrajectoryDriver(env_id, config=config or None)
    driver.reset(seed=seed)
    steps = int(round(seconds))
    start = time.perf_counter()
    for _ in range(steps):
        plan = lane_following_trajectory(driver, 1.5)
        driver.follow(plan, 1.0, stop_on_crash=False)
    wall = time.perf_counter() - start
    sim_s = driver.time
    driver.close()
    return wall, steps, sim_s


def run_primitive_env(env_id: str, seed: int, seconds: float, config: dict[str, Any],
                      library: Any) -> tuple[float, int, float]:
    from sim import PrimitiveEnv

    env = PrimitiveEnv(env_id, library, config={**config, "duration": seconds + 1.0})
    env.reset(seed=seed)
    m = next(i for i, p in enumerate(library.primitives)
             if np.all(p.goal_min <= 0) and np.all(p.goal_max >= 0) and p.duration_min <= 1.0 <= p.duration_max)
    action = {"primitive": m, "goal": np.zeros(2), "duration": np.array([1.0])}
    steps = int(round(seconds))
    sim_s = 0.0
    start = time.perf_counter()
    for k in range(steps):
        _, _, terminated, truncated, info = env.step(action)
        executed = np.asarray(info["executed"])
        sim_s += float(executed[-1, 0] - executed[0, 0])
        if terminated or truncated:  # a crash ends the step early: start a new scene
            env.reset(seed=seed + 1000 * (k + 1))
    wall = time.perf_counter() - start
    env.close()
    return wall, steps, sim_s


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="highway-fast-v0")
    parser.add_argument("--episodes", type=int, default=3)
    parser.add_argument("--seconds", type=float, default=20.0, help="simulated seconds per episode")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)

    from mplib import toy_library

    library = toy_library()
    config: dict[str, Any] = {"duration": args.seconds + 1.0}
    totals = {name: [0.0, 0, 0.0] for name in ("highway_env", "driver", "primitive_env")}
    # warm-up (imports, first env creation)
    run_highway(args.env, args.seed, 1.0, config)
    run_driver(args.env, args.seed, 1.0, config)
    for k in range(args.episodes):
        seed = args.seed + k
        for name, result in (("highway_env", run_highway(args.env, seed, args.seconds, config)),
                             ("driver", run_driver(args.env, seed, args.seconds, config)),
                             ("primitive_env", run_primitive_env(args.env, seed, args.seconds, config, library))):
            for i in range(3):
                totals[name][i] += result[i]

    def rates(name: str) -> dict[str, float]:
        wall, steps, sim_s = totals[name]
        return {"steps_per_s": round(steps / wall, 2), "sim_s_per_wall_s": round(sim_s / wall, 2),
                "wall_s": round(wall, 3), "sim_s": round(sim_s, 2)}

    theirs, ours, prim = rates("highway_env"), rates("driver"), rates("primitive_env")
    out = {
        "benchmark": "sim",
        "env_id": args.env,
        "episodes": args.episodes,
        "seconds_per_episode": args.seconds,
        "seed": args.seed,
        "highway_env": theirs,
        "driver": ours,
        "primitive_env": prim,
        "ours_sim_s_per_wall_s": ours["sim_s_per_wall_s"],
        "highway_env_sim_s_per_wall_s": theirs["sim_s_per_wall_s"],
        "overhead": round(1.0 - ours["sim_s_per_wall_s"] / theirs["sim_s_per_wall_s"], 4),
        "primitive_env_overhead": round(1.0 - prim["sim_s_per_wall_s"] / theirs["sim_s_per_wall_s"], 4),
        "target_overhead": 0.2,
        "python": platform.python_version(),
        "machine": platform.machine(),
    }
    if args.json:
        sys.stdout.write(json.dumps(out) + "\n")
    else:
        for key, value in out.items():
            sys.stdout.write(f"{key}: {value}\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
