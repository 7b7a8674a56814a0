"""Closed-loop safety benchmark: primitives against IDM/MOBIL on every scenario and on dense highway traffic.

Cells: every scenario of ``sim.SCENARIOS`` with its defaults, and highway-fast-v0 at ``vehicles_density`` 1.0 (its
default, the ``highway-fast-v0`` cell), 1.5, 2.0 and 2.5; racetrack-v0 is cut to 30 s (``duration``: its own is
300 s). Each (cell, policy) runs seeded episodes (episode k uses seed k) through ``sim.EpisodeRunner``.

Incremental and resumable: each (cell, policy) keeps one JSON file ``OUT/<cell>__<policy>.json`` with its
finished episodes, rewritten after every episode; a rerun skips the seeds already there. ``--cells`` and
``--seeds`` run a subset; ``--report`` only summarises what is on disk.

Per cell and policy: collision rate, split into ego-caused and other (rule: ``sim._evaluate._crash_report``: a
collision is *other* when the partner drives within 60° of the ego's heading with its centre behind the ego's,
i.e. it ran into the ego from behind, or had already crashed with another road user at the previous decision;
every other collision counts against the ego), success and arrived rates,
mean speed (time average), plan time p50/p99 (wall and CPU, pooled over decisions), |acceleration| p95/max
between frames, and every collision with its details.

Usage::

    python benchmarks/bench_closed_loop.py --seeds 0-49 --json            # everything, 50 seeds per cell
    python benchmarks/bench_closed_loop.py --cells highway-fast-v0@2.0 --seeds 0-9 --policies primitives
    python benchmarks/bench_closed_loop.py --report --json                 # summarise results on disk
"""

from __future__ import annotations

import argparse
import fnmatch
import json
import os
import platform
import sys
import tempfile
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np

DENSITIES = (1.5, 2.0, 2.5)  # highway-fast-v0's default density 1.0 is the plain highway-fast-v0 cell
CELL_CONFIG: dict[str, dict[str, Any]] = {"racetrack-v0": {"duration": 30}}


def cells() -> dict[str, tuple[str, dict[str, Any]]]:
    """Cell name -> (env id, highway-env config overrides)."""
    from sim import SCENARIOS

    out: dict[str, tuple[str, dict[str, Any]]] = {}
    for env_id in SCENARIOS:
        out[env_id] = (env_id, dict(CELL_CONFIG.get(env_id, {})))
    for d in DENSITIES:
        out[f"highway-fast-v0@{d}"] = ("highway-fast-v0", {"vehicles_density": d})
    return out


def parse_seeds(text: str) -> list[int]:
    """``"0-49"``, ``"50"`` (= 0-49) or ``"3,7,9"``."""
    if "-" in text:
        a, b = text.split("-", 1)
        return list(range(int(a), int(b) + 1))
    if "," in text:
        return [int(t) for t in text.split(",")]
    return list(range(int(text)))


def run_info(t0: float) -> dict[str, Any]:
    """The tail of a diagnostic benchmark's report: ``wall_s`` since ``t0`` (``time.perf_counter``) and the machine."""
    return {"wall_s": round(time.perf_counter() - t0, 1),
            "machine": {"python": platform.python_version(), "processor": platform.machine()}}


def print_report(out: dict[str, Any], as_json: bool, detail: dict[str, Any]) -> None:
    """Print ``out``: one JSON object with ``detail`` (per-episode rows) added, or one ``key: value`` line per entry."""
    if as_json:
        print(json.dumps({**out, **detail}))
    else:
        for key, val in out.items():
            print(f"{key}: {val}")


def _path(out: Path, cell: str, policy: str, tag: str = "") -> Path:
    return out / (f"{cell}__{policy}__{tag}.json" if tag else f"{cell}__{policy}.json")


def _load(path: Path) -> dict[str, Any]:
    if path.exists():
        with open(path) as fh:
            return json.load(fh)
    return {"episodes": {}}


def _save(path: Path, data: dict[str, Any]) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as fh:
            json.dump(data, fh)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def _pct(values: list[float], q: float) -> float | None:
    return float(np.percentile(values, q)) if values else None


def summarise(cell: str, policy: str, data: dict[str, Any]) -> dict[str, Any]:
    """Pool the episodes of one (cell, policy) file."""
    eps = [data["episodes"][k] for k in sorted(data["episodes"], key=int)]
    n = len(eps)
    if n == 0:
        return {"cell": cell, "policy": policy, "episodes": 0}
    m = [e["metrics"] for e in eps]
    total_t = sum(x["duration_s"] for x in m)
    arrived = [x["arrived"] for x in m if x["arrived"] is not None]
    acc = [a for e in eps for a in e["acc"]]
    return {
        "cell": cell, "env": data.get("env"), "env_config": data.get("env_config"), "policy": policy,
        "episodes": n, "seeds": f"{min(int(k) for k in data['episodes'])}..{max(int(k) for k in data['episodes'])}",
        "collision_rate": sum(x["crashed"] for x in m) / n,
        "collision_ego_caused_rate": sum(bool(x["collision_ego_caused"]) for x in m) / n,
        "collision_other_rate": sum(bool(x["collision_other"]) for x in m) / n,
        "offroad_rate": sum(x["offroad"] for x in m) / n,
        "success_rate": sum(x["success"] for x in m) / n,
        "arrived_rate": sum(arrived) / len(arrived) if arrived else None,
        "mean_speed_mps": sum(e["speed_integral"] for e in eps) / total_t if total_t > 0 else 0.0,
        "plan_ms_p50": _pct([v for e in eps for v in e["plan_ms"]], 50),
        "plan_ms_p99": _pct([v for e in eps for v in e["plan_ms"]], 99),
        "plan_cpu_ms_p50": _pct([v for e in eps for v in e["plan_cpu_ms"]], 50),
        "plan_cpu_ms_p99": _pct([v for e in eps for v in e["plan_cpu_ms"]], 99),
        "acc_p95": _pct(acc, 95), "acc_max": max(acc) if acc else None,
        "emergency_plans": sum(x["emergency_plans"] for x in m),
        "collisions": [{"seed": x["seed"], **(x["crash"] or {})} for x in m if x["crashed"]],
    }


