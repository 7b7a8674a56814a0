"""What a planner sees at one decision: the ego, the other road users, the road and the route.

:class:`WorldState` is a snapshot taken from a running highway-env environment (:meth:`WorldState.from_env`,
or :meth:`WorldState.from_vehicles` from a road and an ego vehicle); the planner knows nothing of the driver that
executes its plans (``sim.TrajectoryDriver.world_state()`` takes the snapshot on the simulator's side). It
holds arrays for the numbers and references to the highway-env road and vehicle objects for the lane geometry
and for lane-following prediction; planners must treat those objects as read-only.

Route. highway-env only gives a route to vehicles that can plan one (``ControlledVehicle``); the
trajectory-following ego copies the route of the vehicle it replaces. Where the ego has none although
the scenario has a destination (``roundabout-v0``: exit ``"nxs"``; ``intersection-v0``:
``config["destination"]``; ``exit-v0``: the exit ramp ``"exit"``), the route is planned here with
``RoadNetwork.shortest_path``, as ``ControlledVehicle.plan_route_to`` does.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from highway_env.road.road import Road
from highway_env.vehicle.behavior import IDMVehicle
from highway_env.vehicle.kinematics import Vehicle
from highway_env.vehicle.objects import Landmark, RoadObject
from numpy.typing import NDArray

from mplib import wrap_angle
from mplib.errors import ParameterError

__all__ = ["WorldState", "OtherVehicle"]

MAX_SPEED = 40.0  # [m/s] highway-env's Vehicle.MAX_SPEED: no vehicle of the simulator goes faster

LaneIndex = tuple[str, str, int]
FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class OtherVehicle:
    """Another road user as seen at the decision time.

    Attributes
    ----------
    state : ndarray of shape (4,)
        ``[x, y, theta, v]`` ([m], [m], [rad], [m/s]).
    length, width : float
        Box size [m].
    lane_index : tuple or None
        Closest lane ``(from, to, id)``.
    target_lane_index : tuple or None
        Lane it is steering to (highway-env controlled vehicles), else ``lane_index``.
    route : list of lane index, or None
        Its planned route (copy).
    static : bool
        A fixed obstacle (speed 0, no lane following).
    target_speed : float or None
        Its IDM target speed [m/s] (0 while yielding at a junction); None: not an IDM vehicle.
    idm : tuple of 6 floats, or None
        Its IDM parameters ``(ACC_MAX [m/s²], COMFORT_ACC_MAX [m/s²], COMFORT_ACC_MIN [m/s²],
        DISTANCE_WANTED [m], TIME_WANTED [s], DELTA [-])``, read from highway-env's ``IDMVehicle``; None
        for other vehicles (predicted at constant speed).
    crashed : bool
        It has crashed (highway-env then brakes it with ``a = −v``).
    yielding : bool
        It is yielding at a junction (``RegulatedRoad`` set its target speed to 0 at its last rule enforcement).
    """

    state: FloatArray
    length: float
    width: float
    lane_index: LaneIndex | None
    target_lane_index: LaneIndex | None
    route: list[LaneIndex] | None
    static: bool = False
    target_speed: float | None = None
    idm: tuple[float, float, float, float, float, float] | None = None
    crashed: bool = False
    yielding: bool = False


def _destination(env: Any) -> str | None:
    """Return the scenario's destination node for the ego, or None (highway-like scenarios)."""
    name = type(env).__name__
    if "Intersection" in name:
        dest = env.config.get("destination")
        return str(dest) if dest else None
    if "Roundabout" in name:
        return "nxs"
    if "Exit" in name:
        return "exit"
    return None


