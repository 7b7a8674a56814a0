"""Learn a primitive library from the bundled logs, then drive with it in highway-env.

The project's main pipeline in one command:

1. learn 16 primitives from the bundled NGSIM + comma2k19 logs by probabilistic segmentation
   (:func:`mplib.learn`, method ``probs``) and save them as ``library.json``;
2. evaluate the ``primitives`` planner (:class:`planner.PrimitivePlanner` with that library) against the
   ``idm`` (highway-env's IDM/MOBIL driving the ego) and ``idle`` (constant speed in lane) baselines on each
   scenario with :func:`sim.evaluate` (seeded episodes: episode k uses seed ``--seed + k``);
3. write, into ``--out``:

   - ``results.md`` (table of the metrics per env × policy) and ``results.json`` (the full summaries);
   - ``outcomes.png`` (collision, success and mean speed per env and policy) and ``comfort.png``
     (distributions of lateral acceleration, jerk and speed change of the ego vs the NGSIM drivers);
   - a GIF (``--video``, default ``OUT/highway.gif``) of the first highway-fast-v0 ``primitives`` episode
     with each plan drawn, a legend (ego, others, plan) and a caption (env, seed, ego speed) on every frame;
   - ``config.json``: resolved arguments, seeds, episode counts and versions.

Episodes. ``--episodes`` (default 3) per env and policy, except highway-v0 (15 Hz simulation, about
5 simulated steps per second of wall time): at most 2 episodes, each capped at ``--highway-v0-seconds``
(default 15 s of its 40 s). ``--quick`` is a smoke run: 1 episode per env and policy, every episode
capped at 5 s, a short GIF. With the defaults the script ran in 37 s of wall time on the 2-core x86-64
development box (``--jobs 2`` evaluations in parallel; December 2026). An episode stopped by that cap
neither succeeded nor failed: ``results.md`` marks its success as n/a.

Usage: python experiments/learn_then_plan.py [--out DIR] [--seed S] [--episodes N] [--envs E [E ...]]
       [--video PATH] [--jobs J] [--quick]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
import warnings
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

ENVS = ("highway-fast-v0", "highway-v0", "merge-v0", "roundabout-v0", "intersection-v0")
POLICIES = ("primitives", "idm", "idle")
COLUMNS = (("collision_rate", "collision", "{:.0%}"), ("success_rate", "success", "{:.0%}"),
           ("arrived_rate", "arrived", "{:.0%}"), ("mean_speed_mps", "speed [m/s]", "{:.1f}"),
           ("lane_changes", "lane changes", "{:.1f}"), ("plan_ms_p50", "plan ms p50", "{:.1f}"),
           ("plan_ms_p99", "plan ms p99", "{:.1f}"), ("jerk_p95", "jerk p95 [m/s³]", "{:.2f}"),
           ("lat_acc_p95", "lat. acc. p95 [m/s²]", "{:.2f}"), ("human_likeness", "human-likeness ↓", "{:.3f}"))
COLOURS = {"primitives": "#1f77b4", "idm": "#ff7f0e", "idle": "#7f7f7f", "NGSIM": "#2ca02c"}


def log(msg: str) -> None:
    print(f"[learn_then_plan] {msg}", file=sys.stderr, flush=True)


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", default="results/learn_then_plan", help="output folder")
    p.add_argument("--seed", type=int, default=0, help="learning seed and first episode seed")
    p.add_argument("--episodes", type=int, default=3, help="episodes per env and policy (default 3)")
    p.add_argument("--envs", nargs="+", default=list(ENVS), choices=ENVS, metavar="ENV",
                   help=f"scenarios (default: all of {', '.join(ENVS)})")
    p.add_argument("--highway-v0-seconds", type=float, default=15.0,
                   help="cap on each highway-v0 episode [s] (default 15)")
    p.add_argument("--video", default=None, help="GIF/MP4 of a primitives episode (default OUT/highway.gif)")
    p.add_argument("--jobs", type=int, default=2, help="evaluations run in parallel (default 2)")
    p.add_argument("--quick", action="store_true", help="smoke run: 1 short episode per env and policy")
    args = p.parse_args(argv)
    if args.episodes < 1:
        p.error(f"--episodes must be >= 1. Got {args.episodes} instead.")
    if args.jobs < 1:
        p.error(f"--jobs must be >= 1. Got {args.jobs} instead.")
    return args


def episode_plan(args: argparse.Namespace) -> dict[str, dict[str, float | int]]:
    """Episodes and time cap per env, as resolved from the arguments."""
    plan: dict[str, dict[str, float | int]] = {}
    for env in args.envs:
        episodes, cap = args.episodes, 60.0
        if env == "highway-v0":
            episodes, cap = min(args.episodes, 2), args.highway_v0_seconds
        if args.quick:
            episodes, cap = 1, 5.0
        plan[env] = {"episodes": episodes, "max_episode_s": cap}
    return plan


def learn_library(out: Path, seed: int) -> tuple[Any, dict[str, Any]]:
    """Learn the library from the bundled logs and save it to ``out/library.json``."""
    from mplib import learn, load_logs

    t0 = time.perf_counter()
    tracks, report = load_logs()
    library, _ = learn(tracks, method="probs", n_primitives=16, seed=seed, provenance={"data": report.files})
    library.save(out / "library.json")
    info = {"tracks": len(tracks), "primitives": len(library), "learn_s": time.perf_counter() - t0,
            "describe": library.describe()}
    return library, info


def capped(episode: dict[str, Any]) -> bool:
    """Whether the script's cap (``max_episode_s``) ended an episode (set by :func:`_run_one`)."""
    return bool(episode["capped"])


