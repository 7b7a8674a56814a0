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
``on_lane`` rule), and no overlap of the ego box with any inflated predicted box (wider, across, for a road user the
ego passes: ``margin_pass`` in :func:`interaction_terms`).
"""

from __future__ import annotations

import functools
import math

import numba
import numpy as np
from numpy.typing import NDArray

from planner._safety import (
    RSSParams,
    rss_safe_distance,
    rss_safe_distance_one,
    stopping_distance,
    stopping_distance_one,
)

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


def _gradient(f: FloatArray, dt: float) -> FloatArray:
    """``np.gradient(f, dt, axis=1)`` (central differences, one-sided at the ends) without its per-call overhead."""
    out = np.empty_like(f)
    out[:, 1:-1] = (f[:, 2:] - f[:, :-2]) / (2.0 * dt)
    out[:, 0] = (f[:, 1] - f[:, 0]) / dt
    out[:, -1] = (f[:, -1] - f[:, -2]) / dt
    return out


def kinematic_terms(traj: FloatArray, yd: FloatArray, valid: BoolArray, dt: float, *, max_lat_acc: float,
                    max_curvature: float, max_accel: float = np.inf, max_brake: float = np.inf
                    ) -> tuple[BoolArray, FloatArray, FloatArray, FloatArray]:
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
    max_accel, max_brake : float
        Limits of the longitudinal acceleration between consecutive samples, ``-max_brake ≤ Δv / dt ≤
        max_accel`` [m/s²] (the vehicle model's; the driver interpolates plans linearly, so frame-to-frame
        acceleration stays within them).

    Returns
    -------
    feasible : ndarray of bool, shape (B,)
        Within all limits on every valid sample.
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
    if v.shape[1] > 1 and (np.isfinite(max_accel) or np.isfinite(max_brake)):
        dv = np.diff(v, axis=1) / dt
        pair = valid[:, 1:] & valid[:, :-1]
        tol = 1e-6  # [m/s^2] rounding
        feasible &= ~np.any(pair & ((dv > max_accel + tol) | (dv < -max_brake - tol)), axis=1)
    # acceleration of the speed actually driven (v is clipped at 0 by to_kinematic)
    acc = _gradient(v, dt) if v.shape[1] > 1 else np.zeros_like(v)
    jerk = _gradient(acc, dt) if v.shape[1] > 2 else np.zeros_like(v)
    return feasible, integral(jerk**2, valid, dt), integral(lat_acc**2, valid, dt), lat_acc


def interaction_terms(traj: FloatArray, valid: BoolArray, k_index: NDArray[np.intp], pred_xy: FloatArray,
                      pred_heading: FloatArray, pred_speed: FloatArray, pred_half: FloatArray,
                      ego_half: FloatArray, exempt: BoolArray, *, margin_long: float, margin_lat: float,
                      margin_growth: float, dt: float, ttc_margin_s: float, headway_s: float,
                      stride: int = 2, pred_speed_t: FloatArray | None = None,
                      pred_crashed: BoolArray | None = None, rss: RSSParams | None = None,
                      rss_allow: FloatArray | None = None, rows: NDArray[np.intp] | None = None,
                      pred_frame: FloatArray | None = None, margin_pass: float = 0.0,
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
        Inflation of the other boxes [m]. Where the relative motion over half the time between two checked samples
        is larger, along or across a road user's heading, that is its inflation instead, so that no contact of the
        boxes in straight-line motion falls between checked samples (mplib 0.6.13).
    margin_growth : float
        Extra longitudinal inflation per second of prediction time [m/s].
    margin_pass, margin_pass_ramp_s : float
        Passing margin [s] and its ramp [s] (mplib 0.6.24). Where the ego passes a road user driving its way
        (headings within 26°, ``cos > 0.9``) at ``Δv = v cos − v_o > 0``, that road user's lateral inflation is at
        least ``margin_lat + margin_pass · Δv · min(t / margin_pass_ramp_s, 1)``: 0.1 s gives 1.8 m at 15 m/s,
        within the 2 m between two 2 m-wide cars centred in 4 m lanes up to 17 m/s. The ramp leaves an ego that is
        already close at the decision the plain margin to move away with. A car in a slow queue beside a fast lane
        can be pushed out of it by a crash within the queue, or move over, faster than an ego passing at 0.3 m can
        answer (exit-v0 ``lanes_count`` 3, unseen 14712 and 19136). 0 turns it off (mplib 0.6.23's check).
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
    pred_frame : ndarray of shape (N, K), optional
        Direction of the lane each road user drives along [rad] (``Prediction.frame``): the frame of the RSS
        check, in which the road user's box, turned by ``pred_heading − pred_frame``, is measured. Default: the
        headings. A car changing lanes points up to 0.3 rad off its lane at speed (0.7 rad at 8 m/s); taken as
        its lane, its heading swung its lane across the ego's behind it.
    rows : ndarray of int, optional
        Compute the terms of these edges only (``exempt`` then has one row per entry). The road-user pre-filter
        and the RSS pre-selection still see every edge, so each of these edges gets the result it gets when all
        are checked: both bounds are taken over the whole batch.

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
    c = np.ascontiguousarray  # the kernels' arguments in one memory layout, so one compiled specialisation each
    # the ego's acceleration at each sample (forward difference of the plan's speed)
    v_all = traj[..., 4]
    acc_all = np.zeros_like(v_all)
    if v_all.shape[1] > 1:
        acc_all[:, :-1] = np.diff(v_all, axis=1) / dt
        acc_all[:, -1] = acc_all[:, -2]
        acc_all = np.where(valid, acc_all, 0.0)
    # bounds over the batch: the ego's largest acceleration, the road users' largest predicted speed
    a_up = max(float(np.max(acc_all, initial=0.0)), 0.0)
    v_o_max = float(np.max(pred_speed_t)) if pred_speed_t is not None and pred_speed_t.size else \
        float(np.max(pred_speed, initial=0.0))
    if pred_xy.shape[0] > 0:
        # coarse pre-filter: road users that come near any edge at a few common samples
        probe = _probe_columns(n)
        # per road user: the smallest distance to any edge at the probes, and the largest closing speed along
        # the ego's heading (the TTC term needs gap < ttc_margin * closing speed, the headway term
        # gap < headway * follower speed)
        closing, gap_min = _prefilter_kernel(c(traj), c(k_index), probe, c(pred_xy), c(pred_heading),
                                             c(pred_speed, dtype=np.float64))
        step = (np.max(np.diff(probe)) if probe.shape[0] > 1 else 1) * dt
        v_ego = float(np.max(traj[..., 4]))
        v_max = v_ego + v_o_max
        slack = float(np.hypot(*ego_half)) + float(np.max(np.hypot(*pred_half.T))) + margin_long \
            + margin_growth * float(np.max(k_index)) * dt + margin_pass * v_ego + 0.5 * v_max * step \
            + ttc_margin_s * (closing + 0.5 * v_max * step / max(ttc_margin_s, 1e-9)) \
            + headway_s * max(v_ego, v_o_max)
        if rss is not None:  # every road user within an RSS distance of the scene must be seen
            slack = slack + _rss_reach(v_ego, a_up, v_o_max, rss)
        near = gap_min <= slack
        if not np.all(near):
            keep = np.flatnonzero(near)
            pred_xy, pred_heading = pred_xy[keep], pred_heading[keep]
            pred_speed, pred_half, exempt = pred_speed[keep], pred_half[keep], exempt[:, keep]
            if pred_frame is not None:
                pred_frame = pred_frame[keep]
            if pred_speed_t is not None:
                pred_speed_t = pred_speed_t[keep]
            if pred_crashed is not None:
                pred_crashed = pred_crashed[keep]
            if rss_allow is not None:
                rss_allow = rss_allow[keep]
    n_other = pred_xy.shape[0]
    n_out = b if rows is None else rows.shape[0]
    if n_other == 0:
        return np.zeros(n_out, dtype=bool), np.zeros(n_out), np.full(n_out, np.inf)
    cols = np.arange(0, n, stride)
    last = np.sum(valid, axis=1) - 1
    every = np.arange(b)
    # the checked samples, each edge's last one always included (the node the next edge starts from)
    sub = np.concatenate([traj[:, cols], traj[every, last][:, None]], axis=1)  # (B, n', 5)
    ex_v = sub[..., 4]
    if rows is not None:
        sub, last, traj, valid, k_index = sub[rows], last[rows], traj[rows], valid[rows], k_index[rows]
    out_rows = np.arange(n_out)
    sub_valid = np.concatenate([valid[:, cols], np.ones((n_out, 1), dtype=bool)], axis=1)
    kk = np.concatenate([k_index[:, cols], k_index[out_rows, last][:, None]], axis=1)
    ex = np.concatenate([exempt[:, :, cols], exempt[out_rows, :, last][:, :, None]], axis=2)
    if rows is not None:
        acc_all = acc_all[rows]
    ex_a = np.concatenate([acc_all[:, cols], acc_all[out_rows, np.maximum(last - 1, 0)][:, None]], axis=1)
    if rss is not None:  # cheap pre-selection: within reach of the largest RSS distance of the scene
        v_max = float(np.max(ex_v)) if ex_v.size else 0.0
        rss_reach = _rss_reach(v_max, a_up, v_o_max, rss) + float(np.hypot(*ego_half)) \
            + float(np.max(pred_half[:, 0], initial=0.0)) + 5.0
        params = np.array([rss.response_s, rss.ego_brake, rss.other_brake, rss.follower_response_s,
                           rss.follower_brake, rss.ego_max_brake, rss.min_gap, rss.follower_exit_s, rss_reach])
    else:
        params = np.zeros(0)
    speed_t = pred_speed_t if pred_speed_t is not None else np.repeat(pred_speed[:, None], pred_xy.shape[1], axis=1)
    crashed = pred_crashed if pred_crashed is not None else np.zeros(n_other, dtype=bool)
    allow = rss_allow if rss_allow is not None else np.zeros(n_other)
    frame = pred_frame if pred_frame is not None else pred_heading
    return _interaction_kernel(
        c(sub), c(sub_valid), c(kk), c(ex), c(ex_a), c(pred_xy), c(pred_heading), c(frame), c(speed_t), c(crashed),
        c(allow),
        rss_allow is not None, c(pred_half), c(ego_half), float(np.hypot(*ego_half)), margin_long, margin_lat,
        margin_growth, params, rss is not None and rss.oncoming, dt, ttc_margin_s, headway_s, 0.5 * stride * dt,
        margin_pass, margin_pass_ramp_s)


@functools.lru_cache(maxsize=64)
def _probe_columns(n: int) -> NDArray[np.intp]:
    """Return the few samples (of ``n``) at which the road-user pre-filter of :func:`interaction_terms` looks."""
    probe = np.unique(np.linspace(0, n - 1, 5).round().astype(np.intp))
    probe.setflags(write=False)
    return probe


def _rss_reach(v_ego: float, a_up: float, v_other: float, rss: RSSParams) -> float:
    """Upper bound [m] of every RSS distance of a scene (bumper to bumper), from its speed and acceleration bounds.

    The ego accelerates by at most ``a_up`` during its response time, so it covers at most
    ``v ρ + a_up ρ² / 2`` and then brakes from ``v + a_up ρ``; a follower (or an oncoming road user) at up to
    ``v_other`` adds its own response and braking distance: the sum bounds the leader, the follower and the
    oncoming checks of :mod:`planner._safety` alike. (mplib 0.5 took the larger of the two terms and left out the
    acceleration, which was not a bound: an edge accelerating at 5 m/s² to 25 m/s with a standing car 80 m ahead,
    where RSS needs 84.3 m, went unchecked.)
    """
    rho = rss.response_s
    v_end = v_ego + a_up * rho
    ego = v_ego * rho + 0.5 * a_up * rho * rho + v_end * v_end / (2.0 * rss.ego_brake)
    other = v_other * rss.follower_response_s + v_other * v_other / (2.0 * rss.follower_brake)
    return ego + other + rss.min_gap


_WARM = False


def warm_up_kernels() -> None:
    """Compile (first run) or load from numba's on-disk cache the planner's kernels, once per process.

    :class:`planner.PrimitivePlanner` calls it when it is built, so that the first plan does not carry the
    one-time cost (about 0.6 s from the cache, a few seconds when the kernels compile).
    """
    global _WARM
    if _WARM:
        return
    from planner._prediction import IDM_DEFAULTS, IDM_STEP, _integrate_idm, _lane_controller
    from planner._road import _project, nearest_lane, on_closest_lane, stays_on_closest
    from planner._rollout import _superpose_kinematic

    one = np.zeros((2, 1, 3, 2))
    _superpose_kinematic(one, one, one, np.zeros(1, dtype=np.intp), np.zeros((1, 2)), np.ones((1, 2)), np.zeros((1, 2)),
                         3, 0.1, np.zeros(1), np.zeros(1), np.zeros(1), np.ones(1), 70.0)

    table = np.array([[0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 100.0, 4.0, 0.0, 0.0, 0.0]])
    nearest_lane(np.zeros((1, 2)), np.zeros(1), table, np.array([[-10.0, -10.0, 110.0, 10.0]]), 0.0, 5.0)
    on_closest_lane(np.zeros((1, 2)), np.zeros(1), table, np.array([[-10.0, -10.0, 110.0, 10.0]]), 0.0, 5.0)
    stays_on_closest(np.zeros((1, 2, 5)), np.full(1, 2, dtype=np.intp), 3, table,
                     np.array([[-10.0, -10.0, 110.0, 10.0]]), 0.0, 5.0)
    _project(np.zeros((1, 2)), np.array([[0.0, 0.0], [1.0, 0.0]]), np.array([0.0, 1.0]))

    n = 1
    _integrate_idm(np.zeros(n), 1.0, np.full((n, 3), n, dtype=np.intp), np.zeros((n, 3), dtype=bool),
                   np.ones((n, 3)), np.full((n, 3), -np.inf), np.full((n, 3), np.inf), np.array([IDM_DEFAULTS]),
                   np.ones(n), np.ones(n), 0.0, np.ones(n), np.ones(n, dtype=bool), np.zeros(n, dtype=bool), 1,
                   IDM_STEP)
    _lane_controller(1.0, 0.0, np.zeros(2), 0.0, np.array([0.0, 0.1]), np.ones(2), 2.5, 0.1)
    traj = np.array([[[0.0, 0.0, 0.0, 0.0, 10.0], [0.1, 1.0, 0.0, 0.0, 10.0], [0.2, 2.0, 0.0, 0.0, 10.0]]])
    rss = RSSParams(0.4, 5.0, 6.0, 0.5, 4.0, 6.0, 1.0)
    interaction_terms(traj, np.ones((1, 3), dtype=bool), np.arange(3)[None, :], np.array([[[8.0, 0.0]] * 3]),
                      np.zeros((1, 3)), np.array([10.0]), np.array([[2.5, 1.0]]), np.array([2.5, 1.0]),
                      np.zeros((1, 1, 3), dtype=bool), margin_long=1.0, margin_lat=0.3, margin_growth=0.3, dt=0.1,
                      ttc_margin_s=2.0, headway_s=0.6, rss=rss)
    _WARM = True


@numba.njit(cache=True)
def _prefilter_kernel(traj: FloatArray, k_index: NDArray[np.intp], probe: NDArray[np.intp], pred_xy: FloatArray,
                      pred_heading: FloatArray, pred_speed: FloatArray
                      ) -> tuple[FloatArray, FloatArray]:  # pragma: no cover - compiled
    """Return each road user's largest closing speed and smallest distance to any edge at the ``probe`` samples.

    The road-user pre-filter of :func:`interaction_terms`: closing is ``|v − v_o cos(θ_o − θ)|``, distance is
    between centres.
    """
    n_o = pred_xy.shape[0]
    closing = np.full(n_o, -np.inf)
    gap_min = np.full(n_o, np.inf)
    for o in range(n_o):
        for e in range(traj.shape[0]):
            for q in range(probe.shape[0]):
                j = probe[q]
                k = k_index[e, j]
                gx = pred_xy[o, k, 0] - traj[e, j, 1]
                gy = pred_xy[o, k, 1] - traj[e, j, 2]
                gap = math.sqrt(gx * gx + gy * gy)
                if gap < gap_min[o]:
                    gap_min[o] = gap
                along = pred_speed[o] * math.cos(pred_heading[o, k] - traj[e, j, 3])
                rel = abs(traj[e, j, 4] - along)
                if rel > closing[o]:
                    closing[o] = rel
    return closing, gap_min


@numba.njit(cache=True)
def _interaction_kernel(sub: FloatArray, sub_valid: BoolArray, kk: NDArray[np.intp], ex: BoolArray, ex_a: FloatArray,
                        pred_xy: FloatArray, pred_heading: FloatArray, pred_frame: FloatArray, speed_t: FloatArray,
                        crashed: BoolArray,
                        allow: FloatArray, use_allow: bool, pred_half: FloatArray, ego_half: FloatArray,
                        ego_reach: float, margin_long: float, margin_lat: float, margin_growth: float,
                        rss: FloatArray, oncoming: bool, dt: float, ttc_margin_s: float, headway_s: float,
                        sweep_s: float, margin_pass: float,
                        pass_ramp_s: float) -> tuple[BoolArray, FloatArray, FloatArray]:  # pragma: no cover - compiled
    """Box overlap, RSS and TTC terms over (edge, road user, checked sample) triples; see :func:`interaction_terms`.

    ``sub``: the checked samples ``[t, x, y, θ, v]`` (B, n', 5); ``kk``: their prediction-grid index; ``ex``: exempt
    triples (B, N, n'); ``ex_a``: the ego's acceleration at them; ``rss``: response, ego brake, other brake,
    follower response, follower brake, ego max brake, min gap, follower exit time and the pre-selection reach
    (empty: no RSS test); ``ego_reach``: the ego's half diagonal; ``sweep_s``: half the time between checked samples
    (the box test's inflation covers the relative motion over it).
    """
    b_n, n_t = sub_valid.shape
    n_o = pred_xy.shape[0]
    collides = np.zeros(b_n, dtype=np.bool_)
    pen_max = np.zeros(b_n)
    ttc_min = np.full(b_n, np.inf)
    l1, w1 = ego_half[0], ego_half[1]
    use_rss = rss.shape[0] > 0
    rss_reach2 = rss[8] * rss[8] if use_rss else 0.0
    for b in range(b_n):
        for t in range(n_t):
            if not sub_valid[b, t]:
                continue
            k = kk[b, t]
            ex_x, ex_y, ex_h, ev = sub[b, t, 1], sub[b, t, 2], sub[b, t, 3], sub[b, t, 4]
            cos1, sin1 = math.cos(ex_h), math.sin(ex_h)
            t_abs = k * dt
            for i in range(n_o):
                if ex[b, i, t]:
                    continue
                ph_l, ph_w = pred_half[i, 0], pred_half[i, 1]
                oh = pred_heading[i, k]
                dx, dy = pred_xy[i, k, 0] - ex_x, pred_xy[i, k, 1] - ex_y
                dist2 = dx * dx + dy * dy
                cos2, sin2 = math.cos(oh), math.sin(oh)
                v_o = speed_t[i, k]
                # the boxes are tested at the checked samples only. Along and across the road user's heading, the
                # inflation is the larger of the margin and the relative motion over half the time between two
                # samples, so an overlap between samples is seen at the nearer one (rotation aside). The margins
                # alone missed a crossing: the ego's corner clipped a crossing car's rear for less than 0.2 s,
                # between two samples (intersection-v0 seed 6025 with 6.0 m/s² curve speeds, unseen)
                vrx, vry = v_o * cos2 - ev * cos1, v_o * sin2 - ev * sin1
                l2 = ph_l + max(margin_long + margin_growth * t_abs, sweep_s * abs(vrx * cos2 + vry * sin2))
                w2 = ph_w + max(margin_lat, sweep_s * abs(-vrx * sin2 + vry * cos2))
                c12 = cos1 * cos2 + sin1 * sin2  # cosine of the heading difference
                if margin_pass > 0.0 and c12 > 0.9:
                    dv = ev * c12 - v_o
                    if dv > 0.0:
                        w2 = max(w2, ph_w + margin_lat + margin_pass * dv * min(t_abs / pass_ramp_s, 1.0))
                reach = math.hypot(l2, w2) + ego_reach
                if not collides[b] and dist2 <= reach * reach:  # separating axes (planner._collision.boxes_overlap)
                    cr = abs(c12)
                    sr = abs(sin2 * cos1 - cos2 * sin1)
                    sep = abs(dx * cos1 + dy * sin1) > l1 + l2 * cr + w2 * sr
                    sep = sep or abs(-dx * sin1 + dy * cos1) > w1 + l2 * sr + w2 * cr
                    sep = sep or abs(dx * cos2 + dy * sin2) > l2 + l1 * cr + w1 * sr
                    sep = sep or abs(-dx * sin2 + dy * cos2) > w2 + l1 * sr + w1 * cr
                    if not sep:
                        collides[b] = True
                if use_rss and not collides[b] and dist2 <= rss_reach2:
                    # in the frame of the road user's lane (see planner._safety), where its box, turned by
                    # its heading against the lane, reaches ph_l_f along and ph_w_f across
                    of = pred_frame[i, k]
                    if of == oh:  # along its lane (no lane change): its own frame, as computed above
                        cos3, sin3, ph_l_f, ph_w_f = cos2, sin2, ph_l, ph_w
                    else:
                        cos3, sin3 = math.cos(of), math.sin(of)
                        tc, ts = abs(math.cos(oh - of)), abs(math.sin(oh - of))
                        ph_l_f, ph_w_f = ph_l * tc + ph_w * ts, ph_w * tc + ph_l * ts
                    lon = -(dx * cos3 + dy * sin3)  # ego centre ahead (> 0) or behind (< 0) the road user's
                    lat_o = -(-dx * sin3 + dy * cos3)
                    rel = ex_h - of
                    cos_rel = math.cos(rel)
                    ac, asn = abs(cos_rel), abs(math.sin(rel))
                    lat_ext = w1 * ac + l1 * asn
                    if abs(lat_o) < lat_ext + ph_w_f + margin_lat:
                        if oncoming and cos_rel < -0.5 and lon > 0.0:  # both must stop before meeting
                            ext = l1 * ac + w1 * asn
                            gap_o = lon - ext - ph_l_f
                            need = rss_safe_distance_one(ev * ac, ex_a[b, t], 0.0, rss[0], rss[1], rss[6]) \
                                + rss_safe_distance_one(v_o, 0.0, 0.0, rss[3], rss[4], 0.0)
                            if gap_o < need:
                                collides[b] = True
                        if cos_rel > 0.5:
                            lon_ext = l1 * ac + w1 * asn
                            gap = abs(lon) - lon_ext - ph_l_f
                            v_e = ev * cos_rel
                            if lon < 0.0:  # the road user ahead: the ego follows its plan, then brakes
                                d_stop = stopping_distance_one(v_o, rss[2], crashed[i])
                                need = rss_safe_distance_one(v_e, ex_a[b, t], d_stop, rss[0], rss[1], rss[6])
                                allowance = 0.0
                            else:  # a new follower: it responds late while the ego may brake hard
                                d_stop = stopping_distance_one(v_e, rss[5], False)
                                need = rss_safe_distance_one(v_o, 0.0, d_stop, rss[3], rss[4], rss[6])
                                allowance = 0.0
                                if use_allow:
                                    fade = min(max(1.0 - t_abs / rss[7], 0.0), 1.0)
                                    allowance = allow[i] * fade + 1e-6
                            if need - gap > allowance:
                                collides[b] = True
                # time-to-collision and time gap, in the ego frame
                lon_e = dx * cos1 + dy * sin1
                lat_e = -dx * sin1 + dy * cos1
                gap = abs(lon_e) - l1 - ph_l
                if abs(lat_e) < w1 + ph_w + margin_lat and gap > -1e3:
                    v_along = v_o * math.cos(oh - ex_h)
                    closing = ev - v_along if lon_e >= 0 else v_along - ev
                    gap_pos = max(gap, 0.05)
                    ttc = gap_pos / max(closing, 1e-3) if closing > 1e-3 else np.inf
                    follower = ev if lon_e >= 0 else v_along
                    time_gap = gap_pos / max(follower, 1.0)
                    a_t = max(ttc_margin_s - ttc, 0.0)
                    a_g = max(headway_s - time_gap, 0.0)
                    pen = a_t * a_t + a_g * a_g
                    ttc_min[b] = min(ttc_min[b], ttc)
                    pen_max[b] = max(pen_max[b], pen)
    return collides, pen_max, ttc_min


def follower_deficits(ego: FloatArray, ego_half: FloatArray, pred_xy0: FloatArray, pred_h0: FloatArray,
                      pred_v0: FloatArray, pred_half: FloatArray, exempt: BoolArray, *, margin_lat: float,
                      rss: RSSParams, pred_frame0: FloatArray | None = None) -> FloatArray:
    """RSS deficit ``d_min − gap`` [m] of each road user behind the ego at the decision (0 where safe).

    Parameters
    ----------
    ego : ndarray of shape (4,)
        Ego ``[x, y, θ, v]``.
    ego_half : ndarray of shape (2,)
        Ego half-length and half-width [m].
    pred_xy0, pred_h0, pred_v0 : ndarray of shape (N, 2), (N,), (N,)
        Road users' positions [m], headings [rad] and speeds [m/s] now.
    pred_half : ndarray of shape (N, 2)
        Their half sizes [m].
    exempt : ndarray of bool, shape (N,)
        Followers in the ego's own lane (never checked).
    margin_lat : float
        Lateral margin [m].
    rss : RSSParams
        The RSS parameters.
    pred_frame0 : ndarray of shape (N,), optional
        Directions of their lanes now [rad] (see :func:`interaction_terms`); default ``pred_h0``.

    Returns
    -------
    ndarray of shape (N,)
        The RSS allowance of each road user in :func:`interaction_terms` (``rss_allow``).
    """
    n = pred_xy0.shape[0]
    if n == 0:
        return np.zeros(0)
    frame = pred_h0 if pred_frame0 is None else pred_frame0
    d = pred_xy0 - ego[None, :2]
    co, so = np.cos(frame), np.sin(frame)
    lon = -(d[:, 0] * co + d[:, 1] * so)
    lat = -(-d[:, 0] * so + d[:, 1] * co)
    rel = float(ego[2]) - frame
    ac, asn = np.abs(np.cos(rel)), np.abs(np.sin(rel))
    tc, ts = np.abs(np.cos(pred_h0 - frame)), np.abs(np.sin(pred_h0 - frame))
    half_l = pred_half[:, 0] * tc + pred_half[:, 1] * ts
    half_w = pred_half[:, 1] * tc + pred_half[:, 0] * ts
    behind_ego = (np.cos(rel) > 0.5) & (lon >= 0.0) & ~exempt
    behind_ego &= np.abs(lat) < ego_half[1] * ac + ego_half[0] * asn + half_w + margin_lat
    gap = np.abs(lon) - (ego_half[0] * ac + ego_half[1] * asn) - half_l
    v_e = float(ego[3]) * np.cos(rel)
    req = rss_safe_distance(pred_v0, np.zeros(n), stopping_distance(v_e, rss.ego_max_brake),
                            response_s=rss.follower_response_s, rear_brake=rss.follower_brake, min_gap=rss.min_gap)
    return np.where(behind_ego, np.maximum(req - gap, 0.0), 0.0)