def _lane_along_route(road: Road, lane_index: LaneIndex, route: list[LaneIndex] | None, position: Any,
                      heading: float) -> LaneIndex:
    """Return the ego's lane, from its route where highway-env's closest lane is another branch of the same node.

    Where lanes branch (a junction's entry: the straight lane and the turns start at the same point, with the same
    heading), highway-env's ``get_closest_lane_index`` may name a branch that is not on the ego's route; a path
    built from it led the ego straight through intersection-v0 instead of turning (seed 211 at
    ``spawn_probability`` 0.9: it then braked inside the junction and a left-turner crept into it). The route's
    lane from the same node is used instead when the ego is on it: within its extent and half width, heading within
    45° of it.
    """
    if not route or any(r[0] == lane_index[0] and r[1] == lane_index[1] for r in route):
        return lane_index
    network = road.network
    for a, b, k in route:
        lanes = network.graph.get(a, {}).get(b) if a == lane_index[0] else None
        if not lanes:
            continue
        for j in ([int(k)] if k is not None else range(len(lanes))):
            if not 0 <= j < len(lanes):
                continue
            lane = lanes[j]
            s, r = lane.local_coordinates(np.asarray(position, dtype=np.float64))
            along = abs(float(wrap_angle(float(lane.heading_at(s)) - heading))) < 0.25 * np.pi
            if -1e-6 <= s <= lane.length and abs(r) <= 0.5 * lane.width_at(s) and along:
                return (str(a), str(b), int(j))
    return lane_index


def _plan_route(road: Road, lane_index: LaneIndex, destination: str) -> list[LaneIndex]:
    """Route from a lane to a destination node, as ``ControlledVehicle.plan_route_to`` builds it."""
    try:
        path = road.network.shortest_path(lane_index[1], destination)
    except KeyError:
        path = []
    route: list[LaneIndex] = [lane_index]
    route += [(path[i], path[i + 1], None) for i in range(len(path) - 1)]  # type: ignore[misc]
    return route


