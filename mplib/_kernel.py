r"""The segmentation kernel: candidate statistics, E-step, M-step, forward-backward, Viterbi, model <-> library.

Both segmenters (:class:`mplib.ProbabilisticSegmenter`, :class:`mplib.EMGMMSegmenter`) and
:func:`mplib.segment_with_library` use these functions; nothing here knows about estimators, restarts or
mappers. Every function over candidates works on one *partition* of the tracks, and the M-step reads only
the sum of per-partition :class:`SuffStats`, so learning map-reduces (:mod:`mplib._parallel`).

Candidate segments
------------------
A track with initial cut points :math:`C = \{c_1 < \dots < c_k\}` (:func:`mplib.initial_cuts`) has boundaries
:math:`b_0 = 0, b_1 = c_1, \dots, b_{k+1} = n-1`. A candidate segment runs from :math:`b_i` to :math:`b_j` with
span :math:`1 \le j - i \le L` and deactivates the :math:`c_s = j - i - 1` cut points inside it; its prior is
the paper's :math:`p(c_s) = (1 - p_c)^{c_s} p_c` (Sec. III-C). Over a whole track the prior of a segmentation
with n2 active cuts is :math:`\propto (p_c / (1 - p_c))^{n_2}`: below :math:`p_c = 0.5` fewer cuts win.

Segment likelihood :math:`p(s|\phi_m)`
--------------------------------------
Each sample of a track is counted exactly once: a segment's end sample (its goal g) under the primitive's
goal density :math:`\mathcal N(g; \mu_{g,m}, \mathrm{diag}\,s^2_{g,m})`, its initial speed as the ratio
:math:`\mathcal N(v_{init}; \mu_{v,m}, s^2_{v,m}) / q(v_{init})` against a fixed reference q, and its
interior samples, per dimension d, as

.. math:: r = y - g\,a(s) = \eta_d\, D(s)\, \theta + \epsilon, \qquad
          \epsilon \sim \mathcal N(0, \sigma^2_{md} (I + 11^\top)),

with the DMP's goal response :math:`a = 1 - p_{11}`, the design :math:`D = [p_{12}, R]` of the normalised
initial velocity and the universal basis responses (:mod:`mplib._dmp`), and the forcing scale η. The shared
start sample's noise gives the :math:`11^\top` term; whitening it changes only the sufficient statistics
:math:`\|r\|^2_C`, :math:`b = D^\top C^{-1} r` and the per-length Gram matrix :math:`G = D^\top C^{-1} D`.

* ``"fixed"`` (mplib <= 0.2): one shape per primitive, :math:`\theta = \mu_{md}`.
* ``"family"`` (Lioutikov, Neumann, Maeda, Peters, IJRR 2017, Eq. 5-7): a Gaussian over the weights,
  :math:`\theta \sim \mathcal N(\mu_{md}, L_{md} L_{md}^\top)` with r factor directions, marginalised:

  .. math:: r \sim \mathcal N\big(\eta D\mu,\ \sigma^2 C + \eta^2 D L L^\top D^\top\big).

  By the Woodbury identity, with :math:`\kappa = \eta^2 L^\top G L / \sigma^2` (r x r) and
  :math:`\beta = \eta L^\top (b - \eta G \mu) / \sigma^2`, the log density is the fixed-shape one minus
  :math:`\tfrac12 \log\det(I + \kappa)` plus :math:`\tfrac12 \beta^\top (I + \kappa)^{-1} \beta`: still
  :math:`O(S M r^2)` per E-step from the same statistics. One primitive then explains a family of
  shapes (lane changes of different amplitudes are :math:`\mu + L z` with a scalar z).

E-step, M-step
--------------
A forward-backward pass over the boundaries (semi-Markov, maximum span L) gives every candidate's posterior
:math:`\alpha_s` exactly; the mixture responsibilities give :math:`\omega_{sm} = \alpha_s r_{sm}`; for the
family likelihood the factor posterior :math:`z | s, m \sim \mathcal N((I+\kappa)^{-1}\beta, (I+\kappa)^{-1})`.
The M-step (closed form, mixture of factor analysers) solves for :math:`\Theta = [\mu, L]` from
:math:`H = \sum \omega \eta^2\, E[xx^\top] \otimes G` and :math:`\sum \omega \eta\, b\, E[x]^\top`
(:math:`x = [1, z]`), and takes :math:`\sigma^2`, goal and speed moments from weighted sums: all of it in
:class:`SuffStats`, which add across partitions. The log-likelihood :math:`\sum \log Z` never decreases.
"""

from __future__ import annotations

import functools
import math
import operator
import zlib
from collections.abc import Sequence
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np
import scipy.linalg
import scipy.sparse
from numpy.typing import NDArray

from mplib._config import SegmenterConfig, _check_corr
from mplib._dmp import DMPConfig, _phi_free, _table_key, _tables, forcing_scale
from mplib._library import MotionPrimitiveLibrary, Primitive, describe_primitive, mean_heading_peak
from mplib._logs import Track
from mplib._validation import MAX_DURATION_S

__all__ = [
    "Candidates",
    "Model",
    "SuffStats",
    "RangeStats",
    "TrackSegmentation",
    "candidate_statistics",
    "logsumexp",
    "segment_log_prior",
    "log_likelihood",
    "forward_backward",
    "viterbi",
    "e_step",
    "suff_stats",
    "hard_stats",
    "m_step",
    "initial_from_hard",
    "init_selection",
    "init_features",
    "decode",
    "range_stats",
    "library_from_model",
    "model_from_library",
    "n_params",
    "speed_moments",
    "speed_reference",
    "segment_weights",
    "EStep",
    "noise_grid",
    "noise_statistics",
    "best_noise",
]

FloatArray = NDArray[np.float64]
_LOG2PI = math.log(2.0 * math.pi)
_TINY = 1e-12


# ------------------------------------------------------------------------------------------------ candidates
@dataclass(eq=False)
class Candidates:
    """Sufficient statistics of every candidate segment of a set of tracks (S candidates, G lengths)."""

    track: NDArray[np.intp]  # (S,) track index within the partition
    i: NDArray[np.intp]  # (S,) start boundary index
    span: NDArray[np.intp]  # (S,) j - i
    a: NDArray[np.intp]  # (S,) start sample within the track
    b: NDArray[np.intp]  # (S,) end sample within the track
    n: NDArray[np.intp]  # (S,) samples including both ends
    n_int: FloatArray  # (S,) interior samples n - 2
    v_init: FloatArray  # (S,) [m/s]
    goal: FloatArray  # (S, 2) [rad, m/s]
    duration: FloatArray  # (S,) [s]
    eta: FloatArray  # (S, 2)
    rr: FloatArray  # (S, 2) whitened squared norm of the goal-only residual
    bvec: FloatArray  # (S, 2, K+1) whitened design^T residual
    group: NDArray[np.intp]  # (S,) index into lengths / gram
    lengths: NDArray[np.intp]  # (G,) distinct n
    gram: FloatArray  # (G, 2, K+1, K+1) whitened design^T design, per dimension
    logdet: FloatArray  # (G, 2) log det of the interior residual correlation C of each length and dimension
    n_boundaries: NDArray[np.intp]  # (n_tracks,)
    boundaries: list[NDArray[np.intp]]  # per track, sample index of each boundary
    keys: list[tuple[str, str, str]] = field(default_factory=list)  # per track

    @property
    def size(self) -> int:
        """Number S of candidates."""
        return int(self.track.shape[0])


