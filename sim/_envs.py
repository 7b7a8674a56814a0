"""A gymnasium environment whose actions are retargeted motion primitives.

One action of :class:`PrimitiveEnv` is ``{"primitive": m, "goal": g, "duration": T}``: primitive
``m`` of a :class:`~mplib._library.MotionPrimitiveLibrary`, retargeted to the goal
``g = [Δθ_T, Δv_T]`` ([rad], [m/s]) and duration ``T`` [s] from the ego's current heading and
speed (``y0 = 0``, DMP time scaling τ = 1/T), rolled out by the library, turned into a kinematic
trajectory by :func:`mplib._dmp.to_kinematic` and driven in closed loop by a
:class:`~sim._driver.TrajectoryDriver` for ``T`` seconds (less if the ego crashes, leaves the road
or the time limit comes first).

Action validation
    Clipped (and reported in ``info["clipped"]``, with the requested values in
    ``info["requested"]``): a finite goal outside primitive ``m``'s own training range
    ``[goal_min, goal_max]``, a finite positive duration outside ``[duration_min, duration_max]``.
    Rejected with :class:`~mplib.errors.ParameterError`: a primitive index that is not an integer
    in ``[0, M)``, a goal that is not two finite numbers, a duration that is NaN, infinite or not
    positive. Every action sampled from ``action_space`` is valid; the space's bounds are the
    union of the primitives' ranges, so such an action may still be clipped to its primitive's.

Reward
    highway-env's own reward of the underlying environment, evaluated after every simulation
    frame and accumulated as ``Σ r · dt_sim · policy_frequency`` over the step (see
    :mod:`sim._driver`): a 1 s primitive in an env deciding at 1 Hz earns about one highway-env
    step's reward, a longer primitive proportionally more.

Episode end
    ``terminated`` when the ego crashed, left the road, or the underlying env's own termination
    holds (merge: end of the road; intersection: arrived); ``truncated`` when the env's time limit
    ``config["duration"]`` [s] is reached.
"""

from __future__ import annotations

import math
from os import PathLike
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray

from mplib import MotionPrimitiveLibrary, primitive_trajectory
from mplib.errors import ParameterError
from sim._driver import TrajectoryDriver
from sim._vehicle import BeyondEnd, Mode

__all__ = ["PrimitiveEnv", "TrajectoryInfo", "resolve_library"]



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


