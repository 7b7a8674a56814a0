"""Closed-loop evaluation of planners in highway-env.

One episode: ``TrajectoryDriver.reset(seed)``, then repeatedly snapshot the scene
(:meth:`TrajectoryDriver.world_state`), plan, and follow the plan for the replanning period, until highway-env
terminates (crash, merge's end of road, intersection's arrival) or the scenario's time limit passes
(:func:`time_limit`: highway-env's ``duration`` where the env has one, else the cap of :mod:`sim._scenarios`).
``env_config`` passes highway-env configuration overrides (``vehicles_density``, ``lanes_count``, ...). Policies:

- ``"primitives"``: :class:`PrimitivePlanner` with the given library, replanning every
  ``replan_period_s``;
- ``"idle"``: :class:`IdlePlanner` (constant speed in lane), same period;
- ``"idm"``: :class:`IDMPlanner` (highway-env's IDM/MOBIL drives the ego), replanning every frame.

Metrics (the returned dictionary; time series are resampled to 0.1 s, the logs' step, before any
derivative, and derivatives use the same Savitzky–Golay filter, 1.1 s window, as for the human logs):

- ``collision_rate``, ``offroad_rate``: fraction of episodes with a crash / with the ego's centre off the
  road after some frame; ``collision_ego_caused_rate`` and ``collision_other_rate`` split the crashes by the
  rule of :func:`_crash_report` (other-caused: the partner ran into the ego from behind, or had already crashed
  with another road user; everything else counts against the ego), and each crashed episode's ``crash``
  describes the partner and the geometry;
- ``success_rate``: fraction of episodes that reached the time limit or ended by highway-env's own termination
  without a crash and without leaving the road (the definitions per scenario are in :mod:`sim._scenarios`);
  ``arrived_rate`` (scenarios with a destination: intersection-v0, exit-v0): reached it;
- ``acc_p95``, ``acc_max``: 95th percentile and maximum of |Δv / Δt| between consecutive simulation frames
  [m/s²] (crash frame excluded): the ego's longitudinal acceleration as the simulator executes it;
- ``plan_cpu_ms_p50``, ``plan_cpu_ms_p99``: CPU time of snapshot + ``plan()`` per decision [ms];
- ``mean_speed_mps``: time-average ego speed over all frames; ``distance_m``: mean distance per episode;
- ``lane_changes``: mean number of changes of the ego's lane id within a road per episode;
- ``plan_ms_p50``, ``plan_ms_p99``: wall time of snapshot + ``plan()`` per decision [ms];
- ``jerk_p95`` [m/s³], ``lat_acc_p95`` [m/s²]: 95th percentiles of |jerk| and |v ω|;
- ``min_ttc_s_p5``: 5th percentile over decisions of the smallest time-to-collision to a road user in
  the ego's path (ahead and closing), capped at 100 s;
- ``human_likeness``: mean over (lateral acceleration, jerk, acceleration = speed change per second) of
  the 1-D Wasserstein distance between the ego's samples and the bundled NGSIM logs' samples, each
  divided by the human standard deviation. 0 is human-like; lower is more human.
"""

from __future__ import annotations

import functools
import math
import statistics
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.signal import savgol_filter
from scipy.stats import wasserstein_distance

from mplib import MotionPrimitiveLibrary, wrap_angle
from mplib.errors import ParameterError
from planner import IdlePlanner, IDMPlanner, Planner, PlannerConfig, PrimitivePlanner, WorldState
from sim._scenarios import ENVS, POLICIES, scenario

__all__ = ["evaluate", "EpisodeRunner", "EpisodeResult", "summarize", "TIMING_KEYS", "ENVS", "POLICIES",
           "comfort_samples", "human_samples", "human_likeness", "make_policy"]

FloatArray = NDArray[np.float64]

