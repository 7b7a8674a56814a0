r"""Typed configuration of the segmentation, shared by the library, the kernel and the segmenters.

This is a low module: it imports only :mod:`mplib._cuts` and :mod:`mplib._dmp`, so that
:mod:`mplib._library` (which stores :class:`SegmentationParams` in every library file) and
:mod:`mplib._segment` / :mod:`mplib._kernel` (which learn them) need not import each other.

Two objects:

* :class:`SegmentationParams` -- what a *learned library* needs to segment new tracks: the segment prior
  :math:`p(c_s) = (1 - p_c)^{c_s} p_c` (the paper's Sec. III-C), the longest candidate span L, the initial
  cut detector, the fixed reference density of initial speeds q(v_init), and which segment likelihood
  :math:`p(s|\phi_m)` the primitives use. It travels inside :class:`mplib.MotionPrimitiveLibrary`
  (``library.segmentation``) and in the file (``"segmentation"``), never in ``provenance``.
* :class:`SegmenterConfig` -- the hyperparameters of learning (library size, restarts, EM tolerance, floors)
  plus the DMP representation.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any, Literal

from mplib._cuts import CutConfig
from mplib._dmp import DMPConfig
from mplib.errors import ParameterError

__all__ = ["LIKELIHOODS", "SegmentationParams", "SegmenterConfig", "PROPOSALS"]

#: Segment likelihoods p(s|φ_m): ``"family"`` (a Gaussian over each primitive's DMP weights with a low-rank
#: covariance, marginalised; Lioutikov et al. IJRR 2017) and ``"fixed"`` (one fixed shape per primitive with
#: i.i.d. residuals; the model of mplib <= 0.2).
LIKELIHOODS = ("family", "fixed")

#: Proposal strategies that help EM escape the over-segmented "pieces" optimum (see :class:`SegmenterConfig`).
PROPOSALS = ("coarsen", "anneal", "none")


def _is_real(value: object) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


#: Largest AR root of the residual model: closer to 1 the noise is barely stationary and long segments
#: lose their evidence.
MAX_AR_ROOT = 0.99

Roots = tuple[tuple[float, float], tuple[float, float]]

#: Noise model EM starts from when ``residual_corr="auto"`` (mplib 0.3's AR(1) default).
AUTO_NOISE_START: Roots = ((0.9, 0.0), (0.99, 0.0))


def _check_corr(name: str, value: object) -> Roots:
    """Check the residual noise model; return its AR(2) roots ((r1, r2) for Δθ, (r1, r2) for Δv), r1 >= r2.

    Accepted: one lag-one correlation φ (AR(1) in both dimensions), a pair (φ_Δθ, φ_Δv) of them, or a pair
    of root pairs ((r1, r2), (r1, r2)) (AR(2)); every value in [0, 0.99]. φ is the AR(2) with roots (φ, 0).
    """
    def ok_real(v: object) -> bool:
        return _is_real(v) and 0.0 <= float(v) <= MAX_AR_ROOT  # type: ignore[arg-type]

    dims = (value, value) if _is_real(value) else value
    out: list[tuple[float, float]] = []
    if isinstance(dims, (tuple, list)) and len(dims) == 2:
        for dim in dims:
            if ok_real(dim):
                out.append((float(dim), 0.0))
            elif isinstance(dim, (tuple, list)) and len(dim) == 2 and all(ok_real(v) for v in dim):
                hi, lo = sorted((float(dim[0]), float(dim[1])), reverse=True)
                out.append((hi, lo))
    if len(out) != 2:
        auto = "'auto', " if name == "SegmenterConfig" else ""
        raise ParameterError(f"The 'residual_corr' parameter of {name} must be {auto}a float in [0, 0.99], a "
                             "pair (Δθ, Δv) of them (AR(1)), or a pair of AR(2) root pairs ((r1, r2), (r1, r2)) "
                             f"in [0, 0.99]. Got {value!r} instead.")
    return out[0], out[1]


@dataclass(frozen=True)
class SegmentationParams:
    r"""What a learned library needs to segment new tracks (stored in the library file).

    Parameters
    ----------
    p_c : float
        Segment prior parameter of :math:`p(c_s) = (1-p_c)^{c_s} p_c` (paper Sec. III-C), in (0, 1]. Below
        0.5 every active cut costs :math:`\log(p_c / (1 - p_c)) < 0`: longer segments are preferred.
    max_span : int
        Longest candidate segment, in initial segments (L), in [1, 50].
    cuts : CutConfig
        Initial cut point detector.
    speed_ref : tuple of float
        Fixed reference density q(v_init) = N(mean, std²) of the initial speed [m/s]; see
        :mod:`mplib._kernel`.
    likelihood : {"family", "fixed"}
        Segment likelihood p(s|φ_m) of the library's primitives (see :data:`LIKELIHOODS`).
    residual_corr : ((float, float), (float, float))
        Roots (r1, r2) of the AR(2) sample noise around a primitive, for Δθ and for Δv, each in [0, 0.99]
        (r2 = 0: AR(1) with lag-one correlation r1; both 0: i.i.d.). Also accepts the forms of
        :class:`SegmenterConfig`.
    """

    p_c: float = 0.5
    max_span: int = 8
    cuts: CutConfig = field(default_factory=CutConfig)
    speed_ref: tuple[float, float] = (10.0, 5.0)  # [m/s], [m/s]
    likelihood: Literal["family", "fixed"] = "fixed"
    residual_corr: Roots = ((0.0, 0.0), (0.0, 0.0))  # [-] AR(2) roots, (Δθ, Δv)

    def __post_init__(self) -> None:
        name = type(self).__name__
        if not _is_real(self.p_c) or not 0.0 < float(self.p_c) <= 1.0:
            raise ParameterError(f"The 'p_c' parameter of {name} must be a float in (0, 1]. Got {self.p_c!r} "
                                 "instead.")
        object.__setattr__(self, "p_c", float(self.p_c))
        object.__setattr__(self, "residual_corr", _check_corr(name, self.residual_corr))
        if not isinstance(self.max_span, int) or isinstance(self.max_span, bool) or not 1 <= self.max_span <= 50:
            raise ParameterError(f"The 'max_span' parameter of {name} must be an int in [1, 50]. "
                                 f"Got {self.max_span!r} instead.")
        if not isinstance(self.cuts, CutConfig):
            raise ParameterError(f"The 'cuts' parameter of {name} must be a CutConfig. "
                                 f"Got {type(self.cuts).__name__} instead.")
        ref = self.speed_ref
        ok = isinstance(ref, (tuple, list)) and len(ref) == 2 and all(_is_real(v) and math.isfinite(v) for v in ref)
        if not ok or float(ref[1]) <= 0.0:
            raise ParameterError(f"The 'speed_ref' parameter of {name} must be (mean, std > 0) in m/s. "
                                 f"Got {ref!r} instead.")
        object.__setattr__(self, "speed_ref", (float(ref[0]), float(ref[1])))
        if self.likelihood not in LIKELIHOODS:
            raise ParameterError(f"The 'likelihood' parameter of {name} must be one of {list(LIKELIHOODS)}. "
                                 f"Got {self.likelihood!r} instead.")

    def to_dict(self) -> dict[str, Any]:
        """Return a JSON-able dictionary (the ``"segmentation"`` entry of a library file)."""
        return {"p_c": self.p_c, "max_span": self.max_span, "cuts": dataclasses.asdict(self.cuts),
                "speed_ref": list(self.speed_ref), "likelihood": self.likelihood,
                "residual_corr": [list(r) for r in self.residual_corr]}

    @classmethod
    def from_dict(cls, data: Any) -> SegmentationParams:
        """Build from :meth:`to_dict` output; unknown keys raise :class:`ParameterError`."""
        if not isinstance(data, dict):
            raise ParameterError(f"'segmentation' must be an object. Got {type(data).__name__} instead.")
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - names)
        if unknown:
            raise ParameterError(f"Unknown segmentation field(s) {unknown}; expected a subset of {sorted(names)}.")
        kw = dict(data)
        if "cuts" in kw:
            cuts = kw["cuts"]
            if not isinstance(cuts, dict):
                raise ParameterError(f"'segmentation.cuts' must be an object. Got {type(cuts).__name__} instead.")
            kw["cuts"] = CutConfig(**cuts)
        for key in ("speed_ref", "residual_corr"):
            if isinstance(kw.get(key), list):
                kw[key] = tuple(kw[key])
        return cls(**kw)


@dataclass(frozen=True)
class SegmenterConfig:
    r"""Hyperparameters of the probabilistic segmentation (validated on construction).

    Parameters
    ----------
    n_primitives : int or None
        Library size M; ``None`` chooses M by BIC over ``bic_range``.
    bic_range : tuple of int
        Candidate library sizes for BIC (includes 26, the paper's library size).
    p_c : float
        Segment prior parameter of :math:`p(c_s) = (1-p_c)^{c_s} p_c`, in (0, 1].
    max_span : int
        Longest candidate segment, in initial segments (L).
    likelihood : {"family", "fixed"}
        Segment likelihood p(s|φ_m): ``"family"`` marginalises a Gaussian over each primitive's DMP weights
        (mean plus ``n_factors`` factor directions, Lioutikov et al. 2017), ``"fixed"`` is one shape per
        primitive with i.i.d. residuals.
    residual_corr : "auto", float, (float, float) or ((float, float), (float, float))
        Sample noise around a primitive: stationary AR(2) with roots (r1, r2) for Δθ and for Δv, each in
        [0, 0.99]; a float φ, or a pair (φ_Δθ, φ_Δv), is the AR(1) with lag-one correlation φ (roots
        (φ, 0)); 0 is the i.i.d. noise of mplib <= 0.2. Real residuals are smooth, and noise that is too
        white overstates the evidence of a smooth misfit, which makes long segments look worse than they
        are. The default AR(1) (0.9, 0.99) raises the held-out log-likelihood of the bundled logs from 3.65
        (i.i.d.) to 5.22 nats per sample. ``"auto"`` estimates the roots: EM runs under the default, then up
        to 8 rounds of a conditional-maximisation step (the root pair of highest profile likelihood of the
        MAP segments' residuals, per dimension, on a grid of 91 pairs: :func:`mplib._kernel.best_noise`),
        each followed by EM; the library stores the roots found. The estimate measures how smooth the
        residuals are, model misfit included: on white-noise synthetic data with the true candidate cuts it
        finds nearly white noise; on the bundled logs it runs to the grid's smoothest model (0.99, 0.99), with a
        held-out log-likelihood of 7.2 nats per sample and far fewer cuts, but the longer segments are
        reconstructed worse by the primitives' mean shapes (README, Segmentation), so it is not the default.
    n_factors : int
        Rank r of the weight covariance :math:`\Sigma_m = L_m L_m^\top` of the ``"family"`` likelihood, in
        [1, 4] (ignored by ``"fixed"``).
    proposal : {"coarsen", "anneal", "none"}
        How EM is kept out of the over-segmented optimum. ``"coarsen"``: restarts seeded from random
        coarsenings of the initial segmentation (merged spans). ``"anneal"``: like ``"coarsen"``, and the
        first ``anneal_iter`` EM iterations of every restart use a smaller :math:`p_c` rising geometrically
        from ``anneal_start`` to ``p_c``. ``"none"``: every restart starts from the initial segmentation.
    anneal_start : float
        First :math:`p_c` of the annealing schedule, in (0, 1] (used as min(anneal_start, p_c)).
    anneal_iter : int
        Iterations of the annealing schedule.
    n_init : int
        EM restarts; the run with the highest log-likelihood wins (EM only finds a local optimum). Restart
        r starts from k-means (its own seed) on a segmentation that keeps each initial cut with probability
        ``(1, 1, 0.5, 1, 0.35, ...)[r]`` (``proposal="none"``: always 1); each runs 8 iterations, then the
        best one continues to convergence.
    max_iter : int
        Maximum EM iterations.
    tol : float
        Convergence tolerance on the change of the log-likelihood per sample [nats].
    noise_floor : tuple of float
        Floor of the residual standard deviation (Δθ [rad], Δv [m/s]).
    goal_floor : tuple of float
        Floor of the goal standard deviation (Δθ [rad], Δv [m/s]).
    speed_floor : float
        Floor of the initial-speed standard deviation [m/s].
    cuts : CutConfig
        Initial cut point detector.
    dmp : DMPConfig
        DMP representation.
    """

    n_primitives: int | None = 16
    bic_range: tuple[int, ...] = (4, 8, 12, 16, 20, 26, 32)
    p_c: float = 0.5
    max_span: int = 8
    likelihood: Literal["family", "fixed"] = "fixed"
    residual_corr: Literal["auto"] | float | tuple[float, float] | Roots = (0.9, 0.99)  # [-] see the docstring
    n_factors: int = 1
    proposal: Literal["coarsen", "anneal", "none"] = "coarsen"
    anneal_start: float = 0.05
    anneal_iter: int = 6
    n_init: int = 4
    max_iter: int = 60
    tol: float = 1e-4  # [nats per sample]
    noise_floor: tuple[float, float] = (0.002, 0.01)  # [rad], [m/s]
    goal_floor: tuple[float, float] = (0.01, 0.05)  # [rad], [m/s]
    speed_floor: float = 0.3  # [m/s]
    cuts: CutConfig = field(default_factory=CutConfig)
    dmp: DMPConfig = field(default_factory=DMPConfig)

    def __post_init__(self) -> None:
        name = type(self).__name__
        if self.n_primitives is not None and (not isinstance(self.n_primitives, int)
                                              or isinstance(self.n_primitives, bool)
                                              or not 1 <= self.n_primitives <= 500):
            raise ParameterError(f"The 'n_primitives' parameter of {name} must be an int in [1, 500] or None. "
                                 f"Got {self.n_primitives!r} instead.")
        if not self.bic_range or any(not isinstance(m, int) or m < 1 for m in self.bic_range):
            raise ParameterError(f"The 'bic_range' parameter of {name} must be a non-empty tuple of ints >= 1. "
                                 f"Got {self.bic_range!r} instead.")
        if not _is_real(self.p_c) or not 0.0 < float(self.p_c) <= 1.0:
            raise ParameterError(f"The 'p_c' parameter of {name} must be a float in (0, 1]. Got {self.p_c!r} "
                                 "instead.")
        if not isinstance(self.max_span, int) or not 1 <= self.max_span <= 50:
            raise ParameterError(f"The 'max_span' parameter of {name} must be an int in [1, 50]. "
                                 f"Got {self.max_span!r} instead.")
        if self.likelihood not in LIKELIHOODS:
            raise ParameterError(f"The 'likelihood' parameter of {name} must be one of {list(LIKELIHOODS)}. "
                                 f"Got {self.likelihood!r} instead.")
        if self.residual_corr != "auto":
            object.__setattr__(self, "residual_corr", _check_corr(name, self.residual_corr))
        if not isinstance(self.n_factors, int) or isinstance(self.n_factors, bool) or not 1 <= self.n_factors <= 4:
            raise ParameterError(f"The 'n_factors' parameter of {name} must be an int in [1, 4]. "
                                 f"Got {self.n_factors!r} instead.")
        if self.proposal not in PROPOSALS:
            raise ParameterError(f"The 'proposal' parameter of {name} must be one of {list(PROPOSALS)}. "
                                 f"Got {self.proposal!r} instead.")
        if not _is_real(self.anneal_start) or not 0.0 < float(self.anneal_start) <= 1.0:
            raise ParameterError(f"The 'anneal_start' parameter of {name} must be a float in (0, 1]. "
                                 f"Got {self.anneal_start!r} instead.")
        if not isinstance(self.anneal_iter, int) or self.anneal_iter < 0:
            raise ParameterError(f"The 'anneal_iter' parameter of {name} must be an int >= 0. "
                                 f"Got {self.anneal_iter!r} instead.")
        if not isinstance(self.n_init, int) or self.n_init < 1:
            raise ParameterError(f"The 'n_init' parameter of {name} must be an int >= 1. "
                                 f"Got {self.n_init!r} instead.")
        if not isinstance(self.max_iter, int) or self.max_iter < 0:
            raise ParameterError(f"The 'max_iter' parameter of {name} must be an int >= 0. "
                                 f"Got {self.max_iter!r} instead.")
        if not _is_real(self.tol) or not self.tol >= 0:
            raise ParameterError(f"The 'tol' parameter of {name} must be a float >= 0. Got {self.tol!r} instead.")

    @property
    def rank(self) -> int:
        """Rank r of the weight covariance: ``n_factors`` for ``"family"``, 0 for ``"fixed"``."""
        return self.n_factors if self.likelihood == "family" else 0

    @property
    def noise_start(self) -> Roots:
        """The noise model EM starts from: ``residual_corr``, or :data:`AUTO_NOISE_START` for ``"auto"``."""
        if self.residual_corr == "auto":
            return AUTO_NOISE_START
        return self.residual_corr  # type: ignore[return-value]  # normalised to roots in __post_init__

    def params(self, speed_ref: tuple[float, float], noise: Roots | None = None) -> SegmentationParams:
        """Return the :class:`SegmentationParams` that a library learned with this configuration carries.

        ``noise`` is the estimated noise model (``residual_corr="auto"``); by default :attr:`noise_start`.
        """
        return SegmentationParams(p_c=float(self.p_c), max_span=self.max_span, cuts=self.cuts,
                                  speed_ref=speed_ref, likelihood=self.likelihood,
                                  residual_corr=noise if noise is not None else self.noise_start)

    def to_dict(self) -> dict[str, Any]:
        """Return a JSON-able dictionary."""
        d = dataclasses.asdict(self)
        d["cuts"] = dataclasses.asdict(self.cuts)
        d["dmp"] = self.dmp.to_dict()
        return d
