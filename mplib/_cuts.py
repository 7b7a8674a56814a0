"""Initial cut points of a track and the primitive coordinates of a segment.

Wang et al. (ITSC 2018) start the segmentation (Sec. III-A of the paper) from the
zero crossings of the course deviation Δθ: a driver's steering changes direction
there, so every primitive lies between two of them. On logged data the raw crossings
are dominated by heading noise (about 25 cuts per 10 s on NGSIM, see NOTES.md), so
this module makes them robust in three steps, each controlled by :class:`CutConfig`:

1. **Smoothing.** The heading rate θ̇ [rad/s] is the first derivative of a
   Savitzky-Golay fit of the unwrapped heading (window ``smooth_window_s``,
   polynomial order ``polyorder``); its sign is the sign of Δθ.
2. **Dead band.** A sample has a sign only where |θ̇| > ``dead_band_rad_s``; samples
   inside the band have none and cannot create a crossing by themselves. A crossing
   is a change of sign between two consecutive *signed* samples i < j. It is placed
   at the sample where |θ̇| is smallest when i and j are neighbours (j = i + 1), and
   at the middle of the in-band run ``round((i + j) / 2)`` otherwise: for a symmetric
   steering manoeuvre both are the zero of θ̇, and the middle is not moved around by
   noise in a long straight stretch.
3. **Minimum duration.** While a segment is shorter than ``min_segment_s``, the
   shortest one is merged away: an interior segment is merged with both neighbours
   (its two cuts are dropped, which keeps the signs of consecutive segments
   alternating: a brief reversal is noise inside one manoeuvre), a segment at a track
   end loses its one cut.

The segment coordinates follow the project conventions (INTERFACES.md): a segment
from sample a to b (inclusive; consecutive segments share their end sample) has
y(t) = [θ(t) − θ(a), v(t) − v(a)], v_init = v(a), goal g = y(b), T = (b − a)·dt.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from mplib._logs import Track
from mplib.errors import ParameterError

__all__ = ["CutConfig", "smooth_heading_rate", "initial_cuts", "segment_bounds", "segment_coordinates"]


def _check_float(name: str, value: object, low: float, high: float, *, low_open: bool = False) -> float:
    ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    if ok:
        v = float(value)  # type: ignore[arg-type]
        ok = (v > low if low_open else v >= low) and v <= high
    if not ok:
        lb = "(" if low_open else "["
        raise ParameterError(f"The '{name}' parameter of CutConfig must be a float in "
                             f"{lb}{low:g}, {high:g}]. Got {value!r} instead.")
    return float(value)  # type: ignore[arg-type]


@dataclass(frozen=True)
class CutConfig:
    """Parameters of the initial cut points (robust zero crossings of Δθ).

    The defaults were tuned on the bundled NGSIM dev set (the 1,105 tracks of at least
    2 s, 6,478 s in all) to leave it a little over-segmented, for the segmentation to
    merge. Measured with the defaults: 2,107 cuts, **3.25 cuts per 10 s, median segment
    duration 1.5 s** (segments between consecutive cuts or a track end). By site:
    US-101 and Peachtree 3.8-5.8 cuts per 10 s (median segment 1.2-1.6 s), Lankershim
    1.7 per 10 s (1.8-1.9 s: long waits at signals, where the held heading gives no
    sign). For comparison: sign changes of the raw Δθ give about 33 cuts per 10 s;
    smoothing alone (no dead band, no minimum duration) gives 6.5 per 10 s with a
    median segment of 0.9 s. The comma2k19 I-280 minute (freeway, GNSS heading, small
    corrections; 19 dropped samples, so it is resampled to 598 states) gets 32 cuts in
    59.7 s: 5.4 per 10 s, median segment 1.7 s.

    The dead band is small because real heading rates are small: on NGSIM the median
    smoothed |θ̇| while moving is 0.012 rad/s, on the comma2k19 freeway minute
    0.002 rad/s (a band of 0.01 rad/s leaves that file with no cut at all). It must
    not be zero: while a car stands its heading is held, and the smoothed rate is
    rounding noise (~1e-17 rad/s) whose sign would create cuts.

    Attributes
    ----------
    smooth_window_s : float
        Savitzky-Golay window [s]; converted to an odd number of samples, at least
        ``polyorder + 2``, and shortened to the track when the track is shorter.
        In (0, 60].
    polyorder : int
        Order of the Savitzky-Golay polynomial, in [1, 5].
    dead_band_rad_s : float
        Heading rates with |θ̇| at most this value [rad/s] have no sign. The default
        5e-4 rad/s (0.03 °/s) lies between the 10th and 25th percentiles of the
        smoothed |θ̇| of moving cars in both bundled files, and far above rounding
        noise. In [0, 1].
    min_segment_s : float
        Shortest segment kept [s]; shorter ones are merged (see the module docstring).
        In [0, 60].
    """

    smooth_window_s: float = 2.0  # [s]
    polyorder: int = 2  # [-]
    dead_band_rad_s: float = 0.0005  # [rad/s]
    min_segment_s: float = 0.4  # [s]

    def __post_init__(self) -> None:
        _check_float("smooth_window_s", self.smooth_window_s, 0.0, 60.0, low_open=True)
        if isinstance(self.polyorder, bool) or not isinstance(self.polyorder, (int, np.integer)) \
                or not 1 <= self.polyorder <= 5:
            raise ParameterError(f"The 'polyorder' parameter of CutConfig must be an int in [1, 5]. "
                                 f"Got {self.polyorder!r} instead.")
        _check_float("dead_band_rad_s", self.dead_band_rad_s, 0.0, 1.0)
        _check_float("min_segment_s", self.min_segment_s, 0.0, 60.0)


_DEFAULT = CutConfig()


def smooth_heading_rate(track: Track, config: CutConfig = _DEFAULT) -> NDArray[np.float64]:
    """Savitzky-Golay smoothed heading rate of a track.

    Parameters
    ----------
    track : Track
        Track with unwrapped heading [rad] and step ``dt`` [s].
    config : CutConfig, optional

    Returns
    -------
    ndarray of shape (n,)
        θ̇(t) [rad/s]. Tracks too short for a polynomial fit get the finite-difference
        gradient.
    """
    n = track.n
    h = track.heading
    if n < 2:
        return np.zeros(n)
    win = int(round(config.smooth_window_s / track.dt))
    win = max(win, config.polyorder + 2)
    if win % 2 == 0:
        win += 1
    if win > n:
        win = n if n % 2 else n - 1
    if win <= config.polyorder:
        return np.asarray(np.gradient(h, track.dt), dtype=np.float64)
    from scipy.signal import savgol_filter  # imported here: scipy.signal takes ~1 s to import

    return np.asarray(savgol_filter(h, win, config.polyorder, deriv=1, delta=track.dt, mode="interp"),
                      dtype=np.float64)


def _crossings(rate: NDArray[np.float64], dead_band: float) -> NDArray[np.int64]:
    """Cut indices at sign changes of ``rate`` outside the dead band."""
    sign = np.where(rate > dead_band, 1, np.where(rate < -dead_band, -1, 0))
    signed = np.flatnonzero(sign)
    if signed.size < 2:
        return np.empty(0, dtype=np.int64)
    s = sign[signed]
    change = np.flatnonzero(s[1:] != s[:-1])
    i, j = signed[change], signed[change + 1]
    adjacent = j == i + 1
    nearer_j = np.abs(rate[j]) < np.abs(rate[i])
    mid = np.floor((i + j) / 2 + 0.5).astype(np.int64)
    return np.where(adjacent, np.where(nearer_j, j, i), mid).astype(np.int64)


def _merge_short(cuts: list[int], n: int, min_len: float) -> list[int]:
    """Merge segments shorter than ``min_len`` samples, shortest first."""
    while cuts:
        bounds = [0, *cuts, n - 1]
        lengths = np.diff(bounds)
        k = int(np.argmin(lengths))
        if lengths[k] >= min_len:
            break
        if k == 0:
            del cuts[0]
        elif k == len(lengths) - 1:
            del cuts[-1]
        else:
            del cuts[k - 1:k + 1]
    return cuts


def initial_cuts(track: Track, config: CutConfig = _DEFAULT) -> NDArray[np.int64]:
    """Find the initial cut points: robust zero crossings of the course deviation Δθ.

    Parameters
    ----------
    track : Track
    config : CutConfig, optional

    Returns
    -------
    ndarray of int of shape (n1,)
        Interior cut indices, sorted, unique, each in [1, n − 2]; ``n1 = len(cuts)``.
        Consecutive cuts (and the track ends) are at least ``min_segment_s`` apart,
        rounded to samples.
    """
    n = track.n
    if n < 3:
        return np.empty(0, dtype=np.int64)
    rate = smooth_heading_rate(track, config)
    cuts = np.unique(np.clip(_crossings(rate, config.dead_band_rad_s), 1, n - 2))
    min_len = config.min_segment_s / track.dt - 1e-9
    return np.asarray(_merge_short(cuts.tolist(), n, min_len), dtype=np.int64)


def segment_bounds(cuts: ArrayLike, n: int) -> NDArray[np.int64]:
    """Sample ranges of the segments between cut points.

    Parameters
    ----------
    cuts : array_like of int of shape (k,)
        Sorted, unique interior cut indices in [1, n − 2].
    n : int
        Number of samples of the track, at least 2.

    Returns
    -------
    ndarray of int of shape (k + 1, 2)
        Rows ``[a, b]`` (inclusive); ``a`` of each row is ``b`` of the previous one,
        the first ``a`` is 0 and the last ``b`` is ``n − 1``.
    """
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 2:
        raise ParameterError(f"The 'n' parameter of segment_bounds must be an int >= 2. Got {n!r} instead.")
    c = np.asarray(cuts)
    if c.size == 0:
        c = np.empty(0, dtype=np.int64)
    if c.ndim != 1 or not (np.issubdtype(c.dtype, np.integer)):
        raise ParameterError(f"The 'cuts' parameter of segment_bounds must be a 1-D array of ints. "
                             f"Got {c.dtype} of shape {c.shape} instead.")
    if c.size and (c[0] < 1 or c[-1] > n - 2 or np.any(np.diff(c) <= 0)):
        raise ParameterError(f"The 'cuts' parameter of segment_bounds must be sorted, unique and in "
                             f"[1, {n - 2}]. Got {c.tolist()} instead.")
    edges = np.concatenate([[0], c.astype(np.int64), [n - 1]])
    return np.stack([edges[:-1], edges[1:]], axis=1)


def segment_coordinates(track: Track, a: int, b: int) -> tuple[float, NDArray[np.float64]]:
    """Primitive coordinates of the segment from sample ``a`` to ``b`` (inclusive).

    Parameters
    ----------
    track : Track
    a, b : int
        First and last sample, ``0 <= a < b <= n - 1``.

    Returns
    -------
    v_init : float
        v(a) [m/s].
    y : ndarray of shape (b - a + 1, 2)
        ``[θ(t) − θ(a), v(t) − v(a)]`` ([rad], [m/s]); ``y[0] = 0``, goal ``g = y[-1]``,
        duration ``T = (b − a)·dt``.
    """
    n = track.n
    for name, v in (("a", a), ("b", b)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
            raise ParameterError(f"The '{name}' parameter of segment_coordinates must be an int. "
                                 f"Got {v!r} instead.")
    if not 0 <= a < b <= n - 1:
        raise ParameterError(f"The segment of segment_coordinates must satisfy 0 <= a < b <= {n - 1}. "
                             f"Got a={a}, b={b} instead.")
    y = np.empty((b - a + 1, 2))
    y[:, 0] = track.heading[a:b + 1] - track.heading[a]
    y[:, 1] = track.speed[a:b + 1] - track.speed[a]
    return float(track.speed[a]), y
