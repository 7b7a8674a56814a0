"""Prediction of the other road users: lane following with highway-env's IDM, or at constant speed.

:func:`predict_idm` (the planner's default, ``PlannerConfig.prediction = "idm"``) integrates each IDM
vehicle's car-following model behind its leader, with junction yielding by the road's priority rules; its
docstring lists what it still misses. :func:`predict_constant_speed` (``prediction = "constant_speed"``) is
the interaction-free model described below; both share :func:`predict_vehicle` for the lane geometry.

Each vehicle keeps its current speed and follows the centre line of its *target* lane
(``target_lane_index`` of highway-env's controlled vehicles, else its closest lane), continued along its
own route (or ``RoadNetwork.next_lane`` without one). On a straight lane its offset from that lane and its
heading against it follow highway-env's own lane controller and kinematic bicycle, integrated frame by
frame at the simulation's step (:func:`lane_controller`), so a lane change already in progress is completed
where highway-env completes it, and a car that crawls or backs up hardly moves sideways. On a curved lane
the offset decays exponentially (``CURVE_TAU_LATERAL``, no faster than v sin(π/4): :func:`saturated_offset`)
towards :func:`steady_offset`, where the car settles, and its body heading lags the course by the slip angle
of the bicycle (:func:`body_heading`). ``tau_lateral`` selects that decay, with its own time constant, on
every lane (mplib 0.6.4's model). Solid obstacles stand still.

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

import math
from dataclasses import dataclass, replace
from typing import Any

import numba
import numpy as np
from highway_env.road.lane import StraightLane
from highway_env.road.road import RoadNetwork
from numpy.typing import NDArray

from mplib import wrap_angle
from planner._collision import boxes_overlap
from planner._road import _next_lane, inside_junction, lane_heading, lane_local, lane_position
from planner._world import LaneIndex, OtherVehicle, WorldState

__all__ = ["Prediction", "predict_constant_speed", "predict_idm", "predict_vehicle", "widen_wreck_zone"]

FloatArray = NDArray[np.float64]

#: [s] time constant of the lateral decay of a road user whose predicted path runs through a curved lane:
#: :func:`lane_controller` predicts paths along straight lanes only. In a curve it acts on a linearisation about the
#: settled offset; it did predict turning road users better at the intersection (heading p95 0.04-0.11 rad over
#: 0.4-1.2 s against 0.13-0.17, with the body's heading carried across lane switches), but it changed how the ego
#: drives through the roundabout, where an unseen seed (1914) then ended in a collision that mplib 0.6.4 does not
#: have. Mixing the two along one path (the controller on its straight parts) left turning road users' heading p95
#: at the intersection 0.03 rad worse than the decay alone. Not shipped until that is understood.
CURVE_TAU_LATERAL = 1.0
#: [m] cushion on one frame's penetration for the error of the predicted closing speed (:func:`widen_wreck_zone`)
PUSH_SLACK_M = 0.25
#: [s] highway-env's default simulation frame (``simulation_frequency`` 15 Hz), for callers without a snapshot
DT_SIM = 1.0 / 15.0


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
    speed_t : ndarray of shape (N, K) or None
        Predicted speeds over time [m/s] (None: ``speed`` at every time).
    crashed : ndarray of bool, shape (N,) or None
        Crashed road users.
    frame : ndarray of shape (N, K) or None
        Direction of the lane each road user drives along [rad], without the turn of a lane change, where the lane
        controller model runs (straight lanes); the heading elsewhere. The frame of the RSS check
        (:func:`planner._costs.interaction_terms`); None: ``heading``.
    route : list of (list of lane index or None), length N, or None
        Each road user's planned route (``OtherVehicle.route``), as the snapshot gave it; None: not known.
    """

    times: FloatArray
    xy: FloatArray
    heading: FloatArray
    speed: FloatArray
    length: FloatArray
    width: FloatArray
    lane_index: list[tuple[str, str, int] | None]
    speed_t: FloatArray | None = None
    crashed: NDArray[np.bool_] | None = None
    frame: FloatArray | None = None
    route: list[list[tuple[str, str, int]] | None] | None = None

    @property
    def n(self) -> int:
        """Number of predicted road users N."""
        return int(self.xy.shape[0])

    def speeds(self) -> FloatArray:
        """Predicted speeds at every time [m/s], shape (N, K): ``speed_t``, or ``speed`` broadcast (read-only)."""
        if self.speed_t is not None:
            return self.speed_t
        return np.broadcast_to(self.speed[:, None], self.heading.shape)

    @staticmethod
    def concat(parts: list[Prediction]) -> Prediction:
        """Return the predictions of ``parts`` (same times, made by the same model) one after another."""
        first = parts[0]
        if len(parts) == 1:
            return first

        def cat(name: str) -> Any:
            values = [getattr(p, name) for p in parts]
            return None if values[0] is None else np.concatenate(values)

        return Prediction(times=first.times, xy=np.concatenate([p.xy for p in parts]),
                          heading=np.concatenate([p.heading for p in parts]),
                          speed=np.concatenate([p.speed for p in parts]),
                          length=np.concatenate([p.length for p in parts]),
                          width=np.concatenate([p.width for p in parts]),
                          lane_index=[li for p in parts for li in p.lane_index], speed_t=cat("speed_t"),
                          crashed=cat("crashed"), frame=cat("frame"),
                          route=None if first.route is None else [r for p in parts for r in (p.route or [])])

    def select(self, mask: NDArray[np.bool_]) -> Prediction:
        """Return the sub-prediction of the vehicles where ``mask`` (shape (N,)) is true."""
        idx = np.flatnonzero(mask)
        return Prediction(times=self.times, xy=self.xy[idx], heading=self.heading[idx], speed=self.speed[idx],
                          length=self.length[idx], width=self.width[idx],
                          lane_index=[self.lane_index[i] for i in idx],
                          speed_t=None if self.speed_t is None else self.speed_t[idx],
                          crashed=None if self.crashed is None else self.crashed[idx],
                          frame=None if self.frame is None else self.frame[idx],
                          route=None if self.route is None else [self.route[i] for i in idx])


