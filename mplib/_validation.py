"""Validation of motion-primitive library files: every number checked before a library is built.

A library file is read by people's tools, the planner and the gymnasium env, so a file that parses is not yet a
file that is safe to use: a ``duration_max`` of 1e6 s makes a single env step roll out ten million samples, weights
of 1e300 drive the ego at 1e305 m/s, an inverted goal range silently clips every action to nonsense. This module
holds the rules; :meth:`mplib.MotionPrimitiveLibrary.load` and :meth:`~mplib.MotionPrimitiveLibrary.from_dict`
call them, and every violation is a :class:`~mplib.errors.LibraryFileError` whose one-line message names the file
and the field (``primitives[3].duration_max``).

Rules
-----
1. **Text** (:func:`parse_library_json`): at most :data:`MAX_LIBRARY_BYTES`; UTF-8 with or without a byte-order
   mark; JSON nested at most :data:`MAX_JSON_DEPTH` deep (checked by a scan before parsing, so a hostile file
   cannot end in a ``RecursionError``).
2. **Every numeric leaf** (:func:`validate_library_data`), known or not, so that fields added by later format
   versions are covered too: finite (no NaN, no Infinity), not a boolean, and ``|x| <=`` :data:`MAX_ABS_VALUE`.
   Provenance (run metadata, never read back as model state) only has to be finite.
3. **Generic name rules**: a field whose name contains ``std`` is ``>= 0`` elementwise; a pair of sibling fields
   ``X_min`` / ``X_max`` has ``X_min <= X_max`` elementwise.
4. **Per-field bounds** (:data:`FIELD_BOUNDS`, inclusive, per component ``[Δθ (rad), Δv (m/s)]`` where a field is a
   pair): ``dt`` in [0.01, 1] s; every duration in (0, :data:`MAX_DURATION_S`] s; goals within
   ±:data:`MAX_HEADING_CHANGE_RAD` and ±:data:`~mplib._conventions.MAX_SPEED_MPS`; initial speeds in [0,
   MAX_SPEED_MPS]; residual noise ``noise_std`` >= 0 (a model parameter, bounded by rule 2 only); weights and
   normalised initial velocities within ±:data:`MAX_WEIGHT_ABS`; ``prior`` and ``n_segments`` ``>= 0``; DMP gains
   ``alpha_y``, ``beta_y`` in (0, 1000], ``alpha_z`` in (0, 100]; at most :data:`MAX_PRIMITIVES` primitives.
5. **Envelope** (:func:`check_library_envelope`, on the built library): each primitive rolled out at the corners
   of its goal box and at its shortest and longest duration stays finite, changes speed by at most
   MAX_SPEED_MPS and heading by at most MAX_HEADING_CHANGE_RAD. Together with the speed clamp of
   :func:`mplib.to_kinematic`, a library that passes cannot drive the ego faster than a road vehicle goes.

Cost bound: one env step drives one primitive for at most :data:`MAX_DURATION_S` simulated seconds, sampled at
``dt >= 0.01`` s (at most 1,001 samples per rollout); the checks themselves take a few milliseconds.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

import numpy as np

from mplib._conventions import MAX_SPEED_MPS
from mplib.errors import LibraryFileError

if TYPE_CHECKING:
    from mplib._library import MotionPrimitiveLibrary

__all__ = [
    "MAX_LIBRARY_BYTES",
    "MAX_JSON_DEPTH",
    "MAX_ABS_VALUE",
    "MAX_WEIGHT_ABS",
    "MAX_DURATION_S",
    "MAX_HEADING_CHANGE_RAD",
    "MAX_PRIMITIVES",
    "FIELD_BOUNDS",
    "parse_library_json",
    "validate_library_data",
    "check_library_envelope",
]

#: Largest library file read. The bundled 16-primitive library is about 60 kB. [bytes]
MAX_LIBRARY_BYTES = 64 * 1024 * 1024
#: Deepest JSON nesting accepted (the format itself nests 4 levels; provenance a few more). [-]
MAX_JSON_DEPTH = 64
#: Largest magnitude of any number in a library file outside the provenance. [-]
MAX_ABS_VALUE = 1e9
#: Largest magnitude of a normalised forcing weight or initial velocity (the bundled library: 1.5e4). [-]
MAX_WEIGHT_ABS = 1e6
#: Longest primitive duration; one env step drives one primitive, so this bounds a step's simulated time. [s]
MAX_DURATION_S = 10.0
#: Largest heading change of a goal or along a rollout: two full turns. [rad]
MAX_HEADING_CHANGE_RAD = 4.0 * math.pi
#: Most primitives in one library (the planner's cost grows with M). [-]
MAX_PRIMITIVES = 512

_PAIR = (MAX_HEADING_CHANGE_RAD, MAX_SPEED_MPS)  # [rad], [m/s]
_INF = math.inf

#: Inclusive bounds ``(low, high)`` of known fields, by field name; a pair bounds ``[Δθ, Δv]`` componentwise.
#: ``low_open=True`` (third item) makes the low bound exclusive.
FIELD_BOUNDS: dict[str, tuple[Any, Any, bool]] = {
    "dt": (0.01, 1.0, False),  # [s]
    "duration_min": (0.0, MAX_DURATION_S, True),  # [s]
    "duration_max": (0.0, MAX_DURATION_S, True),  # [s]
    "duration_mean": (0.0, MAX_DURATION_S, True),  # [s]
    "duration_std": (0.0, MAX_DURATION_S, False),  # [s]
    "goal_min": ((-_PAIR[0], -_PAIR[1]), _PAIR, False),  # [rad, m/s]
    "goal_max": ((-_PAIR[0], -_PAIR[1]), _PAIR, False),
    "goal_mean": ((-_PAIR[0], -_PAIR[1]), _PAIR, False),
    "goal_std": ((0.0, 0.0), _PAIR, False),
    # the marginal std of a primitive's residual process, not a speed: under near-unit-root AR(2) noise
    # (``--noise auto``) it can exceed the data's range (72 m/s on the bundled data), so only rule 2 bounds it
    "noise_std": ((0.0, 0.0), (MAX_ABS_VALUE, MAX_ABS_VALUE), False),
    "v_init_mean": (0.0, MAX_SPEED_MPS, False),  # [m/s]
    "v_init_std": (0.0, MAX_SPEED_MPS, False),
    "weights": (-MAX_WEIGHT_ABS, MAX_WEIGHT_ABS, False),  # [-]
    "weights_std": (0.0, MAX_WEIGHT_ABS, False),
    "yd0_mean": (-MAX_WEIGHT_ABS, MAX_WEIGHT_ABS, False),  # [-]
    "shape_factors": (-MAX_WEIGHT_ABS, MAX_WEIGHT_ABS, False),  # [-] factor directions over [nu, w] (format 2)
    "prior": (0.0, _INF, False),
    "n_segments": (0.0, _INF, False),
    "alpha_y": (0.0, 1000.0, True),
    "beta_y": (0.0, 1000.0, True),
    "alpha_z": (0.0, 100.0, True),
}

_STRING = re.compile(rb'"(?:[^"\\]|\\.)*"', re.DOTALL)


def parse_library_json(raw: bytes, source: str) -> Any:
    """Decode and parse the bytes of a library file, bounded in size and nesting depth.

    Parameters
    ----------
    raw : bytes
        File content (UTF-8, a leading byte-order mark is accepted).
    source : str
        File name for messages.

    Returns
    -------
    Any
        The parsed JSON value.

    Raises
    ------
    LibraryFileError
        Too large, not UTF-8, nested deeper than :data:`MAX_JSON_DEPTH`, or not valid JSON.
    """
    if len(raw) > MAX_LIBRARY_BYTES:
        raise LibraryFileError(f"{source}: library file of {len(raw)} bytes is larger than the limit of "
                               f"{MAX_LIBRARY_BYTES} bytes")
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise LibraryFileError(f"{source}: not a library file, not UTF-8 text (byte {exc.start})") from None
    depth = _max_depth(raw)
    if depth > MAX_JSON_DEPTH:
        raise LibraryFileError(f"{source}: not a valid library file, JSON nested {depth} levels deep "
                               f"(the limit is {MAX_JSON_DEPTH})")
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise LibraryFileError(f"{source}: not a valid library file, corrupted or truncated JSON "
                               f"(line {exc.lineno}: {exc.msg})") from None
    except RecursionError:  # pragma: no cover - the depth scan above keeps json.loads shallow
        raise LibraryFileError(f"{source}: not a valid library file, JSON nested too deep") from None


def _max_depth(raw: bytes) -> int:
    """Deepest bracket nesting of JSON text, ignoring brackets inside strings (vectorised scan)."""
    body = _STRING.sub(b'""', raw) if b'"' in raw else raw
    b = np.frombuffer(body, dtype=np.uint8)
    step = (np.isin(b, (ord("["), ord("{"))).astype(np.int64)
            - np.isin(b, (ord("]"), ord("}"))).astype(np.int64))
    return int(np.cumsum(step).max(initial=0))


def validate_library_data(data: Mapping[str, Any], source: str) -> None:
    """Check every number of a parsed library file against the rules of the module docstring.

    Parameters
    ----------
    data : mapping
        The parsed file (``{"format": ..., "dmp": ..., "primitives": [...], ...}``).
    source : str
        File name for messages.

    Raises
    ------
    LibraryFileError
        At the first violation, naming the field by its path (``primitives[3].goal_min[1]``).
    """
    prims = data.get("primitives")
    if isinstance(prims, list) and len(prims) > MAX_PRIMITIVES:
        raise LibraryFileError(f"{source}: {len(prims)} primitives, more than the limit of {MAX_PRIMITIVES}")
    for key, value in data.items():
        _walk(value, str(key), source, metadata=key == "provenance")
    _check_fields({k: v for k, v in data.items() if k != "provenance"}, "", source)


def _walk(value: Any, path: str, source: str, *, metadata: bool) -> None:
    if isinstance(value, Mapping):
        for k, v in value.items():
            _walk(v, f"{path}.{k}", source, metadata=metadata)
        if not metadata:
            _check_fields(value, path, source)
    elif isinstance(value, list):
        arr = _numeric_array(value)
        if arr is not None:  # the common case (weights, goals): one vectorised check
            limit = math.inf if metadata else MAX_ABS_VALUE
            with np.errstate(invalid="ignore"):
                bad = ~np.isfinite(arr) | (np.abs(arr) > limit)
            if not bad.any():
                return
            k = np.unravel_index(int(np.flatnonzero(bad)[0]), arr.shape)
            path = path + "".join(f"[{int(i)}]" for i in k)
            value = arr[k].item()
            _walk(value, path, source, metadata=metadata)  # raises with the element's path
            return
        for i, v in enumerate(value):
            _walk(v, f"{path}[{i}]", source, metadata=metadata)
    elif isinstance(value, bool) or value is None or isinstance(value, str):
        return
    elif isinstance(value, (int, float)):
        x = float(value)
        if not math.isfinite(x):
            raise LibraryFileError(f"{source}: {path} is {value!r}, expected a finite number")
        if not metadata and abs(x) > MAX_ABS_VALUE:
            raise LibraryFileError(f"{source}: {path} = {value!r} is out of range (|x| <= {MAX_ABS_VALUE:g})")


def _numeric_array(value: list[Any]) -> np.ndarray | None:
    """Return a nested list of plain ints and floats (no booleans, strings, None) as a float array, else None."""
    try:
        arr = np.array(value)
    except (ValueError, OverflowError):  # ragged, or an int too large for any dtype
        return None
    if arr.dtype.kind not in "if" or arr.size == 0:
        return None
    return arr.astype(np.float64, copy=False)


def _leaves(value: Any) -> np.ndarray | None:
    """Numeric content of a field as a float array, or None when it is not purely numeric."""
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        return None
    if arr.dtype != np.float64 or (isinstance(value, bool)):
        return None
    return arr


def _check_fields(obj: Mapping[str, Any], path: str, source: str) -> None:
    """Name rules (``*std*`` >= 0, ``X_min <= X_max``) and :data:`FIELD_BOUNDS` on one object's fields."""
    for key, value in obj.items():
        name = str(key)
        where = f"{path}.{name}" if path else name
        arr = None
        if name in FIELD_BOUNDS and _has_bool(value):
            raise LibraryFileError(f"{source}: {where} = {_show(value)}, expected numbers, not true/false")
        if "std" in name or name in FIELD_BOUNDS:
            arr = _leaves(value)
        if arr is None:
            continue
        if "std" in name and np.any(arr < 0):
            raise LibraryFileError(f"{source}: {where} = {_show(value)} has a negative standard deviation")
        if name in FIELD_BOUNDS:
            low, high, open_low = FIELD_BOUNDS[name]
            try:
                lo = np.broadcast_to(np.asarray(low, dtype=np.float64), arr.shape)
                hi = np.broadcast_to(np.asarray(high, dtype=np.float64), arr.shape)
            except ValueError:
                continue  # wrong shape: reported by the structural checks of the library itself
            bad = ((arr <= lo) if open_low else (arr < lo)) | (arr > hi)
            if np.any(bad):
                k = np.unravel_index(int(np.flatnonzero(bad)[0]), arr.shape)
                idx = "".join(f"[{int(i)}]" for i in k)
                interval = f"{'(' if open_low else '['}{float(lo[k]):g}, {float(hi[k]):g}]"
                raise LibraryFileError(f"{source}: {where}{idx} = {float(arr[k]):g} is outside {interval}")
    for key in obj:
        name = str(key)
        if not name.endswith("_min"):
            continue
        twin = name[:-4] + "_max"
        if twin not in obj:
            continue
        a, b = _leaves(obj[key]), _leaves(obj[twin])
        if a is None or b is None or a.shape != b.shape:
            continue
        if np.any(a > b):
            j = int(np.flatnonzero(np.atleast_1d(a > b))[0])
            idx = f"[{j}]" if a.ndim else ""
            pre = f"{path}." if path else ""
            raise LibraryFileError(f"{source}: {pre}{name}{idx} = {float(np.atleast_1d(a)[j]):g} is above "
                                   f"{pre}{twin}{idx} = {float(np.atleast_1d(b)[j]):g} (inverted range)")


