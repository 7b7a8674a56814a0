r"""Probabilistic segmentation of driving logs into motion primitives (the paper's Sec. III-C).

EM alternates between weighting every candidate segment by its posterior and refitting the library
mixture :math:`p(s|\Phi) = \sum_m \lambda_m p(s|\phi_m)`.

Candidate segments
------------------
A track with initial cut points :math:`C = \{c_1 < \dots < c_k\}` (:func:`mplib._cuts.initial_cuts`) has
boundaries :math:`b_0 = 0, b_1 = c_1, \dots, b_{k+1} = n-1`. A segmentation keeps a subset of the interior
boundaries; a candidate segment runs from :math:`b_i` to :math:`b_j` with span :math:`1 \le j - i \le L`
(``max_span``) and deactivates the :math:`c_s = j - i - 1` cut points inside it. Its prior is the paper's
:math:`p(c_s) = (1 - p_c)^{c_s} p_c`.

Segment likelihood :math:`p(s|\phi_m)`
--------------------------------------
Competing segmentations cover the same samples, so :math:`p(s|\phi_m)` is a density over the segment's own
samples, each sample of a track counted exactly once:

* its end sample, i.e. the goal :math:`g = y(T)`, under the primitive's goal density
  :math:`\mathcal N(g; \mu_{g,m}, \mathrm{diag}\,s^2_{g,m})`;
* its interior samples under i.i.d. Gaussian residuals :math:`\mathcal N(y_i; \hat y_m(s_i), \sigma^2_m)` around
  primitive m *retargeted to the segment's own g and T* (its start is the previous segment's end);
* its initial speed as the likelihood ratio :math:`\mathcal N(v_{init}; \mu_{v,m}, s^2_{v,m}) / q(v_{init})`,
  where q is a fixed reference density of start speeds (a Gaussian fitted once to all candidates). The ratio
  lets v_init inform which primitive applies without charging each extra segment for a new "observation".

An extra cut therefore turns an interior sample, explained by the narrow residual density, into an end
sample explained by the broader goal density; more segments win only where the shapes fit better, and
neither more nor fewer segments are favoured per se (``tests/test_segment.py`` checks both directions).

Because the retargeted rollout is linear in the primitive's parameters (:mod:`mplib._dmp`),

.. math:: \hat y_m(s) = g\,(1 - p_{11}(s)) + \eta \odot \big(p_{12}(s)\,\nu_m + R(s)\,w_m\big),

with the universal responses R, the free response :math:`p_{11}, p_{12}` and the normalised initial velocity
:math:`\nu_m`, the residual sum of squares for *all* primitives follows from per-segment sufficient
statistics (:math:`\|r\|^2`, :math:`b = \tilde R^\top r`) and a Gram matrix that depends on the segment length
only. The E-step costs :math:`O(S M K)`, independent of the number of samples.

E-step
------
The segmentation factorises over segments, so a forward-backward pass over the boundaries (semi-Markov,
maximum span L) gives every candidate's posterior :math:`\alpha_s` exactly, in log space, without enumerating
the :math:`2^{|C|}` subsets; the pass is vectorised across tracks. The mixture responsibilities
:math:`r_{sm}` give the joint weights :math:`\omega_{sm} = \alpha_s r_{sm}`.

M-step
------
Closed form: :math:`\lambda_m \propto \sum_s \omega_{sm}`; :math:`[\nu_m, w_m]` by weighted generalised least
squares; :math:`\sigma^2_m`, goal and speed moments by weighted averages, each with a documented floor. The
log-likelihood :math:`\sum_{tracks} \log Z` never decreases (a test checks it). Decoding: the Viterbi
(MAP) segmentation gives the active cut points :math:`d^*` (``n2``) and each segment's most likely primitive.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.sparse
from numpy.typing import NDArray

from mplib._cuts import CutConfig, initial_cuts
from mplib._dmp import DMPConfig, _phi_free, _table_key, _tables, forcing_scale
from mplib._library import MotionPrimitiveLibrary, Primitive, describe_primitive, mean_heading_peak
from mplib._logs import Track
from mplib.errors import NotFittedError, ParameterError

__all__ = [
    "SegmenterConfig",
    "ProbabilisticSegmenter",
    "TrackSegmentation",
    "segment_with_library",
    "initial_library",
    "candidate_statistics",
]

FloatArray = NDArray[np.float64]
_LOG2PI = math.log(2.0 * math.pi)
_RESTART_ITER = 8  # EM iterations of each restart before the best one continues
_RESTART_KEEP = (1.0, 1.0, 0.5, 1.0)  # cut keep probability of each restart's initial segmentation


@dataclass(frozen=True)
class SegmenterConfig:
    """Hyperparameters of the probabilistic segmentation.

    Parameters
    ----------
    n_primitives : int or None
        Library size M; ``None`` chooses M by BIC over ``bic_range``.
    bic_range : tuple of int
        Candidate library sizes for BIC.
    p_c : float
        Segment prior parameter of :math:`p(c_s) = (1-p_c)^{c_s} p_c`, in (0, 1].
    max_span : int
        Longest candidate segment, in initial segments (L).
    n_init : int
        EM restarts; the run with the highest log-likelihood wins (EM only finds a local optimum). Restarts
        start from k-means (each its own seed) on the initial segmentation, the third on a random coarsening
        of it that keeps each cut with probability 0.5; each runs 8 iterations, then the best one continues
        to convergence.
    max_iter : int
        Maximum EM iterations.
    tol : float
        Convergence tolerance on the change of the log-likelihood per sample [nats].
    noise_floor : tuple of float
        Floor of the residual standard deviation (Δθ [rad], Δv [m/s]).
    goal_floor : tuple of float
        Floor of the goal standard deviation (Δθ [rad], Δv [m/s]).
    speed_floor : float
        Floor of the initial-speed standard deviation [m/s].
    cuts : CutConfig
        Initial cut point detector.
    dmp : DMPConfig
        DMP representation.
    """

    n_primitives: int | None = 16
    bic_range: tuple[int, ...] = (4, 8, 12, 16, 20, 26)
    p_c: float = 0.5
    max_span: int = 8
    n_init: int = 4
    max_iter: int = 60
    tol: float = 1e-4  # [nats per sample]
    noise_floor: tuple[float, float] = (0.002, 0.01)  # [rad], [m/s]
    goal_floor: tuple[float, float] = (0.01, 0.05)  # [rad], [m/s]
    speed_floor: float = 0.3  # [m/s]
    cuts: CutConfig = field(default_factory=CutConfig)
    dmp: DMPConfig = field(default_factory=DMPConfig)

    def __post_init__(self) -> None:
        name = type(self).__name__
        if self.n_primitives is not None and (not isinstance(self.n_primitives, int)
                                              or isinstance(self.n_primitives, bool)
                                              or not 1 <= self.n_primitives <= 500):
            raise ParameterError(f"The 'n_primitives' parameter of {name} must be an int in [1, 500] or None. "
                                 f"Got {self.n_primitives!r} instead.")
        if not self.bic_range or any(not isinstance(m, int) or m < 1 for m in self.bic_range):
            raise ParameterError(f"The 'bic_range' parameter of {name} must be a non-empty tuple of ints >= 1. "
                                 f"Got {self.bic_range!r} instead.")
        if not isinstance(self.p_c, (int, float)) or not 0.0 < float(self.p_c) <= 1.0:
            raise ParameterError(f"The 'p_c' parameter of {name} must be a float in (0, 1]. Got {self.p_c!r} "
                                 "instead.")
        if not isinstance(self.max_span, int) or not 1 <= self.max_span <= 50:
            raise ParameterError(f"The 'max_span' parameter of {name} must be an int in [1, 50]. "
                                 f"Got {self.max_span!r} instead.")
        if not isinstance(self.n_init, int) or self.n_init < 1:
            raise ParameterError(f"The 'n_init' parameter of {name} must be an int >= 1. "
                                 f"Got {self.n_init!r} instead.")
        if not isinstance(self.max_iter, int) or self.max_iter < 0:
            raise ParameterError(f"The 'max_iter' parameter of {name} must be an int >= 0. "
                                 f"Got {self.max_iter!r} instead.")
        if not isinstance(self.tol, (int, float)) or not self.tol >= 0:
            raise ParameterError(f"The 'tol' parameter of {name} must be a float >= 0. Got {self.tol!r} instead.")

    def to_dict(self) -> dict[str, Any]:
        """Return a JSON-able dictionary."""
        d = dataclasses.asdict(self)
        d["cuts"] = dataclasses.asdict(self.cuts)
        d["dmp"] = self.dmp.to_dict()
        return d


# ------------------------------------------------------------------------------------------------ candidates
@dataclass(eq=False)
class _Candidates:
    """Sufficient statistics of every candidate segment of a set of tracks (S candidates)."""

    track: NDArray[np.intp]  # (S,) track index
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
    rr: FloatArray  # (S, 2) sum of squared residuals of the goal-only response
    bvec: FloatArray  # (S, 2, K+1) design^T residual
    group: NDArray[np.intp]  # (S,) index into lengths / gram
    lengths: NDArray[np.intp]  # (G,) distinct n
    gram: FloatArray  # (G, K+1, K+1)
    n_boundaries: NDArray[np.intp]  # (n_tracks,)
    boundaries: list[NDArray[np.intp]]  # per track, sample index of each boundary

    @property
    def size(self) -> int:
        return int(self.track.shape[0])


def _design(n: int, config: DMPConfig) -> tuple[FloatArray, FloatArray]:
    """Interior rows (n-2,) of the goal response a(s) and the design [p12(s), R(s)] of shape (n-2, K+1)."""
    s = np.linspace(0.0, 1.0, n)[1:-1]
    p11, p12, _, _ = _phi_free(s, config.alpha_y, config.beta_y)
    rmat = _tables(_table_key(config)).interp(s)
    return 1.0 - p11, np.concatenate([p12[:, None], rmat], axis=1)


def candidate_statistics(tracks: Sequence[Track], cuts: Sequence[NDArray[np.intp]], max_span: int,
                         config: DMPConfig) -> _Candidates:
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
    gram = np.zeros((len(lengths), k1, k1))
    order = np.argsort(group, kind="stable")
    splits = np.flatnonzero(np.diff(group[order])) + 1
    for gi, members in zip(range(len(lengths)), np.split(order, splits), strict=True):
        nn = int(lengths[gi])
        if nn <= 2:
            continue
        agoal, design = _design(nn, config)
        idx = ga[members][:, None] + np.arange(1, nn - 1)[None, :]  # (G, n-2) global sample indices
        y = np.stack([theta[idx] - theta[ga[members]][:, None], speed[idx] - speed[ga[members]][:, None]],
                     axis=2)  # (G, n-2, 2)
        r = y - goal[members][:, None, :] * agoal[None, :, None]
        # The shared start sample's noise enters every interior sample: residual covariance
        # σ²(I + 11ᵀ). Whitening it (Sherman-Morrison) only changes the sufficient statistics.
        c = design.sum(axis=0)  # (K+1,)
        rsum = r.sum(axis=1)  # (G, 2)
        denom = 1.0 + (nn - 2)
        gram[gi] = design.T @ design - np.outer(c, c) / denom
        rr[members] = np.einsum("gid,gid->gd", r, r) - rsum**2 / denom
        bvec[members] = np.einsum("gid,ik->gdk", r, design) - rsum[:, :, None] * c[None, None, :] / denom
    return _Candidates(track=track, i=np.concatenate(i_l).astype(np.intp), span=np.concatenate(sp_l).astype(np.intp),
                       a=a, b=b, n=n, n_int=np.maximum(n - 2, 0).astype(float), v_init=v_init, goal=goal,
                       duration=duration, eta=eta, rr=rr, bvec=bvec, group=group.astype(np.intp),
                       lengths=lengths.astype(np.intp), gram=gram,
                       n_boundaries=np.array([len(bd) for bd in boundaries], dtype=np.intp),
                       boundaries=boundaries)


# ------------------------------------------------------------------------------------------------ model
@dataclass(eq=False)
class _Model:
    """Mixture parameters (M primitives)."""

    log_prior: FloatArray  # (M,)
    wt: FloatArray  # (M, 2, K+1): [nu, w]
    sig2: FloatArray  # (M, 2)
    gmu: FloatArray  # (M, 2)
    gs2: FloatArray  # (M, 2)
    vmu: FloatArray  # (M,)
    vs2: FloatArray  # (M,)
    speed_ref: tuple[float, float]  # fixed reference density of v_init (mean, std) [m/s]

    @property
    def m(self) -> int:
        return int(self.log_prior.shape[0])


def logsumexp(a: FloatArray, axis: int) -> FloatArray:
    """Log of the sum of exponentials along ``axis`` (all ``-inf`` gives ``-inf``); faster than SciPy's."""
    top = np.max(a, axis=axis, keepdims=True)
    top = np.where(np.isfinite(top), top, 0.0)
    with np.errstate(divide="ignore"):
        out = np.log(np.sum(np.exp(a - top), axis=axis)) + np.squeeze(top, axis=axis)
    return np.asarray(out)