def _design(n: int, config: DMPConfig) -> tuple[FloatArray, FloatArray]:
    """Interior rows (n-2,) of the goal response a(s) and the design [p12(s), R(s)] of shape (n-2, K+1)."""
    s = np.linspace(0.0, 1.0, n)[1:-1]
    p11, p12, _, _ = _phi_free(s, config.alpha_y, config.beta_y)
    rmat = _tables(_table_key(config)).interp(s)
    return 1.0 - p11, np.concatenate([p12[:, None], rmat], axis=1)


def _ar_roots(noise: float | tuple[float, float]) -> tuple[float, float]:
    """AR(2) roots (r1, r2) of one dimension's noise: φ is the AR(1) (φ, 0)."""
    if isinstance(noise, (int, float)):
        return float(noise), 0.0
    return float(noise[0]), float(noise[1])


def ar_autocorrelation(roots: float | tuple[float, float], n: int) -> FloatArray:
    r"""Autocorrelation ρ(0..n) of the stationary AR(2) noise with real roots (r1, r2) (φ: AR(1), ρ(k) = φ^k).

    :math:`x_t = a_1 x_{t-1} + a_2 x_{t-2} + e_t` with :math:`a_1 = r_1 + r_2`, :math:`a_2 = -r_1 r_2`;
    :math:`\rho_1 = a_1 / (1 - a_2)` and :math:`\rho_k = a_1 \rho_{k-1} + a_2 \rho_{k-2}`.
    """
    r1, r2 = _ar_roots(roots)
    if r2 == 0.0:  # AR(1), as mplib 0.3 evaluated it
        return np.asarray(r1 ** np.arange(n + 1, dtype=float))
    a1, a2 = r1 + r2, -r1 * r2
    rho = np.empty(n + 1)
    rho[0] = 1.0
    if n >= 1:
        rho[1] = a1 / (1.0 - a2)
    for k in range(2, n + 1):
        rho[k] = a1 * rho[k - 1] + a2 * rho[k - 2]
    return rho


def residual_correlation(n_int: int, roots: float | tuple[float, float]) -> FloatArray:
    r"""Correlation C (n_int, n_int) of a segment's interior residuals relative to its start sample.

    The sample noise is stationary AR(2) (:func:`ar_autocorrelation`; a float φ is the AR(1)) with marginal
    variance σ²; every interior sample is measured from the start sample, whose noise it shares:
    :math:`C_{ij} = \rho_{|i-j|} - \rho_i - \rho_j + 1` (i, j = 1..n-2). Roots (0, 0) give the i.i.d. case
    :math:`I + 11^\top`.
    """
    rho = ar_autocorrelation(roots, n_int)
    i = np.arange(1, n_int + 1)
    return np.asarray(rho[np.abs(i[:, None] - i[None, :])] - rho[i][:, None] - rho[i][None, :] + 1.0)


def _ar_filter(x: FloatArray, roots: tuple[float, float]) -> FloatArray:
    """Whitening filter of the stationary AR(2) correlation R (rows are samples): ``x ↦ F x`` with FᵀF = R⁻¹.

    Exact (not conditional on the first samples): x₀; the innovation of x₁ given x₀; then the AR(2)
    innovations of the rest, each divided by its standard deviation.
    """
    r1, r2 = roots
    a1, a2 = r1 + r2, -r1 * r2
    rho = ar_autocorrelation(roots, 2)
    out = np.empty_like(x, dtype=float)
    out[0] = x[0]
    if len(x) > 1:
        out[1] = (x[1] - rho[1] * x[0]) / math.sqrt(1.0 - rho[1] ** 2)
    if len(x) > 2:
        out[2:] = (x[2:] - a1 * x[1:-1] - a2 * x[:-2]) / math.sqrt(1.0 - a1 * rho[1] - a2 * rho[2])
    return out


def _ar_logdet(n: int, roots: tuple[float, float]) -> float:
    """Log det of the stationary AR(2) correlation R of n samples (the log variances of :func:`_ar_filter`)."""
    r1, r2 = roots
    if r2 == 0.0:  # AR(1): (n - 1) log(1 - φ²), evaluated as in mplib 0.3 (the shipped library is reproduced)
        return max(n - 1, 0) * math.log1p(-r1 * r1)
    a1, a2 = r1 + r2, -r1 * r2
    rho = ar_autocorrelation(roots, 2)
    out = math.log1p(-rho[1] ** 2) if n > 1 else 0.0
    return out + max(n - 2, 0) * math.log1p(-(a1 * rho[1] + a2 * rho[2]))


def _ar_basis(n_int: int, roots: tuple[float, float]) -> FloatArray:
    """V = [1 − u, u] (n_int, 2) with u_i = ρ_i, so that C = R + V diag(1, −1) Vᵀ (:func:`residual_correlation`)."""
    u = ar_autocorrelation(roots, n_int)[1:]
    return np.stack([1.0 - u, u], axis=1)


def _goal_residuals(theta: FloatArray, speed: FloatArray, start: NDArray[np.intp], goal: FloatArray, n: int,
                    agoal: FloatArray) -> FloatArray:
    """Interior residuals y − g a(s) (G, n-2, 2) of segments of n samples starting at global samples ``start``.

    ``theta``, ``speed``: the tracks' samples concatenated; y is [Δθ, Δv] from each segment's start sample.
    """
    idx = start[:, None] + np.arange(1, n - 1)[None, :]  # (G, n-2) global sample indices
    y = np.stack([theta[idx] - theta[start][:, None], speed[idx] - speed[start][:, None]], axis=2)
    return np.asarray(y - goal[:, None, :] * agoal[None, :, None])


_W = np.diag([1.0, -1.0])  # C = R + V W Vᵀ (:func:`_ar_basis`)


def _ar_woodbury(n_int: int, roots: tuple[float, float]) -> tuple[FloatArray, FloatArray, float]:
    """Whitened basis F V (n_int, 2), Woodbury core (W + Vᵀ R⁻¹ V)⁻¹ (2, 2) and log det C of one segment length.

    With them, for whitened x = F x and y = F y: xᵀ C⁻¹ y = xᵀy − (xᵀ F V) core (F V)ᵀ y (:func:`_ar_filter`).
    """
    fv = _ar_filter(_ar_basis(n_int, roots), roots)
    a_vv = fv.T @ fv
    core = np.asarray(np.linalg.inv(_W + a_vv), dtype=np.float64)  # W⁻¹ = W
    return fv, core, _ar_logdet(n_int, roots) + float(np.linalg.slogdet(np.eye(2) + _W @ a_vv)[1])