def mark_capped(result: dict[str, Any], max_episode_s: float) -> None:
    """Flag each episode that ran into the script's cap before the env's own time limit ended it.

    Such an episode neither succeeded nor failed: it ran without a crash until the script stopped it.
    """
    from sim import SCENARIOS

    limit = SCENARIOS[result["env"]].time_limit_s
    for e in result["per_episode"]:
        e["capped"] = bool(max_episode_s < limit - 1e-9 and not e["crashed"] and not e["offroad"]
                           and e["duration_s"] >= max_episode_s - 1e-6)


def record_video(env: str, library: Any, seed: int, max_episode_s: float, path: Path) -> Path:
    """Drive one ``primitives`` episode (seed ``seed``, as episode 0 of the evaluation) and write it as a GIF.

    Every frame shows the current plan, the legend (ego, others, plan) and the caption
    ``env · seed S · v m/s`` with the ego's speed at that frame.
    """
    from sim import EpisodeRunner, save_video

    runner = EpisodeRunner(env, "primitives", library, max_episode_s=max_episode_s, render=True)
    try:
        driver = runner.driver
        driver.reset(seed=seed)
        runner.planner.reset()
        frames: list[Any] = []
        captions: list[str] = []
        while driver.time < runner.limit - 1e-9:
            plan = runner.planner.plan(driver.world_state())
            res = driver.follow(plan, runner.period, record_frames=True)
            frames.extend(res.frames or [])
            captions.extend(f"{env} · seed {seed} · {v:.1f} m/s" for v in res.executed[1:, 4])
            if res.crashed or res.terminated or res.truncated:
                break
        return save_video(path, frames, fps=float(driver.simulation_frequency), captions=captions)
    finally:
        runner.close()


def _run_one(job: dict[str, Any]) -> dict[str, Any]:
    """Worker: one env × policy evaluation (loads the saved library; returns the summary with samples).

    With ``job["video"]`` it also records episode 0 again, with captions, as that GIF (seeded: the same
    episode).
    """
    warnings.filterwarnings("ignore")
    from mplib import MotionPrimitiveLibrary
    from sim import evaluate

    lib = MotionPrimitiveLibrary.load(job["library"]) if job["policy"] == "primitives" else None
    t0 = time.perf_counter()
    r = evaluate(job["env"], job["policy"], lib, episodes=job["episodes"], seed=job["seed"], video=None,
                 progress=False, max_episode_s=job["max_episode_s"], keep_samples=True)
    if job["video"]:
        record_video(job["env"], lib, job["seed"], job["max_episode_s"], Path(job["video"]))
    mark_capped(r, job["max_episode_s"])
    r["n_capped"] = sum(capped(e) for e in r["per_episode"])
    r["wall_s"] = time.perf_counter() - t0
    return r


