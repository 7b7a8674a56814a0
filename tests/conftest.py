"""Shared fixtures: the bundled logs (loaded once), a writer for small CSV logs, and hand-built highway scenes."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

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


# --- hand-built scenes on a highway-fast-v0 road (planner and shield regression scenes) ------------------------
IDM = (6.0, 3.0, -5.0, 10.0, 1.5, 4.0)  # highway-env IDMVehicle parameters


@pytest.fixture(scope="module")
def base_state() -> Iterator[Any]:
    """A ``WorldState`` of highway-fast-v0 after ``reset(seed=0)``: the road that :func:`scene` places cars on."""
    import gymnasium as gym
    import highway_env  # noqa: F401  (registers the envs)

    from planner import WorldState

    env = gym.make("highway-fast-v0")
    env.reset(seed=0)
    yield WorldState.from_env(env)
    env.close()


def road_network(env_id: str, seed: int = 0) -> Any:
    """The road network of a highway-env scenario after ``reset(seed)`` (the env itself is closed)."""
    import gymnasium as gym

    env = gym.make(env_id)
    env.reset(seed=seed)
    network = env.unwrapped.road.network
    env.close()
    return network


def car(x: float, lane: int, v: float, target_speed: float | None = None, lanes: tuple[str, str] = ("0", "1")
        ) -> Any:
    """An IDM ``OtherVehicle`` at ``x`` [m] on the centre of lane ``lane`` (4 m lanes), heading along the road."""
    from planner._world import OtherVehicle

    index = (lanes[0], lanes[1], lane)
    return OtherVehicle(state=np.array([x, 4.0 * lane, 0.0, v]), length=5.0, width=2.0, lane_index=index,
                        target_lane_index=index, route=None, target_speed=v if target_speed is None else target_speed,
                        idm=IDM)


def scene(base: Any, ego: tuple[float, float, float, float], others: list[Any]) -> Any:
    """``base`` with the ego at ``ego`` ``(x, y, θ, v)`` and exactly the road users ``others`` (no route)."""
    lane = base.road.network.get_closest_lane_index(np.array(ego[:2]), ego[2])
    return dataclasses.replace(base, ego=np.array(ego, dtype=np.float64), others=others,
                               ego_lane_index=(str(lane[0]), str(lane[1]), int(lane[2])), route=None)
