"""Benchmark: an evaluation sweep on Dask, with 1 and 2 local workers, and with a worker killed mid-run.

The sweep is ``--episodes`` seeds of one cheap but real policy (``--policy``, default ``idm``: highway-env's
IDM/MOBIL drives the ego through the full closed loop, snapshot, plan, follow, metrics) in highway-fast-v0.

1. A :func:`sim.local_cluster` of 1 worker runs the sweep into a fresh folder; then one of 2 workers does. Each
   cluster is started and its workers have imported the simulator before the clock starts (a real cluster
   starts once for many sweeps); the time is that of :func:`sim.run_sweep`: submitting, running, streaming the
   table, summarising (plots off).
2. ``identical``: the two tables have the same rows, value for value, once the wall-clock columns
   (:data:`sim.TIMING_KEYS`) are left out.
3. A third run on 2 workers kills one worker process (SIGKILL) after ``--kill-after`` episodes have finished.
   Its nanny starts a new one and the scheduler reruns the episodes it held. ``killed_worker_rows`` counts the
   rows without an error at the end (it must equal ``episodes``), and ``killed_identical`` compares them with
   run 1.

The two cores of this machine are shared; the 1-minute load average before each run is reported with it, and
``cores_obtained``: the CPU seconds the workers used per second of wall time (2 workers on 2 free cores get
about 2; on cores shared with other work, less, and the speedup with them).

Usage: python benchmarks/bench_sweep.py [--json] [--episodes 100] [--policy idm] [--kill-after 10]
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from sim import TIMING_KEYS, local_cluster, parse_spec, read_table, run_sweep

TARGET_SPEEDUP = 1.7  # [-] 2 workers against 1 on this 2-core machine


def log(msg: str) -> None:
    print(f"[bench_sweep] {msg}", file=sys.stderr, flush=True)


def _warm() -> None:
    import sim

    _ = sim.EpisodeRunner  # imports gymnasium, highway-env, scipy, planner


def _cpu_seconds() -> float:
    import resource

    u = resource.getrusage(resource.RUSAGE_SELF)
    return u.ru_utime + u.ru_stime


def _comparable(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    return [{k: v for k, v in r.items() if k not in TIMING_KEYS} for r in rows]


def timed_sweep(spec: Any, out: Path, n_workers: int, kill_after: int | None = None) -> dict[str, Any]:
    from distributed import Client

    with local_cluster(n_workers, dashboard_address=":0") as cluster, Client(cluster) as client:
        client.wait_for_workers(n_workers)
        client.run(_warm)
        killed: dict[str, Any] = {}
        seen = [0]

        def on_row(row: dict[str, Any]) -> None:
            seen[0] += 1
            if kill_after is not None and not killed and seen[0] >= kill_after:
                addr, pid = sorted(client.run(os.getpid).items())[0]
                os.kill(pid, signal.SIGKILL)
                killed.update(worker=addr, pid=pid, after_rows=seen[0])
                log(f"killed worker {addr} (pid {pid}) after {seen[0]} episodes")

        load = os.getloadavg()[0]
        cpu0 = sum(client.run(_cpu_seconds).values())
        t0 = time.perf_counter()
        result = run_sweep(spec, out, client=client, progress=False, plots=False, on_row=on_row)
        wall = time.perf_counter() - t0
        cpu = sum(client.run(_cpu_seconds).values()) - cpu0  # a killed worker's CPU time is lost with it
        workers_after = len(client.scheduler_info()["workers"])
    rows = read_table(result.episodes_table)
    return {"seconds": round(wall, 2), "workers": n_workers, "loadavg_1min_before": round(load, 2),
            "worker_cpu_seconds": round(cpu, 2), "cores_obtained": round(cpu / wall, 2),
            "rows": rows, "failed": result.episodes_failed, "killed": killed or None,
            "workers_after": workers_after}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--episodes", type=int, default=100, help="seeds of the sweep [default: 100]")
    parser.add_argument("--policy", default="idm", choices=("idm", "idle", "primitives"),
                        help="policy of every episode [default: idm]")
    parser.add_argument("--env", default="highway-fast-v0", help="scenario [default: highway-fast-v0]")
    parser.add_argument("--kill-after", type=int, default=10, metavar="K",
                        help="kill a worker after K finished episodes in run 3 [default: 10]")
    args = parser.parse_args(argv)
    spec = parse_spec({"envs": [args.env], "policies": [args.policy],
                       "seeds": {"start": 0, "count": args.episodes}}, "<bench_sweep>")
    with tempfile.TemporaryDirectory(prefix="bench_sweep_") as tmp:
        log(f"{args.episodes} episodes of {args.policy} in {args.env}: 1 worker")
        one = timed_sweep(spec, Path(tmp) / "w1", 1)
        log(f"1 worker: {one['seconds']} s; 2 workers")
        two = timed_sweep(spec, Path(tmp) / "w2", 2)
        log(f"2 workers: {two['seconds']} s; 2 workers, one killed after {args.kill_after} episodes")
        kill = timed_sweep(spec, Path(tmp) / "kill", 2, kill_after=args.kill_after)
        log(f"killed run: {kill['seconds']} s, {len(kill['rows'])} rows")
    ref = _comparable(one["rows"])
    ok_rows = [r for r in kill["rows"] if r.get("error") is None]
    payload: dict[str, Any] = {
        "episodes": args.episodes,
        "env": args.env,
        "policy": args.policy,
        "seconds_1_worker": one["seconds"],
        "seconds_2_workers": two["seconds"],
        "speedup": round(one["seconds"] / two["seconds"], 3),
        "target_speedup": TARGET_SPEEDUP,
        "identical": ref == _comparable(two["rows"]) and len(ref) == args.episodes,
        "killed_worker_rows": len(ok_rows),
        "killed_identical": _comparable(kill["rows"]) == ref,
        "killed": kill["killed"],
        "killed_run_seconds": kill["seconds"],
        "workers_after_kill": kill["workers_after"],
        "failed_episodes": {"1_worker": one["failed"], "2_workers": two["failed"], "killed": kill["failed"]},
        "loadavg_1min_before": {"1_worker": one["loadavg_1min_before"], "2_workers": two["loadavg_1min_before"],
                                "killed": kill["loadavg_1min_before"]},
        "cpu_count": os.cpu_count(),
        # CPU time the workers got per second of wall time: below the worker count when the cores are shared
        "cores_obtained": {"1_worker": one["cores_obtained"], "2_workers": two["cores_obtained"]},
        "worker_cpu_seconds": {"1_worker": one["worker_cpu_seconds"], "2_workers": two["worker_cpu_seconds"]},
        "episode_seconds_1_worker": round(one["seconds"] / args.episodes, 3),
    }
    if args.json:
        sys.stdout.write(json.dumps(payload) + "\n")
        return 0
    for k, v in payload.items():
        print(f"{k:28s} {v}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
