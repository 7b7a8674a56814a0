"""The motion-primitive library: primitives, mixture weights, training ranges and the file format.

A library is the mixture Φ = {(λ_m, φ_m)} of the paper (Sec. III-B/C). Each primitive m holds its shape
parameters φ_m = [v_init, w_θ, w_v] as statistics over the segments assigned to it, plus the range of the
adjustment parameters γ = [g, T] seen in training, which the planner and the gymnasium env retarget within.

Initial velocity is stored in normalised units, ν = T ẏ(0) / η (η the forcing-term scale of
:func:`mplib._dmp.forcing_scale`), so that retargeting to another goal or duration keeps the shape of the start
as well as of the rest; :meth:`MotionPrimitiveLibrary.rollout` converts it back to physical units.

Each primitive may carry r *shape factors* (``shape_factors``, shape (r, 2, K+1) over [ν, w]): the
low-rank covariance L Lᵀ of its Gaussian over DMP weights (the ``"family"`` likelihood of
:mod:`mplib._kernel`, after Lioutikov et al. 2017). A shape of the family is ``[ν, w] = mean + L z``.

File format (``*.json``, human-readable, versioned)::

    {"format": "mplib-library", "version": 3, "dmp": {...DMPConfig...}, "dt": 0.1,
     "prior": [...], "segmentation": {...SegmentationParams...},
     "primitives": [{..., "shape_factors": [[[...]]]}, ...], "provenance": {...}}

Version 2 added ``"segmentation"`` (it was read back from ``provenance`` before) and ``shape_factors``;
version 3 stores ``segmentation.residual_corr`` as AR(2) roots ``[[r1, r2], [r1, r2]]`` (version 2: the
AR(1) pair ``[φ_Δθ, φ_Δv]``, read as roots (φ, 0)). Older files still load; version-1 files take their
segmentation parameters from ``provenance["segmentation"]`` (or the defaults) with the fixed-shape
likelihood, and their primitives have no shape factors.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from mplib._config import SegmentationParams
from mplib._dmp import DMPBatch, DMPConfig, dmp_rollout, forcing_scale
from mplib.errors import LibraryFileError, ParameterError

__all__ = ["Primitive", "MotionPrimitiveLibrary", "describe_primitive", "libraries_close", "FORMAT_VERSION"]

FORMAT_NAME = "mplib-library"
FORMAT_VERSION = 3
_READABLE_VERSIONS = (1, 2, 3)

_VECTOR_FIELDS_2 = ("yd0_mean", "goal_mean", "goal_std", "goal_min", "goal_max")


@dataclass(frozen=True, eq=False)
class Primitive:
    """One motion primitive of the library.

    Attributes
    ----------
    weights : ndarray of shape (2, n_basis)
        Mean forcing-term weights [w_θ, w_v] (normalised by the forcing scale η).
    weights_std : ndarray of shape (2, n_basis)
        Spread of the weights over the training segments.
    v_init_mean, v_init_std : float
        Initial speed of the training segments [m/s].
    yd0_mean : ndarray of shape (2,)
        Mean normalised initial velocity ν = T ẏ(0) / η [-].
    goal_mean, goal_std, goal_min, goal_max : ndarray of shape (2,)
        Goal g = [Δθ_T, Δv_T] statistics and training range [rad, m/s].
    duration_mean, duration_std, duration_min, duration_max : float
        Duration T statistics and training range [s].
    n_segments : float
        Number (posterior-weighted) of training segments.
    noise_std : ndarray of shape (2,)
        Residual standard deviation of the segments around the retargeted primitive [rad, m/s].
    description : str
        Readable summary of the shape, e.g. ``"left turn 85°, slowing 4 m/s"``.
    shape_factors : ndarray of shape (r, 2, n_basis + 1)
        Factor directions L of the weight covariance over [ν, w] (normalised units), r >= 0; empty for a
        fixed-shape primitive.
    """

    weights: NDArray[np.float64]
    weights_std: NDArray[np.float64]
    v_init_mean: float
    v_init_std: float
    yd0_mean: NDArray[np.float64]
    goal_mean: NDArray[np.float64]
    goal_std: NDArray[np.float64]
    goal_min: NDArray[np.float64]
    goal_max: NDArray[np.float64]
    duration_mean: float
    duration_std: float
    duration_min: float
    duration_max: float
    n_segments: float
    noise_std: NDArray[np.float64] = field(default_factory=lambda: np.array([0.01, 0.1]))
    description: str = ""
    shape_factors: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 2, 0)))

    def to_dict(self) -> dict[str, Any]:
        """Return a JSON-able dictionary of the primitive."""
        out: dict[str, Any] = {}
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            out[f.name] = value.tolist() if isinstance(value, np.ndarray) else value
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any], n_basis: int) -> Primitive:
        """Build a primitive from :meth:`to_dict` output, validating shapes."""
        kwargs: dict[str, Any] = {}
        for f in dataclasses.fields(cls):
            if f.name not in data:
                if f.name in ("noise_std", "description", "shape_factors"):
                    continue
                raise KeyError(f.name)
            kwargs[f.name] = data[f.name]
        for name in ("weights", "weights_std"):
            arr = np.asarray(kwargs[name], dtype=float)
            if arr.shape != (2, n_basis):
                raise ValueError(f"'{name}' has shape {arr.shape}, expected (2, {n_basis})")
            kwargs[name] = arr
        for name in (*_VECTOR_FIELDS_2, "noise_std"):
            if name in kwargs:
                arr = np.asarray(kwargs[name], dtype=float)
                if arr.shape != (2,):
                    raise ValueError(f"'{name}' has shape {arr.shape}, expected (2,)")
                kwargs[name] = arr
        if "shape_factors" in kwargs:
            arr = np.asarray(kwargs["shape_factors"], dtype=float)
            if arr.size == 0:
                arr = np.zeros((0, 2, n_basis + 1))
            if arr.ndim != 3 or arr.shape[1:] != (2, n_basis + 1) or arr.shape[0] > 8:
                raise ValueError(f"'shape_factors' has shape {arr.shape}, expected (r <= 8, 2, {n_basis + 1})")
            kwargs["shape_factors"] = arr
        kwargs.setdefault("shape_factors", np.zeros((0, 2, n_basis + 1)))
        for name in ("v_init_mean", "v_init_std", "duration_mean", "duration_std", "duration_min",
                     "duration_max", "n_segments"):
            try:
                kwargs[name] = float(kwargs[name])
            except (TypeError, ValueError):
                raise ValueError(f"'{name}' = {json.dumps(kwargs[name])} is not a number") from None
        for name, value in kwargs.items():  # a JSON null in a number field loads as nan
            if name != "description" and not np.all(np.isfinite(np.asarray(value, dtype=float))):
                raise ValueError(f"'{name}' holds a null or non-finite value")
        prim = cls(**kwargs)
        if not (0 < prim.duration_min <= prim.duration_max):
            raise ValueError(f"duration range [{prim.duration_min}, {prim.duration_max}] is not positive")
        return prim


def describe_primitive(goal: NDArray[np.float64], v_init: float, duration: float,
                       heading_peak: float = 0.0, *,
                       goal_range: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None,
                       duration_range: tuple[float, float] | None = None) -> str:
    """Describe a primitive's shape in words.

    Parameters
    ----------
    goal : ndarray of shape (2,)
        Mean goal [Δθ_T (rad), Δv_T (m/s)].
    v_init : float
        Mean initial speed [m/s].
    duration : float
        Mean duration [s].
    heading_peak : float
        Signed largest heading excursion along the mean rollout [rad]; a large excursion that returns near
        the start heading is a lane change.
    goal_range : (ndarray of shape (2,), ndarray of shape (2,)), optional
        Training range (low, high) of the goal g [rad, m/s], appended as ``g ...``.
    duration_range : (float, float), optional
        Training range of the duration T [s], appended as ``T ...``.

    Returns
    -------
    str
        For example ``"left turn 85°, slowing 4.0 m/s, from 6 m/s over 4.2 s; g 62…101°, -6.1…-1.8 m/s;
        T 3.1–5.6 s"``.
    """
    dtheta_deg = math.degrees(float(goal[0]))
    peak_deg = math.degrees(heading_peak)
    if abs(dtheta_deg) >= 20.0:
        turn = f"{'left' if dtheta_deg > 0 else 'right'} turn {abs(dtheta_deg):.0f}°"
    elif abs(peak_deg) >= 2.0 and abs(dtheta_deg) < 0.5 * abs(peak_deg):
        turn = f"lane change {'left' if peak_deg > 0 else 'right'} (peak {abs(peak_deg):.0f}°)"
    elif abs(dtheta_deg) >= 3.0:
        turn = f"{'left' if dtheta_deg > 0 else 'right'} bend {abs(dtheta_deg):.0f}°"
    else:
        turn = "straight"
    dv = float(goal[1])
    if dv >= 0.5:
        speed = f"speeding up {dv:.1f} m/s"
    elif dv <= -0.5:
        speed = f"slowing {-dv:.1f} m/s"
    else:
        speed = "steady speed"
    out = f"{turn}, {speed}, from {v_init:.0f} m/s over {duration:.1f} s"
    if goal_range is not None:
        lo, hi = goal_range
        out += (f"; g {math.degrees(float(lo[0])):.0f}…{math.degrees(float(hi[0])):.0f}°, "
                f"{float(lo[1]):.1f}…{float(hi[1]):.1f} m/s")
    if duration_range is not None:
        out += f"; T {duration_range[0]:.1f}–{duration_range[1]:.1f} s"
    return out


class MotionPrimitiveLibrary:
    """A learned library of retargetable motion primitives.

    Parameters
    ----------
    config : DMPConfig
        DMP hyperparameters shared by all primitives.
    primitives : sequence of Primitive
        The M primitives.
    prior : array-like of shape (M,)
        Mixture weights λ_m; normalised to sum to one.
    dt : float
        Sample step of the training data [s].
    provenance : dict, optional
        Training data, parameters, seed and software version (a record only: nothing reads it back).
    segmentation : SegmentationParams, optional
        How the library segments new tracks (segment prior p_c, longest span, cut detector, reference
        speed density, likelihood); the defaults when omitted.
    """

    def __init__(self, config: DMPConfig, primitives: Sequence[Primitive], prior: ArrayLike, dt: float,
                 provenance: dict[str, Any] | None = None, *,
                 segmentation: SegmentationParams | None = None) -> None:
        prior_arr = np.asarray(prior, dtype=float)
        if len(primitives) == 0:
            raise ParameterError("A MotionPrimitiveLibrary needs at least one primitive. Got 0 instead.")
        if prior_arr.shape != (len(primitives),) or not np.all(np.isfinite(prior_arr)) or np.any(prior_arr < 0) \
                or prior_arr.sum() <= 0:
            raise ParameterError(
                f"The 'prior' of MotionPrimitiveLibrary must be {len(primitives)} non-negative finite weights. "
                f"Got {prior_arr.tolist()} instead.")
        self.config = config
        self.primitives = list(primitives)
        self.prior = prior_arr / prior_arr.sum()
        self.dt = float(dt)
        self.provenance = dict(provenance or {})
        self.segmentation: SegmentationParams = segmentation if segmentation is not None else SegmentationParams()
        self._weights = np.stack([p.weights for p in self.primitives])  # (M, 2, K)
        self._nu = np.stack([p.yd0_mean for p in self.primitives])  # (M, 2)

    def __len__(self) -> int:
        return len(self.primitives)

    def __repr__(self) -> str:
        return f"MotionPrimitiveLibrary(M={len(self)}, n_basis={self.config.n_basis}, dt={self.dt})"

    # ------------------------------------------------------------------ ranges
    def goal_bounds(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Return the (low, high) goal range over all primitives, each of shape (2,) [rad, m/s]."""
        low = np.min([p.goal_min for p in self.primitives], axis=0)
        high = np.max([p.goal_max for p in self.primitives], axis=0)
        return low, high

    def duration_bounds(self) -> tuple[float, float]:
        """Return the (low, high) duration range over all primitives [s]."""
        return (float(min(p.duration_min for p in self.primitives)),
                float(max(p.duration_max for p in self.primitives)))

    # ------------------------------------------------------------------ use
    def _check_index(self, index: ArrayLike) -> NDArray[np.intp]:
        idx = np.atleast_1d(np.asarray(index))
        if idx.dtype.kind not in "iu" or np.any(idx < 0) or np.any(idx >= len(self)):
            raise ParameterError(
                f"Primitive indices must be integers in [0, {len(self) - 1}]. Got {idx.tolist()} instead.")
        return idx.astype(np.intp)

    def batch(self, index: ArrayLike, goal: ArrayLike, duration: ArrayLike,
              yd0: ArrayLike | None = None) -> DMPBatch:
        """Build the DMP parameters of primitives retargeted to goals and durations.

        Parameters
        ----------
        index : array-like of int, shape (B,)
            Primitive indices.
        goal : array-like of shape (B, 2)
            Goals [Δθ_T (rad), Δv_T (m/s)].
        duration : array-like of shape (B,)
            Durations T [s], positive.
        yd0 : array-like of shape (B, 2), optional
            Initial velocity [rad/s, m/s²]; by default each primitive's learned normalised initial velocity,
            rescaled to the new goal and duration.

        Returns
        -------
        DMPBatch
        """
        idx = self._check_index(index)
        n = idx.shape[0]
        goal_arr = np.broadcast_to(np.asarray(goal, dtype=float), (n, 2)).copy()
        dur = np.broadcast_to(np.asarray(duration, dtype=float), (n,)).copy()
        if not np.all(np.isfinite(goal_arr)):
            raise ParameterError("Goals must be finite. Got a NaN or inf instead.")
        if not np.all(np.isfinite(dur)) or np.any(dur <= 0):
            raise ParameterError(f"Durations must be positive and finite [s]. Got {dur.tolist()} instead.")
        y0 = np.zeros((n, 2))
        if yd0 is None:
            eta = forcing_scale(goal_arr, y0, self.config)
            yd0_arr = self._nu[idx] * eta / dur[:, None]
        else:
            yd0_arr = np.broadcast_to(np.asarray(yd0, dtype=float), (n, 2)).copy()
        return DMPBatch(weights=self._weights[idx], y0=y0, goal=goal_arr, duration=dur, yd0=yd0_arr)

    def rollout(self, index: ArrayLike, goal: ArrayLike, duration: ArrayLike, dt: float, *,
                yd0: ArrayLike | None = None, n_steps: int | None = None
                ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """Roll out primitives retargeted to goals and durations, in one batch.

        Parameters
        ----------
        index, goal, duration, yd0
            See :meth:`batch`.
        dt : float
            Output sample step [s].
        n_steps : int, optional
            Number of output samples; by default enough to cover the longest duration.

        Returns
        -------
        t : ndarray of shape (n,)
            Sample times from 0 [s].
        y : ndarray of shape (B, n, 2)
            [Δθ_m, Δv_m] along each rollout [rad, m/s].
        yd : ndarray of shape (B, n, 2)
            Their time derivatives [rad/s, m/s²].
        """
        return dmp_rollout(self.batch(index, goal, duration, yd0), dt, self.config, n_steps=n_steps)

    def log_prior_speed(self, index: ArrayLike, v: float) -> NDArray[np.float64]:
        """Log applicability of primitives at speed v: log λ_m + log N(v; v_init_mean, v_init_std).

        Parameters
        ----------
        index : array-like of int, shape (B,)
            Primitive indices.
        v : float
            Current speed [m/s].

        Returns
        -------
        ndarray of shape (B,)
        """
        idx = self._check_index(index)
        mu = np.array([self.primitives[i].v_init_mean for i in idx])
        sd = np.maximum(np.array([self.primitives[i].v_init_std for i in idx]), 0.5)
        return np.log(self.prior[idx] + 1e-300) - 0.5 * ((v - mu) / sd) ** 2 - np.log(sd * math.sqrt(2 * math.pi))

    def describe(self) -> list[str]:
        """Return one readable line per primitive."""
        return [f"{m:2d}  λ={self.prior[m]:.3f}  {p.description}" for m, p in enumerate(self.primitives)]

    # ------------------------------------------------------------------ files
    def to_dict(self) -> dict[str, Any]:
        """Return the JSON-able content of the library file."""
        return {
            "format": FORMAT_NAME,
            "version": FORMAT_VERSION,
            "dmp": self.config.to_dict(),
            "dt": self.dt,
            "prior": self.prior.tolist(),
            "segmentation": self.segmentation.to_dict(),
            "primitives": [p.to_dict() for p in self.primitives],
            "provenance": self.provenance,
        }

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the library to a JSON file (atomically) and return its path.

        The text is checked by the loader's own rules first (:meth:`from_dict`), so a file that
        :meth:`load` would refuse is never written: :class:`LibraryFileError` names the field instead.
        """
        from mplib._cliutil import atomic_write  # unique temporary file, removed on every exit

        text = json.dumps(self.to_dict(), indent=1, default=_json_default) + "\n"
        try:
            type(self).from_dict(json.loads(text), source=str(path))
        except LibraryFileError as exc:
            raise LibraryFileError(f"not written, the file would not load back: {exc}") from None
        return atomic_write(path, text)

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> MotionPrimitiveLibrary:
        """Read a library file, raising :class:`LibraryFileError` with the reason when it is unusable."""
        from mplib._validation import MAX_LIBRARY_BYTES, parse_library_json

        p = Path(path)
        try:
            with open(p, "rb") as fh:
                raw = fh.read(MAX_LIBRARY_BYTES + 1)
        except FileNotFoundError:
            raise LibraryFileError(f"{p}: no such library file") from None
        except IsADirectoryError:
            raise LibraryFileError(f"{p}: is a directory, not a library file") from None
        except OSError as exc:
            raise LibraryFileError(f"{p}: cannot read library file ({exc.strerror or exc})") from None
        data = parse_library_json(raw, str(p))  # size, BOM, nesting depth, JSON syntax (mplib._validation)
        return cls.from_dict(data, source=str(p))

    @classmethod
    def from_dict(cls, data: Any, source: str = "<dict>") -> MotionPrimitiveLibrary:
        """Build a library from :meth:`to_dict` output, validating it."""
        if not isinstance(data, dict) or data.get("format") != FORMAT_NAME:
            raise LibraryFileError(f"{source}: not an mplib library file (missing \"format\": \"{FORMAT_NAME}\")")
        version = data.get("version")
        if isinstance(version, bool) or version not in _READABLE_VERSIONS:
            raise LibraryFileError(f"{source}: library file version {version!r} is not supported "
                                   f"(this mplib reads versions {', '.join(map(str, _READABLE_VERSIONS))})")
        from mplib._validation import check_library_envelope, validate_library_data

        validate_library_data(data, source)  # every number finite and in range (rules in mplib._validation)
        try:
            config = DMPConfig.from_dict(data["dmp"])
            prims = []
            for i, pd in enumerate(data["primitives"]):
                try:
                    prims.append(Primitive.from_dict(pd, config.n_basis))
                except (KeyError, TypeError, ValueError) as exc:
                    raise LibraryFileError(f"{source}: primitive {i}: invalid or missing field {exc}") from None
            provenance = data.get("provenance", {})
            try:
                segmentation = _segmentation_params(data, version, provenance)
            except (ParameterError, TypeError) as exc:
                raise LibraryFileError(f"{source}: invalid field 'segmentation' ({exc})") from None
            library = cls(config, prims, data["prior"], float(data["dt"]), provenance,
                          segmentation=segmentation)
        except LibraryFileError:
            raise
        except KeyError as exc:
            raise LibraryFileError(f"{source}: missing field {exc}") from None
        except (TypeError, ValueError, AttributeError) as exc:
            raise LibraryFileError(f"{source}: invalid library file ({exc})") from None
        check_library_envelope(library, source)  # rollouts at the range corners stay physical
        return library


def _segmentation_params(data: dict[str, Any], version: int, provenance: Any) -> SegmentationParams:
    """Read a file's segmentation parameters: its own entry (version 2), else the legacy provenance copy."""
    if version >= 2:
        return SegmentationParams.from_dict(data["segmentation"])
    legacy = provenance.get("segmentation", {}) if isinstance(provenance, dict) else {}
    known = {k: legacy[k] for k in ("p_c", "max_span", "cuts", "speed_ref") if k in legacy}
    return SegmentationParams.from_dict({**known, "likelihood": "fixed"})


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"{type(obj).__name__} is not JSON serialisable")


