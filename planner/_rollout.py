"""Cached DMP rollouts of a library on the planner's (primitive, duration) grid.

A retargeted primitive starts at ``y0 = 0``; its transformation system is linear in the state, so its
rollout is a superposition (see ``mplib._dmp``: ``y = g + p11(s) (y0 − g) + p12(s) T ẏ0 + η(g) R(s) w``
with ``s = t / T`` and ``η(g) = sqrt(g² + η_min²)``):

    y(t; g, ẏ0) = g · A_T(t) + η(g) · F_{m,T}(t) + ẏ0 · B_T(t)          (per dimension)

``A_T``, ``B_T`` depend only on the duration, ``F_{m,T}`` on the primitive's weights and the duration;
none depends on the start pose or speed (only :func:`mplib.to_kinematic` does). The cache extracts the
three responses, and their time derivatives, from three rollouts of the library per (m, T) at
construction and afterwards evaluates any batch of goals and initial rates with a few broadcast products
instead of the DMP's basis-function interpolation. It reproduces ``library.rollout`` to rounding error
(a test checks it); durations off the cached grid fall back to ``library.rollout``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numba
import numpy as np
from numpy.typing import NDArray

from mplib import MAX_SPEED_MPS, MotionPrimitiveLibrary, forcing_scale, to_kinematic

__all__ = ["RolloutCache"]

FloatArray = NDArray[np.float64]


class RolloutCache:
    """Superposition tables of a library's rollouts for given durations.

    Parameters
    ----------
    library : mplib.MotionPrimitiveLibrary
        The primitives.
    durations : sequence of ndarray
        Per primitive, the durations T [s] to tabulate (on the ``dt`` grid).
    dt : float
        Sample step [s].
    n_steps : int
        Samples per cached rollout (covers the longest edge and its tail).
    """

    def __init__(self, library: MotionPrimitiveLibrary, durations: Sequence[FloatArray], dt: float,
                 n_steps: int) -> None:
        self.library = library
        self.dt = float(dt)
        self.n_steps = int(n_steps)
        keys: list[tuple[int, int]] = []
        for m, grid in enumerate(durations):
            for T in np.asarray(grid, dtype=np.float64).tolist():
                keys.append((m, int(round(T / dt))))
        keys = sorted(set(keys))
        self._slot = {k: i for i, k in enumerate(keys)}
        c = len(keys)
        idx = np.array([k[0] for k in keys], dtype=np.intp)
        dur = np.array([k[1] * dt for k in keys], dtype=np.float64)
        eta_min = forcing_scale(np.zeros((1, 2)), np.zeros((1, 2)), library.config)[0]  # (2,)
        eta_one = forcing_scale(np.ones((1, 2)), np.zeros((1, 2)), library.config)[0]
        zeros = np.zeros((c, 2))
        ones = np.ones((c, 2))
        # three probes per key: (g=0, ẏ0=0) -> η_min F; (g=1, ẏ0=0) -> A + η(1) F; (g=0, ẏ0=1) -> B + η_min F
        all_idx = np.concatenate([idx, idx, idx])
        all_goal = np.concatenate([zeros, ones, zeros])
        all_dur = np.concatenate([dur, dur, dur])
        all_yd0 = np.concatenate([zeros, zeros, ones])
        _, y, yd = library.rollout(all_idx, all_goal, all_dur, dt, yd0=all_yd0, n_steps=self.n_steps)
        f_y, f_yd = y[:c] / eta_min, yd[:c] / eta_min
        self._f = np.stack([f_y, f_yd])  # (2, C, n, 2): position / velocity responses
        self._a = np.stack([y[c:2 * c] - eta_one * f_y, yd[c:2 * c] - eta_one * f_yd])
        self._b = np.stack([y[2 * c:] - eta_min * f_y, yd[2 * c:] - eta_min * f_yd])

    def _slots(self, index: NDArray[np.intp], duration: FloatArray) -> NDArray[np.intp]:
        """Return the cache slot of each (primitive, duration) pair, -1 where it is not tabulated."""
        k = np.round(np.asarray(duration) / self.dt).astype(np.intp)
        return np.array([self._slot.get((int(m), int(q)), -1) for m, q in zip(index.tolist(), k.tolist(),
                                                                                strict=True)], dtype=np.intp)

    def rollout(self, index: NDArray[np.intp], goal: FloatArray, duration: FloatArray, yd0: FloatArray,
                n_steps: int) -> tuple[FloatArray, FloatArray]:
        """Roll out a batch of retargeted primitives.

        Parameters
        ----------
        index : ndarray of int, shape (B,)
            Primitive indices.
        goal : ndarray of shape (B, 2)
            Goals ``(Δθ, Δv)`` [rad, m/s].
        duration : ndarray of shape (B,)
            Durations T [s].
        yd0 : ndarray of shape (B, 2)
            Initial rates [rad/s, m/s²].
        n_steps : int
            Samples to return.

        Returns
        -------
        y, yd : ndarray of shape (B, n_steps, 2)
            Same as ``library.rollout(index, goal, duration, dt, yd0=yd0, n_steps=n_steps)[1:]``.
        """
        slots = self._slots(index, duration)
        if n_steps > self.n_steps or np.any(slots < 0):
            _, y, yd = self.library.rollout(index, goal, duration, self.dt, yd0=yd0, n_steps=n_steps)
            return y, yd
        eta = forcing_scale(goal, np.zeros_like(goal), self.library.config)  # (B, 2)
        g, e, v = goal[None, :, None, :], eta[None, :, None, :], yd0[None, :, None, :]
        out = (g * self._a[:, slots, :n_steps] + e * self._f[:, slots, :n_steps]
               + v * self._b[:, slots, :n_steps])
        return out[0], out[1]

    def rollout_kinematic(self, index: NDArray[np.intp], goal: FloatArray, duration: FloatArray, yd0: FloatArray,
                          n_steps: int, x0: FloatArray, y0: FloatArray, theta0: FloatArray, v0: FloatArray
                          ) -> tuple[FloatArray, FloatArray]:
        """:meth:`rollout`, then :func:`mplib.to_kinematic` from each edge's start pose, in one compiled pass.

        Returns
        -------
        traj : ndarray of shape (B, n_steps, 5)
            ``to_kinematic(y, dt, x0, y0, theta0, v0)`` of the rollouts, the same bits.
        yd : ndarray of shape (B, n_steps, 2)
            The rollouts' rates, as :meth:`rollout` returns them.
        """
        slots = self._slots(index, duration)
        if n_steps > self.n_steps or np.any(slots < 0):
            yy, yd = self.rollout(index, goal, duration, yd0, n_steps)
            return to_kinematic(yy, self.dt, x0, y0, theta0, v0), yd
        eta = forcing_scale(goal, np.zeros_like(goal), self.library.config)  # (B, 2)
        f = np.ascontiguousarray
        return _superpose_kinematic(self._a, self._f, self._b, slots, f(goal, dtype=np.float64), eta,
                                    f(yd0, dtype=np.float64), int(n_steps), self.dt, f(x0, dtype=np.float64),
                                    f(y0, dtype=np.float64), f(theta0, dtype=np.float64), f(v0, dtype=np.float64),
                                    float(MAX_SPEED_MPS))


@numba.njit(cache=True)
def _superpose_kinematic(a: FloatArray, f: FloatArray, b: FloatArray, slots: NDArray[np.intp], goal: FloatArray,
                         eta: FloatArray, yd0: FloatArray, n_steps: int, dt: float, x0: FloatArray, y0: FloatArray,
                         theta0: FloatArray, v0: FloatArray, v_max: float
                         ) -> tuple[FloatArray, FloatArray]:  # pragma: no cover - compiled
    """Return :meth:`RolloutCache.rollout` and :func:`mplib.to_kinematic` of it, operation for operation."""
    n_b = slots.shape[0]
    traj = np.empty((n_b, n_steps, 5))
    yd = np.empty((n_b, n_steps, 2))
    half_dt = 0.5 * dt
    for e in range(n_b):
        sl = slots[e]
        sx = 0.0
        sy = 0.0
        cx_prev = 0.0
        cy_prev = 0.0
        for j in range(n_steps):
            for c in range(2):
                yd[e, j, c] = goal[e, c] * a[1, sl, j, c] + eta[e, c] * f[1, sl, j, c] + yd0[e, c] * b[1, sl, j, c]
            d_theta = goal[e, 0] * a[0, sl, j, 0] + eta[e, 0] * f[0, sl, j, 0] + yd0[e, 0] * b[0, sl, j, 0]
            d_v = goal[e, 1] * a[0, sl, j, 1] + eta[e, 1] * f[0, sl, j, 1] + yd0[e, 1] * b[0, sl, j, 1]
            theta = theta0[e] + d_theta
            v = min(max(v0[e] + d_v, 0.0), v_max)
            cx = v * math.cos(theta)
            cy = v * math.sin(theta)
            if j > 0:
                sx += half_dt * (cx + cx_prev)
                sy += half_dt * (cy + cy_prev)
            traj[e, j, 0] = j * dt
            traj[e, j, 1] = x0[e] + sx if j > 0 else x0[e]
            traj[e, j, 2] = y0[e] + sy if j > 0 else y0[e]
            traj[e, j, 3] = theta
            traj[e, j, 4] = v
            cx_prev = cx
            cy_prev = cy
    return traj, yd