def _rss(cand: _Candidates, wt: FloatArray) -> FloatArray:
    """Residual sum of squares (S, M, 2) of every candidate under every retargeted primitive."""
    cross = np.stack([cand.bvec[:, d, :] @ wt[:, d, :].T for d in range(2)], axis=2)  # (S, M, 2)
    quad = np.einsum("mdk,gkl,mdl->gmd", wt, cand.gram, wt)  # (G, M, 2)
    eta = cand.eta[:, None, :]
    return np.maximum(cand.rr[:, None, :] - 2.0 * eta * cross + eta * eta * quad[cand.group], 0.0)


def _log_lik(cand: _Candidates, model: _Model) -> FloatArray:
    """Log p(s | φ_m) of shape (S, M)."""
    rss = _rss(cand, model.wt)
    ll = -0.5 * (cand.n_int[:, None, None] * (_LOG2PI + np.log(model.sig2))[None] + rss / model.sig2[None]
                 + np.log1p(cand.n_int)[:, None, None])
    out = ll.sum(axis=2)
    gd = cand.goal[:, None, :] - model.gmu[None]
    out += (-0.5 * (_LOG2PI + np.log(model.gs2))[None] - 0.5 * gd * gd / model.gs2[None]).sum(axis=2)
    vd = cand.v_init[:, None] - model.vmu[None]
    out += -0.5 * (np.log(model.vs2)[None] + vd * vd / model.vs2[None])
    mu0, sd0 = model.speed_ref
    out -= (-math.log(sd0) - 0.5 * ((cand.v_init - mu0) / sd0) ** 2)[:, None]
    return np.asarray(out)


