"""Table 1 and Fig. 3 of Wang et al. (ITSC 2018) on the bundled real data, and a held-out generalisation test.

Table 1 counts cut points per driving type: ``n1`` initial cut points (robust zero crossings of Δθ,
:func:`mplib.initial_cuts`) and ``n2`` active cut points d* after segmentation, for the probabilistic
segmentation (``Probs``, :class:`mplib.ProbabilisticSegmenter`) and the per-point EM-GMM baseline
(:class:`mplib.EMGMMSegmenter`, cut wherever the point label changes), both learned on all bundled tracks with
the same number of primitives / components and the same seed.

* Type 1, "low speed with sharp turns": ``USA_Lanker-*`` tracks whose total heading change
  |θ(end) − θ(0)| is at least 45°.
* Type 2, "high speed with direction corrections": the comma2k19 I-280 minute and the ``USA_US101-*`` tracks.

Fig. 3 draws, for a few representative tracks (the comma minute, the US-101 lane change of Fig. 2, a left and
a right Lankershim turn), the x-y path coloured by primitive with cut markers, and Δθ(t), v(t) with the
initial cuts (thin grey) and the active cuts d* (thick), Probs and EM-GMM side by side.

The generalisation check learns both methods on a seeded, location-stratified (1 − test_fraction) share of the
tracks (:func:`mplib.split_tracks`) and scores each library on the held-out rest
(:func:`mplib.score_library`: every segment reconstructed by its most likely primitive retargeted to the
segment's own start, goal and duration; Eq. 19-20 deviations against the shape-free point attractor).

Methods compared (:data:`METHODS`): Probs with the default model (fixed shapes, AR(1) residuals), Probs with
AR(2) residual noise estimated from the data (``residual_corr="auto"``), Probs with shape families (Lioutikov
et al. 2017), Probs with mplib 0.2's i.i.d. fixed-shape model, EM-GMM, and PELT on [Δθ, v] with its penalty
chosen by BIC on the training split (:class:`mplib.PELTSegmenter`). The held-out part
also gives Table 1 on the held-out tracks (the comma minute moved there), and the lane-change integrity on US-101:
lane changes found from positions (lateral move across the road ≥ 2.5 m), the share whose 10-90 % core lies in one
segment. The sweeps give n2 against p_c, the proposals, and the library size M by held-out likelihood and BIC.

Writes into ``--out``: ``table1.md``, ``table1.json``, ``fig3_*.png``, ``generalisation.md``,
``generalisation.json``, ``sweeps.md``, ``sweeps.json`` and ``config.json`` (the resolved configuration).
Progress goes to stderr.

Usage: python experiments/segmentation_table.py [--out DIR] [--seed S] [--primitives M]
       [--test-fraction F] [--quick] [--no-sweeps]
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mplib import (
    CutConfig,
    DataError,
    PELTSegmenter,
    SegmenterConfig,
    Track,
    TrackSegmentation,
    initial_cuts,
    learn,
    load_logs,
    score_library,
    segment_with_library,
    smooth_heading_rate,
    split_tracks,
)

TURN_MIN_RAD = math.radians(45.0)  # [rad] a type-1 track turns by at least this much overall
TYPE1 = "Type 1: low speed with sharp turns"
TYPE2 = "Type 2: high speed with direction corrections"
COMMA = "the comma2k19 I-280 minute (part of type 2)"
QUICK_TRACKS = 160  # tracks in --quick mode
LANE_SHIFT_M = 2.5  # [m] a lane change moves the lateral offset across the road by at least this much
LANE_CORE = (0.1, 0.9)  # share of the lateral move that delimits a lane change's core
LANE_CORE_MAX_S = 10.0  # [s] longest core counted as a lane change (slower drifts are not lane changes)
LANE_PIVOT_M = 0.5  # [m] hysteresis of the turning points of the lateral offset

#: The compared methods: key -> (label, SegmenterConfig overrides or None for the baselines).
METHODS: dict[str, tuple[str, dict[str, Any] | None]] = {
    "probs": ("Probs", {}),
    "probs_auto": ("Probs, AR(2) noise estimated (residual_corr='auto')", {"residual_corr": "auto"}),
    "probs_family": ("Probs, shape families (Lioutikov 2017)", {"likelihood": "family"}),
    "probs_iid": ("Probs, fixed shapes, i.i.d. residuals (mplib 0.2)", {"likelihood": "fixed",
                                                                          "residual_corr": 0.0}),
    "emgmm": ("EM-GMM (its own label-change cuts)", None),
    "pelt": ("PELT on [Δθ, v], penalty by BIC on the dev split", None),
}


def log(msg: str) -> None:
    print(f"[segmentation_table] {msg}", file=sys.stderr, flush=True)


# ------------------------------------------------------------------------------------------------ data
def total_turn(track: Track) -> float:
    """Signed total heading change θ(end) − θ(0) [rad] (the heading is unwrapped)."""
    return float(track.heading[-1] - track.heading[0])


def is_type1(track: Track) -> bool:
    return track.location.startswith("USA_Lanker") and abs(total_turn(track)) >= TURN_MIN_RAD


def is_type2(track: Track) -> bool:
    return track.location.startswith("comma2k19") or track.location.startswith("USA_US101")


def track_types(tracks: Sequence[Track]) -> dict[str, list[Track]]:
    """The tracks of each Table-1 type (the other tracks belong to neither)."""
    return {TYPE1: [t for t in tracks if is_type1(t)], TYPE2: [t for t in tracks if is_type2(t)]}


def quick_subset(tracks: Sequence[Track], n: int, seed: int | None) -> list[Track]:
    """A seeded subset of about ``n`` tracks: every type-1 track, the comma minute, the lane change, and more.

    The rest is a location-proportional random draw, so both types and the held-out split stay populated.
    """
    from mplib import find_fig2_segments

    try:  # the lane change of Fig. 2 is one of the Fig.-3 tracks
        lane = find_fig2_segments(list(tracks))["lane_change"]["track"]
    except DataError:
        lane = None

    def kept(t: Track) -> bool:
        return is_type1(t) or t.location.startswith("comma2k19") or t is lane

    keep = [t for t in tracks if kept(t)]
    if n <= len(keep):
        return keep[:n]
    rng = np.random.default_rng(seed)
    rest = [i for i, t in enumerate(tracks) if not kept(t)]
    pick = set(rng.choice(rest, size=min(n - len(keep), len(rest)), replace=False).tolist())
    chosen = {id(t) for t in keep} | {id(tracks[i]) for i in pick}
    return [t for t in tracks if id(t) in chosen]  # original order


# ------------------------------------------------------------------------------------------------ learning
def learn_methods(tracks: Sequence[Track], n_primitives: int, seed: int | None,
                  methods: Sequence[str] = tuple(METHODS)) -> dict[str, Any]:
    """Fit every method of ``methods`` on ``tracks``; returns {method: fitted segmenter, "seconds": {...}}."""
    out: dict[str, Any] = {"seconds": {}}
    for method in methods:
        t0 = time.perf_counter()
        overrides = METHODS[method][1]
        if method == "pelt":
            seg: Any = PELTSegmenter(n_primitives, seed=seed).fit(tracks)
        elif overrides is None:
            _, seg = learn(tracks, method=method, n_primitives=n_primitives, seed=seed)
        else:
            _, seg = learn(tracks, n_primitives=n_primitives, seed=seed, config=SegmenterConfig(**overrides))
        out[method] = seg
        out["seconds"][method] = round(time.perf_counter() - t0, 2)
        log(f"  {method}: learned {n_primitives} primitives on {len(tracks)} tracks in "
            f"{out['seconds'][method]:.1f} s")
    return out


def learn_both(tracks: Sequence[Track], n_primitives: int, seed: int | None) -> dict[str, Any]:
    """Fit Probs and EM-GMM on ``tracks``; returns {"probs": seg, "emgmm": seg, "seconds": {...}}."""
    return learn_methods(tracks, n_primitives, seed, ("probs", "emgmm"))


def own_segmentation(method: str, seg: Any, tracks: Sequence[Track]) -> tuple[list[TrackSegmentation],
                                                                                 list[Any] | None]:
    """A method's segmentation of new tracks and the candidate cuts its log-likelihood is computed on.

    Probs segments under its library (MAP over the initial cut points); EM-GMM and PELT cut by their own
    rule, and their libraries label (and score) those segments.
    """
    if method in ("emgmm", "pelt"):
        segs = seg.segment(tracks)
        return segs, [s.cuts for s in segs]
    return segment_with_library(seg.library_, tracks), None


# ------------------------------------------------------------------------------------------------ lane changes
def road_direction(tracks: Sequence[Track]) -> np.ndarray:
    """Unit vector of the mean travel direction of ``tracks`` (the axis of a straight freeway)."""
    d = np.zeros(2)
    for t in tracks:
        d += np.array([t.x[-1] - t.x[0], t.y[-1] - t.y[0]])
    return d / max(float(np.linalg.norm(d)), 1e-12)


def lane_changes(track: Track, direction: np.ndarray) -> list[tuple[int, int, float]]:
    """Lane changes of a track from its positions: (core start, core end, lateral move [m]).

    The lateral offset across ``direction`` (lightly smoothed, 1.1 s Savitzky-Golay) is cut at its turning
    points (0.5 m hysteresis); a monotone leg that moves by at least 2.5 m is a lane change, and its core runs
    from 10% to 90% of the move (at most 10 s).
    """
    from scipy.signal import savgol_filter

    lat = -direction[1] * (track.x - track.x[0]) + direction[0] * (track.y - track.y[0])
    win = min(11, len(lat) - (1 - len(lat) % 2))
    if win >= 5:
        lat = savgol_filter(lat, win, 2)
    piv, cur, trend = [0], 0, 0
    for i in range(1, len(lat)):
        if trend >= 0 and lat[i] >= lat[cur] or trend <= 0 and lat[i] <= lat[cur]:
            cur = i
            if trend == 0 and abs(lat[cur] - lat[piv[-1]]) >= LANE_PIVOT_M:
                trend = 1 if lat[cur] > lat[piv[-1]] else -1
        if trend == 1 and lat[cur] - lat[i] >= LANE_PIVOT_M or trend == -1 and lat[i] - lat[cur] >= LANE_PIVOT_M:
            piv.append(cur)
            cur, trend = i, -trend
    if piv[-1] != len(lat) - 1:
        piv.append(len(lat) - 1)
    out = []
    for a, b in zip(piv[:-1], piv[1:], strict=True):
        move = float(lat[b] - lat[a])
        if abs(move) < LANE_SHIFT_M:
            continue
        rel = (lat[a:b + 1] - lat[a]) / move
        c0, c1 = a + int(np.argmax(rel >= LANE_CORE[0])), a + int(np.argmax(rel >= LANE_CORE[1]))
        if c1 > c0 and (c1 - c0) * track.dt <= LANE_CORE_MAX_S:
            out.append((c0, c1, move))
    return out


def lane_change_integrity(tracks: Sequence[Track], segs: Sequence[TrackSegmentation],
                          direction: np.ndarray) -> dict[str, Any]:
    """Share of lane changes whose core (10-90% of the lateral move) lies within one segment."""
    by_key = {s.key: s for s in segs}
    counts, inits = [], []
    for t in tracks:
        s = by_key[t.key]
        for c0, c1, _ in lane_changes(t, direction):
            counts.append(int(np.sum((s.bounds[:, 1] > c0) & (s.bounds[:, 0] < c1))))
            inits.append(int(np.sum((s.initial_cuts > c0) & (s.initial_cuts < c1))))
    c = np.asarray(counts, dtype=float)
    n = len(c)
    return {"n_lane_changes": n, "share_one_segment": float(np.mean(c == 1)) if n else float("nan"),
            "mean_segments": float(c.mean()) if n else float("nan"),
            "mean_candidate_cuts_in_core": float(np.mean(inits)) if n else float("nan"),
            "mean_active_cuts_in_core": float(np.mean(c - 1)) if n else float("nan")}


def table1_rows(tracks: Sequence[Track], probs: Sequence[TrackSegmentation],
                emgmm: Sequence[TrackSegmentation],
                others: dict[str, Sequence[TrackSegmentation]] | None = None) -> list[dict[str, Any]]:
    """Cut-point counts per type; ``probs``/``emgmm``/``others`` are the training segmentations of ``tracks``."""
    by_key_p = {s.key: s for s in probs}
    by_key_e = {s.key: s for s in emgmm}
    by_key_o = {m: {s.key: s for s in segs} for m, segs in (others or {}).items()}
    rows = []
    for name, members in track_types(tracks).items():
        dur = float(sum(t.duration for t in members))
        n1 = int(sum(by_key_p[t.key].n1 for t in members))
        n2p = int(sum(by_key_p[t.key].n2 for t in members))
        n2e = int(sum(by_key_e[t.key].n2 for t in members))
        speeds = np.concatenate([t.speed for t in members]) if members else np.zeros(1)
        turns = np.array([abs(math.degrees(total_turn(t))) for t in members]) if members else np.zeros(1)
        rows.append({
            "type": name, "n_tracks": len(members), "duration_s": round(dur, 1),
            "mean_speed_mps": round(float(speeds.mean()), 2),
            "median_abs_turn_deg": round(float(np.median(turns)), 1),
            "n1": n1, "n2_probs": n2p, "n2_emgmm": n2e,
            "n1_per_track": round(n1 / max(len(members), 1), 2),
            "n2_probs_per_track": round(n2p / max(len(members), 1), 2),
            "n2_emgmm_per_track": round(n2e / max(len(members), 1), 2),
            "n1_per_10s": round(10.0 * n1 / max(dur, 1e-9), 2),
            "n2_probs_per_10s": round(10.0 * n2p / max(dur, 1e-9), 2),
            "n2_emgmm_per_10s": round(10.0 * n2e / max(dur, 1e-9), 2),
            **{f"n2_{m}": int(sum(bk[t.key].n2 for t in members)) for m, bk in by_key_o.items()},
        })
    return rows


def table1_markdown(rows: Sequence[dict[str, Any]], settings: dict[str, Any]) -> str:
    cuts = settings["cuts"]
    head = ("| Type | tracks | duration [s] | mean v [m/s] | n1 | n2 (Probs) | n2 (EM-GMM) "
            "| n1 / 10 s | n2 Probs / 10 s | n2 EM-GMM / 10 s |")
    lines = [
        "# Table 1: initial and active cut points per driving type",
        "",
        head,
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for r in rows:
        lines.append(f"| {r['type']} | {r['n_tracks']} | {r['duration_s']:.1f} | {r['mean_speed_mps']:.1f} "
                     f"| {r['n1']} | {r['n2_probs']} | {r['n2_emgmm']} | {r['n1_per_10s']:.2f} "
                     f"| {r['n2_probs_per_10s']:.2f} | {r['n2_emgmm_per_10s']:.2f} |")
    extra = [k[3:] for k in (rows[0] if rows else {}) if k.startswith("n2_") and k[3:] in METHODS
             and k[3:] not in ("probs", "emgmm")]
    if extra:
        lines += ["", "| Type | n1 | " + " | ".join(f"n2 ({METHODS[m][0]})" for m in extra) + " |",
                  "| --- | ---: | " + " | ".join("---:" for _ in extra) + " |"]
        lines += [f"| {r['type']} | {r['n1']} | " + " | ".join(f"{r[f'n2_{m}']}" for m in extra) + " |"
                  for r in rows]
    lines += [
        "",
        "*n1*: initial cut points, the robust zero crossings of the course deviation Δθ (Savitzky-Golay "
        f"{cuts['smooth_window_s']:g} s window, dead band {cuts['dead_band_rad_s']:g} rad/s, shortest "
        f"segment {cuts['min_segment_s']:g} s). *n2*: active cut points d* of the "
        "final segmentation, summed over the type's tracks. *Probs*: probabilistic segmentation (EM over the "
        "initial cut points, MAP decoding), which can only deactivate initial cuts (n2 ≤ n1). *EM-GMM*: a "
        "Gaussian mixture on the per-point features [Δθ(t), v(t)], cut wherever the most likely component "
        "changes (it ignores the initial cuts). PELT: exact penalised change in mean of the scaled [Δθ, v], "
        "penalty by BIC on the same tracks (it also ignores the initial cuts). "
        f"All learned on {settings['scope']} {settings['n_tracks']} bundled tracks "
        f"({settings['hours']:.2f} h; NGSIM US-101, Lankershim, Peachtree and the comma2k19 I-280 minute) "
        f"with M = {settings['n_primitives']} "
        f"primitives / components, seed {settings['seed']}, p_c = {settings['p_c']}, max span "
        f"{settings['max_span']} initial segments, {settings['n_basis']} DMP basis functions. Type 1: "
        "USA_Lanker-* tracks with |θ(end) − θ(0)| ≥ 45°; type 2: the comma2k19 minute and the USA_US101-* "
        "tracks.",
        "",
    ]
    return "\n".join(lines)


# ------------------------------------------------------------------------------------------------ Fig. 3
def representative_tracks(tracks: Sequence[Track]) -> list[tuple[str, str, Track]]:
    """(file stem, title, track) of the Fig.-3 tracks present in ``tracks``."""
    from mplib import find_fig2_segments

    out: list[tuple[str, str, Track]] = []
    comma = [t for t in tracks if t.location.startswith("comma2k19")]
    if comma:
        out.append(("comma_i280", "comma2k19 I-280 minute (type 2)", comma[0]))
    try:
        lane = find_fig2_segments([t for t in tracks if t.location.startswith("USA_US101")]
                                  + [t for t in tracks if is_type1(t)])["lane_change"]["track"]
        out.append(("us101_lane_change", "US-101 lane change (type 2, the track of Fig. 2)", lane))
    except DataError:
        log("  no US-101 lane change in this subset; Fig. 3 goes without it")
    # the sharpest left and right turn among the type-1 tracks with at least two initial cuts (a turn
    # without a sign change of Δθ has nothing to segment), else among all type-1 tracks
    t1 = [t for t in tracks if is_type1(t)]
    rich = [t for t in t1 if len(initial_cuts(t)) >= 2]
    for stem, side, sign in (("lankershim_left_turn", "left", 1.0), ("lankershim_right_turn", "right", -1.0)):
        pool = [t for t in rich if sign * total_turn(t) > 0] or [t for t in t1 if sign * total_turn(t) > 0]
        if pool:
            t = max(pool, key=lambda tr: sign * total_turn(tr))
            out.append((stem, f"Lankershim {side} turn {math.degrees(total_turn(t)):.0f}° (type 1)", t))
    return out


def _local_frame(track: Track) -> tuple[np.ndarray, np.ndarray]:
    """Positions relative to the start in the frame of the initial course (+x' along it, +y' to the left) [m].

    The initial course is the median heading of the first second; a lane change then shows as its lateral
    shift and a turn as its corner (a start-to-end chord frame would absorb the shift of a lane change).
    """
    dx, dy = track.x - track.x[0], track.y - track.y[0]
    ang = float(np.median(track.heading[:max(2, int(round(1.0 / track.dt)))]))
    c, s = math.cos(-ang), math.sin(-ang)
    return c * dx - s * dy, s * dx + c * dy


def _colours(m: int) -> list[Any]:
    import matplotlib

    cmap = matplotlib.colormaps["tab20" if m > 10 else "tab10"]
    return [cmap(i % cmap.N) for i in range(m)]


def plot_fig3(track: Track, title: str, segs: dict[str, TrackSegmentation], libs: dict[str, Any],
              path: Path, cut_config: CutConfig | None = None) -> dict[str, Any]:
    """Draw one track's segmentation by both methods side by side; returns a JSON-able summary."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    cfg = cut_config if cut_config is not None else CutConfig()
    xl, yl = _local_frame(track)
    t = track.t - track.t[0]
    dtheta = np.degrees(np.r_[0.0, np.diff(track.heading)])  # [deg per step]
    rate = np.degrees(smooth_heading_rate(track, cfg))  # [deg/s]
    init = initial_cuts(track, cfg)
    ext_x, ext_y = float(np.ptp(xl)), float(np.ptp(yl))
    equal = ext_y >= 0.08 * max(ext_x, 1e-9)

    fig = plt.figure(figsize=(15, 11.5), constrained_layout=True)
    gs = fig.add_gridspec(4, 2, height_ratios=[2.3, 1.2, 1.2, 0.55])
    names = {"probs": "Probs (probabilistic segmentation)", "emgmm": "EM-GMM (per-point mixture)"}
    prefix = {"probs": "P", "emgmm": "C"}
    summary: dict[str, Any] = {"track": list(track.key), "n_states": track.n, "n1": int(len(init)),
                               "duration_s": round(track.duration, 2)}
    for col, method in enumerate(("probs", "emgmm")):
        seg, lib = segs[method], libs[method]
        colours = _colours(len(lib))
        ax_xy = fig.add_subplot(gs[0, col])
        ax_dt = fig.add_subplot(gs[1, col])
        ax_v = fig.add_subplot(gs[2, col], sharex=ax_dt)
        ax_leg = fig.add_subplot(gs[3, col])
        ax_leg.axis("off")
        for (a, b), lab in zip(seg.bounds, seg.labels, strict=True):
            colour = colours[int(lab)]
            ax_xy.plot(xl[a:b + 1], yl[a:b + 1], "-", color=colour, lw=3.0, solid_capstyle="butt")
            for ax in (ax_dt, ax_v):
                ax.axvspan(t[a], t[b], color=colour, alpha=0.28, lw=0)
        ax_xy.plot(xl[init], yl[init], "|", color="0.45", ms=12, mew=1.2)
        many = seg.n2 > 40  # EM-GMM cuts every few samples: thinner marks keep the signals visible
        cut_lw = 0.9 if many else 2.4
        ax_xy.plot(xl[seg.cuts], yl[seg.cuts], "o", mfc="white", mec="black", ms=4 if many else 7,
                   mew=1.0 if many else 1.6)
        ax_xy.plot(xl[0], yl[0], ">", color="black", ms=9)
        ax_xy.set_xlabel("along the initial course x' [m]")
        if equal:
            ax_xy.set_aspect("equal", adjustable="datalim")
            ax_xy.set_ylabel("left of the initial course y' [m]")
        else:
            ax_xy.set_ylabel("left of the initial course y' [m]\n(axis stretched)")
        kind = "label-change cuts" if method == "emgmm" else "active cuts"
        ax_xy.set_title(f"{names[method]}: n1 = {len(init)}, n2 = {seg.n2} {kind}", fontsize=11, loc="left")
        ax_dt.plot(t, dtheta, color="tab:blue", lw=0.8, alpha=0.8, label="Δθ(t), raw (left axis)")
        ax_dt.axhline(0.0, color="0.3", lw=0.6)
        ax_dt.set_ylabel(f"Δθ [° per {track.dt:g} s step]", color="tab:blue")
        # the detector's smoothed rate is orders of magnitude below the raw noise on freeways: own axis
        ax_rate = ax_dt.twinx()
        ax_rate.plot(t, rate, color="black", lw=1.3, label="smoothed θ̇, cut detector (right axis)")
        top = 1.15 * max(float(np.max(np.abs(rate))), 1e-6)
        ax_rate.set_ylim(-top, top)
        ax_rate.set_ylabel("smoothed θ̇ [°/s]")
        ax_v.plot(t, track.speed, color="tab:red", lw=1.4, label="v(t)")
        ax_v.set_ylabel("v [m/s]")
        ax_v.set_xlabel("t [s]")
        for ax in (ax_dt, ax_v):
            for c in init:
                ax.axvline(t[c], color="0.55", lw=0.8)
            for c in seg.cuts:
                ax.axvline(t[c], color="black", lw=cut_lw)
            ax.set_xlim(t[0], t[-1])
            ax.grid(alpha=0.25)
        ax_dt.tick_params(labelbottom=False)
        lo, hi = np.percentile(dtheta, [0.5, 99.5])
        top = 1.1 * max(abs(lo), abs(hi), 1e-3)
        ax_dt.set_ylim(-top, top)
        used = sorted({int(v) for v in seg.labels})
        handles: list[Any] = [
            Line2D([], [], color="0.55", lw=0.8, marker="|", ms=10, label="initial cut (n1)"),
            Line2D([], [], color="black", lw=cut_lw, marker="o", mfc="white", ms=7, label=f"{kind} d* (n2)"),
        ]
        handles += ax_dt.get_legend_handles_labels()[0] + ax_rate.get_legend_handles_labels()[0]
        handles.append(Line2D([], [], color="tab:red", lw=1.4, label="v(t)"))
        handles += [Patch(color=colours[m], alpha=0.7,
                          label=f"{prefix[method]}{m}: {lib.primitives[m].description}") for m in used[:12]]
        if len(used) > 12:
            handles.append(Patch(color="white", label=f"… and {len(used) - 12} more"))
        ax_leg.legend(handles=handles, loc="upper left", ncol=2, fontsize=7.5, frameon=False)
        summary[method] = {"n2": seg.n2, "labels": [int(v) for v in seg.labels],
                           "n_primitives_used": len(used)}
    fig.suptitle(f"Fig. 3 — {title}: {track.location}/{track.scenario}/{track.track_id}, "
                 f"{track.duration:.1f} s, mean speed {track.speed.mean():.1f} m/s, total turn "
                 f"{math.degrees(total_turn(track)):.0f}°", fontsize=12)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    summary["png"] = path.name
    return summary


