r"""Probabilistic segmentation of driving logs into motion primitives (the paper's Sec. III-C).

EM alternates between weighting every candidate segment by its posterior and refitting the library mixture
:math:`p(s|\Phi) = \sum_m \lambda_m p(s|\phi_m)`. The mathematics (candidate statistics, the segment
likelihoods, E-step, M-step, forward-backward, Viterbi, model <-> library) lives in :mod:`mplib._kernel`;
this module holds the estimator: initialisation, restarts, proposals, BIC, and the map-reduce loop.

Map-reduce learning
-------------------
:meth:`ProbabilisticSegmenter.fit_partitions` is the one learning loop; :meth:`ProbabilisticSegmenter.fit`
calls it with a single in-process partition. With a :class:`mplib._parallel.Mapper`:

1. ``mapper.place(prepare, partitions)``: every partition is loaded where it lives (``load(partition)``),
   cut, and turned into its candidate statistics, which stay there (:class:`PartitionState`).
2. Initialisation: ``mapper.map`` gathers the k-means features of each partition's initial segments only
   (11 floats per segment); k-means runs here; the centroids go back and each partition assigns its
   segments and returns M-step statistics.
3. Every EM iteration maps :func:`partition_em_stats` (E-step on the partition; returns a
   :class:`mplib._kernel.SuffStats` of about ``2 M ((K+1)(1+r))²`` floats and the log-likelihood), sums the
   results in partition order and runs the M-step here.
4. Decoding maps :func:`partition_decode`, which returns the partition's MAP segmentations and per-primitive
   training ranges.

Random proposals draw from one generator per (seed, track key), so the result does not depend on how the
tracks are partitioned: one partition and several give the same library within floating-point tolerance
(sums are taken in another order), as long as the partitions, concatenated, list the tracks in the same order
(k-means sees the features in that order).

Proposals
---------
EM from the initial cut points converges to the over-segmented "pieces" optimum when every primitive is
initialised from pieces. Two proposals are built in (``SegmenterConfig.proposal``): restarts seeded from
random coarsenings (merged spans) of the initial segmentation, and annealing :math:`p_c` from a small value
(strong preference for long segments) up to its target over the first iterations of every restart.
Restarts are compared by their log-likelihood at the target :math:`p_c`.
"""

from __future__ import annotations

import functools
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from mplib import _kernel as K
from mplib._config import SegmentationParams, SegmenterConfig
from mplib._cuts import CutConfig, initial_cuts
from mplib._kernel import Candidates, Model, RangeStats, SuffStats, TrackSegmentation, candidate_statistics
from mplib._library import MotionPrimitiveLibrary
from mplib._logs import Track
from mplib._parallel import LocalMapper, Mapper
from mplib.errors import NotFittedError, ParameterError

__all__ = [
    "SegmenterConfig",
    "SegmentationParams",
    "ProbabilisticSegmenter",
    "PartitionState",
    "TrackSegmentation",
    "segment_with_library",
    "segment_and_log_likelihood",
    "initial_library",
    "library_from_cuts",
    "candidate_statistics",
]

FloatArray = NDArray[np.float64]
_RESTART_ITER = 8  # EM iterations of each restart before the best one continues
_NOISE_ROUNDS = 8  # at most this many noise steps of residual_corr="auto", each followed by EM
_NOISE_ITER = 10  # EM iterations after each noise step (the last one continues to convergence)
_KEEP = {"coarsen": (1.0, 1.0, 0.5, 1.0, 0.35, 0.7), "anneal": (1.0, 1.0, 0.5, 1.0, 0.35, 0.7), "none": (1.0,)}


# ------------------------------------------------------------------------------------------------ partitions
@dataclass(eq=False)
class PartitionState:
    """What stays with one partition between EM iterations: its tracks, cut points and candidates."""

    tracks: list[Track]
    cuts: list[NDArray[np.intp]]
    cand: Candidates | None  # None for a partition without tracks

    @property
    def n_points(self) -> int:
        """Samples of the partition's tracks."""
        return int(sum(t.n for t in self.tracks))