#: per-episode metrics that are wall-clock times: the only ones that differ between two runs of one seed.
TIMING_KEYS: tuple[str, ...] = ("plan_ms_p50", "plan_ms_p99", "plan_cpu_ms_p50", "plan_cpu_ms_p99")
RESAMPLE_DT = 0.1  # [s] common step of ego and human time series
_SG_WINDOW = 11  # samples (1.1 s at 0.1 s)
BACKING_MPS = 0.05  # [m/s] an ego slower than minus this is backing: a road user it meets behind is its doing
TTC_CAP = 100.0  # [s]


def comfort_samples(t: FloatArray, theta: FloatArray, v: FloatArray) -> dict[str, FloatArray]:
    """Lateral acceleration, jerk and acceleration samples of one time series.

    Parameters
    ----------
    t : ndarray of shape (n,)
        Increasing times [s].
    theta : ndarray of shape (n,)
        Heading, unwrapped [rad].
    v : ndarray of shape (n,)
        Speed [m/s].

    Returns
    -------
    dict
        ``lat_acc`` [m/s²], ``jerk`` [m/s³], ``acc`` [m/s²], each of shape (m,), on a 0.1 s grid
        (empty when the series is shorter than the filter window).
    """
    empty = {"lat_acc": np.zeros(0), "jerk": np.zeros(0), "acc": np.zeros(0)}
    if t.shape[0] < 2 or t[-1] - t[0] < (_SG_WINDOW - 1) * RESAMPLE_DT:
        return empty
    grid = np.arange(t[0], t[-1] + 1e-9, RESAMPLE_DT)
    th = np.interp(grid, t, np.unwrap(theta))
    vv = np.interp(grid, t, v)
    omega = savgol_filter(th, _SG_WINDOW, 2, deriv=1, delta=RESAMPLE_DT)
    acc = savgol_filter(vv, _SG_WINDOW, 2, deriv=1, delta=RESAMPLE_DT)
    jerk = savgol_filter(vv, _SG_WINDOW, 3, deriv=2, delta=RESAMPLE_DT)
    return {"lat_acc": vv * omega, "jerk": jerk, "acc": acc}


@functools.lru_cache(maxsize=1)
def human_samples() -> dict[str, FloatArray]:
    """Comfort samples of every NGSIM track of the bundled logs (cached).

    Returns
    -------
    dict
        Same keys as :func:`comfort_samples`, concatenated over tracks.
    """
    from mplib._logs import load_logs

    tracks, _ = load_logs()
    parts: dict[str, list[FloatArray]] = {"lat_acc": [], "jerk": [], "acc": []}
    for tr in tracks:
        if not tr.location.startswith("USA_"):
            continue
        s = comfort_samples(np.asarray(tr.t), np.asarray(tr.heading), np.asarray(tr.speed))
        for k in parts:
            parts[k].append(s[k])
    return {k: np.concatenate(v) if v else np.zeros(0) for k, v in parts.items()}


def human_likeness(samples: dict[str, FloatArray]) -> float | None:
    """Mean normalised Wasserstein-1 distance of comfort samples to the human logs.

    Parameters
    ----------
    samples : dict
        ``lat_acc``, ``jerk``, ``acc`` arrays (see :func:`comfort_samples`).

    Returns
    -------
    float or None
        Mean over the three of W1(ego, human) / std(human); None without samples.
    """
    human = human_samples()
    dists = []
    for key in ("lat_acc", "jerk", "acc"):
        ego, hum = samples[key], human[key]
        if ego.size == 0 or hum.size == 0:
            return None
        dists.append(float(wasserstein_distance(ego, hum)) / max(float(np.std(hum)), 1e-9))
    return float(np.mean(dists))


