"""Synthetic driving tracks made of known primitives: planted ground truth for the segmentation.

Each track is a random sequence of primitives from a small hand-made set (turns, a lane change, speeding
up, braking, cruising). A primitive's segment is its DMP (fitted once to a minimum-jerk demonstration)
retargeted to a random goal and duration around the primitive's own, so the data come from the model
family; Gaussian noise is added to heading and speed. The candidate cut points are the true cuts plus
spurious ones inside segments, the over-segmentation EM has to undo.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from mplib._dmp import DMPBatch, DMPConfig, dmp_fit, dmp_rollout, forcing_scale
from mplib._logs import Track, make_track
from mplib.errors import ParameterError

__all__ = ["PlantedTracks", "SYNTHETIC_PRIMITIVES", "planted_tracks"]


def _minjerk(s: NDArray[np.float64]) -> NDArray[np.float64]:
    return np.asarray(10 * s**3 - 15 * s**4 + 6 * s**5)


def _bump(s: NDArray[np.float64]) -> NDArray[np.float64]:
    return np.asarray(16 * s**2 * (1 - s) ** 2)


# name: (heading shape, heading amplitude [rad], speed change [m/s], duration [s])
SYNTHETIC_PRIMITIVES: dict[str, tuple[str, float, float, float]] = {
    "left_turn": ("step", 1.2, -1.5, 5.0),
    "right_turn": ("step", -1.2, 1.0, 4.0),
    "lane_change_left": ("bump", 0.1, 0.0, 5.0),
    "speed_up": ("step", 0.0, 4.0, 4.0),
    "brake": ("step", 0.0, -4.0, 3.0),
}


@dataclass(frozen=True)
class PlantedTracks:
    """Synthetic tracks with their ground truth.

    Attributes
    ----------
    tracks : list of Track
    true_cuts : list of ndarray of int
        True interior cut points per track.
    candidate_cuts : list of ndarray of int
        True cuts plus spurious ones, per track.
    labels : list of ndarray of int
        True primitive index of each segment, per track (index into ``names``).
    names : tuple of str
        Primitive names.
    """

    tracks: list[Track]
    true_cuts: list[NDArray[np.intp]]
    candidate_cuts: list[NDArray[np.intp]]
    labels: list[NDArray[np.intp]]
    names: tuple[str, ...]


def _true_batch(config: DMPConfig, dt: float) -> DMPBatch:
    demos = []
    for shape, amp, dv, dur in SYNTHETIC_PRIMITIVES.values():
        s = np.linspace(0.0, 1.0, int(round(dur / dt)) + 1)
        heading = amp * (_minjerk(s) if shape == "step" else _bump(s))
        demos.append(np.stack([heading, dv * _minjerk(s)], axis=1))
    return dmp_fit(demos, dt, config, yd0=np.zeros((len(demos), 2)))


def _ar_noise(rng: np.random.Generator, n: int, roots: tuple[float, float]) -> NDArray[np.float64]:
    """Return n samples of the unit-variance stationary AR(2) noise with real roots ``roots`` (white for (0, 0))."""
    if tuple(roots) == (0.0, 0.0):
        return np.asarray(rng.normal(0.0, 1.0, n))
    from scipy.signal import lfilter

    r1, r2 = (float(r) for r in roots)
    if not (0.0 <= r1 < 1.0 and 0.0 <= r2 < 1.0):
        raise ParameterError(f"The 'noise_roots' parameter of planted_tracks must be two floats in [0, 1). "
                             f"Got {roots!r} instead.")
    a1, a2 = r1 + r2, -r1 * r2
    burn = 500
    x = lfilter([1.0], [1.0, -a1, -a2], rng.normal(0.0, 1.0, n + burn))[burn:]
    rho1 = a1 / (1.0 - a2)
    var = 1.0 / (1.0 - a1 * rho1 - a2 * (a1 * rho1 + a2))  # stationary variance of unit innovations
    return np.asarray(x / np.sqrt(var))


def planted_tracks(n_tracks: int = 40, *, segments_per_track: tuple[int, int] = (3, 6),
                   spurious_per_segment: float = 1.0, heading_noise: float = 0.003, speed_noise: float = 0.03,
                   dt: float = 0.1, seed: int | None = 0, config: DMPConfig | None = None,
                   amplitude_spread: float = 0.0, peak_cuts: bool = False,
                   noise_roots: tuple[float, float] = (0.0, 0.0)) -> PlantedTracks:
    """Generate tracks made of known primitives.

    Parameters
    ----------
    n_tracks : int
        Number of tracks.
    segments_per_track : (int, int)
        Inclusive range of the number of segments per track.
    spurious_per_segment : float
        Mean number of spurious candidate cuts inside each segment (Poisson).
    heading_noise, speed_noise : float
        Standard deviation of the additive noise [rad], [m/s].
    dt : float
        Sample step [s].
    seed : int or None
        Random seed.
    config : DMPConfig, optional
        DMP representation used to generate the segments.
    amplitude_spread : float
        Each segment's forcing term (its shape, not its goal) is scaled by a factor drawn uniformly from
        [1 − a, 1 + a]: a primitive then generates a family of shapes, e.g. lane changes of different
        heading peaks (0: one shape per primitive, up to goal and duration).
    peak_cuts : bool
        Add a spurious candidate cut at the heading peak of every lane change (where the heading rate
        changes sign, as the initial cut detector finds it on real lane changes).
    noise_roots : (float, float)
        Roots (r1, r2) in [0, 1) of the stationary AR(2) process of the noise in both dimensions, scaled to
        the standard deviations above ((0, 0): white noise, drawn exactly as before this option existed).
    """
    rng = np.random.default_rng(seed)
    cfg = config if config is not None else DMPConfig()
    truth = _true_batch(cfg, dt)
    names = tuple(SYNTHETIC_PRIMITIVES)
    tracks, true_cuts, cand_cuts, labels = [], [], [], []
    for k in range(n_tracks):
        n_seg = int(rng.integers(segments_per_track[0], segments_per_track[1] + 1))
        v = float(rng.uniform(8.0, 14.0))
        theta = float(rng.uniform(-np.pi, np.pi))
        heading_parts, speed_parts, cuts, labs, spurious = [], [], [], [], []
        pos = 0
        prev = -1
        for _ in range(n_seg):
            choices = [i for i in range(len(names)) if i != prev]
            if v < 6.0:
                choices = [i for i in choices if names[i] != "brake"]
            if v > 18.0:
                choices = [i for i in choices if names[i] != "speed_up"]
            m = int(rng.choice(choices))
            prev = m
            goal = truth.goal[m] * rng.uniform(0.8, 1.2, size=2)
            dur = float(np.round(truth.duration[m] * rng.uniform(0.8, 1.2) / dt) * dt)
            eta = forcing_scale(goal[None], np.zeros((1, 2)), cfg)
            scale = eta / forcing_scale(truth.goal[m][None], np.zeros((1, 2)), cfg)
            amp = float(rng.uniform(1.0 - amplitude_spread, 1.0 + amplitude_spread)) if amplitude_spread else 1.0
            batch = DMPBatch(weights=amp * truth.weights[m][None], y0=np.zeros((1, 2)), goal=goal[None],
                             duration=np.array([dur]), yd0=truth.yd0[m][None] * scale)
            n_steps = int(round(dur / dt)) + 1
            _, y, _ = dmp_rollout(batch, dt, cfg, n_steps=n_steps)
            seg = y[0]
            start = 0 if pos == 0 else 1
            heading_parts.append(theta + seg[start:, 0])
            speed_parts.append(v + seg[start:, 1])
            theta, v = theta + float(seg[-1, 0]), v + float(seg[-1, 1])
            n_sp = int(rng.poisson(spurious_per_segment))
            inner = np.arange(pos + 5, pos + n_steps - 1 - 5)
            if n_sp and inner.size:
                spurious.extend(rng.choice(inner, size=min(n_sp, inner.size), replace=False).tolist())
            if peak_cuts and names[m].startswith("lane_change"):
                spurious.append(pos + int(np.argmax(np.abs(seg[:, 0]))))
            pos += n_steps - 1
            cuts.append(pos)
            labs.append(m)
        heading = np.concatenate(heading_parts)
        speed = np.concatenate(speed_parts)
        n = heading.size
        heading_obs = heading + heading_noise * _ar_noise(rng, n, noise_roots)
        speed_obs = speed + speed_noise * _ar_noise(rng, n, noise_roots)
        t = np.arange(n) * dt
        x = np.concatenate([[0.0], np.cumsum(speed[:-1] * np.cos(heading[:-1]) * dt)])
        yy = np.concatenate([[0.0], np.cumsum(speed[:-1] * np.sin(heading[:-1]) * dt)])
        tracks.append(make_track("synthetic", f"seed{seed}", str(k), t, x, yy, heading_obs, speed_obs))
        tc = np.array(cuts[:-1], dtype=np.intp)
        true_cuts.append(tc)
        cand_cuts.append(np.unique(np.concatenate([tc, np.asarray(spurious, dtype=np.intp)])))
        labels.append(np.array(labs, dtype=np.intp))
    return PlantedTracks(tracks, true_cuts, cand_cuts, labels, names)
