"""Action and observation wrappers of :class:`~sim._envs.PrimitiveEnv` for RL libraries.

:class:`DiscretePrimitiveActions`
    ``Discrete(N)`` over a fixed list of choices, in this order:

    1. *lane choices* (``keep_lane=True``, the default): for every lane target in ``lanes`` (default ``(0,)``,
       "keep lane"; ``-1`` / ``+1`` the neighbour lanes) and every speed change in ``speed_changes`` [m/s]
       (default ``(0.0,)``), one choice lasting ``lane_duration`` [s] (default 1 s). At step time its heading
       goal is computed from the road by :meth:`PrimitiveEnv.lane_goal` (steer towards the target lane's
       centre) and it is driven by :meth:`PrimitiveEnv.fitting_primitive`, the most common primitive whose range
       holds that goal. Index 0 is "keep lane, keep speed".
    2. *the primitive grid*: for every primitive in ``primitives`` (default all), ``n_goal`` evenly spaced values
       per goal dimension inside the env's range of that primitive (``PrimitiveEnv.bounds``: its training range
       cut to the road) times ``n_duration`` durations inside its duration range (defaults 3 × 3 × 2 = 18
       choices per primitive; ``n = 1`` is the midpoint).

    With the bundled 16-primitive library the default is 1 + 288 = 289 choices; ``primitives=()`` leaves only the
    lane choices (``lanes=(-1, 0, 1)`` and five speed changes give 15).
:class:`FlatBoxActions`
    ``Box([-1, 1]^4)``: ``a[0]`` picks the primitive (``[-1, 1]`` split into M equal bins), and ``a[1:3]``,
    ``a[3]`` map affinely onto the chosen primitive's goal and duration ranges in the env (``PrimitiveEnv.bounds``),
    so the env never clips a goal or duration to the primitive (only a target speed past the road's limit).
:class:`TimeFeatureObservation`
    Flattens a ``Box`` observation and appends the remaining time as a fraction of the time limit, in ``[0, 1]``
    (a time-limited task is not Markov without it).
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray

from mplib.errors import ParameterError

__all__ = ["DiscretePrimitiveActions", "FlatBoxActions", "TimeFeatureObservation"]


def _primitive_env(env: gym.Env[Any, Any]) -> Any:
    inner = env.unwrapped
    if getattr(inner, "library", None) is None or getattr(inner, "bounds", None) is None:
        raise ParameterError("This wrapper needs a PrimitiveEnv (an env with 'library' and 'bounds' attributes).")
    return inner


def _small_int(name: str, value: Any, lo: int, hi: int) -> int:
    if not isinstance(value, int | np.integer) or isinstance(value, bool) or not lo <= value <= hi:
        raise ParameterError(f"The '{name}' parameter of DiscretePrimitiveActions must be an int in [{lo}, {hi}]. "
                             f"Got {value!r} instead.")
    return int(value)


class DiscretePrimitiveActions(gym.ActionWrapper[Any, np.int64, dict[str, Any]]):
    """Discrete actions: lane choices, then a grid of retargeted primitives (see the module docstring).

    Parameters
    ----------
    env : gymnasium.Env
        A :class:`~sim._envs.PrimitiveEnv` (possibly wrapped).
    n_goal : int
        Grid values per goal dimension (inside each primitive's range; ``1`` = the midpoint), in [1, 20].
    n_duration : int
        Grid values of the duration (inside each primitive's range; ``1`` = the midpoint), in [1, 20].
    keep_lane : bool
        Add the lane choices first.
    lanes : sequence of int
        Lane targets of the lane choices: ``0`` keep lane, ``-1`` / ``+1`` the neighbour with the lower / higher
        index.
    speed_changes : sequence of float
        ``Δv_T`` of the lane choices [m/s].
    lane_duration : float
        Duration of a lane choice [s].
    primitives : sequence of int, optional
        Primitives of the grid (default all; ``()`` none).

    Attributes
    ----------
    actions : list of dict
        The choice of each index: a PrimitiveEnv action ``{"primitive", "goal", "duration"}``, or for a lane
        choice ``{"lane", "speed_change", "duration"}`` (resolved at step time).
    labels : list of str
        A short description of each choice.
    """

    def __init__(self, env: gym.Env[Any, Any], n_goal: int = 3, n_duration: int = 2, *, keep_lane: bool = True,
                 lanes: Sequence[int] = (0,), speed_changes: Sequence[float] = (0.0,), lane_duration: float = 1.0,
                 primitives: Sequence[int] | None = None) -> None:
        n_goal = _small_int("n_goal", n_goal, 1, 20)
        n_duration = _small_int("n_duration", n_duration, 1, 20)
        super().__init__(env)
        inner = _primitive_env(env)
        b = inner.bounds
        n_prims = len(inner.library)
        if primitives is None:
            primitives = range(n_prims)
        chosen = [_small_int("primitives", m, 0, n_prims - 1) for m in primitives]
        lanes = [_small_int("lanes", lane, -1, 1) for lane in lanes]
        speeds = np.asarray(list(speed_changes), dtype=np.float64) if len(speed_changes) else np.zeros(0)
        if not np.all(np.isfinite(speeds)) or any(isinstance(s, bool | str) for s in speed_changes):
            raise ParameterError(f"The 'speed_changes' of DiscretePrimitiveActions must be finite numbers [m/s]. "
                                 f"Got {speed_changes!r} instead.")
        if isinstance(lane_duration, bool) or not isinstance(lane_duration, int | float) \
                or not 0 < float(lane_duration) <= 60:
            raise ParameterError(f"The 'lane_duration' of DiscretePrimitiveActions must be a number in (0, 60] [s]. "
                                 f"Got {lane_duration!r} instead.")

        def grid(lo: float, hi: float, n: int) -> NDArray[np.float64]:
            return np.array([(lo + hi) / 2.0]) if n == 1 else np.linspace(lo, hi, n)

        self.actions: list[dict[str, Any]] = []
        self.labels: list[str] = []
        if keep_lane:
            names = {-1: "lane -1", 0: "keep lane", 1: "lane +1"}
            for lane, dv in itertools.product(lanes, speeds):
                self.actions.append({"lane": lane, "speed_change": float(dv), "duration": float(lane_duration)})
                self.labels.append(f"{names[lane]}, dv {dv:+.1f} m/s, {float(lane_duration):.1f} s")
        for m in chosen:
            g0 = grid(b.goal_min[m, 0], b.goal_max[m, 0], n_goal)
            g1 = grid(b.goal_min[m, 1], b.goal_max[m, 1], n_goal)
            durations = grid(b.duration_min[m], b.duration_max[m], n_duration)
            for a, v, d in itertools.product(g0, g1, durations):
                self.actions.append({
                    "primitive": m,
                    "goal": np.array([a, v], dtype=np.float32),
                    "duration": np.array([d], dtype=np.float32),
                })
                self.labels.append(f"primitive {m}, goal ({a:+.3f} rad, {v:+.1f} m/s), {d:.1f} s")
        if not self.actions:
            raise ParameterError("DiscretePrimitiveActions has no choice: give primitives or keep_lane=True.")
        self.action_space = spaces.Discrete(len(self.actions))

    def action(self, action: np.int64 | int) -> dict[str, Any]:
        """Map a discrete index to its PrimitiveEnv action."""
        arr = np.asarray(action)
        if arr.size != 1 or arr.dtype.kind not in "iu" or not 0 <= int(arr.reshape(-1)[0]) < len(self.actions):
            raise ParameterError(
                f"A DiscretePrimitiveActions action must be an int in [0, {len(self.actions) - 1}]. "
                f"Got {action!r} instead."
            )
        chosen = self.actions[int(arr.reshape(-1)[0])]
        if "lane" in chosen:
            inner = self.env.unwrapped
            duration = chosen["duration"]
            goal = inner.lane_goal(chosen["lane"], chosen["speed_change"], duration)  # type: ignore[attr-defined]
            m = inner.fitting_primitive(goal, duration)  # type: ignore[attr-defined]
            return {"primitive": m, "goal": goal, "duration": np.array([duration])}
        return {"primitive": chosen["primitive"], "goal": chosen["goal"].copy(),
                "duration": chosen["duration"].copy()}


class FlatBoxActions(gym.ActionWrapper[Any, NDArray[np.float32], dict[str, Any]]):
    """A flat normalised ``Box([-1, 1]^4)`` action: primitive selector, goal (2) and duration.

    Parameters
    ----------
    env : gymnasium.Env
        A :class:`~sim._envs.PrimitiveEnv` (possibly wrapped).
    """

    def __init__(self, env: gym.Env[Any, Any]) -> None:
        super().__init__(env)
        inner = _primitive_env(env)
        b = inner.bounds
        self._gmin, self._gmax, self._dmin, self._dmax = b.goal_min, b.goal_max, b.duration_min, b.duration_max
        self._m = len(inner.library)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(4,), dtype=np.float32)

    def action(self, action: NDArray[np.float32]) -> dict[str, Any]:
        """Map ``a ∈ [-1, 1]^4`` to ``{"primitive", "goal", "duration"}`` (values outside are clipped)."""
        a = np.asarray(action)
        if a.dtype.kind not in "iuf" or a.size != 4 or not np.all(np.isfinite(a.astype(np.float64))):
            raise ParameterError(f"A FlatBoxActions action must be 4 finite numbers. Got {action!r} instead.")
        a = np.clip(a.astype(np.float64).reshape(-1), -1.0, 1.0)
        m = min(int((a[0] + 1.0) / 2.0 * self._m), self._m - 1)
        u = (a[1:] + 1.0) / 2.0
        goal = self._gmin[m] + u[:2] * (self._gmax[m] - self._gmin[m])
        duration = self._dmin[m] + u[2] * (self._dmax[m] - self._dmin[m])
        # Guard against the last ulp of rounding so the env never reports a clip.
        goal = np.clip(goal, self._gmin[m], self._gmax[m])
        duration = float(np.clip(duration, self._dmin[m], self._dmax[m]))
        return {"primitive": m, "goal": goal, "duration": np.array([duration])}


class TimeFeatureObservation(gym.ObservationWrapper[NDArray[np.float32], Any, Any]):
    """Flatten a ``Box`` observation and append the remaining time fraction ``time_left / time_limit``.

    Parameters
    ----------
    env : gymnasium.Env
        A :class:`~sim._envs.PrimitiveEnv` (possibly wrapped) with a ``Box`` observation space.
    """

    def __init__(self, env: gym.Env[Any, Any]) -> None:
        super().__init__(env)
        inner = _primitive_env(env)
        space = env.observation_space
        if not isinstance(space, spaces.Box):
            raise ParameterError(f"TimeFeatureObservation needs a Box observation space. Got {space!r} instead.")
        self._inner = inner
        low = np.append(np.asarray(space.low, np.float32).reshape(-1), np.float32(0.0))
        high = np.append(np.asarray(space.high, np.float32).reshape(-1), np.float32(1.0))
        self.observation_space = spaces.Box(low, high, dtype=np.float32)

    def observation(self, observation: Any) -> NDArray[np.float32]:
        """Return the flattened observation with the remaining time fraction appended, shape (n + 1,)."""
        frac = self._inner.time_left / self._inner.time_limit
        flat = np.asarray(observation, dtype=np.float32).reshape(-1)
        return np.append(flat, np.float32(min(max(frac, 0.0), 1.0)))