def make_policy(policy: str, library: MotionPrimitiveLibrary | None, config: PlannerConfig) -> Planner:
    """Instantiate a policy by name (see :data:`POLICIES`).

    Parameters
    ----------
    policy : str
        ``"primitives"``, ``"idm"`` or ``"idle"``.
    library : MotionPrimitiveLibrary or None
        Needed for ``"primitives"``.
    config : PlannerConfig
        Planner configuration.

    Returns
    -------
    Planner

    Raises
    ------
    ParameterError
        For an unknown policy or a missing library.
    """
    if policy == "primitives":
        if library is None:
            raise ParameterError("The 'primitives' policy needs a library. Got None instead.")
        return PrimitivePlanner(library, config)
    if policy == "idle":
        return IdlePlanner(config)
    if policy == "idm":
        return IDMPlanner()
    raise ParameterError(f"The 'policy' parameter of evaluate must be one of {POLICIES}. Got {policy!r} instead.")


def _min_ttc(state: WorldState) -> float:
    """Smallest TTC to a road user ahead in the ego's path and closing in [s] (capped)."""
    x, y, th, v = (float(c) for c in state.ego)
    c, s = math.cos(th), math.sin(th)
    best = TTC_CAP
    for o in state.others:
        dx, dy = float(o.state[0]) - x, float(o.state[1]) - y
        lon, lat = dx * c + dy * s, -dx * s + dy * c
        if lon <= 0 or abs(lat) > 0.5 * (state.ego_width + o.width):
            continue
        gap = lon - 0.5 * (state.ego_length + o.length)
        closing = v - float(o.state[3]) * math.cos(float(o.state[2]) - th)
        if closing > 1e-6:
            best = min(best, max(gap, 0.0) / closing)
    return best


def _percentile(values: list[float] | FloatArray, q: float) -> float | None:
    arr = np.asarray(values, dtype=float)
    return float(np.percentile(arr, q)) if arr.size else None


def time_limit(env_id: str, env_config: dict[str, Any]) -> float:
    """Episode time limit [s]: highway-env's ``duration`` where the env has one, else the scenario's cap.

    Parameters
    ----------
    env_id : str
        One of :data:`ENVS`.
    env_config : dict
        The env's resolved configuration (a ``duration`` override counts where the env reads it).

    Returns
    -------
    float
    """
    sc = scenario(env_id)
    dur = env_config.get("duration")
    if sc.uses_duration and isinstance(dur, int | float) and math.isfinite(float(dur)) and dur > 0:
        return float(dur)
    return float(sc.time_limit_s)


def _arrived(driver: Any, env_id: str) -> bool | None:
    """Whether the ego reached its destination (None for scenarios without one)."""
    if not scenario(env_id).has_destination:
        return None
    env = driver.unwrapped
    if env_id == "exit-v0":
        lane = tuple(driver.ego.lane_index)
        return bool(lane == ("1", "2", int(env.config["lanes_count"])) or lane[:2] == ("2", "exit"))
    if hasattr(env, "has_arrived"):
        return bool(env.has_arrived(driver.ego))
    return None


def _crash_report(driver: Any, crashed_before: set[int] | None = None) -> dict[str, Any]:
    """Describe the ego's collision and decide who caused it.

    Rule: the partner is the crashed road user nearest to the ego. The collision is *other-caused* when the
    partner drives within 60° of the ego's heading and its centre is behind the ego's centre in the ego's
    frame (it ran into the ego from behind, while the ego was not backing: a backing ego that meets a road user
    behind it caused that), or when the partner had already crashed with another road user at
    the previous decision (``crashed_before``: the ego ran into the wreck of a collision between others, which
    stops far harder than any vehicle brakes), and *ego-caused* otherwise (the ego ran into a road user ahead,
    cut into one, or met crossing traffic), a conservative rule: side and junction collisions count against
    the ego.
    """
    ego = driver.ego
    x, y, th, v = (float(c) for c in ego.state())
    c, s = math.cos(th), math.sin(th)
    best: tuple[float, Any] | None = None
    for o in list(driver.road.vehicles) + list(driver.road.objects):
        if o is ego or not getattr(o, "crashed", False):
            continue
        d = float(np.hypot(o.position[0] - x, o.position[1] - y))
        if best is None or d < best[0]:
            best = (d, o)
    if best is None:
        return {"ego_caused": True, "partner": None}
    o = best[1]
    dx, dy = float(o.position[0]) - x, float(o.position[1]) - y
    lon, lat = dx * c + dy * s, -dx * s + dy * c
    rel = float(wrap_angle(float(o.heading) - th))
    behind = lon < 0.0 and abs(rel) < math.pi / 3 and v >= -BACKING_MPS
    wreck = crashed_before is not None and id(o) in crashed_before
    return {"ego_caused": not (behind or wreck), "partner_crashed_before": wreck,
            "partner": type(o).__name__, "lon_m": lon, "lat_m": lat,
            "rel_heading_rad": rel, "ego_speed_mps": v, "partner_speed_mps": float(getattr(o, "speed", 0.0)),
            "ego_lane": [str(q) for q in ego.lane_index], "time_s": float(driver.time),
            "partner_lane": [str(q) for q in getattr(o, "lane_index", None) or ()]}


