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

``--profile FACTOR`` additionally learns FACTOR× in-process under :mod:`tracemalloc` and reports the peak
traced memory of each learning stage and the sizes of the candidate-statistics arrays that live through EM.

Usage: python benchmarks/bench_learn.py [--json] [--factors 1 4 16] [--seed S] [--primitives M]
       [--profile FACTOR]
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
    lib_path = out_dir / "lib.json"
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
            "n_iter": report["n_iter"], "loadavg_1min_before": round(load_before, 2)}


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
    """Peak traced memory per learning stage (in-process, tracemalloc) and the EM-resident arrays."""
    import tracemalloc

    from mplib import _segment, learn

    stages = ("candidate_statistics", "_initial_model", "_e_step", "_m_step", "_decode", "_library_from_model")
    peaks: dict[str, float] = {}
    originals = {name: getattr(_segment, name) for name in stages}
    holder: dict[str, Any] = {}

    stack: list[list[int]] = []  # [memory at entry, highest peak seen inside] of the stages in progress

    def wrap(name: str) -> Any:
        fn = originals[name]

        def inner(*a: Any, **kw: Any) -> Any:
            # stages nest (_decode calls _e_step): an inner stage resets the one peak counter, so it hands
            # its peak up to the enclosing stage
            before, _ = tracemalloc.get_traced_memory()
            if stack:
                stack[-1][1] = max(stack[-1][1], tracemalloc.get_traced_memory()[1])
            stack.append([before, before])
            tracemalloc.reset_peak()
            try:
                res = fn(*a, **kw)
            finally:
                entry, seen = stack.pop()
                peak = max(seen, tracemalloc.get_traced_memory()[1])
                if stack:
                    stack[-1][1] = max(stack[-1][1], peak)
            peaks[name] = max(peaks.get(name, 0.0), (peak - entry) / 2**20)
            if name == "candidate_statistics":
                holder["cand"] = res
            return res

        return inner

    tracemalloc.start()
    try:
        for name in stages:
            setattr(_segment, name, wrap(name))
        t0 = time.perf_counter()
        learn(tracks, method="probs", n_primitives=primitives, seed=seed)
        seconds = time.perf_counter() - t0
        _, total_peak = tracemalloc.get_traced_memory()
    finally:
        for name, fn in originals.items():
            setattr(_segment, name, fn)
        tracemalloc.stop()
    cand = holder["cand"]
    arrays = {}
    for field in ("track", "i", "span", "a", "b", "n", "n_int", "v_init", "goal", "duration", "eta", "rr", "bvec",
                  "group", "lengths", "gram"):
        arr = getattr(cand, field)
        arrays[field] = {"shape": list(arr.shape), "mib": round(arr.nbytes / 2**20, 2)}
    nb_max = int(cand.n_boundaries.max())
    dense_mib = len(cand.n_boundaries) * nb_max * int(cand.span.max()) * 8 / 2**20
    s, m = cand.size, primitives
    return {"n_states": int(sum(t.n for t in tracks)), "n_candidates": s, "seconds_traced": round(seconds, 1),
            "traced_peak_mib": round(total_peak / 2**20, 1),
            "stage_peak_above_entry_mib": {k: round(v, 1) for k, v in peaks.items()},
            "candidate_arrays": dict(sorted(arrays.items(), key=lambda kv: -kv[1]["mib"])),
            "e_step_temporaries_mib": {"(S, M, 2) float64 each (_rss cross/quad[group]/result, _log_lik ll)":
                                       round(s * m * 2 * 8 / 2**20, 1),
                                       "(S, M) float64 each (logp, resp, omega)": round(s * m * 8 / 2**20, 1),
                                       "dense (tracks, max boundaries, max span) per forward/backward/Viterbi":
                                       round(dense_mib, 1)}}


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
    if "profile" in payload:
        print(json.dumps(payload["profile"], indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