def _has_bool(value: Any) -> bool:
    if isinstance(value, bool):
        return True
    return isinstance(value, list) and any(_has_bool(v) for v in value)


def _show(value: Any) -> str:
    text = json.dumps(value)
    return text if len(text) <= 60 else text[:57] + "..."


def check_library_envelope(library: MotionPrimitiveLibrary, source: str) -> None:
    """Roll every primitive out at the corners of its ranges and check it stays physical.

    Each primitive m is retargeted to the 4 corners of ``[goal_min, goal_max]`` at ``duration_min`` and at
    ``duration_max`` (8 rollouts, all primitives in one batch) at the library's ``dt``.

    Parameters
    ----------
    library : MotionPrimitiveLibrary
    source : str
        File name for messages.

    Raises
    ------
    LibraryFileError
        A rollout that is not finite, changes speed by more than
        :data:`~mplib._conventions.MAX_SPEED_MPS` or heading by more than :data:`MAX_HEADING_CHANGE_RAD`.
    """
    prims = library.primitives
    idx, goals, durs = [], [], []
    for m, p in enumerate(prims):
        for a in (p.goal_min[0], p.goal_max[0]):
            for b in (p.goal_min[1], p.goal_max[1]):
                for t in (p.duration_min, p.duration_max):
                    idx.append(m)
                    goals.append((a, b))
                    durs.append(t)
    with np.errstate(all="ignore"):
        _, y, _ = library.rollout(np.asarray(idx), np.asarray(goals, float), np.asarray(durs, float),
                                  library.dt)
    limit = np.array([MAX_HEADING_CHANGE_RAD, MAX_SPEED_MPS])
    peak = np.abs(y).max(axis=1)  # (B, 2)
    bad = ~np.all(np.isfinite(peak) & (peak <= limit), axis=1)
    if np.any(bad):
        j = int(np.flatnonzero(bad)[0])
        m = idx[j]
        what = ("is not finite" if not np.all(np.isfinite(peak[j])) else
                f"changes heading by {peak[j, 0]:.3g} rad and speed by {peak[j, 1]:.3g} m/s (limits "
                f"{MAX_HEADING_CHANGE_RAD:.3g} rad, {MAX_SPEED_MPS:g} m/s)")
        raise LibraryFileError(f"{source}: primitives[{m}] rolled out at goal [{goals[j][0]:g}, {goals[j][1]:g}] "
                               f"and duration {durs[j]:g} s {what}; its weights are not physical")