def evaluate_all(args: argparse.Namespace, out: Path, video: Path) -> list[dict[str, Any]]:
    """Run every env × policy (``args.jobs`` in parallel), most expensive first."""
    plan = episode_plan(args)
    jobs = []
    for env in args.envs:
        for policy in POLICIES:
            record = video if (policy == "primitives" and env == (
                "highway-fast-v0" if "highway-fast-v0" in args.envs else args.envs[0])) else None
            jobs.append({"env": env, "policy": policy, "seed": args.seed, "library": str(out / "library.json"),
                         "video": str(record) if record else None, **plan[env]})
    cost = {"highway-v0": 4, "highway-fast-v0": 2}
    jobs.sort(key=lambda j: -(cost.get(j["env"], 1) * (2 if j["policy"] == "idm" else 1)))
    results: list[dict[str, Any]] = []
    try:
        from tqdm import tqdm

        bar = tqdm(total=len(jobs), desc="evaluations", file=sys.stderr, disable=not sys.stderr.isatty())
    except ImportError:  # pragma: no cover - tqdm is a dependency
        bar = None
    if args.jobs == 1:
        for job in jobs:
            results.append(_run_one(job))
            log(f"{job['env']} {job['policy']}: done in {results[-1]['wall_s']:.0f} s")
            if bar is not None:
                bar.update(1)
    else:
        with ProcessPoolExecutor(max_workers=args.jobs) as pool:
            for job, r in zip(jobs, pool.map(_run_one, jobs), strict=True):
                results.append(r)
                log(f"{job['env']} {job['policy']}: done in {r['wall_s']:.0f} s")
                if bar is not None:
                    bar.update(1)
    if bar is not None:
        bar.close()
    order = {(e, p): i for i, (e, p) in enumerate((e, p) for e in args.envs for p in POLICIES)}
    results.sort(key=lambda r: order[(r["env"], r["policy"])])
    return results


def markdown_table(results: list[dict[str, Any]], library_name: str) -> str:
    """The metrics table (one row per env × policy)."""
    head = "| env | policy | episodes | " + " | ".join(c[1] for c in COLUMNS) + " |"
    rule = "|" + "---|" * (3 + len(COLUMNS))
    rows = [f"Library: {library_name}. Seeds: episode k of each row uses seed `seed + k`. Success: the episode "
            "ended by the env's own time limit or arrival without a crash, over the episodes that were not cut "
            "short by the script's cap (as in --quick and for highway-v0); n/a when every episode was capped, "
            "and the number of capped episodes is given where some were.", "", head, rule]
    for r in results:
        cells = []
        for key, _, fmt in COLUMNS:
            v = r.get(key)
            if key == "success_rate":
                cells.append(success_cell(r))
                continue
            cells.append("—" if v is None else fmt.format(v))
        rows.append(f"| {r['env']} | {r['policy']} | {r['episodes']} | " + " | ".join(cells) + " |")
    return "\n".join(rows) + "\n"


def success_cell(r: dict[str, Any]) -> str:
    """Success over the uncapped episodes of a row: ``"67%"``, ``"50% (1 capped)"`` or ``"n/a (2 capped)"``."""
    eps = r["per_episode"]
    free = [e for e in eps if not capped(e)]
    n_cap = len(eps) - len(free)
    if not free:
        return f"n/a ({n_cap} capped)"
    rate = sum(e["success"] for e in free) / len(free)
    return f"{rate:.0%}" + (f" ({n_cap} capped)" if n_cap else "")