def candidate_statistics(tracks: Sequence[Track], cuts: Sequence[NDArray[np.intp]], max_span: int,
                         config: DMPConfig, residual_corr: Any = 0.0) -> Candidates:
    """Enumerate the candidate segments of every track and compute their sufficient statistics.

    Parameters
    ----------
    tracks : sequence of Track
        Trajectories.
    cuts : sequence of ndarray of int
        Interior candidate cut points of each track (sample indices in [1, n-2]).
    max_span : int
        Longest candidate, in initial segments.
    config : DMPConfig
        DMP representation.
    residual_corr : float, (float, float) or ((float, float), (float, float))
        The AR(2) sample noise (:func:`residual_correlation`), in the forms of
        :class:`mplib.SegmenterConfig`; the statistics are whitened by C⁻¹.

    Returns
    -------
    Candidates
        The whitened statistics of the segment likelihood (module docstring), independent of the model.
    """
    k1 = config.n_basis + 1
    tr_l, i_l, sp_l, a_l, b_l = [], [], [], [], []
    offsets = np.zeros(len(tracks) + 1, dtype=np.intp)
    boundaries = []
    for ti, (trk, c) in enumerate(zip(tracks, cuts, strict=True)):
        bnd = np.unique(np.concatenate([[0], np.asarray(c, dtype=np.intp), [trk.n - 1]]))
        boundaries.append(bnd)
        nb = len(bnd)
        for span in range(1, min(max_span, nb - 1) + 1):
            i = np.arange(nb - span)
            tr_l.append(np.full(i.shape, ti))
            i_l.append(i)
            sp_l.append(np.full(i.shape, span))
            a_l.append(bnd[i])
            b_l.append(bnd[i + span])
        offsets[ti + 1] = offsets[ti] + trk.n
    track = np.concatenate(tr_l).astype(np.intp)
    a = np.concatenate(a_l).astype(np.intp)
    b = np.concatenate(b_l).astype(np.intp)
    theta = np.concatenate([t.heading for t in tracks])
    speed = np.concatenate([t.speed for t in tracks])
    dts = np.array([t.dt for t in tracks])
    ga, gb = offsets[track] + a, offsets[track] + b
    goal = np.stack([theta[gb] - theta[ga], speed[gb] - speed[ga]], axis=1)
    n = b - a + 1
    v_init = speed[ga]
    duration = (n - 1) * dts[track]
    eta = forcing_scale(goal, np.zeros_like(goal), config)
    lengths, group = np.unique(n, return_inverse=True)
    s_count = len(track)
    rr = np.zeros((s_count, 2))
    bvec = np.zeros((s_count, 2, k1))
    gram = np.zeros((len(lengths), 2, k1, k1))
    logdet = np.zeros((len(lengths), 2))
    noise = _check_corr("candidate_statistics", residual_corr)
    order = np.argsort(group, kind="stable")
    splits = np.flatnonzero(np.diff(group[order])) + 1
    for gi, members in zip(range(len(lengths)), np.split(order, splits), strict=True):
        nn = int(lengths[gi])
        if nn <= 2:
            continue
        agoal, design = _design(nn, config)
        r = _goal_residuals(theta, speed, ga[members], goal[members], nn, agoal)  # (G, n-2, 2)
        for d, roots in enumerate(noise):
            rd = r[:, :, d]  # (G, n-2)
            if roots == (0.0, 0.0):
                # The shared start sample's noise enters every interior sample: residual covariance
                # σ²(I + 11ᵀ). Whitening it (Sherman-Morrison) only changes the sufficient statistics.
                c = design.sum(axis=0)  # (K+1,)
                rsum = rd.sum(axis=1)  # (G,)
                denom = 1.0 + (nn - 2)
                gram[gi, d] = design.T @ design - np.outer(c, c) / denom
                rr[members, d] = np.einsum("gi,gi->g", rd, rd) - rsum**2 / denom
                bvec[members, d] = rd @ design - rsum[:, None] * c[None, :] / denom
                logdet[gi, d] = math.log1p(nn - 2)
            else:  # AR(2) noise: C = R + V W Vᵀ, R⁻¹ banded, a rank-2 Woodbury correction; O(n)
                fd = _ar_filter(design, roots)
                fv, core, logdet[gi, d] = _ar_woodbury(nn - 2, roots)
                fr = _ar_filter(rd.T, roots).T  # (G, n-2)
                vd = fv.T @ fd  # (2, K+1)
                vr = fr @ fv  # (G, 2)
                gram[gi, d] = fd.T @ fd - vd.T @ core @ vd
                rr[members, d] = np.einsum("gi,gi->g", fr, fr) - np.einsum("gi,ij,gj->g", vr, core, vr)
                bvec[members, d] = fr @ fd - vr @ core @ vd
    return Candidates(track=track, i=np.concatenate(i_l).astype(np.intp),
                      span=np.concatenate(sp_l).astype(np.intp), a=a, b=b, n=n,
                      n_int=np.maximum(n - 2, 0).astype(float), v_init=v_init, goal=goal, duration=duration,
                      eta=eta, rr=rr, bvec=bvec, group=group.astype(np.intp), lengths=lengths.astype(np.intp),
                      gram=gram, logdet=logdet, n_boundaries=np.array([len(bd) for bd in boundaries], dtype=np.intp),
                      boundaries=boundaries, keys=[t.key for t in tracks])


#: Root pairs (r1 >= r2) searched by the noise step (:func:`noise_statistics`, :func:`best_noise`).
NOISE_GRID_VALUES = (0.0, 0.3, 0.5, 0.6, 0.7, 0.8, 0.85, 0.9, 0.93, 0.95, 0.97, 0.98, 0.99)


def noise_grid() -> list[tuple[float, float]]:
    """Every root pair (r1, r2), r1 >= r2, of :data:`NOISE_GRID_VALUES` (91 AR(2) noise models, i.i.d. included)."""
    vals = NOISE_GRID_VALUES
    return [(r1, r2) for i, r1 in enumerate(vals) for r2 in vals[: i + 1]]


def noise_statistics(cand: Candidates, sel: NDArray[np.intp], labels: NDArray[np.intp], model: Model,
                     tracks: Sequence[Track], config: DMPConfig, grid: Sequence[tuple[float, float]]) -> FloatArray:
    r"""Per noise model of ``grid``: whitened residual sums of the segments ``sel`` under primitives ``labels``.

    The residual of a segment is its interior samples minus the primitive's retargeted mean rollout,
    :math:`r = y - g a(s) - \eta D \mu_m`. For every root pair q, dimension d and primitive m this returns
    :math:`[\sum r^\top C_q^{-1} r,\ \sum n_{int},\ \sum \log\det C_q]`, shape (Q, 2, M, 3): what the
    profile likelihood of the noise needs (:func:`best_noise`). The statistics add across partitions.
    """
    out = np.zeros((len(grid), 2, model.m, 3))
    if len(sel) == 0:
        return out
    theta = np.concatenate([t.heading for t in tracks])
    speed = np.concatenate([t.speed for t in tracks])
    offsets = np.concatenate([[0], np.cumsum([t.n for t in tracks])]).astype(np.intp)
    ga = offsets[cand.track[sel]] + cand.a[sel]
    n = cand.n[sel]
    for nn in np.unique(n):
        nn = int(nn)
        if nn <= 3:
            continue
        rows = np.flatnonzero(n == nn)
        agoal, design = _design(nn, config)
        lab = labels[rows]
        eta = cand.eta[sel[rows]]  # (G, 2)
        mean = eta[:, None, :] * np.einsum("ik,gdk->gid", design, model.mu[lab])  # (G, n-2, 2)
        r = _goal_residuals(theta, speed, ga[rows], cand.goal[sel[rows]], nn, agoal) - mean
        for q, roots in enumerate(grid):
            if roots == (0.0, 0.0):
                rsum = r.sum(axis=1)  # (G, 2)
                quad = np.einsum("gid,gid->gd", r, r) - rsum**2 / (nn - 1)
                logdet = math.log(nn - 1)
            else:
                fv, core, logdet = _ar_woodbury(nn - 2, roots)
                fr = _ar_filter(np.moveaxis(r, 1, 0), roots)  # (n-2, G, 2)
                vr = np.einsum("igd,ij->gdj", fr, fv)  # (G, 2, 2)
                quad = np.einsum("igd,igd->gd", fr, fr) - np.einsum("gdi,ij,gdj->gd", vr, core, vr)
            count = np.bincount(lab, minlength=model.m).astype(float)
            for d in range(2):
                out[q, d, :, 0] += np.bincount(lab, weights=quad[:, d], minlength=model.m)
                out[q, d, :, 1] += count * (nn - 2)
                out[q, d, :, 2] += count * logdet
    return out


