"""Shared fixtures: the bundled logs (loaded once) and a writer for small CSV logs."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import pytest

from mplib._logs import COLUMNS, LoadReport, Track, load_logs

HEADER = ",".join(COLUMNS)


@pytest.fixture(scope="session")
def bundled() -> tuple[list[Track], LoadReport]:
    """``load_logs()`` on the bundled data (NGSIM dev set + comma2k19 minute)."""
    return load_logs()


def valid_rows(n_tracks: int = 2, n: int = 30, dt: float = 0.1) -> list[str]:
    """Data lines (no header) of a small valid log: straight drives at 10 m/s."""
    lines = []
    for k in range(n_tracks):
        for i in range(n):
            t = i * dt
            lines.append(f"LOC,S1,{k},{t:.3f},{10.0 * t:.3f},{3.5 * k:.3f},0.0100,10.000")
    return lines


@pytest.fixture
def write_csv(tmp_path: Path) -> Callable[..., Path]:
    """Write ``lines`` (data rows, header added unless ``header=None``) to a CSV in tmp_path."""
    counter = iter(range(10_000))

    def _write(lines: Sequence[str], header: str | None = HEADER, name: str | None = None) -> Path:
        path = tmp_path / (name or f"log{next(counter)}.csv")
        text = "\n".join(([header] if header is not None else []) + list(lines)) + "\n"
        path.write_text(text)
        return path

    return _write


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)
