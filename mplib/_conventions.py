"""The physical conventions of the project, defined once: heading, frames, and primitive → trajectory.

Frames and signs
----------------
- World frame: x, y in metres, as the log or highway-env gives them. highway-env's y axis points *down* the
  screen, but the maths is the same: heading θ is measured from +x towards +y [rad], so a positive Δθ turns
  from +x towards +y ("left" in the logs' east-north frame). Every module uses this one sign.
- Angles are wrapped to ``[-π, π)`` by :func:`wrap_angle` wherever a single angle is compared or written;
  along a track the heading is kept *unwrapped* (continuous), so that Δθ = θ(t) − θ(a) is a plain difference.
- Primitive coordinates (the paper's Sec. III-A): ``y = [Δθ_m, Δv_m]``, heading change [rad] and speed change
  [m/s] since the segment's start; time runs from 0 to T [s] (the DMP's τ = 1/T, :mod:`mplib._dmp`).
- A kinematic trajectory is an array of rows ``[t, x, y, θ, v]`` [s, m, m, rad, m/s], t from 0 at its start.

:func:`to_kinematic` turns primitive coordinates into such a trajectory from a start state, and
:func:`primitive_trajectory` does the whole "retarget primitive m to (g, T) and drive it from here" step that
the planner, the gymnasium env and the scoring all need.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

from mplib.errors import ParameterError

if TYPE_CHECKING:
    from mplib._library import MotionPrimitiveLibrary

__all__ = ["wrap_angle", "to_kinematic", "primitive_trajectory", "TRAJECTORY_COLUMNS", "MAX_SPEED_MPS"]

FloatArray = NDArray[np.float64]

#: Columns of a kinematic trajectory.
TRAJECTORY_COLUMNS: tuple[str, ...] = ("t", "x", "y", "theta", "v")

#: Fastest speed a trajectory may have: about 250 km/h, above any road vehicle in the logs or highway-env (whose
#: lane limit is 30 m/s). :func:`to_kinematic` clamps to it, so no primitive, however its weights were written,
#: drives the ego faster. [m/s]
MAX_SPEED_MPS = 70.0

_PI = math.pi
_TWO_PI = 2.0 * math.pi


def wrap_angle(angle: ArrayLike) -> FloatArray:
    """Wrap angles to ``[-π, π)`` [rad].

    Angles already in ``[-π, π)`` come back bit-exact; π itself maps to −π.

    Parameters
    ----------
    angle : array_like of any shape
        Angles [rad].

    Returns
    -------
    ndarray of the same shape
        Wrapped angles [rad].
    """
    out = np.array(angle, dtype=np.float64, copy=True)
    outside = (out < -_PI) | (out >= _PI)
    if np.any(outside):
        out[outside] = (out[outside] + _PI) % _TWO_PI - _PI
        out[out >= _PI] = -_PI  # rounding of the modulo can land exactly on π
    return out


def to_kinematic(y: ArrayLike, dt: float, x0: ArrayLike, y0: ArrayLike, theta0: ArrayLike,
                 v0: ArrayLike, *, v_max: float = MAX_SPEED_MPS) -> FloatArray:
    """Turn primitive coordinates into a kinematic trajectory.

    Parameters
    ----------
    y : array_like of shape (..., n, 2)
        ``[Δθ_m, Δv_m]`` [rad, m/s] relative to the start.
    dt : float
        Sample step [s].
    x0, y0 : array_like of shape (...) or scalar
        Start position [m].
    theta0 : array_like of shape (...) or scalar
        Start heading [rad] (see the module docstring for the sign).
    v0 : array_like of shape (...) or scalar
        Start speed [m/s].
    v_max : float, optional
        Speed clamp [m/s] (default :data:`MAX_SPEED_MPS`): a physical bound, never reached by a library
        learned from driving data, that keeps a hostile or broken library from producing impossible speeds.

    Returns
    -------
    ndarray of shape (..., n, 5)
        Columns ``[t [s], x [m], y [m], theta [rad], v [m/s]]``: ``theta = theta0 + Δθ_m``,
        ``v = clip(v0 + Δv_m, 0, v_max)``, x and y integrated from v and theta by the trapezoid rule.
    """
    yy = np.asarray(y, dtype=np.float64)
    if yy.ndim < 2 or yy.shape[-1] != 2:
        raise ParameterError(
            f"The 'y' parameter of to_kinematic must have shape (..., n, 2). Got {yy.shape}.")
    lead = yy.shape[:-2]
    n = yy.shape[-2]

    def bc(v: ArrayLike) -> FloatArray:
        return np.broadcast_to(np.asarray(v, dtype=np.float64), lead)[..., None]

    theta = bc(theta0) + yy[..., 0]
    if not (isinstance(v_max, (int, float)) and not isinstance(v_max, bool) and v_max > 0):
        raise ParameterError(f"The 'v_max' parameter of to_kinematic must be a float > 0 [m/s]. Got {v_max!r}.")
    v = np.clip(bc(v0) + yy[..., 1], 0.0, float(v_max))
    out = np.empty((*lead, n, 5))
    out[..., 0] = np.arange(n) * float(dt)
    for col, comp, start in ((1, v * np.cos(theta), x0), (2, v * np.sin(theta), y0)):
        inc = 0.5 * float(dt) * (comp[..., 1:] + comp[..., :-1])
        out[..., 0:1, col] = bc(start)
        out[..., 1:, col] = bc(start) + np.cumsum(inc, axis=-1)
    out[..., 3] = theta
    out[..., 4] = v
    return out


def primitive_trajectory(library: MotionPrimitiveLibrary, index: int, goal: ArrayLike, duration: float,
                         start: ArrayLike, dt: float, *, n_steps: int | None = None) -> FloatArray:
    """Retarget primitive ``index`` to goal g and duration T, and drive it from a start state.

    Parameters
    ----------
    library : MotionPrimitiveLibrary
        The primitives.
    index : int
        Primitive m.
    goal : array_like of shape (2,)
        ``g = [Δθ_T, Δv_T]`` [rad, m/s].
    duration : float
        T [s], positive.
    start : array_like of shape (4,)
        ``[x, y, θ, v]`` of the start [m, m, rad, m/s].
    dt : float
        Output sample step [s].
    n_steps : int, optional
        Number of samples; by default ``round(T / dt) + 1`` (at least 2), so the last sample is at about T.

    Returns
    -------
    ndarray of shape (n_steps, 5)
        Rows ``[t, x, y, θ, v]``, t from 0.
    """
    x0, y0, theta0, v0 = np.asarray(start, dtype=np.float64).reshape(4)
    n = max(2, int(round(float(duration) / float(dt))) + 1) if n_steps is None else int(n_steps)
    g = np.asarray(goal, dtype=np.float64).reshape(1, 2)
    _, y, _ = library.rollout([int(index)], g, [float(duration)], float(dt), n_steps=n)
    return to_kinematic(y[0], float(dt), x0, y0, theta0, v0)