@dataclass
class EpisodeResult:
    """The outcome of one closed-loop episode (see :class:`EpisodeRunner`).

    Attributes
    ----------
    metrics : dict
        JSON-able per-episode metrics: ``seed``, ``crashed``, ``offroad``, ``success``, ``arrived``,
        ``duration_s``, ``distance_m``, ``mean_speed_mps``, ``lane_changes``, ``emergency_plans``, ``decisions``,
        ``plan_ms_p50``, ``plan_ms_p99``, ``jerk_p95``, ``lat_acc_p95``, ``min_ttc_s_p5``, ``human_likeness``.
    plan_ms : list of float
        Wall time of every decision [ms].
    ttc : list of float
        Smallest time-to-collision at every decision [s].
    samples : dict of str to ndarray
        Comfort samples (:func:`comfort_samples`) of the episode.
    speed_integral : float
        Integral of the ego speed over the episode [m].
    frames : list of ndarray
        Rendered frames (only when the runner records video).
    plan_cpu_ms : list of float
        CPU time of every decision [ms] (``time.process_time``).
    acc : ndarray
        |Δv / Δt| of the ego between consecutive simulation frames [m/s²] (crash frame excluded).
    """

    metrics: dict[str, Any]
    plan_ms: list[float]
    ttc: list[float]
    samples: dict[str, FloatArray]
    speed_integral: float
    frames: list[NDArray[np.uint8]] = field(default_factory=list)
    plan_cpu_ms: list[float] = field(default_factory=list)
    acc: FloatArray = field(default_factory=lambda: np.zeros(0))


