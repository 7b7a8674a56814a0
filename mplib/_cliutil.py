"""Shared helpers of every ``mplib`` subcommand: the CLI contract in one place.

Subcommand modules (``mplib/_cli_*.py``, ``sim/_cli*.py``) use these so that every command behaves the same way.
This module imports only the standard library (and numpy lazily), so using it in a ``register`` function keeps
``mplib --help`` fast.

The contract
------------
- **Exit codes**: 0 success; 2 bad input of any kind (usage, data, library file, parameter, output path), with
  one line ``mplib COMMAND: error: MESSAGE`` on stderr and no traceback; 130 on Ctrl-C, with the one line
  ``mplib: interrupted``. :func:`mplib.cli.main` maps the exceptions; a handler only raises
  :class:`~mplib.errors.MplibError` (or returns an int).
- **JSON**: with ``--json`` a command prints exactly one JSON object on stdout, written by :func:`emit` /
  :func:`dumps_strict`: strict JSON (``NaN`` and ``±Infinity`` become ``null``, never the non-standard literals).
  On an error it prints ``{"error": {"command": ..., "type": ..., "message": ...}}`` instead (:func:`error_json`)
  and still exits 2.
- **Skip counts**: a command that reads logs puts the loader's report under ``"load"`` in its JSON and, in text,
  the lines of :func:`skip_lines` (rows and tracks skipped, by reason). Nothing is dropped without a word.
- **Outputs** (``-o``): :func:`check_output_file` / :func:`check_output_dir` run before any work starts. A
  directory given where a file is expected is refused; a missing parent folder is created (as ``mkdir -p``
  would); a parent that is a file, or not writable, is refused. Files are written through :func:`atomic_write`:
  a uniquely named temporary file in the same folder, renamed over the target, and removed on every exit
  (error, Ctrl-C), so no ``NAME.tmp`` is ever left behind.
- **Arguments**: numeric flags use the argparse types of :func:`float_arg` / :func:`int_arg`, so a bad value is a
  usage error naming the flag (``argument --min-duration: expected a number >= 0, got -1``), never a message
  about an internal parameter name.
- **Warnings** of dependencies (scikit-learn's ``ConvergenceWarning``, numpy's ``RuntimeWarning``) never reach
  stderr of a run: :func:`mplib.cli.main` records them and :func:`emit` reports the meaningful ones in words
  (``"notes"`` in JSON, ``note:`` lines in text).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import warnings
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from typing import Any

from mplib.errors import ParameterError

__all__ = [
    "EXIT_OK",
    "EXIT_ERROR",
    "EXIT_INTERRUPTED",
    "float_arg",
    "int_arg",
    "add_json_arg",
    "dumps_strict",
    "emit",
    "error_json",
    "skip_lines",
    "check_output_file",
    "check_output_dir",
    "atomic_write",
    "recorded_warnings",
    "notes",
]

EXIT_OK = 0
EXIT_ERROR = 2
EXIT_INTERRUPTED = 130

# --------------------------------------------------------------------------------------------- argument types


def float_arg(low: float | None = None, high: float | None = None, *, low_open: bool = False,
              high_open: bool = False) -> Callable[[str], float]:
    """Return an argparse ``type`` for a finite float in a range.

    Parameters
    ----------
    low, high : float, optional
        Bounds (none when ``None``).
    low_open, high_open : bool
        Exclude the bound itself.

    Returns
    -------
    callable
        ``str -> float``, raising :class:`argparse.ArgumentTypeError` (argparse then names the flag).

    Examples
    --------
    >>> p.add_argument("--min-duration", type=float_arg(0.0), default=2.0)  # doctest: +SKIP
    """
    lo_s = "" if low is None else f"{'>' if low_open else '>='} {low:g}"
    hi_s = "" if high is None else f"{'<' if high_open else '<='} {high:g}"
    want = "a finite number" + (f" {lo_s}" if lo_s else "") + (" and" if lo_s and hi_s else "") + \
        (f" {hi_s}" if hi_s else "")

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {want}, got {text!r}") from None
        ok = math.isfinite(value)
        if ok and low is not None:
            ok = value > low if low_open else value >= low
        if ok and high is not None:
            ok = value < high if high_open else value <= high
        if not ok:
            raise argparse.ArgumentTypeError(f"expected {want}, got {text}")
        return value

    return parse


def int_arg(low: int | None = None, high: int | None = None) -> Callable[[str], int]:
    """Return an argparse ``type`` for an int in ``[low, high]`` (either bound optional); see :func:`float_arg`."""
    want = "an int" + (f" >= {low}" if low is not None else "") + (" and" if low is not None and high is not None
                                                                    else "") + \
        (f" <= {high}" if high is not None else "")

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {want}, got {text!r}") from None
        if (low is not None and value < low) or (high is not None and value > high):
            raise argparse.ArgumentTypeError(f"expected {want}, got {value}")
        return value

    return parse


def add_json_arg(parser: argparse.ArgumentParser) -> None:
    """Add the standard ``--json`` flag."""
    parser.add_argument("--json", action="store_true",
                        help="print exactly one JSON object on stdout (strict JSON; on an error, an object "
                             "with an 'error' key)")


# --------------------------------------------------------------------------------------------- JSON output


def _finite(obj: Any) -> Any:
    """Copy of a JSON-able value with numpy scalars/arrays converted and non-finite floats as None."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, (str, int, bool)) or obj is None:
        return obj
    if isinstance(obj, Mapping):
        return {str(k): _finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(v) for v in obj]
    if isinstance(obj, os.PathLike):
        return os.fspath(obj)
    tolist = getattr(obj, "tolist", None)  # numpy arrays and scalars
    if callable(tolist):
        return _finite(tolist())
    raise TypeError(f"{type(obj).__name__} is not JSON serialisable")