class PrimitiveEnv(gym.Env[Any, dict[str, Any]]):
    """highway-env driven by retargeted motion primitives (see the module docstring).

    Parameters
    ----------
    env_id : str
        Underlying highway-env id, e.g. ``"highway-fast-v0"``.
    library : MotionPrimitiveLibrary, str, path-like or None
        The primitives; a path is loaded with ``MotionPrimitiveLibrary.load``; ``None`` uses
        :func:`mplib.bundled_library`, the project's one default library.
    mode : {"kinematic", "dynamic"}
        How the ego follows each primitive's trajectory (see :mod:`sim._vehicle`).
    config : dict, optional
        highway-env configuration overrides; ``config["observation"]`` selects the observation
        type (default: the env's, ``Kinematics`` for highway).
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
    """

    metadata: dict[str, Any] = {"render_modes": ["rgb_array"], "render_fps": 15}

    def __init__(
        self,
        env_id: str = "highway-fast-v0",
        library: Any = None,
        *,
        mode: Mode = "kinematic",
        config: dict[str, Any] | None = None,
        render_mode: str | None = None,
        plan_dt: float | None = None,
        beyond_end: BeyondEnd = "extrapolate",
    ) -> None:
        super().__init__()
        self.library = resolve_library(library)
        if plan_dt is None:
            plan_dt = float(self.library.dt)
        if not (isinstance(plan_dt, int | float) and math.isfinite(plan_dt) and plan_dt > 0):
            raise ParameterError(
                f"The 'plan_dt' parameter of PrimitiveEnv must be a positive finite float [s]. Got {plan_dt!r}."
            )
        self.plan_dt = float(plan_dt)
        self.render_mode = render_mode
        self.driver = TrajectoryDriver(env_id, mode=mode, config=config, render_mode=render_mode,
                                       beyond_end=beyond_end)
        self.env_id = env_id
        self.metadata = {**type(self).metadata, "render_fps": self.driver.simulation_frequency}
        self.observation_space = self.driver.env.observation_space
        goal_low, goal_high = self.library.goal_bounds()
        d_low, d_high = self.library.duration_bounds()
        self.action_space = spaces.Dict(
            {
                "primitive": spaces.Discrete(len(self.library)),
                "goal": spaces.Box(np.asarray(goal_low, np.float32), np.asarray(goal_high, np.float32),
                                   shape=(2,), dtype=np.float32),
                "duration": spaces.Box(np.float32(d_low), np.float32(d_high), shape=(1,), dtype=np.float32),
            }
        )
        self._goal_min = np.array([p.goal_min for p in self.library.primitives], dtype=np.float64)
        self._goal_max = np.array([p.goal_max for p in self.library.primitives], dtype=np.float64)
        self._dur_min = np.array([p.duration_min for p in self.library.primitives], dtype=np.float64)
        self._dur_max = np.array([p.duration_max for p in self.library.primitives], dtype=np.float64)
        self._plan: NDArray[np.float64] | None = None

    # -- gymnasium API ---------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
        """Reset the traffic scene (seeded by ``seed``) and return the first observation and info.

        ``options`` is passed to highway-env's reset (e.g. ``{"config": {...}}``).
        """
        super().reset(seed=seed)
        self.driver.reset(seed=seed, options=options)
        self._plan = None
        ego = self.driver.ego
        info = {"speed": float(ego.speed), "crashed": bool(ego.crashed), "time": self.driver.time}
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
            For a bad index, a non-finite goal or a non-finite or non-positive duration.
        """
        if not isinstance(action, dict) or not {"primitive", "goal", "duration"} <= set(action):
            raise ParameterError(
                "A PrimitiveEnv action must be a dict with keys 'primitive', 'goal' and 'duration'. "
                f"Got {action!r} instead."
            )
        m_raw = np.asarray(action["primitive"])
        m_count = len(self.library)
        if m_raw.size != 1 or m_raw.dtype.kind not in "iu" or not 0 <= int(m_raw.reshape(-1)[0]) < m_count:
            raise ParameterError(
                f"The 'primitive' of a PrimitiveEnv action must be an int in [0, {m_count - 1}]. "
                f"Got {action['primitive']!r} instead."
            )
        m = int(m_raw.reshape(-1)[0])
        try:
            goal = np.asarray(action["goal"], dtype=np.float64).reshape(-1)
        except (TypeError, ValueError):
            goal = np.full(1, np.nan)
        if goal.shape != (2,) or not np.all(np.isfinite(goal)):
            raise ParameterError(
                "The 'goal' of a PrimitiveEnv action must be two finite numbers [Δθ_T rad, Δv_T m/s]. "
                f"Got {action['goal']!r} instead."
            )
        try:
            dur_arr = np.asarray(action["duration"], dtype=np.float64).reshape(-1)
        except (TypeError, ValueError):
            dur_arr = np.full(1, np.nan)
        if dur_arr.shape != (1,) or not math.isfinite(dur_arr[0]) or dur_arr[0] <= 0:
            raise ParameterError(
                "The 'duration' of a PrimitiveEnv action must be one positive finite number [s]. "
                f"Got {action['duration']!r} instead."
            )
        duration = float(dur_arr[0])
        clipped: dict[str, Any] = {}
        goal_c = np.clip(goal, self._goal_min[m], self._goal_max[m])
        if not np.array_equal(goal_c, goal):
            clipped["goal"] = goal.copy()
        dur_c = float(np.clip(duration, self._dur_min[m], self._dur_max[m]))
        if dur_c != duration:
            clipped["duration"] = duration
        return m, goal_c, dur_c, clipped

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
            ``info`` holds ``executed`` (k+1, 5) ``[t, x, y, theta, v]`` and ``plan`` (n, 5) (absolute
            ``t``) as :class:`TrajectoryInfo` (``np.asarray`` gives the array), ``speed`` [m/s],
            ``crashed``, ``offroad``, ``time`` [s], ``primitive``, ``goal``, ``duration``,
            ``tracking_error`` [m], ``clipped`` (bool) and, when clipped, ``requested``.
        """
        m, goal, duration, clipped = self.validate_action(action)
        driver = self.driver
        plan = self.plan(m, goal, duration)
        remaining = driver.duration - driver.time
        drive_s = min(duration, remaining) if remaining > 0.5 * driver.dt_sim else driver.dt_sim
        result = driver.follow(plan, drive_s, stop_on_crash=True, stop_on_offroad=True)
        plan_abs = plan.copy()
        plan_abs[:, 0] += result.executed[0, 0]
        self._plan = plan_abs
        terminated = bool(result.crashed or result.offroad or result.terminated)
        truncated = bool(not terminated and driver.time >= driver.duration - 1e-9)
        ego = driver.ego
        info: dict[str, Any] = {
            "executed": TrajectoryInfo(result.executed),
            "plan": TrajectoryInfo(plan_abs),
            "speed": float(ego.speed),
            "crashed": bool(result.crashed),
            "offroad": bool(result.offroad),
            "time": driver.time,
            "primitive": m,
            "goal": goal,
            "duration": duration,
            "tracking_error": result.tracking_error,
            "clipped": bool(clipped),
        }
        if clipped:
            info["requested"] = clipped
        return driver.observe(), float(result.reward), terminated, truncated, info

    def render(self) -> NDArray[np.uint8] | None:
        """Return the current scene (with the last plan drawn) when ``render_mode="rgb_array"``."""
        if self.render_mode != "rgb_array":
            return None
        return self.driver.frame(self._plan)

    def close(self) -> None:
        """Close the underlying highway-env environment."""
        self.driver.close()