def _check_cuts(tracks: Sequence[Track], candidate_cuts: Sequence[Any] | None, cut_config: CutConfig
                ) -> list[NDArray[np.intp]]:
    if candidate_cuts is None:
        return [np.asarray(initial_cuts(t, cut_config), dtype=np.intp) for t in tracks]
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


def prepare_partition(partition: Any, load: Callable[[Any], Any], cuts: CutConfig, max_span: int,
                      dmp: Any, residual_corr: Any = 0.0) -> PartitionState:
    """Load one partition and compute its candidate statistics (runs where the partition lives).

    ``load(partition)`` returns a list of :class:`mplib.Track`, or a pair ``(tracks, candidate_cuts)``.
    """
    loaded = load(partition)
    if isinstance(loaded, tuple) and len(loaded) == 2 and not isinstance(loaded[0], Track):
        tracks, given = loaded
    else:
        tracks, given = loaded, None
    tracks = list(tracks)
    if not tracks:
        return PartitionState(tracks=[], cuts=[], cand=None)
    cut_list = _check_cuts(tracks, given, cuts)
    cand = K.candidate_statistics(tracks, cut_list, max_span, dmp, residual_corr)
    return PartitionState(tracks=tracks, cuts=cut_list, cand=cand)


def partition_with_noise(state: PartitionState, max_span: int, dmp: Any, residual_corr: Any) -> PartitionState:
    """Return the partition with its candidate statistics recomputed under another noise model (cuts kept)."""
    assert state.cand is not None
    return PartitionState(tracks=state.tracks, cuts=state.cuts,
                          cand=K.candidate_statistics(state.tracks, state.cuts, max_span, dmp, residual_corr))


def _given(partition: tuple[Sequence[Track], Sequence[Any] | None]) -> tuple[Sequence[Track], Any]:
    """Return the partition itself: the ``load`` of :meth:`ProbabilisticSegmenter.fit`, ``(tracks, cuts)``."""
    return partition


def partition_summary(state: PartitionState) -> dict[str, Any]:
    """Track count, samples, sample steps and initial-speed moments of a partition."""
    cand = state.cand
    return {"n_tracks": len(state.tracks), "n_points": state.n_points,
            "dt": np.array([t.dt for t in state.tracks]),
            "speed": K.speed_moments(cand) if cand is not None else np.zeros(3),
            "n_single": int(np.sum(cand.span == 1)) if cand is not None else 0}


def partition_init_features(state: PartitionState, keep: float, seed: int | None, dmp: Any) -> FloatArray:
    """k-means features (n, 11) of the partition's initial (or randomly coarsened) segmentation."""
    assert state.cand is not None
    sel = K.init_selection(state.cand, keep, seed)
    return K.init_features(state.cand, sel, dmp)


def partition_init_stats(state: PartitionState, keep: float, seed: int | None, dmp: Any, centers: FloatArray,
                         loc: FloatArray, scale: FloatArray) -> SuffStats:
    """Assign the partition's initial segments to the nearest k-means centre; return their statistics."""
    assert state.cand is not None
    sel = K.init_selection(state.cand, keep, seed)
    feats = (K.init_features(state.cand, sel, dmp) - loc) / scale
    d2 = ((feats[:, None, :] - centers[None, :, :]) ** 2).sum(axis=2)
    return K.hard_stats(state.cand, sel, np.argmin(d2, axis=1), centers.shape[0])


def partition_em_stats(state: PartitionState, model: Model, p_c: float, max_span: int) -> SuffStats:
    """E-step on one partition; returns its M-step statistics with ``log_lik`` = Σ log Z [nats]."""
    assert state.cand is not None
    est = K.e_step(state.cand, model, p_c, max_span, moments=model.rank > 0)
    st = K.suff_stats(state.cand, est.alpha[:, None] * est.resp, model.rank, est.ez, est.ezz)
    st.log_lik = float(est.log_z.sum())
    st.n_points = float(state.n_points)
    return st


