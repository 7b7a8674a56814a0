"""Learning a library, splitting logs, and the default library: the public entry points of :mod:`mplib`.

:func:`learn` runs the probabilistic segmentation (EM over cut points, Sec. III-C of the paper) or the
EM-GMM baseline on tracks and returns the library with the fitted segmenter. :func:`split_tracks` gives a
seeded, location-stratified train/held-out split (``mplib split``). :func:`bundled_library` is the one default
library of the project: the CLI, the planner scripts and the gymnasium envs all use it.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from typing import Any

import numpy as np

from mplib._library import MotionPrimitiveLibrary
from mplib._logs import Track
from mplib.errors import ParameterError

__all__ = ["learn", "split_tracks", "bundled_library", "learn_default_library", "toy_library", "DEFAULT_LIBRARY_FILE"]


def split_tracks(tracks: Sequence[Track], test_fraction: float, seed: int | None
                 ) -> tuple[list[Track], list[Track]]:
    """Split tracks into train and held-out sets (seeded; stratified by location).

    Parameters
    ----------
    tracks : sequence of Track
    test_fraction : float
        Share of each location's tracks held out, in [0, 1).
    seed : int or None
    """
    if not 0.0 <= test_fraction < 1.0:
        raise ParameterError(f"The test fraction must be in [0, 1). Got {test_fraction!r} instead.")
    rng = np.random.default_rng(seed)
    train: list[Track] = []
    test: list[Track] = []
    by_loc: dict[str, list[Track]] = {}
    for t in tracks:
        by_loc.setdefault(t.location, []).append(t)
    for loc in sorted(by_loc):
        group = by_loc[loc]
        order = rng.permutation(len(group))
        n_test = int(round(test_fraction * len(group)))
        if len(group) == 1:
            n_test = 0
        held = set(order[:n_test].tolist())
        for i, t in enumerate(group):
            (test if i in held else train).append(t)
    return train, test


#: Named residual noise models of :func:`learn` and ``mplib learn --noise``.
NOISE_MODELS: dict[str, Any] = {"ar1": (0.9, 0.99), "auto": "auto", "iid": 0.0}


def learn(tracks: Sequence[Track], *, method: str = "probs", n_primitives: int | None = 16,
          seed: int | None = 0, p_c: float | None = None, max_span: int | None = None, progress: bool = False,
          provenance: dict[str, Any] | None = None, likelihood: str | None = None,
          config: Any = None, mapper: Any = None, load: Any = None, noise: Any = None
          ) -> tuple[MotionPrimitiveLibrary, Any]:
    """Learn a library from tracks.

    Parameters
    ----------
    tracks : sequence of Track
    method : {"probs", "emgmm"}
        Probabilistic segmentation (EM over cut points) or the EM-GMM baseline.
    n_primitives : int or None
        Library size; ``None`` chooses it by BIC (``probs`` only).
    seed : int or None
    p_c, max_span : optional
        Segmentation parameters (``probs``).
    progress : bool
        Progress bar over EM iterations.
    provenance : dict, optional
        Extra entries for the library's provenance record.
    likelihood : {"family", "fixed"}, optional
        Segment likelihood of ``probs`` (:class:`mplib.SegmenterConfig`); the configuration's default when
        omitted.
    config : SegmenterConfig, optional
        Full configuration of ``probs`` (its ``n_primitives`` is replaced by ``n_primitives``).
    noise : {"ar1", "auto", "iid"} or residual_corr value, optional
        Residual noise model of ``probs`` (:class:`mplib.SegmenterConfig` ``residual_corr``): ``"ar1"`` is the
        default AR(1) (0.9, 0.99), ``"auto"`` estimates AR(2) roots from the data, ``"iid"`` is white noise.
    mapper : mplib._parallel.Mapper, optional
        Where the per-partition work of ``probs`` runs (e.g. :class:`mplib._distributed.DaskMapper`); the
        tracks are then cut into ``mapper.n_workers`` contiguous partitions (one without that attribute).
    load : callable, optional
        With it, ``tracks`` is a sequence of partition descriptors (e.g. groups of log files) and
        ``load(partition) -> list[Track]`` runs where the mapper places each one (see
        :meth:`ProbabilisticSegmenter.fit_partitions`); ``probs`` only.

    Returns
    -------
    (MotionPrimitiveLibrary, segmenter)
        The library and the fitted segmenter (its ``segmentations_`` hold the training segmentation).
    """
    import dataclasses

    from mplib import __version__
    from mplib._config import SegmenterConfig
    from mplib._emgmm import EMGMMSegmenter
    from mplib._segment import ProbabilisticSegmenter

    prov = {"mplib_version": __version__}
    prov.update(provenance or {})
    if method == "probs":
        base = config if config is not None else SegmenterConfig()
        if not isinstance(base, SegmenterConfig):
            raise ParameterError(f"The 'config' parameter of learn must be a SegmenterConfig. "
                                 f"Got {type(base).__name__} instead.")
        cfg = dataclasses.replace(base, n_primitives=n_primitives)
        changes: dict[str, Any] = {}
        if likelihood is not None:
            changes["likelihood"] = likelihood
        if noise is not None:
            changes["residual_corr"] = NOISE_MODELS.get(noise, noise) if isinstance(noise, str) else noise
        if p_c is not None:
            changes["p_c"] = p_c
        if max_span is not None:
            changes["max_span"] = max_span
        cfg = dataclasses.replace(cfg, **changes)
        seg: Any = ProbabilisticSegmenter(cfg, seed=seed, progress=progress)
        if mapper is None and load is None:
            seg.fit(tracks, provenance=prov)
        elif load is not None:
            seg.fit_partitions(tracks, load, mapper, provenance=prov)
        else:  # tracks in memory, spread over the mapper's workers in contiguous parts (track order kept)
            n = max(1, min(len(tracks), int(getattr(mapper, "n_workers", 1))))
            bounds = np.linspace(0, len(tracks), n + 1).round().astype(int)
            parts = [list(tracks[a:b]) for a, b in zip(bounds[:-1], bounds[1:], strict=True)]
            seg.fit_partitions(parts, _tracks_of, mapper, provenance=prov)
    elif mapper is not None or load is not None:
        raise ParameterError("A mapper or a partition loader needs method 'probs' (EM-GMM runs in one process).")
    elif method == "emgmm":
        if n_primitives is None:
            raise ParameterError("--method emgmm needs a number of primitives (not 'auto').")
        seg = EMGMMSegmenter(n_primitives, seed=seed).fit(tracks, provenance=prov)
    else:
        raise ParameterError(f"The method must be 'probs' or 'emgmm'. Got {method!r} instead.")
    return seg.library_, seg


def _tracks_of(partition: Sequence[Track]) -> list[Track]:
    """Return the tracks of a partition of in-memory tracks (their partition loader)."""
    return list(partition)


@functools.lru_cache(maxsize=4)
def toy_library(seed: int = 0, n_primitives: int = 8) -> MotionPrimitiveLibrary:
    """Learn a small deterministic library from the bundled data without EM (for tests and examples).

    Segments come from the initial cut points of the bundled logs; primitives are k-means clusters of their
    DMP parameters (the initialisation of :func:`mplib.learn_library`).
    """
    from mplib._segment import initial_library

    return initial_library(n_primitives=n_primitives, seed=seed)


#: The default library shipped with the package: what :func:`learn_default_library` writes.
DEFAULT_LIBRARY_FILE = "default_library.json"


def learn_default_library(seed: int = 0, n_primitives: int = 16) -> MotionPrimitiveLibrary:
    """Learn a library from the bundled logs with the default settings (what ``mplib learn`` does).

    Parameters
    ----------
    seed : int
        Seed of the segmentation's initialisation.
    n_primitives : int
        Library size M.
    """
    from pathlib import Path

    from mplib._logs import load_logs

    tracks, report = load_logs()
    data = [f"mplib/data/{Path(f).name}" for f in report.files]  # no machine's path in the shipped file
    library, _ = learn(tracks, n_primitives=n_primitives, seed=seed, provenance={"data": data})
    library.provenance.pop("fit_seconds", None)
    return library


@functools.lru_cache(maxsize=4)
def bundled_library(seed: int = 0, n_primitives: int = 16) -> MotionPrimitiveLibrary:
    """Return the default library, learned from the bundled logs by probabilistic segmentation.

    With the default arguments it is read from the copy shipped in :mod:`mplib.data`
    (``default_library.json``), which ``tests/test_default_library.py`` relearns and compares, so it cannot go
    stale; other arguments learn it (a few seconds). The CLI, ``mplib evaluate``, the planner scripts and the
    gymnasium envs all default to it. Cached per process.

    Parameters
    ----------
    seed : int
        Seed of the segmentation's initialisation.
    n_primitives : int
        Library size M.
    """
    if (seed, n_primitives) == (0, 16):
        from importlib import resources

        shipped = resources.files("mplib.data") / DEFAULT_LIBRARY_FILE
        if shipped.is_file():
            with resources.as_file(shipped) as path:
                return MotionPrimitiveLibrary.load(path)
    return learn_default_library(seed, n_primitives)
