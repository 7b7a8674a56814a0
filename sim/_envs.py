"""A gymnasium environment whose actions are retargeted motion primitives.

One action of :class:`PrimitiveEnv` is ``{"primitive": m, "goal": g, "duration": T}``: primitive ``m`` of a
:class:`~mplib.MotionPrimitiveLibrary`, retargeted to the goal ``g = [Δθ_T, Δv_T]`` ([rad], [m/s]) and duration
``T`` [s] from the ego's current heading and speed (``y0 = 0``, DMP time scaling τ = 1/T), rolled out by the
library, turned into a kinematic trajectory by :func:`mplib.primitive_trajectory` and driven in closed loop by a
:class:`~sim._driver.TrajectoryDriver` for ``T`` seconds (less if the ego crashes, leaves the road or the time
limit comes first). The default library is :func:`mplib.bundled_library` (16 primitives learned from NGSIM).

Heading frame (``config["heading_frame"]``)
    ``"lane"`` (default): the action's heading ``g_θ`` is relative to the road, not to the ego. It is converted to
    the retargeting goal ``Δθ_T = wrap(ψ + g_θ - θ)``, with ``θ`` the ego's heading and ``ψ`` the heading from the
    ego to its lane's centre line ``L = max(2 v T, 10 m)`` ahead (pure pursuit, continued along the ego's route
    through curves and junctions). ``g_θ = 0`` keeps the lane. ``"ego"``: ``g_θ`` is ``Δθ_T`` itself, relative to
    the ego's current heading.

Action ranges (``config["action_range"]``)
    ``"road"`` (default): each primitive's own training range ``[goal_min, goal_max]``, ``[duration_min,
    duration_max]`` intersected with what fits the scenario's road (:func:`road_action_bounds`):

    - heading: *lane-scale* ``|g_θ| ≤ θ_lane = w / (v_hi T_max)`` (0.067 rad on the highways: a heading ramp to
      that value drifts the ego by at most half a lane width ``w = 4 m`` over the longest step at the top of the
      speed band ``v_hi``, so from a lane's centre it stays on the road; above ``v_hi`` the lane frame scales
      ``g_θ`` by ``v_hi / v``). In the ``"lane"`` frame this range holds on every road, and the ego-frame
      ``Δθ_T`` it becomes is clipped to the primitive's *drive* range (``drive_bounds``): lane-scale on roads
      without junctions, *turn-scale* at junctions (``Scenario.junction``: the library's whole range, up to about
      ±1.7 rad, learned from urban turns). In the ``"ego"`` frame the action range is that drive range.
    - durations: at most ``config["max_action_duration"]`` (default 2 s): the ego decides again at least every
      2 s (highway-env's own agents decide every 1 s), and on curved roads a longer open-loop step leaves the lane.
    - speed goals: the library's range, with the target speed ``v + Δv_T`` held inside ``[0, v_max]``,
      ``v_max`` the larger of the lane's speed limit and ``v_hi`` (no reversing, no racing past the limit).

    ``"library"``: the union of the primitives' training ranges, as learned (the full range, in either frame).

    ``action_space`` is the union of the per-primitive ranges, so a sampled action is usually clipped to its own
    primitive's (most often its speed goal); :class:`~sim._wrappers.FlatBoxActions` and
    :class:`~sim._wrappers.DiscretePrimitiveActions` map into each primitive's range instead.

Action validation
    Clipped (and reported in ``info["clipped"]``, with the requested values in ``info["requested"]``): a finite
    goal outside primitive ``m``'s range, a finite positive duration outside its duration range, an ego-frame
    heading outside the drive range, a target speed outside ``[0, v_max]`` (``"road"`` range only). Rejected with
    :class:`~mplib.errors.ParameterError`: a primitive that is not an integer in ``[0, M)``; a goal that is not
    two finite real numbers; a duration that is not one positive finite real number. Booleans and strings are
    refused everywhere (``True`` is not 1 s, ``"0.5"`` is not a number). Every action sampled from
    ``action_space`` is valid. ``info["goal"]`` is the ego-frame goal that was driven.

Observation
    The underlying env's configured observation, unchanged: by default highway-env's ``Kinematics``, an array of
    shape (5, 5), one row per vehicle (the ego first, then the 4 closest others, sorted by distance; absent rows
    zero) with features ``[presence, x, y, vx, vy]`` in the world frame of the road (x along the highway, y to
    the right, i.e. towards higher lane indices). The ego's row is absolute, the others' are relative to the ego.
    highway-env normalises x by 200 m (5 · 40 m/s), y by the lane span (4 m per lane), vx and vy by 80 m/s, and
    clips to ``[-1, 1]``. ``config["observation"]`` selects another highway-env observation type.
    ``info["time"]`` and ``info["time_left"]`` [s] give the elapsed
    and remaining time; :class:`~sim._wrappers.TimeFeatureObservation` appends the remaining fraction to the
    observation.

Reward
    :mod:`sim._reward` (``config["reward_type"] = "mplib"``, the default): progress inside the speed band, lane
    keeping, comfort, one-off crash, off-road and arrival terms; nothing for standing still. ``"highway-env"``: the
    underlying env's own reward, evaluated after every frame and accumulated as ``Σ r · dt_sim ·
    policy_frequency``. ``info["reward_terms"]`` holds the parts.

Episode end and time
    Every episode has a time limit: ``config["duration"]`` [s] if given, else the scenario's ``time_limit_s``
    (:mod:`sim._scenarios`). ``terminated`` when the ego crashed, left the road, or the underlying env's own
    termination holds (merge: end of the road; intersection: arrived); ``truncated`` at the time limit, however
    slowly the ego drives. ``info["end"]`` is ``None`` while the episode runs and then its reason: ``"crash"``,
    ``"offroad"``, ``"arrived"`` (scenarios with a destination), ``"road_end"`` (another termination of the
    underlying env) or ``"time_limit"``. Stepping after the end, or before the first reset, raises
    :class:`ResetNeeded`.

Safety shield (``config["safety_shield"]``, default False)
    When True, every action's trajectory goes through :class:`planner.SafetyShield` before it is driven: the
    planner's own check (box overlap with the IDM-predicted road users and the RSS safe distance to every leader
    and new follower, continued by an emergency stop to the planner's horizon). An action that fails is replaced by
    the gentlest in-lane braking that passes (``info["shielded"]``), and the reward charges ``shield_penalty``
    for it. This is shielding in the sense of Alshiekh et al. (2018): the agent still chooses every manoeuvre,
    and the shield only vetoes the unsafe ones.

Semi-MDP
    Steps last ``info["duration"]`` seconds (the time actually driven, ``T`` or less). Discount a step's future by
    ``γ_s ** info["duration"]`` with a per-second ``γ_s``, not by a fixed per-step γ (:mod:`sim._sb3` applies this
    to stable-baselines3's PPO and DQN).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from os import PathLike
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.error import ResetNeeded as _GymResetNeeded
from numpy.typing import NDArray

from mplib import MotionPrimitiveLibrary, primitive_trajectory, wrap_angle
from mplib.errors import MplibError, ParameterError
from planner import SafetyShield
from sim._driver import TrajectoryDriver
from sim._reward import REWARD_KEYS, RewardConfig, step_reward
from sim._scenarios import SCENARIOS
from sim._vehicle import BeyondEnd, Mode

__all__ = ["ACTION_RANGES", "END_REASONS", "ActionBounds", "PrimitiveEnv", "ResetNeeded", "TrajectoryInfo",
           "resolve_library", "road_action_bounds"]

#: Values of ``config["action_range"]``.
ACTION_RANGES: tuple[str, ...] = ("road", "library")
#: Values of ``config["heading_frame"]``.
HEADING_FRAMES: tuple[str, ...] = ("lane", "ego")
#: Values of ``info["end"]`` at the end of an episode.
END_REASONS: tuple[str, ...] = ("crash", "offroad", "arrived", "road_end", "time_limit")
#: Longest step of the ``"road"`` action range by default [s].
MAX_ACTION_DURATION_S = 2.0
#: Lane width assumed by the lane-scale heading bound [m] (highway-env's default lane).
LANE_WIDTH_M = 4.0
#: Keys of ``config`` read by PrimitiveEnv itself (the others configure highway-env).
ENV_KEYS: tuple[str, ...] = (*REWARD_KEYS, "action_range", "heading_frame", "max_action_duration", "safety_shield")


class ResetNeeded(MplibError, _GymResetNeeded):
    """``step`` was called before ``reset`` or after the episode ended (Gymnasium's order rule)."""


class TrajectoryInfo:
    """A variable-length trajectory in a step's ``info``, behaving like its array.

    Vector envs stack every ``np.ndarray`` in ``info`` assuming one shape for all sub-envs; a
    trajectory's length varies from step to step, so it travels in this wrapper (stacked as an
    object). ``np.asarray(info["executed"])`` gives the array; indexing, ``shape`` and ``len`` work
    directly.

    Parameters
    ----------
    array : ndarray of shape (n, 5)
        Rows ``[t, x, y, theta, v]`` ([s], [m], [m], [rad], [m/s]).
    """

    __slots__ = ("array",)
    __hash__ = None  # type: ignore[assignment]

    def __init__(self, array: NDArray[np.float64]) -> None:
        self.array = array

    def __array__(self, dtype: Any = None, copy: bool | None = None) -> NDArray[Any]:
        return self.array if dtype is None else self.array.astype(dtype)

    @property
    def shape(self) -> tuple[int, ...]:
        """Shape of the trajectory array."""
        return tuple(self.array.shape)

    def __len__(self) -> int:
        return int(self.array.shape[0])

    def __getitem__(self, key: Any) -> Any:
        return self.array[key]

    def __eq__(self, other: object) -> bool:
        other_array = other.array if isinstance(other, TrajectoryInfo) else other
        return isinstance(other_array, np.ndarray) and bool(np.array_equal(self.array, other_array))

    def __repr__(self) -> str:
        return f"TrajectoryInfo(shape={self.shape})"


def resolve_library(library: MotionPrimitiveLibrary | str | PathLike[str] | None) -> MotionPrimitiveLibrary:
    """Turn the ``library`` argument of :class:`PrimitiveEnv` into a library object.

    Parameters
    ----------
    library : MotionPrimitiveLibrary, str, path-like or None
        A library, the path of a saved library, or ``None`` for the default library,
        :func:`mplib.bundled_library` (the same default as the CLI's).

    Returns
    -------
    MotionPrimitiveLibrary
        The library.

    Raises
    ------
    ParameterError
        If ``library`` is of another type.
    LibraryFileError
        If the file cannot be loaded.
    """
    if library is None:
        from mplib import bundled_library

        return bundled_library()
    if isinstance(library, MotionPrimitiveLibrary):
        return library
    if isinstance(library, str | PathLike):
        return MotionPrimitiveLibrary.load(library)
    raise ParameterError(
        "The 'library' parameter of PrimitiveEnv must be a MotionPrimitiveLibrary, a path or None. "
        f"Got {type(library).__name__} instead."
    )


@dataclass(frozen=True)
class ActionBounds:
    """Per-primitive action ranges of one env.

    Attributes
    ----------
    goal_min, goal_max : ndarray of shape (M, 2)
        ``[Δθ_T, Δv_T]`` range of each primitive [rad, m/s].
    duration_min, duration_max : ndarray of shape (M,)
        Duration range of each primitive [s].
    """

    goal_min: NDArray[np.float64]
    goal_max: NDArray[np.float64]
    duration_min: NDArray[np.float64]
    duration_max: NDArray[np.float64]


def road_action_bounds(library: MotionPrimitiveLibrary, *, junction: bool, speed_hi: float,
                       action_range: str = "road", max_duration: float = MAX_ACTION_DURATION_S,
                       heading_frame: str = "ego") -> ActionBounds:
    """Compute the action ranges of every primitive for one road (see the module docstring).

    Parameters
    ----------
    library : MotionPrimitiveLibrary
        The primitives (their training ranges).
    junction : bool
        Turn-scale heading goals (junction roads) instead of lane-scale ones.
    speed_hi : float
        Top of the speed band [m/s] (the lane-scale heading bound is computed at this speed).
    action_range : {"road", "library"}
        ``"library"`` returns the training ranges unchanged.
    max_duration : float
        Longest step of the ``"road"`` range [s].
    heading_frame : {"ego", "lane"}
        Frame of the heading goal: ``"ego"`` lane-scale without junctions, turn-scale (the library's) at
        junctions; ``"lane"`` lane-scale everywhere and the same for every primitive (the road's own turns are in
        the reference heading).

    Returns
    -------
    ActionBounds
        Ranges with ``goal_min ≤ goal_max`` and ``duration_min ≤ duration_max`` for every primitive.
    """
    prims = library.primitives
    gmin = np.array([p.goal_min for p in prims], dtype=np.float64)
    gmax = np.array([p.goal_max for p in prims], dtype=np.float64)
    dmin = np.array([p.duration_min for p in prims], dtype=np.float64)
    dmax = np.array([p.duration_max for p in prims], dtype=np.float64)
    if action_range == "library":
        return ActionBounds(gmin, gmax, dmin, dmax)
    t_max = np.maximum(np.minimum(dmax, max_duration), dmin)
    theta = LANE_WIDTH_M / (max(speed_hi, 1.0) * float(np.max(t_max)))  # [rad]: drift ≤ w/2 per step
    if heading_frame == "lane":
        gmin[:, 0], gmax[:, 0] = -theta, theta
    elif not junction:
        gmin[:, 0] = np.clip(gmin[:, 0], -theta, theta)
        gmax[:, 0] = np.clip(gmax[:, 0], -theta, theta)
    return ActionBounds(gmin, gmax, dmin, t_max)


def _real_array(value: Any) -> NDArray[np.float64] | None:
    """``value`` as a flat float array if it holds only real numbers (no bools, strings or objects)."""
    try:
        arr = np.asarray(value)
    except (TypeError, ValueError):
        return None
    if arr.dtype.kind not in "iuf":
        return None
    return arr.astype(np.float64).reshape(-1)


def _positive_seconds(config: dict[str, Any], key: str) -> float:
    value = config[key]
    if isinstance(value, bool | np.bool_) or not isinstance(value, int | float | np.integer | np.floating) \
            or not math.isfinite(float(value)) or float(value) <= 0:
        raise ParameterError(f"The '{key}' key of the PrimitiveEnv config must be a positive finite number [s]. "
                             f"Got {value!r} instead.")
    return float(value)


class PrimitiveEnv(gym.Env[Any, dict[str, Any]]):
    """highway-env driven by retargeted motion primitives (see the module docstring).

    Parameters
    ----------
    env_id : str
        Underlying highway-env id, e.g. ``"highway-fast-v0"`` (one of :data:`sim.ENVS`).
    library : MotionPrimitiveLibrary, str, path-like or None
        The primitives; a path is loaded with ``MotionPrimitiveLibrary.load``; ``None`` uses
        :func:`mplib.bundled_library`, the project's one default library.
    mode : {"kinematic", "dynamic"}
        How the ego follows each primitive's trajectory (see :mod:`sim._vehicle`).
    config : dict, optional
        Configuration, highway-env style. The reward keys of :mod:`sim._reward`, ``action_range``
        (``"road"`` or ``"library"``), ``heading_frame`` (``"lane"`` or ``"ego"``), ``max_action_duration`` [s]
        and ``duration`` (the time limit [s]) are PrimitiveEnv's own; every other key configures highway-env
        (``config["observation"]`` selects the observation type).
    render_mode : {None, "rgb_array"}
        ``"rgb_array"``: :meth:`render` returns the scene with the last plan drawn over it.
    plan_dt : float, optional
        Sample step of the primitive rollout [s]; default the library's ``dt``.
    beyond_end : {"extrapolate", "hold"}
        Ego reference after a plan's last sample (only matters when a step is cut short).

    Attributes
    ----------
    driver : TrajectoryDriver
        The closed-loop runner (its ``env`` is the highway-env environment).
    library : MotionPrimitiveLibrary
        The primitives.
    bounds : ActionBounds
        Per-primitive action ranges in the env's heading frame (``action_space`` is their union).
    drive_bounds : ActionBounds
        Per-primitive ranges of the ego-frame goal that is driven (equal to ``bounds`` in the ``"ego"`` frame).
    heading_frame, action_range : str
        The configured frame and range.
    time_limit : float
        Episode time limit [s].
    reward_config : RewardConfig
        The reward's weights.
    """

    metadata: dict[str, Any] = {"render_modes": ["rgb_array"], "render_fps": 15}

    def __init__(
        self,
        env_id: str = "highway-fast-v0",
        library: MotionPrimitiveLibrary | str | PathLike[str] | None = None,
        *,
        mode: Mode = "kinematic",
        config: dict[str, Any] | None = None,
        render_mode: str | None = None,
        plan_dt: float | None = None,
        beyond_end: BeyondEnd = "extrapolate",
    ) -> None:
        super().__init__()
        if config is not None and not isinstance(config, dict):
            raise ParameterError(f"The 'config' parameter of PrimitiveEnv must be a dict or None. "
                                 f"Got {type(config).__name__} instead.")
        config = dict(config or {})
        self.library = resolve_library(library)
        if plan_dt is None:
            plan_dt = float(self.library.dt)
        if isinstance(plan_dt, bool) or not (isinstance(plan_dt, int | float) and math.isfinite(plan_dt)
                                             and plan_dt > 0):
            raise ParameterError(
                f"The 'plan_dt' parameter of PrimitiveEnv must be a positive finite float [s]. Got {plan_dt!r}."
            )
        self.plan_dt = float(plan_dt)
        self.render_mode = render_mode
        scenario = SCENARIOS.get(env_id) if isinstance(env_id, str) else None
        own = {k: config.pop(k) for k in ENV_KEYS if k in config}
        if "duration" in config:
            self.time_limit = _positive_seconds(config, "duration")
        elif scenario is not None:
            self.time_limit = float(scenario.time_limit_s)
        else:
            self.time_limit = math.nan  # taken from highway-env's config below
        if math.isfinite(self.time_limit):
            config["duration"] = self.time_limit
        self.driver = TrajectoryDriver(env_id, mode=mode, config=config, render_mode=render_mode,
                                       beyond_end=beyond_end)
        if not math.isfinite(self.time_limit):
            self.time_limit = self.driver.duration
            if not math.isfinite(self.time_limit):
                raise ParameterError(f"{env_id!r} has no time limit; give one as config['duration'] [s].")
        self.env_id = env_id
        self.scenario = scenario
        self.metadata = {**type(self).metadata, "render_fps": self.driver.simulation_frequency}
        self.observation_space = self.driver.env.observation_space

        action_range = own.get("action_range", "road")
        if action_range not in ACTION_RANGES:
            raise ParameterError(f"The 'action_range' key of the PrimitiveEnv config must be one of {ACTION_RANGES}. "
                                 f"Got {action_range!r} instead.")
        self.action_range = str(action_range)
        heading_frame = own.get("heading_frame", "lane")
        if heading_frame not in HEADING_FRAMES:
            raise ParameterError(f"The 'heading_frame' key of the PrimitiveEnv config must be one of "
                                 f"{HEADING_FRAMES}. Got {heading_frame!r} instead.")
        self.heading_frame = str(heading_frame)
        max_duration = _positive_seconds(own, "max_action_duration") if "max_action_duration" in own \
            else MAX_ACTION_DURATION_S
        band = self.driver.config.get("reward_speed_range")
        default_band = (float(band[0]), float(band[1])) if band is not None else (10.0, 20.0)
        self._band_given = "reward_speed_range" in own or band is not None
        self.reward_config = RewardConfig.from_config(own, default_band)
        common: dict[str, Any] = {"junction": bool(scenario and scenario.junction),
                                  "speed_hi": self.reward_config.speed_range[1],
                                  "action_range": self.action_range, "max_duration": max_duration}
        self.bounds = road_action_bounds(self.library, heading_frame=self.heading_frame, **common)
        self.drive_bounds = road_action_bounds(self.library, heading_frame="ego", **common)
        b = self.bounds
        self.action_space = spaces.Dict(
            {
                "primitive": spaces.Discrete(len(self.library)),
                "goal": spaces.Box(np.min(b.goal_min, axis=0).astype(np.float32),
                                   np.max(b.goal_max, axis=0).astype(np.float32), shape=(2,), dtype=np.float32),
                "duration": spaces.Box(np.float32(np.min(b.duration_min)), np.float32(np.max(b.duration_max)),
                                       shape=(1,), dtype=np.float32),
            }
        )
        shield = own.get("safety_shield", False)
        if not isinstance(shield, bool | np.bool_):
            raise ParameterError(f"The 'safety_shield' key of the PrimitiveEnv config must be True or False. "
                                 f"Got {shield!r} instead.")
        self.shield: SafetyShield | None = SafetyShield() if shield else None
        self._counts = np.array([max(float(p.n_segments), 0.0) for p in self.library.primitives])
        self._plan: NDArray[np.float64] | None = None
        self._running = False
        self._last_accel: float | None = None

    # -- time -------------------------------------------------------------------------------------
    @property
    def time_left(self) -> float:
        """Time until the episode's time limit [s]."""
        return max(0.0, self.time_limit - self.driver.time)

    def _time_info(self) -> dict[str, float]:
        return {"time": self.driver.time, "time_left": self.time_left, "time_limit": self.time_limit}

    # -- gymnasium API ---------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
        """Reset the traffic scene (seeded by ``seed``) and return the first observation and info.

        ``options`` is passed to highway-env's reset (e.g. ``{"config": {...}}``).
        """
        super().reset(seed=seed)
        self.driver.reset(seed=seed, options=options)
        self._plan = None
        self._running = True
        self._last_accel = None
        ego = self.driver.ego
        if not self._band_given:  # no band configured anywhere: half the lane's speed limit to the limit
            limit = float(getattr(ego.lane, "speed_limit", None) or 20.0)
            self.reward_config = replace(self.reward_config, speed_range=(0.5 * limit, limit))
            self._band_given = True
        info = {"speed": float(ego.speed), "crashed": bool(ego.crashed), "offroad": not bool(ego.on_road),
                "end": None, **self._time_info()}
        return self.driver.observe(), info

    def validate_action(self, action: Any) -> tuple[int, NDArray[np.float64], float, dict[str, Any]]:
        """Check an action, clip it to its primitive's range and return ``(m, goal, T, clipped)``.

        Parameters
        ----------
        action : dict
            ``{"primitive": int, "goal": (2,) [rad, m/s], "duration": scalar or (1,) [s]}``.

        Returns
        -------
        m : int
            Primitive index.
        goal : ndarray of shape (2,)
            Goal after clipping [rad, m/s].
        duration : float
            Duration after clipping [s].
        clipped : dict
            ``{}`` or the requested values of the clipped parameters (``"goal"``, ``"duration"``).

        Raises
        ------
        ParameterError
            For a bad index, a goal that is not two finite real numbers or a duration that is not one positive
            finite real number (bools and strings included).
        """
        if not isinstance(action, dict) or not {"primitive", "goal", "duration"} <= set(action):
            raise ParameterError(
                "A PrimitiveEnv action must be a dict with keys 'primitive', 'goal' and 'duration'. "
                f"Got {action!r} instead."
            )
        m_raw = np.asarray(action["primitive"]) if not isinstance(action["primitive"], str) else np.asarray(None)
        m_count = len(self.library)
        if m_raw.size != 1 or m_raw.dtype.kind not in "iu" or not 0 <= int(m_raw.reshape(-1)[0]) < m_count:
            raise ParameterError(
                f"The 'primitive' of a PrimitiveEnv action must be an int in [0, {m_count - 1}]. "
                f"Got {action['primitive']!r} instead."
            )
        m = int(m_raw.reshape(-1)[0])
        goal = _real_array(action["goal"])
        if goal is None or goal.shape != (2,) or not np.all(np.isfinite(goal)):
            raise ParameterError(
                "The 'goal' of a PrimitiveEnv action must be two finite numbers [Δθ_T rad, Δv_T m/s]. "
                f"Got {action['goal']!r} instead."
            )
        dur_arr = _real_array(action["duration"])
        if dur_arr is None or dur_arr.shape != (1,) or not math.isfinite(dur_arr[0]) or dur_arr[0] <= 0:
            raise ParameterError(
                "The 'duration' of a PrimitiveEnv action must be one positive finite number [s]. "
                f"Got {action['duration']!r} instead."
            )
        duration = float(dur_arr[0])
        b = self.bounds
        clipped: dict[str, Any] = {}
        goal_c = np.clip(goal, b.goal_min[m], b.goal_max[m])
        if not np.array_equal(goal_c, goal):
            clipped["goal"] = goal.copy()
        dur_c = float(np.clip(duration, b.duration_min[m], b.duration_max[m]))
        if dur_c != duration:
            clipped["duration"] = duration
        return m, goal_c, dur_c, clipped

    def resolve_action(self, action: Any) -> tuple[int, NDArray[np.float64], float, dict[str, Any]]:
        """Validate and clip an action as :meth:`step` drives it.

        :meth:`validate_action` (the action's own range), then in the ``"lane"`` heading frame the conversion to
        the ego frame (:meth:`to_ego_goal`) and the clip of the heading to primitive ``m``'s ``drive_bounds``,
        then (``"road"`` range) the clip of the target speed ``v + Δv_T`` into ``[0, v_max]`` (:meth:`speed_limit`;
        never above the current speed when that is higher already).

        Returns
        -------
        m : int
            Primitive index.
        goal : ndarray of shape (2,)
            The retargeting goal ``[Δθ_T, Δv_T]`` in the ego frame [rad, m/s].
        duration : float
            Duration [s].
        clipped : dict
            ``{}`` or the requested values of what was clipped (``"goal"``, ``"duration"``).
        """
        m, goal, duration, clipped = self.validate_action(action)
        requested = clipped.get("goal", goal.copy())
        if self.heading_frame == "lane":
            if self.action_range == "road":  # above the band, smaller offsets keep the step's drift within a lane
                goal = np.array([goal[0] * self._lane_scale(), goal[1]])
            goal = self.to_ego_goal(goal, duration)
            lo, hi = self.drive_bounds.goal_min[m, 0], self.drive_bounds.goal_max[m, 0]
            if not lo <= goal[0] <= hi:
                clipped["goal"] = requested
                goal = np.array([float(np.clip(goal[0], lo, hi)), goal[1]])
        if self.action_range == "road":
            v0 = float(self.driver.ego.speed)
            target = float(np.clip(v0 + goal[1], 0.0, max(self.speed_limit(), v0)))
            if target != v0 + goal[1]:
                clipped["goal"] = requested
                goal = np.array([goal[0], target - v0])
        return m, goal, duration, clipped

    def _lane_scale(self) -> float:
        """``v_hi / max(v, v_hi)``: the lane-scale heading bound is computed at the top of the speed band."""
        v_hi = self.reward_config.speed_range[1]
        return v_hi / max(float(self.driver.ego.speed), v_hi)

    def speed_limit(self) -> float:
        """Highest target speed of the ``"road"`` action range at the ego's lane, ``v_max`` [m/s]."""
        lane_limit = getattr(self.driver.ego.lane, "speed_limit", None)
        return max(float(lane_limit or 0.0), self.reward_config.speed_range[1])

    def _pursuit_heading(self, lane_index: Any, duration: float) -> float:
        """World heading from the ego to the centre of a lane ``L = max(2 v T, 10 m)`` ahead [rad].

        Beyond the lane's end the point continues on the next lane of the ego's route (highway-env's
        ``next_lane``), so the reference follows the road through curves and junctions.
        """
        ego = self.driver.ego
        network = self.driver.road.network
        position = np.asarray(ego.position, dtype=np.float64)
        lane = network.get_lane(lane_index)
        s, _ = lane.local_coordinates(position)
        s_target = float(s) + max(2.0 * max(float(ego.speed), 0.0) * float(duration), 10.0)  # [m]
        index = lane_index
        route = list(getattr(ego, "route", None) or [])
        for _ in range(8):
            if s_target <= lane.length:
                break
            end = lane.position(lane.length, 0.0)
            following = network.next_lane(index, route=route, position=end, np_random=np.random.RandomState(0))
            if following == index:
                break  # dead end: extend the last lane
            next_lane = network.get_lane(following)
            s_new, _ = next_lane.local_coordinates(end)
            s_target = s_target - lane.length + float(s_new)
            index, lane = following, next_lane
        point = np.asarray(lane.position(s_target, 0.0), dtype=np.float64)
        delta = point - position
        return math.atan2(delta[1], delta[0])

    def to_ego_goal(self, goal: NDArray[np.float64], duration: float) -> NDArray[np.float64]:
        """Convert a ``"lane"``-frame goal to the ego frame of the retargeting.

        ``Δθ_T(ego) = wrap(ψ + g_θ - θ)``: ``ψ`` the heading from the ego to its lane's centre ``L`` ahead (see
        :meth:`lane_goal`), ``θ`` the ego's heading. ``g_θ = 0`` keeps the lane, through curves and junctions.

        Parameters
        ----------
        goal : ndarray of shape (2,)
            ``[g_θ, Δv_T]`` [rad, m/s].
        duration : float
            ``T`` [s].

        Returns
        -------
        ndarray of shape (2,)
            ``[Δθ_T, Δv_T]`` [rad, m/s], not clipped.
        """
        ego = self.driver.ego
        psi = self._pursuit_heading(ego.lane_index, duration)
        return np.array([float(wrap_angle(psi + float(goal[0]) - float(ego.heading))), float(goal[1])])

    def lane_goal(self, lane_offset: int = 0, speed_change: float = 0.0, duration: float = 1.0
                  ) -> NDArray[np.float64]:
        """Goal (in the env's heading frame) that steers the ego towards the centre of its lane or a neighbour.

        The final heading points at the target lane's centre ``L = max(2 v T, 10 m)`` ahead (pure pursuit), so
        repeating it converges onto the centre line; a neighbour that does not exist means the current lane. In
        the ``"lane"`` frame "keep lane" is ``g_θ = 0``.

        Parameters
        ----------
        lane_offset : int
            ``0`` the current lane, ``-1`` / ``+1`` the lane with the next lower / higher index (in
            highway-env's numbering, to the left / right in the driving direction).
        speed_change : float
            ``Δv_T`` [m/s].
        duration : float
            ``T`` [s] of the step the goal is for.

        Returns
        -------
        ndarray of shape (2,)
            The goal [rad, m/s] (not yet clipped).
        """
        ego = self.driver.ego
        network = self.driver.road.network
        index = ego.lane_index
        target = index
        if lane_offset:
            _from, _to, _id = index
            n_lanes = len(network.graph[_from][_to])
            if 0 <= _id + lane_offset < n_lanes:
                target = (_from, _to, _id + lane_offset)
        psi_target = self._pursuit_heading(target, duration)
        if self.heading_frame == "lane":
            reference = self._pursuit_heading(index, duration) if target != index else psi_target
        else:
            reference = float(ego.heading)
        return np.array([float(wrap_angle(psi_target - reference)), float(speed_change)])

    def fitting_primitive(self, goal: NDArray[np.float64], duration: float) -> int:
        """Return the primitive whose range holds ``(goal, duration)``, the most common one when several do.

        ``goal`` is in the env's heading frame; the fit is judged in the ego frame of the retargeting
        (``drive_bounds``). Where no range holds it, the primitive that needs the smallest clip (relative to
        each range's width).
        """
        g = np.asarray(goal, dtype=np.float64).reshape(2)
        if self.heading_frame == "lane":
            g = self.to_ego_goal(g, duration)
        b = self.drive_bounds
        width = np.maximum(b.goal_max - b.goal_min, 1e-6)
        over = np.maximum(b.goal_min - g[None, :], 0.0) + np.maximum(g[None, :] - b.goal_max, 0.0)
        d_width = np.maximum(b.duration_max - b.duration_min, 1e-6)
        d_over = np.maximum(b.duration_min - duration, 0.0) + np.maximum(duration - b.duration_max, 0.0)
        cost = np.sum(over / width, axis=1) + d_over / d_width
        best = np.flatnonzero(cost <= cost.min() + 1e-12)
        return int(best[np.argmax(self._counts[best])])

    def plan(self, primitive: int, goal: NDArray[np.float64], duration: float) -> NDArray[np.float64]:
        """Trajectory of a retargeted primitive from the ego's current state.

        Parameters
        ----------
        primitive : int
            Primitive index.
        goal : ndarray of shape (2,)
            Goal ``[Δθ_T, Δv_T]`` [rad, m/s].
        duration : float
            Duration T [s].

        Returns
        -------
        ndarray of shape (n, 5)
            Rows ``[t, x, y, theta, v]``, ``t`` relative to now from 0 to about T [s].
        """
        return primitive_trajectory(self.library, primitive, goal, duration, self.driver.ego_state(), self.plan_dt)

    def step(self, action: dict[str, Any]) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        """Drive one retargeted primitive in closed loop.

        Parameters
        ----------
        action : dict
            ``{"primitive": int, "goal": (2,) [rad, m/s], "duration": (1,) [s]}`` (see the module
            docstring for what is clipped and what is rejected).

        Returns
        -------
        observation, reward, terminated, truncated, info
            ``info`` holds ``executed`` (k+1, 5) ``[t, x, y, theta, v]`` and ``plan`` (n, 5) (absolute ``t``) as
            :class:`TrajectoryInfo` (``np.asarray`` gives the array); ``speed`` [m/s] at the end and
            ``mean_speed`` [m/s] over the step; ``crashed``, ``offroad``; ``end`` (None or the reason, see
            :data:`END_REASONS`); ``duration`` [s] driven (the semi-MDP step length); ``time``, ``time_left``,
            ``time_limit`` [s]; ``primitive``, ``goal``, ``action_duration`` [s] (after clipping);
            ``tracking_error`` [m]; ``reward_terms`` (dict); ``clipped`` (bool) and, when clipped,
            ``requested``; ``shielded`` (the safety shield replaced the action by in-lane braking) and
            ``shield_emergency`` (even the gentlest braking failed its check: the strongest braking was used).

        Raises
        ------
        ResetNeeded
            Before the first :meth:`reset`, or after the episode ended.
        ParameterError
            For a malformed action.
        """
        if not self._running:
            raise ResetNeeded("PrimitiveEnv.step() was called after the episode ended (terminated or truncated) "
                              "or before reset(); call reset() first.")
        m, goal, duration, clipped = self.resolve_action(action)
        driver = self.driver
        plan = self.plan(m, goal, duration)
        shielded = emergency = False
        if self.shield is not None:
            decision = self.shield(driver.world_state(), plan)
            plan, shielded, emergency = decision.plan, decision.intervened, decision.emergency
        remaining = self.time_limit - driver.time
        drive_s = min(duration, remaining) if remaining > 0.5 * driver.dt_sim else driver.dt_sim
        result = driver.follow(plan, drive_s, stop_on_crash=True, stop_on_offroad=True)
        plan_abs = plan.copy()
        plan_abs[:, 0] += result.executed[0, 0]
        self._plan = plan_abs
        env_end = bool(result.terminated and not (result.crashed or result.offroad))
        arrived = env_end and bool(self.scenario and self.scenario.has_destination)
        terminated = bool(result.crashed or result.offroad or result.terminated)
        truncated = bool(not terminated and driver.time >= self.time_limit - 1e-9)
        if self.reward_config.reward_type == "mplib":
            terms, self._last_accel = step_reward(self.reward_config, driver.road, result.executed,
                                                  crashed=result.crashed, offroad=result.offroad, arrived=arrived,
                                                  previous_acceleration=self._last_accel, shielded=shielded)
            reward, reward_terms = terms.total, terms.as_dict()
        else:
            reward, reward_terms = float(result.reward), {"highway-env": float(result.reward)}
        end: str | None = None
        if terminated:
            end = "crash" if result.crashed else "offroad" if result.offroad else "arrived" if arrived else "road_end"
        elif truncated:
            end = "time_limit"
        self._running = end is None
        ego = driver.ego
        executed = result.executed
        driven = float(executed[-1, 0] - executed[0, 0])
        speeds = executed[1:, 4] if len(executed) > 1 else executed[:, 4]
        info: dict[str, Any] = {
            "executed": TrajectoryInfo(executed),
            "plan": TrajectoryInfo(plan_abs),
            "speed": float(ego.speed),
            "mean_speed": float(np.mean(speeds)),
            "crashed": bool(result.crashed),
            "offroad": bool(result.offroad),
            "end": end,
            "duration": driven,
            **self._time_info(),
            "primitive": m,
            "goal": goal,
            "action_duration": duration,
            "tracking_error": result.tracking_error,
            "reward_terms": reward_terms,
            "clipped": bool(clipped),
            "shielded": bool(shielded),
            "shield_emergency": bool(emergency),
        }
        if clipped:
            info["requested"] = clipped
        return driver.observe(), float(reward), terminated, truncated, info

    def render(self) -> NDArray[np.uint8] | None:
        """Return the current scene (with the last plan drawn) when ``render_mode="rgb_array"``."""
        if self.render_mode != "rgb_array":
            return None
        return self.driver.frame(self._plan)

    def close(self) -> None:
        """Close the underlying highway-env environment."""
        self.driver.close()
