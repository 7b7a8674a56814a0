"""EM-GMM baseline segmentation (the paper's Sec. III-D).

A Gaussian mixture (scikit-learn, full covariances, fitted by EM) is learned on the per-point features
x_p(t) = [Δθ(t), v(t)] of all tracks, every point gets its most likely component, and a track is cut
wherever the label changes, exactly as the paper describes. A library is then built from the resulting
segments with each segment's majority label as its primitive, so that both methods can be scored the same
way.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from mplib._library import MotionPrimitiveLibrary
from mplib._logs import Track, observations
from mplib._segment import (
    SegmenterConfig,
    TrackSegmentation,
    _e_step,
    _library_from_model,
    _m_step,
    _speed_reference,
    candidate_statistics,
)
from mplib.errors import ParameterError

__all__ = ["EMGMMSegmenter"]


class EMGMMSegmenter:
    """Per-point GMM clustering of [Δθ, v]; cut where the label changes.

    Parameters
    ----------
    n_components : int
        Number of mixture components (= library size).
    seed : int or None
        Seed of the GMM initialisation.
    max_iter : int
        EM iterations of the GMM.

    Attributes
    ----------
    gmm_ : sklearn.mixture.GaussianMixture
    segmentations_ : list of TrackSegmentation
    library_ : MotionPrimitiveLibrary
    """

    def __init__(self, n_components: int = 16, *, seed: int | None = None, max_iter: int = 200) -> None:
        self.n_components = n_components
        self.seed = seed
        self.max_iter = max_iter

    def fit(self, tracks: Sequence[Track], config: SegmenterConfig | None = None,
            provenance: dict[str, Any] | None = None) -> EMGMMSegmenter:
        """Fit the GMM, segment ``tracks`` and build a library; returns ``self``."""
        from sklearn.mixture import GaussianMixture

        if not isinstance(self.n_components, int) or self.n_components < 1:
            raise ParameterError(f"The 'n_components' parameter of EMGMMSegmenter must be an int >= 1. "
                                 f"Got {self.n_components!r} instead.")
        if len(tracks) == 0:
            raise ParameterError("Segmentation needs at least one track. Got 0 instead.")
        started = time.perf_counter()
        cfg = config if config is not None else SegmenterConfig(n_primitives=self.n_components)
        feats = [observations(t) for t in tracks]
        x = np.concatenate(feats)
        self.gmm_ = GaussianMixture(n_components=self.n_components, covariance_type="full",
                                    random_state=self.seed, max_iter=self.max_iter, reg_covar=1e-6).fit(x)
        labels = [self.gmm_.predict(f) for f in feats]
        cuts = [_label_changes(lab) for lab in labels]
        self.segmentations_ = self._segmentations(tracks, cuts, labels)
        # library: one-hot weights of each segment on its majority label
        cand = candidate_statistics(tracks, cuts, 1, cfg.dmp)
        seg_labels = np.concatenate([s.labels for s in self.segmentations_])
        omega = np.zeros((cand.size, self.n_components))
        order = np.lexsort((cand.a, cand.track))  # candidates per track in time order
        omega[order, seg_labels] = 1.0
        model = _m_step(cand, omega, cfg, _speed_reference(cand))
        _, resp, log_z, _ = _e_step(cand, model, cfg.p_c, 1)
        prov = {"method": "emgmm", "seed": self.seed, "n_components": self.n_components,
                "n_tracks": len(tracks), "n_states": int(x.shape[0]),
                "gmm_log_likelihood": float(self.gmm_.score(x) * x.shape[0]),
                "fit_seconds": round(time.perf_counter() - started, 3), "config": cfg.to_dict()}
        prov.update(provenance or {})
        dt = round(float(np.median([t.dt for t in tracks])), 9)
        self.library_: MotionPrimitiveLibrary = _library_from_model(
            model, cand, omega, np.ones(cand.size, dtype=bool), omega, cfg, dt, prov)
        return self

    def _segmentations(self, tracks: Sequence[Track], cuts: list[NDArray[np.intp]],
                       labels: list[NDArray[np.intp]]) -> list[TrackSegmentation]:
        out = []
        for trk, c, lab in zip(tracks, cuts, labels, strict=True):
            bnd = np.concatenate([[0], c, [trk.n - 1]]).astype(np.intp)
            bounds = np.stack([bnd[:-1], bnd[1:]], axis=1)
            seg_lab = np.array([np.bincount(lab[a:b + 1], minlength=self.n_components).argmax()
                                for a, b in bounds], dtype=np.intp)
            proba = self.gmm_.predict_proba(observations(trk))
            post = np.array([proba[a:b + 1, k].mean() for (a, b), k in zip(bounds, seg_lab, strict=True)])
            out.append(TrackSegmentation(key=trk.key, n_states=trk.n, initial_cuts=c, cuts=c, bounds=bounds,
                                         labels=seg_lab, posterior=post))
        return out

    def segment(self, tracks: Sequence[Track]) -> list[TrackSegmentation]:
        """Segment new tracks with the fitted GMM."""
        feats = [observations(t) for t in tracks]
        labels = [self.gmm_.predict(f) for f in feats]
        return self._segmentations(tracks, [_label_changes(lab) for lab in labels], labels)


def _label_changes(labels: NDArray[np.intp]) -> NDArray[np.intp]:
    """Cut points where the per-point label changes (sample of the new label), within [1, n-2]."""
    change = np.flatnonzero(labels[1:] != labels[:-1]) + 1
    return change[(change >= 1) & (change <= len(labels) - 2)].astype(np.intp)
