"""mplib: learn a library of driving motion primitives from vehicle logs.

Implements Wang, Gong, Zhang, Chen, "Learning to Segment and Represent Motion Primitives from Driving
Data for Motion Planning Applications" (ITSC 2018): logs -> candidate cut points -> retargetable DMPs ->
probabilistic segmentation (EM) -> a library that ``planner`` searches over and ``sim`` drives with.

The bottom of the layer stack (``mplib`` < ``planner`` < ``sim``): it imports nothing of the other two. Public
names are imported lazily (PEP 562), so ``import mplib`` and the ``mplib`` command's help stay fast.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from mplib.errors import DataError, LibraryFileError, MplibError, NotFittedError, ParameterError

__version__ = "0.6.28"

if TYPE_CHECKING:
    from mplib._changepoint import PELTSegmenter
    from mplib._config import SegmentationParams
    from mplib._conventions import MAX_SPEED_MPS, primitive_trajectory, to_kinematic, wrap_angle
    from mplib._cuts import CutConfig, initial_cuts, segment_bounds, segment_coordinates, smooth_heading_rate
    from mplib._distributed import DaskMapper, file_partitions, learn_files
    from mplib._dmp import (
        DMPBatch,
        DMPConfig,
        deviations,
        dmp_caches,
        dmp_fit,
        dmp_integrate,
        dmp_rollout,
        dmp_rollout_each,
        forcing_scale,
    )
    from mplib._emgmm import EMGMMSegmenter
    from mplib._figures import find_fig2_segments, plot_fig2
    from mplib._learn import (
        DEFAULT_LIBRARY_FILE,
        bundled_library,
        learn,
        learn_default_library,
        split_tracks,
        toy_library,
    )
    from mplib._library import MotionPrimitiveLibrary, Primitive, libraries_close
    from mplib._logs import LoadReport, Track, bundled_log_paths, load_logs, make_track, observations, write_log
    from mplib._score import score_library
    from mplib._segment import ProbabilisticSegmenter, SegmenterConfig, TrackSegmentation, segment_with_library
    from mplib._synth import planted_tracks

_LAZY: dict[str, str] = {
    **dict.fromkeys(("MAX_SPEED_MPS", "primitive_trajectory", "to_kinematic", "wrap_angle"), "mplib._conventions"),
    **dict.fromkeys(("CutConfig", "initial_cuts", "segment_bounds", "segment_coordinates",
                     "smooth_heading_rate"), "mplib._cuts"),
    **dict.fromkeys(("DMPBatch", "DMPConfig", "deviations", "dmp_caches", "dmp_fit", "dmp_integrate",
                     "dmp_rollout", "dmp_rollout_each", "forcing_scale"), "mplib._dmp"),
    **dict.fromkeys(("DaskMapper", "file_partitions", "learn_files"), "mplib._distributed"),
    "EMGMMSegmenter": "mplib._emgmm",
    "PELTSegmenter": "mplib._changepoint",
    "SegmentationParams": "mplib._config",
    **dict.fromkeys(("find_fig2_segments", "plot_fig2"), "mplib._figures"),
    **dict.fromkeys(("DEFAULT_LIBRARY_FILE", "bundled_library", "learn", "learn_default_library", "split_tracks",
                     "toy_library"),
                    "mplib._learn"),
    **dict.fromkeys(("MotionPrimitiveLibrary", "Primitive", "libraries_close"), "mplib._library"),
    **dict.fromkeys(("LoadReport", "Track", "bundled_log_paths", "load_logs", "make_track", "observations",
                     "write_log"), "mplib._logs"),
    "score_library": "mplib._score",
    **dict.fromkeys(("ProbabilisticSegmenter", "SegmenterConfig", "TrackSegmentation", "segment_with_library"),
                    "mplib._segment"),
    "planted_tracks": "mplib._synth",
}

__all__ = [
    "MAX_SPEED_MPS",
    "CutConfig",
    "DEFAULT_LIBRARY_FILE",
    "DMPBatch",
    "DMPConfig",
    "DaskMapper",
    "DataError",
    "EMGMMSegmenter",
    "LibraryFileError",
    "LoadReport",
    "MotionPrimitiveLibrary",
    "MplibError",
    "NotFittedError",
    "PELTSegmenter",
    "ParameterError",
    "Primitive",
    "ProbabilisticSegmenter",
    "SegmentationParams",
    "SegmenterConfig",
    "Track",
    "TrackSegmentation",
    "__version__",
    "bundled_library",
    "bundled_log_paths",
    "deviations",
    "dmp_caches",
    "dmp_fit",
    "dmp_integrate",
    "dmp_rollout",
    "dmp_rollout_each",
    "file_partitions",
    "find_fig2_segments",
    "forcing_scale",
    "initial_cuts",
    "learn",
    "learn_default_library",
    "learn_files",
    "libraries_close",
    "load_logs",
    "make_track",
    "observations",
    "planted_tracks",
    "plot_fig2",
    "primitive_trajectory",
    "score_library",
    "segment_bounds",
    "segment_coordinates",
    "segment_with_library",
    "smooth_heading_rate",
    "split_tracks",
    "to_kinematic",
    "toy_library",
    "wrap_angle",
    "write_log",
]


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'mplib' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return __all__
