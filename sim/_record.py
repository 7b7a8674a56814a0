"""Record highway-env episodes as vehicle logs in the project's CSV schema.

Every vehicle on the road (the IDM/MOBIL traffic and the ego) becomes one track:
``location`` is the env id, ``scenario`` is ``f"seed{seed}_ep{k}"`` (episode ``k`` is reset with
seed ``seed + k``), ``track_id`` is the vehicle's index in order of appearance (the
``road.vehicles`` order after reset, then vehicles spawned later, e.g. at the intersection).
Samples are taken at ``sample_rate_hz`` [Hz], starting at ``t = 0`` [s]; the heading (course
angle counter-clockwise from +x) is wrapped to (−π, π]; speed is clipped at 0 (highway-env lets a
braking vehicle's speed dip below zero for a frame).

Sampling needs whole frames: when the env's ``simulation_frequency`` is not a multiple of the
sample rate it is raised to the next multiple (highway-fast-v0: 5 → 10 Hz, highway-v0: 15 → 20 Hz)
unless the caller's ``config`` sets it. The chosen frequency is reported by
:func:`record_episodes`.

The ego drives like the traffic by default (``ego="idm"``: replaced after reset by an
``IDMVehicle`` at the same state and on the same route), or keeps highway-env's own ego holding
the IDLE action (``ego="idle"``). An episode ends at the env's own termination (ego crash, merge
end, intersection arrival) or after ``duration_s`` [s] (default: the env's ``config["duration"]``).

Optional sensor-like noise (:class:`SensorNoise`) adds independent Gaussian errors to position,
heading and speed, from its own generator seeded by ``seed``.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass, field
from os import PathLike
from typing import Any, Literal

import numpy as np

from mplib import wrap_angle
from mplib.errors import ParameterError

__all__ = ["SensorNoise", "RecordResult", "record_episodes", "record_log"]

EgoBehaviour = Literal["idm", "idle"]


@dataclass(frozen=True)
class SensorNoise:
    """Standard deviations of additive Gaussian measurement noise.

    Parameters
    ----------
    position_std : float
        On each of x and y [m].
    heading_std : float
        On the heading [rad].
    speed_std : float
        On the speed [m/s] (the result is clipped at 0).
    """

    position_std: float = 0.1  # [m]
    heading_std: float = 0.01  # [rad]
    speed_std: float = 0.1  # [m/s]

    def __post_init__(self) -> None:
        for name in ("position_std", "heading_std", "speed_std"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value >= 0):
                raise ParameterError(
                    f"The '{name}' parameter of SensorNoise must be a finite float >= 0. Got {value!r} instead."
                )


@dataclass
class RecordResult:
    """Tracks of recorded episodes and how they were made.

    Attributes
    ----------
    tracks : list of mplib._logs.Track
        One per vehicle and episode (vehicles seen in fewer than 2 samples are dropped).
    simulation_frequency : int
        Simulation frequency used [Hz].
    sample_rate_hz : float
        Sample rate of the tracks [Hz].
    episodes : list of dict
        Per episode: ``scenario``, ``seed``, ``duration_s``, ``n_vehicles``, ``ego_crashed``.
    """

    tracks: list[Any]
    simulation_frequency: int
    sample_rate_hz: float
    episodes: list[dict[str, Any]] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        """JSON-able summary (without the samples)."""
        return {
            "n_tracks": len(self.tracks),
            "n_samples": int(sum(tr.n for tr in self.tracks)),
            "simulation_frequency": self.simulation_frequency,
            "sample_rate_hz": self.sample_rate_hz,
            "episodes": self.episodes,
        }


def _check_args(env_id: Any, episodes: Any, seed: Any, duration_s: Any, sample_rate_hz: Any, ego: Any) -> None:
    if not isinstance(env_id, str):
        raise ParameterError(f"The 'env_id' must be a highway-env id string. Got {env_id!r} instead.")
    if not isinstance(episodes, int) or isinstance(episodes, bool) or not 1 <= episodes <= 100_000:
        raise ParameterError(f"The 'episodes' parameter must be an int in [1, 100000]. Got {episodes!r} instead.")
    if not isinstance(seed, int) or isinstance(seed, bool) or seed < 0:
        raise ParameterError(f"The 'seed' parameter must be an int >= 0. Got {seed!r} instead.")
    if duration_s is not None and not (isinstance(duration_s, int | float) and math.isfinite(duration_s)
                                       and duration_s > 0):
        raise ParameterError(f"The 'duration_s' parameter must be a positive float [s]. Got {duration_s!r} instead.")
    if not (isinstance(sample_rate_hz, int | float) and math.isfinite(sample_rate_hz) and 0 < sample_rate_hz <= 100):
        raise ParameterError(
            f"The 'sample_rate_hz' parameter must be a float in (0, 100] [Hz]. Got {sample_rate_hz!r} instead."
        )
    if ego not in ("idm", "idle"):
        raise ParameterError(f"The 'ego' parameter must be 'idm' or 'idle'. Got {ego!r} instead.")


def _frames_per_sample(sim_hz: int, rate_hz: float) -> int | None:
    ratio = sim_hz / rate_hz
    k = int(round(ratio))
    return k if k >= 1 and abs(ratio - k) < 1e-9 else None


def _choose_frequency(default_hz: int, rate_hz: float) -> int:
    mult = int(math.ceil(default_hz / rate_hz - 1e-9))
    for m in range(max(mult, 1), max(mult, 1) + 1000):
        hz = m * rate_hz
        if abs(hz - round(hz)) < 1e-9:
            return int(round(hz))
    raise ParameterError(f"No whole simulation frequency is a multiple of the sample rate {rate_hz} Hz.")


def record_episodes(
    env_id: str,
    episodes: int = 1,
    seed: int = 0,
    *,
    duration_s: float | None = None,
    sample_rate_hz: float = 10.0,
    noise: SensorNoise | None = None,
    config: dict[str, Any] | None = None,
    ego: EgoBehaviour = "idm",
    progress: bool = False,
) -> RecordResult:
    """Simulate highway-env episodes and return every vehicle's track.

    Parameters
    ----------
    env_id : str
        highway-env id, e.g. ``"highway-fast-v0"``.
    episodes : int
        Number of episodes; episode ``k`` is reset with seed ``seed + k``.
    seed : int
        Base seed (traffic and noise).
    duration_s : float, optional
        Longest episode length [s]; default the env's ``config["duration"]``.
    sample_rate_hz : float
        Sample rate of the tracks [Hz].
    noise : SensorNoise, optional
        Measurement noise added to the samples; ``None`` records exact states.
    config : dict, optional
        highway-env configuration overrides.
    ego : {"idm", "idle"}
        How the ego drives (see the module docstring).
    progress : bool
        Show a tqdm bar on stderr.

    Returns
    -------
    RecordResult
        The tracks and a summary.

    Raises
    ------
    ParameterError
        For an unknown env id or invalid arguments.
    """
    from highway_env.vehicle.behavior import IDMVehicle

    from mplib._logs import make_track
    from sim._driver import make_highway_env

    _check_args(env_id, episodes, seed, duration_s, sample_rate_hz, ego)
    cfg = dict(config or {})
    env = make_highway_env(env_id, config=cfg or None)
    try:
        default_hz = int(_config(env)["simulation_frequency"])
        if "simulation_frequency" not in cfg and _frames_per_sample(default_hz, sample_rate_hz) is None:
            env.close()
            cfg["simulation_frequency"] = _choose_frequency(default_hz, sample_rate_hz)
            env = make_highway_env(env_id, config=cfg)
        sim_hz = int(_config(env)["simulation_frequency"])
        frames_per_sample = _frames_per_sample(sim_hz, sample_rate_hz)
        if frames_per_sample is None:
            raise ParameterError(
                f"The sample rate {sample_rate_hz} Hz must divide the simulation frequency {sim_hz} Hz."
            )
        noise_rng = np.random.default_rng([seed, 7919])
        result = RecordResult(tracks=[], simulation_frequency=sim_hz, sample_rate_hz=float(sample_rate_hz))
        iterator: Any = range(episodes)
        if progress:
            from tqdm import tqdm

            iterator = tqdm(iterator, desc=f"record {env_id}", unit="episode", file=sys.stderr,
                            disable=not sys.stderr.isatty())
        for k in iterator:
            tracks, summary = _record_one(env, env_id, seed, k, duration_s, frames_per_sample, ego, noise,
                                          noise_rng, IDMVehicle, make_track)
            result.tracks.extend(tracks)
            result.episodes.append(summary)
        return result
    finally:
        env.close()


def _config(env: Any) -> dict[str, Any]:
    return dict(env.unwrapped.config)


def _record_one(env: Any, env_id: str, seed: int, k: int, duration_s: float | None, frames_per_sample: int,
                ego: str, noise: SensorNoise | None, noise_rng: np.random.Generator, idm_class: Any,
                make_track: Any) -> tuple[list[Any], dict[str, Any]]:
    from sim._driver import restore_traffic_defaults

    restore_traffic_defaults(env.unwrapped)
    env.reset(seed=seed + k)
    base = env.unwrapped
    if ego == "idm":
        from sim._driver import install_ego

        old = base.vehicle
        new = idm_class.create_from(old)
        route = getattr(old, "route", None)
        if route:
            new.route = list(route)
        new.color = getattr(old, "color", None)
        install_ego(base, old, new)
    sim_hz = int(base.config["simulation_frequency"])
    dt = 1.0 / sim_hz
    limit = float(base.config.get("duration", 40.0) if duration_s is None else duration_s)
    n_frames = int(math.floor(limit * sim_hz + 1e-9))
    per_policy = max(1, sim_hz // int(base.config["policy_frequency"]))
    ids: dict[int, int] = {}
    samples: dict[int, list[tuple[float, float, float, float, float]]] = {}
    idle = None
    if ego == "idle":
        idle = base.action_type.actions_indexes["IDLE"] if hasattr(base.action_type, "actions_indexes") else None

    def sample(frame: int) -> None:
        t = frame * dt
        for v in base.road.vehicles:
            key = id(v)
            if key not in ids:
                ids[key] = len(ids)
                samples[ids[key]] = []
            samples[ids[key]].append((t, float(v.position[0]), float(v.position[1]), float(v.heading),
                                      float(v.speed)))

    keep: list[Any] = list(base.road.vehicles)  # keep ids unique while vehicles leave the road
    sample(0)
    frame = 0
    while frame < n_frames:
        if ego == "idle" and idle is not None and frame % per_policy == 0:
            base.action_type.act(idle)
        base.road.act()
        base.road.step(dt)
        frame += 1
        base.steps = frame
        base.time = frame * dt
        if frame % per_policy == 0 and callable(getattr(base, "_spawn_vehicle", None)) \
                and callable(getattr(base, "_clear_vehicles", None)) and "spawn_probability" in base.config:
            base._clear_vehicles()
            base._spawn_vehicle(spawn_probability=base.config["spawn_probability"])
        keep.extend(v for v in base.road.vehicles if id(v) not in ids)
        if frame % frames_per_sample == 0:
            sample(frame)
        if base._is_terminated():
            break
    scenario = f"seed{seed}_ep{k}"
    tracks = []
    for track_id, rows in samples.items():
        if len(rows) < 2:
            continue
        arr = np.asarray(rows, dtype=np.float64)
        x, y, heading, speed = arr[:, 1], arr[:, 2], arr[:, 3], np.maximum(arr[:, 4], 0.0)
        if noise is not None:
            n = arr.shape[0]
            x = x + noise_rng.normal(0.0, noise.position_std, n)
            y = y + noise_rng.normal(0.0, noise.position_std, n)
            heading = heading + noise_rng.normal(0.0, noise.heading_std, n)
            speed = np.maximum(speed + noise_rng.normal(0.0, noise.speed_std, n), 0.0)
        tracks.append(make_track(env_id, scenario, str(track_id), arr[:, 0], x, y, wrap_angle(heading), speed,
                                 source=f"sim:{env_id}"))
    summary = {
        "scenario": scenario,
        "seed": seed + k,
        "duration_s": frame * dt,
        "n_vehicles": len(ids),
        "ego_crashed": bool(base.vehicle.crashed),
    }
    del keep
    return tracks, summary


def record_log(path: str | PathLike[str], env_id: str, episodes: int = 1, seed: int = 0,
               **kwargs: Any) -> RecordResult:
    """Record episodes (see :func:`record_episodes`) and write them with :func:`mplib._logs.write_log`.

    Parameters
    ----------
    path : str or path-like
        Output log (``.csv`` or ``.csv.gz``).
    env_id, episodes, seed, **kwargs
        As in :func:`record_episodes`.

    Returns
    -------
    RecordResult
        What was written.
    """
    from mplib._logs import write_log

    result = record_episodes(env_id, episodes, seed, **kwargs)
    write_log(path, result.tracks)
    return result