def partition_noise_stats(state: PartitionState, model: Model, p_c: float, max_span: int,
                          grid: Sequence[tuple[float, float]], dmp: Any) -> FloatArray:
    """Noise-model statistics (:func:`mplib._kernel.noise_statistics`) of the partition's MAP segments."""
    assert state.cand is not None
    est = K.e_step(state.cand, model, p_c, max_span)
    sel = np.flatnonzero(K.viterbi(state.cand, est.score, max_span))
    labels = np.argmax(est.resp[sel], axis=1)
    return K.noise_statistics(state.cand, sel, labels, model, state.tracks, dmp, grid)


def partition_decode(state: PartitionState, model: Model, p_c: float, max_span: int
                     ) -> tuple[list[TrackSegmentation], float, RangeStats]:
    """MAP segmentation of the partition's tracks, their total log-likelihood and training ranges."""
    assert state.cand is not None
    segs, log_z, ranges = K.decode(state.tracks, state.cuts, state.cand, model, p_c, max_span)
    return segs, float(log_z.sum()), ranges


_Run = tuple[Model, list[float], int, bool]  # model, log-likelihood per E-step, E-steps, converged


def _chain(run: _Run, more: _Run) -> _Run:
    """One EM run continued by another: the second's model and convergence, both histories and counts."""
    return more[0], run[1] + more[1], run[2] + more[2], more[3]