class EpisodeRunner:
    """Run seeded closed-loop episodes of one policy in one scenario, reusing the env and the planner.

    Parameters
    ----------
    env_id : str
        One of :data:`ENVS`.
    policy : str
        One of :data:`POLICIES`.
    library : MotionPrimitiveLibrary, optional
        The primitives (``"primitives"`` policy only).
    config : PlannerConfig, optional
        Planner configuration (defaults to ``PlannerConfig.for_env(env_id)``).
    max_episode_s : float, optional
        Extra cap on the episode length [s]; by default the scenario's time limit (:func:`time_limit`).
    mode : {"kinematic", "dynamic"}
        How the ego follows plans (see :class:`sim.TrajectoryDriver`).
    render : bool
        Render frames (for :meth:`run` with ``record=True``).
    env_config : dict, optional
        highway-env configuration overrides (``vehicles_density``, ``lanes_count``, ``duration``, ...).
    """

    def __init__(self, env_id: str, policy: str, library: MotionPrimitiveLibrary | None = None, *,
                 config: PlannerConfig | None = None, max_episode_s: float | None = None, mode: str = "kinematic",
                 render: bool = False, env_config: dict[str, Any] | None = None) -> None:
        from sim._driver import TrajectoryDriver

        if env_id not in ENVS:
            raise ParameterError(f"The 'env_id' parameter of evaluate must be one of {ENVS}. "
                                 f"Got {env_id!r} instead.")
        self.env_id = env_id
        self.policy = policy
        self.config = config if config is not None else PlannerConfig.for_env(env_id)
        self.planner = make_policy(policy, library, self.config)
        if render:
            from sim._video import ensure_headless

            ensure_headless()
        self.env_config = dict(env_config) if env_config else None
        self.driver = TrajectoryDriver(env_id, mode=mode,  # type: ignore[arg-type]
                                       render_mode="rgb_array" if render else None, config=self.env_config)
        self.period = self.driver.dt_sim if policy == "idm" else self.config.replan_period_s
        self.limit = time_limit(env_id, self.driver.config)
        if max_episode_s is not None:
            self.limit = min(self.limit, float(max_episode_s))

    def close(self) -> None:
        """Close the env."""
        self.driver.close()

    def run(self, seed: int, *, record: bool = False) -> EpisodeResult:
        """Run one episode from ``reset(seed)``; returns its :class:`EpisodeResult`."""
        driver, planner = self.driver, self.planner
        driver.reset(seed=seed)
        planner.reset()
        rows: list[FloatArray] = []
        frames: list[NDArray[np.uint8]] = []
        plan_ms: list[float] = []
        plan_cpu_ms: list[float] = []
        ttcs: list[float] = []
        crashed = offroad = False
        ended = False
        lane_changes = 0
        last_lane = tuple(driver.ego.lane_index)
        n_emergency = 0
        crashed_before: set[int] = set()
        while driver.time < self.limit - 1e-9:
            crashed_before = {id(v) for v in driver.road.vehicles if v is not driver.ego and v.crashed}
            t0, c0 = time.perf_counter(), time.process_time()
            state = driver.world_state()
            traj = planner.plan(state)
            plan_ms.append((time.perf_counter() - t0) * 1e3)
            plan_cpu_ms.append((time.process_time() - c0) * 1e3)
            ttcs.append(_min_ttc(state))
            if isinstance(planner, PrimitivePlanner) and planner.info.emergency:
                n_emergency += 1
            res = driver.follow(traj, self.period, record_frames=record)
            if record and res.frames:
                frames.extend(res.frames)
            rows.append(res.executed if not rows else res.executed[1:])
            crashed |= res.crashed
            offroad |= res.offroad
            lane = tuple(driver.ego.lane_index)
            if lane[:2] == last_lane[:2] and lane[2] != last_lane[2]:
                lane_changes += 1
            last_lane = lane
            if res.crashed or res.terminated or res.truncated:
                ended = res.terminated or res.truncated
                break
        reached_limit = driver.time >= self.limit - 1e-9
        crash = _crash_report(driver, crashed_before) if crashed else None
        ex = np.concatenate(rows)
        dur = float(ex[-1, 0] - ex[0, 0])
        dist = float(np.sum(np.hypot(np.diff(ex[:, 1]), np.diff(ex[:, 2]))))
        # time-average speed (trapezoid), crash frames included
        speed_integral = float(np.sum(0.5 * (ex[1:, 4] + ex[:-1, 4]) * np.diff(ex[:, 0]))) if ex.shape[0] > 1 \
            else 0.0
        ok = ex if not crashed else ex[:-1]
        samples = comfort_samples(ok[:, 0], ok[:, 3], ok[:, 4])
        arrived = _arrived(driver, self.env_id)
        acc = np.abs(np.diff(ok[:, 4]) / np.diff(ok[:, 0])) if ok.shape[0] > 1 else np.zeros(0)
        metrics = {"seed": seed, "crashed": bool(crashed), "offroad": bool(offroad),
                   "collision_ego_caused": bool(crash is not None and crash["ego_caused"]),
                   "collision_other": bool(crash is not None and not crash["ego_caused"]), "crash": crash,
                   "success": bool((ended or reached_limit) and not crashed and not offroad),
                   "arrived": arrived, "duration_s": dur,
                   "acc_p95": _percentile(acc, 95), "acc_max": float(acc.max()) if acc.size else None,
                   "distance_m": dist, "mean_speed_mps": dist / dur if dur > 0 else 0.0,
                   "lane_changes": lane_changes, "emergency_plans": n_emergency, "decisions": len(plan_ms),
                   "plan_ms_p50": _percentile(plan_ms, 50), "plan_ms_p99": _percentile(plan_ms, 99),
                   "plan_cpu_ms_p50": _percentile(plan_cpu_ms, 50), "plan_cpu_ms_p99": _percentile(plan_cpu_ms, 99),
                   "jerk_p95": _percentile(np.abs(samples["jerk"]), 95),
                   "lat_acc_p95": _percentile(np.abs(samples["lat_acc"]), 95),
                   "min_ttc_s_p5": _percentile(ttcs, 5), "human_likeness": human_likeness(samples)}
        return EpisodeResult(metrics, plan_ms, ttcs, samples, speed_integral if dur > 0 else 0.0, frames,
                             plan_cpu_ms=plan_cpu_ms, acc=acc)


