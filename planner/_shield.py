"""A safety shield for externally chosen trajectories (an RL agent's primitives, a user's plan).

Alshiekh, Bloem, Ehlers, Könighofer, Niekum, Topcu (2018), "Safe Reinforcement Learning via Shielding": a
shield sits between an agent and the world, lets every action through that the safety specification allows
and replaces the others by a safe one. Here the specification is the planner's own check
(:func:`planner._search.build_context`): no box overlap with the predicted road users (IDM prediction by
default) and the RSS safe distance (:mod:`planner._safety`) to every leader and new follower, at every sample.

A proposed trajectory ``(n, 5)`` passes when it *and a continuation* pass: after its end the ego must still be
able to stop, so it is extended to the planner's horizon by an ``emergency_decel`` stop straight along its end
heading (the same test the search applies to a plan it cannot verify to the horizon). A trajectory that fails
is replaced by the gentlest in-lane braking plan (``comfort_decel`` .. ``emergency_decel``) that passes, else
by the planner's own emergency braking (:func:`planner._search.emergency_plan`: ``emergency_decel``, or the
vehicle's limit ``max_brake`` where only that avoids a predicted box overlap), never backing away
(``max_reverse_speed`` is 0 here: the agent's next primitive starts from the ego's speed, which must not be
negative). Braking in lane is
always allowed by RSS (the followers keep their own distance), so the replacement is the responsible action
even where it cannot be verified.

What the shield does not check: the road (leaving it is the agent's own affair and ends the episode) and
comfort. It sees only what the prediction sees (see :func:`planner.predict_idm`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from planner._config import PlannerConfig
from planner._search import _plan_collides, _with_hard_stop, braking_plan, build_context, emergency_plan
from planner._world import WorldState

__all__ = ["SafetyShield", "ShieldDecision"]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class ShieldDecision:
    """What the shield did with one proposed trajectory.

    Attributes
    ----------
    plan : ndarray of shape (n, 5)
        The trajectory to execute, ``[t, x, y, θ, v]`` with ``t`` from 0 [s]: the proposal itself when it
        passed, else the replacement (on the planner's time step, ``horizon_s`` long).
    intervened : bool
        Whether the proposal was replaced.
    emergency : bool
        Whether even the gentlest braking failed and the strongest braking was used.
    """

    plan: FloatArray
    intervened: bool
    emergency: bool = False


def resample(plan: FloatArray, dt: float) -> FloatArray:
    """``plan`` ``(n, 5)`` ``[t, x, y, θ, v]`` (t from 0) on the grid ``0, dt, 2 dt, ...`` up to its end."""
    t = plan[:, 0]
    n = int(math.floor(float(t[-1]) / dt + 1e-9)) + 1
    grid = np.arange(max(n, 1)) * dt
    theta = np.unwrap(plan[:, 3])
    return np.column_stack([grid] + [np.interp(grid, t, col) for col in (plan[:, 1], plan[:, 2], theta, plan[:, 4])])


class SafetyShield:
    """Pass safe trajectories, replace unsafe ones by in-lane braking (see the module docstring).

    Parameters
    ----------
    config : PlannerConfig, optional
        The checks' parameters: ``dt``, ``horizon_s``, the margins, ``prediction``, ``rss`` and the RSS bounds,
        ``comfort_decel``, ``emergency_decel`` and ``max_brake``.

    Examples
    --------
    >>> shield = SafetyShield()                      # doctest: +SKIP
    >>> decision = shield(world_state, trajectory)   # doctest: +SKIP
    >>> decision.intervened                          # doctest: +SKIP
    False
    """

    def __init__(self, config: PlannerConfig | None = None) -> None:
        self.config = config if config is not None else PlannerConfig()

    def __call__(self, state: WorldState, plan: FloatArray) -> ShieldDecision:
        """Check ``plan`` ``(n, 5)`` (``t`` from 0, starting at the ego state) against the scene ``state``."""
        cfg = self.config
        state.validate()
        plan = np.asarray(plan, dtype=np.float64)
        if plan.ndim != 2 or plan.shape[1] != 5 or plan.shape[0] < 1 or not np.all(np.isfinite(plan)):
            raise ValueError(f"SafetyShield expects a finite (n, 5) trajectory [t, x, y, θ, v]; got shape "
                             f"{plan.shape}.")
        horizon_k = int(round(cfg.horizon_s / cfg.dt))
        ctx = build_context(state, cfg, cfg.horizon_s + cfg.dt)
        proposal = resample(plan, cfg.dt)[: horizon_k + 1]
        if not _plan_collides(ctx, cfg, _with_hard_stop(proposal, horizon_k, cfg)):
            return ShieldDecision(plan=plan, intervened=False)
        brake = braking_plan(ctx, cfg)
        if brake is not None:
            return ShieldDecision(plan=brake, intervened=True)
        return ShieldDecision(plan=emergency_plan(ctx, replace(cfg, max_reverse_speed=0.0)), intervened=True,
                              emergency=True)
