"""Oracle of the planner's interaction check: mplib 0.5's array implementation.

``planner._costs.interaction_terms`` now runs its per-triple terms in a compiled kernel that performs the same
floating-point operations in the same order; ``tests/test_planner_safety.py`` checks that both give the same
results on random scenes. ``bounds="0.6"`` (the default) uses mplib 0.6's speed bounds of the road-user
pre-filter and the RSS pre-selection (:func:`planner._costs._rss_reach`: they include the ego's acceleration
during its response time and add the follower's distance); ``bounds="0.5"`` is mplib 0.5 verbatim.
"""
# ruff: noqa

from __future__ import annotations

import numpy as np

from planner._collision import boxes_overlap
from planner._safety import rss_safe_distance, stopping_distance


def interaction_terms_arrays(traj: FloatArray, valid: BoolArray, k_index: NDArray[np.intp], pred_xy: FloatArray,
                      pred_heading: FloatArray, pred_speed: FloatArray, pred_half: FloatArray,
                      ego_half: FloatArray, exempt: BoolArray, *, margin_long: float, margin_lat: float,
                      margin_growth: float, dt: float, ttc_margin_s: float, headway_s: float,
                      stride: int = 2, pred_speed_t: FloatArray | None = None,
                      pred_crashed: BoolArray | None = None, rss: RSSParams | None = None,
                      rss_allow: FloatArray | None = None, bounds: str = "0.6", margin_pass: float = 0.0,
                      margin_pass_ramp_s: float = 1.0) -> tuple[BoolArray, FloatArray, FloatArray]:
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
    pred_speed_t : ndarray of shape (N, K), optional
        Predicted speeds over time [m/s] (default: ``pred_speed`` at every time).
    pred_crashed : ndarray of bool, shape (N,), optional
        Crashed road users (they stop within ``v · 1 s``, see :mod:`planner._safety`).
    rss : RSSParams, optional
        Also reject edges that violate the RSS safe longitudinal distance (:mod:`planner._safety`) at
        some checked sample, to a leader or to a new follower.
    rss_allow : ndarray of shape (N,), optional
        Per road user, the RSS deficit a follower may keep (:func:`follower_deficits`: the deficit it had at
        the decision); leaders get none.

    Returns
    -------
    collides : ndarray of bool, shape (B,)
        Some checked sample overlaps an inflated predicted box (or violates RSS, with ``rss``).
    ttc_cost : ndarray of shape (B,)
        Worst (TTC margin − TTC)₊² + (headway − time gap)₊² over time and road users [s²].
    min_ttc : ndarray of shape (B,)
        Smallest time-to-collision [s] (inf when nobody is closing in).
    """
    b, n = valid.shape
    v_all0 = traj[..., 4]
    acc0 = np.zeros_like(v_all0)
    if v_all0.shape[1] > 1:
        acc0[:, :-1] = np.diff(v_all0, axis=1) / dt
        acc0[:, -1] = acc0[:, -2]
        acc0 = np.where(valid, acc0, 0.0)
    a_up = max(float(np.max(acc0, initial=0.0)), 0.0)
    v_o_max = float(np.max(pred_speed_t)) if pred_speed_t is not None and pred_speed_t.size else \
        float(np.max(pred_speed, initial=0.0))
    new_bounds = bounds == "0.6"
    if pred_xy.shape[0] > 0:
        # coarse pre-filter: road users that come near any edge at a few common samples
        probe = np.unique(np.linspace(0, n - 1, 5).round().astype(np.intp))
        e_xy = traj[:, probe, 1:3]  # (B, p, 2)
        o_xy0 = pred_xy[:, k_index[:, probe]]  # (N, B, p, 2)
        g_xy = o_xy0 - e_xy[None]
        gap = np.sqrt(g_xy[..., 0] ** 2 + g_xy[..., 1] ** 2)
        step = (np.max(np.diff(probe)) if probe.shape[0] > 1 else 1) * dt
        v_ego = float(np.max(traj[..., 4]))
        v_max = v_ego + (v_o_max if new_bounds else float(np.max(pred_speed)))
        # per road user: the TTC term needs gap < ttc_margin * closing speed, the headway term
        # gap < headway * follower speed; closing speed along the ego's heading is bounded per sample
        o_h0 = pred_heading[:, k_index[:, probe]]  # (N, B, p)
        along = pred_speed[:, None, None] * np.cos(o_h0 - traj[None, :, probe, 3])
        closing = np.max(np.abs(traj[None, :, probe, 4] - along), axis=(1, 2))  # (N,)
        slack = float(np.hypot(*ego_half)) + float(np.max(np.hypot(*pred_half.T))) + margin_long \
            + margin_growth * float(np.max(k_index)) * dt + margin_pass * v_ego + 0.5 * v_max * step \
            + ttc_margin_s * (closing + 0.5 * v_max * step / max(ttc_margin_s, 1e-9)) \
            + headway_s * max(v_ego, v_o_max if new_bounds else float(np.max(pred_speed)))
        if rss is not None and new_bounds:
            slack = slack + _reach(v_ego, a_up, v_o_max, rss)
        elif rss is not None:  # a leader standing still must be seen from the ego's RSS distance
            slack = slack + rss.response_s * v_ego + v_ego * v_ego / (2.0 * rss.ego_brake) + rss.min_gap
        near = np.any(gap <= slack[:, None, None], axis=(1, 2))
        if not np.all(near):
            keep = np.flatnonzero(near)
            pred_xy, pred_heading = pred_xy[keep], pred_heading[keep]
            pred_speed, pred_half, exempt = pred_speed[keep], pred_half[keep], exempt[:, keep]
            if pred_speed_t is not None:
                pred_speed_t = pred_speed_t[keep]
            if pred_crashed is not None:
                pred_crashed = pred_crashed[keep]
            if rss_allow is not None:
                rss_allow = rss_allow[keep]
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
    # the ego's acceleration at each checked sample (forward difference of the plan's speed)
    v_all = traj[..., 4]
    acc_all = np.zeros_like(v_all)
    if v_all.shape[1] > 1:
        acc_all[:, :-1] = np.diff(v_all, axis=1) / dt
        acc_all[:, -1] = acc_all[:, -2]
        acc_all = np.where(valid, acc_all, 0.0)
    ex_a = np.concatenate([acc_all[:, cols], acc_all[rows, np.maximum(last - 1, 0)][:, None]], axis=1)
    o_xy = pred_xy[:, kk].transpose(1, 0, 2, 3)  # (B, N, n', 2)
    o_h = pred_heading[:, kk].transpose(1, 0, 2)  # (B, N, n')
    t_abs = kk[:, None, :] * dt  # (B, 1, n')
    # inflated by the relative motion over half the time between checked samples where that exceeds the margin
    v_o_t = (pred_speed_t if pred_speed_t is not None else np.repeat(pred_speed[:, None], pred_xy.shape[1], axis=1))
    v_o_t = v_o_t[:, kk].transpose(1, 0, 2)  # (B, N, n')
    vrx = v_o_t * np.cos(o_h) - ex_v * np.cos(ex_h)
    vry = v_o_t * np.sin(o_h) - ex_v * np.sin(ex_h)
    sweep = 0.5 * stride * dt
    half_l = pred_half[None, :, None, 0] + np.maximum(
        margin_long + margin_growth * t_abs, sweep * np.abs(vrx * np.cos(o_h) + vry * np.sin(o_h)))
    half_w = pred_half[None, :, None, 1] + np.maximum(
        margin_lat, sweep * np.abs(-vrx * np.sin(o_h) + vry * np.cos(o_h)))
    # passing a road user that drives the same way, the ego keeps a lateral margin that grows with the speed
    # difference, ramped in over the first margin_pass_ramp_s of the prediction
    c12 = np.cos(o_h - ex_h)
    dv = ex_v * c12 - v_o_t
    passing = (c12 > 0.9) & (dv > 0.0) & (margin_pass > 0.0)
    half_w = np.where(passing, np.maximum(half_w, pred_half[None, :, None, 1] + margin_lat + margin_pass * dv
                                          * np.minimum(t_abs / margin_pass_ramp_s, 1.0)), half_w)
    d = o_xy - ex_xy
    dist2 = d[..., 0] ** 2 + d[..., 1] ** 2
    reach = np.hypot(half_l, half_w) + float(np.hypot(*ego_half))
    close = (dist2 <= reach**2) & sub_valid[:, None, :] & ~ex
    collides = np.zeros(b, dtype=bool)
    if np.any(close):
        ib, io, it = np.nonzero(close)
        hit = boxes_overlap(ex_xy[ib, 0, it], ex_h[ib, 0, it], ego_half[None, :],
                            o_xy[ib, io, it], o_h[ib, io, it],
                            np.stack([half_l[ib, io, it], half_w[ib, io, it]], axis=-1))
        collides[ib[hit]] = True
    if rss is not None:
        collides |= rss_violations_arrays(d, o_h, ex_h, ex_v, ex_a, kk, sub_valid, ex, pred_speed, pred_speed_t,
                                    pred_half, ego_half, pred_crashed, margin_lat, rss, rss_allow, dt,
                                    dist2=dist2, pred_heading=pred_heading,
                                    a_up=a_up if new_bounds else None, v_o_all=v_o_max)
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
        cos_rel = np.cos(o_h[ib, io, it] - ex_h[ib, 0, it])
        v_o = pred_speed[io] if pred_speed_t is None else pred_speed_t[io, kk[ib, it]]
        v_other_along = v_o * cos_rel

        closing = np.where(lon_r >= 0, ev - v_other_along, v_other_along - ev)
        gap_pos = np.maximum(gap[ib, io, it], 0.05)
        ttc = np.where(closing > 1e-3, gap_pos / np.maximum(closing, 1e-3), np.inf)
        follower_speed = np.where(lon_r >= 0, ev, v_other_along)  # who is behind keeps the time gap
        time_gap = gap_pos / np.maximum(follower_speed, 1.0)
        pen = np.maximum(ttc_margin_s - ttc, 0.0) ** 2 + np.maximum(headway_s - time_gap, 0.0) ** 2
        np.minimum.at(ttc_min, ib, ttc)
        np.maximum.at(pen_max, ib, pen)
    return collides, pen_max, ttc_min


def rss_violations_arrays(d: FloatArray, o_h: FloatArray, ex_h: FloatArray, ex_v: FloatArray, ex_a: FloatArray,
                    kk: NDArray[np.intp], sub_valid: BoolArray, ex: BoolArray, pred_speed: FloatArray,
                    pred_speed_t: FloatArray | None, pred_half: FloatArray, ego_half: FloatArray,
                    pred_crashed: BoolArray | None, margin_lat: float, rss: RSSParams,
                    allow: FloatArray | None, dt: float, *, dist2: FloatArray, pred_heading: FloatArray,
                    a_up: float | None = None, v_o_all: float = 0.0) -> BoolArray:
    """Edges (B,) that break the RSS safe distance at some checked sample (see :mod:`planner._safety`).

    Longitudinal and lateral positions are measured in each road user's own frame (its heading is its lane's
    heading, up to its own lane change), not the ego's: during a lane change the ego's heading is tilted, and in
    the ego's frame a vehicle far ahead in the next lane would look like a leader. The ego's box projects onto
    that frame with its tilt. ``dist2`` is the squared length of ``d``; ``pred_heading`` the road users' headings
    on the prediction grid (``o_h`` is gathered from it), whose cos / sin are taken once and gathered.
    """
    b = d.shape[0]
    out = np.zeros(b, dtype=bool)
    # cheap pre-selection: within reach of the largest RSS distance of the scene, on valid, checked pairs
    v_max = float(np.max(ex_v)) if ex_v.size else 0.0
    v_o_max = float(np.max(pred_speed_t)) if pred_speed_t is not None and pred_speed_t.size else \
        float(np.max(pred_speed, initial=0.0))
    if a_up is not None:  # bounds over every road user, before the pre-filter
        reach = _reach(v_max, a_up, v_o_all, rss) + float(np.hypot(*ego_half)) \
            + float(np.max(pred_half[:, 0], initial=0.0)) + 5.0
    else:
        reach = max(v_max * rss.response_s + v_max * v_max / (2.0 * rss.ego_brake),
                    v_o_max * rss.follower_response_s + v_o_max * v_o_max / (2.0 * rss.follower_brake)) \
            + rss.min_gap + float(np.hypot(*ego_half)) + float(np.max(pred_half[:, 0], initial=0.0)) + 5.0
    ib, io, it = np.nonzero((dist2 <= reach * reach) & sub_valid[:, None, :] & ~ex)
    if ib.size == 0:
        return out
    oh = o_h[ib, io, it]
    kq = kk[ib, it]  # cos / sin on the (N, K) grid, then gathered: the triples repeat them
    co, so = np.cos(pred_heading)[io, kq], np.sin(pred_heading)[io, kq]
    dx, dy = d[ib, io, it, 0], d[ib, io, it, 1]
    lon_all = -(dx * co + dy * so)  # ego centre ahead (> 0) or behind (< 0) the road user's, along its heading
    lat_o = -(-dx * so + dy * co)
    rel = ex_h[ib, 0, it] - oh
    cos_rel_all = np.cos(rel)
    ac_all, asn_all = np.abs(cos_rel_all), np.abs(np.sin(rel))
    lat_ext = ego_half[1] * ac_all + ego_half[0] * asn_all
    overlap = np.abs(lat_o) < lat_ext + pred_half[io, 1] + margin_lat
    if rss.oncoming:
        # oncoming traffic in the ego's lane (two-way-v0's overtaking lane is the other carriageway's lane),
        # approaching (the ego is ahead of it along its heading): both must be able to stop before meeting
        onc = overlap & (cos_rel_all < -0.5) & (lon_all > 0.0)
        if np.any(onc):
            jb, jo, jt = ib[onc], io[onc], it[onc]
            ext = ego_half[0] * ac_all[onc] + ego_half[1] * asn_all[onc]
            gap_o = lon_all[onc] - ext - pred_half[jo, 0]
            v_e_o = ex_v[jb, 0, jt] * ac_all[onc]
            v_on = pred_speed[jo] if pred_speed_t is None else pred_speed_t[jo, kk[jb, jt]]
            need = rss_safe_distance(v_e_o, ex_a[jb, jt], np.zeros_like(v_e_o), response_s=rss.response_s,
                                     rear_brake=rss.ego_brake, min_gap=rss.min_gap) \
                + rss_safe_distance(v_on, np.zeros_like(v_on), np.zeros_like(v_on),
                                    response_s=rss.follower_response_s, rear_brake=rss.follower_brake,
                                    min_gap=0.0)
            out[jb[gap_o < need]] = True
    keep = (cos_rel_all > 0.5) & overlap
    if not np.any(keep):
        return out
    ib, io, it = ib[keep], io[keep], it[keep]
    ac, asn, cos_rel = ac_all[keep], asn_all[keep], cos_rel_all[keep]
    lon_ext = ego_half[0] * ac + ego_half[1] * asn
    lon_r = lon_all[keep]
    gap = np.abs(lon_r) - lon_ext - pred_half[io, 0]
    v_e = ex_v[ib, 0, it] * cos_rel
    v_o = pred_speed[io] if pred_speed_t is None else pred_speed_t[io, kk[ib, it]]
    crashed = pred_crashed[io] if pred_crashed is not None else None
    # the road user ahead of the ego: the ego follows its plan for response_s, then brakes at ego_brake
    d_lead = rss_safe_distance(v_e, ex_a[ib, it], stopping_distance(v_o, rss.other_brake, crashed),
                               response_s=rss.response_s, rear_brake=rss.ego_brake, min_gap=rss.min_gap)
    # a new follower: it responds after follower_response_s, while the ego may brake at its strongest
    d_follow = rss_safe_distance(v_o, np.zeros_like(v_o), stopping_distance(v_e, rss.ego_max_brake),
                                 response_s=rss.follower_response_s, rear_brake=rss.follower_brake,
                                 min_gap=rss.min_gap)
    # a follower already too close at the decision (the ego straddles its lane, or it closes in fast): the
    # proper response is to leave its lane (braking would make it worse), so its deficit at the decision is
    # tolerated, shrinking linearly to zero over rss.follower_exit_s
    if allow is not None:
        t = kk[ib, it] * dt
        fade = np.clip(1.0 - t / rss.follower_exit_s, 0.0, 1.0)
        allowance = np.where(lon_r < 0.0, 0.0, allow[io] * fade + 1e-6)
    else:
        allowance = np.zeros(ib.shape[0])
    unsafe = np.where(lon_r < 0.0, d_lead, d_follow) - gap > allowance
    out[ib[unsafe]] = True
    return out


def _reach(v_ego, a_up, v_other, rss):
    """mplib 0.6's bound of every RSS distance (a copy of planner._costs._rss_reach)."""
    rho = rss.response_s
    v_end = v_ego + a_up * rho
    ego = v_ego * rho + 0.5 * a_up * rho * rho + v_end * v_end / (2.0 * rss.ego_brake)
    other = v_other * rss.follower_response_s + v_other * v_other / (2.0 * rss.follower_brake)
    return ego + other + rss.min_gap
