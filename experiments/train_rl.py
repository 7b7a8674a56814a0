"""Train PPO / DQN on primitive actions and, with the same budget and seeds, on highway-env's own actions.

For every algorithm (``--algo``) and every training seed (``--seeds``), two agents learn the same scenario
(``--scenario``, a highway-env id such as ``highway-fast-v0``) for the same number of decisions (``--timesteps``)
with the same hyperparameters (highway-env's own SB3 examples: an MLP of 256 × 256):

- ``primitive``: ``mplib/Primitive*-v0`` (:class:`sim.PrimitiveEnv` with its default reward and road action
  range) behind :class:`sim.DiscretePrimitiveActions` with lane choices only (keep lane, lane -1, lane +1, each
  with the speed changes of ``--speed-changes``, 1 s each, driven by the library's primitives), discounted per
  second (semi-MDP: ``γ_s ** info["duration"]``, :mod:`sim._sb3`);
- ``shielded``: the same, with the env's safety shield on (``config["safety_shield"]``: an action whose trajectory
  fails the planner's RSS check is replaced by in-lane braking and charged ``shield_penalty``);
- ``meta``: highway-env's env of the same scenario, with its ``DiscreteMetaAction`` and its own reward, discounted
  per step (one step is one second there, so both discount the same per second).

Each saved model is reloaded from disk and evaluated greedily on held-out seeds (``--eval-seed`` onwards, never
used in training). Writes to ``--out``: ``config.json`` (resolved arguments and versions), ``models/*.zip``,
``curve.csv`` (one row per training episode), ``curve.png``, ``episodes.csv`` (one row per evaluation episode),
``table.csv`` and ``table.md`` (return, collision, off-road, mean speed, episode length and truncation rate),
``report.json``.

stable-baselines3 and torch are not dependencies of mplib: ``pip install -e ".[rl]"``.

Usage::

    python experiments/train_rl.py --algo ppo --timesteps 30000 --n-envs 2 --seeds 0 --out results/rl
    # or one process per algorithm and action space, then one table and one curve:
    python experiments/train_rl.py --algo ppo --kinds primitive --timesteps 15000 --out results/rl/ppo_primitive
    python experiments/train_rl.py --merge results/rl/ppo_primitive results/rl/ppo_meta --out results/rl
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

KINDS = ("primitive", "shielded", "meta")
KIND_LABELS = {"primitive": "primitives", "shielded": "primitives + safety shield", "meta": "DiscreteMetaAction"}
HIDDEN = [256, 256]


def _import_sb3() -> Any:
    try:
        import stable_baselines3
    except ImportError:
        sys.stderr.write(
            "train_rl: error: stable-baselines3 is not installed (it is not an mplib dependency). "
            "Install it with 'pip install -e \".[rl]\"' to run this experiment.\n"
        )
        raise SystemExit(2) from None
    return stable_baselines3


# -- environments ---------------------------------------------------------------------------------------------
def make_env(kind: str, scenario: str, library: str | None = None,
             speed_changes: tuple[float, ...] = (-5.0, -2.0, 0.0, 2.0, 5.0), config: dict[str, Any] | None = None
             ) -> Any:
    """One env of ``kind`` ``"primitive"``, ``"shielded"`` or ``"meta"`` for the highway-env id ``scenario``."""
    import gymnasium as gym

    import sim
    from sim import DiscretePrimitiveActions

    limit = sim.SCENARIOS[scenario].time_limit_s
    if kind in ("primitive", "shielded"):
        gym_id = sim.SCENARIOS[scenario].gym_id
        env = gym.make(gym_id, library=library,
                       config={**(config or {}), "safety_shield": kind == "shielded"})
        return DiscretePrimitiveActions(env, lanes=(0, -1, 1), speed_changes=speed_changes, primitives=())
    if kind == "meta":
        import warnings

        import highway_env  # noqa: F401  (registers the ids)

        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message=".*is out of date.*")
            env = gym.make(scenario, config={"duration": limit, **(config or {})})
        base: Any = env.unwrapped
        steps = int(math.ceil(limit * base.config["policy_frequency"]))
        return gym.wrappers.TimeLimit(env, max_episode_steps=steps)
    raise ValueError(f"unknown env kind {kind!r}")


def step_facts(kind: str, env: Any, info: dict[str, Any]) -> tuple[float, float, bool, bool, str | None]:
    """``(duration [s], mean speed [m/s], crashed, offroad, end)`` of the last step."""
    if kind != "meta":
        return float(info["duration"]), float(info["mean_speed"]), bool(info["crashed"]), bool(info["offroad"]), \
            info.get("end")
    base = env.unwrapped
    ego = base.vehicle
    return 1.0 / float(base.config["policy_frequency"]), float(ego.speed), bool(ego.crashed), not bool(ego.on_road), \
        None


def run_episode(kind: str, env: Any, policy: Any, seed: int) -> dict[str, Any]:
    """One greedy episode: return, crashed, offroad, time-weighted mean speed, length [s], truncated."""
    obs, _ = env.reset(seed=seed)
    total, length, dist = 0.0, 0.0, 0.0
    crashed = offroad = truncated = False
    end = None
    while True:
        action, _ = policy.predict(obs, deterministic=True)
        obs, reward, terminated, trunc, info = env.step(action)
        total += float(reward)
        dt, speed, c, o, end = step_facts(kind, env, info)
        length += dt
        dist += speed * dt
        crashed, offroad = crashed or c, offroad or o
        if terminated or trunc:
            truncated = bool(trunc and not terminated)
            break
    if end is None:
        end = "crash" if crashed else "offroad" if offroad else "time_limit" if truncated else "road_end"
    return {"seed": seed, "return": total, "crashed": crashed, "offroad": offroad and not crashed,
            "mean_speed": dist / max(length, 1e-9), "length_s": length, "truncated": truncated, "end": end}


def evaluate(kind: str, model: Any, env: Any, episodes: int, seed: int) -> list[dict[str, Any]]:
    """Greedy episodes on the seeds ``seed, seed + 1, ...``."""
    return [run_episode(kind, env, model, seed + k) for k in range(episodes)]


def summarize(rows: list[dict[str, Any]]) -> dict[str, float]:
    """Mean and spread of the evaluation episodes."""
    ret = np.array([r["return"] for r in rows])
    return {
        "episodes": len(rows),
        "return_mean": float(ret.mean()), "return_std": float(ret.std()),
        "collision_rate": float(np.mean([r["crashed"] for r in rows])),
        "offroad_rate": float(np.mean([r["offroad"] for r in rows])),
        "mean_speed_mps": float(np.mean([r["mean_speed"] for r in rows])),
        "mean_speed_p10": float(np.percentile([r["mean_speed"] for r in rows], 10)),
        "length_s": float(np.mean([r["length_s"] for r in rows])),
        "truncation_rate": float(np.mean([r["truncated"] for r in rows])),
    }


# -- training -------------------------------------------------------------------------------------------------
def make_curve_callback(kind: str, rows: list[dict[str, Any]], tag: dict[str, Any]) -> Any:
    from stable_baselines3.common.callbacks import BaseCallback

    class Curve(BaseCallback):
        """One row per finished training episode (return, crash, speed, length)."""

        def _on_training_start(self) -> None:
            n = self.training_env.num_envs
            self.acc: list[dict[str, Any]] = [
                {"return": 0.0, "length": 0.0, "dist": 0.0, "crashed": False, "offroad": False} for _ in range(n)]

        def _on_step(self) -> bool:
            infos, rewards, dones = self.locals["infos"], self.locals["rewards"], self.locals["dones"]
            for i, info in enumerate(infos):
                a = self.acc[i]
                a["return"] += float(rewards[i])
                if kind != "meta":
                    dt, speed = float(info["duration"]), float(info["mean_speed"])
                    c, o = bool(info["crashed"]), bool(info["offroad"])
                else:
                    dt, speed, c, o = 1.0, float(info.get("speed", 0.0)), bool(info.get("crashed", False)), False
                a["length"] += dt
                a["dist"] += speed * dt
                a["crashed"] = bool(a["crashed"]) or c
                a["offroad"] = bool(a["offroad"]) or o
                if dones[i]:
                    rows.append({**tag, "timesteps": self.num_timesteps, "return": a["return"],
                                 "crashed": a["crashed"], "offroad": a["offroad"] and not a["crashed"],
                                 "mean_speed": a["dist"] / max(a["length"], 1e-9), "length_s": a["length"],
                                 "truncated": bool(info.get("TimeLimit.truncated", False))})
                    self.acc[i] = {"return": 0.0, "length": 0.0, "dist": 0.0, "crashed": False, "offroad": False}
            return True

    return Curve()


def build_model(sb3: Any, algo: str, kind: str, venv: Any, seed: int, gamma: float, timesteps: int,
                n_envs: int) -> tuple[Any, list[Any]]:
    """The SB3 model (highway-env's example hyperparameters) and its extra callbacks."""
    from sim import SemiMDPCallback, semi_mdp_kwargs

    policy_kwargs = {"net_arch": HIDDEN}
    semi = semi_mdp_kwargs(algo, gamma) if kind != "meta" else {"gamma": gamma}
    callbacks: list[Any] = [SemiMDPCallback()] if (kind != "meta" and algo == "ppo") else []
    if algo == "ppo":
        model = sb3.PPO("MlpPolicy", venv, seed=seed, n_steps=max(16, 512 // n_envs), batch_size=64, n_epochs=10,
                        learning_rate=5e-4, policy_kwargs=policy_kwargs, verbose=0, device="cpu", **semi)
    else:
        if kind != "meta":
            semi = {**semi, "gamma": gamma}  # unused by the semi-MDP buffer, recorded for the reader
        model = sb3.DQN("MlpPolicy", venv, seed=seed, learning_rate=5e-4, buffer_size=15_000,
                        learning_starts=min(200, timesteps // 4), batch_size=32, train_freq=1, gradient_steps=1,
                        target_update_interval=50, exploration_fraction=0.7, policy_kwargs=policy_kwargs,
                        verbose=0, device="cpu", **semi)
    return model, callbacks


def train_one(sb3: Any, args: argparse.Namespace, algo: str, kind: str, seed: int,
              curve: list[dict[str, Any]]) -> tuple[Path, float]:
    from stable_baselines3.common.env_util import make_vec_env

    speed_changes = tuple(args.speed_changes)
    venv = make_vec_env(lambda: make_env(kind, args.scenario, args.library, speed_changes), n_envs=args.n_envs,
                        seed=seed)
    model, callbacks = build_model(sb3, algo, kind, venv, seed, args.gamma, args.timesteps, args.n_envs)
    tag = {"algo": algo, "env": kind, "seed": seed}
    callbacks.append(make_curve_callback(kind, curve, tag))
    start = time.perf_counter()
    model.learn(total_timesteps=args.timesteps, callback=callbacks)
    seconds = time.perf_counter() - start
    path = args.out / "models" / f"{algo}_{kind}_seed{seed}.zip"
    path.parent.mkdir(parents=True, exist_ok=True)
    model.save(path)
    venv.close()
    return path, seconds


# -- output ---------------------------------------------------------------------------------------------------
def write_csv(path: Path, rows: list[dict[str, Any]]) -> None:
    if not rows:
        path.write_text("")
        return
    with path.open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)


def plot_curve(path: Path, curve: list[dict[str, Any]], window: int = 20) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(14, 4))
    groups = sorted({(r["algo"], r["env"], r["seed"]) for r in curve})
    for algo, kind, seed in groups:
        rows = [r for r in curve if (r["algo"], r["env"], r["seed"]) == (algo, kind, seed)]
        x = np.array([r["timesteps"] for r in rows])
        label = f"{algo.upper()} {KIND_LABELS[kind]} (seed {seed})"
        for ax, key in zip(axes, ("mean_speed", "crashed", "length_s"), strict=True):
            y = np.array([float(r[key]) for r in rows])
            k = min(window, len(y))
            smooth = np.convolve(y, np.ones(k) / k, mode="valid") if k else y
            ax.plot(x[k - 1:] if k else x, smooth, label=label)
    for ax, title in zip(axes, ("mean speed [m/s]", "collision rate", "episode length [s]"), strict=True):
        ax.set_xlabel("training decisions")
        ax.set_title(f"{title} (moving mean of {window} episodes)")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def table_markdown(rows: list[dict[str, Any]]) -> str:
    head = ("| algorithm | actions | decisions | seeds | episodes | return | collision | off-road | mean speed [m/s] "
            "| episode length [s] | truncated | train time [s] |\n|---|---|---|---|---|---|---|---|---|---|---|---|\n")
    lines = []
    for r in rows:
        lines.append(
            f"| {r['algo'].upper()} | {KIND_LABELS[r['env']]} "
            f"| {r['timesteps']} | {r['seeds']} | {r['episodes']} | {r['return_mean']:.1f} ± {r['return_std']:.1f} "
            f"| {r['collision_rate']:.0%} | {r['offroad_rate']:.0%} | {r['mean_speed_mps']:.1f} "
            f"| {r['length_s']:.1f} | {r['truncation_rate']:.0%} | {r['train_seconds']:.0f} |")
    return head + "\n".join(lines) + "\n"


def _read_csv(path: Path) -> list[dict[str, Any]]:
    """Rows of a CSV written by this script, with numbers and booleans parsed back."""
    def parse(value: str) -> Any:
        if value in ("True", "False"):
            return value == "True"
        try:
            return int(value)
        except ValueError:
            try:
                return float(value)
            except ValueError:
                return value

    if not path.is_file() or path.stat().st_size == 0:
        return []
    with path.open(newline="") as fh:
        return [{k: parse(v) for k, v in row.items()} for row in csv.DictReader(fh)]


def merge(dirs: list[Path], out: Path) -> int:
    """Combine the outputs of several runs (e.g. one process per algorithm and action space) into ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    curve, episodes, table = [], [], []
    for d in dirs:
        curve += _read_csv(d / "curve.csv")
        episodes += _read_csv(d / "episodes.csv")
        for row in _read_csv(d / "table.csv"):
            row["seeds"] = str(row["seeds"])
            table.append(row)
    write_csv(out / "curve.csv", curve)
    write_csv(out / "episodes.csv", episodes)
    write_csv(out / "table.csv", table)
    (out / "table.md").write_text(table_markdown(table))
    plot_curve(out / "curve.png", curve)
    (out / "report.json").write_text(json.dumps({"table": table, "runs": [str(d) for d in dirs]}, indent=2) + "\n")
    sys.stdout.write(table_markdown(table))
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="Train PPO/DQN on primitive actions and on highway-env's "
                                                 "DiscreteMetaAction with the same budget (needs stable-baselines3).")
    parser.add_argument("--scenario", default="highway-fast-v0", help="highway-env id of the scenario")
    parser.add_argument("--library", default=None, help="saved library (default: mplib.bundled_library())")
    parser.add_argument("--algo", nargs="+", choices=("ppo", "dqn"), default=["ppo"], help="algorithms to train")
    parser.add_argument("--kinds", nargs="+", choices=KINDS, default=list(KINDS),
                        help="which action spaces to train: primitive, shielded (primitives behind the safety shield), "
                             "meta (the peer)")
    parser.add_argument("--timesteps", type=int, default=2000, help="training decisions per agent")
    parser.add_argument("--n-envs", type=int, default=2, help="environments per agent (in one process)")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0], help="training seeds")
    parser.add_argument("--gamma", type=float, default=0.8, help="discount per second (per step for the peer)")
    parser.add_argument("--speed-changes", type=float, nargs="+", default=[-5.0, -2.0, 0.0, 2.0, 5.0],
                        help="speed changes of the primitive agent's lane choices [m/s]")
    parser.add_argument("--eval-episodes", type=int, default=20, help="held-out evaluation episodes per agent")
    parser.add_argument("--eval-seed", type=int, default=100_000, help="first held-out seed")
    parser.add_argument("--threads", type=int, default=1, help="torch threads")
    parser.add_argument("--out", type=Path, default=Path("results/train_rl"))
    parser.add_argument("--merge", type=Path, nargs="+", default=None, metavar="DIR",
                        help="only combine the outputs of earlier runs in these folders into --out")
    args = parser.parse_args(argv)
    if args.merge:
        return merge(args.merge, args.out)
    if args.timesteps < 1 or args.n_envs < 1 or args.eval_episodes < 1:
        parser.error("--timesteps, --n-envs and --eval-episodes must be positive")
    if not 0.0 < args.gamma <= 1.0:
        parser.error("--gamma must be in (0, 1]")

    sb3 = _import_sb3()
    import torch

    torch.set_num_threads(max(1, args.threads))
    args.out.mkdir(parents=True, exist_ok=True)
    config = {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()}
    config["versions"] = {"stable_baselines3": sb3.__version__, "torch": torch.__version__}
    (args.out / "config.json").write_text(json.dumps(config, indent=2) + "\n")

    curve: list[dict[str, Any]] = []
    episodes: list[dict[str, Any]] = []
    table: list[dict[str, Any]] = []
    for algo in args.algo:
        for kind in args.kinds:
            per_seed: list[dict[str, Any]] = []
            seconds_total = 0.0
            for seed in args.seeds:
                path, seconds = train_one(sb3, args, algo, kind, seed, curve)
                seconds_total += seconds
                model = getattr(sb3, algo.upper()).load(path, device="cpu")  # evaluate what was saved
                env = make_env(kind, args.scenario, args.library, tuple(args.speed_changes))
                rows = evaluate(kind, model, env, args.eval_episodes, args.eval_seed)
                env.close()
                for r in rows:
                    r.update({"algo": algo, "env": kind, "train_seed": seed})
                per_seed += rows
                sys.stdout.write(json.dumps({"algo": algo, "env": kind, "seed": seed, "train_seconds": seconds,
                                             **summarize(rows)}) + "\n")
                sys.stdout.flush()
            episodes += per_seed
            table.append({"algo": algo, "env": kind, "timesteps": args.timesteps, "n_envs": args.n_envs,
                          "seeds": " ".join(map(str, args.seeds)), **summarize(per_seed),
                          "train_seconds": seconds_total,
                          "decisions_per_s": args.timesteps * len(args.seeds) / max(seconds_total, 1e-9)})
            write_csv(args.out / "curve.csv", curve)
            write_csv(args.out / "episodes.csv", episodes)
            write_csv(args.out / "table.csv", table)
            (args.out / "table.md").write_text(table_markdown(table))
    plot_curve(args.out / "curve.png", curve)
    (args.out / "report.json").write_text(json.dumps({"table": table}, indent=2) + "\n")
    sys.stdout.write(table_markdown(table))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