def best_noise(stats: FloatArray, grid: Sequence[tuple[float, float]], noise_floor: Sequence[float]
               ) -> tuple[tuple[tuple[float, float], tuple[float, float]], FloatArray]:
    r"""Noise model of highest profile likelihood per dimension, from summed :func:`noise_statistics`.

    With each primitive's noise variance at its maximum, :math:`\hat\sigma^2_{md} = Q_{md} / N_{md}` (floored
    like the M-step), the log-likelihood of the residuals under root pair q is
    :math:`-\tfrac12 \sum_m [N_{md} (\log 2\pi\hat\sigma^2_{md} + 1) + \sum_s \log\det C_q]`. Dimensions are
    independent. Returns the roots ((r1, r2) for Δθ, for Δv) and the profile (Q, 2) [nats].
    """
    quad, count, logdet = stats[..., 0], stats[..., 1], stats[..., 2]
    floor = np.asarray(noise_floor, dtype=float)[None, :, None] ** 2
    sig2 = np.maximum(quad / np.maximum(count, 1.0), floor)
    prof = -0.5 * (count * (_LOG2PI + np.log(sig2)) + quad / sig2 + logdet).sum(axis=2)  # (Q, 2)
    best = np.argmax(prof, axis=0)
    return (tuple(grid[int(best[0])]), tuple(grid[int(best[1])])), prof  # type: ignore[return-value]


# ------------------------------------------------------------------------------------------------ model
@dataclass(eq=False)
class Model:
    """Mixture parameters of M primitives (rank r = 0: fixed shapes; r >= 1: shape families)."""

    log_prior: FloatArray  # (M,)
    mu: FloatArray  # (M, 2, K+1): mean [nu, w]
    load: FloatArray  # (M, 2, K+1, r): factor directions L of the weight covariance L L^T
    sig2: FloatArray  # (M, 2)
    gmu: FloatArray  # (M, 2)
    gs2: FloatArray  # (M, 2)
    vmu: FloatArray  # (M,)
    vs2: FloatArray  # (M,)
    speed_ref: tuple[float, float]  # fixed reference density of v_init (mean, std) [m/s]

    @property
    def m(self) -> int:
        """Number M of primitives."""
        return int(self.log_prior.shape[0])

    @property
    def rank(self) -> int:
        """Rank r of the weight covariance (0: fixed shapes)."""
        return int(self.load.shape[3])


def logsumexp(a: FloatArray, axis: int) -> FloatArray:
    """Log of the sum of exponentials along ``axis`` (all ``-inf`` gives ``-inf``); faster than SciPy's."""
    top = np.max(a, axis=axis, keepdims=True)
    top = np.where(np.isfinite(top), top, 0.0)
    with np.errstate(divide="ignore"):
        out = np.log(np.sum(np.exp(a - top), axis=axis)) + np.squeeze(top, axis=axis)
    return np.asarray(out)


def segment_log_prior(span: NDArray[np.intp], p_c: float) -> FloatArray:
    """Log of the paper's segment prior :math:`p(c_s) = (1-p_c)^{c_s} p_c` with :math:`c_s` = span − 1 (S,)."""
    skipped = (span - 1).astype(float)
    out = np.full(skipped.shape, math.log(p_c))
    merged = skipped > 0
    out[merged] += skipped[merged] * math.log1p(-p_c) if p_c < 1.0 else -np.inf  # p_c = 1: every cut active
    return out


def _fixed_rss(cand: Candidates, mu: FloatArray) -> FloatArray:
    """Whitened residual sum of squares (S, M, 2) of every candidate under every mean shape."""
    cross = np.stack([cand.bvec[:, d, :] @ mu[:, d, :].T for d in range(2)], axis=2)  # (S, M, 2)
    quad = np.einsum("mdk,gdkl,mdl->gmd", mu, cand.gram, mu)  # (G, M, 2)
    eta = cand.eta[:, None, :]
    return np.asarray(np.maximum(cand.rr[:, None, :] - 2.0 * eta * cross + eta * eta * quad[cand.group], 0.0))


