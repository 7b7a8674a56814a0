"""Closed-loop runner: drive highway-env's ego vehicle along planned trajectories.

:class:`TrajectoryDriver` owns one highway-env environment. After each :meth:`~TrajectoryDriver.reset`
the environment's ego vehicle is replaced, at the same index of ``road.vehicles`` and at the same
state, by a :class:`~sim._vehicle.TrajectoryVehicle`. :meth:`~TrajectoryDriver.follow` then runs
simulation frames exactly as :meth:`highway_env.envs.common.abstract.AbstractEnv._simulate` does
(``road.act()`` then ``road.step(1 / simulation_frequency)``, so the other vehicles keep their
IDM/MOBIL behaviour and the road detects collisions), with no policy step in between: the ego
follows its plan at the simulation frequency. ``env.steps`` counts frames and ``env.time`` is
``steps / simulation_frequency`` [s], so highway-env's own reward, termination and truncation
functions keep working. Environment-specific work that highway-env does once per policy step
(the intersection's vehicle clearing and spawning) runs every ``simulation_frequency //
policy_frequency`` frames, as in ``env.step``.

Reward. highway-env computes its reward once per decision (``1 / policy_frequency`` seconds).
:meth:`~TrajectoryDriver.follow` evaluates ``env._reward`` after every frame and accumulates
``r · dt_sim · policy_frequency``, i.e. the time integral of the per-decision reward measured in
decisions: one second of driving in an env with ``policy_frequency = 1`` earns about what one
``env.step`` earns.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np
from highway_env.envs.common.abstract import AbstractEnv
from highway_env.vehicle.kinematics import Vehicle
from numpy.typing import ArrayLike, NDArray

from mplib.errors import ParameterError
from planner import WorldState
from sim._scenarios import ENVS
from sim._vehicle import (
    BEYOND_END,
    MODES,
    BeyondEnd,
    Mode,
    TrackingController,
    TrajectoryVehicle,
    validate_trajectory,
)

__all__ = ["FollowResult", "TrajectoryDriver", "lane_following_trajectory", "SUPPORTED_ENVS"]

#: highway-env ids this package drives in (see :mod:`sim._scenarios`).
SUPPORTED_ENVS: tuple[str, ...] = ENVS


@dataclass
class FollowResult:
    """Outcome of :meth:`TrajectoryDriver.follow`.

    Attributes
    ----------
    executed : ndarray of shape (k + 1, 5)
        Executed ego states ``[t, x, y, theta, v]`` ([s] absolute, [m], [m], [rad], [m/s]): the
        state before the first frame, then one row per simulated frame.
    crashed : bool
        The ego collided during the follow (or was already crashed).
    offroad : bool
        The ego was off the road after at least one frame.
    reward : float
        Accumulated highway-env reward (see the module docstring for the scaling).
    frames : list of ndarray of shape (H, W, 3), or None
        Rendered frames (uint8), one per simulated frame, when requested.
    tracking_error : float
        Largest distance between the ego and its plan over the simulated frames [m] (0 in
        kinematic mode up to rounding; frames after a crash are excluded).
    terminated : bool
        highway-env's own termination test after the last frame (crash, or e.g. merge's end of road).
    truncated : bool
        highway-env's time limit (``config["duration"]``) reached after the last frame.
    n_frames : int
        Number of simulated frames.
    """

    executed: NDArray[np.float64]
    crashed: bool
    offroad: bool
    reward: float
    frames: list[NDArray[np.uint8]] | None = None
    tracking_error: float = 0.0
    terminated: bool = False
    truncated: bool = False
    n_frames: int = 0
    rewards: list[float] = field(default_factory=list)


#: IDM parameters that highway-env's intersection-v0 overwrites on the traffic *class* when it builds its
#: vehicles (``vehicle_type.DISTANCE_WANTED = 7`` etc. in ``IntersectionEnv._make_vehicles``). Without a restore,
#: every later episode of any scenario in the same process drives with the intersection's IDM: same seed,
#: different traffic. :func:`restore_traffic_defaults` puts the values seen before the first reset back.
_CLASS_PARAMETERS: tuple[str, ...] = ("DISTANCE_WANTED", "COMFORT_ACC_MAX", "COMFORT_ACC_MIN", "TIME_WANTED",
                                      "ACC_MAX", "DELTA")
_CLASS_DEFAULTS: dict[type, dict[str, Any]] = {}


def _class_parameters(cls: type) -> dict[str, Any]:
    """Return the values of :data:`_CLASS_PARAMETERS` that a traffic class has now."""
    return {k: getattr(cls, k) for k in _CLASS_PARAMETERS if hasattr(cls, k)}


def restore_traffic_defaults(env: Any) -> None:
    """Undo highway-env's class-level changes to the traffic's IDM parameters before a reset.

    The first call for a traffic class records its parameters; every call restores them, so an episode's traffic
    depends on its seed and config only, never on which scenarios ran before it in the process.
    """
    from highway_env import utils

    path = env.config.get("other_vehicles_type")
    if not path:
        return
    cls = utils.class_from_path(path)
    if cls not in _CLASS_DEFAULTS:
        record_traffic_defaults()
    saved = _CLASS_DEFAULTS.setdefault(cls, _class_parameters(cls))
    for k, v in saved.items():
        setattr(cls, k, v)


def _pristine_behavior_parameters() -> dict[str, dict[str, Any]]:
    """Return the :data:`_CLASS_PARAMETERS` of every class of ``highway_env.vehicle.behavior`` as its source has them.

    A private copy of the module is executed, so the values do not depend on what envs of this process already did
    to the live classes.
    """
    import importlib.util
    import inspect

    import highway_env.vehicle.behavior as live

    spec = importlib.util.spec_from_file_location("_mplib_pristine_behavior", inspect.getfile(live))
    if spec is None or spec.loader is None:  # pragma: no cover - a highway-env installed without sources
        return {}
    copy = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(copy)
    return {name: _class_parameters(obj) for name, obj in vars(copy).items()
            if isinstance(obj, type) and obj.__module__ == "_mplib_pristine_behavior"}


def record_traffic_defaults() -> None:
    """Record the IDM parameters of highway-env's IDM traffic classes, as highway-env defines them.

    :func:`restore_traffic_defaults` used to record a class at its first call, which is after ``gym.make``: when the
    first env of a process was intersection-v0, whose construction already builds traffic, the intersection's values
    were recorded as the defaults, and every later episode of any scenario drove with them (two-way-v0 after
    intersection-v0 in one benchmark process: 1,230 emergency plans instead of 303). Recording what was on the
    classes before the first driver was not enough either: an intersection-v0 made with ``gym.make`` before it (a
    test, a user's own script) had already changed them. The classes of ``highway_env.vehicle.behavior`` therefore
    get the values of their source (:func:`_pristine_behavior_parameters`); other subclasses of ``IDMVehicle``
    (a user's own) get the values they have when first seen. Called by :func:`make_highway_env` before it makes an
    env.
    """
    from highway_env.vehicle.behavior import IDMVehicle

    pristine: dict[str, dict[str, Any]] | None = None
    stack = [IDMVehicle]
    while stack:
        cls = stack.pop()
        stack.extend(cls.__subclasses__())
        if cls in _CLASS_DEFAULTS:
            continue
        if cls.__module__ == "highway_env.vehicle.behavior":
            if pristine is None:
                pristine = _pristine_behavior_parameters()
            if cls.__qualname__ in pristine:
                _CLASS_DEFAULTS[cls] = pristine[cls.__qualname__]
                continue
        _CLASS_DEFAULTS[cls] = _class_parameters(cls)


def install_ego(env: Any, old: Any, new: Any) -> None:
    """Put ``new`` in the place of the ego ``old`` in ``env.road.vehicles`` and ``env.controlled_vehicles``.

    Parameters
    ----------
    env : highway_env AbstractEnv
        The unwrapped env.
    old, new : Vehicle
        The current ego and its replacement (``new`` goes first in the road if ``old`` is not on it).
    """
    vehicles = env.road.vehicles
    index = next((i for i, v in enumerate(vehicles) if v is old), None)
    if index is None:
        vehicles.insert(0, new)
    else:
        vehicles[index] = new
    env.controlled_vehicles = [new, *env.controlled_vehicles[1:]]


class TrajectoryDriver:
    """Closed-loop runner of one highway-env environment with a trajectory-following ego.

    Parameters
    ----------
    env_id : str
        A highway-env id, e.g. ``"highway-fast-v0"`` (see :data:`SUPPORTED_ENVS`).
    mode : {"kinematic", "dynamic"}
        How the ego follows its plan (see :mod:`sim._vehicle`).
    config : dict, optional
        highway-env configuration overrides, passed to ``gymnasium.make(env_id, config=...)``.
    render_mode : {None, "rgb_array"}
        ``"rgb_array"`` enables :meth:`frame` (headless; never set ``SDL_VIDEODRIVER=dummy``).
    controller : TrackingController, optional
        Gains of the dynamic mode.
    beyond_end : {"extrapolate", "hold"}
        Ego reference after a plan's last sample.

    Attributes
    ----------
    env : gymnasium.Env
        The wrapped highway-env environment (``env.unwrapped`` is the :class:`AbstractEnv`).
    ego : TrajectoryVehicle
        The ego vehicle (valid after :meth:`reset`).
    """

    def __init__(
        self,
        env_id: str,
        *,
        mode: Mode = "kinematic",
        config: dict[str, Any] | None = None,
        render_mode: str | None = None,
        controller: TrackingController | None = None,
        beyond_end: BeyondEnd = "extrapolate",
    ) -> None:
        if mode not in MODES:
            raise ParameterError(
                f"The 'mode' parameter of TrajectoryDriver must be one of {MODES}. Got {mode!r} instead."
            )
        if beyond_end not in BEYOND_END:
            raise ParameterError(
                f"The 'beyond_end' parameter of TrajectoryDriver must be one of {BEYOND_END}. "
                f"Got {beyond_end!r} instead."
            )
        if render_mode not in (None, "rgb_array"):
            raise ParameterError(
                "The 'render_mode' parameter of TrajectoryDriver must be None or 'rgb_array'. "
                f"Got {render_mode!r} instead."
            )
        if config is not None and not isinstance(config, dict):
            raise ParameterError(
                f"The 'config' parameter of TrajectoryDriver must be a dict or None. Got {type(config)!r}."
            )
        self.env_id = env_id
        self.mode: Mode = mode
        self.controller = controller
        self.beyond_end: BeyondEnd = beyond_end
        self.render_mode = render_mode
        if render_mode == "rgb_array":
            from sim._video import ensure_headless

            ensure_headless()
        self.env = make_highway_env(env_id, config=config, render_mode=render_mode)
        space = self.env.action_space
        self._null_action: Any = np.zeros(space.shape, dtype=space.dtype) \
            if isinstance(space, gym.spaces.Box) else None
        self._frame = 0
        self._reset_done = False
        self.ego: TrajectoryVehicle  # set in reset()

    # -- properties -----------------------------------------------------------------------------
    @property
    def unwrapped(self) -> AbstractEnv:
        """The highway-env environment without gymnasium wrappers."""
        return self.env.unwrapped

    @property
    def config(self) -> dict[str, Any]:
        """The environment's (resolved) configuration dict."""
        return self.unwrapped.config

    @property
    def road(self) -> Any:
        """The highway-env road; ``road.vehicles`` holds the ego and the other vehicles."""
        return self.unwrapped.road

    @property
    def simulation_frequency(self) -> int:
        """Simulation frames per second [Hz]."""
        return int(self.config["simulation_frequency"])

    @property
    def policy_frequency(self) -> int:
        """highway-env's decision frequency [Hz] (reward scaling and per-decision env hooks)."""
        return int(self.config["policy_frequency"])

    @property
    def dt_sim(self) -> float:
        """Duration of one simulation frame [s]."""
        return 1.0 / self.simulation_frequency

    @property
    def frames_per_policy(self) -> int:
        """Frames per highway-env decision: ``simulation_frequency // policy_frequency``."""
        return max(1, self.simulation_frequency // self.policy_frequency)

    @property
    def time(self) -> float:
        """Simulation time since :meth:`reset` [s]."""
        return self._frame * self.dt_sim

    @property
    def steps(self) -> int:
        """Simulation frames since :meth:`reset`."""
        return self._frame

    @property
    def duration(self) -> float:
        """The environment's episode time limit ``config["duration"]`` [s] (``inf`` if none)."""
        value = self.config.get("duration")
        return float(value) if value is not None else math.inf

    def others(self) -> list[Vehicle]:
        """Return the other vehicles on the road (everything in ``road.vehicles`` but the ego)."""
        return [v for v in self.road.vehicles if v is not self.ego]

    # -- episode --------------------------------------------------------------------------------
    def reset(self, seed: int | None = None, *, options: dict[str, Any] | None = None) -> None:
        """Reset the environment and install the trajectory-following ego.

        Parameters
        ----------
        seed : int or None
            Seed of highway-env's generator (traffic placement and behaviour).
        options : dict, optional
            Passed to highway-env's ``reset`` (``{"config": {...}}`` reconfigures the env).
        """
        restore_traffic_defaults(self.unwrapped)
        self.env.reset(seed=seed, options=options)
        env = self.unwrapped
        old = env.vehicle
        ego = TrajectoryVehicle.from_vehicle(
            old, mode=self.mode, controller=self.controller, beyond_end=self.beyond_end, clock=0.0
        )
        install_ego(env, old, ego)
        env.time = 0
        env.steps = 0
        if getattr(env, "viewer", None) is not None:
            env.viewer.observer_vehicle = None
        self.ego = ego
        self._frame = 0
        self._reset_done = True

    def _require_reset(self) -> None:
        if not self._reset_done:
            raise ParameterError("TrajectoryDriver.reset() must be called before driving or rendering.")

    def ego_state(self) -> NDArray[np.float64]:
        """Ego state ``[x, y, theta, v]`` ([m], [m], [rad], [m/s]), shape (4,)."""
        self._require_reset()
        return self.ego.state()

    def world_state(self) -> WorldState:
        """Snapshot of the scene for a planner: :meth:`planner.WorldState.from_env` of the driven env."""
        self._require_reset()
        return WorldState.from_env(self.env)

    def observe(self) -> Any:
        """Return the environment's observation of the current state (its configured observation type)."""
        self._require_reset()
        return self.unwrapped.observation_type.observe()

    def reward(self) -> float:
        """highway-env's per-decision reward of the current state (0 if the env defines none).

        The reward gets a null action: ``None`` for discrete action spaces, zeros for continuous ones
        (``racetrack-v0`` computes ``np.linalg.norm(action)``).
        """
        try:
            return float(self.unwrapped._reward(self._null_action))
        except NotImplementedError:
            return 0.0

    def is_terminated(self) -> bool:
        """highway-env's own termination test on the current state."""
        return bool(self.unwrapped._is_terminated())

    def is_truncated(self) -> bool:
        """highway-env's own time-limit test on the current state."""
        return bool(self.unwrapped._is_truncated())

    def _after_decision(self) -> None:
        """Per-decision work that some envs do in ``step`` after simulating (intersection traffic)."""
        env = self.unwrapped
        clear = getattr(env, "_clear_vehicles", None)
        spawn = getattr(env, "_spawn_vehicle", None)
        if callable(clear) and callable(spawn) and "spawn_probability" in env.config:
            clear()
            spawn(spawn_probability=env.config["spawn_probability"])

    def simulate_frame(self) -> None:
        """Run one simulation frame: every vehicle acts, then the road steps and checks collisions."""
        env = self.unwrapped
        env.road.act()
        env.road.step(self.dt_sim)
        self._frame += 1
        env.steps = self._frame
        env.time = self._frame * self.dt_sim
        if self._frame % self.frames_per_policy == 0:
            self._after_decision()

    def follow(
        self,
        trajectory: ArrayLike,
        duration_s: float,
        *,
        record_frames: bool = False,
        overlay: bool = True,
        stop_on_crash: bool = True,
        stop_on_offroad: bool = False,
    ) -> FollowResult:
        """Drive the ego along a planned trajectory for a given time, in closed loop.

        Parameters
        ----------
        trajectory : array_like of shape (n, 5)
            Plan rows ``[t, x, y, theta, v]`` with ``t`` relative to now [s], world position [m],
            course angle [rad] (continuous), speed [m/s]. It should start at the ego's current state
            (kinematic mode jumps to the plan otherwise).
        duration_s : float
            How long to drive [s]; rounded up to whole frames (at least one).
        record_frames : bool
            Render one frame per simulated frame (needs ``render_mode="rgb_array"``).
        overlay : bool
            Draw the plan over the recorded frames.
        stop_on_crash : bool
            Stop after the frame in which the ego crashes.
        stop_on_offroad : bool
            Stop after the first frame in which the ego is off the road.

        Returns
        -------
        FollowResult
            Executed trajectory, crash/off-road flags, accumulated reward and optional frames.

        Raises
        ------
        ParameterError
            For a malformed trajectory, a non-positive or non-finite duration, or frames
            requested without ``render_mode="rgb_array"``.
        """
        self._require_reset()
        plan = validate_trajectory(trajectory)
        if not (isinstance(duration_s, int | float | np.floating) and math.isfinite(duration_s)
                and duration_s > 0):
            raise ParameterError(
                f"The 'duration_s' parameter of follow must be a positive finite float [s]. Got {duration_s!r}."
            )
        if record_frames and self.render_mode != "rgb_array":
            raise ParameterError("follow(record_frames=True) needs TrajectoryDriver(render_mode='rgb_array').")
        n_frames = max(1, int(math.ceil(float(duration_s) / self.dt_sim - 1e-9)))
        plan[:, 0] += self.time
        ego = self.ego
        ego.clock = self.time
        ego.set_trajectory(plan)

        executed = np.empty((n_frames + 1, 5))
        executed[0] = (self.time, *ego.state())
        weight = self.dt_sim * self.policy_frequency
        rewards: list[float] = []
        frames: list[NDArray[np.uint8]] | None = [] if record_frames else None
        crashed = bool(ego.crashed)
        offroad = False
        k = 0
        for k in range(1, n_frames + 1):  # noqa: B007 - k is used after the loop
            self.simulate_frame()
            executed[k] = (self.time, *ego.state())
            rewards.append(self.reward() * weight)
            if frames is not None:
                frames.append(self.frame(plan if overlay else None))
            crashed = crashed or bool(ego.crashed)
            offroad = offroad or not ego.on_road
            if (stop_on_crash and ego.crashed) or (stop_on_offroad and not ego.on_road):
                break
        errors = ego.errors
        return FollowResult(
            executed=executed[: k + 1].copy(),
            crashed=crashed,
            offroad=offroad,
            reward=float(sum(rewards)),
            frames=frames,
            tracking_error=float(max(errors)) if errors else 0.0,
            terminated=self.is_terminated(),
            truncated=self.is_truncated(),
            n_frames=k,
            rewards=rewards,
        )

    # -- rendering ------------------------------------------------------------------------------
    def frame(self, trajectory: ArrayLike | None = None) -> NDArray[np.uint8]:
        """Render the current scene.

        Parameters
        ----------
        trajectory : array_like of shape (n, 5) or (n, >=3), optional
            A trajectory (world ``x, y`` in columns 1 and 2 [m]) to draw over the scene.

        Returns
        -------
        ndarray of shape (H, W, 3)
            uint8 RGB image.

        Raises
        ------
        ParameterError
            If the driver was not created with ``render_mode="rgb_array"``.
        """
        self._require_reset()
        if self.render_mode != "rgb_array":
            raise ParameterError("TrajectoryDriver.frame() needs render_mode='rgb_array'.")
        image = self.env.render()
        frame = np.ascontiguousarray(image, dtype=np.uint8)
        if trajectory is not None:
            from sim._video import draw_trajectory

            frame = draw_trajectory(self, frame, trajectory)
        return frame

    def world_to_pixels(self, xy: ArrayLike) -> NDArray[np.float64]:
        """Project world positions to pixel coordinates of the last rendered frame.

        Parameters
        ----------
        xy : array_like of shape (n, 2)
            World positions [m].

        Returns
        -------
        ndarray of shape (n, 2)
            Pixel coordinates ``(column, row)`` [px] in highway-env's viewer (``WorldSurface``).
        """
        viewer = getattr(self.unwrapped, "viewer", None)
        if viewer is None:
            raise ParameterError("Render a frame before projecting world coordinates to pixels.")
        surface = viewer.sim_surface
        pts = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        return (pts - np.asarray(surface.origin, dtype=np.float64)) * float(surface.scaling)

    def close(self) -> None:
        """Close the environment (and its viewer)."""
        self.env.close()


def make_highway_env(env_id: str, *, config: dict[str, Any] | None = None,
                     render_mode: str | None = None) -> gym.Env[Any, Any]:
    """Create a highway-env environment by id, with a clear error for unknown ids.

    Parameters
    ----------
    env_id : str
        A registered highway-env id such as ``"highway-fast-v0"``.
    config : dict, optional
        Configuration overrides.
    render_mode : str, optional
        Gymnasium render mode.

    Returns
    -------
    gymnasium.Env
        The environment; its ``unwrapped`` is a highway-env :class:`AbstractEnv`.

    Raises
    ------
    ParameterError
        If the id is unknown or not a highway-env environment.
    """
    import highway_env  # noqa: F401  (registers the ids)

    if not isinstance(env_id, str) or env_id not in gym.registry:
        raise ParameterError(
            f"Unknown highway-env id {env_id!r}; expected one of {', '.join(SUPPORTED_ENVS)}."
        )
    kwargs: dict[str, Any] = {"render_mode": render_mode}
    if config:
        kwargs["config"] = dict(config)
    record_traffic_defaults()
    with warnings.catch_warnings():
        # merge-v0, roundabout-v0 and intersection-v0 have newer versions; we use these on purpose.
        warnings.filterwarnings("ignore", message=".*is out of date.*")
        try:
            env = gym.make(env_id, **kwargs)
        except TypeError as exc:  # lane-keeping-v0: LaneKeepingEnv.__init__ takes no render_mode
            if "render_mode" not in str(exc):
                raise
            kwargs.pop("render_mode")
            env = gym.make(env_id, **kwargs)
            env.unwrapped.render_mode = render_mode
    if not isinstance(env.unwrapped, AbstractEnv):
        env.close()
        raise ParameterError(f"{env_id!r} is not a highway-env environment; expected one of "
                             f"{', '.join(SUPPORTED_ENVS)}.")
    return env


def lane_following_trajectory(
    driver: TrajectoryDriver,
    horizon_s: float,
    *,
    speed: float | None = None,
    dt: float = 0.1,
    lateral: float | None = None,
) -> NDArray[np.float64]:
    """Build a constant-speed trajectory along the ego's current lane (and the lanes that follow it).

    The speed is constant along the lanes' longitudinal coordinate; on lanes whose coordinate is
    not the arc length (highway-env's sine lanes) the speed column holds the resulting path speed.
    Where the next road's lane does not start at the end of the current one (roundabout entries),
    the lateral gap is faded out over 15 m.

    Parameters
    ----------
    driver : TrajectoryDriver
        A reset driver; the trajectory starts at its ego's longitudinal lane position.
    horizon_s : float
        Length of the trajectory [s].
    speed : float, optional
        Constant speed [m/s]; default the ego's current speed.
    dt : float
        Sample step [s].
    lateral : float, optional
        Lateral offset from the lane centre [m] (left positive in highway-env's lane frame);
        default the ego's current offset, so the trajectory starts exactly at the ego.

    Returns
    -------
    ndarray of shape (n, 5)
        Rows ``[t, x, y, theta, v]``, ``t`` relative to now from 0 [s].
    """
    if not (math.isfinite(horizon_s) and horizon_s > 0):
        raise ParameterError(f"The 'horizon_s' parameter must be a positive finite float [s]. Got {horizon_s!r}.")
    if not (math.isfinite(dt) and dt > 0):
        raise ParameterError(f"The 'dt' parameter must be a positive finite float [s]. Got {dt!r}.")
    ego = driver.ego
    network = driver.road.network
    v = float(ego.speed if speed is None else speed)
    lane_index = ego.lane_index
    lane = network.get_lane(lane_index)
    s0, lat0 = lane.local_coordinates(ego.position)
    lat = float(lat0 if lateral is None else lateral)
    route = list(getattr(ego, "route", None) or [])
    n = int(math.floor(horizon_s / dt + 1e-9)) + 1
    t = np.arange(n) * dt
    out = np.empty((n, 5))
    s = float(s0)
    extra, extra_at, blend = 0.0, 0.0, 15.0  # lateral mismatch at a lane switch [m], where [m], fade [m]
    for i in range(n):
        if i > 0:
            s += v * dt
        while s > lane.length:
            end = lane.position(lane.length, lat + _fade(extra, s - extra_at, blend))
            next_index = network.next_lane(lane_index, route=route, position=end,
                                           np_random=np.random.RandomState(0))
            if next_index == lane_index:
                break  # dead end: keep extending the last lane
            next_lane = network.get_lane(next_index)
            # Lanes of the next road need not start where this one ends (roundabout entries):
            # continue from the end point's projection on the next lane and fade the lateral gap.
            s_new, lat_new = next_lane.local_coordinates(end)
            s = s - lane.length + float(s_new)
            extra, extra_at = float(lat_new) - lat, float(s_new)
            lane_index, lane = next_index, next_lane
        pos = lane.position(s, lat + _fade(extra, s - extra_at, blend))
        out[i] = (t[i], pos[0], pos[1], lane.heading_at(s), v)
    theta = np.unwrap(out[:, 3])
    out[:, 3] = theta + 2 * np.pi * np.round((float(ego.heading) - theta[0]) / (2 * np.pi))
    if lateral is None:
        out[0, 1:3] = ego.position
    if n >= 3:
        # Curved lanes (sine lanes) parametrise position by a base length, not arc length: take the
        # speed column from the positions so that the plan is kinematically consistent.
        path_speed = np.hypot(np.gradient(out[:, 1], t), np.gradient(out[:, 2], t))
        curved = np.abs(path_speed - v) > 1e-6 * max(v, 1.0)
        out[curved, 4] = path_speed[curved]
        if v > 0.1:
            # Headings of the driven path (the lateral fade bends it away from the lane heading).
            course = np.unwrap(np.arctan2(np.gradient(out[:, 2], t), np.gradient(out[:, 1], t)))
            out[:, 3] = course + 2 * np.pi * np.round((out[0, 3] - course[0]) / (2 * np.pi))
    return out


def _fade(amount: float, distance: float, length: float) -> float:
    """Linear fade of a lateral offset to zero over ``length`` metres travelled."""
    return amount * max(0.0, 1.0 - max(distance, 0.0) / length)