def dumps_strict(obj: Any) -> str:
    """Serialise to strict JSON on one line: NaN and ±Infinity become ``null``; numpy values are converted.

    Parameters
    ----------
    obj : Any
        Dicts, lists, strings, numbers, booleans, None, numpy arrays/scalars, paths.

    Returns
    -------
    str
        JSON text without a newline.
    """
    return json.dumps(_finite(obj), allow_nan=False)


def emit(args: argparse.Namespace, payload: dict[str, Any], text: str) -> None:
    """Print a command's result: ``payload`` as one strict JSON object with ``--json``, else ``text``.

    Notes recorded from dependency warnings during the command (:func:`notes`) are added as ``"notes"`` in
    JSON and as ``note:`` lines after the text.

    Parameters
    ----------
    args : argparse.Namespace
        Parsed arguments (``args.json`` chooses the form; missing means text).
    payload : dict
        The JSON result.
    text : str
        The human-readable result.
    """
    import sys

    found = notes()
    if getattr(args, "json", False):
        if found:
            payload = {**payload, "notes": found}
        sys.stdout.write(dumps_strict(payload) + "\n")
    else:
        lines = [text.rstrip()] + [f"note: {n}" for n in found]
        sys.stdout.write("\n".join(lines).rstrip() + "\n")


def error_json(command: str, exc: BaseException | str, kind: str | None = None) -> str:
    """Return the one JSON line printed on stdout for an error under ``--json``.

    Parameters
    ----------
    command : str
        The subcommand (``"learn"``).
    exc : exception or str
        The error.
    kind : str, optional
        Error type name; by default the exception's class name (``"usage"`` for argparse errors).

    Returns
    -------
    str
        ``{"error": {"command": ..., "type": ..., "message": ...}}`` as strict JSON.
    """
    return dumps_strict({"error": {"command": command, "type": kind or type(exc).__name__, "message": str(exc)}})


def skip_lines(report: Any) -> list[str]:
    """Text lines naming what a :class:`~mplib.LoadReport` skipped (empty when nothing was).

    Parameters
    ----------
    report : LoadReport

    Returns
    -------
    list of str
        ``"skipped rows: 283 of 300 (non-numeric value: 283)"``, ``"skipped tracks: 3 (...)"``.
    """
    out = []
    rows = sum(report.n_rows_skipped.values())
    if rows:
        why = ", ".join(f"{k}: {v}" for k, v in report.n_rows_skipped.items())
        out.append(f"skipped rows: {rows} of {report.n_rows} ({why})")
    tracks = sum(report.n_tracks_skipped.values())
    if tracks:
        why = ", ".join(f"{k}: {v}" for k, v in report.n_tracks_skipped.items())
        out.append(f"skipped tracks: {tracks} ({why})")
    return out


# --------------------------------------------------------------------------------------------- outputs


def check_output_file(path: str | os.PathLike[str], flag: str = "-o",
                      suffixes: tuple[str, ...] | None = None) -> Path:
    """Check a file output before any work starts; create its missing parent folders.

    Parameters
    ----------
    path : str or path-like
        The output file.
    flag : str
        The flag that named it, for messages.
    suffixes : tuple of str, optional
        Accepted endings (``(".json",)``); any when None.

    Returns
    -------
    pathlib.Path

    Raises
    ------
    ParameterError
        The path is a directory, ends otherwise than ``suffixes``, or its parent cannot be created or written.
    """
    out = Path(path)
    if str(path) == "" or out.is_dir():
        raise ParameterError(f"{flag} {str(path)!r} is a directory; expected a file name")
    if suffixes and not str(out).lower().endswith(tuple(s.lower() for s in suffixes)):
        raise ParameterError(f"{flag} {str(path)!r} must end in {' or '.join(suffixes)}")
    _ensure_dir(out.parent, flag, path)
    return out


