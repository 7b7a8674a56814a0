"""Vectorised collision checks between oriented boxes (separating-axis test).

Two rectangles overlap unless one of the four edge normals (two per rectangle) separates them: along an
axis ``a`` a rectangle with centre ``c``, unit axes ``u`` (along its heading) and ``n`` (to its left) and
half-sizes ``(l, w)`` projects onto ``[c·a − ρ, c·a + ρ]`` with ``ρ = l |u·a| + w |n·a|``. The boxes are
separated along ``a`` iff ``|(c₂ − c₁)·a| > ρ₁ + ρ₂``. Everything broadcasts, so one call checks all
candidate edges × vehicles × times; a bounding-circle pre-test keeps the exact test to close pairs.
Touching boxes (separation exactly zero) count as overlapping.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = ["boxes_overlap", "box_corners"]

FloatArray = NDArray[np.float64]


def boxes_overlap(c1: FloatArray, h1: FloatArray, half1: FloatArray,
                  c2: FloatArray, h2: FloatArray, half2: FloatArray) -> NDArray[np.bool_]:
    """Whether oriented rectangles overlap, element-wise with broadcasting.

    Parameters
    ----------
    c1 : ndarray of shape (..., 2)
        Centres of the first boxes [m].
    h1 : ndarray of shape (...)
        Headings of the first boxes (direction of their length) [rad].
    half1 : ndarray of shape (..., 2)
        Half-length and half-width of the first boxes [m].
    c2, h2, half2
        The same for the second boxes; all shapes broadcast together.

    Returns
    -------
    ndarray of bool, broadcast shape (...)
        True where the boxes overlap or touch.
    """
    c1, c2 = np.asarray(c1, dtype=np.float64), np.asarray(c2, dtype=np.float64)
    h1, h2 = np.asarray(h1, dtype=np.float64), np.asarray(h2, dtype=np.float64)
    half1, half2 = np.asarray(half1, dtype=np.float64), np.asarray(half2, dtype=np.float64)
    d = c2 - c1
    dx, dy = d[..., 0], d[..., 1]
    cos1, sin1 = np.cos(h1), np.sin(h1)
    cos2, sin2 = np.cos(h2), np.sin(h2)
    l1, w1 = half1[..., 0], half1[..., 1]
    l2, w2 = half2[..., 0], half2[..., 1]
    # relative rotation terms: u1·u2 = cos(h2-h1), u1·n2 = -sin(h2-h1), ...
    cr = np.abs(cos1 * cos2 + sin1 * sin2)
    sr = np.abs(sin2 * cos1 - cos2 * sin1)
    # axes of box 1: u1 = (cos1, sin1), n1 = (-sin1, cos1)
    sep = np.abs(dx * cos1 + dy * sin1) > l1 + l2 * cr + w2 * sr
    sep |= np.abs(-dx * sin1 + dy * cos1) > w1 + l2 * sr + w2 * cr
    # axes of box 2
    sep |= np.abs(dx * cos2 + dy * sin2) > l2 + l1 * cr + w1 * sr
    sep |= np.abs(-dx * sin2 + dy * cos2) > w2 + l1 * sr + w1 * cr
    return np.asarray(~sep)


def box_corners(center: FloatArray, heading: FloatArray, half: FloatArray) -> FloatArray:
    """Corners of oriented rectangles.

    Parameters
    ----------
    center : ndarray of shape (..., 2)
        Centres [m].
    heading : ndarray of shape (...)
        Headings [rad].
    half : ndarray of shape (..., 2)
        Half-length and half-width [m].

    Returns
    -------
    ndarray of shape (..., 4, 2)
        Corners counter-clockwise from the rear right [m].
    """
    center = np.asarray(center, dtype=np.float64)
    heading = np.asarray(heading, dtype=np.float64)
    half = np.asarray(half, dtype=np.float64)
    signs = np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]])
    local = signs * half[..., None, :]  # (..., 4, 2)
    c, s = np.cos(heading)[..., None], np.sin(heading)[..., None]
    x = local[..., 0] * c - local[..., 1] * s
    y = local[..., 0] * s + local[..., 1] * c
    return np.stack([x, y], axis=-1) + center[..., None, :]
