"""Followers that lose sight of the ego: highway-env's IDM looks for its leader on its own lane segment only.

highway-env's ``Road.neighbour_vehicles`` (with its default ``neighbour_vehicles_connected_lanes=False``) finds a
vehicle's leader among the road users that ``AbstractLane.on_lane`` puts on the vehicle's own lane, with margin 1:
centre within the lane's half width + 1 m, and longitudinally from one ``VEHICLE_LENGTH`` (5 m) before the lane's
start to one after its end. Only when the vehicle's centre comes within half a ``VEHICLE_LENGTH`` of its lane's end
(``AbstractLane.after_end``) does ``IDMVehicle.act`` look at the next lane of its route as well. In between lies a
blind stretch: an ego whose centre is more than 5 m past the end of a follower's lane, and still in that lane's
corridor, is no leader of the follower until the follower reaches the end of its lane, and then it is as close as
it is. The follower accelerates towards it, as if the road were free, and brakes only from there, at IDM's
``ACC_MAX`` at most.

Found unseen at intersection-v0 (seeds 14107 and 14192, the defaults): the ego, stopped in the junction by two
wrecks on its left turn, stood with its centre 5.0-5.2 m past the end of its entry lane. A car behind it on the
entry lane had been braking for it; when the ego crept 0.2 m on, the car lost sight of it, sped up, saw it again
only 2.6 m behind it, at 7 m/s, and ran into it. The search's prediction had that car brake for the ego as the
ego stood at the decision (a leader at constant speed), and did not know that the plan's creep would end it.

:func:`blind_followers` finds the road users, at the decision, that can lose sight of the ego within the plans'
time span; :func:`blind_threat` runs each one's IDM against a plan, seeing the ego only where highway-env's IDM
would, and rejects the plan where the follower would run into the ego.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from highway_env.road.lane import AbstractLane
from numpy.typing import NDArray

from mplib import wrap_angle
from planner._collision import box_corners
from planner._prediction import _in_range
from planner._road import lane_heading, lane_local
from planner._world import WorldState

__all__ = ["BlindFollower", "blind_followers", "blind_threat"]

FloatArray = NDArray[np.float64]

#: [m] the follower's front must stay this far behind the ego's rear (one 15 Hz frame of a 10 m/s car is 0.7 m)
BLIND_MARGIN_M = 1.0
#: [s] after a plan's end the ego is taken to go on at its last speed for this long (a follower arriving just after
#: the horizon runs into an ego that the plan left standing in its blind stretch)
BLIND_HOLD_S = 2.0
#: [rad] a road user is a blind follower only where the ego heads along its lane within this at the decision (a car
#: crossing the extension of another lane's end, as at a junction, is that car's crossing traffic, which the
#: collision check covers)
BLIND_HEADING = 0.25 * math.pi
#: [m] the follower's path is its lane's axis, extended past the lane's end, widened by its half width and this (lane
#: following in highway-env keeps a car within a few centimetres of the axis)
BLIND_PATH_MARGIN_M = 0.5


@dataclass(frozen=True)
class BlindFollower:
    """A road user behind the ego that sees it only while the ego is on its lane, as highway-env's IDM does.

    Attributes
    ----------
    lane : AbstractLane
        The road user's lane at the decision.
    half_width : float
        Half the lane's width plus ``on_lane``'s margin of 1 m [m]: the corridor, and the visible stretch's width.
    visible_end : float
        Arc length of the lane up to which a centre is on it [m] (its length plus ``VEHICLE_LENGTH``).
    s_see : float
        Arc length from which the road user looks at the next lane of its route too [m] (half a ``VEHICLE_LENGTH``
        short of the lane's end).
    s0, v0 : float
        Its arc length [m] and speed [m/s] at the decision.
    half_length, path_half_width : float
        Its half length and half width [m].
    target : float
        Its IDM target speed [m/s] (the lane's limit where it is yielding: the next rule enforcement releases it).
    idm : tuple of 6 floats
        Its IDM parameters, as ``OtherVehicle.idm``.
    """

    lane: AbstractLane
    half_width: float
    visible_end: float
    s_see: float
    s0: float
    v0: float
    half_length: float
    path_half_width: float
    target: float
    idm: tuple[float, float, float, float, float, float]


def _idm_acc(v: float, target: float, idm: tuple[float, ...], gap: float | None, v_lead: float) -> float:
    """highway-env's ``IDMVehicle.acceleration`` (centre-to-centre ``gap`` [m]; None: no leader), clipped to ACC_MAX."""
    acc_max, a_c, b_c, d0, t_w, delta = idm
    acc = a_c * (1.0 - (max(v, 0.0) / max(target, 1e-9)) ** delta)
    if gap is not None:
        d_star = d0 + v * t_w + v * (v - v_lead) / (2.0 * math.sqrt(max(-a_c * b_c, 1e-9)))
        acc -= a_c * (d_star / max(gap, 1e-9)) ** 2
    return min(max(acc, -acc_max), acc_max)


def _free_road_reach(f: BlindFollower, t_max: float, dt: float = 0.1) -> float:
    """Distance [m] the road user covers in ``t_max`` [s] by IDM's free-road acceleration."""
    d, v = 0.0, max(f.v0, 0.0)
    for _ in range(int(math.ceil(t_max / dt))):
        v_new = max(v + _idm_acc(v, f.target, f.idm, None, 0.0) * dt, 0.0)
        d += 0.5 * (v + v_new) * dt
        v = v_new
    return d


def blind_followers(state: WorldState, t_max: float, max_range: float | None = None) -> tuple[BlindFollower, ...]:
    """Return the IDM road users behind the ego, on its path, that can reach the end of their lane within ``t_max``.

    A road user counts when it follows its lane with IDM (not crashed), its centre has not yet come within half a
    ``VEHICLE_LENGTH`` of its lane's end (from there it looks at the next lane too), the ego is ahead of it along
    that lane, in the lane's corridor and heading along it, and no other road user is between them there. By IDM's
    free-road acceleration it must be able to reach that point within ``t_max`` plus ``BLIND_HOLD_S``.

    Parameters
    ----------
    state : WorldState
        The snapshot.
    t_max : float
        The plans' time span [s].
    max_range : float, optional
        Ignore road users farther than this from the ego [m], as the prediction does.

    Returns
    -------
    tuple of BlindFollower
    """
    network = state.road.network
    ego_xy = np.asarray(state.ego[:2], dtype=np.float64)
    kept = _in_range(state, max_range)
    span = t_max + BLIND_HOLD_S
    by_lane: dict[tuple[str, str, int], list[int]] = {}
    for i, o in enumerate(kept):
        if not (o.static or o.crashed or o.idm is None or o.lane_index is None):
            by_lane.setdefault((o.lane_index[0], o.lane_index[1], int(o.lane_index[2])), []).append(i)
    if not by_lane:
        return ()
    xy = np.array([o.state[:2] for o in kept], dtype=np.float64)
    movable = np.array([o.lane_index is not None and not o.static for o in kept], dtype=bool)
    out = []
    for key, members in by_lane.items():
        lane = network.get_lane(key)
        length = float(lane.length)
        s_see = length - 0.5 * AbstractLane.VEHICLE_LENGTH
        s_m = lane_local(lane, xy[members])[0]
        limit = lane.speed_limit
        v_max = max([0.0 if limit is None else float(limit)]
                    + [max(float(kept[i].state[3]), kept[i].target_speed or 0.0) for i in members])
        if not np.any((s_m < s_see) & (s_see - s_m <= v_max * span)):  # nobody gets to the lane's end in time
            continue
        half_width = 0.5 * float(lane.width_at(length)) + 1.0
        s_e, r_e = (float(a[0]) for a in lane_local(lane, ego_xy[None]))
        if abs(r_e) > half_width:
            continue
        along = abs(float(wrap_angle(state.ego[2] - lane_heading(lane, np.array([min(s_e, length)]))[0])))
        ok = (s_m < s_see) & (s_m < s_e)
        if along > BLIND_HEADING or not np.any(ok):
            continue
        j = int(np.flatnonzero(ok)[np.argmax(s_m[ok])])
        o, s_o = kept[members[j]], float(s_m[j])
        target = o.target_speed if o.target_speed is not None else float(o.state[3])
        if o.yielding and limit is not None:
            target = float(limit)
        if limit is not None:
            target = min(max(target, 0.0), float(limit))
        if s_see - s_o > max(float(o.state[3]), target) * span:  # out of reach, however it accelerates
            continue
        # someone else between it and the ego along its lane is its leader: it is that one's follower, not the ego's
        s_all, r_all = lane_local(lane, xy)
        if np.any(movable & (s_all > s_o) & (s_all < s_e) & (np.abs(r_all) <= half_width)):
            continue
        assert o.idm is not None  # grouped above
        f = BlindFollower(lane=lane, half_width=half_width, visible_end=length + AbstractLane.VEHICLE_LENGTH,
                          s_see=s_see, s0=s_o, v0=float(o.state[3]), half_length=0.5 * float(o.length),
                          path_half_width=0.5 * float(o.width), target=target, idm=o.idm)
        if s_o + _free_road_reach(f, span) >= s_see:
            out.append(f)
    return tuple(out)


def blind_threat(blind: tuple[BlindFollower, ...], plan: FloatArray, ego_half: tuple[float, float]) -> bool:
    """Whether a follower that loses sight of the ego would run into it along ``plan``.

    Each follower drives by highway-env's IDM on the plan's time grid (``plan`` (n, 5): ``[t, x, y, θ, v]``, t from
    0, uniform), then for ``BLIND_HOLD_S`` more with the ego going on at its last speed and heading. Its leader is
    the ego where highway-env's IDM sees it: the ego's centre on the follower's lane (within its corridor, short of
    ``visible_end``), or anywhere once the follower has reached ``s_see`` and looks at the next lane; otherwise it
    accelerates as on a free road. The plan fails where, after the follower has lost sight of the ego, its front
    comes within ``BLIND_MARGIN_M`` of the ego's rearmost corner while the ego's body is in the follower's path
    (within the follower's half width plus ``BLIND_PATH_MARGIN_M`` of its lane's axis, extended past the lane's
    end). A follower that keeps seeing the ego is the collision check's, which exempts it or checks its prediction.

    The ego's body, not its centre and heading, decides whether it is in the follower's path: an ego turning left
    off the end of the follower's lane heads away from it by more than 45° while its rear still stands across the
    lane's axis (intersection-v0 seed 15577 at ``spawn_probability`` 0.8, unseen: two wrecks on the turn, the plans
    crept on until the ego's heading was 1 rad off the lane, then an emergency stop left it 5.05 m past the lane's
    end with its rear on the axis, and a straight-on car from its entry lane ran into it).

    Parameters
    ----------
    blind : tuple of BlindFollower
    plan : ndarray of shape (n, 5)
    ego_half : (float, float)
        The ego's half length and half width [m].
    """
    if not blind or plan.shape[0] < 2:
        return False
    dt = float(plan[1, 0] - plan[0, 0])
    n_hold = int(round(BLIND_HOLD_S / dt))
    last = plan[-1]
    tau = np.arange(1, n_hold + 1) * dt * max(float(last[4]), 0.0)
    hold = np.column_stack([last[0] + np.arange(1, n_hold + 1) * dt, last[1] + tau * math.cos(last[3]),
                            last[2] + tau * math.sin(last[3]), np.full(n_hold, last[3]), np.full(n_hold, last[4])])
    path = np.concatenate([plan, hold])
    n = path.shape[0]
    corners = box_corners(path[:, 1:3], path[:, 3], np.broadcast_to(np.asarray(ego_half, dtype=np.float64), (n, 2)))
    v_e = np.maximum(path[:, 4], 0.0)
    for f in blind:
        s, r = lane_local(f.lane, path[:, 1:3])
        s_b, r_b = (a.reshape(n, 4) for a in lane_local(f.lane, corners.reshape(-1, 2)))
        strip = f.path_half_width + BLIND_PATH_MARGIN_M
        in_path = ((r_b.max(axis=1) >= -strip) & (r_b.min(axis=1) <= strip)).tolist()
        on_lane = ((np.abs(r) <= f.half_width) & (s < f.visible_end)).tolist()
        # plain floats for the loop: numpy scalars there cost more than the IDM step itself
        s_c, rear, front, v_l = s.tolist(), s_b.min(axis=1).tolist(), s_b.max(axis=1).tolist(), v_e.tolist()
        s_f, v_f = f.s0, max(f.v0, 0.0)
        lost = False
        for k in range(n):
            seen = s_c[k] > s_f and (on_lane[k] or s_f >= f.s_see)
            if in_path[k] and front[k] > s_f:
                if lost and rear[k] - (s_f + f.half_length) < BLIND_MARGIN_M:
                    return True
                lost = lost or not seen
            acc = _idm_acc(v_f, f.target, f.idm, s_c[k] - s_f if seen else None, v_l[k])
            v_new = max(v_f + acc * dt, 0.0)
            s_f += 0.5 * (v_f + v_new) * dt
            v_f = v_new
    return False