# ------------------------------------------------------------------------------------------------ estimator
class ProbabilisticSegmenter:
    """EM segmentation of tracks into motion primitives, learning the library jointly (Sec. III-C).

    Parameters
    ----------
    config : SegmenterConfig, optional
        Hyperparameters (``config.n_primitives`` is the library size M); the defaults when omitted.
    seed : int or None
        Seed of the k-means initialisation and the random proposals; the same seed gives the same library.
    progress : bool
        Show a progress bar over EM iterations (stderr) with the log-likelihood.

    Attributes
    ----------
    library_ : MotionPrimitiveLibrary
        The learned library.
    segmentations_ : list of TrackSegmentation
        The MAP segmentation of every training track (in partition order).
    n_primitives_ : int
        The library size M (chosen by BIC when ``config.n_primitives`` is None).
    log_likelihood_ : list of float
        Log-likelihood after each E-step of the winning run [nats].
    n_iter_ : int
    converged_ : bool
    bic_ : dict of int to float
        BIC per library size tried.
    """

    def __init__(self, config: SegmenterConfig | None = None, *, seed: int | None = None,
                 progress: bool = False) -> None:
        self.config = config
        self.seed = seed
        self.progress = progress

    # ------------------------------------------------------------------ public
    def fit(self, tracks: Sequence[Track], candidate_cuts: Sequence[Any] | None = None,
            provenance: dict[str, Any] | None = None) -> ProbabilisticSegmenter:
        """Learn the library and segment ``tracks``; returns ``self``.

        The same code path as :meth:`fit_partitions` with one partition on a :class:`LocalMapper`.

        Parameters
        ----------
        tracks : sequence of Track
            Training tracks.
        candidate_cuts : sequence of ndarray of int, optional
            Candidate cut points per track (sample indices in [1, n-2]); the initial cut points by default.
        provenance : dict, optional
            Extra entries for the library's provenance record.
        """
        if len(tracks) == 0:
            raise ParameterError("Segmentation needs at least one track. Got 0 instead.")
        return self.fit_partitions([(list(tracks), candidate_cuts)], _given, LocalMapper(), provenance=provenance)

    def fit_partitions(self, partitions: Sequence[Any], load: Callable[[Any], Any], mapper: Mapper | None = None,
                       *, provenance: dict[str, Any] | None = None) -> ProbabilisticSegmenter:
        """Learn from partitioned logs by map-reduce; returns ``self``.

        Stable API (used by the distributed mapper and ``mplib learn --workers``).

        Parameters
        ----------
        partitions : sequence
            Opaque partition descriptors (file names, shard ids, ...), one per partition, in track order.
        load : callable
            ``load(partition) -> list[Track]`` (or ``(tracks, candidate_cuts)``), run by
            ``mapper.place`` where the partition lives; must be picklable for a remote mapper (a
            module-level function or a :func:`functools.partial` of one). A partition may hold no track.
        mapper : Mapper, optional
            Where the per-partition work runs (:class:`mplib._parallel.LocalMapper` by default). Each EM
            iteration maps one function over the placed partitions and reduces
            :class:`mplib._kernel.SuffStats` (kilobytes, independent of the number of tracks).
        provenance : dict, optional
            Extra entries for the library's provenance record.

        Notes
        -----
        The result equals :meth:`fit` on the concatenated tracks within floating-point tolerance.
        """
        from threadpoolctl import threadpool_limits

        # the products here are thin (S x K by K x M): one BLAS thread is as fast on a quiet machine and
        # several times faster on a busy one
        with threadpool_limits(limits=1, user_api="blas"):
            return self._fit(list(partitions), load, mapper if mapper is not None else LocalMapper(),
                             provenance)

    def segment(self, tracks: Sequence[Track], candidate_cuts: Sequence[Any] | None = None
                ) -> list[TrackSegmentation]:
        """Segment new tracks with the learned library (MAP segmentation)."""
        self._check_fitted()
        return segment_with_library(self.library_, tracks, candidate_cuts)

    def score(self, tracks: Sequence[Track]) -> float:
        """Held-out log-likelihood per sample of ``tracks`` under the learned library [nats]."""
        self._check_fitted()
        _, log_z = segment_and_log_likelihood(self.library_, tracks)
        return float(log_z.sum() / sum(t.n for t in tracks))

    # ------------------------------------------------------------------ internals
    def _check_fitted(self) -> None:
        if not hasattr(self, "library_"):
            raise NotFittedError("This ProbabilisticSegmenter is not fitted yet; call fit(tracks) first.")

    def _fit(self, partitions: list[Any], load: Callable[[Any], Any], mapper: Mapper,
             provenance: dict[str, Any] | None) -> ProbabilisticSegmenter:
        cfg = self.config if self.config is not None else SegmenterConfig()
        if not isinstance(cfg, SegmenterConfig):
            raise ParameterError(f"The 'config' parameter of ProbabilisticSegmenter must be a SegmenterConfig. "
                                 f"Got {type(cfg).__name__} instead.")
        if not partitions:
            raise ParameterError("Segmentation needs at least one partition. Got 0 instead.")
        started = time.perf_counter()
        prep = functools.partial(prepare_partition, load=load, cuts=cfg.cuts, max_span=cfg.max_span, dmp=cfg.dmp,
                                 residual_corr=cfg.noise_start)
        placed = mapper.place(prep, partitions)
        summaries = mapper.map(partition_summary, placed)
        handles = [h for h, s in zip(placed, summaries, strict=True) if s["n_tracks"] > 0]
        n_tracks = int(sum(s["n_tracks"] for s in summaries))
        if n_tracks == 0:
            raise ParameterError("Segmentation needs at least one track. Got 0 instead.")
        n_points = float(sum(s["n_points"] for s in summaries))
        n_single = int(sum(s["n_single"] for s in summaries))
        speed_ref = K.speed_reference(np.sum([s["speed"] for s in summaries], axis=0))
        dt = round(float(np.median(np.concatenate([s["dt"] for s in summaries]))), 9)
        sizes = [cfg.n_primitives] if cfg.n_primitives is not None else list(cfg.bic_range)
        if cfg.n_primitives is not None and cfg.n_primitives > n_single:
            raise ParameterError(f"{cfg.n_primitives} primitives were asked for, but the tracks hold only "
                                 f"{n_single} initial segments.")
        sizes = [m for m in sizes if m <= n_single] or [max(1, n_single)]
        self.bic_: dict[int, float] = {}
        best: tuple[float, tuple[Model, list[float], int, bool]] | None = None
        seeds = np.random.SeedSequence(self.seed).generate_state(cfg.n_init)
        keeps = _KEEP[cfg.proposal]
        for m in sizes:
            # every restart runs a few iterations; the best one continues to convergence
            runs = []
            for r, sd in enumerate(seeds):
                keep = keeps[r % len(keeps)]
                model0 = self._initial(mapper, handles, m, cfg, int(sd), keep, speed_ref)
                runs.append(self._run_em(mapper, handles, cfg, n_points, model0,
                                         min(cfg.max_iter, _RESTART_ITER) if cfg.n_init > 1 else cfg.max_iter,
                                         f"EM M={m} init {r + 1}/{cfg.n_init}", anneal=cfg.proposal == "anneal"))
            run = max(runs, key=lambda rr: rr[1][-1])
            if cfg.n_init > 1 and not run[3] and cfg.max_iter > run[2]:
                more = self._run_em(mapper, handles, cfg, n_points, run[0], cfg.max_iter - run[2], f"EM M={m}",
                                    anneal=False)
                run = _chain(run, more)
            bic = -2.0 * run[1][-1] + K.n_params(m, cfg.dmp.n_basis, cfg.rank) * math.log(n_points)
            self.bic_[m] = bic
            if best is None or bic < best[0]:
                best = (bic, run)
        assert best is not None
        run = best[1]
        noise = cfg.noise_start
        if cfg.residual_corr == "auto":  # conditional maximisation over the noise model, then EM goes on
            grid = K.noise_grid()
            for _ in range(_NOISE_ROUNDS):
                stats = np.sum(mapper.map(partition_noise_stats, handles, run[0], cfg.p_c, cfg.max_span, grid,
                                          cfg.dmp), axis=0)
                found, self.noise_profile_ = K.best_noise(stats, grid, cfg.noise_floor)
                if found == noise:
                    break
                noise = found
                handles = mapper.place(functools.partial(partition_with_noise, max_span=cfg.max_span, dmp=cfg.dmp,
                                                         residual_corr=noise), handles)
                run = _chain(run, self._run_em(mapper, handles, cfg, n_points, run[0], min(cfg.max_iter, _NOISE_ITER),
                                               f"EM noise {noise}", anneal=False))
            if not run[3] and cfg.max_iter > _NOISE_ITER:
                run = _chain(run, self._run_em(mapper, handles, cfg, n_points, run[0], cfg.max_iter, "EM",
                                               anneal=False))
        model, history, n_iter, converged = run
        self.noise_: tuple[tuple[float, float], tuple[float, float]] = noise
        decoded = mapper.map(partition_decode, handles, model, cfg.p_c, cfg.max_span)
        segs = [s for part in decoded for s in part[0]]
        ranges = RangeStats.total([part[2] for part in decoded])
        prov: dict[str, Any] = {"method": "probs", "seed": self.seed, "config": cfg.to_dict(), "n_tracks": n_tracks,
                                "n_states": int(n_points), "n_partitions": len(partitions), "n_iter": n_iter,
                                "converged": converged, "log_likelihood": history[-1],
                                "fit_seconds": round(time.perf_counter() - started, 3)}
        if cfg.n_primitives is None:
            prov["bic"] = {str(k): v for k, v in self.bic_.items()}
        prov.update(provenance or {})
        self.library_: MotionPrimitiveLibrary = K.library_from_model(model, ranges, cfg, dt, prov, noise)
        self.segmentations_: list[TrackSegmentation] = segs
        self.n_primitives_ = model.m
        self.log_likelihood_ = history
        self.n_iter_ = n_iter
        self.converged_ = converged
        self._model = model
        return self

    def _initial(self, mapper: Mapper, handles: list[Any], m: int, cfg: SegmenterConfig, seed: int, keep: float,
                 speed_ref: tuple[float, float]) -> Model:
        """k-means on the gathered features of an initial segmentation; statistics reduce for the M-step."""
        from sklearn.cluster import KMeans

        feats = np.concatenate(mapper.map(partition_init_features, handles, keep, seed, cfg.dmp))
        loc = feats.mean(axis=0)
        scale = np.maximum(feats.std(axis=0), 1e-9)
        km = KMeans(n_clusters=min(m, len(feats)), n_init=1, random_state=seed).fit((feats - loc) / scale)
        centers = np.asarray(km.cluster_centers_)
        if centers.shape[0] < m:  # fewer segments than primitives: the spare primitives start empty
            centers = np.concatenate([centers, np.full((m - centers.shape[0], centers.shape[1]), np.inf)])
        st = SuffStats.total(mapper.map(partition_init_stats, handles, keep, seed, cfg.dmp, centers, loc, scale))
        return K.initial_from_hard(st, cfg, speed_ref, cfg.rank)

    def _run_em(self, mapper: Mapper, handles: list[Any], cfg: SegmenterConfig, n_points: float, model: Model,
                max_iter: int, desc: str, *, anneal: bool) -> tuple[Model, list[float], int, bool]:
        """Run EM from ``model``; returns (model, log-likelihood per E-step, E-steps, converged)."""
        from tqdm.auto import tqdm

        history: list[float] = []
        converged = False
        bar = tqdm(total=max_iter, desc=desc, disable=not self.progress, leave=False, unit="it")
        n_anneal = cfg.anneal_iter if anneal else 0
        it = 0
        try:
            for it in range(1, max_iter + 1):  # noqa: B007
                p_c = cfg.p_c
                if it <= n_anneal:  # geometric schedule from anneal_start up to p_c
                    start = min(cfg.anneal_start, cfg.p_c)
                    p_c = start * (cfg.p_c / start) ** ((it - 1) / n_anneal)
                st = SuffStats.total(mapper.map(partition_em_stats, handles, model, p_c, cfg.max_span))
                history.append(st.log_lik)
                bar.update(1)
                bar.set_postfix(loglik=f"{history[-1]:.1f}")
                if it > n_anneal + 1 and abs(history[-1] - history[-2]) / n_points < cfg.tol:
                    converged = True
                    break
                model = K.m_step(st, cfg, model.speed_ref, cfg.rank, previous=model)
        finally:
            bar.close()
        if not history or it <= n_anneal:  # the last E-step ran under an annealed p_c: score at the target
            st = SuffStats.total(mapper.map(partition_em_stats, handles, model, cfg.p_c, cfg.max_span))
            history.append(st.log_lik)
        return model, history, it, converged


