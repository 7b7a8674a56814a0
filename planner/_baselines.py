"""The planner protocol and two baselines: constant speed in lane, and highway-env's IDM/MOBIL.

:class:`IdlePlanner` keeps the current speed and follows the centre line of the ego's lane (along its
route), like highway-env's ``IDLE`` action.

:class:`IDMPlanner` lets highway-env's own :class:`~highway_env.vehicle.behavior.IDMVehicle` (IDM for
speed, MOBIL for lane changes) drive the ego, through the same closed loop as every other planner. It
keeps a *shadow* ``IDMVehicle`` whose decision state (target lane, target speed, lane-change timer,
route) persists across decisions. At each decision the shadow is put at the ego's measured state, takes
the ego's place in ``road.vehicles`` for the duration of its ``act()`` (so that its neighbour search
sees the real traffic and not the ego itself), and is stepped for one simulation frame; the plan is that
frame, then constant speed and heading. Replanning every frame (``replan_period_s = dt_sim``, which
:func:`planner.evaluate` uses for this policy) reproduces an IDM/MOBIL ego exactly: IDM vehicles also
decide once per frame. Its target speed is the ego's initial speed, as ``IDMVehicle.create_from`` sets it
for highway-env's own ego.
"""

from __future__ import annotations

import math
from typing import Protocol, runtime_checkable

import numpy as np
from highway_env.vehicle.behavior import IDMVehicle
from numpy.typing import NDArray

from planner._config import PlannerConfig
from planner._road import reference_path
from planner._search import lane_following_plan
from planner._world import WorldState

__all__ = ["Planner", "IdlePlanner", "IDMPlanner"]

FloatArray = NDArray[np.float64]


@runtime_checkable
class Planner(Protocol):
    """Anything that turns a :class:`WorldState` into a trajectory."""

    def plan(self, state: WorldState) -> FloatArray:
        """Return a trajectory of shape (n, 5), rows ``[t, x, y, θ, v]``, ``t`` relative to now from 0."""
        ...

    def reset(self) -> None:
        """Forget per-episode state."""
        ...


class IdlePlanner:
    """Constant speed along the centre line of the ego's lane (and route).

    Parameters
    ----------
    config : PlannerConfig, optional
        Only ``horizon_s``, ``dt``, ``target_speed`` (for the path's reach) and the comfort limits of the
        reference path are used.
    """

    def __init__(self, config: PlannerConfig | None = None) -> None:
        self.config = config if config is not None else PlannerConfig()

    def reset(self) -> None:
        """Nothing to forget."""

    def plan(self, state: WorldState) -> FloatArray:
        """Plan constant speed in lane.

        Parameters
        ----------
        state : WorldState
            The snapshot.

        Returns
        -------
        ndarray of shape (n, 5)
            ``[t, x, y, θ, v]``, ``t`` from 0 [s].
        """
        cfg = self.config
        reach = max(float(state.ego[3]), 1.0) * cfg.horizon_s + 30.0
        path = reference_path(state.road.network, state.ego_lane_index, state.ego[:2], state.route, reach,
                              target_speed=cfg.target_speed, respect_speed_limit=cfg.respect_speed_limit,
                              comfort_lat_acc=cfg.comfort_lat_acc, comfort_decel=cfg.comfort_decel)
        return lane_following_plan(state, path, decel=0.0, horizon_s=cfg.horizon_s, dt=cfg.dt)


class IDMPlanner:
    """highway-env's IDM/MOBIL model driving the ego (see the module docstring).

    Parameters
    ----------
    horizon_s : float
        Length of the returned plan [s] (only its first frame matters when replanning every frame).
    enable_lane_change : bool
        Let MOBIL change lanes.
    """

    def __init__(self, horizon_s: float = 2.0, enable_lane_change: bool = True) -> None:
        self.horizon_s = float(horizon_s)
        self.enable_lane_change = bool(enable_lane_change)
        self._shadow: IDMVehicle | None = None
        self._road_id: int | None = None
        self._last_time = -math.inf

    def reset(self) -> None:
        """Drop the shadow vehicle (a new one is made at the next decision)."""
        self._shadow = None
        self._road_id = None
        self._last_time = -math.inf

    def plan(self, state: WorldState) -> FloatArray:
        """One IDM/MOBIL frame from the current state, then constant speed and heading.

        Parameters
        ----------
        state : WorldState
            The snapshot; ``state.ego_vehicle`` must be the ego in ``state.road.vehicles``.

        Returns
        -------
        ndarray of shape (n, 5)
            ``[t, x, y, θ, v]``, ``t`` from 0 [s].
        """
        road = state.road
        if self._shadow is None or self._road_id != id(road) or state.time < self._last_time:
            self._shadow = IDMVehicle(road, state.ego[:2].copy(), heading=float(state.ego[2]),
                                      speed=float(state.ego[3]), route=list(state.route) if state.route else None,
                                      enable_lane_change=self.enable_lane_change)
            self._road_id = id(road)
        self._last_time = state.time
        sh = self._shadow
        sh.position = state.ego[:2].copy()
        sh.heading = float(state.ego[2])
        sh.speed = float(state.ego[3])
        sh.crashed = False
        sh.on_state_update()
        vehicles = road.vehicles
        ego = state.ego_vehicle
        slot = next((i for i, v in enumerate(vehicles) if v is ego), None)
        if slot is not None:
            vehicles[slot] = sh
        try:
            sh.act()
        finally:
            if slot is not None:
                vehicles[slot] = ego
        dt = float(state.dt_sim)
        sh.step(dt)
        x1, y1, th1, v1 = float(sh.position[0]), float(sh.position[1]), float(sh.heading), float(sh.speed)
        n = max(int(math.ceil(self.horizon_s / dt)), 1) + 1
        t = np.arange(n) * dt
        out = np.empty((n, 5))
        out[:, 0] = t
        out[0, 1:] = state.ego
        out[1:, 1] = x1 + v1 * math.cos(th1) * (t[1:] - dt)
        out[1:, 2] = y1 + v1 * math.sin(th1) * (t[1:] - dt)
        out[1:, 3] = th1
        out[1:, 4] = v1
        return out
