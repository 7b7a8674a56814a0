r"""Dynamic movement primitives (DMPs) for driving segments: fit, roll out, retarget.

This module implements the motion-primitive representation of Wang et al., "Learning to Segment and
Represent Motion Primitives from Driving Data" (ITSC 2018), Sec. III-A, Eq. 2-3, for the
two-dimensional primitive coordinates of a segment (see ``INTERFACES.md``)

.. math::  y(t) = [\Delta\theta_m(t),\ \Delta v_m(t)] \quad [\mathrm{rad}],\ [\mathrm{m/s}].

Model
-----
Point-to-point DMP with duration :math:`T` [s], time scaling :math:`\tau = 1/T` [1/s] and, per dimension,

.. math::

    \dot z &= -\tau\,\alpha_z\, z, \qquad z(0) = 1
        && \text{(canonical system, paper Eq. 3)}\\
    \ddot y &= \tau^2\left[\alpha_y\left(\beta_y (g - y) - \dot y/\tau\right)
        + \eta \odot f(z)\right] && \text{(transformation system, paper Eq. 2)}\\
    f(z) &= \frac{\sum_k \psi_k(z)\, w_k}{\sum_k \psi_k(z)}\, z, \qquad
    \psi_k(z) = \exp\left(-h_k (z - c_k)^2\right), \qquad k = 0..K-1.

Mapping to the paper's Eq. 2-3: the paper writes :math:`\tau\dot v = \alpha_y(\beta_y(g-y) - v) + f`,
:math:`\tau\dot y = v` with :math:`\tau` the *duration*; here ``tau`` is the rate :math:`1/T`, so
:math:`v = \dot y/\tau` and the two are the same system. The paper's amplitude factor
:math:`(g - y_0)` multiplying :math:`f` is replaced by

.. math::  \eta = \sqrt{(g - y_0)^2 + \eta_{min}^2} \quad\text{(per dimension)}

because :math:`g - y_0` vanishes for the heading of a lane change (heading bump that returns to zero,
:math:`g \approx y_0`), which would make such a segment unrepresentable and its weights explode (the same
open problem as in pydmps). :math:`\eta` is sign-free, smooth and never below
``DMPConfig.eta_min`` = (0.05 rad, 0.5 m/s). The centres :math:`c_k = \exp(-\alpha_z k/(K-1))` are
evenly spaced in time; the widths :math:`h_k = \ln 2/(c_{k+1} - c_k)^2` (the last repeats its neighbour's)
make each basis function fall to one half at its neighbour's centre. The default
:math:`\alpha_y = 25 = 4\beta_y` makes the system critically damped, and :math:`\alpha_z = \ln 100` ends the
phase at :math:`z(T) = 0.01`.

Normalised time and the universal responses
-------------------------------------------
In normalised time :math:`s = t/T` with :math:`y' = dy/ds = T\dot y` the system reads

.. math:: y'' = \alpha_y\left(\beta_y (g - y) - y'\right) + \eta \odot f(z(s)), \qquad z(s) = e^{-\alpha_z s},

which does not depend on :math:`T`. It is linear in :math:`w`, so

.. math:: y(s) = y_{free}(s;\ y_0, g, y'(0)) + \eta \odot \left(R(s)\, w\right),

where :math:`y_{free}` is the unforced spring-damper solution (closed form, matrix exponential of the
2x2 system) and :math:`R(s)` of shape (K,) holds the response to each basis function from rest. ``R`` is
universal: it depends on the configuration only, and is tabulated once per configuration on a fine grid
of :math:`s \in [0, 4]` (RK4 with 8 substeps per grid step of 1e-3, cubic Hermite interpolation between
grid points using the tabulated derivatives; interpolation error ~1e-10 relative). Past :math:`s = 4`
(:math:`z < 10^{-8}`), the forcing is negligible and the state is propagated in closed form.

Fitting (:func:`dmp_fit`): ``"lstsq"`` solves, per segment, the ridge least-squares problem on the demo
*positions* (never on finite-difference accelerations) at the segment's own :math:`s_i = i/(n-1)`;
segments of the same length share :math:`R(s_i)` and hence one factorisation, so thousands of segments of
different lengths are fitted in one call. ``"lwr"`` is the paper's Algorithm 1 (locally weighted
regression of each weight on the forcing-term target computed from the demo's derivatives).
:func:`dmp_integrate` is an explicit RK4 integrator of the physical-time system (phase integrated as a
state, so every stage sees its own phase) that serves as reference for :func:`dmp_rollout`.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from mplib.errors import ParameterError

__all__ = [
    "DMPConfig",
    "DMPBatch",
    "dmp_fit",
    "dmp_rollout",
    "dmp_rollout_each",
    "dmp_integrate",
    "forcing_scale",
    "basis_functions",
    "estimate_yd0",
    "retarget",
    "deviations",
    "dmp_caches",
]

_S_MAX = 4.0  # end of the tabulated normalised time [-]
_DS = 1e-3  # tabulation step in normalised time [-]
_SUBSTEPS = 8  # RK4 substeps per tabulation step
_YD0_POINTS = 5  # samples used by the one-sided initial-velocity estimate
_FIT_METHODS = ("lstsq", "lwr")

FloatArray = NDArray[np.float64]


def _is_real(value: object) -> bool:
    real = isinstance(value, (int, float, np.integer, np.floating))
    return real and not isinstance(value, (bool, np.bool_))


@dataclass(frozen=True)
class DMPConfig:
    """Hyperparameters of the DMP representation (validated on construction).

    Parameters
    ----------
    n_basis : int
        Number K of Gaussian basis functions per dimension, in [2, 200].
    alpha_y : float
        Spring-damper gain of the transformation system [-] (> 0).
    beta_y : float
        Spring-damper gain of the transformation system [-] (> 0); ``alpha_y = 4 beta_y`` is critically
        damped.
    alpha_z : float
        Decay of the canonical system [-] (> 0); ``z(T) = exp(-alpha_z)``.
    eta_min : tuple of float
        Floor of the forcing-term amplitude ``(Δθ [rad], Δv [m/s])``, both > 0.
    fit_method : {"lstsq", "lwr"}
        ``"lstsq"``: ridge least squares on positions; ``"lwr"``: the paper's locally weighted regression.
    ridge : float
        Ridge coefficient (>= 0), relative to the mean diagonal of the normal matrix (``"lstsq"``) or of
        the LWR denominators (``"lwr"``), so it does not depend on units or segment length.
    """

    n_basis: int = 20
    alpha_y: float = 25.0  # [-]
    beta_y: float = 6.25  # [-]
    alpha_z: float = math.log(100.0)  # [-]
    eta_min: tuple[float, float] = (0.05, 0.5)  # [rad], [m/s]
    fit_method: Literal["lstsq", "lwr"] = "lstsq"
    ridge: float = 1e-6  # [-] relative

    def __post_init__(self) -> None:
        name = type(self).__name__
        if not isinstance(self.n_basis, (int, np.integer)) or isinstance(self.n_basis, (bool, np.bool_)) \
                or not 2 <= int(self.n_basis) <= 200:
            raise ParameterError(
                f"The 'n_basis' parameter of {name} must be an int in [2, 200]. "
                f"Got {self.n_basis!r} instead.")
        object.__setattr__(self, "n_basis", int(self.n_basis))
        for attr in ("alpha_y", "beta_y", "alpha_z"):
            value = getattr(self, attr)
            if not _is_real(value) or not math.isfinite(float(value)) or float(value) <= 0.0:
                raise ParameterError(
                    f"The '{attr}' parameter of {name} must be a finite float > 0. Got {value!r} instead.")
            object.__setattr__(self, attr, float(value))
        eta = self.eta_min
        ok = isinstance(eta, (tuple, list, np.ndarray)) and len(eta) == 2 and all(
            _is_real(e) and math.isfinite(float(e)) and float(e) > 0.0 for e in eta)
        if not ok:
            raise ParameterError(
                f"The 'eta_min' parameter of {name} must be a pair of finite floats > 0 ([rad], [m/s]). "
                f"Got {eta!r} instead.")
        object.__setattr__(self, "eta_min", (float(eta[0]), float(eta[1])))
        if self.fit_method not in _FIT_METHODS:
            raise ParameterError(
                f"The 'fit_method' parameter of {name} must be one of {list(_FIT_METHODS)}. "
                f"Got {self.fit_method!r} instead.")
        if not _is_real(self.ridge) or not math.isfinite(float(self.ridge)) or float(self.ridge) < 0.0:
            raise ParameterError(
                f"The 'ridge' parameter of {name} must be a finite float >= 0. Got {self.ridge!r} instead.")
        object.__setattr__(self, "ridge", float(self.ridge))

    def to_dict(self) -> dict[str, Any]:
        """Return the configuration as a JSON-able dict."""
        d = dataclasses.asdict(self)
        d["eta_min"] = list(self.eta_min)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> DMPConfig:
        """Build a configuration from :meth:`to_dict` output (unknown keys raise :class:`ParameterError`)."""
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise ParameterError(
                f"Unknown DMPConfig field(s) {unknown}; expected a subset of {sorted(names)}.")
        kw = dict(d)
        if "eta_min" in kw:
            kw["eta_min"] = tuple(kw["eta_min"])
        return cls(**kw)


def _as_float_array(name: str, value: ArrayLike, shape: tuple[int | None, ...]) -> FloatArray:
    try:
        arr = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ParameterError(f"The '{name}' field of DMPBatch must be a float array. Got {value!r}.") from exc
    if arr.ndim != len(shape) or any(s is not None and a != s for a, s in zip(arr.shape, shape, strict=True)):
        want = "(" + ", ".join("B" if s is None else str(s) for s in shape) + ")"
        raise ParameterError(
            f"The '{name}' field of DMPBatch must have shape {want}. Got shape {arr.shape} instead.")
    if not np.all(np.isfinite(arr)):
        raise ParameterError(f"The '{name}' field of DMPBatch must be finite.")
    return arr


@dataclass(frozen=True, eq=False)
class DMPBatch:
    """Parameters of B point-to-point DMPs (fitted, or set up to be rolled out).

    Parameters
    ----------
    weights : ndarray of shape (B, 2, K)
        Forcing-term weights per segment and dimension [-] (the forcing term is scaled by ``eta``).
    y0 : ndarray of shape (B, 2)
        Start ``[Δθ_m, Δv_m]`` [rad, m/s] (zero for segments in primitive coordinates).
    goal : ndarray of shape (B, 2)
        Goal g [rad, m/s].
    duration : ndarray of shape (B,)
        Duration T [s], > 0.
    yd0 : ndarray of shape (B, 2)
        Initial velocity dy/dt [rad/s, m/s^2].
    """

    weights: FloatArray
    y0: FloatArray
    goal: FloatArray
    duration: FloatArray
    yd0: FloatArray = None  # type: ignore[assignment]  # None -> zeros, set in __post_init__

    def __post_init__(self) -> None:
        w = _as_float_array("weights", self.weights, (None, 2, None))
        b = w.shape[0]
        object.__setattr__(self, "weights", w)
        object.__setattr__(self, "y0", _as_float_array("y0", self.y0, (b, 2)))
        object.__setattr__(self, "goal", _as_float_array("goal", self.goal, (b, 2)))
        dur = _as_float_array("duration", self.duration, (b,))
        if np.any(dur <= 0.0):
            raise ParameterError(f"The 'duration' field of DMPBatch must be > 0 [s]. Got min {dur.min()!r}.")
        object.__setattr__(self, "duration", dur)
        yd0 = np.zeros((b, 2)) if self.yd0 is None else self.yd0
        object.__setattr__(self, "yd0", _as_float_array("yd0", yd0, (b, 2)))

    def __len__(self) -> int:
        return int(self.weights.shape[0])

    @property
    def n_basis(self) -> int:
        """Number K of basis functions per dimension."""
        return int(self.weights.shape[2])

    def select(self, index: ArrayLike | slice) -> DMPBatch:
        """Return the sub-batch of rows ``index`` (int array, slice or boolean mask)."""
        rows = np.arange(len(self))
        idx = rows[index] if isinstance(index, slice) else np.atleast_1d(rows[np.asarray(index)])
        return DMPBatch(self.weights[idx], self.y0[idx], self.goal[idx], self.duration[idx], self.yd0[idx])

    @staticmethod
    def concatenate(batches: Sequence[DMPBatch]) -> DMPBatch:
        """Stack several batches into one."""
        if not batches:
            raise ParameterError("DMPBatch.concatenate needs at least one batch.")
        return DMPBatch(
            np.concatenate([b.weights for b in batches]), np.concatenate([b.y0 for b in batches]),
            np.concatenate([b.goal for b in batches]), np.concatenate([b.duration for b in batches]),
            np.concatenate([b.yd0 for b in batches]))


def retarget(batch: DMPBatch, goal: ArrayLike | None = None, duration: ArrayLike | None = None,
             yd0: ArrayLike | None = None, y0: ArrayLike | None = None) -> DMPBatch:
    """Return ``batch`` with new goals, durations, initial velocities or starts (shape kept by the weights).

    Parameters
    ----------
    batch : DMPBatch
        The primitives.
    goal : array_like of shape (B, 2) or (2,), optional
        New goals [rad, m/s].
    duration : array_like of shape (B,) or scalar, optional
        New durations [s].
    yd0 : array_like of shape (B, 2) or (2,), optional
        New initial velocities [rad/s, m/s^2].
    y0 : array_like of shape (B, 2) or (2,), optional
        New starts [rad, m/s].

    Returns
    -------
    DMPBatch
        A new batch with the same weights.
    """
    b = len(batch)

    def pick(new: ArrayLike | None, old: FloatArray) -> FloatArray:
        return old if new is None else np.broadcast_to(np.asarray(new, dtype=np.float64), old.shape).copy()

    return DMPBatch(batch.weights, pick(y0, batch.y0), pick(goal, batch.goal),
                    pick(duration, batch.duration) if b else batch.duration, pick(yd0, batch.yd0))


# ----------------------------------------------------------------------------------------------------------
# basis, closed-form free response, tabulated forced responses


def _centres_widths(n_basis: int, alpha_z: float) -> tuple[FloatArray, FloatArray]:
    c = np.exp(-alpha_z * np.arange(n_basis) / (n_basis - 1))
    h = np.empty(n_basis)
    h[:-1] = math.log(2.0) / np.diff(c) ** 2
    h[-1] = h[-2]
    return c, h


def basis_functions(z: ArrayLike, config: DMPConfig = DMPConfig()) -> FloatArray:
    """Normalised, phase-weighted basis ``phi_k(z) = psi_k(z) z / sum_j psi_j(z)``.

    Parameters
    ----------
    z : array_like of shape (...)
        Phase values in (0, 1].
    config : DMPConfig
        Basis size and canonical-system decay.

    Returns
    -------
    ndarray of shape (..., K)
        ``f(z) = phi(z) @ w`` for weights ``w`` of shape (K,).
    """
    c, h = _centres_widths(config.n_basis, config.alpha_z)
    zz = np.asarray(z, dtype=np.float64)[..., None]
    logpsi = -h * (zz - c) ** 2
    logpsi -= logpsi.max(axis=-1, keepdims=True)  # stable normalisation far from every centre
    psi = np.exp(logpsi)
    return np.asarray(psi / psi.sum(axis=-1, keepdims=True) * zz, dtype=np.float64)


def _phi_free(s: FloatArray, alpha_y: float, beta_y: float) -> tuple[FloatArray, FloatArray, FloatArray,
                                                                    FloatArray]:
    """Entries (p11, p12, p21, p22) of expm(A s), A = [[0, 1], [-a b, -a]], elementwise in ``s >= 0``."""
    a, ab = alpha_y, alpha_y * beta_y
    mu = -0.5 * a
    d2 = 0.25 * a * a - ab
    if abs(d2) <= 1e-12 * a * a:  # critically damped (the default): repeated eigenvalue
        e = np.exp(mu * s)
        ch = e * (1.0 + 0.5 * d2 * s * s)
        sh = e * (s + d2 * s**3 / 6.0)
    elif d2 > 0.0:  # over-damped; combine exponentials so nothing overflows
        d = math.sqrt(d2)
        ep, em = np.exp((mu + d) * s), np.exp((mu - d) * s)
        ch, sh = 0.5 * (ep + em), 0.5 * (ep - em) / d
    else:  # under-damped
        om = math.sqrt(-d2)
        e = np.exp(mu * s)
        ch, sh = e * np.cos(om * s), e * np.sin(om * s) / om
    return ch + 0.5 * a * sh, sh, -ab * sh, ch - 0.5 * a * sh


class _Tables:
    """Forced responses R(s), R'(s), R''(s) of shape (N, K) on the grid s = i * _DS, i = 0..N-1."""

    def __init__(self, config: DMPConfig) -> None:
        a, ab = config.alpha_y, config.alpha_y * config.beta_y
        n_grid = int(round(_S_MAX / _DS)) + 1
        h = _DS / _SUBSTEPS
        n_sub = (n_grid - 1) * _SUBSTEPS
        # forcing at every RK4 stage time (steps and half steps), one vectorised evaluation
        s_stage = np.arange(2 * n_sub + 1) * (0.5 * h)
        u = basis_functions(np.exp(-config.alpha_z * s_stage), config)  # (2 n_sub + 1, K)
        u0, um, u1 = u[0:-1:2], u[1::2], u[2::2]
        # RK4 for x' = A x + b u(s), b = [0, 1], written as x+ = M x + q0 u0 + qm um + q1 u1 (exact algebra)
        mat = np.array([[0.0, 1.0], [-ab, -a]])
        ha = h * mat
        eye = np.eye(2)
        m = eye + ha + ha @ ha / 2 + ha @ ha @ ha / 6 + ha @ ha @ ha @ ha / 24
        bvec = np.array([0.0, 1.0])
        q0 = h / 6 * (bvec + ha @ bvec + ha @ ha @ bvec / 2 + ha @ ha @ ha @ bvec / 4)
        qm = h / 6 * (4 * bvec + 2 * ha @ bvec + ha @ ha @ bvec / 2)
        q1 = h / 6 * bvec
        drive = q0[None, :, None] * u0[:, None, :] + qm[None, :, None] * um[:, None, :] \
            + q1[None, :, None] * u1[:, None, :]  # (n_sub, 2, K)
        x = np.zeros((2, config.n_basis))
        out = np.empty((n_grid, 2, config.n_basis))
        out[0] = x
        for i in range(n_sub):
            x = m @ x + drive[i]
            if (i + 1) % _SUBSTEPS == 0:
                out[(i + 1) // _SUBSTEPS] = x
        self.s_max = (n_grid - 1) * _DS
        self.r = np.ascontiguousarray(out[:, 0])
        self.dr = np.ascontiguousarray(out[:, 1])
        self.ddr = -ab * self.r - a * self.dr + u[:: 2 * _SUBSTEPS]
        self.n_grid = n_grid
        # cubic Hermite pieces in power form, coef[i, c] (K,) multiplies u^c on [s_i, s_i+1], u in [0, 1]
        self.coef = self._power_form(self.r, self.dr)  # (N-1, 4, K) -> R
        self.coef_d = self._power_form(self.dr, self.ddr)  # (N-1, 4, K) -> R'

    @staticmethod
    def _power_form(f: FloatArray, df: FloatArray) -> FloatArray:
        f0, f1, d0, d1 = f[:-1], f[1:], _DS * df[:-1], _DS * df[1:]
        return np.ascontiguousarray(np.stack(
            [f0, d0, 3 * (f1 - f0) - 2 * d0 - d1, 2 * (f0 - f1) + d0 + d1], axis=1))

    def _locate(self, s: FloatArray) -> tuple[NDArray[np.intp], FloatArray]:
        x = np.clip(s, 0.0, self.s_max) / _DS
        i = np.minimum(x.astype(np.intp), self.n_grid - 2)
        return i, x - i

    def interp(self, s: FloatArray, derivative: bool = False) -> FloatArray:
        """Cubic Hermite interpolation of R (or R') at ``s`` (any shape, clipped to [0, s_max]): (..., K)."""
        i, u = self._locate(s)
        c = (self.coef_d if derivative else self.coef)[i]  # (..., 4, K)
        u = u[..., None]
        return np.asarray(((c[..., 3, :] * u + c[..., 2, :]) * u + c[..., 1, :]) * u + c[..., 0, :])

    def interp_weighted(self, s: FloatArray, wt: FloatArray, derivative: bool = False) -> FloatArray:
        """``R(s) @ w`` (or ``R'(s) @ w``) for s (G, n) or (n,) and wt (G, K, 2): (G, n, 2).

        Contracts with the weights before the polynomial evaluation, so the (G, n, K) work is one gather and
        one matrix product.
        """
        i, u = self._locate(s)
        table = self.coef_d if derivative else self.coef
        g, k = wt.shape[0], wt.shape[1]
        if s.ndim == 1:  # shared times: (4n, K) @ (G, K, 2)
            c = (table[i].reshape(-1, k) @ wt).reshape(g, -1, 4, 2)
            uu = u[None, :, None]
        else:
            n = s.shape[1]
            c = (table[i].reshape(g, n * 4, k) @ wt).reshape(g, n, 4, 2)
            uu = u[..., None]
        return np.asarray(((c[..., 3, :] * uu + c[..., 2, :]) * uu + c[..., 1, :]) * uu + c[..., 0, :])


@functools.lru_cache(maxsize=16)
def _tables(config: DMPConfig) -> _Tables:
    return _Tables(config)


def _table_key(config: DMPConfig) -> DMPConfig:
    # the tables depend on the dynamics and basis only; share them across eta_min / fit_method / ridge
    return DMPConfig(n_basis=config.n_basis, alpha_y=config.alpha_y, beta_y=config.beta_y,
                     alpha_z=config.alpha_z)


def dmp_caches(config: DMPConfig, *, clear_fit: bool = False) -> None:
    """Build the universal response tables of ``config`` now, and optionally drop the cached fit designs.

    The tables are built once per configuration on first use (a few hundred ms); benchmarks call this to time
    them apart, and ``clear_fit=True`` makes the next :func:`dmp_fit` a cold call.
    """
    _tables(_table_key(config))
    if clear_fit:
        _lstsq_design.cache_clear()


def forcing_scale(goal: ArrayLike, y0: ArrayLike, config: DMPConfig = DMPConfig()) -> FloatArray:
    """Forcing-term amplitude ``eta = sqrt((g - y0)^2 + eta_min^2)`` per dimension.

    Parameters
    ----------
    goal, y0 : array_like of shape (..., 2)
        Goal and start [rad, m/s].
    config : DMPConfig
        Supplies ``eta_min`` [rad, m/s].

    Returns
    -------
    ndarray of shape (..., 2)
        eta [rad, m/s], >= eta_min.
    """
    d = np.asarray(goal, dtype=np.float64) - np.asarray(y0, dtype=np.float64)
    return np.asarray(np.sqrt(d * d + np.asarray(config.eta_min) ** 2), dtype=np.float64)


# ----------------------------------------------------------------------------------------------------------
# fitting


@functools.lru_cache(maxsize=8)
def _yd0_filter(n: int) -> FloatArray:
    """Weights (m,) of the one-sided derivative at sample 0 (LS quadratic over the first m <= 5 samples).

    Applied to samples with unit step; divide by the sample step.
    """
    m = min(n, _YD0_POINTS)
    deg = min(2, m - 1)
    t = np.arange(m, dtype=np.float64)
    vander = np.vander(t, deg + 1, increasing=True)  # columns 1, t, t^2
    out = np.asarray(np.linalg.pinv(vander)[1], dtype=np.float64)
    out.flags.writeable = False
    return out


def estimate_yd0(segment: ArrayLike, dt: float) -> FloatArray:
    """Estimate a demo's initial velocity by a one-sided least-squares quadratic over its first 5 samples.

    Parameters
    ----------
    segment : array_like of shape (n, 2)
        Demo ``[Δθ_m, Δv_m]`` [rad, m/s], n >= 2.
    dt : float
        Sample step [s].

    Returns
    -------
    ndarray of shape (2,)
        dy/dt at t = 0 [rad/s, m/s^2].
    """
    y = np.asarray(segment, dtype=np.float64)
    k = _yd0_filter(min(len(y), _YD0_POINTS))
    return np.asarray(k @ y[: len(k)] / float(dt), dtype=np.float64)


def _check_segments(segments: Sequence[ArrayLike], dt: float | ArrayLike,
                    yd0: ArrayLike | None) -> tuple[list[FloatArray], FloatArray, FloatArray | None]:
    segs = []
    for i, seg in enumerate(segments):
        arr = np.asarray(seg, dtype=np.float64)
        if arr.ndim != 2 or arr.shape[1] != 2 or arr.shape[0] < 2:
            raise ParameterError(
                f"Segment {i} passed to dmp_fit must have shape (n, 2) with n >= 2. Got shape {arr.shape}.")
        segs.append(arr)  # finiteness is checked once per group of equal length, in dmp_fit
    b = len(segs)
    dts = np.broadcast_to(np.asarray(dt, dtype=np.float64), (b,)) if np.ndim(dt) == 0 \
        else np.asarray(dt, dtype=np.float64)
    if dts.shape != (b,) or not np.all(np.isfinite(dts)) or np.any(dts <= 0):
        raise ParameterError(
            f"The 'dt' parameter of dmp_fit must be a float > 0 [s] or an array of shape ({b},) of them. "
            f"Got {dt!r} instead.")
    yd = None
    if yd0 is not None:
        yd = np.asarray(yd0, dtype=np.float64)
        if yd.shape != (b, 2) or not np.all(np.isfinite(yd)):
            raise ParameterError(
                f"The 'yd0' parameter of dmp_fit must be a finite array of shape ({b}, 2). "
                f"Got shape {yd.shape}.")
    return segs, np.asarray(dts, dtype=np.float64), yd


def dmp_fit(segments: Sequence[ArrayLike], dt: float | ArrayLike, config: DMPConfig = DMPConfig(),
            yd0: ArrayLike | None = None) -> DMPBatch:
    """Fit one DMP per segment, all segments in one vectorised call.

    Parameters
    ----------
    segments : sequence of array_like of shape (n_i, 2)
        Demonstrations ``[Δθ_m, Δv_m]`` [rad, m/s] sampled every ``dt``, n_i >= 2 (lengths may differ).
        The start is ``y0 = segment[0]``, the goal ``g = segment[-1]``, the duration ``T = (n_i - 1) dt``.
    dt : float or array_like of shape (B,)
        Sample step [s], one for all or one per segment.
    config : DMPConfig
        Hyperparameters; ``config.fit_method`` selects ``"lstsq"`` or ``"lwr"``.
    yd0 : array_like of shape (B, 2), optional
        Initial velocities [rad/s, m/s^2]; estimated from each demo (:func:`estimate_yd0`) when omitted.

    Returns
    -------
    DMPBatch
        Weights (B, 2, K) and the segments' y0, goal, duration, yd0.
    """
    segs, dts, yd = _check_segments(segments, dt, yd0)
    b, k = len(segs), config.n_basis
    weights = np.zeros((b, 2, k))
    y0 = np.zeros((b, 2))
    goal = np.zeros((b, 2))
    yd0_out = np.zeros((b, 2))
    if b == 0:
        return DMPBatch(weights, y0, goal, np.zeros(0), yd0_out)
    lengths = np.fromiter((len(s) for s in segs), dtype=np.intp, count=b)
    dur = (lengths - 1) * dts
    order = np.argsort(lengths, kind="stable")
    bounds = np.flatnonzero(np.diff(lengths[order])) + 1
    for grp in np.split(order, bounds):  # one shared design per segment length
        n = int(lengths[grp[0]])
        y = np.stack([segs[i] for i in grp])  # (G, n, 2)
        if not np.isfinite(y).all():
            bad = int(grp[np.flatnonzero(~np.isfinite(y).all(axis=(1, 2)))[0]])
            raise ParameterError(f"Segment {bad} passed to dmp_fit contains non-finite values.")
        s = np.linspace(0.0, 1.0, n)
        t_g = dur[grp]  # (G,)
        ys, gs = y[:, 0], y[:, -1]
        if yd is None:
            m = min(n, _YD0_POINTS)
            yd_g = _yd0_filter(m) @ y[:, :m] / dts[grp][:, None]
        else:
            yd_g = yd[grp]
        eta = forcing_scale(gs, ys, config)  # (G, 2)
        if config.fit_method == "lstsq":
            proj, p11, p12 = _lstsq_design(_table_key(config), config.ridge, n)
            free = gs[:, None] + p11[None, :, None] * (ys - gs)[:, None] + p12[None, :, None] \
                * (t_g[:, None] * yd_g)[:, None]
            target = (y - free) / eta[:, None]  # (G, n, 2)
            weights[grp] = np.swapaxes(proj @ target, 1, 2)  # (K, n) @ (G, n, 2) -> (G, K, 2)
        else:
            weights[grp] = _lwr(y, s, t_g, gs, eta, config)
        y0[grp], goal[grp], yd0_out[grp] = ys, gs, yd_g
    return DMPBatch(weights, y0, goal, dur, yd0_out)


@functools.lru_cache(maxsize=4096)
def _lstsq_design(key: DMPConfig, ridge: float, n: int) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Ridge projection (K, n) and free-response factors p11, p12 (n,) for a segment of n samples.

    All segments of n samples share ``s_i = i/(n-1)`` and hence ``R(s_i)``; the projection solves
    ``(R^T R + lam I) w = R^T r`` with ``lam = ridge * trace(R^T R) / K``.
    """
    s = np.linspace(0.0, 1.0, n)
    rmat = _tables(key).interp(s)  # (n, K)
    normal = rmat.T @ rmat
    lam = ridge * np.trace(normal) / key.n_basis
    proj = np.linalg.solve(normal + lam * np.eye(key.n_basis), rmat.T)
    p11, p12, _, _ = _phi_free(s, key.alpha_y, key.beta_y)
    for arr in (proj, p11, p12):
        arr.flags.writeable = False  # cached: shared by every later call
    return proj, p11, p12


def _lwr(y: FloatArray, s: FloatArray, dur: FloatArray, goal: FloatArray, eta: FloatArray,
         config: DMPConfig) -> FloatArray:
    """Paper's Algorithm 1 for G demos of equal length n: y (G, n, 2) -> weights (G, 2, K)."""
    n = len(s)
    ds = 1.0 / (n - 1)
    edge: Literal[1, 2] = 2 if n >= 3 else 1
    yp = np.gradient(y, ds, axis=1, edge_order=edge)  # dy/ds = T dy/dt
    ypp = np.gradient(yp, ds, axis=1, edge_order=edge) if n >= 3 else np.zeros_like(y)
    f_target = (ypp - config.alpha_y * (config.beta_y * (goal[:, None] - y) - yp)) / eta[:, None]
    z = np.exp(-config.alpha_z * s)
    c, h = _centres_widths(config.n_basis, config.alpha_z)
    psi = np.exp(-h * (z[:, None] - c) ** 2)  # (n, K), unnormalised as in LWR
    num = np.swapaxes((psi * z[:, None]).T @ f_target, 1, 2)  # (G, 2, K)
    den = psi.T @ (z * z)  # (K,)
    lam = config.ridge * den.mean()
    return np.asarray(num / (den + lam + 1e-300), dtype=np.float64)


# ----------------------------------------------------------------------------------------------------------
# roll-out


def _check_rollout(batch: DMPBatch, dt: float, config: DMPConfig, n_steps: int | None, fn: str) -> int:
    if not _is_real(dt) or not math.isfinite(float(dt)) or float(dt) <= 0.0:
        raise ParameterError(f"The 'dt' parameter of {fn} must be a float > 0 [s]. Got {dt!r} instead.")
    if batch.n_basis != config.n_basis:
        raise ParameterError(
            f"The batch has {batch.n_basis} basis functions but the DMPConfig has n_basis={config.n_basis}.")
    if n_steps is None:
        return int(round(float(batch.duration.max()) / dt)) + 1 if len(batch) else 1
    if not isinstance(n_steps, (int, np.integer)) or isinstance(n_steps, bool) or n_steps < 1:
        raise ParameterError(f"The 'n_steps' parameter of {fn} must be an int >= 1. Got {n_steps!r} instead.")
    return int(n_steps)


def _evaluate(batch: DMPBatch, rows: NDArray[np.intp] | slice, s: FloatArray, config: DMPConfig,
              tab: _Tables, eta: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Positions and velocities (G, n, 2) of ``batch[rows]`` at normalised times ``s`` (n,) or (G, n)."""
    dur = batch.duration[rows]
    sc = np.minimum(s, tab.s_max)
    wt = np.swapaxes(batch.weights[rows], 1, 2)  # (G, K, 2)
    ew = eta[rows][:, None, :]
    fy = tab.interp_weighted(sc, wt) * ew  # forced part at min(s, s_max)
    fyp = tab.interp_weighted(sc, wt, derivative=True) * ew
    if np.any(s > tab.s_max):  # closed-form tail past s_max, where the forcing is below 1e-8 of its peak
        q11, q12, q21, q22 = (p[..., None] for p in _phi_free(s - sc, config.alpha_y, config.beta_y))
        fy, fyp = q11 * fy + q12 * fyp, q21 * fy + q22 * fyp
    g, e0 = batch.goal[rows][:, None, :], (batch.y0[rows] - batch.goal[rows])[:, None, :]
    ep0 = (dur[:, None] * batch.yd0[rows])[:, None, :]
    p11, p12, p21, p22 = (p[..., None] for p in _phi_free(s, config.alpha_y, config.beta_y))
    y = g + p11 * e0 + p12 * ep0 + fy
    yd = (p21 * e0 + p22 * ep0 + fyp) / dur[:, None, None]
    return y, yd


def dmp_rollout(batch: DMPBatch, dt: float, config: DMPConfig = DMPConfig(),
                n_steps: int | None = None) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Roll out B DMPs on a common time grid from the tabulated universal responses.

    Parameters
    ----------
    batch : DMPBatch
        Parameters (weights, y0, goal, duration, yd0) of B primitives.
    dt : float
        Output step [s].
    config : DMPConfig
        The configuration the weights were fitted with.
    n_steps : int, optional
        Number of output samples; defaults to ``round(max(T) / dt) + 1``. Each row continues its own
        dynamics past its own T (phase keeps decaying, the state converges to g).

    Returns
    -------
    t : ndarray of shape (n,)
        Time since start [s].
    y : ndarray of shape (B, n, 2)
        Positions ``[Δθ_m, Δv_m]`` [rad, m/s].
    yd : ndarray of shape (B, n, 2)
        Velocities dy/dt [rad/s, m/s^2].

    See Also
    --------
    dmp_rollout_each : each row on its own duration only (no padding), much faster for mixed durations.
    """
    n = _check_rollout(batch, dt, config, n_steps, "dmp_rollout")
    t = np.asarray(np.arange(n) * float(dt), dtype=np.float64)
    b = len(batch)
    y = np.empty((b, n, 2))
    yd = np.empty((b, n, 2))
    tab = _tables(_table_key(config))
    eta = forcing_scale(batch.goal, batch.y0, config)
    chunk = max(1, 8_000 // max(n, 1))  # small temporaries are reused; fresh large ones page-fault
    for lo in range(0, b, chunk):
        sl = slice(lo, min(b, lo + chunk))
        y[sl], yd[sl] = _evaluate(batch, sl, t[None, :] / batch.duration[sl][:, None], config, tab, eta)
    return t, y, yd


def dmp_rollout_each(batch: DMPBatch, dt: float, config: DMPConfig = DMPConfig()
                     ) -> tuple[list[FloatArray], list[FloatArray]]:
    """Roll out each of B DMPs over its own duration, ``n_i = round(T_i / dt) + 1`` samples.

    Rows are grouped by ``n_i``; where ``T_i = (n_i - 1) dt`` (fitted segments) a group shares one
    interpolated response matrix, so this costs about as much as the fit. Same values as
    :func:`dmp_rollout` on the first ``n_i`` samples.

    Parameters
    ----------
    batch : DMPBatch
        Parameters of B primitives.
    dt : float
        Output step [s].
    config : DMPConfig
        The configuration the weights were fitted with.

    Returns
    -------
    y : list of B ndarrays of shape (n_i, 2)
        Positions [rad, m/s].
    yd : list of B ndarrays of shape (n_i, 2)
        Velocities [rad/s, m/s^2].
    """
    _check_rollout(batch, dt, config, None, "dmp_rollout_each")
    b = len(batch)
    lengths = np.rint(batch.duration / float(dt)).astype(np.intp) + 1
    tab = _tables(_table_key(config))
    eta = forcing_scale(batch.goal, batch.y0, config)
    ys: list[FloatArray] = [np.empty((0, 2))] * b
    yds: list[FloatArray] = [np.empty((0, 2))] * b
    order = np.argsort(lengths, kind="stable")
    for grp in np.split(order, np.flatnonzero(np.diff(lengths[order])) + 1):
        if grp.size == 0:
            continue
        n = int(lengths[grp[0]])
        t = np.arange(n) * float(dt)
        dur = batch.duration[grp]
        shared = np.all(np.abs(dur - (n - 1) * float(dt)) <= 1e-12 * dur)
        s = np.linspace(0.0, 1.0, n) if shared and n > 1 else t[None, :] / dur[:, None]
        y, yd = _evaluate(batch, grp, s, config, tab, eta)
        for j, i in enumerate(grp):
            ys[i], yds[i] = y[j], yd[j]
    return ys, yds


def dmp_integrate(batch: DMPBatch, dt: float, config: DMPConfig = DMPConfig(), n_steps: int | None = None,
                  substeps: int = 1) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Roll out B DMPs by explicit RK4 of the physical-time system (reference for :func:`dmp_rollout`).

    The state ``(y, dy/dt, z)`` is integrated jointly, so each RK4 stage evaluates the forcing term at
    its own phase (movement_primitives 0.9.1 evaluates it one step ahead, which makes it first order).

    Parameters
    ----------
    batch : DMPBatch
        Parameters of B primitives.
    dt : float
        Output step [s].
    config : DMPConfig
        The configuration the weights were fitted with.
    n_steps : int, optional
        Number of output samples; defaults to ``round(max(T) / dt) + 1``.
    substeps : int
        RK4 steps per output step (step ``dt / substeps``); the global error falls as ``(dt/substeps)^4``.

    Returns
    -------
    t : ndarray of shape (n,)
        Time since start [s].
    y : ndarray of shape (B, n, 2)
        Positions [rad, m/s].
    yd : ndarray of shape (B, n, 2)
        Velocities [rad/s, m/s^2].
    """
    n = _check_rollout(batch, dt, config, n_steps, "dmp_integrate")
    if not isinstance(substeps, (int, np.integer)) or isinstance(substeps, bool) or substeps < 1:
        raise ParameterError(
            f"The 'substeps' parameter of dmp_integrate must be an int >= 1. Got {substeps!r} instead.")
    a, bb, az = config.alpha_y, config.beta_y, config.alpha_z
    tau = (1.0 / batch.duration)[:, None]  # (B, 1) [1/s]
    eta = forcing_scale(batch.goal, batch.y0, config)
    g = batch.goal
    wt = np.swapaxes(batch.weights, 1, 2)  # (B, K, 2)

    def rhs(yy: FloatArray, vv: FloatArray, zz: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        f = np.einsum("bk,bkd->bd", basis_functions(zz[:, 0], config), wt)
        acc = tau * tau * (a * (bb * (g - yy) - vv / tau) + eta * f)
        return vv, acc, -tau * az * zz

    h = float(dt) / int(substeps)
    yy, vv = batch.y0.copy(), batch.yd0.copy()
    zz = np.ones((len(batch), 1))
    y_out = np.empty((len(batch), n, 2))
    v_out = np.empty((len(batch), n, 2))
    y_out[:, 0], v_out[:, 0] = yy, vv
    for i in range(1, n):
        for _ in range(int(substeps)):
            k1 = rhs(yy, vv, zz)
            k2 = rhs(yy + 0.5 * h * k1[0], vv + 0.5 * h * k1[1], zz + 0.5 * h * k1[2])
            k3 = rhs(yy + 0.5 * h * k2[0], vv + 0.5 * h * k2[1], zz + 0.5 * h * k2[2])
            k4 = rhs(yy + h * k3[0], vv + h * k3[1], zz + h * k3[2])
            yy = yy + h / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
            vv = vv + h / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
            zz = zz + h / 6 * (k1[2] + 2 * k2[2] + 2 * k3[2] + k4[2])
        y_out[:, i], v_out[:, i] = yy, vv
    t = np.asarray(np.arange(n) * float(dt), dtype=np.float64)
    return t, y_out, v_out


# ----------------------------------------------------------------------------------------------------------
# kinematics and deviations


def deviations(y_demo: ArrayLike, y_learned: ArrayLike, dt: float) -> dict[str, FloatArray]:
    """Deviations between a demonstration and its learned primitive (paper Eq. 19-20).

    ``d_pos = mean_i |y_demo(t_i) - y_learned(t_i)|`` and ``d_vel = mean_i |ẏ_demo(t_i) - ẏ_learned(t_i)|``,
    per dimension, over the n common samples; both derivatives are taken the same way (``numpy.gradient``,
    second-order central differences, one-sided second order at the ends) so that differentiation noise
    does not favour either.

    Parameters
    ----------
    y_demo, y_learned : array_like of shape (..., n, 2)
        Demonstrated and learned ``[Δθ_m, Δv_m]`` [rad, m/s] on the same time grid, n >= 3.
    dt : float
        Sample step [s].

    Returns
    -------
    dict
        ``"d_pos"``: ndarray of shape (..., 2) [rad, m/s]; ``"d_vel"``: ndarray of shape (..., 2)
        [rad/s, m/s^2].
    """
    a = np.asarray(y_demo, dtype=np.float64)
    b = np.asarray(y_learned, dtype=np.float64)
    if a.shape != b.shape or a.ndim < 2 or a.shape[-1] != 2 or a.shape[-2] < 3:
        raise ParameterError(
            f"deviations needs y_demo and y_learned of the same shape (..., n >= 3, 2). Got {a.shape} and "
            f"{b.shape}.")
    d_pos = np.mean(np.abs(a - b), axis=-2)
    va = np.gradient(a, float(dt), axis=-2, edge_order=2)
    vb = np.gradient(b, float(dt), axis=-2, edge_order=2)
    d_vel = np.mean(np.abs(va - vb), axis=-2)
    return {"d_pos": d_pos, "d_vel": d_vel}