# ------------------------------------------------------------------------------------------------ library use
def segment_with_library(library: MotionPrimitiveLibrary, tracks: Sequence[Track],
                         candidate_cuts: Sequence[Any] | None = None, *, p_c: float | None = None,
                         max_span: int | None = None) -> list[TrackSegmentation]:
    """MAP segmentation of tracks under a given library.

    Parameters
    ----------
    library : MotionPrimitiveLibrary
        A library; its ``segmentation`` parameters (p_c, span, cut detector, likelihood) are used.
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
    if len(tracks) == 0:
        raise ParameterError("Segmentation needs at least one track. Got 0 instead.")
    seg = library.segmentation
    pc = float(p_c if p_c is not None else seg.p_c)
    span = int(max_span if max_span is not None else seg.max_span)
    cuts = _check_cuts(tracks, candidate_cuts, seg.cuts)
    cand = K.candidate_statistics(tracks, cuts, span, library.config, seg.residual_corr)
    segs, log_z, _ = K.decode(tracks, cuts, cand, K.model_from_library(library), pc, span)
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
        Cut and DMP settings (fixed-shape likelihood).
    """
    import dataclasses

    from sklearn.cluster import KMeans

    from mplib._logs import load_logs

    cfg = config if config is not None else SegmenterConfig(n_primitives=n_primitives)
    cfg = dataclasses.replace(cfg, likelihood="fixed")
    if tracks is None:
        tracks, _ = load_logs()
    if len(tracks) == 0:
        raise ParameterError("Segmentation needs at least one track. Got 0 instead.")
    cuts = _check_cuts(tracks, None, cfg.cuts)
    cand = K.candidate_statistics(tracks, cuts, 1, cfg.dmp, cfg.noise_start)
    sel = K.init_selection(cand, 1.0, seed)
    feats = K.init_features(cand, sel, cfg.dmp)
    feats = (feats - feats.mean(axis=0)) / np.maximum(feats.std(axis=0), 1e-9)
    labels = KMeans(n_clusters=min(n_primitives, len(sel)), n_init=1, random_state=seed).fit_predict(feats)
    speed_ref = K.speed_reference(K.speed_moments(cand))
    model = K.initial_from_hard(K.hard_stats(cand, sel, labels, n_primitives), cfg, speed_ref, 0)
    counts = np.bincount(labels, minlength=n_primitives).astype(float)
    dt = round(float(np.median([t.dt for t in tracks])), 9)
    prov = {"method": "kmeans-initial", "seed": seed, "n_tracks": len(tracks), "config": cfg.to_dict()}
    return K.library_from_model(model, K.range_stats(cand, sel, labels, counts), cfg, dt, prov)


