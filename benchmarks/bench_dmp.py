"""Benchmark: batched DMP fit and roll-out (mplib._dmp) against movement_primitives 0.9.1, on real segments.

The segments are every segment between the initial cuts (mplib._cuts) of every track of the bundled NGSIM
log, restricted to at least ``--min-samples`` samples. Both sides fit the same segments with the same number
of basis functions; movement_primitives is used with its defaults (``DMP.imitate``, ``DMP.open_loop`` with
the ``rk4-cython`` step function, which starts at zero velocity). Reconstruction RMSE is over all samples of
the segments whose roll-out was timed, per dimension (Δθ_m [rad], Δv_m [m/s]).

Usage: python benchmarks/bench_dmp.py [--json] [--peer-subset N] [--seed S] [--repeats R]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from typing import Any

import numpy as np

from mplib import (
    DMPBatch,
    DMPConfig,
    bundled_log_paths,
    dmp_caches,
    dmp_fit,
    dmp_rollout,
    dmp_rollout_each,
    initial_cuts,
    load_logs,
    segment_bounds,
    segment_coordinates,
)


def real_segments(min_samples: int) -> tuple[list[np.ndarray], float, dict[str, Any]]:
    paths = [p for p in bundled_log_paths() if "ngsim" in p.name.lower()]
    tracks, _ = load_logs(paths)
    segs = []
    for tr in tracks:
        for a, b in segment_bounds(initial_cuts(tr), tr.n):
            segs.append(segment_coordinates(tr, int(a), int(b))[1])
    dts = {round(tr.dt, 9) for tr in tracks}
    if len(dts) != 1:
        raise SystemExit(f"expected one sample step in the NGSIM log, got {sorted(dts)}")
    kept = [s for s in segs if len(s) >= min_samples]
    lengths = np.array([len(s) for s in kept])
    info = {"log_files": [p.name for p in paths], "n_tracks": len(tracks), "n_segments_all": len(segs),
            "min_samples": min_samples, "segment_samples_min_median_max":
                [int(lengths.min()), float(np.median(lengths)), int(lengths.max())]}
    return kept, float(dts.pop()), info


def rmse(recon: list[np.ndarray], segs: list[np.ndarray]) -> np.ndarray:
    err = np.concatenate([r[: len(s)] - s for r, s in zip(recon, segs, strict=True)])
    return np.sqrt(np.mean(err**2, axis=0))


def median_segment_rmse(recon: list[np.ndarray], segs: list[np.ndarray]) -> np.ndarray:
    per = np.array([np.sqrt(np.mean((r[: len(s)] - s) ** 2, axis=0))
                    for r, s in zip(recon, segs, strict=True)])
    return np.median(per, axis=0)


def best_of(fn: Any, repeats: int) -> tuple[float, Any]:
    best, out = np.inf, None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def run(args: argparse.Namespace) -> dict[str, Any]:
    segs, dt, info = real_segments(args.min_samples)
    cfg = DMPConfig(n_basis=args.n_basis)
    b = len(segs)

    # ours: the universal response tables are built once per configuration (timed apart); the per-length
    # designs are cleared before every timed fit, so the fit timing is a cold call
    t0 = time.perf_counter()
    dmp_caches(cfg)
    tables_s = time.perf_counter() - t0

    def fit_cold(c: DMPConfig = cfg) -> DMPBatch:
        dmp_caches(c, clear_fit=True)
        return dmp_fit(segs, dt, c)

    fit_s, batch = best_of(fit_cold, args.repeats)
    fit_warm_s, _ = best_of(lambda: dmp_fit(segs, dt, cfg), args.repeats)
    roll_s, (recon, _) = best_of(lambda: dmp_rollout_each(batch, dt, cfg), args.repeats)
    pad_s, _ = best_of(lambda: dmp_rollout(batch, dt, cfg), 1)
    cfg_lwr = DMPConfig(n_basis=args.n_basis, fit_method="lwr")
    fit_lwr_s, batch_lwr = best_of(lambda: dmp_fit(segs, dt, cfg_lwr), args.repeats)
    recon_lwr, _ = dmp_rollout_each(batch_lwr, dt, cfg_lwr)

    # peer: movement_primitives, one DMP per segment, its defaults
    from movement_primitives.dmp import DMP

    rng = np.random.default_rng(args.seed)
    if args.peer_subset and args.peer_subset < b:
        subset = np.sort(rng.choice(b, size=args.peer_subset, replace=False))
    else:
        subset = np.arange(b)
    peer_fit_total = 0.0
    peer_roll_total = 0.0
    peer_recon = []
    for i in subset:
        seg = segs[i]
        n = len(seg)
        t = np.arange(n) * dt
        t0 = time.perf_counter()
        dmp = DMP(n_dims=2, execution_time=float(t[-1]), dt=dt, n_weights_per_dim=args.n_basis)
        dmp.imitate(t, seg)
        t1 = time.perf_counter()
        _, y_peer = dmp.open_loop()
        t2 = time.perf_counter()
        peer_fit_total += t1 - t0
        peer_roll_total += t2 - t1
        if len(y_peer) < n:  # np.arange end-point rounding: hold the last sample
            y_peer = np.vstack([y_peer, np.repeat(y_peer[-1:], n - len(y_peer), axis=0)])
        peer_recon.append(y_peer[:n])
    sub_segs = [segs[i] for i in subset]
    ours_rmse = rmse([recon[i] for i in subset], sub_segs)
    lwr_rmse = rmse([recon_lwr[i] for i in subset], sub_segs)
    peer_rmse = rmse(peer_recon, sub_segs)
    ours_med = median_segment_rmse([recon[i] for i in subset], sub_segs)
    peer_med = median_segment_rmse(peer_recon, sub_segs)
    ours_fit_us = fit_s / b * 1e6
    peer_fit_us = peer_fit_total / len(subset) * 1e6
    ours_roll_us = roll_s / b * 1e6
    peer_roll_us = peer_roll_total / len(subset) * 1e6
    return {
        "benchmark": "dmp_fit_rollout_vs_movement_primitives",
        "n_segments": b,
        "dt_s": dt,
        "n_basis": args.n_basis,
        **info,
        "peer": "movement_primitives 0.9.1 DMP (imitate, open_loop rk4-cython, defaults)",
        "peer_n_segments_timed": int(len(subset)),
        "peer_subset": "all segments" if len(subset) == b else
            f"random subset of {len(subset)} (numpy default_rng seed {args.seed}); RMSEs on the same subset",
        "ours_tables_build_s": tables_s,
        "ours_fit_us_per_segment": ours_fit_us,
        "ours_fit_warm_us_per_segment": fit_warm_s / b * 1e6,
        "peer_fit_us_per_segment": peer_fit_us,
        "fit_speedup": peer_fit_us / ours_fit_us,
        "ours_rollout_us_per_segment": ours_roll_us,
        "ours_rollout_padded_us_per_segment": pad_s / b * 1e6,
        "peer_rollout_us_per_segment": peer_roll_us,
        "rollout_speedup": peer_roll_us / ours_roll_us,
        "ours_rmse_dtheta_rad": float(ours_rmse[0]),
        "peer_rmse_dtheta_rad": float(peer_rmse[0]),
        "ours_rmse_dv_mps": float(ours_rmse[1]),
        "peer_rmse_dv_mps": float(peer_rmse[1]),
        "ours_median_segment_rmse": [float(v) for v in ours_med],
        "peer_median_segment_rmse": [float(v) for v in peer_med],
        "median_segment_rmse_note": "median over segments of each segment's RMSE, [dtheta rad, dv m/s]",
        "ours_lwr_fit_us_per_segment": fit_lwr_s / b * 1e6,
        "ours_lwr_rmse_dtheta_rad": float(lwr_rmse[0]),
        "ours_lwr_rmse_dv_mps": float(lwr_rmse[1]),
        "ours_fit_method": cfg.fit_method,
        "timing": f"best of {args.repeats} (ours), one pass (peer); time.perf_counter",
        "machine": {"platform": platform.platform(), "python": platform.python_version(),
                    "processor": platform.processor() or platform.machine(), "cpu_count": os.cpu_count(),
                    "numpy": np.__version__},
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--peer-subset", type=int, default=0,
                        help="time movement_primitives on a seeded random subset of this size (0: all)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--n-basis", type=int, default=DMPConfig().n_basis)
    parser.add_argument("--min-samples", type=int, default=10)
    args = parser.parse_args(argv)
    res = run(args)
    if args.json:
        json.dump(res, sys.stdout)
        sys.stdout.write("\n")
        return 0
    print(f"{res['n_segments']} real NGSIM segments ({res['segment_samples_min_median_max']} samples "
          f"min/median/max, dt {res['dt_s']:g} s), K = {res['n_basis']}; peer timed on {res['peer_subset']}")
    print(f"{'':12s}{'fit [us/seg]':>14s}{'rollout [us/seg]':>18s}{'RMSE dθ [rad]':>16s}"
          f"{'RMSE dv [m/s]':>16s}")
    print(f"{'ours lstsq':12s}{res['ours_fit_us_per_segment']:14.1f}"
          f"{res['ours_rollout_us_per_segment']:18.1f}"
          f"{res['ours_rmse_dtheta_rad']:16.5f}{res['ours_rmse_dv_mps']:16.4f}")
    print(f"{'ours lwr':12s}{res['ours_lwr_fit_us_per_segment']:14.1f}{'':18s}"
          f"{res['ours_lwr_rmse_dtheta_rad']:16.5f}{res['ours_lwr_rmse_dv_mps']:16.4f}")
    print(f"{'peer':12s}{res['peer_fit_us_per_segment']:14.1f}{res['peer_rollout_us_per_segment']:18.1f}"
          f"{res['peer_rmse_dtheta_rad']:16.5f}{res['peer_rmse_dv_mps']:16.4f}")
    print(f"fit speed-up {res['fit_speedup']:.1f}x, roll-out speed-up {res['rollout_speedup']:.1f}x "
          f"(tables built once in {res['ours_tables_build_s']:.2f} s); {res['machine']['platform']}, "
          f"{res['machine']['cpu_count']} CPUs")
    print(f"median per-segment RMSE [dθ rad, dv m/s]: ours {np.round(res['ours_median_segment_rmse'], 5)}, "
          f"peer {np.round(res['peer_median_segment_rmse'], 5)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