def _segment_log_prior(span: NDArray[np.intp], p_c: float) -> FloatArray:
    skipped = (span - 1).astype(float)
    with np.errstate(divide="ignore"):
        log_q = math.log1p(-p_c) if p_c < 1.0 else -np.inf
    out = np.where(skipped > 0, skipped * log_q, 0.0) + math.log(p_c)
    return np.asarray(out, dtype=float)


def _dense(cand: _Candidates, values: FloatArray, max_span: int, fill: float = -np.inf) -> FloatArray:
    nb_max = int(cand.n_boundaries.max())
    dense = np.full((len(cand.n_boundaries), nb_max, max_span), fill)
    dense[cand.track, cand.i, cand.span - 1] = values
    return dense


def _forward_backward(cand: _Candidates, seg_score: FloatArray, max_span: int
                      ) -> tuple[FloatArray, FloatArray]:
    """Posterior α_s of every candidate (S,) and log Z per track, exact, vectorised across tracks."""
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


def _viterbi(cand: _Candidates, seg_score: FloatArray, max_span: int) -> NDArray[np.bool_]:
    """Boolean mask (S,) of the candidates in each track's MAP segmentation."""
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


def _e_step(cand: _Candidates, model: _Model, p_c: float, max_span: int
            ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Return (alpha (S,), resp (S, M), log Z per track, segment scores (S,))."""
    logp = _log_lik(cand, model) + model.log_prior[None]
    mix = logsumexp(logp, axis=1)
    resp = np.exp(logp - mix[:, None])
    score = mix + _segment_log_prior(cand.span, p_c)
    alpha, log_z = _forward_backward(cand, score, max_span)
    return alpha, resp, log_z, score


def _m_step(cand: _Candidates, omega: FloatArray, cfg: SegmenterConfig, speed_ref: tuple[float, float],
            previous: _Model | None = None) -> _Model:
    """Closed-form weighted refit of the mixture from joint weights ω (S, M)."""
    m = omega.shape[1]
    k1 = cand.gram.shape[1]
    nm = omega.sum(axis=0)  # (M,)
    alive = nm > 1e-8
    tiny = 1e-12
    log_prior = np.log(np.maximum(nm, tiny) / max(nm.sum(), tiny))
    # [nu, w] by weighted generalised least squares, per primitive and dimension
    onehot = scipy.sparse.csr_matrix((np.ones(cand.size), (cand.group, np.arange(cand.size))),
                                     shape=(len(cand.lengths), cand.size))
    wt = np.zeros((m, 2, k1)) if previous is None else previous.wt.copy()
    ridge = 1e-9 * np.eye(k1)
    for d in range(2):
        u = onehot @ (omega * (cand.eta[:, d] ** 2)[:, None])  # (G, M)
        h = np.einsum("gm,gkl->mkl", u, cand.gram) + ridge  # (M, K+1, K+1)
        rhs = (omega * cand.eta[:, d][:, None]).T @ cand.bvec[:, d, :]  # (M, K+1)
        sol = np.linalg.solve(h[alive], rhs[alive][..., None])[..., 0]
        wt[alive, d] = sol
    rss = _rss(cand, wt)  # (S, M, 2)
    pts = omega.T @ cand.n_int  # (M,)
    sig2 = np.einsum("sm,smd->md", omega, rss) / np.maximum(pts, tiny)[:, None]
    floor = np.asarray(cfg.noise_floor) ** 2
    sig2 = np.where(pts[:, None] > 1e-8, np.maximum(sig2, floor), floor * 100)
    wsum = np.maximum(nm, tiny)
    gmu = omega.T @ cand.goal / wsum[:, None]
    gs2 = np.einsum("sm,smd->md", omega, (cand.goal[:, None, :] - gmu[None]) ** 2) / wsum[:, None]
    gs2 = np.maximum(gs2, np.asarray(cfg.goal_floor) ** 2)
    vmu = omega.T @ cand.v_init / wsum
    vs2 = np.maximum(np.einsum("sm,sm->m", omega, (cand.v_init[:, None] - vmu[None]) ** 2) / wsum,
                     cfg.speed_floor**2)
    if previous is not None:  # a component that lost all its weight keeps its last parameters
        for arr, old in ((sig2, previous.sig2), (gmu, previous.gmu), (gs2, previous.gs2)):
            arr[~alive] = old[~alive]
        vmu[~alive], vs2[~alive] = previous.vmu[~alive], previous.vs2[~alive]
    return _Model(log_prior=log_prior, wt=wt, sig2=sig2, gmu=gmu, gs2=gs2, vmu=vmu, vs2=vs2,
                  speed_ref=speed_ref)


def _segment_weights(cand: _Candidates, sel: NDArray[np.intp]) -> FloatArray:
    """Each selected segment's own ridge least-squares [ν, w] of shape (len(sel), 2, K+1).

    Segments of one length share their Gram matrix, so there is one factorisation per length; the ridge is
    relative (1e-3 of the mean diagonal) and the forcing scale η only rescales the solution.
    """
    k1 = cand.gram.shape[1]
    out = np.zeros((len(sel), 2, k1))
    groups = cand.group[sel]
    for g in np.unique(groups):
        rows = np.flatnonzero(groups == g)
        gram = cand.gram[g]
        lhs = gram + (1e-3 * np.trace(gram) / k1 + 1e-12) * np.eye(k1)
        rhs = cand.bvec[sel[rows]].reshape(-1, k1).T  # (K+1, rows*2)
        sol = np.linalg.solve(lhs, rhs).T.reshape(len(rows), 2, k1)
        out[rows] = sol / cand.eta[sel[rows]][:, :, None]
    return out


def _segment_shape_features(cand: _Candidates, sel: NDArray[np.intp], config: DMPConfig) -> FloatArray:
    """Per-segment least-squares shape (normalised rollout at s = 0.2..0.8), shape (len(sel), 8)."""
    s_probe = np.array([0.2, 0.4, 0.6, 0.8])
    p11, p12, _, _ = _phi_free(s_probe, config.alpha_y, config.beta_y)
    design = np.concatenate([p12[:, None], _tables(_table_key(config)).interp(s_probe)], axis=1)  # (4, K+1)
    w = _segment_weights(cand, sel)  # (n, 2, K+1)
    feats = w @ design.T + (1.0 - p11)[None, None, :] * (cand.goal[sel] / cand.eta[sel])[:, :, None]
    return np.asarray(feats.reshape(len(sel), 8))


def _random_coarsening(cand: _Candidates, keep: float, rng: np.random.Generator) -> NDArray[np.intp]:
    """Candidates forming a random segmentation that keeps each initial cut with probability ``keep``."""
    index = _dense(cand, np.arange(cand.size, dtype=float), int(cand.span.max()), fill=-1.0).astype(np.intp)
    max_span = int(cand.span.max())
    out = []
    for t, nb in enumerate(cand.n_boundaries):
        i = 0
        while i < nb - 1:
            span = 1
            while span < max_span and i + span < nb - 1 and rng.random() >= keep:
                span += 1
            out.append(index[t, i, span - 1])
            i += span
    return np.asarray(out, dtype=np.intp)


def _initial_model(cand: _Candidates, m: int, cfg: SegmenterConfig, seed: int | None, keep: float = 1.0
                   ) -> tuple[_Model, FloatArray]:
    """Build the initial mixture by k-means on the segments of an initial segmentation.

    With ``keep = 1`` the segments are those of the initial cut points (the paper's initialisation); with
    ``keep < 1`` each initial cut is kept with that probability (a random coarsening), which gives EM a
    start near long segments when the initial cut points are heavily over-segmented.
    """
    from sklearn.cluster import KMeans

    rng = np.random.default_rng(seed)
    sel = np.flatnonzero(cand.span == 1) if keep >= 1.0 else _random_coarsening(cand, keep, rng)
    feats = np.column_stack([cand.v_init[sel], cand.goal[sel], np.log(cand.duration[sel]),
                             _segment_shape_features(cand, sel, cfg.dmp)])
    feats = (feats - feats.mean(axis=0)) / np.maximum(feats.std(axis=0), 1e-9)
    n_clusters = min(m, len(sel))
    labels = KMeans(n_clusters=n_clusters, n_init=1, random_state=seed).fit_predict(feats)
    omega = np.zeros((cand.size, m))
    omega[sel, labels] = 1.0
    speed_ref = _speed_reference(cand)
    return _m_step(cand, omega, cfg, speed_ref), omega


def _speed_reference(cand: _Candidates) -> tuple[float, float]:
    return float(np.mean(cand.v_init)), max(float(np.std(cand.v_init)), 0.5)


def _n_params(m: int, k: int) -> int:
    return m * (2 * (k + 1) + 2 + 4 + 2) + (m - 1)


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


def _decode(tracks: Sequence[Track], cuts: Sequence[NDArray[np.intp]], cand: _Candidates, model: _Model,
            p_c: float, max_span: int) -> tuple[list[TrackSegmentation], FloatArray, NDArray[np.bool_]]:
    alpha, resp, log_z, score = _e_step(cand, model, p_c, max_span)
    chosen = _viterbi(cand, score, max_span)
    out = []
    idx_by_track = np.split(np.flatnonzero(chosen)[np.argsort(cand.track[chosen], kind="stable")],
                            np.cumsum(np.bincount(cand.track[chosen], minlength=len(tracks)))[:-1])
    for t, (trk, c) in enumerate(zip(tracks, cuts, strict=True)):
        sel = idx_by_track[t]
        sel = sel[np.argsort(cand.a[sel])]
        bounds = np.stack([cand.a[sel], cand.b[sel]], axis=1)
        out.append(TrackSegmentation(key=trk.key, n_states=trk.n, initial_cuts=np.asarray(c, dtype=np.intp),
                                     cuts=cand.a[sel][1:].astype(np.intp), bounds=bounds.astype(np.intp),
                                     labels=np.argmax(resp[sel], axis=1).astype(np.intp),
                                     posterior=alpha[sel]))
    return out, log_z, chosen


def _library_from_model(model: _Model, cand: _Candidates, omega: FloatArray, chosen: NDArray[np.bool_],
                        resp: FloatArray, cfg: SegmenterConfig, dt: float, provenance: dict[str, Any]
                        ) -> MotionPrimitiveLibrary:
    """Turn mixture parameters into library primitives, with training ranges from the MAP segments."""
    m = model.m
    hard = np.argmax(resp, axis=1)
    k = cfg.dmp.n_basis
    nm = omega.sum(axis=0)
    prims = []
    # per-segment LS weights give the spread of the shape within a primitive
    sel_all = np.flatnonzero(chosen)
    seg_w = _segment_weights(cand, sel_all)
    for j in range(m):
        mine = sel_all[hard[sel_all] == j]
        if len(mine) >= 1:
            goals, durs = cand.goal[mine], cand.duration[mine]
            gmin, gmax = goals.min(axis=0), goals.max(axis=0)
            dmin, dmax = float(durs.min()), float(durs.max())
            wstd = seg_w[hard[sel_all] == j].std(axis=0)[:, 1:]
            dmean, dstd = float(durs.mean()), float(durs.std())
        else:
            sd = np.sqrt(model.gs2[j])
            gmin, gmax = model.gmu[j] - 2 * sd, model.gmu[j] + 2 * sd
            w_dur = omega[:, j] / max(nm[j], 1e-12)
            dmean = float(w_dur @ cand.duration) if nm[j] > 1e-8 else float(np.median(cand.duration))
            dstd = 0.5 * dmean
            dmin, dmax = max(dmean - dstd, 0.5), dmean + dstd
            wstd = np.zeros((2, k))
        dmin = max(dmin, 1e-3)
        dmax = max(dmax, dmin)
        peak = mean_heading_peak(cfg.dmp, model.wt[j, :, 1:], model.wt[j, :, 0], model.gmu[j],
                                 max(dmean, 1e-2), dt)
        prims.append(Primitive(
            weights=model.wt[j, :, 1:].copy(), weights_std=wstd, v_init_mean=float(model.vmu[j]),
            v_init_std=float(math.sqrt(model.vs2[j])), yd0_mean=model.wt[j, :, 0].copy(),
            goal_mean=model.gmu[j].copy(), goal_std=np.sqrt(model.gs2[j]), goal_min=gmin, goal_max=gmax,
            duration_mean=dmean, duration_std=dstd, duration_min=dmin, duration_max=dmax,
            n_segments=float(nm[j]), noise_std=np.sqrt(model.sig2[j]),
            description=describe_primitive(model.gmu[j], float(model.vmu[j]), dmean, peak)))
    prov = dict(provenance)
    prov["segmentation"] = {"p_c": cfg.p_c, "max_span": cfg.max_span, "speed_ref": list(model.speed_ref),
                            "cuts": dataclasses.asdict(cfg.cuts), "goal_std": model.gs2.tolist()}
    return MotionPrimitiveLibrary(cfg.dmp, prims, np.exp(model.log_prior), dt, prov)


def _model_from_library(lib: MotionPrimitiveLibrary) -> _Model:
    seg = lib.provenance.get("segmentation", {})
    prims = lib.primitives
    wt = np.stack([np.concatenate([p.yd0_mean[:, None], p.weights], axis=1) for p in prims])
    speed_ref = tuple(seg.get("speed_ref", (float(np.mean([p.v_init_mean for p in prims])), 5.0)))
    return _Model(log_prior=np.log(np.maximum(lib.prior, 1e-300)), wt=wt,
                  sig2=np.stack([p.noise_std**2 for p in prims]),
                  gmu=np.stack([p.goal_mean for p in prims]),
                  gs2=np.stack([np.maximum(p.goal_std, 1e-3) ** 2 for p in prims]),
                  vmu=np.array([p.v_init_mean for p in prims]),
                  vs2=np.array([max(p.v_init_std, 0.1) ** 2 for p in prims]),
                  speed_ref=(float(speed_ref[0]), float(speed_ref[1])))


# ------------------------------------------------------------------------------------------------ estimator
def _check_tracks(tracks: Sequence[Track]) -> None:
    if len(tracks) == 0:
        raise ParameterError("Segmentation needs at least one track. Got 0 instead.")


def _resolve_cuts(tracks: Sequence[Track], candidate_cuts: Sequence[Any] | None, cut_config: CutConfig
                  ) -> list[NDArray[np.intp]]:
    if candidate_cuts is None:
        return [initial_cuts(t, cut_config) for t in tracks]
    if len(candidate_cuts) != len(tracks):
        raise ParameterError(f"'candidate_cuts' must hold one array per track ({len(tracks)}). "
                             f"Got {len(candidate_cuts)} instead.")
    out = []
    for t, c in zip(tracks, candidate_cuts, strict=True):
        arr = np.unique(np.asarray(c, dtype=np.intp))
        if arr.size and (arr[0] < 1 or arr[-1] > t.n - 2):
            raise ParameterError(f"Candidate cut points of track {t.key} must lie in [1, {t.n - 2}]. "
                                 f"Got [{arr[0]}, {arr[-1]}] instead.")
        out.append(arr)
    return out


class ProbabilisticSegmenter:
    """EM segmentation of tracks into motion primitives, learning the library jointly (Sec. III-C).

    Parameters
    ----------
    config : SegmenterConfig
        Hyperparameters.
    seed : int or None
        Seed of the k-means initialisation; the same seed gives the same library.
    progress : bool
        Show a progress bar over EM iterations (stderr) with the log-likelihood.

    Attributes
    ----------
    library_ : MotionPrimitiveLibrary
        The learned library.
    segmentations_ : list of TrackSegmentation
        The MAP segmentation of every training track.
    log_likelihood_ : list of float
        Log-likelihood after each E-step [nats].
    n_iter_ : int
    converged_ : bool
    bic_ : dict of int to float
        BIC per library size (only when ``config.n_primitives`` is None).
    """

    def __init__(self, config: SegmenterConfig | None = None, *, seed: int | None = None,
                 progress: bool = False) -> None:
        self.config = config
        self.seed = seed
        self.progress = progress

    def fit(self, tracks: Sequence[Track], candidate_cuts: Sequence[Any] | None = None,
            provenance: dict[str, Any] | None = None) -> ProbabilisticSegmenter:
        """Learn the library and segment ``tracks``; returns ``self``."""
        from threadpoolctl import threadpool_limits

        # the products here are thin (S x K by K x M): one BLAS thread is as fast on a quiet machine and
        # several times faster on a busy one
        with threadpool_limits(limits=1, user_api="blas"):
            return self._fit(tracks, candidate_cuts, provenance)

    def _fit(self, tracks: Sequence[Track], candidate_cuts: Sequence[Any] | None,
             provenance: dict[str, Any] | None) -> ProbabilisticSegmenter:
        cfg = self.config if self.config is not None else SegmenterConfig()
        if not isinstance(cfg, SegmenterConfig):
            raise ParameterError(f"The 'config' parameter of ProbabilisticSegmenter must be a SegmenterConfig. "
                                 f"Got {type(cfg).__name__} instead.")
        _check_tracks(tracks)
        started = time.perf_counter()
        cuts = _resolve_cuts(tracks, candidate_cuts, cfg.cuts)
        cand = candidate_statistics(tracks, cuts, cfg.max_span, cfg.dmp)
        n_points = float(sum(t.n for t in tracks))
        sizes = [cfg.n_primitives] if cfg.n_primitives is not None else list(cfg.bic_range)
        self.bic_: dict[int, float] = {}
        best: tuple[float, Any] | None = None
        seeds = np.random.SeedSequence(self.seed).generate_state(cfg.n_init)
        for m in sizes:
            # every restart runs a few iterations; the best one continues to convergence
            runs = [self._run_em(cand, m, cfg, n_points,
                                 _initial_model(cand, m, cfg, int(sd), _RESTART_KEEP[r % len(_RESTART_KEEP)])[0],
                                 min(cfg.max_iter, _RESTART_ITER) if cfg.n_init > 1 else cfg.max_iter,
                                 f"EM M={m} init {r + 1}/{cfg.n_init}")
                    for r, sd in enumerate(seeds)]
            run = max(runs, key=lambda r: r[1][-1])
            if cfg.n_init > 1 and not run[3] and cfg.max_iter > run[2]:
                more = self._run_em(cand, m, cfg, n_points, run[0], cfg.max_iter - run[2], f"EM M={m}")
                run = (more[0], run[1] + more[1], run[2] + more[2], more[3])
            bic = -2.0 * run[1][-1] + _n_params(m, cfg.dmp.n_basis) * math.log(n_points)
            self.bic_[m] = bic
            if best is None or bic < best[0]:
                best = (bic, run)
        assert best is not None
        model, history, n_iter, converged = best[1]
        self.log_likelihood_ = history
        self.n_iter_ = n_iter
        self.converged_ = converged
        segs, _, chosen = _decode(tracks, cuts, cand, model, cfg.p_c, cfg.max_span)
        alpha, resp, _, _ = _e_step(cand, model, cfg.p_c, cfg.max_span)
        omega = alpha[:, None] * resp
        prov = {"method": "probs", "seed": self.seed, "config": cfg.to_dict(), "n_tracks": len(tracks),
                "n_states": int(n_points), "n_iter": n_iter, "converged": converged,
                "log_likelihood": history[-1], "fit_seconds": round(time.perf_counter() - started, 3)}
        if self.bic_ and cfg.n_primitives is None:
            prov["bic"] = {str(k): v for k, v in self.bic_.items()}
        prov.update(provenance or {})
        dt = round(float(np.median([t.dt for t in tracks])), 9)
        self.library_ = _library_from_model(model, cand, omega, chosen, resp, cfg, dt, prov)
        self.segmentations_ = segs
        self._model = model
        self._cfg = cfg
        return self

    def _run_em(self, cand: _Candidates, m: int, cfg: SegmenterConfig, n_points: float, model: _Model,
                max_iter: int, desc: str) -> tuple[_Model, list[float], int, bool]:
        """Run EM from ``model``; returns (model, log-likelihood per E-step, E-steps, converged)."""
        from tqdm.auto import tqdm

        history: list[float] = []
        converged = False
        bar = tqdm(total=max_iter, desc=desc, disable=not self.progress, leave=False, unit="it")
        it = 0
        try:
            for it in range(1, max_iter + 1):  # noqa: B007
                alpha, resp, log_z, _ = _e_step(cand, model, cfg.p_c, cfg.max_span)
                history.append(float(log_z.sum()))
                bar.update(1)
                bar.set_postfix(loglik=f"{history[-1]:.1f}")
                if len(history) > 1 and abs(history[-1] - history[-2]) / n_points < cfg.tol:
                    converged = True
                    break
                model = _m_step(cand, alpha[:, None] * resp, cfg, model.speed_ref, previous=model)
        finally:
            bar.close()
        if not history:
            _, _, log_z, _ = _e_step(cand, model, cfg.p_c, cfg.max_span)
            history.append(float(log_z.sum()))
        return model, history, it, converged

    def segment(self, tracks: Sequence[Track], candidate_cuts: Sequence[Any] | None = None
                ) -> list[TrackSegmentation]:
        """Segment new tracks with the learned library (MAP segmentation)."""
        if not hasattr(self, "library_"):
            raise NotFittedError("This ProbabilisticSegmenter is not fitted yet; call fit(tracks) first.")
        return segment_with_library(self.library_, tracks, candidate_cuts)


def segment_with_library(library: MotionPrimitiveLibrary, tracks: Sequence[Track],
                         candidate_cuts: Sequence[Any] | None = None, *, p_c: float | None = None,
                         max_span: int | None = None) -> list[TrackSegmentation]:
    """MAP segmentation of tracks under a given library.

    Parameters
    ----------
    library : MotionPrimitiveLibrary
        A library learned by :class:`ProbabilisticSegmenter` (or any library: missing segmentation
        parameters fall back to the defaults).
    tracks : sequence of Track
        Trajectories.
    candidate_cuts : sequence of ndarray of int, optional
        Candidate cut points per track; by default the initial cut points with the library's cut settings.
    p_c, max_span : optional
        Override the library's segmentation parameters.
    """
    return segment_and_log_likelihood(library, tracks, candidate_cuts, p_c=p_c, max_span=max_span)[0]


def segment_and_log_likelihood(library: MotionPrimitiveLibrary, tracks: Sequence[Track],
                               candidate_cuts: Sequence[Any] | None = None, *, p_c: float | None = None,
                               max_span: int | None = None) -> tuple[list[TrackSegmentation], FloatArray]:
    """Like :func:`segment_with_library`, also returning each track's log-likelihood log Z, shape (n_tracks,)."""
    _check_tracks(tracks)
    seg = library.provenance.get("segmentation", {})
    defaults = SegmenterConfig()
    cut_cfg = CutConfig(**seg["cuts"]) if "cuts" in seg else defaults.cuts
    pc = float(p_c if p_c is not None else seg.get("p_c", defaults.p_c))
    span = int(max_span if max_span is not None else seg.get("max_span", defaults.max_span))
    cuts = _resolve_cuts(tracks, candidate_cuts, cut_cfg)
    cand = candidate_statistics(tracks, cuts, span, library.config)
    segs, log_z, _ = _decode(tracks, cuts, cand, _model_from_library(library), pc, span)
    return segs, log_z


def initial_library(tracks: Sequence[Track] | None = None, *, n_primitives: int = 8, seed: int | None = 0,
                    config: SegmenterConfig | None = None) -> MotionPrimitiveLibrary:
    """Library from the initial segmentation alone (k-means on segment parameters, no EM).

    Parameters
    ----------
    tracks : sequence of Track, optional
        Training tracks; by default the bundled logs.
    n_primitives : int
        Library size.
    seed : int or None
        k-means seed.
    config : SegmenterConfig, optional
        Cut and DMP settings.
    """
    from mplib._logs import load_logs

    cfg = config if config is not None else SegmenterConfig(n_primitives=n_primitives)
    if tracks is None:
        tracks, _ = load_logs()
    _check_tracks(tracks)
    cuts = _resolve_cuts(tracks, None, cfg.cuts)
    cand = candidate_statistics(tracks, cuts, 1, cfg.dmp)
    model, omega = _initial_model(cand, n_primitives, cfg, seed)
    alpha, resp, _, score = _e_step(cand, model, cfg.p_c, 1)
    chosen = np.ones(cand.size, dtype=bool)
    dt = round(float(np.median([t.dt for t in tracks])), 9)
    prov = {"method": "kmeans-initial", "seed": seed, "n_tracks": len(tracks), "config": cfg.to_dict()}
    return _library_from_model(model, cand, omega, chosen, omega, cfg, dt, prov)
