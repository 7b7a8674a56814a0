"""Where per-partition work runs: the map-reduce protocol of learning, and its in-process implementation.

Learning at fleet scale maps the per-track work over partitions of the logs and reduces it for the M-step.
The work that stays with a partition (its tracks and their candidate-segment statistics) is *placed* once,
and every EM iteration *maps* a function over the placed state with the current model as argument, then
reduces the (small) results where the M-step runs.

:class:`Mapper` is that protocol. :class:`LocalMapper` runs everything in this process, in order: it is the
default, and the reference that a distributed mapper (a Dask cluster, :mod:`mplib._distributed`) must
reproduce within floating-point tolerance.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, Protocol, TypeVar

__all__ = ["Mapper", "LocalMapper"]

T = TypeVar("T")
R = TypeVar("R")


class Mapper(Protocol):
    """Runs functions over partitions of the data, where the partitions live."""

    def place(self, fn: Callable[[T], Any], items: Sequence[T]) -> list[Any]:
        """Run ``fn(item)`` for every item where it will stay; return one handle per item, in order."""
        ...

    def map(self, fn: Callable[..., R], handles: Sequence[Any], *args: Any) -> list[R]:
        """Run ``fn(state, *args)`` on the state behind every handle; return the results here, in order."""
        ...


class LocalMapper:
    """The in-process :class:`Mapper`: handles are the states themselves, work runs in order."""

    def place(self, fn: Callable[[T], Any], items: Sequence[T]) -> list[Any]:
        """Return ``[fn(item) for item in items]``."""
        return [fn(item) for item in items]

    def map(self, fn: Callable[..., R], handles: Sequence[Any], *args: Any) -> list[R]:
        """Return ``[fn(h, *args) for h in handles]``."""
        return [fn(h, *args) for h in handles]