def _factor_terms(cand: Candidates, model: Model) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Woodbury terms of the family likelihood: β (S, M, 2, r), (I + κ) (S, M, 2, r, r) and its log det."""
    load = model.load
    eta = cand.eta[:, None, :]  # (S, 1, 2)
    lb = np.einsum("sdk,mdkr->smdr", cand.bvec, load)  # (S, M, 2, r)
    lgm = np.einsum("mdkr,gdkl,mdl->gmdr", load, cand.gram, model.mu)  # (G, M, 2, r)
    lgl = np.einsum("mdkr,gdkl,mdlq->gmdrq", load, cand.gram, load)  # (G, M, 2, r, r)
    sig2 = model.sig2[None, :, :]
    beta = eta[..., None] * (lb - eta[..., None] * lgm[cand.group]) / sig2[..., None]
    kappa = (eta * eta / sig2)[..., None, None] * lgl[cand.group]
    a = kappa + np.eye(model.rank)
    if model.rank == 1:
        logdet = np.log(a[..., 0, 0])
    else:
        logdet = np.linalg.slogdet(a)[1]
    return beta, a, logdet


def _solve_small(a: FloatArray, v: FloatArray) -> FloatArray:
    """Solve a x = v for batches of small SPD systems a (..., r, r), v (..., r)."""
    if a.shape[-1] == 1:
        return np.asarray(v / a[..., 0])
    return np.asarray(np.linalg.solve(a, v[..., None])[..., 0])


def log_likelihood(cand: Candidates, model: Model, *, moments: bool = False
                   ) -> tuple[FloatArray, FloatArray | None, FloatArray | None]:
    r"""Log segment likelihood :math:`\log p(s|\phi_m)` (S, M), and the factor posterior moments.

    Implements the per-segment density of the module docstring (the fixed-shape model for rank 0, the
    marginal of Lioutikov et al. 2017 for rank r >= 1).

    Parameters
    ----------
    cand : Candidates
    model : Model
    moments : bool
        Also return E[z] (S, M, 2, r) and E[zzᵀ] (S, M, 2, r, r) of the factor posterior (rank >= 1).

    Returns
    -------
    ll : ndarray of shape (S, M)
    ez, ezz : ndarray or None
    """
    rss = _fixed_rss(cand, model.mu)  # (S, M, 2)
    quad = rss / model.sig2[None]
    extra = np.zeros_like(quad)
    ez = ezz = None
    if model.rank > 0:
        beta, a, logdet = _factor_terms(cand, model)
        sol = _solve_small(a, beta)  # (S, M, 2, r)
        quad = quad - np.einsum("smdr,smdr->smd", beta, sol)
        extra = logdet
        if moments:
            ez = sol
            inv = 1.0 / a if model.rank == 1 else np.linalg.inv(a)
            ezz = inv + sol[..., :, None] * sol[..., None, :]
    ll = -0.5 * (cand.n_int[:, None, None] * (_LOG2PI + np.log(model.sig2))[None] + quad + extra
                 + cand.logdet[cand.group][:, None, :])
    out = ll.sum(axis=2)
    gd = cand.goal[:, None, :] - model.gmu[None]
    out += (-0.5 * (_LOG2PI + np.log(model.gs2))[None] - 0.5 * gd * gd / model.gs2[None]).sum(axis=2)
    vd = cand.v_init[:, None] - model.vmu[None]
    out += -0.5 * (np.log(model.vs2)[None] + vd * vd / model.vs2[None])
    mu0, sd0 = model.speed_ref
    out -= (-math.log(sd0) - 0.5 * ((cand.v_init - mu0) / sd0) ** 2)[:, None]
    return np.asarray(out), ez, ezz


def _dense(cand: Candidates, values: FloatArray, max_span: int, fill: float = -np.inf) -> FloatArray:
    nb_max = int(cand.n_boundaries.max())
    dense = np.full((len(cand.n_boundaries), nb_max, max_span), fill)
    dense[cand.track, cand.i, cand.span - 1] = values
    return dense


def forward_backward(cand: Candidates, seg_score: FloatArray, max_span: int) -> tuple[FloatArray, FloatArray]:
    """Posterior α_s of every candidate (S,) and log Z per track, exact, vectorised across tracks.

    Semi-Markov forward-backward over the boundaries (the E-step of Sec. III-C without enumerating the
    :math:`2^{|C|}` segmentations); ``seg_score`` is log p(c_s) + log Σ_m λ_m p(s|φ_m) per candidate.
    """
    ell = _dense(cand, seg_score, max_span)
    n_tr, nb_max, _ = ell.shape
    fwd = np.full((n_tr, nb_max), -np.inf)
    fwd[:, 0] = 0.0
    for j in range(1, nb_max):
        spans = np.arange(1, min(max_span, j) + 1)
        terms = fwd[:, j - spans] + ell[:, j - spans, spans - 1]
        fwd[:, j] = logsumexp(terms, axis=1)
    last = cand.n_boundaries - 1
    log_z = fwd[np.arange(n_tr), last]
    bwd = np.full((n_tr, nb_max + max_span), -np.inf)
    bwd[np.arange(n_tr), last] = 0.0
    for i in range(nb_max - 2, -1, -1):
        spans = np.arange(1, max_span + 1)
        terms = ell[:, i, :] + bwd[:, i + spans]
        val = logsumexp(terms, axis=1)
        bwd[:, i] = np.where(last == i, 0.0, val)
    log_alpha = fwd[cand.track, cand.i] + seg_score + bwd[cand.track, cand.i + cand.span] - log_z[cand.track]
    return np.exp(np.minimum(log_alpha, 0.0)), log_z


def viterbi(cand: Candidates, seg_score: FloatArray, max_span: int) -> NDArray[np.bool_]:
    """Boolean mask (S,) of the candidates in each track's MAP segmentation (the active cut points d*)."""
    ell = _dense(cand, seg_score, max_span)
    n_tr, nb_max, _ = ell.shape
    best = np.full((n_tr, nb_max), -np.inf)
    best[:, 0] = 0.0
    back = np.zeros((n_tr, nb_max), dtype=np.intp)
    for j in range(1, nb_max):
        spans = np.arange(1, min(max_span, j) + 1)
        terms = best[:, j - spans] + ell[:, j - spans, spans - 1]
        k = np.argmax(terms, axis=1)
        best[:, j] = terms[np.arange(n_tr), k]
        back[:, j] = spans[k]
    index = _dense(cand, np.arange(cand.size, dtype=float), max_span, fill=-1.0).astype(np.intp)
    chosen = np.zeros(cand.size, dtype=bool)
    for t in range(n_tr):
        j = int(cand.n_boundaries[t]) - 1
        while j > 0:
            span = int(back[t, j])
            chosen[index[t, j - span, span - 1]] = True
            j -= span
    return chosen


@dataclass(eq=False)
class EStep:
    """Result of :func:`e_step` on one partition."""

    alpha: FloatArray  # (S,) posterior of every candidate
    resp: FloatArray  # (S, M) mixture responsibilities
    log_z: FloatArray  # (n_tracks,) log-likelihood of each track [nats]
    score: FloatArray  # (S,) log p(c_s) + log sum_m lambda_m p(s|phi_m)
    ez: FloatArray | None  # (S, M, 2, r)
    ezz: FloatArray | None  # (S, M, 2, r, r)


def e_step(cand: Candidates, model: Model, p_c: float, max_span: int, *, moments: bool = False) -> EStep:
    """Run the E-step of Sec. III-C: candidate posteriors, responsibilities, log Z, factor moments."""
    ll, ez, ezz = log_likelihood(cand, model, moments=moments)
    logp = ll + model.log_prior[None]
    mix = logsumexp(logp, axis=1)
    resp = np.exp(logp - mix[:, None])
    score = mix + segment_log_prior(cand.span, p_c)
    alpha, log_z = forward_backward(cand, score, max_span)
    return EStep(alpha=alpha, resp=resp, log_z=log_z, score=score, ez=ez, ezz=ezz)


# ------------------------------------------------------------------------------------------------ statistics
@dataclass(eq=False)
class SuffStats:
    r"""Sufficient statistics of the M-step, summed over candidates; they add across partitions.

    ``P = (K+1)(1+r)`` is the size of :math:`\mathrm{vec}[\mu, L]`. About ``2 M P²`` floats (16 primitives,
    20 basis functions, r = 1: 56 k floats), whatever the number of tracks.
    """

    nm: FloatArray  # (M,) sum of omega
    pts: FloatArray  # (M,) sum of omega * interior samples
    rr: FloatArray  # (M, 2) sum of omega * rr
    h: FloatArray  # (M, 2, P, P)
    rhs: FloatArray  # (M, 2, P)
    g1: FloatArray  # (M, 2) sum of omega * goal
    g2: FloatArray  # (M, 2) sum of omega * goal^2
    v1: FloatArray  # (M,)
    v2: FloatArray  # (M,)
    log_lik: float = 0.0  # sum of log Z over tracks [nats]
    n_points: float = 0.0  # samples of the tracks
    w1: FloatArray | None = None  # (M, 2, K+1) sum of per-segment LS weights (initialisation only)
    w2: FloatArray | None = None  # (M, 2, K+1, K+1) their scatter (initialisation only)

    def __add__(self, other: SuffStats) -> SuffStats:
        kw: dict[str, Any] = {}
        for f in fields(self):
            va, vb = getattr(self, f.name), getattr(other, f.name)
            kw[f.name] = None if va is None or vb is None else va + vb
        return SuffStats(**kw)

    @staticmethod
    def total(parts: Sequence[SuffStats]) -> SuffStats:
        """Sum of per-partition statistics, in order."""
        return functools.reduce(operator.add, parts)


