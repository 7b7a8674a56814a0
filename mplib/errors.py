"""One error hierarchy for mplib, planner and sim.

Errors caused by a bad value also derive from :class:`ValueError`, so callers that
already catch ``ValueError`` keep working. The CLI turns every :class:`MplibError`
into a one-line message and exit code 2.
"""

from __future__ import annotations

__all__ = [
    "MplibError",
    "DataError",
    "ParameterError",
    "LibraryFileError",
    "NotFittedError",
]


class MplibError(Exception):
    """Base class of every error raised on purpose by this project."""


class DataError(MplibError, ValueError):
    """A trajectory log is malformed.

    The message always names the file and, where it applies, the row (1-based, the
    header being row 1) or the field.
    """

    def __init__(self, message: str, *, path: str | None = None, row: int | None = None,
                 field: str | None = None) -> None:
        where = []
        if path is not None:
            where.append(str(path))
        if row is not None:
            where.append(f"row {row}")
        if field is not None:
            where.append(f"field '{field}'")
        prefix = ", ".join(where)
        super().__init__(f"{prefix}: {message}" if prefix else message)
        self.path = path
        self.row = row
        self.field = field


class ParameterError(MplibError, ValueError):
    """A parameter has an invalid value; the message says what was expected and what came."""


class LibraryFileError(MplibError, ValueError):
    """A motion-primitive library file is missing, corrupted, truncated or of another version."""


class NotFittedError(MplibError, AttributeError):
    """An estimator was used before ``fit``."""
