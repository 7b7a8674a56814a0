"""Train an RL agent whose actions are retargeted motion primitives (a short example).

DQN (or PPO) from stable-baselines3 on :class:`sim.DiscretePrimitiveActions` over
``mplib/PrimitiveHighwayFast-v0``: each action is one primitive of the library at one grid goal
and duration, driven in closed loop. stable-baselines3 (and torch) are *not* dependencies of
mplib; install them yourself (``pip install stable-baselines3``) to run this script.

Writes ``config.json`` (resolved arguments), ``model.zip`` and ``eval.json`` (mean return, crash
rate and mean speed over ``--eval-episodes`` greedy episodes) to ``--out``.

Usage::

    python experiments/train_rl.py --timesteps 2000 --seed 0 --out results/rl_dqn
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np


def _import_sb3() -> Any:
    try:
        import stable_baselines3
    except ImportError:
        sys.stderr.write(
            "train_rl: error: stable-baselines3 is not installed (it is not an mplib dependency). "
            "Install it with 'pip install stable-baselines3' to run this example.\n"
        )
        raise SystemExit(2) from None
    return stable_baselines3


def make_env(env_id: str, library: str | None, seed: int, n_goal: int, n_duration: int) -> Any:
    import gymnasium as gym

    import sim  # noqa: F401  (registers the ids)
    from sim import DiscretePrimitiveActions

    env = gym.make(env_id, library=library)
    env = DiscretePrimitiveActions(env, n_goal=n_goal, n_duration=n_duration)
    env.reset(seed=seed)
    return env


def evaluate(model: Any, env: Any, episodes: int, seed: int) -> dict[str, float]:
    returns, crashes, speeds = [], 0, []
    for k in range(episodes):
        obs, _ = env.reset(seed=seed + 10_000 + k)
        done, total = False, 0.0
        info: dict[str, Any] = {}
        while not done:
            action, _ = model.predict(obs, deterministic=True)
            obs, reward, terminated, truncated, info = env.step(action)
            total += float(reward)
            speeds.append(float(info["speed"]))
            done = terminated or truncated
        returns.append(total)
        crashes += int(bool(info.get("crashed", False)))
    return {"episodes": episodes, "mean_return": float(np.mean(returns)), "crash_rate": crashes / episodes,
            "mean_speed_mps": float(np.mean(speeds)) if speeds else 0.0}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="Train DQN/PPO on primitive actions (needs stable-baselines3).")
    parser.add_argument("--env", default="mplib/PrimitiveHighwayFast-v0", help="a registered mplib/Primitive* id")
    parser.add_argument("--library", default=None, help="saved library (default: the toy library)")
    parser.add_argument("--algo", choices=("dqn", "ppo"), default="dqn")
    parser.add_argument("--timesteps", type=int, default=2000, help="environment steps (primitives) to train")
    parser.add_argument("--n-goal", type=int, default=3, help="grid goal values per dimension")
    parser.add_argument("--n-duration", type=int, default=2, help="grid durations per primitive")
    parser.add_argument("--eval-episodes", type=int, default=5)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=Path("results/train_rl"))
    args = parser.parse_args(argv)

    sb3 = _import_sb3()
    args.out.mkdir(parents=True, exist_ok=True)
    config = {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()}
    config["stable_baselines3"] = getattr(sb3, "__version__", "?")
    (args.out / "config.json").write_text(json.dumps(config, indent=2) + "\n")

    env = make_env(args.env, args.library, args.seed, args.n_goal, args.n_duration)
    if args.algo == "dqn":
        model = sb3.DQN("MlpPolicy", env, seed=args.seed, learning_starts=min(200, args.timesteps // 2),
                        buffer_size=10_000, target_update_interval=200, exploration_fraction=0.5, verbose=0)
    else:
        model = sb3.PPO("MlpPolicy", env, seed=args.seed, n_steps=min(256, max(args.timesteps, 16)),
                        batch_size=64, verbose=0)
    model.learn(total_timesteps=args.timesteps)
    model.save(args.out / "model.zip")
    report = evaluate(model, env, args.eval_episodes, args.seed)
    (args.out / "eval.json").write_text(json.dumps(report, indent=2) + "\n")
    sys.stdout.write(json.dumps(report) + "\n")
    env.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