def suff_stats(cand: Candidates, omega: FloatArray, rank: int, ez: FloatArray | None = None,
               ezz: FloatArray | None = None) -> SuffStats:
    """M-step statistics from joint weights ω (S, M) and, for rank >= 1, the factor moments.

    With x = [1, z]: ``h = Σ ω η² E[xxᵀ] ⊗ G`` and ``rhs = vec(Σ ω η b E[x]ᵀ)`` (column-major), the normal
    equations of the mixture-of-factor-analysers M-step.
    """
    s, m = omega.shape
    k1 = cand.gram.shape[2]
    q = 1 + rank
    ex = np.ones((s, m, 2, q))
    exx = np.ones((s, m, 2, q, q))
    if rank > 0:
        assert ez is not None and ezz is not None
        ex[..., 1:] = ez
        exx[..., 0, 1:] = ez
        exx[..., 1:, 0] = ez
        exx[..., 1:, 1:] = ezz
    eta = cand.eta[:, None, :]  # (S, 1, 2)
    wx = (omega[:, :, None] * eta * eta)[..., None, None] * exx  # (S, M, 2, q, q)
    onehot = scipy.sparse.csr_matrix((np.ones(s), (cand.group, np.arange(s))), shape=(len(cand.lengths), s))
    u = np.asarray(onehot @ wx.reshape(s, -1)).reshape(len(cand.lengths), m, 2, q, q)
    h = np.einsum("gmdij,gdkl->mdikjl", u, cand.gram).reshape(m, 2, q * k1, q * k1)
    w1 = (omega[:, :, None] * eta)[..., None] * ex  # (S, M, 2, q)
    rhs = np.einsum("smdj,sdk->mdjk", w1, cand.bvec).reshape(m, 2, q * k1)
    return SuffStats(nm=omega.sum(axis=0), pts=omega.T @ cand.n_int, rr=omega.T @ cand.rr, h=h, rhs=rhs,
                     g1=omega.T @ cand.goal, g2=omega.T @ cand.goal**2, v1=omega.T @ cand.v_init,
                     v2=omega.T @ cand.v_init**2)


def segment_weights(cand: Candidates, sel: NDArray[np.intp]) -> FloatArray:
    """Each selected segment's own ridge least-squares [ν, w] of shape (len(sel), 2, K+1).

    Segments of one length share their Gram matrix, so there is one factorisation per length; the ridge is
    relative (1e-3 of the mean diagonal) and the forcing scale η only rescales the solution.
    """
    k1 = cand.gram.shape[2]
    out = np.zeros((len(sel), 2, k1))
    groups = cand.group[sel]
    for g in np.unique(groups):
        rows = np.flatnonzero(groups == g)
        for d in range(2):
            gram = cand.gram[g, d]
            lhs = gram + (1e-3 * np.trace(gram) / k1 + 1e-12) * np.eye(k1)
            sol = np.linalg.solve(lhs, cand.bvec[sel[rows], d].T).T  # (rows, K+1)
            out[rows, d] = sol / cand.eta[sel[rows], d][:, None]
    return out


def hard_stats(cand: Candidates, sel: NDArray[np.intp], labels: NDArray[np.intp], m: int) -> SuffStats:
    """Rank-0 statistics of a hard assignment of candidates ``sel`` to primitives ``labels``.

    Also the scatter of their own least-squares weights (to initialise factor directions).
    """
    omega = np.zeros((cand.size, m))
    omega[sel, labels] = 1.0
    st = suff_stats(cand, omega, 0)
    w = segment_weights(cand, sel)  # (n, 2, K+1)
    onehot = np.zeros((len(sel), m))
    onehot[np.arange(len(sel)), labels] = 1.0
    st.w1 = np.einsum("nm,ndk->mdk", onehot, w)
    st.w2 = np.einsum("nm,ndk,ndl->mdkl", onehot, w, w)
    return st


def m_step(st: SuffStats, cfg: SegmenterConfig, speed_ref: tuple[float, float], rank: int,
           previous: Model | None = None) -> Model:
    """Closed-form M-step from summed statistics (weighted GLS for [μ, L]; moments for the rest).

    A primitive that lost all its weight keeps its previous parameters; every variance has the floor of
    ``cfg`` (``noise_floor``, ``goal_floor``, ``speed_floor``).
    """
    m = st.nm.shape[0]
    p = st.rhs.shape[2]
    q = 1 + rank
    k1 = p // q
    alive = st.nm > 1e-8
    log_prior = np.log(np.maximum(st.nm, _TINY) / max(float(st.nm.sum()), _TINY))
    theta = np.zeros((m, 2, p))
    if previous is not None:
        theta[:, :, :k1] = previous.mu
        if rank > 0 and previous.rank == rank:
            theta[:, :, k1:] = np.swapaxes(previous.load, 2, 3).reshape(m, 2, rank * k1)
    ridge = 1e-9 * np.eye(p)  # absolute, as in mplib 0.2 (the default library is reproduced bit for bit)
    if np.any(alive):
        theta[alive] = np.linalg.solve(st.h[alive] + ridge, st.rhs[alive][..., None])[..., 0]
    ers = st.rr - 2.0 * np.einsum("mdp,mdp->md", theta, st.rhs) + np.einsum("mdp,mdpq,mdq->md", theta, st.h, theta)
    floor = np.asarray(cfg.noise_floor) ** 2
    sig2 = np.where(st.pts[:, None] > 1e-8, np.maximum(ers / np.maximum(st.pts, _TINY)[:, None], floor),
                    floor * 100)
    wsum = np.maximum(st.nm, _TINY)
    gmu = st.g1 / wsum[:, None]
    gs2 = np.maximum(st.g2 / wsum[:, None] - gmu**2, np.asarray(cfg.goal_floor) ** 2)
    vmu = st.v1 / wsum
    vs2 = np.maximum(st.v2 / wsum - vmu**2, cfg.speed_floor**2)
    if previous is not None:
        for arr, old in ((sig2, previous.sig2), (gmu, previous.gmu), (gs2, previous.gs2)):
            arr[~alive] = old[~alive]
        vmu[~alive], vs2[~alive] = previous.vmu[~alive], previous.vs2[~alive]
    mu = theta[:, :, :k1].copy()
    load = np.swapaxes(theta[:, :, k1:].reshape(m, 2, rank, k1), 2, 3).copy()
    return Model(log_prior=log_prior, mu=mu, load=load, sig2=sig2, gmu=gmu, gs2=gs2, vmu=vmu, vs2=vs2,
                 speed_ref=speed_ref)