# ---------------------------------------------------------------------------------------------- generalisation
SCORE_KEYS = ("n_segments", "d_pos_m", "d_pos_p95_m", "d_vel_mps", "d_pos_shapefree_m",
              "d_pos_p95_shapefree_m", "d_vel_shapefree_mps", "d_pos_ratio", "loglik_per_point", "n1", "n2")


def _types_with_comma(tracks: Sequence[Track]) -> dict[str, list[Track]]:
    types = track_types(tracks)
    types[COMMA] = [t for t in tracks if t.location.startswith("comma2k19")]
    return types


def heldout_table1(tracks: Sequence[Track], segs: dict[str, Sequence[TrackSegmentation]]) -> list[dict[str, Any]]:
    """n1 and n2 per type (and the comma minute alone) of held-out tracks, for every method."""
    n1_by_key = {s.key: s.n1 for s in segs["probs"]}
    rows = []
    for name, members in _types_with_comma(tracks).items():
        n1 = int(sum(n1_by_key[t.key] for t in members))
        row: dict[str, Any] = {"type": name, "n_tracks": len(members), "n1": n1}
        for m, ss in segs.items():
            by_key = {s.key: s for s in ss}
            n2 = int(sum(by_key[t.key].n2 for t in members))
            row[f"n2_{m}"] = n2
            row[f"n2/n1_{m}"] = round(n2 / n1, 3) if n1 else float("nan")
        rows.append(row)
    return rows