def mean_heading_peak(library_config: DMPConfig, weights: NDArray[np.float64], nu: NDArray[np.float64],
                      goal: NDArray[np.float64], duration: float, dt: float) -> float:
    """Signed largest heading excursion [rad] of a primitive's rollout at its mean goal and duration."""
    y0 = np.zeros((1, 2))
    g = goal[None, :].astype(float)
    eta = forcing_scale(g, y0, library_config)
    batch = DMPBatch(weights=weights[None], y0=y0, goal=g, duration=np.array([duration]),
                     yd0=nu[None] * eta / duration)
    _, y, _ = dmp_rollout(batch, dt, library_config)
    heading = y[0, :, 0]
    return float(heading[np.argmax(np.abs(heading))])


def libraries_close(a: MotionPrimitiveLibrary, b: MotionPrimitiveLibrary, *, rtol: float = 1e-6,
                    atol: float = 1e-9) -> bool:
    """Whether two libraries hold the same model within floating-point tolerance.

    Compares the DMP configuration, the sample step, the mixture weights and every numeric field of every
    primitive (not the provenance, which records run times and paths).

    Parameters
    ----------
    a, b : MotionPrimitiveLibrary
    rtol, atol : float
        Relative and absolute tolerance of :func:`numpy.allclose`.
    """
    if a.config != b.config or len(a) != len(b) or not math.isclose(a.dt, b.dt, rel_tol=rtol, abs_tol=atol):
        return False
    if not np.allclose(a.prior, b.prior, rtol=rtol, atol=atol):
        return False
    for pa, pb in zip(a.primitives, b.primitives, strict=True):
        for f in dataclasses.fields(pa):
            va, vb = getattr(pa, f.name), getattr(pb, f.name)
            if isinstance(va, str):
                continue
            if np.size(va) == 0 and np.size(vb) == 0:  # e.g. no shape factors on either side
                continue
            if not np.allclose(np.asarray(va, dtype=float), np.asarray(vb, dtype=float), rtol=rtol, atol=atol):
                return False
    return True
