"""The paper's figures on the bundled real data.

:func:`plot_fig2` (``mplib plot dmp``) draws the paper's Fig. 2 (Wang et al., ITSC 2018): two real NGSIM
segments, a sharp turn from Lankershim Boulevard and a lane change from US-101, demonstrated against learned
(DMP, :mod:`mplib._dmp`) Δθ_m, Δθ̇_m, Δv_m and Δv̇_m, with the deviations d_pos and d_vel of Eq. 19-20, and the
same primitives retargeted to other goals and durations. ``experiments/plot_dmp.py`` runs the same code.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.signal import savgol_filter

from mplib._cuts import CutConfig, initial_cuts, segment_bounds, segment_coordinates
from mplib._dmp import DMPConfig, deviations, dmp_fit, dmp_rollout, forcing_scale, retarget
from mplib._library import MotionPrimitiveLibrary
from mplib._logs import Track, bundled_log_paths, load_logs
from mplib.errors import DataError, ParameterError

__all__ = ["find_fig2_segments", "plot_fig2"]

MIN_TURN_RAD = math.radians(45.0)  # [rad] a "sharp turn" changes heading by at least this much
MIN_LANE_SHIFT_M = 2.5  # [m] lateral shift of a lane change
MAX_LANE_RETURN = 0.25  # |final heading| / |peak heading| of a lane change's bump, at most
MAX_LANE_DURATION_S = 10.0  # [s]


def _lateral_shift(track: Track, a: int, b: int) -> float:
    """Signed lateral displacement [m] from sample a to b, in the frame of the heading at a."""
    th = track.heading[a]
    dx, dy = track.x[b] - track.x[a], track.y[b] - track.y[a]
    return float(-math.sin(th) * dx + math.cos(th) * dy)


def find_fig2_segments(tracks: list[Track], cut_config: CutConfig | None = None,
                       library: MotionPrimitiveLibrary | None = None) -> dict[str, dict[str, Any]]:
    """Pick the two segments of Fig. 2 from real tracks.

    Parameters
    ----------
    tracks : list of Track
        Loaded tracks (the bundled NGSIM log).
    cut_config : CutConfig, optional
        Initial-cut parameters.
    library : MotionPrimitiveLibrary, optional
        The lane change is one segment of this library's MAP segmentation of the US-101 tracks (the default
        library when omitted), so that the figure shows a whole manoeuvre as the segmentation finds it.

    Returns
    -------
    dict
        ``{"turn": info, "lane_change": info}``, each info with ``track`` (Track), ``a``, ``b`` (sample range,
        inclusive), ``y`` (ndarray of shape (n, 2) [rad, m/s]), ``v_init`` [m/s] and a JSON-able ``meta``.
        The turn is the initial-cut segment with the largest |Δθ| over all USA_Lanker tracks (at least
        45°); the lane change is a US-101 segment of the library's MAP segmentation (or, where none
        qualifies, a span of up to four consecutive initial-cut segments) whose heading bump (one-signed,
        towards the side of the shift) returns near zero (|g_θ| <= 0.25 peak) with a lateral shift >= 2.5 m,
        preferring the bump that stands out most from the heading noise.
    """
    from mplib._learn import bundled_library
    from mplib._segment import segment_with_library

    cfg = cut_config if cut_config is not None else CutConfig()
    us101 = [tr for tr in tracks if tr.location.startswith("USA_US101") and tr.n >= 11]
    lib = library if library is not None else bundled_library()
    map_spans = {s.key: s.bounds for s in segment_with_library(lib, us101)} if us101 else {}
    picked = _find_lane_change(us101, map_spans, cfg, spans=(1,))
    if picked is None:
        picked = _find_lane_change(us101, {tr.key: segment_bounds(initial_cuts(tr, cfg), tr.n) for tr in us101},
                                   cfg, spans=(1, 2, 3, 4))
    best_lane = picked
    best_turn: tuple[float, Track, int, int] | None = None
    for tr in tracks:
        bounds = segment_bounds(initial_cuts(tr, cfg), tr.n)
        if tr.location.startswith("USA_Lanker"):
            for a, b in bounds:
                turn = abs(float(tr.heading[b] - tr.heading[a]))
                if best_turn is None or turn > best_turn[0]:
                    best_turn = (turn, tr, int(a), int(b))
    if best_turn is None or best_turn[0] < MIN_TURN_RAD:
        got = "none" if best_turn is None else f"{math.degrees(best_turn[0]):.1f} deg"
        raise DataError(f"no USA_Lanker segment turns by at least 45 deg (largest: {got})")
    if best_lane is None:
        raise DataError("no US-101 lane change (heading bump back near zero, lateral shift >= 2.5 m) found")
    out: dict[str, dict[str, Any]] = {}
    for name, (tr, a, b) in (("turn", best_turn[1:4]), ("lane_change", best_lane[1:4])):
        v_init, y = segment_coordinates(tr, a, b)
        meta = {"location": tr.location, "scenario": tr.scenario, "track_id": tr.track_id, "a": a, "b": b,
                "duration_s": round((b - a) * tr.dt, 6), "v_init_mps": round(float(v_init), 4),
                "goal": [round(float(v), 6) for v in y[-1]],
                "max_abs_dtheta_deg": round(math.degrees(float(np.max(np.abs(y[:, 0])))), 3),
                "lateral_shift_m": round(_lateral_shift(tr, a, b), 3)}
        out[name] = {"track": tr, "a": a, "b": b, "y": y, "v_init": v_init, "meta": meta}
    out["lane_change"]["meta"]["one_segment_of_the_library"] = bool(
        best_lane[1].key in map_spans
        and any(int(x) == best_lane[2] and int(y) == best_lane[3] for x, y in map_spans[best_lane[1].key]))
    return out


def _find_lane_change(tracks: list[Track], spans_by_key: dict[Any, Any], cfg: CutConfig,
                      spans: tuple[int, ...]) -> tuple[tuple[float, float], Track, int, int, float] | None:
    """Find the lane-change span (1 to max(spans) segments) that stands out most from the heading noise."""
    best: tuple[tuple[float, float], Track, int, int, float] | None = None
    for tr in tracks:
        bounds = spans_by_key[tr.key]
        # judge the bump on a lightly smoothed heading (1.1 s Savitzky-Golay); the figure shows it raw
        smooth = savgol_filter(tr.heading, 11, 2)
        for j in range(len(bounds)):
            for span in spans:
                if j + span > len(bounds):
                    continue
                a, b = int(bounds[j, 0]), int(bounds[j + span - 1, 1])
                if (b - a) * tr.dt > MAX_LANE_DURATION_S or b - a < 10:
                    continue
                shift = _lateral_shift(tr, a, b)
                rel = smooth[a:b + 1] - smooth[a]
                peak = float(np.max(np.abs(rel)))
                if peak <= 0.0 or abs(shift) < MIN_LANE_SHIFT_M:
                    continue
                one_sided = abs(float(rel.sum())) / float(np.abs(rel).sum())
                ret = abs(float(rel[-1])) / peak
                if ret > MAX_LANE_RETURN or one_sided < 0.8 or np.sign(rel.sum()) != np.sign(shift):
                    continue
                noise = float(np.std(tr.heading[a:b + 1] - smooth[a:b + 1])) + 1e-3
                key = (-peak / noise, 0.0)  # the bump that stands out most from the heading noise
                if best is None or key < best[0]:
                    best = (key, tr, a, b, shift)
    return best


def _variants(y: NDArray[np.float64], dur: float, lane_change: bool,
              rng: np.random.Generator) -> list[tuple[NDArray[np.float64], float]]:
    """Goals (2,) and durations [s] to retarget to: two fixed ones and two seeded random draws."""
    g = y[-1]
    if lane_change:  # heading returns to ~0: move the residual heading and the speed change additively
        fixed = [(g + np.array([0.03, 1.0]), 0.75 * dur), (g + np.array([-0.03, -1.0]), 1.5 * dur)]
        rand = [(g + np.array([rng.uniform(-0.04, 0.04), rng.uniform(-1.5, 1.5)]),
                 dur * rng.uniform(0.6, 1.6)) for _ in range(2)]
    else:
        fixed = [(g * np.array([0.6, 0.6]), 0.75 * dur), (g * np.array([1.3, 1.5]), 1.4 * dur)]
        rand = [(g * rng.uniform(0.5, 1.5, 2), dur * rng.uniform(0.6, 1.6)) for _ in range(2)]
    return fixed + rand


def plot_fig2(out_dir: str | Path = "results", seed: int | None = 0,
              config: DMPConfig | None = None, paths: list[str] | None = None) -> dict[str, Any]:
    """Draw Fig. 2 (demonstrated vs learned primitives, and retargeting) into ``out_dir``.

    Parameters
    ----------
    out_dir : str or Path
        Output folder; receives ``fig2_dmp.png`` and ``fig2_dmp_config.json`` (the resolved configuration
        and the measured deviations).
    seed : int or None
        Seeds the two random retargeting variants per primitive.
    config : DMPConfig, optional
        DMP hyperparameters (default ``DMPConfig()``).
    paths : list of str, optional
        Log files (default: the bundled NGSIM log).

    Returns
    -------
    dict
        The JSON-able summary written to ``fig2_dmp_config.json`` (plus ``png``: the figure's path).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int) or seed < 0):
        raise ParameterError(f"The 'seed' parameter of plot_fig2 must be an int >= 0 or None. Got {seed!r}.")
    cfg = config if config is not None else DMPConfig()
    log_paths = paths if paths else [str(p) for p in bundled_log_paths() if "ngsim" in p.name.lower()]
    tracks, _ = load_logs(log_paths)
    picked = find_fig2_segments(tracks)
    rng = np.random.default_rng(seed)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)

    fig, axes = plt.subplots(4, 3, figsize=(15, 12.5), constrained_layout=True)
    rows = [("Δθ_m [deg]", 0, False), ("dΔθ_m/dt [deg/s]", 0, True), ("Δv_m [m/s]", 1, False),
            ("dΔv_m/dt [m/s²]", 1, True)]
    summary: dict[str, Any] = {"figure": "Wang et al. ITSC 2018 Fig. 2 on real NGSIM segments",
                               "seed": seed, "dmp_config": cfg.to_dict(), "log_files": log_paths,
                               "cut_config": {k: getattr(CutConfig(), k) for k in
                                              ("smooth_window_s", "polyorder", "dead_band_rad_s",
                                               "min_segment_s")},
                               "segments": {}}
    titles = {"turn": "Sharp turn (Lankershim)", "lane_change": "Lane change (US-101)"}
    for col, name in enumerate(("turn", "lane_change")):
        info = picked[name]
        y, dt = info["y"], info["track"].dt
        batch = dmp_fit([y], dt, cfg)
        t, y_l, yd_l = dmp_rollout(batch, dt, cfg, n_steps=len(y))
        dev = deviations(y, y_l[0], dt)
        yd_demo = np.gradient(y, dt, axis=0, edge_order=2)
        meta = info["meta"]
        for r, (label, d, vel) in enumerate(rows):
            ax = axes[r, col]
            scale = 180.0 / math.pi if d == 0 else 1.0
            demo = (yd_demo if vel else y)[:, d] * scale
            learned = (yd_l[0] if vel else y_l[0])[:, d] * scale
            if vel:
                key, unit = "d_vel", ("deg/s" if d == 0 else "m/s²")
            else:
                key, unit = "d_pos", ("deg" if d == 0 else "m/s")
            ax.plot(t, demo, "k.-", lw=1.2, ms=4, label="demonstrated")
            ax.plot(t, learned, "-", color="tab:red", lw=2, alpha=0.85,
                    label=f"learned, {key} = {dev[key][d] * scale:.3g} {unit}")
            ax.set_ylabel(label)
            ax.grid(alpha=0.3)
            ax.legend(fontsize=9, loc="best")
            if r == 3:
                ax.set_xlabel("t [s]")
        axes[0, col].set_title(
            f"{titles[name]}: {meta['location']} track {meta['track_id']}\n"
            f"T = {meta['duration_s']:.1f} s, v_init = {meta['v_init_mps']:.1f} m/s, "
            f"max |Δθ_m| = {meta['max_abs_dtheta_deg']:.1f}°, lateral shift {meta['lateral_shift_m']:.1f} m",
            fontsize=10)
        # retargeting panel: the same weights, other goals and durations
        variants = _variants(y, float(batch.duration[0]), name == "lane_change", rng)
        shown = []
        for r0, d in ((2 * col, 0), (2 * col + 1, 1)):
            ax = axes[r0, 2]
            scale = 180.0 / math.pi if d == 0 else 1.0
            ax.plot(t, y[:, d] * scale, "k.", ms=4, label="demonstrated")
            ax.plot(t, y_l[0, :, d] * scale, "-", color="tab:red", lw=2, label=f"learned, T = {t[-1]:.1f} s")
            for j, (goal, dur) in enumerate(variants):
                new = retarget(batch, goal=goal[None], duration=[dur])
                tt, yy, _ = dmp_rollout(new, dt, cfg, n_steps=int(round(dur / dt)) + 1)
                style = "--" if j < 2 else ":"
                ax.plot(tt, yy[0, :, d] * scale, style, lw=1.6,
                        label=(f"g = {goal[d] * scale:.1f}°" if d == 0 else f"g = {goal[d]:.2f} m/s")
                        + f", T = {dur:.1f} s")
                ax.plot([dur], [goal[d] * scale], "o", color=ax.lines[-1].get_color(), ms=5)
                if d == 0:
                    shown.append({"goal": [float(v) for v in goal], "duration_s": float(dur),
                                  "reached": [float(v) for v in yy[0, -1]]})
            ax.set_ylabel("Δθ_m [deg]" if d == 0 else "Δv_m [m/s]")
            ax.grid(alpha=0.3)
            ax.legend(fontsize=8, loc="best", ncol=2)
            ax.set_title(f"{titles[name]} retargeted (dots: new goals at new T)", fontsize=10)
        axes[3, 2].set_xlabel("t [s]")
        eta = forcing_scale(batch.goal, batch.y0, cfg)[0]
        summary["segments"][name] = {
            **meta, "d_pos": [float(v) for v in dev["d_pos"]], "d_vel": [float(v) for v in dev["d_vel"]],
            "d_units": ["rad | rad/s", "m/s | m/s^2"], "eta": [float(v) for v in eta],
            "yd0": [float(v) for v in batch.yd0[0]], "retargeted": shown}
    fig.suptitle("DMP primitives learned from real NGSIM segments: demonstrated vs learned (left, middle), "
                 "retargeted to other goals and durations (right)", fontsize=12)
    png = out / "fig2_dmp.png"
    fig.savefig(png, dpi=110)
    plt.close(fig)
    summary["png"] = str(png)
    with open(out / "fig2_dmp_config.json", "w", encoding="utf-8") as fh:
        json.dump(summary, fh, indent=2)
    return summary