def generalisation(tracks: Sequence[Track], test_fraction: float, n_primitives: int,
                   seed: int | None, methods: Sequence[str] = tuple(METHODS)) -> dict[str, Any]:
    """Learn every method on a seeded stratified split and score it on the held-out tracks.

    The comma2k19 minute is one track, which the stratified split always keeps for training; it is moved to
    the held-out side so that its n2/n1 is a held-out figure too.
    """
    train, test = split_tracks(tracks, test_fraction, seed)
    test = test + [t for t in train if t.location.startswith("comma2k19")]
    train = [t for t in train if not t.location.startswith("comma2k19")]
    log(f"generalisation: {len(train)} training / {len(test)} held-out tracks")
    fits = learn_methods(train, n_primitives, seed, methods)
    rows: dict[str, dict[str, Any]] = {}
    segmentations: dict[str, list[TrackSegmentation]] = {}
    t0 = time.perf_counter()
    for m in methods:
        segs, cuts = own_segmentation(m, fits[m], test)
        key = "emgmm_own_cuts" if m == "emgmm" else m
        rows[key] = score_library(fits[m].library_, test, segs, candidate_cuts=cuts)
        segmentations[key] = segs
        if m == "emgmm":  # and EM-GMM's library under the same MAP segmentation as Probs
            segmentations["emgmm"] = segment_with_library(fits[m].library_, test)
            rows["emgmm"] = score_library(fits[m].library_, test, segmentations["emgmm"])
    log(f"  scored in {time.perf_counter() - t0:.1f} s")
    methods_out = {k: {kk: v[kk] for kk in SCORE_KEYS} for k, v in rows.items()}
    dt_by_key = {t.key: t.dt for t in test}
    for k, segs in segmentations.items():  # score_library skips segments of fewer than 3 samples
        durs = np.concatenate([(s.bounds[:, 1] - s.bounds[:, 0]) * dt_by_key[s.key] for s in segs])
        methods_out[k]["n_segments_all"] = int(durs.size)
        methods_out[k]["median_segment_s"] = round(float(np.median(durs)), 3)
    us_test = [t for t in test if t.location.startswith("USA_US101")]
    us_all = [t for t in tracks if t.location.startswith("USA_US101")]
    direction = road_direction(us_all) if us_all else np.array([1.0, 0.0])
    lanes: dict[str, Any] = {}
    for k, segs in segmentations.items():
        if us_test:
            lanes[k] = lane_change_integrity(us_test, segs, direction)
    lanes_all: dict[str, Any] = {}
    for m in methods:  # every US-101 track, segmented by the library learned on the training split
        if us_all:
            key = "emgmm_own_cuts" if m == "emgmm" else m
            lanes_all[key] = lane_change_integrity(us_all, own_segmentation(m, fits[m], us_all)[0], direction)
    probs = methods_out.get("probs", {})
    return {"n_train": len(train), "n_test": len(test), "test_fraction": test_fraction, "seed": seed,
            "n_primitives": n_primitives, "train_seconds": fits["seconds"], "methods": methods_out,
            "table1_heldout": heldout_table1(test, segmentations) if "probs" in segmentations else [],
            "lane_changes_heldout": lanes, "lane_changes_all_us101": lanes_all,
            "descriptions": {m: fits[m].library_.describe() for m in methods},
            "target": {"d_pos_ratio_probs_max": 0.45,
                       "met": bool(probs.get("d_pos_ratio", math.inf) <= 0.45)}}