def library_from_cuts(tracks: Sequence[Track], cuts: Sequence[Any], n_primitives: int, *, seed: int | None = 0,
                      config: SegmenterConfig | None = None, provenance: dict[str, Any] | None = None
                      ) -> tuple[MotionPrimitiveLibrary, list[TrackSegmentation], FloatArray]:
    """Library from a fixed segmentation: k-means on the segments' parameters, one fixed-shape M-step.

    Parameters
    ----------
    tracks : sequence of Track
    cuts : sequence of ndarray of int
        The cut points of every track (all kept).
    n_primitives : int
        Library size M (at most the number of segments).
    seed : int or None
        k-means seed.
    config : SegmenterConfig, optional
        DMP representation, floors and the segment prior the library carries.
    provenance : dict, optional

    Returns
    -------
    library : MotionPrimitiveLibrary
    segmentations : list of TrackSegmentation
        The given segmentation, each segment labelled by its most likely primitive.
    log_z : ndarray of shape (n_tracks,)
        Log-likelihood of each track under that segmentation [nats] (segment likelihoods marginalised over
        the primitives; no segment prior).
    """
    import dataclasses

    from sklearn.cluster import KMeans

    cfg = dataclasses.replace(config if config is not None else SegmenterConfig(), likelihood="fixed")
    cut_list = _check_cuts(tracks, cuts, cfg.cuts)
    cand = K.candidate_statistics(tracks, cut_list, 1, cfg.dmp, cfg.noise_start)
    sel = np.flatnonzero(cand.span == 1)
    if n_primitives > len(sel):
        raise ParameterError(f"{n_primitives} primitives were asked for, but the tracks hold only {len(sel)} "
                             "segments.")
    feats = K.init_features(cand, sel, cfg.dmp)
    feats = (feats - feats.mean(axis=0)) / np.maximum(feats.std(axis=0), 1e-9)
    labels = KMeans(n_clusters=n_primitives, n_init=1, random_state=seed).fit_predict(feats)
    speed_ref = K.speed_reference(K.speed_moments(cand))
    model = K.initial_from_hard(K.hard_stats(cand, sel, labels, n_primitives), cfg, speed_ref, 0)
    # with p_c = 1 and span 1 the only segmentation is the given one: log Z is its likelihood
    segs, log_z, ranges = K.decode(tracks, cut_list, cand, model, 1.0, 1)
    dt = round(float(np.median([t.dt for t in tracks])), 9)
    prov = {"method": "fixed-cuts", "seed": seed, "n_tracks": len(tracks), "config": cfg.to_dict()}
    prov.update(provenance or {})
    # the library segments new tracks at given cuts only (span 1, p_c = 1: no segment prior)
    lib_cfg = dataclasses.replace(cfg, max_span=1, p_c=1.0)
    return K.library_from_model(model, ranges, lib_cfg, dt, prov), segs, log_z
