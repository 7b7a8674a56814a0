"""EM-GMM baseline segmentation (the paper's Sec. III-D).

A Gaussian mixture (scikit-learn, full covariances, fitted by EM) is learned on the per-point features
x_p(t) = [Δθ(t), v(t)] of all tracks, every point gets its most likely component, and a track is cut
wherever the label changes, exactly as the paper describes. A library is then built from the resulting
segments with each segment's majority label as its primitive (one closed-form M-step of the fixed-shape
model, :mod:`mplib._kernel`), so that both methods can be scored the same way.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from mplib import _kernel as K
from mplib._config import SegmenterConfig
from mplib._kernel import TrackSegmentation
from mplib._library import MotionPrimitiveLibrary
from mplib._logs import Track, observations
from mplib.errors import NotFittedError, ParameterError

__all__ = ["EMGMMSegmenter"]


class EMGMMSegmenter:
    """Per-point GMM clustering of [Δθ, v]; cut where the label changes.

    Parameters
    ----------
    n_primitives : int
        Number of mixture components (= library size M).
    seed : int or None
        Seed of the GMM initialisation.
    max_iter : int
        EM iterations of the GMM.
    config : SegmenterConfig, optional
        DMP representation and floors of the library built from the segments (fixed-shape likelihood).

    Attributes
    ----------
    gmm_ : sklearn.mixture.GaussianMixture
    segmentations_ : list of TrackSegmentation
    library_ : MotionPrimitiveLibrary
    n_primitives_ : int
    """

    def __init__(self, n_primitives: int = 16, *, seed: int | None = None, max_iter: int = 200,
                 config: SegmenterConfig | None = None) -> None:
        self.n_primitives = n_primitives
        self.seed = seed
        self.max_iter = max_iter
        self.config = config

    def fit(self, tracks: Sequence[Track], provenance: dict[str, Any] | None = None) -> EMGMMSegmenter:
        """Fit the GMM, segment ``tracks`` and build a library; returns ``self``."""
        import dataclasses

        from sklearn.mixture import GaussianMixture

        m = self.n_primitives
        if not isinstance(m, int) or isinstance(m, bool) or m < 1:
            raise ParameterError(f"The 'n_primitives' parameter of EMGMMSegmenter must be an int >= 1. "
                                 f"Got {m!r} instead.")
        if not isinstance(self.max_iter, int) or isinstance(self.max_iter, bool) or self.max_iter < 1:
            raise ParameterError(f"The 'max_iter' parameter of EMGMMSegmenter must be an int >= 1. "
                                 f"Got {self.max_iter!r} instead.")
        if self.config is not None and not isinstance(self.config, SegmenterConfig):
            raise ParameterError(f"The 'config' parameter of EMGMMSegmenter must be a SegmenterConfig. "
                                 f"Got {type(self.config).__name__} instead.")
        if len(tracks) == 0:
            raise ParameterError("Segmentation needs at least one track. Got 0 instead.")
        started = time.perf_counter()
        base = self.config if self.config is not None else SegmenterConfig(n_primitives=m)
        cfg = dataclasses.replace(base, likelihood="fixed")
        feats = [observations(t) for t in tracks]
        x = np.concatenate(feats)
        self.gmm_ = GaussianMixture(n_components=m, covariance_type="full", random_state=self.seed,
                                    max_iter=self.max_iter, reg_covar=1e-6).fit(x)
        labels = [self.gmm_.predict(f) for f in feats]
        cuts = [_label_changes(lab) for lab in labels]
        self.segmentations_: list[TrackSegmentation] = self._segmentations(tracks, cuts, labels)
        # library: each segment (a span-1 candidate) hard-assigned to its majority label
        cand = K.candidate_statistics(tracks, cuts, 1, cfg.dmp, cfg.noise_start)
        seg_labels = np.concatenate([s.labels for s in self.segmentations_])
        order = np.lexsort((cand.a, cand.track)).astype(np.intp)  # candidates per track in time order
        speed_ref = K.speed_reference(K.speed_moments(cand))
        model = K.m_step(K.hard_stats(cand, order, seg_labels, m), cfg, speed_ref, 0)
        counts = np.bincount(seg_labels, minlength=m).astype(float)
        prov = {"method": "emgmm", "seed": self.seed, "n_primitives": m, "n_tracks": len(tracks),
                "n_states": int(x.shape[0]), "gmm_log_likelihood": float(self.gmm_.score(x) * x.shape[0]),
                "fit_seconds": round(time.perf_counter() - started, 3), "config": cfg.to_dict()}
        prov.update(provenance or {})
        dt = round(float(np.median([t.dt for t in tracks])), 9)
        self.library_: MotionPrimitiveLibrary = K.library_from_model(
            model, K.range_stats(cand, order, seg_labels, counts), cfg, dt, prov)
        self.n_primitives_ = m
        return self

    def _segmentations(self, tracks: Sequence[Track], cuts: list[NDArray[np.intp]],
                       labels: list[NDArray[np.intp]]) -> list[TrackSegmentation]:
        out = []
        for trk, c, lab in zip(tracks, cuts, labels, strict=True):
            bnd = np.concatenate([[0], c, [trk.n - 1]]).astype(np.intp)
            bounds = np.stack([bnd[:-1], bnd[1:]], axis=1)
            seg_lab = np.array([np.bincount(lab[a:b + 1], minlength=self.n_primitives).argmax()
                                for a, b in bounds], dtype=np.intp)
            proba = self.gmm_.predict_proba(observations(trk))
            post = np.array([proba[a:b + 1, k].mean() for (a, b), k in zip(bounds, seg_lab, strict=True)])
            out.append(TrackSegmentation(key=trk.key, n_states=trk.n, initial_cuts=c, cuts=c, bounds=bounds,
                                         labels=seg_lab, posterior=post))
        return out

    def segment(self, tracks: Sequence[Track]) -> list[TrackSegmentation]:
        """Segment new tracks with the fitted GMM (cut where the per-point label changes)."""
        if not hasattr(self, "gmm_"):
            raise NotFittedError("This EMGMMSegmenter is not fitted yet; call fit(tracks) first.")
        feats = [observations(t) for t in tracks]
        labels = [self.gmm_.predict(f) for f in feats]
        return self._segmentations(tracks, [_label_changes(lab) for lab in labels], labels)


def _label_changes(labels: NDArray[np.intp]) -> NDArray[np.intp]:
    """Cut points where the per-point label changes (sample of the new label), within [1, n-2]."""
    change = np.flatnonzero(labels[1:] != labels[:-1]) + 1
    return change[(change >= 1) & (change <= len(labels) - 2)].astype(np.intp)