def summarize(env_id: str, policy: str, seed: int, results: list[EpisodeResult], *, period: float,
              config: PlannerConfig | None, keep_samples: bool = False,
              env_config: dict[str, Any] | None = None, time_limit_s: float | None = None) -> dict[str, Any]:
    """Pool episodes into the summary of :func:`evaluate` (see the module docstring for the metrics)."""
    per_episode = [r.metrics for r in results]
    n = len(per_episode)
    plan_ms = [v for r in results for v in r.plan_ms]
    plan_cpu = [v for r in results for v in r.plan_cpu_ms]
    acc = np.concatenate([r.acc for r in results]) if results else np.zeros(0)
    ttcs = [v for r in results for v in r.ttc]
    all_samples = {k: np.concatenate([r.samples[k] for r in results]) if results else np.zeros(0)
                   for k in ("lat_acc", "jerk", "acc")}
    total_time = sum(e["duration_s"] for e in per_episode if e["duration_s"] > 0)
    speed_integral = sum(r.speed_integral for r in results)
    arrived_list = [e["arrived"] for e in per_episode if e["arrived"] is not None]
    result: dict[str, Any] = {
        "env": env_id,
        "policy": policy,
        "episodes": n,
        "seed": seed,
        "collision_rate": sum(e["crashed"] for e in per_episode) / n,
        "collision_ego_caused_rate": sum(bool(e.get("collision_ego_caused")) for e in per_episode) / n,
        "collision_other_rate": sum(bool(e.get("collision_other")) for e in per_episode) / n,
        "offroad_rate": sum(e["offroad"] for e in per_episode) / n,
        "success_rate": sum(e["success"] for e in per_episode) / n,
        "arrived_rate": (sum(arrived_list) / len(arrived_list)) if arrived_list else None,
        "mean_speed_mps": speed_integral / total_time if total_time > 0 else 0.0,
        "distance_m": statistics.fmean(e["distance_m"] for e in per_episode),
        "lane_changes": statistics.fmean(e["lane_changes"] for e in per_episode),
        "plan_ms_p50": _percentile(plan_ms, 50),
        "plan_ms_p99": _percentile(plan_ms, 99),
        "plan_cpu_ms_p50": _percentile(plan_cpu, 50),
        "plan_cpu_ms_p99": _percentile(plan_cpu, 99),
        "decisions": len(plan_ms),
        "acc_p95": _percentile(acc, 95),
        "acc_max": float(acc.max()) if acc.size else None,
        "jerk_p95": _percentile(np.abs(all_samples["jerk"]), 95),
        "lat_acc_p95": _percentile(np.abs(all_samples["lat_acc"]), 95),
        "min_ttc_s_p5": _percentile(ttcs, 5),
        "human_likeness": human_likeness(all_samples),
        "emergency_rate": (sum(e["emergency_plans"] for e in per_episode) / max(len(plan_ms), 1))
        if policy == "primitives" else None,
        "replan_period_s": period,
        "config": asdict(config) if (policy != "idm" and config is not None) else None,
        "env_config": dict(env_config) if env_config else None,
        "time_limit_s": time_limit_s,
        "per_episode": per_episode,
    }
    if keep_samples:
        result["samples"] = {k: v.tolist() for k, v in all_samples.items()}
    return result