def initial_from_hard(st: SuffStats, cfg: SegmenterConfig, speed_ref: tuple[float, float], rank: int) -> Model:
    """Build the initial model from :func:`hard_stats`: a fixed-shape M-step.

    For rank >= 1, the leading principal directions of each primitive's per-segment weights become its
    factor directions (probabilistic PCA).
    """
    model = m_step(st, cfg, speed_ref, 0)
    if rank == 0:
        return model
    assert st.w1 is not None and st.w2 is not None
    m, _, k1 = st.w1.shape
    n = np.maximum(st.nm, 1.0)[:, None, None]
    mean = st.w1 / n
    cov = st.w2 / n[..., None] - mean[..., :, None] * mean[..., None, :]
    vals, vecs = np.linalg.eigh(cov)  # ascending
    top = np.sqrt(np.maximum(vals[..., ::-1][..., :rank], 0.0))  # (M, 2, r)
    load = vecs[..., ::-1][..., :rank] * top[..., None, :]  # (M, 2, K+1, r)
    model.load = np.ascontiguousarray(load)
    return model


def speed_moments(cand: Candidates) -> FloatArray:
    """(count, Σ v_init, Σ v_init²) of the candidates: the reference density q(v_init) reduces from these."""
    return np.array([cand.size, float(cand.v_init.sum()), float((cand.v_init**2).sum())])


def speed_reference(moments: FloatArray) -> tuple[float, float]:
    """Return the reference density (mean, std >= 0.5) [m/s] of initial speeds from :func:`speed_moments`."""
    n, s1, s2 = (float(v) for v in moments)
    mean = s1 / max(n, 1.0)
    return mean, max(math.sqrt(max(s2 / max(n, 1.0) - mean * mean, 0.0)), 0.5)


def n_params(m: int, k: int, rank: int = 0) -> int:
    """Free parameters of an M-primitive mixture with K basis functions (for BIC)."""
    return m * (2 * (k + 1) * (1 + rank) + 2 + 4 + 2) + (m - 1)


# ------------------------------------------------------------------------------------------------ init
def _track_rng(seed: int | None, key: tuple[str, str, str]) -> np.random.Generator:
    """Return a generator per (seed, track): random proposals do not depend on how tracks are partitioned."""
    tag = zlib.crc32("\x1f".join(key).encode("utf-8"))
    return np.random.default_rng([0 if seed is None else int(seed), tag])


def init_selection(cand: Candidates, keep: float, seed: int | None) -> NDArray[np.intp]:
    """Candidates forming an initial segmentation: each initial cut kept with probability ``keep``.

    ``keep = 1`` gives the initial cut points (the paper's initialisation); ``keep < 1`` a random coarsening
    (merged spans), which starts EM near long segments when the initial cuts over-segment.
    """
    if keep >= 1.0:
        return np.flatnonzero(cand.span == 1)
    max_span = int(cand.span.max())
    index = _dense(cand, np.arange(cand.size, dtype=float), max_span, fill=-1.0).astype(np.intp)
    out = []
    for t, nb in enumerate(cand.n_boundaries):
        rng = _track_rng(seed, cand.keys[t])
        i = 0
        while i < nb - 1:
            span = 1
            while span < max_span and i + span < nb - 1 and rng.random() >= keep:
                span += 1
            out.append(index[t, i, span - 1])
            i += span
    return np.asarray(out, dtype=np.intp)


def init_features(cand: Candidates, sel: NDArray[np.intp], config: DMPConfig) -> FloatArray:
    """Return the k-means features (len(sel), 11) of the selected segments, unstandardised.

    v_init, goal, log T and the normalised least-squares shape at s = 0.2..0.8.
    """
    s_probe = np.array([0.2, 0.4, 0.6, 0.8])
    p11, p12, _, _ = _phi_free(s_probe, config.alpha_y, config.beta_y)
    design = np.concatenate([p12[:, None], _tables(_table_key(config)).interp(s_probe)], axis=1)  # (4, K+1)
    w = segment_weights(cand, sel)  # (n, 2, K+1)
    shape = w @ design.T + (1.0 - p11)[None, None, :] * (cand.goal[sel] / cand.eta[sel])[:, :, None]
    return np.column_stack([cand.v_init[sel], cand.goal[sel], np.log(cand.duration[sel]),
                            shape.reshape(len(sel), 8)])


# ------------------------------------------------------------------------------------------------ results
@dataclass(frozen=True, eq=False)
class TrackSegmentation:
    """The segmentation of one track.

    Attributes
    ----------
    key : tuple of str
        (location, scenario, track_id).
    n_states : int
        Samples of the track.
    initial_cuts : ndarray of int, shape (n1,)
        Candidate cut points C (sample indices).
    cuts : ndarray of int, shape (n2,)
        Active cut points d* (sample indices).
    bounds : ndarray of int, shape (n2 + 1, 2)
        Inclusive sample range [a, b] of each segment.
    labels : ndarray of int, shape (n2 + 1,)
        Most likely primitive of each segment.
    posterior : ndarray of shape (n2 + 1,)
        Posterior probability α_s of each chosen segment (EM), or of its label (EM-GMM).
    """

    key: tuple[str, str, str]
    n_states: int
    initial_cuts: NDArray[np.intp]
    cuts: NDArray[np.intp]
    bounds: NDArray[np.intp]
    labels: NDArray[np.intp]
    posterior: FloatArray

    @property
    def n1(self) -> int:
        """Number of initial (candidate) cut points."""
        return int(len(self.initial_cuts))

    @property
    def n2(self) -> int:
        """Number of active cut points."""
        return int(len(self.cuts))

    def to_dict(self) -> dict[str, Any]:
        """JSON-able summary."""
        return {"location": self.key[0], "scenario": self.key[1], "track_id": self.key[2],
                "n_states": self.n_states, "n1": self.n1, "n2": self.n2, "cuts": self.cuts.tolist(),
                "labels": self.labels.tolist(), "posterior": np.round(self.posterior, 4).tolist()}


@dataclass(eq=False)
class RangeStats:
    """Per-primitive training ranges of the MAP segments (min/max/sums: they reduce across partitions)."""

    count: FloatArray  # (M,)
    gmin: FloatArray  # (M, 2)
    gmax: FloatArray  # (M, 2)
    dmin: FloatArray  # (M,)
    dmax: FloatArray  # (M,)
    d1: FloatArray  # (M,)
    d2: FloatArray  # (M,)
    w1: FloatArray  # (M, 2, K) sum of per-segment weights
    w2: FloatArray  # (M, 2, K) sum of their squares
    nm: FloatArray  # (M,) posterior-weighted segment count

    def __add__(self, o: RangeStats) -> RangeStats:
        return RangeStats(count=self.count + o.count, gmin=np.minimum(self.gmin, o.gmin),
                          gmax=np.maximum(self.gmax, o.gmax), dmin=np.minimum(self.dmin, o.dmin),
                          dmax=np.maximum(self.dmax, o.dmax), d1=self.d1 + o.d1, d2=self.d2 + o.d2,
                          w1=self.w1 + o.w1, w2=self.w2 + o.w2, nm=self.nm + o.nm)

    @staticmethod
    def total(parts: Sequence[RangeStats]) -> RangeStats:
        """Reduce per-partition ranges, in order."""
        return functools.reduce(operator.add, parts)


