"""mplib: learn a library of driving motion primitives from vehicle logs.

Implements Wang, Gong, Zhang, Chen, "Learning to Segment and Represent Motion Primitives from Driving
Data for Motion Planning Applications" (ITSC 2018): logs -> candidate cut points -> retargetable DMPs ->
probabilistic segmentation (EM) -> a library that ``planner`` searches over and ``sim`` drives with.
"""

from mplib._cuts import CutConfig, initial_cuts, segment_bounds, segment_coordinates
from mplib._dmp import (
    DMPBatch,
    DMPConfig,
    deviations,
    dmp_fit,
    dmp_integrate,
    dmp_rollout,
    forcing_scale,
    to_kinematic,
)
from mplib._emgmm import EMGMMSegmenter
from mplib._library import MotionPrimitiveLibrary, Primitive, bundled_library, toy_library
from mplib._logs import LoadReport, Track, bundled_log_paths, load_logs, make_track, observations, write_log
from mplib._score import score_library
from mplib._segment import ProbabilisticSegmenter, SegmenterConfig, TrackSegmentation, segment_with_library
from mplib._synth import planted_tracks
from mplib.errors import DataError, LibraryFileError, MplibError, NotFittedError, ParameterError

__version__ = "0.1.0"

__all__ = [
    "CutConfig",
    "DMPBatch",
    "DMPConfig",
    "DataError",
    "EMGMMSegmenter",
    "LibraryFileError",
    "LoadReport",
    "MotionPrimitiveLibrary",
    "MplibError",
    "NotFittedError",
    "ParameterError",
    "Primitive",
    "ProbabilisticSegmenter",
    "SegmenterConfig",
    "Track",
    "TrackSegmentation",
    "__version__",
    "bundled_library",
    "bundled_log_paths",
    "deviations",
    "dmp_fit",
    "dmp_integrate",
    "dmp_rollout",
    "forcing_scale",
    "initial_cuts",
    "load_logs",
    "make_track",
    "observations",
    "planted_tracks",
    "score_library",
    "segment_bounds",
    "segment_coordinates",
    "segment_with_library",
    "to_kinematic",
    "toy_library",
    "write_log",
]