def run_cell(cell: str, env_id: str, env_config: dict[str, Any], policy: str, seeds: list[int], out: Path,
             library: Any, log: Any, planner_overrides: dict[str, Any] | None = None, tag: str = "") -> None:
    """Run the missing seeds of one (cell, policy), saving after every episode."""
    from planner import PlannerConfig
    from sim import EpisodeRunner

    path = _path(out, cell, policy, tag)
    data = _load(path)
    data.update({"cell": cell, "env": env_id, "env_config": env_config, "policy": policy,
                 "planner_config_overrides": planner_overrides})
    config = PlannerConfig.for_env(env_id).with_overrides(planner_overrides) if planner_overrides else None
    todo = [s for s in seeds if str(s) not in data["episodes"]]
    if not todo:
        return
    runner = EpisodeRunner(env_id, policy, library if policy == "primitives" else None,
                           env_config=env_config or None, config=config)
    try:
        for seed in todo:
            t0 = time.perf_counter()
            res = runner.run(seed)
            data["episodes"][str(seed)] = {"metrics": res.metrics, "plan_ms": res.plan_ms,
                                           "plan_cpu_ms": res.plan_cpu_ms, "acc": np.asarray(res.acc).tolist(),
                                           "speed_integral": res.speed_integral}
            _save(path, data)
            mm = res.metrics
            print(f"{cell} {policy} seed={seed} crashed={mm['crashed']} success={mm['success']} "
                  f"arrived={mm['arrived']} v={mm['mean_speed_mps']:.1f} ({time.perf_counter() - t0:.1f} s)",
                  file=log, flush=True)
    finally:
        runner.close()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--cells", default="*", help="comma-separated cell names or globs (default: all)")
    parser.add_argument("--seeds", default="0-49", help="'0-49', '50' (= 0-49) or '3,7,9' (default: 0-49)")
    parser.add_argument("--policies", default="primitives,idm", help="comma-separated (default: primitives,idm)")
    parser.add_argument("--out", default="results/bench_closed_loop", help="folder of the per-cell JSON files")
    parser.add_argument("--report", action="store_true", help="only summarise the results on disk")
    parser.add_argument("--planner-config", default=None, metavar="JSON",
                        help="PlannerConfig overrides (JSON object); results go to files tagged with --tag")
    parser.add_argument("--tag", default="", help="suffix of the result files of a --planner-config variant")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args()
    warnings.filterwarnings("ignore")
    all_cells = cells()
    patterns = [p.strip() for p in args.cells.split(",") if p.strip()]
    chosen: list[str] = []  # in the order the patterns name them
    for p in patterns:
        chosen += [c for c in all_cells if fnmatch.fnmatchcase(c, p) and c not in chosen]
    unknown = [p for p in patterns if not any(fnmatch.fnmatchcase(c, p) for c in all_cells)]
    if unknown:
        print(f"bench_closed_loop: unknown cell(s) {', '.join(unknown)}; expected some of {', '.join(all_cells)}",
              file=sys.stderr)
        return 2
    policies = [p.strip() for p in args.policies.split(",") if p.strip()]
    overrides = json.loads(args.planner_config) if args.planner_config else None
    if overrides is not None and not args.tag:
        print("bench_closed_loop: --planner-config needs a --tag for its result files", file=sys.stderr)
        return 2
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    if not args.report:
        from mplib import bundled_library

        library = bundled_library() if "primitives" in policies else None
        seeds = parse_seeds(args.seeds)
        for cell in chosen:
            env_id, env_config = all_cells[cell]
            for policy in policies:
                run_cell(cell, env_id, env_config, policy, seeds, out, library, sys.stderr, overrides, args.tag)
    rows = [summarise(c, p, _load(_path(out, c, p, args.tag))) for c in chosen for p in policies]
    result = {"benchmark": "closed_loop", "cells": rows, "wall_s": time.perf_counter() - t0,
              "machine": {"python": platform.python_version(), "cpu_count": os.cpu_count(),
                          "processor": platform.processor() or platform.machine(), "numpy": np.__version__}}
    if args.json:
        print(json.dumps(result))
    else:
        for r in rows:
            if r["episodes"] == 0:
                print(f"{r['cell']:24s} {r['policy']:10s} (no episodes)")
                continue
            arrived = "n/a" if r["arrived_rate"] is None else f"{r['arrived_rate']:.0%}"
            print(f"{r['cell']:24s} {r['policy']:10s} n={r['episodes']:3d} coll={r['collision_rate']:.0%} "
                  f"(ego {r['collision_ego_caused_rate']:.0%}, other {r['collision_other_rate']:.0%}) "
                  f"succ={r['success_rate']:.0%} arr={arrived} v={r['mean_speed_mps']:.1f} "
                  f"plan={r['plan_ms_p50']:.1f}/{r['plan_ms_p99']:.1f} ms acc95={r['acc_p95']:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
