"""Cost terms and hard constraints of a candidate edge (a retargeted primitive rolled out in the scene).

All functions take a batch of B edges sampled at a common step ``dt`` with a validity mask (an edge of
duration T is valid on its first ``round(T / dt) + 1`` samples) and return one value per edge. With
``v`` speed [m/s], ``ω`` heading rate [rad/s], ``a`` acceleration [m/s²] and ``j`` its derivative:

============================  ==============================================================  ==========
term                          definition                                                      unit
============================  ==============================================================  ==========
progress deficit              ∫ v_ref(s(t)) dt − (s_end − s_start) along the reference path    m
speed                         ∫ (v − v_ref(s(t)))² dt                                         (m/s)² s
comfort: jerk                 ∫ j² dt                                                         (m/s³)² s
comfort: lateral acceleration ∫ (v ω)² dt                                                     (m/s²)² s
lane centring (node end)      r² to the nearest lane centre, and heading error² to that lane   m², rad²
route (node end)              lateral distance² to the reference path (only with a route)      m²
time-to-collision margin      max over time and vehicles of (TTC_margin − TTC)₊² +             s²
                              (headway − time gap)₊²
log-prior                     −log λ_m − log N(v₀; v_init_mean, v_init_std)                    nat
============================  ==============================================================  ==========

Hard constraints (edges violating them are discarded): |v ω| ≤ max_lat_acc, |ω| / v ≤ max_curvature
(for v > 1 m/s), the centre of the ego within some lane (|r| ≤ width / 2 + offroad_margin, highway-env's
``on_lane`` rule), and no overlap of the ego box with any inflated predicted box.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from planner._collision import boxes_overlap

__all__ = ["integral", "kinematic_terms", "interaction_terms"]

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]


def integral(values: FloatArray, valid: BoolArray, dt: float) -> FloatArray:
    """Rectangle-rule time integral over the valid samples.

    Parameters
    ----------
    values : ndarray of shape (B, n)
        Integrand samples.
    valid : ndarray of bool, shape (B, n)
        Which samples belong to each edge.
    dt : float
        Sample step [s].

    Returns
    -------
    ndarray of shape (B,)
        ``Σ values · dt`` over valid samples.
    """
    return np.asarray(np.sum(np.where(valid, values, 0.0), axis=1) * dt)


def kinematic_terms(traj: FloatArray, yd: FloatArray, valid: BoolArray, dt: float, *, max_lat_acc: float,
                    max_curvature: float) -> tuple[BoolArray, FloatArray, FloatArray, FloatArray]:
    """Feasibility and comfort of edges.

    Parameters
    ----------
    traj : ndarray of shape (B, n, 5)
        ``[t, x, y, theta, v]`` samples.
    yd : ndarray of shape (B, n, 2)
        DMP velocities ``[ω, a]`` [rad/s, m/s²].
    valid : ndarray of bool, shape (B, n)
        Valid samples.
    dt : float
        Sample step [s].
    max_lat_acc : float
        Lateral-acceleration limit [m/s²].
    max_curvature : float
        Curvature limit [1/m].

    Returns
    -------
    feasible : ndarray of bool, shape (B,)
        Within both limits on every valid sample.
    jerk2 : ndarray of shape (B,)
        ∫ j² dt [(m/s³)² s].
    lat2 : ndarray of shape (B,)
        ∫ (v ω)² dt [(m/s²)² s].
    lat_acc : ndarray of shape (B, n)
        Lateral acceleration v ω [m/s²].
    """
    v = traj[..., 4]
    omega = yd[..., 0]
    lat_acc = v * omega
    curvature = np.where(v > 1.0, np.abs(omega) / np.maximum(v, 1.0), 0.0)
    bad = (np.abs(lat_acc) > max_lat_acc) | (curvature > max_curvature)
    feasible = ~np.any(bad & valid, axis=1)
    # acceleration of the speed actually driven (v is clipped at 0 by to_kinematic)
    acc = np.gradient(v, dt, axis=1) if v.shape[1] > 1 else np.zeros_like(v)
    jerk = np.gradient(acc, dt, axis=1) if v.shape[1] > 2 else np.zeros_like(v)
    return feasible, integral(jerk**2, valid, dt), integral(lat_acc**2, valid, dt), lat_acc


def interaction_terms(traj: FloatArray, valid: BoolArray, k_index: NDArray[np.intp], pred_xy: FloatArray,
                      pred_heading: FloatArray, pred_speed: FloatArray, pred_half: FloatArray,
                      ego_half: FloatArray, exempt: BoolArray, *, margin_long: float, margin_lat: float,
                      margin_growth: float, dt: float, ttc_margin_s: float, headway_s: float,
                      stride: int = 2) -> tuple[BoolArray, FloatArray, FloatArray]:
    """Collision and time-to-collision margin of edges against predicted road users.

    Parameters
    ----------
    traj : ndarray of shape (B, n, 5)
        Edge samples ``[t, x, y, theta, v]``.
    valid : ndarray of bool, shape (B, n)
        Valid samples.
    k_index : ndarray of int, shape (B, n)
        Index of each sample's time in the prediction grid.
    pred_xy : ndarray of shape (N, K, 2)
        Predicted positions [m].
    pred_heading : ndarray of shape (N, K)
        Predicted headings [rad].
    pred_speed : ndarray of shape (N,)
        Predicted speeds [m/s].
    pred_half : ndarray of shape (N, 2)
        Half-length and half-width of the road users [m].
    ego_half : ndarray of shape (2,)
        Half-length and half-width of the ego [m].
    exempt : ndarray of bool, shape (B, N, n)
        Pairs not checked (followers in the ego's lane that will brake for it), or None-like all-False.
    margin_long, margin_lat : float
        Inflation of the other boxes [m].
    margin_growth : float
        Extra longitudinal inflation per second of prediction time [m/s].
    dt : float
        Prediction grid step [s].
    ttc_margin_s, headway_s : float
        Thresholds of the TTC cost [s].
    stride : int
        Check every ``stride``-th sample (the last valid sample is always checked).

    Returns
    -------
    collides : ndarray of bool, shape (B,)
        Some checked sample overlaps an inflated predicted box.
    ttc_cost : ndarray of shape (B,)
        Worst (TTC margin − TTC)₊² + (headway − time gap)₊² over time and road users [s²].
    min_ttc : ndarray of shape (B,)
        Smallest time-to-collision [s] (inf when nobody is closing in).
    """
    b, n = valid.shape
    if pred_xy.shape[0] > 0:
        # coarse pre-filter: road users that come near any edge at a few common samples
        probe = np.unique(np.linspace(0, n - 1, 5).round().astype(np.intp))
        e_xy = traj[:, probe, 1:3]  # (B, p, 2)
        o_xy0 = pred_xy[:, k_index[:, probe]]  # (N, B, p, 2)
        gap = np.sqrt(np.sum((o_xy0 - e_xy[None]) ** 2, axis=-1))
        step = (np.max(np.diff(probe)) if probe.shape[0] > 1 else 1) * dt
        v_ego = float(np.max(traj[..., 4]))
        v_max = v_ego + float(np.max(pred_speed))
        # per road user: the TTC term needs gap < ttc_margin * closing speed, the headway term
        # gap < headway * follower speed; closing speed along the ego's heading is bounded per sample
        o_h0 = pred_heading[:, k_index[:, probe]]  # (N, B, p)
        along = pred_speed[:, None, None] * np.cos(o_h0 - traj[None, :, probe, 3])
        closing = np.max(np.abs(traj[None, :, probe, 4] - along), axis=(1, 2))  # (N,)
        slack = float(np.hypot(*ego_half)) + float(np.max(np.hypot(*pred_half.T))) + margin_long \
            + margin_growth * float(np.max(k_index)) * dt + 0.5 * v_max * step \
            + ttc_margin_s * (closing + 0.5 * v_max * step / max(ttc_margin_s, 1e-9)) \
            + headway_s * max(v_ego, float(np.max(pred_speed)))
        near = np.any(gap <= slack[:, None, None], axis=(1, 2))
        if not np.all(near):
            keep = np.flatnonzero(near)
            pred_xy, pred_heading = pred_xy[keep], pred_heading[keep]
            pred_speed, pred_half, exempt = pred_speed[keep], pred_half[keep], exempt[:, keep]
    n_other = pred_xy.shape[0]
    if n_other == 0:
        return np.zeros(b, dtype=bool), np.zeros(b), np.full(b, np.inf)
    cols = np.arange(0, n, stride)
    last = np.sum(valid, axis=1) - 1
    sub = traj[:, cols]  # (B, n', 5)
    sub_valid = valid[:, cols].copy()
    kk = k_index[:, cols]
    ex = exempt[:, :, cols]
    # always include each edge's last sample (the node the next edge starts from)
    rows = np.arange(b)
    sub = np.concatenate([sub, traj[rows, last][:, None]], axis=1)
    sub_valid = np.concatenate([sub_valid, np.ones((b, 1), dtype=bool)], axis=1)
    kk = np.concatenate([kk, k_index[rows, last][:, None]], axis=1)
    ex = np.concatenate([ex, exempt[rows, :, last][:, :, None]], axis=2)
    ex_xy = sub[..., 1:3][:, None]  # (B, 1, n', 2)
    ex_h = sub[..., 3][:, None]
    ex_v = sub[..., 4][:, None]
    o_xy = pred_xy[:, kk].transpose(1, 0, 2, 3)  # (B, N, n', 2)
    o_h = pred_heading[:, kk].transpose(1, 0, 2)  # (B, N, n')
    t_abs = kk[:, None, :] * dt  # (B, 1, n')
    half_l = pred_half[None, :, None, 0] + margin_long + margin_growth * t_abs
    half_w = np.broadcast_to(pred_half[None, :, None, 1] + margin_lat, half_l.shape)
    d = o_xy - ex_xy
    dist2 = np.sum(d**2, axis=-1)
    reach = np.hypot(half_l, half_w) + float(np.hypot(*ego_half))
    close = (dist2 <= reach**2) & sub_valid[:, None, :] & ~ex
    collides = np.zeros(b, dtype=bool)
    if np.any(close):
        ib, io, it = np.nonzero(close)
        hit = boxes_overlap(ex_xy[ib, 0, it], ex_h[ib, 0, it], ego_half[None, :],
                            o_xy[ib, io, it], o_h[ib, io, it],
                            np.stack([half_l[ib, io, it], half_w[ib, io, it]], axis=-1))
        collides[ib[hit]] = True
    # time-to-collision and time gap in the ego frame, for road users in the ego's path
    c, s = np.cos(ex_h), np.sin(ex_h)
    lon = d[..., 0] * c + d[..., 1] * s
    lat = -d[..., 0] * s + d[..., 1] * c
    in_path = np.abs(lat) < ego_half[1] + pred_half[None, :, None, 1] + margin_lat
    gap = np.abs(lon) - ego_half[0] - pred_half[None, :, None, 0]
    relevant = in_path & sub_valid[:, None, :] & ~ex & (gap > -1e3)
    # the terms below only exist on the few (edge, road user, sample) triples in the ego's path: evaluate
    # them there and reduce per edge
    ib, io, it = np.nonzero(relevant)
    ttc_min = np.full(b, np.inf)
    pen_max = np.zeros(b)
    if ib.size:
        lon_r = lon[ib, io, it]
        ev = ex_v[ib, 0, it]
        v_other_along = pred_speed[io] * np.cos(o_h[ib, io, it] - ex_h[ib, 0, it])
        closing = np.where(lon_r >= 0, ev - v_other_along, v_other_along - ev)
        gap_pos = np.maximum(gap[ib, io, it], 0.05)
        ttc = np.where(closing > 1e-3, gap_pos / np.maximum(closing, 1e-3), np.inf)
        follower_speed = np.where(lon_r >= 0, ev, v_other_along)  # who is behind keeps the time gap
        time_gap = gap_pos / np.maximum(follower_speed, 1.0)
        pen = np.maximum(ttc_margin_s - ttc, 0.0) ** 2 + np.maximum(headway_s - time_gap, 0.0) ** 2
        np.minimum.at(ttc_min, ib, ttc)
        np.maximum.at(pen_max, ib, pen)
    return collides, pen_max, ttc_min
