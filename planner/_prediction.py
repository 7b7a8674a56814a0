"""Prediction of the other road users: lane following at constant speed.

Each vehicle keeps its current speed and follows the centre line of its *target* lane
(``target_lane_index`` of highway-env's controlled vehicles, else its closest lane), continued along its
own route (or ``RoadNetwork.next_lane`` without one). Its lateral offset from that lane decays
exponentially with time constant ``tau_lateral`` (about the time highway-env's lateral controller takes),
so a lane change already in progress is completed; its heading follows the lane plus the heading of that
lateral motion. Solid obstacles stand still.

What it misses, deliberately (it is the cheap baseline of interaction-free prediction):

- interaction: nobody reacts to the ego or to each other (IDM braking for a leader, yielding at the
  intersection, the ego's own influence on its followers);
- lane changes not yet started (MOBIL decisions in the future);
- braking and acceleration: speed is constant, so a vehicle stopping at a junction is predicted to run
  through it, and a queue that is about to move is predicted to stay.

The planner compensates with growing safety margins over the prediction horizon, a time-to-collision
cost and a replanning period well below the horizon.

This is the same model as highway-env's ``Vehicle.predict_trajectory_constant_speed`` with
``prediction_type="zero_steering"`` on a lane-following vehicle, but vectorised over time and without
deep-copying vehicles (which copies their road).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from highway_env.road.road import RoadNetwork
from numpy.typing import NDArray

from planner._road import _next_lane, lane_heading, lane_local, lane_position
from planner._world import OtherVehicle, WorldState

__all__ = ["Prediction", "predict_constant_speed", "predict_vehicle"]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Prediction:
    """Predicted poses of N road users at K common times.

    Attributes
    ----------
    times : ndarray of shape (K,)
        Times relative to the decision [s], ``times[0] = 0``.
    xy : ndarray of shape (N, K, 2)
        Predicted centre positions [m].
    heading : ndarray of shape (N, K)
        Predicted headings [rad].
    speed : ndarray of shape (N,)
        Speeds (constant) [m/s].
    length, width : ndarray of shape (N,)
        Box sizes [m].
    lane_index : list of lane index or None, length N
        Lane each vehicle is predicted on at time 0.
    """

    times: FloatArray
    xy: FloatArray
    heading: FloatArray
    speed: FloatArray
    length: FloatArray
    width: FloatArray
    lane_index: list[tuple[str, str, int] | None]

    @property
    def n(self) -> int:
        """Number of predicted road users N."""
        return int(self.xy.shape[0])

    def select(self, mask: NDArray[np.bool_]) -> Prediction:
        """Return the sub-prediction of the vehicles where ``mask`` (shape (N,)) is true."""
        idx = np.flatnonzero(mask)
        return Prediction(times=self.times, xy=self.xy[idx], heading=self.heading[idx], speed=self.speed[idx],
                          length=self.length[idx], width=self.width[idx],
                          lane_index=[self.lane_index[i] for i in idx])


def predict_vehicle(network: RoadNetwork, other: OtherVehicle, times: FloatArray,
                    tau_lateral: float = 1.0) -> tuple[FloatArray, FloatArray]:
    """Lane-following constant-speed prediction of one road user.

    Parameters
    ----------
    network : highway_env.road.road.RoadNetwork
        The road network.
    other : OtherVehicle
        The road user.
    times : ndarray of shape (K,)
        Times from now [s], non-decreasing, starting at 0.
    tau_lateral : float
        Time constant of the decay of the lateral offset to the lane centre [s].

    Returns
    -------
    xy : ndarray of shape (K, 2)
        Positions [m].
    heading : ndarray of shape (K,)
        Headings [rad].
    """
    x, y, theta, v = (float(c) for c in other.state)
    k = times.shape[0]
    index = other.target_lane_index or other.lane_index
    if other.static or index is None or v <= 0.0:
        return np.tile([x, y], (k, 1)), np.full(k, theta)
    index = (index[0], index[1], int(index[2]))
    lane = network.get_lane(index)
    s0_arr, r0_arr = lane_local(lane, np.array([x, y]))
    s0, r0 = float(s0_arr), float(r0_arr)
    s = s0 + v * times
    decay = np.exp(-times / tau_lateral)
    r = r0 * decay
    dr_ds = -r0 * decay / (tau_lateral * max(v, 1e-3))
    xy = np.empty((k, 2))
    head = np.empty(k)
    route = list(other.route) if other.route else None
    offset = 0.0  # arc length where the current lane starts, in the prediction's s
    remaining = np.ones(k, dtype=bool)
    for _ in range(16):
        local = s - offset
        on = remaining & (local <= lane.length)
        if np.any(on):
            xy[on] = lane_position(lane, local[on], r[on])
            head[on] = lane_heading(lane, local[on]) + np.arctan(dr_ds[on])
            remaining &= ~on
        if not np.any(remaining):
            break
        nxt = _next_lane(network, index, route, lane.position(lane.length, 0.0))
        if nxt is None:  # road ends: keep going straight along the last heading
            local = s[remaining] - offset
            end = lane_position(lane, np.array([lane.length]), 0.0)[0]
            h = float(lane.heading_at(lane.length))
            dist = local - lane.length
            xy[remaining] = end + dist[:, None] * np.array([np.cos(h), np.sin(h)])
            head[remaining] = h
            remaining[:] = False
            break
        offset += float(lane.length)
        index = nxt
        lane = network.get_lane(index)
    if np.any(remaining):  # more lanes than the loop allows within the horizon: hold the last pose
        last = np.flatnonzero(~remaining)
        j = int(last[-1]) if last.size else 0
        xy[remaining] = xy[j] if last.size else (x, y)
        head[remaining] = head[j] if last.size else theta
    # continuity with the measured pose at t = 0 (lane approximation error fades over 1 s)
    fade = np.exp(-times / 1.0)[:, None]
    xy = xy + fade * (np.array([x, y]) - xy[0])
    return xy, head


def predict_constant_speed(state: WorldState, times: FloatArray, *, max_range: float | None = None,
                           tau_lateral: float = 1.0) -> Prediction:
    """Predict every other road user of a snapshot.

    Parameters
    ----------
    state : WorldState
        The snapshot.
    times : ndarray of shape (K,)
        Times from now [s], starting at 0.
    max_range : float, optional
        Ignore road users farther than this from the ego [m].
    tau_lateral : float
        See :func:`predict_vehicle` [s].

    Returns
    -------
    Prediction
        One row per kept road user, in ``state.others`` order.
    """
    times = np.asarray(times, dtype=np.float64)
    network = state.road.network
    kept = [o for o in state.others
            if max_range is None or float(np.hypot(*(o.state[:2] - state.ego[:2]))) <= max_range]
    n, k = len(kept), times.shape[0]
    xy = np.empty((n, k, 2))
    heading = np.empty((n, k))
    for i, o in enumerate(kept):
        xy[i], heading[i] = predict_vehicle(network, o, times, tau_lateral)
    return Prediction(
        times=times, xy=xy, heading=heading,
        speed=np.array([o.state[3] for o in kept], dtype=np.float64),
        length=np.array([o.length for o in kept], dtype=np.float64),
        width=np.array([o.width for o in kept], dtype=np.float64),
        lane_index=[o.lane_index for o in kept],
    )