def evaluate(env_id: str, policy: str, library: MotionPrimitiveLibrary | None = None, episodes: int = 10,
             seed: int = 0, video: str | Path | None = None, progress: bool = True, *,
             config: PlannerConfig | None = None, max_episode_s: float | None = None, mode: str = "kinematic",
             on_episode: Callable[[dict[str, Any]], None] | None = None,
             keep_samples: bool = False, env_config: dict[str, Any] | None = None) -> dict[str, Any]:
    """Run a policy in closed loop for several seeded episodes and summarise.

    Parameters
    ----------
    env_id : str
        One of :data:`ENVS`.
    policy : str
        One of :data:`POLICIES`.
    library : MotionPrimitiveLibrary, optional
        The primitives (``"primitives"`` policy only).
    episodes : int
        Number of episodes; episode ``i`` uses seed ``seed + i``.
    seed : int
        First seed.
    video : str or path-like, optional
        Write the first episode as ``.gif`` / ``.mp4`` with the plans drawn on top.
    progress : bool
        Show a tqdm progress bar on stderr (only when stderr is a terminal).
    config : PlannerConfig, optional
        Planner configuration (defaults to ``PlannerConfig.for_env(env_id)``).
    max_episode_s : float, optional
        Extra cap on the episode length [s] (default: the scenario's time limit only).
    mode : {"kinematic", "dynamic"}
        How the ego follows plans (see :class:`sim.TrajectoryDriver`).
    on_episode : callable, optional
        Called with each episode's metrics dictionary (for logging long runs).
    keep_samples : bool
        Add ``"samples"``: the ego's comfort samples (``lat_acc``, ``jerk``, ``acc`` lists, see
        :func:`comfort_samples`) over all episodes, for distribution plots.
    env_config : dict, optional
        highway-env configuration overrides (echoed as ``env_config``).

    Returns
    -------
    dict
        JSON-able summary (see the module docstring), with ``per_episode`` details.

    Raises
    ------
    ParameterError
        For an unknown env or policy, or a non-positive number of episodes.
    """
    if env_id not in ENVS:
        raise ParameterError(f"The 'env_id' parameter of evaluate must be one of {ENVS}. Got {env_id!r} instead.")
    if not (isinstance(episodes, int) and not isinstance(episodes, bool) and episodes >= 1):
        raise ParameterError(f"The 'episodes' parameter of evaluate must be an int >= 1. Got {episodes!r} instead.")
    if not (isinstance(seed, int) and not isinstance(seed, bool)):
        raise ParameterError(f"The 'seed' parameter of evaluate must be an int. Got {seed!r} instead.")
    runner = EpisodeRunner(env_id, policy, library, config=config, max_episode_s=max_episode_s, mode=mode,
                           render=video is not None, env_config=env_config)
    bar = None
    if progress and sys.stderr.isatty():
        from tqdm import tqdm

        bar = tqdm(total=episodes, desc=f"{env_id} {policy}", file=sys.stderr, leave=False)
    results: list[EpisodeResult] = []
    try:
        for ep in range(episodes):
            res = runner.run(seed + ep, record=video is not None and ep == 0)
            results.append(res)
            if on_episode is not None:
                on_episode(res.metrics)
            if bar is not None:
                bar.update(1)
    finally:
        if bar is not None:
            bar.close()
        runner.close()
    frames = results[0].frames if results else []
    if video is not None and frames:
        from sim._video import save_video

        save_video(video, frames, fps=float(runner.driver.simulation_frequency))
    return summarize(env_id, policy, seed, results, period=runner.period, config=runner.config,
                     keep_samples=keep_samples, env_config=env_config, time_limit_s=runner.limit)
