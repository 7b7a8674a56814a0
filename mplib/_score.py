"""Held-out scoring of a library: segment, reconstruct every segment, measure the deviations.

Each segment of the MAP segmentation is reconstructed by its most likely primitive retargeted to the
segment's own start (heading, speed and position), goal g and duration T. Positions are integrated from
heading and speed for both the demonstration and the reconstruction (:func:`mplib._dmp.to_kinematic`), so
the deviations are in metres and metres per second:

* ``d_pos`` (the paper's Eq. 19): mean over the segment's samples of the position error |p_demo − p_rec|,
* ``d_vel`` (Eq. 20): mean over the samples of the velocity-vector error |v⃗_demo − v⃗_rec|,

averaged over segments (and the 95th percentile of d_pos over segments). The shape-free reference uses the
same g and T with a zero forcing term and zero initial velocity: a plain critically damped point attractor.
If the learned shapes matter, the library's d_pos is well below the reference's.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from mplib._conventions import to_kinematic
from mplib._dmp import DMPBatch, dmp_rollout
from mplib._library import MotionPrimitiveLibrary
from mplib._logs import Track
from mplib._segment import TrackSegmentation, segment_and_log_likelihood

__all__ = ["score_library", "reconstruct_segments"]


def _group_by_length(lengths: NDArray[np.intp]) -> list[NDArray[np.intp]]:
    order = np.argsort(lengths, kind="stable")
    return np.split(order, np.flatnonzero(np.diff(lengths[order])) + 1)


def reconstruct_segments(library: MotionPrimitiveLibrary, tracks: Sequence[Track],
                         segmentations: Sequence[TrackSegmentation], *, shape_free: bool = False
                         ) -> list[tuple[NDArray[np.float64], NDArray[np.float64]]]:
    """Demonstrated and reconstructed kinematic trajectories of every segment.

    Returns
    -------
    list of (demo, rec)
        Each of shape (n_s, 5) ``[t, x, y, θ, v]`` in the segment's frame (start at the origin), one pair
        per segment with at least 3 samples, in track and time order.
    """
    items = []
    for trk, seg in zip(tracks, segmentations, strict=True):
        for (a, b), lab in zip(seg.bounds, seg.labels, strict=True):
            if b - a + 1 >= 3:
                items.append((trk, int(a), int(b), int(lab)))
    out: list[tuple[NDArray[np.float64], NDArray[np.float64]]] = [None] * len(items)  # type: ignore[list-item]
    lengths = np.array([b - a + 1 for _, a, b, _ in items], dtype=np.intp)
    for grp in _group_by_length(lengths) if items else []:
        n = int(lengths[grp[0]])
        sel = [items[i] for i in grp]
        ydemo = np.stack([np.stack([t.heading[a:b + 1] - t.heading[a], t.speed[a:b + 1] - t.speed[a]], axis=1)
                          for t, a, b, _ in sel])  # (G, n, 2)
        dt = np.array([t.dt for t, *_ in sel])
        goal = ydemo[:, -1]
        dur = (n - 1) * dt
        labels = np.array([lab for *_, lab in sel])
        if shape_free:
            batch = DMPBatch(weights=np.zeros((len(sel), 2, library.config.n_basis)), y0=np.zeros((len(sel), 2)),
                             goal=goal, duration=dur, yd0=np.zeros((len(sel), 2)))
        else:
            batch = library.batch(labels, goal, dur)
        # all segments of a group share n; rollouts use each one's own dt through its duration
        _, yrec, _ = _rollout_normalised(batch, n, library)
        theta0 = np.array([t.heading[a] for t, a, _, _ in sel])
        v0 = np.array([t.speed[a] for t, a, _, _ in sel])
        for j, i in enumerate(grp):
            kd = to_kinematic(ydemo[j], float(dt[j]), 0.0, 0.0, theta0[j], v0[j])
            kr = to_kinematic(yrec[j], float(dt[j]), 0.0, 0.0, theta0[j], v0[j])
            out[i] = (kd, kr)
    return out


def _rollout_normalised(batch: DMPBatch, n: int, library: MotionPrimitiveLibrary
                        ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Roll out a batch whose rows all have n samples over their own duration (dt_i = T_i / (n-1))."""
    # scale time so that every row has T = n - 1 "steps" of 1; the DMP is invariant under that scaling
    # once the initial velocity is rescaled accordingly.
    scale = (n - 1) / batch.duration  # (B,) new time units per second
    unit = DMPBatch(weights=batch.weights, y0=batch.y0, goal=batch.goal,
                    duration=np.full(len(batch), float(n - 1)), yd0=batch.yd0 / scale[:, None])
    return dmp_rollout(unit, 1.0, library.config, n_steps=n)


def score_library(library: MotionPrimitiveLibrary, tracks: Sequence[Track],
                  segmentations: Sequence[TrackSegmentation] | None = None, *,
                  candidate_cuts: Sequence[Any] | None = None) -> dict[str, Any]:
    """Segment held-out tracks with the library and measure how well its primitives reconstruct them.

    Parameters
    ----------
    library : MotionPrimitiveLibrary
    tracks : sequence of Track
        Held-out tracks.
    segmentations : sequence of TrackSegmentation, optional
        Score these segments instead of the library's MAP segmentation.
    candidate_cuts : sequence of ndarray of int, optional
        Candidate cut points of the log-likelihood (and of the MAP segmentation); the library's initial cut
        points by default. A change-point library passes its own cuts here.

    Returns
    -------
    dict
        ``n_segments``, ``d_pos_m``, ``d_pos_p95_m``, ``d_vel_mps``, the same three for the shape-free
        reference (``*_shapefree*``), ``loglik_per_point`` and ``n1``/``n2`` totals.
    """
    library_segmentations, log_z = segment_and_log_likelihood(library, tracks, candidate_cuts)
    if segmentations is None:
        segmentations = library_segmentations
    n_points = sum(t.n for t in tracks)

    def metrics(pairs: list[tuple[NDArray[np.float64], NDArray[np.float64]]]) -> tuple[float, float, float]:
        dpos = np.array([np.mean(np.hypot(d[:, 1] - r[:, 1], d[:, 2] - r[:, 2])) for d, r in pairs])
        dvel = np.array([np.mean(np.hypot(d[:, 4] * np.cos(d[:, 3]) - r[:, 4] * np.cos(r[:, 3]),
                                          d[:, 4] * np.sin(d[:, 3]) - r[:, 4] * np.sin(r[:, 3])))
                         for d, r in pairs])
        return float(dpos.mean()), float(np.percentile(dpos, 95)), float(dvel.mean())

    ours = reconstruct_segments(library, tracks, segmentations)
    free = reconstruct_segments(library, tracks, segmentations, shape_free=True)
    d_pos, d_pos95, d_vel = metrics(ours)
    f_pos, f_pos95, f_vel = metrics(free)
    return {
        "n_tracks": len(tracks),
        "n_states": int(n_points),
        "n_segments": len(ours),
        "n1": int(sum(s.n1 for s in segmentations)),
        "n2": int(sum(s.n2 for s in segmentations)),
        "d_pos_m": d_pos,
        "d_pos_p95_m": d_pos95,
        "d_vel_mps": d_vel,
        "d_pos_shapefree_m": f_pos,
        "d_pos_p95_shapefree_m": f_pos95,
        "d_vel_shapefree_mps": f_vel,
        "d_pos_ratio": d_pos / f_pos if f_pos > 0 else float("nan"),
        "loglik_per_point": float(log_z.sum() / n_points),
    }
