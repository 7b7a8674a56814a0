"""Action wrappers of :class:`~sim._envs.PrimitiveEnv` for RL libraries.

:class:`DiscretePrimitiveActions`
    ``Discrete(N)`` over a fixed grid of ``(primitive, goal, duration)``: for every primitive,
    ``n_goal`` evenly spaced values per goal dimension inside its own ``[goal_min, goal_max]``
    times ``n_duration`` durations inside ``[duration_min, duration_max]`` (defaults 3 × 3 × 2 = 18
    actions per primitive).
:class:`FlatBoxActions`
    ``Box([-1, 1]^4)``: ``a[0]`` picks the primitive (``[-1, 1]`` split into M equal bins), and
    ``a[1:3]``, ``a[3]`` map affinely onto the chosen primitive's goal and duration ranges, so every
    action is inside its primitive's range (nothing is ever clipped by the env).
"""

from __future__ import annotations

import itertools
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray

from mplib.errors import ParameterError

__all__ = ["DiscretePrimitiveActions", "FlatBoxActions"]


def _library_ranges(env: gym.Env[Any, Any]) -> tuple[Any, NDArray[np.float64], NDArray[np.float64],
                                                     NDArray[np.float64], NDArray[np.float64]]:
    library = getattr(env.unwrapped, "library", None)
    if library is None:
        raise ParameterError("This wrapper needs a PrimitiveEnv (an env with a 'library' attribute).")
    prims = library.primitives
    return (
        library,
        np.array([p.goal_min for p in prims], dtype=np.float64),
        np.array([p.goal_max for p in prims], dtype=np.float64),
        np.array([p.duration_min for p in prims], dtype=np.float64),
        np.array([p.duration_max for p in prims], dtype=np.float64),
    )


class DiscretePrimitiveActions(gym.ActionWrapper[Any, np.int64, dict[str, Any]]):
    """Discrete actions over a grid of retargeted primitives.

    Parameters
    ----------
    env : gymnasium.Env
        A :class:`~sim._envs.PrimitiveEnv` (possibly wrapped).
    n_goal : int
        Grid values per goal dimension (inside each primitive's range; ``1`` = the midpoint).
    n_duration : int
        Grid values of the duration (inside each primitive's range; ``1`` = the midpoint).

    Attributes
    ----------
    actions : list of dict
        The PrimitiveEnv action of each discrete index.
    """

    def __init__(self, env: gym.Env[Any, Any], n_goal: int = 3, n_duration: int = 2) -> None:
        for name, value in (("n_goal", n_goal), ("n_duration", n_duration)):
            if not isinstance(value, int) or isinstance(value, bool) or not 1 <= value <= 20:
                raise ParameterError(
                    f"The '{name}' parameter of DiscretePrimitiveActions must be an int in [1, 20]. "
                    f"Got {value!r} instead."
                )
        super().__init__(env)
        library, gmin, gmax, dmin, dmax = _library_ranges(env)

        def grid(lo: float, hi: float, n: int) -> NDArray[np.float64]:
            return np.array([(lo + hi) / 2.0]) if n == 1 else np.linspace(lo, hi, n)

        self.actions: list[dict[str, Any]] = []
        for m in range(len(library)):
            g0 = grid(gmin[m, 0], gmax[m, 0], n_goal)
            g1 = grid(gmin[m, 1], gmax[m, 1], n_goal)
            durations = grid(dmin[m], dmax[m], n_duration)
            for a, b, d in itertools.product(g0, g1, durations):
                self.actions.append({
                    "primitive": m,
                    "goal": np.array([a, b], dtype=np.float32),
                    "duration": np.array([d], dtype=np.float32),
                })
        self.action_space = spaces.Discrete(len(self.actions))

    def action(self, action: np.int64 | int) -> dict[str, Any]:
        """Map a discrete index to its PrimitiveEnv action."""
        index = int(np.asarray(action).reshape(-1)[0])
        if not 0 <= index < len(self.actions):
            raise ParameterError(
                f"A DiscretePrimitiveActions action must be an int in [0, {len(self.actions) - 1}]. "
                f"Got {action!r} instead."
            )
        chosen = self.actions[index]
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
        library, self._gmin, self._gmax, self._dmin, self._dmax = _library_ranges(env)
        self._m = len(library)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(4,), dtype=np.float32)

    def action(self, action: NDArray[np.float32]) -> dict[str, Any]:
        """Map ``a ∈ [-1, 1]^4`` to ``{"primitive", "goal", "duration"}`` (values outside are clipped)."""
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        if a.shape != (4,) or not np.all(np.isfinite(a)):
            raise ParameterError(f"A FlatBoxActions action must be 4 finite numbers. Got {action!r} instead.")
        a = np.clip(a, -1.0, 1.0)
        m = min(int((a[0] + 1.0) / 2.0 * self._m), self._m - 1)
        u = (a[1:] + 1.0) / 2.0
        goal = self._gmin[m] + u[:2] * (self._gmax[m] - self._gmin[m])
        duration = self._dmin[m] + u[2] * (self._dmax[m] - self._dmin[m])
        # Guard against the last ulp of rounding so the env never reports a clip.
        goal = np.clip(goal, self._gmin[m], self._gmax[m])
        duration = float(np.clip(duration, self._dmin[m], self._dmax[m]))
        return {"primitive": m, "goal": goal, "duration": np.array([duration])}