METHOD_LABELS = {"probs": "Probs", "probs_auto": METHODS["probs_auto"][0], "probs_family": METHODS["probs_family"][0],
                 "probs_iid": METHODS["probs_iid"][0],
                 "emgmm": "EM-GMM (MAP segmentation under its library)",
                 "emgmm_own_cuts": "EM-GMM (its own label-change cuts)", "pelt": METHODS["pelt"][0]}


def generalisation_markdown(res: dict[str, Any]) -> str:
    lines = [
        "# Generalisation: held-out reconstruction",
        "",
        "| method | segments scored / all | median segment [s] | d_pos [m] | d_pos p95 [m] | d_vel [m/s] "
        "| shape-free d_pos [m] | shape-free d_pos p95 [m] | shape-free d_vel [m/s] | d_pos / shape-free "
        "| log-lik / point |",
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for key, r in res["methods"].items():
        lines.append(f"| {METHOD_LABELS.get(key, key)} | {r['n_segments']} / {r['n_segments_all']} "
                     f"| {r['median_segment_s']:.2f} | {r['d_pos_m']:.3f} | {r['d_pos_p95_m']:.3f} "
                     f"| {r['d_vel_mps']:.3f} | {r['d_pos_shapefree_m']:.3f} "
                     f"| {r['d_pos_p95_shapefree_m']:.3f} | {r['d_vel_shapefree_mps']:.3f} "
                     f"| {r['d_pos_ratio']:.2f} | {r['loglik_per_point']:.3f} |")
    ok = "met" if res["target"]["met"] else "NOT met"
    lines += [
        "",
        f"Learned on {res['n_train']} tracks, scored on {res['n_test']} held-out tracks (seeded split "
        f"{1 - res['test_fraction']:.2f}/{res['test_fraction']:.2f}, stratified by location, "
        f"seed {res['seed']}; the comma2k19 minute moved to the held-out side), "
        f"M = {res['n_primitives']}. Each held-out segment is reconstructed by its most likely primitive "
        "retargeted to the segment's own start, goal g and duration T; positions are integrated from heading "
        "and speed. d_pos, d_vel: mean position and velocity-vector errors over a segment's samples "
        "(Eq. 19-20), averaged over the segments of at least 3 samples (p95: 95th percentile over "
        "segments). Shape-free: same g and T with zero forcing term (a critically damped point attractor) "
        "on the same segments. Log-likelihood per point: log Z of the held-out tracks under the library "
        "(Probs: marginalised over the segmentations of the initial cut points; EM-GMM and PELT: of their own "
        "cuts, without a segment prior). The log-likelihoods of the i.i.d. and AR(1) residual models are "
        "densities of the same samples and compare directly. "
        f"Target d_pos / shape-free ≤ 0.45 for Probs: {ok} ({res['methods']['probs']['d_pos_ratio']:.2f}).",
        "",
    ]
    if res.get("table1_heldout"):
        keys = [k for k in res["methods"] if k != "emgmm"]
        lines += ["# Table 1 on the held-out tracks", "",
                  "| type | tracks | n1 | " + " | ".join(f"n2 {METHOD_LABELS.get(k, k)}" for k in keys) + " |",
                  "| --- | ---: | ---: | " + " | ".join("---:" for _ in keys) + " |"]
        for r in res["table1_heldout"]:
            cells = " | ".join(f"{r[f'n2_{k}']} ({r[f'n2/n1_{k}']:.2f})" for k in keys)
            lines.append(f"| {r['type']} | {r['n_tracks']} | {r['n1']} | {cells} |")
        lines += ["", "n2 (n2/n1). Targets for Probs: n2/n1 ≤ 0.5 on type 1 and ≤ 0.3 on the comma minute.", ""]
    if res.get("lane_changes_heldout"):
        lines += ["# Lane-change integrity (US-101)", "",
                  "| method | held-out lane changes | one segment (held-out) | segments per core | "
                  "all US-101 lane changes | one segment (all) |",
                  "| --- | ---: | ---: | ---: | ---: | ---: |"]
        for k, r in res["lane_changes_heldout"].items():
            a = res["lane_changes_all_us101"].get(k)
            tail = f"{a['n_lane_changes']} | {a['share_one_segment']:.0%}" if a else "– | –"
            lines.append(f"| {METHOD_LABELS.get(k, k)} | {r['n_lane_changes']} | {r['share_one_segment']:.0%} "
                         f"| {r['mean_segments']:.2f} | {tail} |")
        lines += ["", f"A lane change: the lateral offset across the road direction moves by ≥ {LANE_SHIFT_M} m; "
                  "its core runs from 10% to 90% of the move. Segments overlapping the core are counted; target "
                  "≥ 60% of lane changes as one segment. 'All US-101' segments every US-101 track (training ones "
                  "included) with the library learned on the training split.", ""]
    return "\n".join(lines)


def sweep(tracks: Sequence[Track], test_fraction: float, n_primitives: int, seed: int | None,
          configs: dict[str, dict[str, Any]]) -> list[dict[str, Any]]:
    """Learn Probs with each configuration on the training split; held-out n2/n1, log-lik, d_pos, lane changes."""
    train, test = split_tracks(tracks, test_fraction, seed)
    us_test = [t for t in test if t.location.startswith("USA_US101")]
    direction = road_direction([t for t in tracks if t.location.startswith("USA_US101")] or list(tracks))
    out = []
    for name, overrides in configs.items():
        kw = dict(overrides)
        m = kw.pop("n_primitives", n_primitives)
        t0 = time.perf_counter()
        cfg = SegmenterConfig(**({"bic_range": (m,)} | kw))
        lib, seg = learn(train, n_primitives=None, seed=seed, config=cfg)  # BIC of this single size
        sec = time.perf_counter() - t0
        sc = score_library(lib, test)
        row = {"name": name, "config": overrides, "n_primitives": m, "seconds": round(sec, 1),
               "n_iter": seg.n_iter_, "bic": seg.bic_[m],
               "train_n2/n1": round(sum(s.n2 for s in seg.segmentations_) / max(sum(s.n1 for s in seg.segmentations_),
                                                                                1), 3),
               "heldout_n2/n1": round(sc["n2"] / max(sc["n1"], 1), 3),
               "heldout_loglik_per_point": round(sc["loglik_per_point"], 4),
               "heldout_d_pos_ratio": round(sc["d_pos_ratio"], 3)}
        if us_test:
            row["lane_change_one_segment"] = round(
                lane_change_integrity(us_test, segment_with_library(lib, us_test), direction)["share_one_segment"], 3)
        out.append(row)
        log(f"  {name}: {json.dumps(row)}")
    return out


def sweep_markdown(title: str, rows: Sequence[dict[str, Any]], note: str) -> str:
    lines = [f"# {title}", "", "| run | M | held-out n2/n1 | held-out log-lik / point | held-out d_pos / shape-free "
             "| lane changes one segment | BIC (training) | EM iterations | seconds |",
             "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for r in rows:
        lines.append(f"| {r['name']} | {r['n_primitives']} | {r['heldout_n2/n1']:.3f} "
                     f"| {r['heldout_loglik_per_point']:.3f} | {r['heldout_d_pos_ratio']:.3f} "
                     f"| {r.get('lane_change_one_segment', float('nan')):.0%} | {r['bic']:.0f} | {r['n_iter']} "
                     f"| {r['seconds']:.1f} |")
    return "\n".join(lines + ["", note, ""])


PC_VALUES = (0.5, 0.2, 0.1, 0.03, 0.01)
M_VALUES = (8, 12, 16, 20, 26, 32)


# ------------------------------------------------------------------------------------------------ driver
def versions() -> dict[str, str]:
    import matplotlib
    import scipy
    import sklearn

    import mplib

    out = {"python": platform.python_version(), "numpy": np.__version__, "scipy": scipy.__version__,
           "scikit-learn": sklearn.__version__, "matplotlib": matplotlib.__version__,
           "mplib": mplib.__version__, "platform": platform.platform()}
    try:
        rev = subprocess.run(["git", "rev-parse", "HEAD"], cwd=Path(__file__).resolve().parent, check=True,
                             capture_output=True, text=True, timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain"], cwd=Path(__file__).resolve().parent,
                               check=True, capture_output=True, text=True, timeout=10).stdout.strip()
        out["git_commit"] = rev + ("-dirty" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        pass
    return out


def _json(obj: Any) -> Any:
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    raise TypeError(type(obj).__name__)


def run(args: argparse.Namespace) -> dict[str, Any]:
    started = time.perf_counter()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    tracks, report = load_logs()
    if args.quick:
        tracks = quick_subset(tracks, QUICK_TRACKS, args.seed)
    hours = sum(t.duration for t in tracks) / 3600.0
    log(f"loaded {len(tracks)} tracks ({hours:.2f} h) from {', '.join(Path(f).name for f in report.files)}")
    seg_cfg = SegmenterConfig(n_primitives=args.primitives)
    config = {"script": "experiments/segmentation_table.py", "args": vars(args), "seed": args.seed,
              "n_primitives": args.primitives, "test_fraction": args.test_fraction, "quick": args.quick,
              "data": {"files": report.files, "n_tracks": len(tracks), "hours": round(hours, 4),
                       "tracks_skipped": report.n_tracks_skipped},
              "type_definitions": {TYPE1: "location USA_Lanker-* and |theta(end) - theta(0)| >= 45 deg",
                                   TYPE2: "location comma2k19* or USA_US101-*"},
              "segmenter_config": seg_cfg.to_dict(),
              "methods": {k: {"label": v[0], "overrides": v[1]} for k, v in METHODS.items()},
              "emgmm": {"n_primitives": args.primitives, "seed": args.seed, "max_iter": 200,
                        "covariance_type": "full", "features": "[dtheta(t), v(t)] per point"},
              "lane_change": {"shift_m": LANE_SHIFT_M, "core": LANE_CORE, "core_max_s": LANE_CORE_MAX_S,
                              "pivot_hysteresis_m": LANE_PIVOT_M},
              "versions": versions()}
    (out / "config.json").write_text(json.dumps(config, indent=1, default=_json) + "\n")

    log("Table 1: learning every method on all tracks")
    fits = learn_methods(tracks, args.primitives, args.seed)
    others = {m: fits[m].segmentations_ for m in METHODS if m not in ("probs", "emgmm")}
    rows = table1_rows(tracks, fits["probs"].segmentations_, fits["emgmm"].segmentations_, others)
    settings = {"cuts": seg_cfg.to_dict()["cuts"], "n_tracks": len(tracks), "hours": hours,
                "scope": "a seeded --quick subset of" if args.quick else "all",
                "n_primitives": args.primitives, "seed": args.seed, "p_c": seg_cfg.p_c,
                "max_span": seg_cfg.max_span, "n_basis": seg_cfg.dmp.n_basis}
    (out / "table1.md").write_text(table1_markdown(rows, settings))
    t1: dict[str, Any] = {
        "rows": rows, "settings": settings, "train_seconds": fits["seconds"],
        "all_tracks": {"n1": int(sum(s.n1 for s in fits["probs"].segmentations_)),
                       **{f"n2_{m}": int(sum(s.n2 for s in fits[m].segmentations_)) for m in METHODS}},
        "descriptions": {m: fits[m].library_.describe() for m in METHODS}}
    (out / "table1.json").write_text(json.dumps(t1, indent=1, default=_json) + "\n")
    log(f"  wrote {out / 'table1.md'}")

    log("Fig. 3: segmentation plots")
    by_key = {m: {s.key: s for s in fits[m].segmentations_} for m in ("probs", "emgmm")}
    libs = {m: fits[m].library_ for m in ("probs", "emgmm")}
    figs = []
    for stem, title, trk in representative_tracks(tracks):
        summary = plot_fig3(trk, title, {m: by_key[m][trk.key] for m in by_key}, libs,
                            out / f"fig3_{stem}.png", seg_cfg.cuts)
        figs.append(summary)
        log(f"  wrote {out / summary['png']} (n1 = {summary['n1']}, n2 Probs = {summary['probs']['n2']}, "
            f"n2 EM-GMM = {summary['emgmm']['n2']})")
    t1["fig3"] = figs
    (out / "table1.json").write_text(json.dumps(t1, indent=1, default=_json) + "\n")

    gen = generalisation(tracks, args.test_fraction, args.primitives, args.seed)
    (out / "generalisation.json").write_text(json.dumps(gen, indent=1, default=_json) + "\n")
    (out / "generalisation.md").write_text(generalisation_markdown(gen))
    log(f"  wrote {out / 'generalisation.md'}")

    sweeps: dict[str, Any] = {}
    if not args.no_sweeps:
        log("p_c sweep")
        pcs = {f"p_c = {pc:g}": {"p_c": pc, "anneal_start": min(0.05, pc)} for pc in PC_VALUES}
        pcs.update({f"i.i.d. residuals, p_c = {pc:g}": {"p_c": pc, "anneal_start": min(0.05, pc),
                                                        "residual_corr": 0.0} for pc in (0.5, 0.01)})
        pcs.update({f"AR(2) noise estimated, p_c = {pc:g}": {"p_c": pc, "anneal_start": min(0.05, pc),
                                                             "residual_corr": "auto"} for pc in (0.5, 0.1)})
        sweeps["p_c"] = sweep(tracks, args.test_fraction, args.primitives, args.seed, pcs)
        log("proposals")
        sweeps["proposals"] = sweep(tracks, args.test_fraction, args.primitives, args.seed, {
            "none (initial segmentation only)": {"proposal": "none"},
            "coarsen (merged-span restarts, default)": {"proposal": "coarsen"},
            "anneal p_c from 0.01": {"proposal": "anneal", "anneal_start": 0.01},
            "coarsen, 6 restarts": {"proposal": "coarsen", "n_init": 6}})
        log("library size M")
        sweeps["M"] = sweep(tracks, args.test_fraction, args.primitives, args.seed,
                            {f"M = {m}": {"n_primitives": m} for m in M_VALUES})
        best_m = max(sweeps["M"], key=lambda r: r["heldout_loglik_per_point"])["n_primitives"]
        bic_m = min(sweeps["M"], key=lambda r: r["bic"])["n_primitives"]
        sweeps["M_chosen"] = {"heldout_loglik": best_m, "bic": bic_m}
        text = "\n".join([
            sweep_markdown("n2 against p_c", sweeps["p_c"],
                           "Probs (default model) learned on the training split with each p_c; below 0.5 each "
                           "active cut costs log(p_c / (1 − p_c)) nats. The i.i.d. rows are the mplib 0.2 model; the "
                           "AR(2) rows estimate the noise (residual_corr='auto')."),
            sweep_markdown("Proposals that escape the pieces optimum", sweeps["proposals"],
                           "Restarts are compared by their log-likelihood at the target p_c."),
            sweep_markdown("Library size M", sweeps["M"],
                           f"Chosen by held-out log-likelihood: M = {best_m}; by BIC on the training split: "
                           f"M = {bic_m} (range includes 26, the paper's size)."),
        ])
        (out / "sweeps.md").write_text(text)
        (out / "sweeps.json").write_text(json.dumps(sweeps, indent=1, default=_json) + "\n")
        log(f"  wrote {out / 'sweeps.md'}")
    config["seconds"] = round(time.perf_counter() - started, 1)
    (out / "config.json").write_text(json.dumps(config, indent=1, default=_json) + "\n")
    log(f"done in {config['seconds']:.0f} s")
    return {"table1": t1, "generalisation": gen, "sweeps": sweeps, "config": config}


def _fraction(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number in (0, 1), got {text!r}") from None
    if not 0.0 < value < 1.0:
        raise argparse.ArgumentTypeError(f"expected a number in (0, 1), got {value}")
    return value


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an int >= 1, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected an int >= 1, got {value}")
    return value


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="results/segmentation",
                   help="output folder [default: results/segmentation]")
    p.add_argument("--seed", type=int, default=0,
                   help="seed of EM, EM-GMM and the train/test split [default: 0]")
    p.add_argument("--primitives", type=_positive_int, default=16,
                   help="library size M = EM-GMM components [default: 16]")
    p.add_argument("--test-fraction", type=_fraction, default=0.25,
                   help="held-out share of each location's tracks [default: 0.25]")
    p.add_argument("--quick", action="store_true",
                   help=f"use a seeded subset of about {QUICK_TRACKS} tracks (all type-1 tracks kept)")
    p.add_argument("--no-sweeps", action="store_true",
                   help="skip the p_c, proposal and library-size sweeps (sweeps.md)")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    res = run(args)
    print(json.dumps({"out": str(args.out), "table1": res["table1"]["rows"],
                      "generalisation": res["generalisation"]["methods"]}, default=_json))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
