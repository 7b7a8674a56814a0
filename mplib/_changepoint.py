"""A change-point baseline: ruptures' PELT on the per-point features [Δθ(t), v(t)], penalty chosen on the data.

PELT (Killick, Fearnhead, Eckley 2012) finds, per track, the cut points that minimise the sum of per-segment
costs plus ``penalty`` per cut, exactly. The cost is ruptures' ``"l2"`` (a change in mean) on the features of
the paper's EM-GMM baseline, x_p(t) = [Δθ(t), v(t)] (:func:`mplib.observations`), each scaled by its standard
deviation over all training tracks, so that one penalty serves both. Cut points are kept within [1, n-2].

The penalty is chosen on the tracks passed to :meth:`PELTSegmenter.fit` (the dev split) by the Bayesian
information criterion of the change-in-mean Gaussian model that the l2 cost is: for every value of
``penalties``, ``BIC = N d log(RSS / (N d)) + (d n_segments + n_cuts) log N`` over all N samples and d = 2
scaled features; the smallest wins. (The segment likelihood of the library itself cannot choose it: it grows
with every extra cut, since each segment end gets its own goal.) A library is then built from the segments
(k-means on the segments' parameters, one closed-form M-step of the fixed-shape model,
:func:`mplib._segment.library_from_cuts`). Like EM-GMM's, the library is scored on held-out tracks as every
other library is.

The change points are computed by an exact vectorised optimal-partitioning search
(:func:`optimal_partition_l2`), which finds the same optimum as ruptures' PELT (a test compares them where
``ruptures`` is installed) about two orders of magnitude faster on these short tracks; ruptures is not needed.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from mplib._config import SegmenterConfig
from mplib._kernel import TrackSegmentation
from mplib._library import MotionPrimitiveLibrary
from mplib._logs import Track, observations
from mplib.errors import NotFittedError, ParameterError

__all__ = ["PELTSegmenter", "pelt_cuts", "optimal_partition_l2"]

#: Penalties tried when none is given (in units of the scaled squared features).
DEFAULT_PENALTIES = (1.0, 3.0, 10.0, 30.0, 100.0, 300.0)


def optimal_partition_l2(x: NDArray[np.float64], penalty: float, min_size: int = 4) -> NDArray[np.intp]:
    """Exact penalised least-squares change points of x (n, d): the optimum PELT finds, by dynamic programming.

    Minimises ``sum_segments sum_i |x_i - mean_segment|² + penalty * n_cuts`` over segmentations whose segments
    have at least ``min_size`` samples; returns the breakpoints (start index of every segment but the first),
    as ``ruptures.Pelt(model="l2", min_size=min_size, jump=1).fit(x).predict(pen=penalty)[:-1]`` does
    (``tests/test_changepoint.py`` checks the two agree). O(n²) vectorised numpy; PELT's pruning only saves time.
    """
    n = len(x)
    c1 = np.concatenate([np.zeros((1, x.shape[1])), np.cumsum(x, axis=0)])
    c2 = np.concatenate([[0.0], np.cumsum((x * x).sum(axis=1))])
    best = np.full(n + 1, np.inf)
    best[0] = -penalty
    back = np.zeros(n + 1, dtype=np.intp)
    for t in range(min_size, n + 1):
        s = np.arange(0, t - min_size + 1)
        s = s[(s == 0) | (s >= min_size)]
        length = (t - s).astype(float)
        seg = c2[t] - c2[s] - ((c1[t] - c1[s]) ** 2).sum(axis=1) / length
        total = best[s] + seg + penalty
        k = int(np.argmin(total))
        best[t], back[t] = total[k], s[k]
    out = []
    t = n
    while t > 0:
        t = int(back[t])
        if t > 0:
            out.append(t)
    return np.asarray(out[::-1], dtype=np.intp)


def pelt_cuts(track: Track, penalty: float, scale: NDArray[np.float64], min_size: int = 4) -> NDArray[np.intp]:
    """PELT cut points of one track on the scaled features [Δθ, v] (sample indices in [1, n-2])."""
    x = observations(track) / scale
    if len(x) < 2 * min_size:
        return np.zeros(0, dtype=np.intp)
    cuts = optimal_partition_l2(x, penalty, min_size)
    return cuts[(cuts >= 1) & (cuts <= track.n - 2)]


def _rss(x: NDArray[np.float64], cuts: NDArray[np.intp]) -> float:
    """Residual sum of squares of x (n, d) around the mean of each segment between ``cuts``."""
    bounds = np.concatenate([[0], cuts, [len(x)]]).astype(np.intp)
    return float(sum(((x[a:b] - x[a:b].mean(axis=0)) ** 2).sum() for a, b in zip(bounds[:-1], bounds[1:],
                                                                               strict=True) if b > a))


class PELTSegmenter:
    """PELT change points on [Δθ, v], with a library built from the segments.

    Parameters
    ----------
    n_primitives : int
        Library size M.
    penalty : float, optional
        PELT penalty per cut; chosen from ``penalties`` on the training tracks when omitted.
    penalties : sequence of float
        Candidate penalties.
    min_size : int
        Shortest segment [samples].
    seed : int or None
        Seed of the k-means that labels the segments.
    config : SegmenterConfig, optional
        DMP representation and floors of the library.

    Attributes
    ----------
    penalty_ : float
    penalty_scores_ : dict of float to float
        BIC of the change-in-mean model on the training tracks for every penalty tried (module docstring).
    scale_ : ndarray of shape (2,)
    library_ : MotionPrimitiveLibrary
    segmentations_ : list of TrackSegmentation
    n_primitives_ : int
    """

    def __init__(self, n_primitives: int = 16, *, penalty: float | None = None,
                 penalties: Sequence[float] = DEFAULT_PENALTIES, min_size: int = 4, seed: int | None = None,
                 config: SegmenterConfig | None = None) -> None:
        self.n_primitives = n_primitives
        self.penalty = penalty
        self.penalties = penalties
        self.min_size = min_size
        self.seed = seed
        self.config = config

    def fit(self, tracks: Sequence[Track], provenance: dict[str, Any] | None = None) -> PELTSegmenter:
        """Choose the penalty (if not given), cut ``tracks`` and build the library; returns ``self``."""
        from mplib._segment import library_from_cuts

        m = self.n_primitives
        if not isinstance(m, int) or isinstance(m, bool) or m < 1:
            raise ParameterError(f"The 'n_primitives' parameter of PELTSegmenter must be an int >= 1. "
                                 f"Got {m!r} instead.")
        if len(tracks) == 0:
            raise ParameterError("Segmentation needs at least one track. Got 0 instead.")
        grid = [self.penalty] if self.penalty is not None else list(self.penalties)
        if not grid or any(not isinstance(p, (int, float)) or not p > 0 for p in grid):
            raise ParameterError(f"PELT penalties must be positive numbers. Got {grid!r} instead.")
        started = time.perf_counter()
        cfg = self.config if self.config is not None else SegmenterConfig(n_primitives=m)
        self.scale_ = np.maximum(np.concatenate([observations(t) for t in tracks]).std(axis=0), 1e-9)
        self.penalty_scores_: dict[float, float] = {}
        best: tuple[float, float, list[NDArray[np.intp]]] | None = None
        n_points = sum(t.n for t in tracks)
        feats = [observations(t) / self.scale_ for t in tracks]
        for pen in grid:
            cuts = [pelt_cuts(t, pen, self.scale_, self.min_size) for t in tracks]
            rss = sum(_rss(x, c) for x, c in zip(feats, cuts, strict=True))
            n_cuts = sum(len(c) for c in cuts)
            bic = n_points * 2 * np.log(max(rss, 1e-300) / (2 * n_points)) \
                + (2 * (n_cuts + len(tracks)) + n_cuts) * np.log(n_points)
            self.penalty_scores_[float(pen)] = float(bic)
            if best is None or bic < best[0]:
                best = (float(bic), float(pen), cuts)
        assert best is not None
        self.penalty_ = best[1]
        lib, segs, _ = library_from_cuts(tracks, best[2], m, seed=self.seed, config=cfg)
        self.library_: MotionPrimitiveLibrary = lib
        self.segmentations_: list[TrackSegmentation] = segs
        self.library_.provenance.update({"method": "pelt", "penalty": self.penalty_, "seed": self.seed,
                                         "penalty_scores": {str(k): v for k, v in self.penalty_scores_.items()},
                                         "fit_seconds": round(time.perf_counter() - started, 3)})
        self.library_.provenance.update(provenance or {})
        self.n_primitives_ = m
        return self

    def segment(self, tracks: Sequence[Track]) -> list[TrackSegmentation]:
        """Cut new tracks with the chosen penalty; each segment labelled by its most likely primitive."""
        from mplib._segment import segment_with_library

        if not hasattr(self, "library_"):
            raise NotFittedError("This PELTSegmenter is not fitted yet; call fit(tracks) first.")
        cuts = [pelt_cuts(t, self.penalty_, self.scale_, self.min_size) for t in tracks]
        return segment_with_library(self.library_, tracks, cuts, max_span=1)