@dataclass(frozen=True)
class WorldState:
    """Snapshot of the traffic scene at a decision.

    Attributes
    ----------
    time : float
        Simulation time since reset [s].
    ego : ndarray of shape (4,)
        Ego ``[x, y, theta, v]`` ([m], [m], [rad], [m/s]).
    ego_length, ego_width : float
        Ego box size [m].
    ego_lane_index : tuple (str, str, int)
        The ego's closest lane.
    route : list of lane index, or None
        The ego's route (lane ids may be None); None where the scenario has no destination.
    others : list of OtherVehicle
        Every other vehicle and solid obstacle on the road.
    road : highway_env.road.road.Road
        The road (network and vehicles), read-only.
    dt_sim : float
        Simulation frame duration [s].
    ego_vehicle : highway_env Vehicle or None
        The ego vehicle object (used by the IDM baseline), read-only.
    """

    time: float
    ego: FloatArray
    ego_length: float
    ego_width: float
    ego_lane_index: LaneIndex
    route: list[LaneIndex] | None
    others: list[OtherVehicle]
    road: Road
    dt_sim: float
    ego_vehicle: Any = field(default=None, repr=False)

    @classmethod
    def from_vehicles(cls, road: Road, ego: Vehicle, *, time: float, dt_sim: float,
                      destination: str | None = None) -> WorldState:
        """Build a snapshot from a road and its ego vehicle.

        Parameters
        ----------
        road : highway_env.road.road.Road
            The road; ``road.vehicles`` must contain ``ego``.
        ego : highway_env.vehicle.kinematics.Vehicle
            The ego vehicle.
        time : float
            Simulation time [s].
        dt_sim : float
            Simulation frame duration [s].
        destination : str, optional
            Destination node used to plan a route when the ego has none.

        Returns
        -------
        WorldState
        """
        lane_index = tuple(ego.lane_index) if ego.lane_index is not None else \
            road.network.get_closest_lane_index(ego.position, ego.heading)
        lane_index = (str(lane_index[0]), str(lane_index[1]), int(lane_index[2]))
        route = getattr(ego, "route", None)
        route = [tuple(r) for r in route] if route else None
        if route is None and destination is not None:
            route = _plan_route(road, lane_index, destination)
        lane_index = _lane_along_route(road, lane_index, route, ego.position, float(ego.heading))
        others: list[OtherVehicle] = []
        for v in road.vehicles:
            if v is ego:
                continue
            others.append(_other(v, static=False))
        for o in road.objects:
            if isinstance(o, Landmark) or not getattr(o, "solid", True) or not getattr(o, "collidable", True):
                continue
            others.append(_other(o, static=True))
        state = np.array([ego.position[0], ego.position[1], ego.heading, ego.speed], dtype=np.float64)
        return cls(time=float(time), ego=state, ego_length=float(ego.LENGTH), ego_width=float(ego.WIDTH),
                   ego_lane_index=lane_index, route=route, others=others, road=road,
                   dt_sim=float(dt_sim), ego_vehicle=ego)

    @classmethod
    def from_env(cls, env: Any) -> WorldState:
        """Snapshot of a highway-env environment (its first controlled vehicle is the ego).

        Parameters
        ----------
        env : gymnasium.Env
            A highway-env environment (wrapped or not) after ``reset``.

        Returns
        -------
        WorldState
        """
        u = env.unwrapped
        return cls.from_vehicles(u.road, u.vehicle, time=float(u.time),
                                 dt_sim=1.0 / float(u.config["simulation_frequency"]), destination=_destination(u))

    def validate(self) -> None:
        """Check that the snapshot's numbers can be planned from.

        Raises
        ------
        ParameterError
            If the ego state, size or time is not finite, the ego speed is outside
            ``[-MAX_SPEED, MAX_SPEED]`` (highway-env's ``Vehicle.MAX_SPEED``, 40 m/s), or a road user's state is
            not finite; the message names the field.
        """
        ego = np.asarray(self.ego, dtype=np.float64)
        if ego.shape != (4,):
            raise ParameterError(f"WorldState.ego must have shape (4,) [x, y, theta, v]. Got shape {ego.shape}.")
        for name, value in zip(("x", "y", "theta", "v"), ego.tolist(), strict=True):
            if not np.isfinite(value):
                raise ParameterError(f"WorldState.ego {name} must be finite. Got {value!r} instead.")
        if abs(float(ego[3])) > MAX_SPEED:
            raise ParameterError(f"WorldState.ego v must be in [-{MAX_SPEED:g}, {MAX_SPEED:g}] m/s. "
                                 f"Got {float(ego[3])!r} instead.")
        for name in ("time", "ego_length", "ego_width", "dt_sim"):
            value = float(getattr(self, name))
            if not np.isfinite(value) or (name != "time" and value <= 0):
                what = "finite" if name == "time" else "positive and finite"
                raise ParameterError(f"WorldState.{name} must be {what}. Got {value!r} instead.")
        if not self.others:
            return
        try:  # one vectorised test (a loop over ~50 road users cost several ms per decision)
            table = np.array([(*o.state, o.length, o.width) for o in self.others], dtype=np.float64)
            ok = table.ndim == 2 and table.shape[1] == 6 and bool(np.all(np.isfinite(table)))
        except (TypeError, ValueError):
            ok = False
        if ok:
            return
        for i, o in enumerate(self.others):
            st = np.asarray(o.state, dtype=np.float64)
            if st.shape != (4,) or not np.all(np.isfinite(st)) or not (np.isfinite(o.length) and np.isfinite(o.width)):
                raise ParameterError(f"WorldState.others[{i}] must have a finite state [x, y, theta, v] and size. "
                                     f"Got {st.tolist()!r} instead.")

    @property
    def n_others(self) -> int:
        """Number of other road users."""
        return len(self.others)


def _other(v: RoadObject, *, static: bool) -> OtherVehicle:
    lane_index = getattr(v, "lane_index", None)
    target = getattr(v, "target_lane_index", None) or lane_index
    route = getattr(v, "route", None)
    speed = 0.0 if static else float(v.speed)
    idm = None
    target_speed = None
    if not static and isinstance(v, IDMVehicle):
        idm = (float(v.ACC_MAX), float(v.COMFORT_ACC_MAX), float(v.COMFORT_ACC_MIN), float(v.DISTANCE_WANTED),
               float(v.TIME_WANTED), float(v.DELTA))
        target_speed = float(v.target_speed)
    return OtherVehicle(
        state=np.array([v.position[0], v.position[1], v.heading, speed], dtype=np.float64),
        length=float(v.LENGTH), width=float(v.WIDTH),
        lane_index=tuple(lane_index) if lane_index is not None else None,
        target_lane_index=tuple(target) if target is not None else None,
        route=[tuple(r) for r in route] if route else None,
        static=static,
        target_speed=target_speed,
        idm=idm,
        crashed=bool(getattr(v, "crashed", False)),
        yielding=bool(getattr(v, "is_yielding", False)),
    )