def range_stats(cand: Candidates, sel: NDArray[np.intp], labels: NDArray[np.intp], nm: FloatArray) -> RangeStats:
    """Training ranges of segments ``sel`` assigned to primitives ``labels``; ``nm`` (M,) soft counts."""
    m = nm.shape[0]
    k = cand.gram.shape[2] - 1
    onehot = np.zeros((len(sel), m))
    onehot[np.arange(len(sel)), labels] = 1.0
    goals, durs = cand.goal[sel], cand.duration[sel]
    w = segment_weights(cand, sel)[:, :, 1:] if len(sel) else np.zeros((0, 2, k))
    gmin = np.full((m, 2), np.inf)
    gmax = np.full((m, 2), -np.inf)
    dmin = np.full(m, np.inf)
    dmax = np.full(m, -np.inf)
    np.minimum.at(gmin, labels, goals)
    np.maximum.at(gmax, labels, goals)
    np.minimum.at(dmin, labels, durs)
    np.maximum.at(dmax, labels, durs)
    return RangeStats(count=onehot.sum(axis=0), gmin=gmin, gmax=gmax, dmin=dmin, dmax=dmax, d1=onehot.T @ durs,
                      d2=onehot.T @ durs**2, w1=np.einsum("nm,ndk->mdk", onehot, w),
                      w2=np.einsum("nm,ndk->mdk", onehot, w * w), nm=nm.copy())


def decode(tracks: Sequence[Track], cuts: Sequence[NDArray[np.intp]], cand: Candidates, model: Model,
           p_c: float, max_span: int) -> tuple[list[TrackSegmentation], FloatArray, RangeStats]:
    """MAP (Viterbi) segmentation of every track, each segment labelled by its most likely primitive.

    Returns
    -------
    segmentations : list of TrackSegmentation
    log_z : ndarray of shape (n_tracks,)
        Log-likelihood of each track [nats].
    ranges : RangeStats
        Training ranges of the MAP segments per primitive.
    """
    est = e_step(cand, model, p_c, max_span)
    chosen = viterbi(cand, est.score, max_span)
    sel_all = np.flatnonzero(chosen)
    hard = np.argmax(est.resp, axis=1)
    out = []
    idx_by_track = np.split(sel_all[np.argsort(cand.track[chosen], kind="stable")],
                            np.cumsum(np.bincount(cand.track[chosen], minlength=len(tracks)))[:-1])
    for t, (trk, c) in enumerate(zip(tracks, cuts, strict=True)):
        sel = idx_by_track[t]
        sel = sel[np.argsort(cand.a[sel])]
        bounds = np.stack([cand.a[sel], cand.b[sel]], axis=1)
        out.append(TrackSegmentation(key=trk.key, n_states=trk.n, initial_cuts=np.asarray(c, dtype=np.intp),
                                     cuts=cand.a[sel][1:].astype(np.intp), bounds=bounds.astype(np.intp),
                                     labels=hard[sel].astype(np.intp), posterior=est.alpha[sel]))
    nm = (est.alpha[:, None] * est.resp).sum(axis=0)
    return out, est.log_z, range_stats(cand, sel_all, hard[sel_all], nm)


# ------------------------------------------------------------------------------------------------ library
def library_from_model(model: Model, ranges: RangeStats, cfg: SegmenterConfig, dt: float,
                       provenance: dict[str, Any], noise: Any = None) -> MotionPrimitiveLibrary:
    """Turn mixture parameters into library primitives, with training ranges from the MAP segments.

    ``noise`` is the noise model the primitives were fitted under (default: ``cfg.noise_start``).
    """
    k = cfg.dmp.n_basis
    prims = []
    for j in range(model.m):
        cnt = float(ranges.count[j])
        if cnt >= 1:
            gmin, gmax = ranges.gmin[j].copy(), ranges.gmax[j].copy()
            dmin, dmax = float(ranges.dmin[j]), float(ranges.dmax[j])
            dmean = float(ranges.d1[j] / cnt)
            dstd = math.sqrt(max(float(ranges.d2[j] / cnt) - dmean * dmean, 0.0))
            wmean = ranges.w1[j] / cnt
            wstd = np.sqrt(np.maximum(ranges.w2[j] / cnt - wmean**2, 0.0))
        else:
            sd = np.sqrt(model.gs2[j])
            gmin, gmax = model.gmu[j] - 2 * sd, model.gmu[j] + 2 * sd
            dmean = float(np.sum(ranges.d1) / max(float(np.sum(ranges.count)), 1.0))
            dstd = 0.5 * dmean
            dmin, dmax = max(dmean - dstd, 0.5), dmean + dstd
            wstd = np.zeros((2, k))
        # the file format caps durations (one env step drives one primitive): longer training segments
        # (long cruises) are represented by their first MAX_DURATION_S seconds
        dmin = min(max(dmin, 1e-3), MAX_DURATION_S)
        dmax = min(max(dmax, dmin), MAX_DURATION_S)
        dmean = min(dmean, MAX_DURATION_S)
        dstd = min(dstd, MAX_DURATION_S)
        weights, nu = model.mu[j, :, 1:], model.mu[j, :, 0]
        peak = mean_heading_peak(cfg.dmp, weights, nu, model.gmu[j], max(dmean, 1e-2), dt)
        factors = np.moveaxis(model.load[j], 2, 0).copy()  # (r, 2, K+1)
        prims.append(Primitive(
            weights=weights.copy(), weights_std=wstd, v_init_mean=float(model.vmu[j]),
            v_init_std=float(math.sqrt(model.vs2[j])), yd0_mean=nu.copy(),
            goal_mean=model.gmu[j].copy(), goal_std=np.sqrt(model.gs2[j]), goal_min=gmin, goal_max=gmax,
            duration_mean=dmean, duration_std=dstd, duration_min=dmin, duration_max=dmax,
            n_segments=float(ranges.nm[j]), noise_std=np.sqrt(model.sig2[j]),
            description=describe_primitive(model.gmu[j], float(model.vmu[j]), dmean, peak,
                                           goal_range=(gmin, gmax), duration_range=(dmin, dmax)),
            shape_factors=factors))
    return MotionPrimitiveLibrary(cfg.dmp, prims, np.exp(model.log_prior), dt, provenance,
                                  segmentation=cfg.params(model.speed_ref, noise))


def model_from_library(lib: MotionPrimitiveLibrary) -> Model:
    """Return the mixture behind a library (its ``segmentation`` gives the reference speed density).

    A library whose primitives carry shape factors of different ranks is padded with zero factors.
    """
    prims = lib.primitives
    k1 = lib.config.n_basis + 1
    mu = np.stack([np.concatenate([p.yd0_mean[:, None], p.weights], axis=1) for p in prims])
    rank = max(p.shape_factors.shape[0] for p in prims) if lib.segmentation.likelihood == "family" else 0
    load = np.zeros((len(prims), 2, k1, rank))
    for j, p in enumerate(prims):
        r = min(p.shape_factors.shape[0], rank)
        if r:
            load[j, :, :, :r] = np.moveaxis(p.shape_factors[:r], 0, 2)
    return Model(log_prior=np.log(np.maximum(lib.prior, 1e-300)), mu=mu, load=load,
                 sig2=np.stack([np.maximum(p.noise_std, 1e-6) ** 2 for p in prims]),
                 gmu=np.stack([p.goal_mean for p in prims]),
                 gs2=np.stack([np.maximum(p.goal_std, 1e-3) ** 2 for p in prims]),
                 vmu=np.array([p.v_init_mean for p in prims]),
                 vs2=np.array([max(p.v_init_std, 0.1) ** 2 for p in prims]),
                 speed_ref=lib.segmentation.speed_ref)