def widen_wreck_zone(pred: Prediction, ego_xy: FloatArray | None = None, ego_heading: float = 0.0,
                     ego_half: FloatArray | None = None, dt_sim: float = DT_SIM,
                     margin: tuple[float, float] = (0.0, 0.0)) -> Prediction:
    """Widen the boxes of the road users that a wreck can push sideways into a neighbouring lane.

    highway-env separates two overlapping boxes (or boxes that will overlap over the step, at their velocities)
    along their smallest overlap, moving each by half of it (``RoadObject.handle_collisions``: ``impact =
    transition / 2``), once per frame for as long as they overlap. When a car runs into a wreck ahead in its lane,
    the smallest overlap can be across the lane, and frame after frame the car is pushed sideways until it is
    clear of the wreck: in all, up to the sum of the two half-widths (2 m for two 2 m-wide cars).

    exit-v0 seed 3926 with ``lanes_count`` 4 (unseen): a car 1.3 m behind two wrecks in the next lane, at 10 m/s,
    ran into them and was pushed 1.0, 0.5 and 0.25 m sideways in three frames, into the ego passing beside it.
    intersection-v0 seeds 192, 537 and 554 are the same push at a junction, and stay open: there the ego is already
    standing at its line when the cars crash beside it, and it cannot back away.

    So every road user whose predicted box touches a crashed road user's within the horizon, and that crashed
    road user, gets what is left of that push added on each side: the sum of the two half-widths less their
    sideways offset at the decision, in the crashed one's frame. That is read by every check that reads
    ``pred.width`` (the collision check, RSS's lateral overlap, the follower deficits). A wreck that nobody runs
    into keeps its box, and so does a car already beside a wreck: widened by the full 2 m, a wreck pushed 1 m into
    the ego's lane closed the rest of it, and the ego's emergency stop, centring in its lane, turned into it
    (exit-v0 seed 3950 of the batch of seed 3933). Nor is a road user widened whose wider box would already
    overlap the ego's at the decision (seed 3910 of the batch of seed 3926): every plan, braking in lane included,
    would then fail against it, and the ego would stop dead in a moving lane beside a pile-up. That overlap is
    judged with the collision check's margins (``margin``), as the check will judge it: judged without them, a car
    in the next lane 4 m behind the ego's centre, its wider box 0.02 m from the ego's side, was widened, every plan
    met it at the decision's own sample, and the emergency stop left the ego beside a pile (exit-v0 seed 17886
    with ``lanes_count`` 3, unseen, mplib 0.6.22).

    The overlap along the direction of travel includes the closing over one simulation frame
    (``utils.are_polygons_intersecting`` with the displacements ``velocity * dt``). So a push is across
    the lane only where the overlap across it (the two half-widths less the offset) is no more than the
    penetration along it, ``v_rel * dt_sim`` at the touch, plus :data:`PUSH_SLACK_M` for the error of the
    predicted speeds; twice that for a road user that has not crashed yet, which can carry overlap into the next
    frame, and for a pair of which either touches a third road user: highway-env keeps one impact per vehicle and
    frame, so such a pair is separated by half its overlap only, and the overlap left over grows (seed 12053, since
    mplib 0.6.17). In 3926 that was 2.0 m across against 2.04 m along (8.3 m/s closing over exit-v0's 0.2 s frame, on
    0.38 m of overlap carried over): across. Two wrecks in line, one still sliding into the other
    at 5 m/s, separate along the lane, and do not widen.

    Widened across the lane for any touch (mplib 0.6.9 to 0.6.15), two wrecks in line in the next lane, one still
    sliding into the other, closed part of the ego's lane beside them: every plan failed, the emergency stop left
    the ego standing in its live lane and a follower ran into it (exit-v0 ``lanes_count`` 3, seed 8263, with three
    heading goals per primitive, an option). The widening still holds over the whole horizon, from before the
    touch: seed 8267 of the same batch is a car closing on a wreck in the next lane, predicted to touch it 2.3 s
    ahead, whose wider box closes part of the ego's lane as the ego passes beside the wreck now. Widening from
    the touch on (tried: each box wider from the first predicted touch of the pair on) passes 8267, but made the
    preset collide on unseen exit-v0 ``lanes_count`` 4, seed 9709: with the narrower boxes before the touch the
    search's beam kept edges that run beside a pile into the push, found no plan to the horizon, braked, and was
    left standing in its lane when the push came, where a follower ran into it. So 8267 stays open.

    Parameters
    ----------
    pred : Prediction
    ego_xy, ego_heading, ego_half : optional
        The ego's centre [m], heading [rad] and half-length and half-width [m] at the decision.
    dt_sim : float
        highway-env's simulation step [s].
    margin : (float, float)
        The collision check's inflation of a road user's box at the decision, along and across it [m].

    Returns
    -------
    Prediction
        ``pred`` itself when nobody has crashed or nobody touches a wreck (nothing changes), else a copy with wider
        boxes.
    """
    if pred.crashed is None or not bool(np.any(pred.crashed)):
        return pred
    crashed = np.asarray(pred.crashed, dtype=bool)
    j = np.flatnonzero(crashed)
    half = np.column_stack([pred.length, pred.width]) / 2.0
    touch_k = np.asarray(boxes_overlap(pred.xy[:, None], pred.heading[:, None], half[:, None, None, :],
                                       pred.xy[j][None], pred.heading[j][None], half[j][None, :, None, :]))  # N, J, K
    rows, cols = np.arange(pred.n)[:, None], np.arange(j.size)
    touch_k[j, cols] = False  # a wreck does not push itself
    touch = touch_k.any(axis=2)
    if not touch.any():
        return pred
    first = np.argmax(touch_k, axis=2)  # (N, J) first sample of each touch (0 where none: no push there anyway)
    # what is left to push across the lane: the two half-widths less the cars' sideways offset now, in the wreck's
    # frame (a car already beside a wreck, as after a push, has nothing left: exit-v0 seed 3950)
    d = pred.xy[:, 0][:, None, :] - pred.xy[j, 0][None, :, :]  # (N, J, 2)
    offset = np.abs(-d[..., 0] * np.sin(pred.heading[j, 0])[None, :] + d[..., 1] * np.cos(pred.heading[j, 0])[None, :])
    pair_push = np.where(touch, np.maximum(half[:, 1:2] + half[j, 1][None, :] - offset, 0.0), 0.0)  # (N, J) [m]
    # across the lane only where that is the smallest overlap: no more than one frame's closing along it
    vel = pred.speeds()[..., None] * np.stack([np.cos(pred.heading), np.sin(pred.heading)], axis=-1)  # (N, K, 2)
    v_rel = np.linalg.norm(vel[rows, first] - vel[j[None, :], first], axis=-1)  # (N, J) [m/s]
    # a road user that has not crashed yet meets the wreck with up to one more frame of overlap carried over (3926:
    # 0.38 m); two wrecks already in contact have been separated every frame up to the decision. Unless one of them
    # touches a third road user as well: highway-env keeps one impact per vehicle and frame, the last one handled,
    # so the pair is separated by half its overlap only, and the overlap left over grows towards two frames'
    # closing (exit-v0 lanes_count 3, seed 12053, unseen: a car that had just run into the back of a pile of two,
    # at 8.4 m/s, overlapped 1.71 m along it, then 2.09 m, and was pushed across into the next lane)
    others_on_wreck = touch_k.sum(axis=0)[cols[None, :], first] - 1  # (N, J): besides this road user
    others_on_user = touch_k.sum(axis=1)[rows, first] - 1  # (N, J): wrecks it touches besides this one
    # (a car not yet crashed touching this road user is not counted here; where this road user has crashed, the
    # pair is also there the other way round, with the car counted on it as the wreck run into)
    pile = (others_on_wreck > 0) | (others_on_user > 0)
    frames = np.where(crashed[:, None] & ~pile, 1.0, 2.0)
    pair_push = np.where(pair_push <= frames * v_rel * dt_sim + PUSH_SLACK_M, pair_push, 0.0)
    push = pair_push.max(axis=1)
    np.maximum.at(push, j, pair_push.max(axis=0))  # the wreck that is run into moves as well
    if ego_xy is not None and ego_half is not None:
        wide = np.column_stack([half[:, 0] + margin[0], half[:, 1] + push + margin[1]])
        push = np.where(boxes_overlap(pred.xy[:, 0], pred.heading[:, 0], wide, np.asarray(ego_xy, dtype=np.float64),
                                      np.array(ego_heading, dtype=np.float64), np.asarray(ego_half, dtype=np.float64)),
                        0.0, push)
    if not np.any(push > 0.0):
        return pred
    return replace(pred, width=pred.width + 2.0 * push)


def predict_vehicle(network: RoadNetwork, other: OtherVehicle, times: FloatArray,
                    tau_lateral: float | None = None, dist: FloatArray | None = None, *, body: bool = True,
                    dt_sim: float = DT_SIM) -> tuple[FloatArray, FloatArray]:
    """Lane-following constant-speed prediction of one road user.

    Parameters
    ----------
    network : highway_env.road.road.RoadNetwork
        The road network.
    other : OtherVehicle
        The road user.
    times : ndarray of shape (K,)
        Times from now [s], non-decreasing, starting at 0.
    tau_lateral : float, optional
        None (the default): the lateral offset to the lane and the heading against it follow highway-env's lane
        controller and kinematic bicycle (:func:`lane_controller`), frame by frame. A float: mplib 0.6.4's model,
        the offset decays exponentially with this time constant [s], capped at v sin(π/4) (for comparison).
    dist : ndarray of shape (K,), optional
        Distance travelled along the lanes at each time [m] (default ``v · times``: constant speed).
    body : bool
        Model highway-env's lane controller in curves: return the body heading (:func:`body_heading`: what
        the vehicle's box is turned by) rather than the course, and let the lateral offset settle at
        :func:`steady_offset` rather than at the centre line. False gives the centre-line course that
        highway-env's ``predict_trajectory_constant_speed`` uses for its yielding rules.
    dt_sim : float
        The simulation's frame [s] (``WorldState.dt_sim``): highway-env integrates its vehicles with Euler steps
        of this length, and :func:`lane_controller` does the same.

    Returns
    -------
    xy : ndarray of shape (K, 2)
        Positions [m].
    heading : ndarray of shape (K,)
        Headings [rad].
    """
    xy, head, _ = _predict_vehicle(network, other, times, tau_lateral, dist, body, dt_sim)
    return xy, head