def plot_outcomes(results: list[dict[str, Any]], path: Path) -> None:
    """Bars of collision rate, success rate (uncapped episodes; n/a when all capped) and mean speed, per env and
    policy, with the number of episodes of each bar under it."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    envs = list(dict.fromkeys(r["env"] for r in results))
    by = {(r["env"], r["policy"]): r for r in results}
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.6))
    width = 0.8 / len(POLICIES)
    x = np.arange(len(envs))
    for ax, (key, title, scale) in zip(axes, (("collision_rate", "collision rate [%]", 100.0),
                                              ("success_rate", "success rate [%]", 100.0),
                                              ("mean_speed_mps", "mean speed [m/s]", 1.0)), strict=True):
        for j, pol in enumerate(POLICIES):
            vals = []
            for e in envs:
                r = by.get((e, pol))
                if r is None:
                    vals.append(np.nan)
                elif key == "success_rate":
                    free = [ep for ep in r["per_episode"] if not capped(ep)]
                    vals.append(scale * sum(ep["success"] for ep in free) / len(free) if free else np.nan)
                else:
                    vals.append(scale * float(r[key]))
            bars = ax.bar(x + (j - 1) * width, vals, width, label=pol, color=COLOURS[pol])
            ax.bar_label(bars, labels=["" if not np.isfinite(v) else (f"{v:.0f}" if scale > 1 else f"{v:.1f}")
                                       for v in vals], fontsize=7, padding=1)
            for xi, e, v in zip(x, envs, vals, strict=True):
                if (e, pol) in by and not np.isfinite(v):  # every episode capped: no success rate to show
                    ax.text(xi + (j - 1) * width, 1.0, "n/a", rotation=90, fontsize=7, ha="center", va="bottom")
        ticks = []
        for e in envs:  # episodes per bar under each scenario (the same for every policy of a scenario)
            counts = sorted({by[(e, pol)]["episodes"] for pol in POLICIES if (e, pol) in by})
            ticks.append(f"{e.replace('-v0', '')}\nn={'/'.join(map(str, counts))}")
        ax.set_xticks(x, ticks, fontsize=9)
        ax.set_title(title)
        ax.grid(axis="y", alpha=0.3)
        if scale > 1:
            ax.set_ylim(0, 115)
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="upper right", ncol=len(POLICIES), fontsize=8)
    fig.suptitle("Closed-loop outcomes per scenario and policy (n = episodes per bar)\n"
                 "success over the episodes not cut short by the script's cap; n/a where all were", fontsize=10,
                 x=0.4)
    fig.tight_layout(rect=(0, 0, 1, 0.93))
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_comfort(results: list[dict[str, Any]], path: Path) -> None:
    """Histograms of lateral acceleration, jerk and speed change, all scenarios pooled, vs NGSIM."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from sim import human_samples

    human = human_samples()
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.4))
    specs = (("lat_acc", "lateral acceleration v·ω [m/s²]", 3.0), ("jerk", "jerk [m/s³]", 4.0),
             ("acc", "speed change dv/dt [m/s²]", 4.0))
    for ax, (key, label, lim) in zip(axes, specs, strict=True):
        bins = np.linspace(-lim, lim, 61)
        ax.hist(np.clip(human[key], -lim, lim), bins=bins, density=True, color=COLOURS["NGSIM"], alpha=0.35,
                label=f"NGSIM drivers (n={human[key].size})")
        for pol in ("primitives", "idm"):
            vals = np.concatenate([np.asarray(r["samples"][key]) for r in results if r["policy"] == pol
                                   and r.get("samples")] or [np.zeros(0)])
            if vals.size:
                ax.hist(np.clip(vals, -lim, lim), bins=bins, density=True, histtype="step", linewidth=1.8,
                        color=COLOURS[pol], label=f"{pol} (n={vals.size})")
        ax.set_xlabel(label)
        ax.set_yscale("log")
        ax.set_ylabel("density (log)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle("Comfort distributions, all scenarios pooled, 0.1 s samples (values beyond the axis are "
                 "clipped into the end bins)", fontsize=11)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def versions() -> dict[str, str]:
    import gymnasium
    import highway_env

    import mplib

    return {"python": platform.python_version(), "numpy": np.__version__, "mplib": mplib.__version__,
            "highway_env": getattr(highway_env, "__version__", "?"), "gymnasium": gymnasium.__version__,
            "platform": platform.platform(), "cpu_count": str(os.cpu_count())}


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    video = Path(args.video) if args.video else out / "highway.gif"
    t0 = time.perf_counter()
    log("learning the library from the bundled logs ...")
    library, lib_info = learn_library(out, args.seed)
    log(f"learned {lib_info['primitives']} primitives from {lib_info['tracks']} tracks in "
        f"{lib_info['learn_s']:.1f} s -> {out / 'library.json'}")
    results = evaluate_all(args, out, video)
    samples = {(r["env"], r["policy"]): r.pop("samples", None) for r in results}
    (out / "results.json").write_text(json.dumps(results, indent=1) + "\n")
    name = f"learned from the bundled logs (probs, {lib_info['primitives']} primitives, seed {args.seed})"
    (out / "results.md").write_text("# learn_then_plan\n\n" + markdown_table(results, name))
    for r in results:
        r["samples"] = samples[(r["env"], r["policy"])]
    plot_outcomes(results, out / "outcomes.png")
    plot_comfort(results, out / "comfort.png")
    config = {"args": vars(args), "episodes": episode_plan(args), "seeds": {
        e: [args.seed + k for k in range(int(p["episodes"]))] for e, p in episode_plan(args).items()},
        "library": {k: v for k, v in lib_info.items()}, "video": str(video), "versions": versions(),
        "wall_s": time.perf_counter() - t0}
    (out / "config.json").write_text(json.dumps(config, indent=1) + "\n")
    log(f"wrote {out}/results.md, results.json, outcomes.png, comfort.png, config.json and {video} "
        f"in {time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