def check_output_dir(path: str | os.PathLike[str], flag: str = "-o") -> Path:
    """Check (and create) an output folder before any work starts.

    Raises
    ------
    ParameterError
        The path exists and is not a folder, or cannot be created or written.
    """
    out = Path(path)
    if out.exists() and not out.is_dir():
        raise ParameterError(f"{flag} {str(path)!r} exists and is not a folder")
    _ensure_dir(out, flag, path)
    return out


def _ensure_dir(folder: Path, flag: str, given: str | os.PathLike[str]) -> None:
    folder = folder if str(folder) else Path(".")
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except (FileExistsError, NotADirectoryError):
        raise ParameterError(f"{flag} {str(given)!r}: {folder} is not a folder") from None
    except OSError as exc:
        raise ParameterError(f"{flag} {str(given)!r}: cannot create {folder} ({exc.strerror or exc})") from None
    if not os.access(folder, os.W_OK):
        raise ParameterError(f"{flag} {str(given)!r}: folder {folder} is not writable")


def atomic_write(path: str | os.PathLike[str], data: bytes | str) -> Path:
    """Write a file atomically through a uniquely named temporary file that never outlives the call.

    The data goes to ``.NAME.XXXXXXXX.tmp`` (``tempfile.mkstemp``) in the target's folder, which is then renamed
    over the target; on any exception, ``KeyboardInterrupt`` included, the temporary file is removed and the
    target is untouched. Two writers of the same target never share a temporary file.

    Parameters
    ----------
    path : str or path-like
        Target file; its parent folders are created.
    data : bytes or str
        Content (str is encoded as UTF-8).

    Returns
    -------
    pathlib.Path
        The target.
    """
    import tempfile

    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    raw = data.encode("utf-8") if isinstance(data, str) else data
    fd, tmp = tempfile.mkstemp(dir=out.parent, prefix=f".{out.name}.", suffix=".tmp")
    try:
        # mkstemp creates the file 0600; give the target the mode a plain open() would (0666 less the umask)
        umask = os.umask(0)
        os.umask(umask)
        os.fchmod(fd, 0o666 & ~umask)
        with os.fdopen(fd, "wb") as fh:
            fh.write(raw)
        os.replace(tmp, out)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    return out


# --------------------------------------------------------------------------------------------- warnings

_RECORDED: list[warnings.WarningMessage] | None = None


@contextlib.contextmanager
def recorded_warnings() -> Iterator[list[warnings.WarningMessage]]:
    """Record every warning raised inside the block instead of printing it (used by :func:`mplib.cli.main`)."""
    global _RECORDED
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        previous, _RECORDED = _RECORDED, caught
        try:
            yield caught
        finally:
            _RECORDED = previous


def notes() -> list[str]:
    """Meaningful dependency warnings recorded so far in this command, in words (deduplicated).

    scikit-learn's ``ConvergenceWarning`` becomes "an EM fit stopped at its iteration limit before converging";
    numpy ``RuntimeWarning`` s (overflow, invalid value, empty slices) on data the loader already validated are
    harmless intermediate values and are counted, not shown; other warnings are passed on in one line each.
    """
    if not _RECORDED:
        return []
    out: list[str] = []
    runtime = 0
    for w in _RECORDED:
        name = w.category.__name__
        if name == "ConvergenceWarning":
            text = ("an EM fit (scikit-learn) stopped at its iteration limit before converging; the result is "
                    "usable but may improve with more iterations")
        elif issubclass(w.category, RuntimeWarning):
            runtime += 1
            continue
        elif issubclass(w.category, (DeprecationWarning, PendingDeprecationWarning, ImportWarning,
                                     ResourceWarning)) or "gymnasium" in str(w.filename) \
                or "pygame" in str(w.filename):
            continue  # about the libraries' own code, not about this run's result
        else:
            text = f"{name}: {str(w.message).splitlines()[0] if str(w.message) else ''}".strip()
        if text not in out:
            out.append(text)
    if runtime:
        out.append(f"{runtime} numpy RuntimeWarning(s) (overflow, invalid value or empty slice in intermediate "
                   "arithmetic) were kept off stderr; a result that is not finite is printed as null")
    return out
