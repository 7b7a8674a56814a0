"""Benchmark: wall time and peak memory of ``mplib learn`` on 1×, 4× and 16× the bundled data.

The bundled tracks (both files, the tracks ``mplib learn`` keeps) are replicated ``factor`` times: copy 0 is the
data itself, copy k >= 1 gets the scenario suffix ``~rep{k}`` and small seeded white noise on heading
(``--heading-noise`` rad), speed (m/s, clipped at 0) and positions (m). Each factor's data is written to a
temporary ``.csv.gz`` with :func:`mplib._logs.write_log` *before* the clock starts, then ``mplib learn`` runs as
its own subprocess, so that its peak resident set size is its own: ``os.wait4`` returns the rusage of exactly
that child (``ru_maxrss``, KiB on Linux).

Reported per run: ``seconds`` (wall time of the whole command: interpreter start, imports, loading and parsing
the log, learning, writing the library), ``learn_seconds`` (the fit alone, as ``mplib learn --json`` reports it)
and ``peak_rss_mib``. The scaling exponent is the least-squares slope of log(seconds) against log(n_states);
time is extrapolated to the paper's 81 h of driving by that power law from the largest run, memory by a
least-squares line ``a + b·n_states`` (a: interpreter, libraries and fixed tables), with the bundled data's
states per hour converting hours to states.

``--distributed-factor K`` (default 16) also learns K× the data written as K files (one per copy) with
``mplib learn FILE... --workers N`` (``--distributed-workers``, default 2): a local Dask cluster, the files read
on the workers in partitions, EM statistics reduced in the client. It reports that command's wall time (cluster
start included) and its learning time, and whether the library equals the single-process one of the same
factor (:func:`mplib.libraries_close`).

``--profile FACTOR`` additionally learns FACTOR× in-process under :mod:`tracemalloc` and reports the peak traced
memory of the whole fit and the growth of the process's peak RSS (public API only, no hooks into the stages).

Usage: python benchmarks/bench_learn.py [--json] [--factors 1 4 16] [--seed S] [--primitives M]
       [--profile FACTOR] [--distributed-factor 16] [--distributed-workers 2]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mplib import Track, load_logs, make_track, write_log

PAPER_HOURS = 81.0  # [h] driving data of Wang et al. (ITSC 2018)
TARGET_SECONDS_1X = 10.0  # [s] bundled data, this 2-core machine
TARGET_RSS_GIB_81H = 24.0  # [GiB]


def log(msg: str) -> None:
    print(f"[bench_learn] {msg}", file=sys.stderr, flush=True)


# ------------------------------------------------------------------------------------------------ data
def replicate(tracks: Sequence[Track], factor: int, seed: int | None, *, heading_noise: float = 5e-4,
              speed_noise: float = 0.01, position_noise: float = 0.01) -> list[Track]:
    """``factor`` copies of ``tracks``; copy 0 unchanged, the others renamed and perturbed.

    Parameters
    ----------
    tracks : sequence of Track
    factor : int
        Number of copies, >= 1.
    seed : int or None
        Seed of the perturbations (same seed, same data).
    heading_noise, speed_noise, position_noise : float
        Standard deviations of the white noise added to each sample of copies k >= 1 ([rad], [m/s], [m]).
    """
    if factor < 1:
        raise ValueError(f"factor must be >= 1, got {factor}")
    rng = np.random.default_rng(seed)
    out = list(tracks)
    for k in range(1, factor):
        for t in tracks:
            n = t.n
            out.append(make_track(
                t.location, f"{t.scenario}~rep{k}", t.track_id, t.t,
                t.x + rng.normal(0.0, position_noise, n), t.y + rng.normal(0.0, position_noise, n),
                t.heading + rng.normal(0.0, heading_noise, n),
                np.maximum(t.speed + rng.normal(0.0, speed_noise, n), 0.0), source="<replicated>"))
    return out


# ------------------------------------------------------------------------------------------------ measuring
def run_learn(log_path: Path, out_dir: Path, *, seed: int, primitives: int,
              blas_threads: int | None = None) -> dict[str, Any]:
    """Run ``mplib learn`` on one log as a child process; wall time, peak RSS and its JSON report."""
    env = dict(os.environ)
    if blas_threads is not None:
        for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
            env[var] = str(blas_threads)
    load_before = os.getloadavg()[0]
    lib_path = out_dir / f"lib_{log_path.name.split('.')[0]}.json"
    stdout_path = out_dir / "learn_stdout.json"
    stderr_path = out_dir / "learn_stderr.txt"
    cmd = [sys.executable, "-m", "mplib.cli", "learn", str(log_path), "-o", str(lib_path), "--json", "--quiet",
           "--seed", str(seed), "--primitives", str(primitives)]
    with open(stdout_path, "wb") as fout, open(stderr_path, "wb") as ferr:
        t0 = time.perf_counter()
        proc = subprocess.Popen(cmd, stdout=fout, stderr=ferr, env=env)
        _, status, usage = os.wait4(proc.pid, 0)  # rusage of this child alone
        wall = time.perf_counter() - t0
    proc.returncode = os.waitstatus_to_exitcode(status)
    if proc.returncode != 0:
        raise RuntimeError(f"mplib learn failed ({proc.returncode}): {stderr_path.read_text()[-2000:]}")
    report = json.loads(stdout_path.read_text())
    return {"seconds": round(wall, 3), "learn_seconds": report["seconds"],
            "peak_rss_mib": round(usage.ru_maxrss / 1024.0, 1),  # ru_maxrss is in KiB on Linux
            "cpu_seconds": round(usage.ru_utime + usage.ru_stime, 3), "n_tracks": report["n_tracks"],
            "n_states": report["n_states"], "n1": report["n1"], "n2": report["n2"],
            "n_iter": report["n_iter"], "loadavg_1min_before": round(load_before, 2), "library": str(lib_path)}


def fit_scaling(n_states: Sequence[float], seconds: Sequence[float], rss_mib: Sequence[float],
                target_states: float) -> dict[str, Any]:
    """Power law for time, straight line for memory, both evaluated at ``target_states``."""
    n = np.asarray(n_states, dtype=float)
    s = np.asarray(seconds, dtype=float)
    r = np.asarray(rss_mib, dtype=float)
    out: dict[str, Any] = {"target_states": int(round(target_states))}
    if len(n) >= 2 and np.ptp(np.log(n)) > 0:
        slope, icpt = np.polyfit(np.log(n), np.log(s), 1)
        big = int(np.argmax(n))
        out["time_exponent"] = round(float(slope), 3)
        out["time_seconds"] = round(float(s[big] * (target_states / n[big]) ** slope), 1)
        b, a = np.polyfit(n, r, 1)
        out["rss_intercept_mib"] = round(float(a), 1)
        out["rss_mib_per_million_states"] = round(float(b * 1e6), 1)
        out["rss_mib"] = round(float(a + b * target_states), 1)
        rslope, _ = np.polyfit(np.log(n), np.log(r), 1)
        out["rss_exponent_raw"] = round(float(rslope), 3)
        order = np.argsort(n)
        out["rss_marginal_mib_per_million_states"] = [
            round(float((r[j] - r[i]) / (n[j] - n[i]) * 1e6), 1) for i, j in zip(order[:-1], order[1:], strict=True)]
    return out


def machine_info() -> dict[str, Any]:
    info: dict[str, Any] = {"platform": platform.platform(), "machine": platform.machine(),
                            "python": platform.python_version(), "numpy": np.__version__,
                            "cpu_count": os.cpu_count()}
    try:
        info["cpus_usable"] = len(os.sched_getaffinity(0))
    except AttributeError:
        pass
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                info["processor"] = line.split(":", 1)[1].strip()
                break
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemTotal"):
                info["mem_total_gib"] = round(int(line.split()[1]) / 1024**2, 1)
                break
    except OSError:
        pass
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        if var in os.environ:
            info[var] = os.environ[var]
    return info


# ------------------------------------------------------------------------------------------------ profile
def profile_memory(tracks: Sequence[Track], primitives: int, seed: int) -> dict[str, Any]:
    """Peak memory of one in-process ``learn`` (public API only): traced Python/numpy peak and RSS growth.

    ``tracemalloc`` traces every allocation made through Python's allocators, numpy arrays included; its peak
    is the largest live total during the fit. The resident high-water mark (``VmHWM``) is reset just before the
    fit where Linux allows it (``/proc/self/clear_refs``), so ``rss_peak_mib - rss_before_mib`` is what
    learning added to what was already resident (the tracks, the interpreter and the libraries).
    """
    import tracemalloc

    from mplib import learn

    def status_mib(key: str) -> float | None:
        try:
            for line in Path("/proc/self/status").read_text().splitlines():
                if line.startswith(key + ":"):
                    return int(line.split()[1]) / 1024.0  # kB -> MiB
        except OSError:
            pass
        return None

    try:
        Path("/proc/self/clear_refs").write_text("5")  # reset the peak RSS to the current RSS
        reset = True
    except OSError:
        reset = False
    rss_before = status_mib("VmRSS")
    tracemalloc.start()
    try:
        t0 = time.perf_counter()
        lib, seg = learn(tracks, method="probs", n_primitives=primitives, seed=seed)
        seconds = time.perf_counter() - t0
        current, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    rss_peak = status_mib("VmHWM") if reset else None
    out: dict[str, Any] = {"n_states": int(sum(t.n for t in tracks)), "n_tracks": len(tracks),
                           "seconds_traced": round(seconds, 1), "traced_peak_mib": round(peak / 2**20, 1),
                           "traced_after_fit_mib": round(current / 2**20, 1), "n_iter": lib.provenance.get("n_iter"),
                           "rss_before_mib": None if rss_before is None else round(rss_before, 1),
                           "rss_peak_mib": None if rss_peak is None else round(rss_peak, 1)}
    if rss_before is not None and rss_peak is not None:
        out["rss_growth_mib"] = round(rss_peak - rss_before, 1)
    return out


# ------------------------------------------------------------------------------------------------ distributed
def run_learn_distributed(paths: Sequence[Path], out_dir: Path, *, seed: int, primitives: int,
                          workers: int) -> dict[str, Any]:
    """``mplib learn FILE... --workers N`` as a child process: a local Dask cluster of N worker processes.

    ``seconds`` is the whole command (cluster start included); ``learn_seconds`` the loading and learning on the
    cluster, as ``mplib learn --json`` reports it. The workers are the child's own children, so no single peak
    RSS describes the run; ``client_peak_rss_mib`` is the client process alone.
    """
    lib_path = out_dir / f"lib_distributed_w{workers}.json"
    stdout_path = out_dir / "learn_distributed_stdout.json"
    stderr_path = out_dir / "learn_distributed_stderr.txt"
    cmd = [sys.executable, "-m", "mplib.cli", "learn", *map(str, paths), "-o", str(lib_path), "--json", "--quiet",
           "--seed", str(seed), "--primitives", str(primitives), "--workers", str(workers)]
    load_before = os.getloadavg()[0]
    with open(stdout_path, "wb") as fout, open(stderr_path, "wb") as ferr:
        t0 = time.perf_counter()
        proc = subprocess.Popen(cmd, stdout=fout, stderr=ferr)
        _, status, usage = os.wait4(proc.pid, 0)
        wall = time.perf_counter() - t0
    if os.waitstatus_to_exitcode(status) != 0:
        raise RuntimeError(f"mplib learn --workers failed: {stderr_path.read_text()[-2000:]}")
    report = json.loads(stdout_path.read_text())
    return {"seconds": round(wall, 3), "learn_seconds": report["seconds"], "workers": workers,
            "n_partitions": report["n_partitions"], "n_tracks": report["n_tracks"], "n_states": report["n_states"],
            "n_iter": report["n_iter"], "client_peak_rss_mib": round(usage.ru_maxrss / 1024.0, 1),
            # the child's CPU time includes its reaped children (nannies and workers): CPU obtained per wall second
            "cpu_seconds": round(usage.ru_utime + usage.ru_stime, 3),
            "cores_obtained": round((usage.ru_utime + usage.ru_stime) / wall, 2),
            "loadavg_1min_before": round(load_before, 2), "library": str(lib_path)}


def distributed_run(tracks: Sequence[Track], args: argparse.Namespace, tmp: Path, runs: list[dict[str, Any]]
                    ) -> dict[str, Any]:
    """Learn ``args.distributed_factor``× the data from one file per copy on a local Dask cluster.

    The single-process reference is the run of the same factor above (its one file holds the same tracks in the
    same order); it is run here when that factor was not in ``--factors``.
    """
    from mplib import MotionPrimitiveLibrary, libraries_close

    k = args.distributed_factor
    data = replicate(tracks, k, args.seed, heading_noise=args.heading_noise)
    folder = tmp / f"distributed_x{k}"
    folder.mkdir()
    n = len(tracks)
    paths = []
    for c in range(k):  # copy c is data[c n:(c + 1) n] (see replicate)
        p = folder / f"copy{c:03d}.csv.gz"
        write_log(p, data[c * n:(c + 1) * n])
        paths.append(p)
    single = next((r for r in runs if r["factor"] == k), None)
    if single is None:
        path = tmp / f"replicated_x{k}.csv.gz"
        write_log(path, data)
        single = {"factor": k, **run_learn(path, tmp, seed=args.seed, primitives=args.primitives)}
    del data
    log(f"{k}x on {args.distributed_workers} Dask workers ({k} files)")
    dist = run_learn_distributed(paths, tmp, seed=args.seed, primitives=args.primitives,
                                 workers=args.distributed_workers)
    same = libraries_close(MotionPrimitiveLibrary.load(dist.pop("library")),
                           MotionPrimitiveLibrary.load(single["library"]))
    log(f"{k}x distributed: {dist['seconds']:.1f} s wall ({dist['learn_seconds']:.1f} s learning); "
        f"one process: {single['seconds']:.1f} s ({single['learn_seconds']:.1f} s); same library: {same}")
    return {"factor": k, **dist, "single_seconds": single["seconds"], "single_learn_seconds": single["learn_seconds"],
            "single_cpu_seconds": single["cpu_seconds"],
            "single_cores_obtained": round(single["cpu_seconds"] / single["seconds"], 2),
            "speedup_wall": round(single["seconds"] / dist["seconds"], 3),
            "speedup_learn": round(single["learn_seconds"] / dist["learn_seconds"], 3), "same_library": same,
            "tolerance": "mplib.libraries_close defaults (rtol 1e-6, atol 1e-9)"}


# ------------------------------------------------------------------------------------------------ driver
def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--factors", type=int, nargs="+", default=[1, 4, 16], metavar="K",
                        help="data replication factors [default: 1 4 16]")
    parser.add_argument("--seed", type=int, default=0, help="seed of the perturbations and of learning")
    parser.add_argument("--primitives", type=int, default=16, help="library size [default: 16]")
    parser.add_argument("--heading-noise", type=float, default=5e-4, help="[rad] per sample of each copy")
    parser.add_argument("--repeats", type=int, default=1, help="runs per factor; the fastest is reported")
    parser.add_argument("--blas-threads", type=int, default=None, metavar="N",
                        help="set OPENBLAS/OMP/MKL_NUM_THREADS=N in the child [default: inherit]")
    parser.add_argument("--profile", type=int, default=None, metavar="FACTOR",
                        help="also profile learning of FACTOR× the data with tracemalloc (in-process)")
    parser.add_argument("--distributed-factor", type=int, default=16, metavar="K",
                        help="also learn K× the data (K files) on a local Dask cluster; 0: skip [default: 16]")
    parser.add_argument("--distributed-workers", type=int, default=2, metavar="N",
                        help="workers of that cluster [default: 2]")
    args = parser.parse_args(argv)
    if any(k < 1 for k in args.factors):
        parser.error("factors must be >= 1")
    tracks, _ = load_logs()
    hours = sum(t.duration for t in tracks) / 3600.0
    states_1x = sum(t.n for t in tracks)
    runs = []
    with tempfile.TemporaryDirectory(prefix="bench_learn_") as tmp:
        for k in sorted(set(args.factors)):
            t0 = time.perf_counter()
            data = replicate(tracks, k, args.seed, heading_noise=args.heading_noise)
            path = Path(tmp) / f"replicated_x{k}.csv.gz"
            write_log(path, data)
            log(f"{k}x: wrote {len(data)} tracks to {path.name} ({path.stat().st_size / 2**20:.1f} MiB) in "
                f"{time.perf_counter() - t0:.1f} s; running mplib learn")
            del data
            tries = [run_learn(path, Path(tmp), seed=args.seed, primitives=args.primitives,
                               blas_threads=args.blas_threads) for _ in range(max(args.repeats, 1))]
            res = {"factor": k, **min(tries, key=lambda r: r["seconds"])}
            res["peak_rss_mib"] = max(r["peak_rss_mib"] for r in tries)
            if len(tries) > 1:
                res["seconds_all"] = [r["seconds"] for r in tries]
            runs.append(res)
            log(f"{k}x: {res['n_states']} states, {res['seconds']:.1f} s wall ({res['learn_seconds']:.1f} s "
                f"learning), peak RSS {res['peak_rss_mib']:.0f} MiB")
            path.unlink()
        distributed = None
        if args.distributed_factor:
            distributed = distributed_run(tracks, args, Path(tmp), runs)
        for r in runs:
            r.pop("library", None)  # a temporary file
    target_states = states_1x / hours * PAPER_HOURS
    n = [r["n_states"] for r in runs]
    wall = fit_scaling(n, [r["seconds"] for r in runs], [r["peak_rss_mib"] for r in runs], target_states)
    fit_only = fit_scaling(n, [r["learn_seconds"] for r in runs], [r["peak_rss_mib"] for r in runs],
                           target_states)
    one = next((r for r in runs if r["factor"] == 1), None)
    payload: dict[str, Any] = {
        "runs": runs,
        "machine": machine_info(),
        "bundled": {"n_tracks": len(tracks), "n_states": states_1x, "hours": round(hours, 4),
                    "states_per_hour": round(states_1x / hours, 1)},
        "scaling": {
            "time_exponent_wall": wall.get("time_exponent"),
            "time_exponent_learn": fit_only.get("time_exponent"),
            "rss_exponent_raw": wall.get("rss_exponent_raw"),
            "rss_intercept_mib": wall.get("rss_intercept_mib"),
            "rss_mib_per_million_states": wall.get("rss_mib_per_million_states"),
            "rss_marginal_mib_per_million_states": wall.get("rss_marginal_mib_per_million_states"),
        },
        "extrapolation_81h": {
            "hours": PAPER_HOURS, "n_states": wall.get("target_states"),
            "seconds_wall": wall.get("time_seconds"), "seconds_learn": fit_only.get("time_seconds"),
            "peak_rss_gib": round(wall["rss_mib"] / 1024.0, 2) if "rss_mib" in wall else None,
            "method": ("states = bundled states per hour × 81 h (the bundled mix of short NGSIM clips and the "
                       "comma minute); time = seconds of the largest run × (states / its states)^exponent, the "
                       "exponent being the least-squares slope of log seconds on log states over the runs; "
                       "memory = least-squares line a + b·states through the runs' peak RSS"),
        },
        "targets": {
            "bundled_seconds_max": TARGET_SECONDS_1X,
            "bundled_met": None if one is None else bool(one["seconds"] < TARGET_SECONDS_1X),
            "rss_81h_gib_max": TARGET_RSS_GIB_81H,
            "rss_81h_met": None if "rss_mib" not in wall else bool(wall["rss_mib"] / 1024.0 < TARGET_RSS_GIB_81H),
        },
        "settings": {"seed": args.seed, "primitives": args.primitives, "heading_noise_rad": args.heading_noise,
                     "repeats": args.repeats, "blas_threads": args.blas_threads,
                     "speed_noise_mps": 0.01, "position_noise_m": 0.01,
                     "command": "python -m mplib.cli learn LOG.csv.gz -o LIB --json --quiet --seed S "
                                "--primitives M"},
    }
    if distributed is not None:
        payload["distributed"] = distributed
    if args.profile is not None:
        log(f"profiling {args.profile}x in-process with tracemalloc")
        payload["profile"] = profile_memory(replicate(tracks, args.profile, args.seed,
                                                      heading_noise=args.heading_noise),
                                            args.primitives, args.seed)
    if args.json:
        sys.stdout.write(json.dumps(payload) + "\n")
        return 0
    print(f"{'factor':>6} {'tracks':>7} {'states':>9} {'wall [s]':>9} {'learn [s]':>10} {'peak RSS [MiB]':>15}")
    for r in runs:
        print(f"{r['factor']:>6} {r['n_tracks']:>7} {r['n_states']:>9} {r['seconds']:>9.2f} "
              f"{r['learn_seconds']:>10.2f} {r['peak_rss_mib']:>15.0f}")
    sc, ex = payload["scaling"], payload["extrapolation_81h"]
    print(f"time exponent (log-log slope): wall {sc['time_exponent_wall']}, learning {sc['time_exponent_learn']}")
    print(f"memory: {sc['rss_intercept_mib']} MiB + {sc['rss_mib_per_million_states']} MiB per million states "
          f"(marginal per interval: {sc['rss_marginal_mib_per_million_states']})")
    print(f"81 h ≈ {ex['n_states']} states: ~{ex['seconds_wall']} s wall ({ex['seconds_learn']} s learning), "
          f"peak RSS ~{ex['peak_rss_gib']} GiB")
    print(f"targets: bundled < {TARGET_SECONDS_1X:g} s: {payload['targets']['bundled_met']}; "
          f"81 h < {TARGET_RSS_GIB_81H:g} GiB: {payload['targets']['rss_81h_met']}")
    if "distributed" in payload:
        d = payload["distributed"]
        print(f"distributed {d['factor']}x on {d['workers']} workers ({d['n_partitions']} partitions): "
              f"{d['seconds']:.1f} s wall ({d['learn_seconds']:.1f} s learning) against {d['single_seconds']:.1f} s "
              f"({d['single_learn_seconds']:.1f} s) in one process; same library: {d['same_library']}")
    if "profile" in payload:
        print(json.dumps(payload["profile"], indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