def _predict_vehicle(network: RoadNetwork, other: OtherVehicle, times: FloatArray, tau_lateral: float | None,
                     dist: FloatArray | None, body: bool, dt_sim: float
                     ) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Positions, headings and RSS frames (``Prediction.frame``) of :func:`predict_vehicle`."""
    x, y, theta, v = (float(c) for c in other.state)
    k = times.shape[0]
    index = other.target_lane_index or other.lane_index
    if dist is None:
        dist = v * times
    dist0 = dist
    if other.static or index is None or float(np.max(np.abs(dist))) <= 1e-6:
        return np.tile([x, y], (k, 1)), np.full(k, theta), np.full(k, theta)
    if other.crashed and body:
        # highway-env's crashed vehicles steer 0 (clip_actions): they slide straight on along their heading, not
        # along their lane. Two cars that crashed into each other inside intersection-v0 slid into the ego waiting
        # at its entry, while their lane-following prediction turned them into the exit lane beside it (seed 192)
        return (np.array([x, y]) + np.asarray(dist, dtype=np.float64)[:, None] * np.array([math.cos(theta),
                                                                                        math.sin(theta)]),
                np.full(k, theta), np.full(k, theta))
    index = (index[0], index[1], int(index[2]))
    lane = network.get_lane(index)
    s0_arr, r0_arr = lane_local(lane, np.array([x, y]))
    s0, r0 = float(s0_arr), float(r0_arr)
    s = s0 + dist
    if type(lane) is StraightLane and bool(np.all(s <= lane.length)):
        # the common case, one straight lane over the whole horizon: the loop below, without its masks
        psi0 = float(wrap_angle(theta - float(lane.heading)))
        r_line, slope, psi, lag = _lateral(r0, psi0, np.zeros(k), 0.0, times, _speeds(dist, times, v),
                                           float(other.length), tau_lateral, dt_sim)
        xy_line = lane.start + (s - lag)[:, None] * lane.direction + r_line[:, None] * lane.direction_lateral
        frame_line = np.full(k, float(lane.heading))
        head_line = frame_line + (psi if body else np.arctan(slope))
        return xy_line + np.exp(-times / 1.0)[:, None] * (np.array([x, y]) - xy_line[0]), head_line, frame_line
    speeds = _speeds(dist, times, v)

    r = np.zeros(k)
    dr_ds = np.zeros(k)
    xy = np.empty((k, 2))
    head = np.empty(k)
    frame = np.empty(k)
    route = list(other.route) if other.route else None
    offset = 0.0  # arc length where the current lane starts, in the prediction's s
    # the lateral motion starts from offset r_amp and heading psi_amp against the current lane at t_start
    r_amp, t_start = r0, 0.0
    psi_amp = float(wrap_angle(theta - float(lane_heading(lane, np.array([s0]))[0])))
    remaining = np.ones(k, dtype=bool)
    kappa = np.zeros(k)  # lane curvature along the path (0 where it runs straight on past the road's end)

    def settle(lane_: object, local_: FloatArray, t_: FloatArray, v_: FloatArray) -> tuple[FloatArray, ...]:
        """Offset, slope, heading against the settled one, arc length lost and curvature along a lane.

        At arc lengths ``local_``, times ``t_`` and speeds ``v_``; see :func:`lane_controller`.
        """
        curved = body and not isinstance(lane_, StraightLane)
        kap = _lane_curvature(lane_, local_) if curved else np.zeros(local_.shape)
        r_ss = steady_offset(kap, v_, float(other.length)) if curved else np.zeros(local_.shape)
        return (*_lateral(r_amp, psi_amp, r_ss, t_start, t_, v_, float(other.length), tau_lateral, dt_sim), kap)

    for _ in range(16):
        if tau_lateral is None and not isinstance(lane, StraightLane):
            # a path through a curve: mplib 0.6.4's decay on the whole of it (see CURVE_TAU_LATERAL)
            return _predict_vehicle(network, other, times, CURVE_TAU_LATERAL, dist0, body, dt_sim)
        local = s - offset
        on = remaining & (local <= lane.length)
        n_on = int(np.count_nonzero(on))
        leaves = bool(np.any(remaining & ~on))
        # the samples on this lane and, if the vehicle goes on to another, the point where it leaves this one: the
        # lateral offset decays along both in one go (its decay is capped step by step at low speed)
        s_switch = offset + float(lane.length)
        t_switch = float(np.interp(s_switch, s, times)) if leaves else 0.0
        seg_local, seg_t, seg_v = local[on], times[on], speeds[on]
        if leaves:
            seg_local = np.append(seg_local, float(lane.length))
            seg_t = np.append(seg_t, t_switch)
            seg_v = np.append(seg_v, float(np.interp(s_switch, s, speeds)))
        seg_r, seg_slope, seg_psi, seg_lag, seg_kap = settle(lane, seg_local, seg_t, seg_v)
        if n_on:
            r[on], dr_ds[on], kappa[on] = seg_r[:n_on], seg_slope[:n_on], seg_kap[:n_on]
            xy[on] = lane_position(lane, local[on] - seg_lag[:n_on], r[on])
            frame[on] = lane_heading(lane, local[on])
            head[on] = frame[on] + (seg_psi[:n_on] if body else np.arctan(dr_ds[on]))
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
            frame[remaining] = h
            remaining[:] = False
            break
        # the next lane need not start where this one ends (a roundabout entry ends inside the ring): go on
        # from the predicted point, in the next lane's coordinates, with its lateral offset decaying from
        # there, as the vehicle's steering does. Restarting at the next lane's s = 0 made the prediction jump
        # by metres, over the place where the ego was (roundabout-v0 seeds 12, 17, 27)
        r_switch = float(seg_r[-1])
        # where it is when its distance travelled reaches the lane's end (the arc length it lost moving sideways
        # carries over into the next lane's coordinates through ``offset``)
        end = lane_position(lane, np.array([float(lane.length) - float(seg_lag[-1])]), np.array([r_switch]))[0]
        heading_end = float(lane_heading(lane, np.array([float(lane.length)]))[0])
        index = nxt
        lane = network.get_lane(index)
        s_new_arr, r_new_arr = lane_local(lane, end)
        offset = s_switch - float(s_new_arr)
        r_amp, t_start = float(r_new_arr), t_switch
        # the heading carries over; only the lane it is measured against changes (by 0 where lanes join smoothly)
        turn = heading_end - float(lane_heading(lane, np.atleast_1d(s_new_arr))[0])
        psi_amp = float(seg_psi[-1]) + float(wrap_angle(turn))
    if np.any(remaining):  # more lanes than the loop allows within the horizon: hold the last pose
        last = np.flatnonzero(~remaining)
        j = int(last[-1]) if last.size else 0
        xy[remaining] = xy[j] if last.size else (x, y)
        head[remaining] = head[j] if last.size else theta
        frame[remaining] = frame[j] if last.size else theta
    # continuity with the measured pose at t = 0 (lane approximation error fades over 1 s)
    fade = np.exp(-times / 1.0)[:, None]
    xy = xy + fade * (np.array([x, y]) - xy[0])
    if body and np.any(kappa):  # only the decay's paths through curves have a curvature
        head = body_heading(head, kappa, float(other.length))
    # the RSS frame: the lanes' direction where the lane controller runs (straight lanes only), the heading itself
    # (as in mplib 0.6.4) where the decay does
    return xy, head, frame if tau_lateral is None else head


def body_heading(course: FloatArray, kappa: FloatArray, length: float) -> FloatArray:
    """Body heading of a highway-env vehicle that moves along a path with the given course and curvature.

    highway-env's vehicles are kinematic bicycles referenced at their centre: they move along
    ``heading + β`` and turn at ``v sin β / (L / 2)``, so on a path of curvature ``κ`` the body lags the
    course by the slip angle ``β = asin(κ L / 2)`` (0.19 rad on the intersection's 13 m left-turn arcs).
    Taking the course for the heading put a turning car's corners up to 0.5 m off (intersection-v0
    seed 63: a left-turner's corner clipped the ego 0.3 m inside the checked margin).

    Parameters
    ----------
    course : ndarray of shape (K,)
        Course angles along the predicted path [rad].
    kappa : ndarray of shape (K,)
        Path curvature at each sample [1/m] (positive to the left).
    length : float
        Vehicle length [m].

    Returns
    -------
    ndarray of shape (K,)
        Headings [rad]; ``|β|`` is capped at :data:`MAX_SLIP` (highway-env's steering limit).
    """
    return course - np.clip(_slip(kappa, length), -MAX_SLIP, MAX_SLIP)


#: [rad] largest slip angle of highway-env's bicycle: atan(tan(MAX_STEERING_ANGLE = π/3) / 2)
MAX_SLIP = math.atan(0.5 * math.tan(math.pi / 3.0))

#: [-] largest lateral speed of a highway-env lane follower per unit of its speed: ``steering_control`` clips
#: the heading it aims at to ±π/4 from the lane's, so a lane change cannot move sideways faster than v sin(π/4)
LATERAL_RATE = math.sin(math.pi / 4.0)


def _speeds(dist: FloatArray, times: FloatArray, v: float) -> FloatArray:
    """Speed (K,) at each sample of a predicted distance profile, negative backing up (the current speed for K = 1)."""
    return np.gradient(dist, times) if times.shape[0] > 1 else np.full(times.shape[0], v)


def _lateral(r_amp: float, psi_amp: float, r_ss: FloatArray, t_start: float, times: FloatArray, speeds: FloatArray,
             length: float, tau_lateral: float | None, dt_sim: float
             ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Offsets, slopes dr/ds, headings against the settled one and arc length lost (each (K,)).

    :func:`predict_vehicle`'s lateral model: :func:`lane_controller` for ``tau_lateral`` None, else the exponential
    decay of mplib 0.6.4 (which loses none; its slope is taken at the speed where the lane's samples start, where
    0.6.4 took the road user's speed at the decision).
    """
    if tau_lateral is None:
        return lane_controller(r_amp, psi_amp, r_ss, t_start, times, speeds, length, dt_sim)
    capped = saturated_offset(r_amp, r_ss, t_start, times, speeds, tau_lateral)
    if capped is not None:
        r, slope = capped
    else:
        dec = np.exp(-(times - t_start) / tau_lateral)
        r = r_ss + (r_amp - r_ss) * dec
        slope = -(r_amp - r_ss) * dec / (tau_lateral * max(float(speeds[0]) if speeds.size else 0.0, 1e-3))
    return r, slope, np.arctan(slope), np.zeros(times.shape[0])


def lane_controller(r0: float, psi0: float, r_ss: FloatArray, t0: float, times: FloatArray, speeds: FloatArray,
                    length: float, dt_sim: float) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Lateral motion of a highway-env lane follower: its controller and kinematic bicycle, frame by frame.

    ``ControlledVehicle.steering_control`` aims the heading ``asin(−r / (TAU_LATERAL v))`` (at most π/4) off the
    lane's and turns towards it at ``1 / TAU_HEADING``, through the slip angle β of the bicycle, which moves along
    ``heading + β`` (β within :data:`MAX_SLIP`). On a straight lane the state is (r, ψ) alone, so this integrates
    it exactly as highway-env does, with Euler steps of ``dt_sim`` from ``t0`` (within 1e-9 m of highway-env's own
    simulation at its 15 and 5 Hz). A lane change at 25 m/s is 90% done in 1 s; the exponential decay of mplib 0.6.4
    (1 s time constant) lagged it by up to 0.9 m. A car at a crawl turns its wheels fully but hardly moves. One that
    backs up (``speeds`` < 0) runs the same controller and bicycle in reverse, where the slip angle that turns its
    heading towards the lane moves it the other way: highway-env's IDM cars back up in a jam, and one backing out of
    a lane change veered across the lane into the ego standing beside it while the prediction held it sideways
    (until mplib 0.6.18; highway-fast-v0 ``vehicles_density`` 3.0, seed 13232, unseen). Given a settled offset
    ``r_ss`` (:func:`steady_offset`), the same dynamics act on the offset to it, and ψ is the heading against the
    settled one (:func:`predict_vehicle` uses the decay in curves instead, see ``CURVE_TAU_LATERAL``).

    Parameters
    ----------
    r0, psi0 : float
        Offset to the lane's centre [m] and heading against the lane's [rad] at ``t0``.
    r_ss : ndarray of shape (K,)
        Settled offset at each sample [m] (0 on a straight lane).
    t0 : float
        Start time [s], at most ``times[0]``.
    times, speeds : ndarray of shape (K,)
        Sample times [s] (non-decreasing) and speeds [m/s] along the lane.
    length : float
        Vehicle length [m] (the bicycle's wheelbase).
    dt_sim : float
        Simulation frame [s].

    Returns
    -------
    r, slope, psi, lag : ndarray of shape (K,)
        Offsets [m], tangent of the course against the lane, heading against the settled one [rad], and the arc
        length along the lane that the car has not covered because it drove at an angle to it, ∫ v (1 − cos) dt
        [m] (0.4 m in a lane change at 25 m/s; most of the distance in one at a crawl; negative backing up).
    """
    return _lane_controller(float(r0), float(psi0), np.ascontiguousarray(r_ss, dtype=np.float64), float(t0),
                            np.ascontiguousarray(times, dtype=np.float64),
                            np.ascontiguousarray(speeds, dtype=np.float64), 0.5 * float(length), float(dt_sim))


@numba.njit(cache=True)
def _controller_rates(e: float, psi: float, v: float, half: float) -> tuple[float, float, float]:
    """dr/dt, dψ/dt and the course against the lane of highway-env's controller at offset error ``e``."""
    # highway-env divides by utils.not_zero(speed) (|v| >= 0.01, sign kept); backing up, the same controller and
    # bicycle move the car away from the side it steers for (forward, 1e-3 as before: a crawl steers fully either way)
    ve = max(v, 1e-3) if v >= 0.0 else min(v, -1e-2)
    aim = math.asin(max(min(-e / (_TAU_LATERAL * ve), 1.0), -1.0))
    aim = max(min(aim, 0.25 * math.pi), -0.25 * math.pi)
    err = aim - psi
    err = (err + math.pi) % (2.0 * math.pi) - math.pi
    beta = math.asin(max(min(half / ve * err / _TAU_HEADING, 1.0), -1.0))
    beta = max(min(beta, MAX_SLIP), -MAX_SLIP)
    course = psi + beta
    return v * math.sin(course), v * math.sin(beta) / half, course


@numba.njit(cache=True)
def _lane_controller(r0: float, psi0: float, target: FloatArray, t0: float, times: FloatArray, speeds: FloatArray,
                     half: float, frame: float) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Kernel of :func:`lane_controller`: Euler frames from ``t0``; a sample between frames is on the frame's line."""
    k = times.shape[0]
    r = np.empty(k)
    slope = np.empty(k)
    psi_out = np.empty(k)
    lag_out = np.empty(k)
    rr, psi, tf, lag = r0, psi0, t0, 0.0
    for i in range(k):
        while tf + frame <= times[i] + 1e-9:
            v = np.interp(tf, times, speeds)
            dr, dpsi, course = _controller_rates(rr - target[i], psi, v, half)
            rr += dr * frame
            psi += dpsi * frame
            lag += v * (1.0 - math.cos(course)) * frame
            tf += frame
        v = np.interp(tf, times, speeds)
        dr, dpsi, course = _controller_rates(rr - target[i], psi, v, half)
        part = max(times[i] - tf, 0.0)
        r[i] = rr + dr * part
        psi_out[i] = psi + dpsi * part
        lag_out[i] = lag + v * (1.0 - math.cos(course)) * part
        slope[i] = math.tan(max(min(course, 1.4), -1.4))
    return r, slope, psi_out, lag_out


def saturated_offset(r_amp: float, r_ss: FloatArray | float, t_start: float, times: FloatArray,
                     speeds: FloatArray, tau_lateral: float) -> tuple[FloatArray, FloatArray] | None:
    """Lateral offset to a lane's centre and its slope along the lane when the speed limits its decay, or None.

    mplib 0.6.4's lateral model (:func:`predict_vehicle` with a ``tau_lateral``; the default is
    :func:`lane_controller`) lets the offset decay from ``r_amp`` at ``t_start`` towards ``r_ss`` with time
    constant ``tau_lateral``. highway-env's lane controller aims the heading at most π/4 off the lane's, so the cap
    is :data:`LATERAL_RATE` times the speed (the bicycle's slip angle can add to that at a crawl): a car that
    crawls or stands hardly leaves its lane, and this model holds one that backs up (highway-env's IDM cars do, down
    to ``MIN_SPEED``) there too, where :func:`lane_controller` moves it as highway-env does in reverse. Where
    the exponential would be faster than that at some sample, this integrates the decay step by step within the
    cap; elsewhere (any car at speed) it returns
    None and the exponential stands, bit for bit. Predicting the lane change of a car backing up in a jam at the
    usual rate cleared the ego's lane 1 s early (highway-fast-v0, ``vehicles_density`` 3.0, seed 1128, unseen).

    Parameters
    ----------
    r_amp : float
        Offset at ``t_start`` [m].
    r_ss : float or ndarray of shape (K,)
        Offset the decay settles at, per sample [m].
    t_start : float
        Start of the decay [s], at most ``times[0]``.
    times : ndarray of shape (K,)
        Sample times [s], increasing.
    speeds : ndarray of shape (K,)
        Speed along the lane at each sample [m/s] (negative when backing up; the cap uses max(v, 0)).
    tau_lateral : float
        Time constant of the decay [s].

    Returns
    -------
    (r, slope) or None
        Offsets (K,) [m] and dr/ds (K,), the tangent of the course against the lane.
    """
    cap = LATERAL_RATE * np.maximum(np.asarray(speeds, dtype=np.float64), 0.0)
    target = np.broadcast_to(np.asarray(r_ss, dtype=np.float64), cap.shape)
    dec = np.exp(-(times - t_start) / tau_lateral)
    if not bool(np.any(np.abs(r_amp - target) * dec > tau_lateral * cap)):
        return None
    r, rate = _saturated_decay(float(r_amp), np.ascontiguousarray(target), float(t_start),
                               np.asarray(times, dtype=np.float64), cap, float(tau_lateral))
    return r, rate / np.maximum(speeds, 1e-3)


@numba.njit(cache=True)
def _saturated_decay(r0: float, target: FloatArray, t0: float, times: FloatArray, cap: FloatArray, tau: float
                     ) -> tuple[FloatArray, FloatArray]:
    """Offsets and lateral rates of :func:`saturated_offset`: each step decays exponentially, within ±cap·step."""
    k = times.shape[0]
    r = np.empty(k)
    rate = np.empty(k)
    prev_r, prev_t = r0, t0
    for i in range(k):
        c = cap[i - 1] if i > 0 else cap[0]  # the speed at the start of the step
        step = times[i] - prev_t
        change = (prev_r - target[i]) * (math.exp(-step / tau) - 1.0)
        r[i] = prev_r + max(min(change, c * step), -c * step)
        rate[i] = -math.copysign(min(abs(r[i] - target[i]) / tau, cap[i]), r[i] - target[i])
        prev_r, prev_t = r[i], times[i]
    return r, rate


def steady_offset(kappa: FloatArray, speed: FloatArray, length: float) -> FloatArray:
    """Lateral offset [m] (positive to the left) at which highway-env's lane controller settles in a curve.

    ``ControlledVehicle.steering_control`` aims the heading at the lane's heading ``TAU_PURSUIT · v``
    ahead plus ``asin(−r / (TAU_LATERAL · v))``, with heading rate ``(aim − heading) / TAU_HEADING``. It
    aims the body, which lags the course by the slip angle β (:func:`body_heading`); holding the turn rate
    ``v κ`` in steady state needs ``asin(−r / (TAU_LATERAL v)) = v κ (TAU_HEADING − TAU_PURSUIT) − β``
    (to first order in ``κ r``; in highway-env's simulation at 15 Hz the car settles within 0.1 m of it).
    So a car rides inside a tight low-speed curve (0.45 m at 5 m/s, 0.64 m at 8.5 m/s on the intersection's
    13 m arcs) and outside a wide fast one.
    """
    aim = np.clip(speed * kappa * (_TAU_HEADING - _TAU_PURSUIT) - _slip(kappa, length), -0.25 * np.pi, 0.25 * np.pi)
    return -_TAU_LATERAL * np.maximum(speed, 0.0) * np.sin(aim)


def _slip(kappa: FloatArray, length: float) -> FloatArray:
    """Slip angle ``asin(κ L / 2)`` of highway-env's bicycle on a path of curvature ``κ`` [rad] (uncapped)."""
    return np.arcsin(np.clip(0.5 * length * kappa, -1.0, 1.0))


#: highway-env 1.12's ControlledVehicle controller time constants [s]: TAU_HEADING, TAU_PURSUIT, TAU_LATERAL
_TAU_HEADING, _TAU_PURSUIT, _TAU_LATERAL = 0.2, 0.1, 0.6


def _lane_curvature(lane: object, s: FloatArray) -> FloatArray:
    """Curvature of a lane's centre line at arc lengths ``s`` [1/m] (central difference over 1 m)."""
    return wrap_angle(lane_heading(lane, s + 0.5) - lane_heading(lane, s - 0.5)) / 1.0


def _in_range(state: WorldState, max_range: float | None) -> list[OtherVehicle]:
    """Return the road users within ``max_range`` of the ego (all of them for None), in ``state.others`` order."""
    if max_range is None or not state.others:
        return list(state.others)
    d = np.array([o.state[:2] for o in state.others]) - state.ego[None, :2]
    near = np.hypot(d[:, 0], d[:, 1]) <= max_range
    return [o for o, ok in zip(state.others, near.tolist(), strict=True) if ok]


def predict_constant_speed(state: WorldState, times: FloatArray, *, max_range: float | None = None,
                           tau_lateral: float | None = None, body: bool = True) -> Prediction:
    """Predict every other road user of a snapshot.

    Parameters
    ----------
    state : WorldState
        The snapshot.
    times : ndarray of shape (K,)
        Times from now [s], starting at 0.
    max_range : float, optional
        Ignore road users farther than this from the ego [m].
    tau_lateral : float, optional
        See :func:`predict_vehicle` (None: highway-env's lane controller, at the snapshot's ``dt_sim``).
    body : bool
        See :func:`predict_vehicle` (False: mplib 0.4's centre-line course, for comparison).

    Returns
    -------
    Prediction
        One row per kept road user, in ``state.others`` order.
    """
    times = np.asarray(times, dtype=np.float64)
    network = state.road.network
    kept = _in_range(state, max_range)
    n, k = len(kept), times.shape[0]
    xy = np.empty((n, k, 2))
    heading = np.empty((n, k))
    frame = np.empty((n, k))
    for i, o in enumerate(kept):
        xy[i], heading[i], frame[i] = _predict_vehicle(network, o, times, tau_lateral, None, body, state.dt_sim)
    return Prediction(
        times=times, xy=xy, heading=heading,
        speed=np.array([o.state[3] for o in kept], dtype=np.float64),
        length=np.array([o.length for o in kept], dtype=np.float64),
        width=np.array([o.width for o in kept], dtype=np.float64),
        lane_index=[o.lane_index for o in kept],
        crashed=np.array([o.crashed for o in kept], dtype=bool), frame=frame, route=[o.route for o in kept],
    )


#: IDM parameters of highway-env 1.12's IDMVehicle (ACC_MAX, COMFORT_ACC_MAX, COMFORT_ACC_MIN, DISTANCE_WANTED,
#: TIME_WANTED, DELTA) in [m/s²], [m/s²], [m/s²], [m], [s], [-]; used for IDM vehicles of unknown parameters.
IDM_DEFAULTS: tuple[float, float, float, float, float, float] = (6.0, 3.0, -5.0, 10.0, 1.5, 4.0)


IDM_STEP = 0.25  # [s] integration step of the IDM prediction
NEXT_LEADERS = 3  # most leaders on the next lane of a road user's route (:func:`_next_leaders`)
YIELD_REACH = 2.0  # [m] a car standing in a junction this much beyond a lane's on_lane margin counts as on it
#: [m/s] highway-env's ``Vehicle.MIN_SPEED``: its IDM vehicles reverse when closer to their leader than IDM's
#: standstill gap (the interaction term outweighs the free term at v = 0), and the prediction lets them.
MIN_SPEED = -40.0


@numba.njit(cache=True)
def _integrate_idm(v0: FloatArray, v_ego: float, lead: NDArray[np.intp], has: NDArray[np.bool_], off: FloatArray,
                   act: FloatArray, until: FloatArray, params: FloatArray, tgt: FloatArray, tgt_after: FloatArray,
                   t_switch: float, sqrt_ab: FloatArray, is_idm: NDArray[np.bool_], crashed: NDArray[np.bool_],
                   n_q: int, step: float
                   ) -> tuple[FloatArray, FloatArray]:  # pragma: no cover - compiled (covered through predict_idm)
    """Integrate IDM: travelled distance and speed (N + 1, n_q + 1) on the ``step`` grid; row N is the ego.

    ``lead``, ``has``, ``off``, ``act`` and ``until`` have one column per leader slot (own lane, target lane, next
    lane); a slot's leader counts from the step at which the follower has travelled ``act`` (to half a car length
    before its lane's end for the next lane's leader, -inf for the others) until time ``until`` (when that leader
    leaves the lane; inf for the others). Every road user moves from the previous column's values (a
    simultaneous update), with the same floating-point operations, in the same order, as the array version that this
    loop replaced (identical predictions where NumPy's ``power`` is the C library's ``pow``; on AVX-512 hosts its SIMD
    ``power`` differs in the last bit of some results); it saves the ~15 small-array calls per step that dominated the
    prediction's cost.
    """
    n = v0.shape[0]
    step2 = step * step  # the array form's step**2: one correctly rounded product either way
    dist = np.zeros((n + 1, n_q + 1))
    speed = np.zeros((n + 1, n_q + 1))
    for q in range(n_q + 1):
        speed[n, q] = v_ego
        dist[n, q] = v_ego * (q * step)
    for i in range(n):
        speed[i, 0] = v0[i]
    for q in range(1, n_q + 1):
        for i in range(n):
            acc_max, a_c = params[i, 0], params[i, 1]
            d0, t_w, delta = params[i, 3], params[i, 4], params[i, 5]
            v = speed[i, q - 1]
            target = tgt[i] if (q - 1) * step < t_switch - 1e-9 else tgt_after[i]  # the target speed from t_switch
            free = a_c * (1.0 - (max(v, 0.0) / target) ** delta)  # IDMVehicle.acceleration: max(speed, 0)
            inter = np.inf
            for c in range(lead.shape[1]):
                if has[i, c] and dist[i, q - 1] >= act[i, c] and (q - 1) * step < until[i, c]:
                    j = lead[i, c]
                    gap = off[i, c] + dist[j, q - 1] - dist[i, q - 1]
                    if abs(gap) < 1e-9:
                        gap = 1e-9
                    d_star = d0 + v * t_w + v * (v - speed[j, q - 1]) / (2.0 * sqrt_ab[i])
                    r = d_star / gap
                    inter = min(inter, free - a_c * (r * r))
            acc = min(max(min(free, inter), -acc_max), acc_max)
            if crashed[i]:
                acc = -v
            elif not is_idm[i]:
                acc = 0.0
            d_new = dist[i, q - 1] + v * step + 0.5 * acc * step2
            v_new = v + acc * step
            if is_idm[i] and not crashed[i] and (v < 0.0 or (v_new < 0.0 and inter < free)):
                # highway-env does not stop its IDM vehicles at v = 0: one closer to its leader than IDM's
                # standstill gap backs up (a car that cut in at low speed, a queue's squeezed gaps; a reversing
                # leader ran into the stopped ego at densities 2.5 and 3.0, seeds 141 and 317). Only the gap
                # makes it back up: a car braking for target speed 0 (yielding) dithers about v = 0 in highway-env,
                # which this coarse step would turn into a drift backwards
                speed[i, q] = max(v_new, MIN_SPEED)
                dist[i, q] = d_new
            else:
                speed[i, q] = max(v_new, 0.0)
                dist[i, q] = max(d_new, dist[i, q - 1])  # a vehicle that stops within the step does not roll back
    return dist, speed


def _leaders(state: WorldState, kept: list[OtherVehicle], use_target: bool
             ) -> tuple[NDArray[np.intp], FloatArray]:
    """Leader of each kept road user in its lane (or target lane), as highway-env's ``neighbour_vehicles``.

    A road user is on a lane when its centre is within the lane's width / 2 + 1 m and its longitudinal
    coordinate within the lane's extent (``AbstractLane.on_lane`` with margin 1, same lane segment only, as
    highway-env's default ``neighbour_vehicles_connected_lanes=False``). Candidates are the kept road users and
    the ego (index ``n``, predicted at constant speed).

    Returns
    -------
    leader : ndarray of int, shape (N,)
        Index of the leader (``n`` for the ego, -1 for none).
    offset : ndarray of shape (N,)
        Longitudinal distance leader − follower at time 0 along the follower's lane [m] (centre to centre).
    """
    network = state.road.network
    n = len(kept)
    pts = np.array([o.state[:2] for o in kept] + [state.ego[:2]], dtype=np.float64).reshape(n + 1, 2)
    leader = np.full(n, -1, dtype=np.intp)
    offset = np.full(n, np.inf)
    by_lane: dict[tuple[str, str, int], list[int]] = {}
    for i, o in enumerate(kept):
        li = o.target_lane_index if use_target else o.lane_index
        if o.static or o.idm is None or li is None or (use_target and li == o.lane_index):
            continue
        by_lane.setdefault((li[0], li[1], int(li[2])), []).append(i)
    for li, members in by_lane.items():
        lane = network.get_lane(li)
        s, r = lane_local(lane, pts)
        width = float(lane.width_at(0.0))
        on = (np.abs(r) <= width / 2 + 1.0) & (s >= -lane.VEHICLE_LENGTH) & (s < lane.length + lane.VEHICLE_LENGTH)
        for i in members:
            ahead = on & (s >= s[i])
            ahead[i] = False
            if np.any(ahead):
                cand = np.flatnonzero(ahead)
                j = int(cand[np.argmin(s[cand])])
                leader[i] = j
                offset[i] = float(s[j] - s[i])
    return leader, offset


def _next_leaders(state: WorldState, kept: list[OtherVehicle], times: FloatArray
                  ) -> tuple[NDArray[np.intp], FloatArray, FloatArray, FloatArray]:
    """Leader of each kept road user on the *next* lane of its route, seen once it gets there.

    highway-env's IDM looks for its leader on its current lane only (:func:`_leaders`); when the vehicle
    comes within half a car length of the lane's end and takes the next lane of its route as its target, a
    slow car there (a queue on a junction's exit, a car standing in the junction) becomes its leader at once,
    and it brakes hard. Any road user on that lane counts, whatever its heading, as ``AbstractLane.on_lane``
    with margin 1 judges it.

    The leaders are the ``NEXT_LEADERS`` nearest road users on the next lane, ahead of where the follower enters
    it, that are still on it when the follower gets there (at constant speed): each one's lane-following
    constant-speed prediction decides until when it stays on the lane, and it is the follower's leader only until
    then (highway-env takes the nearest one at each frame: a car crossing the lane ahead of one standing on it
    hides that one only while it is there). A car that turns off the
    lane, or crosses it, soon stops being one (seed 499, found in testing: a car turning away from a straight-on
    car's lane, taken for its leader for the whole horizon, had it brake for 4 s in the prediction, and the ego
    entered the gap that this opened). The ego is never that leader: it is not predicted to stay on another road
    user's lane (its left turn crosses the oncoming cars' lanes), and others are not predicted to yield to it.

    On a ``RegulatedRoad``, a road user standing on a junction's inner lane (yielding) counts as on the next lane
    up to ``YIELD_REACH`` beyond the on-lane margin, for the whole horizon: highway-env re-decides yielding twice a
    second and releases a standing car at once, which then creeps on. At intersection-v0 seed 448 an oncoming
    left-turner stood yielding 3.2 m off a left-turner's arc (0.2 m outside the margin), moved off onto it 1 s
    after the ego went, and the left-turner braked there, in the ego's path.

    Returns
    -------
    leader : ndarray of int, shape (N, NEXT_LEADERS)
        Index of each leader (-1 for none), nearest first.
    offset : ndarray of shape (N, NEXT_LEADERS)
        Distance leader − follower along the follower's path at time 0 [m].
    switch : ndarray of shape (N, NEXT_LEADERS)
        Distance the follower travels before it sees the leaders [m] (inf where it has none).
    until : ndarray of shape (N, NEXT_LEADERS)
        Time from which each leader is no longer on the lane [s] (inf: past the horizon).
    """
    network = state.road.network
    n = len(kept)
    pts = np.array([o.state[:2] for o in kept], dtype=np.float64).reshape(n, 2)
    leader = np.full((n, NEXT_LEADERS), -1, dtype=np.intp)
    offset = np.full((n, NEXT_LEADERS), np.inf)
    switch = np.full((n, NEXT_LEADERS), np.inf)
    until = np.full((n, NEXT_LEADERS), np.inf)
    from highway_env.road.regulation import RegulatedRoad

    # road users standing on a junction's inner lane are yielding there (RegulatedRoad only); highway-env re-decides
    # that twice a second, and a standing one is released at once and creeps on
    regulated = isinstance(state.road, RegulatedRoad)
    standing = np.array([regulated and not o.static and abs(float(o.state[3])) < 0.5
                         and inside_junction(network, o.lane_index) for o in kept], dtype=bool)
    paths: dict[int, FloatArray] = {}  # constant-speed positions of the candidates, computed once each
    horizon = float(times[-1])
    next_of: dict[tuple, LaneIndex | None] = {}
    for i, o in enumerate(kept):
        li = o.lane_index
        if o.static or o.idm is None or li is None or o.crashed:
            continue
        li = (li[0], li[1], int(li[2]))
        lane = network.get_lane(li)
        s_i = float(lane_local(lane, o.state[:2])[0])
        # ControlledVehicle.follow_road switches its target lane half a car length before the end, and IDM then
        # brakes for the leaders of both lanes
        d_switch = max(float(lane.length) - 0.5 * lane.VEHICLE_LENGTH - s_i, 0.0)
        if d_switch > max(float(o.state[3]), float(o.target_speed or 0.0)) * horizon:
            continue  # it does not get there within the horizon (most road users on a long lane)
        key = (li, tuple(o.route) if o.route else None)
        if key not in next_of:  # road users on one lane with one route share it (exit-v0: most of them)
            next_of[key] = _next_lane(network, li, list(o.route) if o.route else None, lane.position(lane.length, 0.0))
        nxt = next_of[key]
        if nxt is None:
            continue
        ahead_lane = network.get_lane(nxt)
        s, r = lane_local(ahead_lane, pts)
        s_in = float(lane_local(ahead_lane, lane.position(lane.length, 0.0))[0])
        half = float(ahead_lane.width_at(0.0)) / 2 + 1.0
        end = ahead_lane.length + ahead_lane.VEHICLE_LENGTH
        near = standing & (np.abs(r) <= half + YIELD_REACH) & (s >= s_in) & (s < end)
        on = ((np.abs(r) <= half) & (s >= s_in) & (s < end)) | near
        on[i] = False
        if not np.any(on):
            continue
        t_switch = d_switch / max(float(o.state[3]), 0.1)
        c = 0
        for j in np.flatnonzero(on)[np.argsort(s[on], kind="stable")].tolist():
            other = kept[j]
            own = other.lane_index is not None and (other.lane_index[0], other.lane_index[1], int(other.lane_index[2]))
            v_j = float(other.state[3])
            if near[j]:
                t_off = np.inf  # it stays there, or moves off onto the lane
            elif own == nxt and (other.target_lane_index or other.lane_index) == other.lane_index and v_j >= 0.0:
                # it drives along that lane and keeps to it: on it until it passes the end (on the times' grid)
                k_off = int(np.searchsorted(float(s[j]) + v_j * times, end))
                t_off = float(times[k_off]) if k_off < times.shape[0] else np.inf
            else:
                if j not in paths:
                    paths[j] = predict_vehicle(network, other, times, body=False, dt_sim=state.dt_sim)[0]
                s_j, r_j = lane_local(ahead_lane, paths[j])
                off_lane = np.flatnonzero((np.abs(r_j) > half) | (s_j < -ahead_lane.VEHICLE_LENGTH) | (s_j >= end))
                t_off = float(times[off_lane[0]]) if off_lane.size else np.inf
            if t_off > t_switch:
                leader[i, c], switch[i, c], until[i, c] = j, d_switch, t_off
                offset[i, c] = float(lane.length) - s_i + float(s[j]) - s_in
                c += 1
                if c == NEXT_LEADERS:
                    break
    return leader, offset, switch, until


def next_regulation_s(state: WorldState) -> float:
    """Time from the snapshot to the next ``RegulatedRoad.enforce_road_rules`` [s] (0 on other roads).

    ``RegulatedRoad.step`` counts simulation steps and enforces the rules, before anything moves, in every step whose
    count is a multiple of ``1 / dt_sim / REGULATION_FREQUENCY`` (7 steps, 0.47 s, at intersection-v0's 15 Hz).
    """
    steps = getattr(state.road, "steps", None)
    freq = getattr(state.road, "REGULATION_FREQUENCY", None)
    if steps is None or not freq or state.dt_sim <= 0.0:
        return 0.0
    period = int(1.0 / state.dt_sim / float(freq))
    if period <= 0:
        return 0.0
    return float(period - 1 - int(steps) % period) * float(state.dt_sim)


def _yielders(state: WorldState, kept: list[OtherVehicle], xy_cs: FloatArray, heading_cs: FloatArray,
              times: FloatArray, t0: float = 0.0) -> NDArray[np.bool_]:
    """Road users that highway-env's ``RegulatedRoad.enforce_road_rules`` will make yield to each other at ``t0``.

    Two road users conflict when their constant-speed lane-following predictions at t0 + 0.25 .. t0 + 2.75 s come within
    one vehicle length and their boxes, stretched to 1.5 lengths and 0.9 widths, overlap
    (``is_conflict_possible``); the one on the lane of lower ``priority`` yields, or the one behind at equal
    priority (``respect_priorities``). A yielding IDM vehicle gets target speed 0.
    """
    n = len(kept)
    out = np.zeros(n, dtype=bool)
    if n < 2:
        return out
    network = state.road.network
    q = np.flatnonzero((times >= t0 + 0.25 - 1e-9) & (times <= t0 + 2.75 + 1e-9))
    if q.size == 0:
        return out
    moving = np.array([(not o.static) and o.idm is not None and o.lane_index is not None for o in kept])
    prio = np.array([int(getattr(network.get_lane(o.lane_index), "priority", 0)) if o.lane_index is not None else 0
                     for o in kept])
    p = xy_cs[:, q]  # (N, Q, 2)
    d = np.sqrt(np.sum((p[:, None] - p[None, :]) ** 2, axis=-1))  # (N, N, Q)
    length = np.array([o.length for o in kept])
    width = np.array([o.width for o in kept])
    near = d <= length[:, None, None]
    near &= moving[:, None, None] & moving[None, :, None]
    near[np.arange(n), np.arange(n)] = False
    ii, jj, kk = np.nonzero(near)
    sel = ii < jj
    ii, jj, kk = ii[sel], jj[sel], kk[sel]
    if ii.size == 0:
        return out
    half_i = np.column_stack([0.75 * length[ii], 0.45 * width[ii]])
    half_j = np.column_stack([0.75 * length[jj], 0.45 * width[jj]])
    hit = boxes_overlap(p[ii, kk], heading_cs[ii, q[kk]], half_i, p[jj, kk], heading_cs[jj, q[kk]], half_j)
    for i, j in set(zip(ii[hit].tolist(), jj[hit].tolist(), strict=True)):
        if prio[i] != prio[j]:
            out[i if prio[i] < prio[j] else j] = True
            continue
        hi, hj = float(kept[i].state[2]), float(kept[j].state[2])
        dij = kept[j].state[:2] - kept[i].state[:2]
        front_ij = float(dij @ np.array([np.cos(hi), np.sin(hi)]))  # v_i.front_distance_to(v_j)
        front_ji = float(-dij @ np.array([np.cos(hj), np.sin(hj)]))
        out[i if front_ij > front_ji else j] = True
    return out


def predict_idm(state: WorldState, times: FloatArray, *, max_range: float | None = None,
                tau_lateral: float | None = None, body: bool = True, next_leaders: bool = True) -> Prediction:
    """Interaction-aware prediction: every IDM road user follows its lane with highway-env's IDM.

    Each IDM vehicle (``OtherVehicle.idm`` set) integrates highway-env's ``IDMVehicle.acceleration`` along its lane (as
    :func:`predict_vehicle` follows it), with its own parameters and target speed (capped by the lane's speed
    limit), behind the leader found at time 0 by :func:`_leaders` in its lane and, while it changes lanes, in its
    target lane, and, from half a car length before its lane's end, behind the leader that :func:`_next_leaders`
    finds on the next lane of its route (the smallest acceleration, as ``IDMVehicle.act``); the leader moves by its
    own prediction (the ego: constant speed). Accelerations are clipped to ``±ACC_MAX``; speeds stop at 0, except
    that an IDM vehicle closer to its leader than IDM's standstill gap backs up, as highway-env's do. A crashed
    vehicle brakes with ``a = −v`` (highway-env's ``clip_actions``). On a ``RegulatedRoad`` the road users that
    :func:`_yielders` finds in conflict at the next rule enforcement (:func:`next_regulation_s`, up to 0.4 s ahead)
    yield from then on (target speed 0), as the road's priority rules make them; those yielding in the snapshot keep
    target speed 0 until then and are released there (the lane's limit) unless still in conflict. Other road users
    keep their speed.

    What it misses: MOBIL lane changes not yet started (the planner adds, beside this prediction, those that MOBIL
    would start now: :func:`with_lane_changes`; later decisions, and the braking of the cars that a lane change
    puts a car in front of, are not predicted); leaders changing within the horizon (a vehicle entering the
    lane; on the next lane, the leader is the one there at time 0); the ego's own future motion (followers see it at
    constant speed; others yielding to the ego are not predicted to yield); the rule enforcements after the next one
    (highway-env enforces them twice a second: a car released there that comes into conflict again yields again);
    random behaviour parameters of other vehicle classes; in curves (see
    :func:`predict_vehicle`), the slip angle's build-up where a lane's curvature changes and the arc length a car
    gains riding inside a curve (up to 5 %).

    Parameters
    ----------
    state : WorldState
        The snapshot.
    times : ndarray of shape (K,)
        Times from now [s], starting at 0, uniform step.
    max_range : float, optional
        Ignore road users farther than this from the ego [m].
    tau_lateral : float, optional
        See :func:`predict_vehicle` (None: highway-env's lane controller, at the snapshot's ``dt_sim``).
    body : bool
        See :func:`predict_vehicle` (False: mplib 0.4's centre-line course, for comparison).
    next_leaders : bool
        Brake behind the leader on the next lane of each road user's route (False: mplib 0.6.6's leaders, on
        the current and target lane only, for comparison).

    Returns
    -------
    Prediction
        One row per kept road user, in ``state.others`` order, with ``speed_t``.
    """
    from highway_env.road.regulation import RegulatedRoad

    times = np.asarray(times, dtype=np.float64)
    network = state.road.network
    kept = _in_range(state, max_range)
    n, k = len(kept), times.shape[0]
    params = np.array([o.idm if o.idm is not None else IDM_DEFAULTS for o in kept], dtype=np.float64).reshape(n, 6)
    is_idm = np.array([o.idm is not None and not o.static and not o.crashed for o in kept], dtype=bool)
    # an IDM vehicle may be backing up already (see MIN_SPEED); the others are taken at their speed, at least 0
    v0 = np.array([0.0 if o.static else float(o.state[3]) if is_idm[i] else max(float(o.state[3]), 0.0)
                   for i, o in enumerate(kept)], dtype=np.float64)
    crashed = np.array([o.crashed and not o.static for o in kept], dtype=bool)
    target = np.array([o.target_speed if o.target_speed is not None else o.state[3] for o in kept],
                      dtype=np.float64)
    limits = [network.get_lane(o.lane_index).speed_limit if o.lane_index is not None else None for o in kept]
    lane_limit = np.array([np.nan if lim is None else float(lim) for lim in limits], dtype=np.float64)
    capped = is_idm & ~np.isnan(lane_limit)  # highway-env caps the IDM target speed at the lane's limit
    target[capped] = np.minimum(np.maximum(target[capped], 0.0), lane_limit[capped])
    if isinstance(state.road, RegulatedRoad) and n > 0:
        # the rules are enforced at the next regulation step, not now: those yielding then are released (target
        # speed back to the lane's limit, YIELD_DURATION being 0) and those in conflict from there yield
        t_switch = next_regulation_s(state)
        yields = np.zeros(n, dtype=bool)
        if n > 1:  # conflicts need two road users
            xy_cs = np.empty((n, k, 2))
            h_cs = np.empty((n, k))
            for i, o in enumerate(kept):
                xy_cs[i], h_cs[i] = predict_vehicle(network, o, times, tau_lateral, body=False, dt_sim=state.dt_sim)
            yields = _yielders(state, kept, xy_cs, h_cs, times, t_switch)
        yielding = np.array([o.yielding for o in kept], dtype=bool) & ~np.isnan(lane_limit)
        released = np.where(yielding, lane_limit, target)
        target_after = np.where(yields & is_idm, 0.0, released)
    else:
        t_switch, target_after = math.inf, target
    lead_a, off_a = _leaders(state, kept, use_target=False)
    lead_b, off_b = _leaders(state, kept, use_target=True)
    if next_leaders:
        lead_c, off_c, act_c, until_c = _next_leaders(state, kept, times)
    else:
        lead_c = np.full((n, NEXT_LEADERS), -1, dtype=np.intp)
        off_c = act_c = until_c = np.full((n, NEXT_LEADERS), np.inf)
    lead = np.column_stack([lead_a, lead_b, lead_c])  # (N, 2 + NEXT_LEADERS): own lane, target lane, next lane
    has = lead >= 0
    lead = np.where(has, lead, n)
    off = np.where(has, np.column_stack([off_a, off_b, off_c]), 1.0)
    act = np.column_stack([np.full((n, 2), -np.inf), act_c])  # inf where a slot has no leader
    until = np.column_stack([np.full((n, 2), np.inf), until_c])
    sqrt_ab = np.sqrt(np.maximum(-params[:, 1] * params[:, 2], 1e-9))
    tgt = np.maximum(np.abs(target), 1e-9)
    tgt_after = np.maximum(np.abs(target_after), 1e-9)
    # integrate on a coarser grid than the prediction's (IDM_STEP), then interpolate: IDM's response to a leader is
    # smooth on that scale
    n_q = max(int(math.ceil(float(times[-1]) / IDM_STEP - 1e-9)), 1)
    dist_g, speed_g = _integrate_idm(v0, max(float(state.ego[3]), 0.0), lead, has, off, act, until, params, tgt,
                                     tgt_after, t_switch, sqrt_ab, is_idm, crashed, n_q, IDM_STEP)
    j = np.minimum((times / IDM_STEP).astype(np.intp), n_q - 1)
    w = np.clip(times / IDM_STEP - j, 0.0, 1.0)
    dist = dist_g[:n, j] * (1.0 - w) + dist_g[:n, j + 1] * w
    speed = speed_g[:n, j] * (1.0 - w) + speed_g[:n, j + 1] * w
    xy = np.empty((n, k, 2))
    heading = np.empty((n, k))
    frame = np.empty((n, k))
    for i, o in enumerate(kept):
        xy[i], heading[i], frame[i] = _predict_vehicle(network, o, times, tau_lateral, dist[i], body, state.dt_sim)
    return Prediction(
        times=times, xy=xy, heading=heading, speed=v0,
        length=np.array([o.length for o in kept], dtype=np.float64),
        width=np.array([o.width for o in kept], dtype=np.float64),
        lane_index=[o.lane_index for o in kept], speed_t=speed, crashed=crashed, frame=frame,
        route=[o.route for o in kept],
    )


#: [m] road users within this distance of the ego are checked for a MOBIL lane change
MOBIL_RANGE_M = 60.0


class _NeighbourView:
    """A road's ``neighbour_vehicles`` for straight lanes, vectorised over its vehicles (the road read only).

    highway-env's own search is a Python loop over every vehicle and object per query; MOBIL asks two per side
    lane. This one projects all of them onto the lane at once and keeps highway-env's rules: on the lane within a
    metre of its edges (``on_lane(margin=1)``), the front one the nearest at or ahead of the vehicle's own
    coordinate, the rear one the nearest behind it. Other lanes, and roads that search connected lanes too,
    go to the road's own method. Pass it as a vehicle's ``road`` (on a shallow copy of the vehicle) to run
    highway-env's ``mobil`` with it.
    """

    def __init__(self, road: Any) -> None:
        from highway_env.vehicle.objects import Landmark

        self._road = road
        self.network = road.network
        self._users = [u for u in list(road.vehicles) + list(road.objects) if not isinstance(u, Landmark)]
        self._xy = np.array([u.position for u in self._users], dtype=np.float64).reshape(-1, 2)
        self._row = {id(u): k for k, u in enumerate(self._users)}
        self._exact = bool(getattr(road, "neighbour_vehicles_connected_lanes", False))
        self.skip: Any = None  # the vehicle a probe stands for (its copy is not in the road)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._road, name)

    def neighbour_vehicles(self, vehicle: Any, lane_index: Any = None) -> tuple[Any, Any]:
        lane_index = lane_index or vehicle.lane_index
        if not lane_index:
            return None, None
        lane = self.network.get_lane(lane_index)
        if self._exact or type(lane) is not StraightLane:
            # the road's own search leaves out the vehicle asked about: the one the probe stands for, not the probe
            return self._road.neighbour_vehicles(self.skip if self.skip is not None else vehicle, lane_index)
        delta = self._xy - lane.start
        s_v = delta @ lane.direction
        lat_v = delta @ lane.direction_lateral
        s = float((np.asarray(vehicle.position) - lane.start) @ lane.direction)
        on = ((np.abs(lat_v) <= 0.5 * lane.width + 1.0) & (s_v >= -lane.VEHICLE_LENGTH)
              & (s_v < lane.length + lane.VEHICLE_LENGTH))
        for u in (vehicle, self.skip):
            k = self._row.get(id(u))
            if k is not None:
                on[k] = False
        ahead = np.flatnonzero(on & (s_v >= s))
        behind = np.flatnonzero(on & (s_v < s))
        front = self._users[int(ahead[np.argmin(s_v[ahead])])] if ahead.size else None
        rear = self._users[int(behind[np.argmax(s_v[behind])])] if behind.size else None
        return front, rear


def mobil_lane_changes(state: WorldState, max_range: float = MOBIL_RANGE_M, due_s: float | None = None,
                       ahead: bool = False) -> list[tuple[int, OtherVehicle]]:
    """Road users that highway-env's MOBIL would send into a side lane, as copies with that lane as their target.

    highway-env's IDM vehicles decide a lane change once a second (``change_lane_policy``: a lane beside theirs,
    reachable, while they move at 1 m/s or more, and ``mobil`` accepts it), and the ego's snapshot holds none that
    has not started yet. This evaluates their own ``mobil`` on the live road (it reads the road and changes
    nothing) for the road users within ``max_range`` of the ego that drive in their lane. Each lane it accepts is
    returned as ``(i, copy)``: ``i`` indexes ``state.others``, and the copy of that :class:`OtherVehicle` has the
    side lane as its ``target_lane_index`` (:func:`with_lane_changes` predicts it). MOBIL sees the ego where
    highway-env does: within a metre of a lane's edge it counts as on that lane. ``mobil`` runs on a shallow copy
    of the vehicle whose road is a :class:`_NeighbourView` (the same neighbours, found at once).

    ``due_s``: only the road users whose next decision comes within this many seconds (``LANE_CHANGE_DELAY`` less
    their ``timer``); all of them by default. ``ahead``: only those whose centre is ahead of the ego's, along its
    heading.

    None where the snapshot's road users are not the road's own vehicles (a scene built by hand).
    """
    road, ego = state.road, state.ego_vehicle
    if road is None or ego is None or not state.others:
        return []
    import copy

    from highway_env.vehicle.behavior import IDMVehicle

    vehicles = [v for v in road.vehicles if v is not ego]
    if len(vehicles) > len(state.others):
        return []
    out: list[tuple[int, OtherVehicle]] = []
    ex, ey = float(state.ego[0]), float(state.ego[1])
    ux, uy = math.cos(float(state.ego[2])), math.sin(float(state.ego[2]))  # the ego's heading, for ``ahead``
    ego_road, ego_k = state.ego_lane_index[:2], int(state.ego_lane_index[2])
    view: _NeighbourView | None = None
    for i, (v, o) in enumerate(zip(vehicles, state.others, strict=False)):
        if float(o.state[0]) != float(v.position[0]) or float(o.state[1]) != float(v.position[1]):
            return []
        if (not isinstance(v, IDMVehicle) or not v.enable_lane_change or v.crashed or v.lane_index is None
                or v.lane_index != v.target_lane_index or abs(float(v.speed)) < 1.0
                or math.hypot(float(v.position[0]) - ex, float(v.position[1]) - ey) > max_range):
            continue
        if due_s is not None and float(v.LANE_CHANGE_DELAY) - float(v.timer) > due_s:
            continue
        if ahead and (float(v.position[0]) - ex) * ux + (float(v.position[1]) - ey) * uy <= 0.0:
            continue
        for li in road.network.side_lanes(v.lane_index):
            # on the ego's road, a lane change into a lane two or more from the ego's cannot meet its plans
            # (one lane change each way within the horizon). Except one backing up: to back into the lane beyond,
            # highway-env's controller swings its nose the other way, towards the ego (highway-fast-v0 at
            # vehicles_density 3.0, seed 25029, unseen: a car backing at 2 m/s in the lane beside the ego's, bound
            # for the lane beyond, turned by 0.7 rad, its front corner 1.4 m into the ego's lane, unpredicted)
            if tuple(li[:2]) == ego_road and abs(int(li[2]) - ego_k) > 1 and float(v.speed) > 0.0:
                continue
            if not road.network.get_lane(li).is_reachable_from(v.position):
                continue
            if view is None:
                view = _NeighbourView(road)
            view.skip = v
            probe = copy.copy(v)
            probe.road = view
            if probe.mobil(li):
                out.append((i, replace(o, target_lane_index=tuple(li))))
    return out


def with_lane_changes(pred: Prediction, state: WorldState, times: FloatArray, predict: Any,
                      max_range: float | None = None, due_s: float | None = None, ahead: bool = False
                      ) -> Prediction:
    """Add to ``pred`` the lane changes that MOBIL would start now (:func:`mobil_lane_changes`).

    Each road user keeps its own prediction in lane, and its lane change is added as one more road user: the
    lane change may come at the next decision, a second later or not at all, and the checks must clear both. The
    lane changes are predicted by ``predict`` itself (:func:`predict_idm` or :func:`predict_constant_speed`),
    with the road user that changes lanes in place of the one that stays, one side lane at a time: predicted side
    by side, the two copies of one car would be each other's leader (the one behind braking to a stop at once).
    ``due_s`` and ``ahead`` keep only the lane changes decided within that many seconds, and only those of road
    users ahead of the ego (:func:`mobil_lane_changes`).
    """
    moves = mobil_lane_changes(state, due_s=due_s, ahead=ahead)
    if not moves:
        return pred
    rounds: list[list[tuple[int, OtherVehicle]]] = []
    seen: dict[int, int] = {}
    for i, ghost in moves:  # a car that may go either way: its second lane change in the second round
        k = seen[i] = seen.get(i, -1) + 1
        if k == len(rounds):
            rounds.append([])
        rounds[k].append((i, ghost))
    parts = [pred]
    for r in rounds:
        others = list(state.others)
        for i, ghost in r:
            others[i] = ghost
        alt = predict(replace(state, others=others), times, max_range=max_range)
        start = alt.xy[:, 0] if alt.n else np.zeros((0, 2))
        keep = np.zeros(alt.n, dtype=bool)
        for _, ghost in r:
            keep |= (start[:, 0] == ghost.state[0]) & (start[:, 1] == ghost.state[1])
        if np.any(keep):
            parts.append(alt.select(keep))
    return Prediction.concat(parts)
