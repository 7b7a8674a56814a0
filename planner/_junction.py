"""Yield-then-go at unsignalised junctions: a stop line and a time-gap acceptance rule.

The beam search sees a few seconds ahead with constant-speed predictions; at an intersection that is
not enough: a plan that enters the junction and stops in it (because a crossing vehicle is predicted)
is collision-free within the horizon but leaves the ego standing in the crossing traffic, which does not
brake for it (highway-env's vehicles only yield by lane priority, and crossing lanes are not their
lanes). Human drivers decide *before* the stop line whether the gap is big enough to clear the junction.

Rule, evaluated at each decision while the ego's front is before the junction entry:

1. Junction. On a :class:`~highway_env.road.regulation.RegulatedRoad`, a lane of the ego's reference
   path whose start node branches to two or more nodes (the intersection's inner lanes) is junction area;
   ``s_entry``/``s_exit`` are the path arc lengths of the first such lane's start and the last's end.
2. Go profile. From the ego's speed, accelerate at ``junction_accel`` up to the reference speed along the
   path until the ego's rear has left the junction (``s_exit`` + half its length + 1 m).
3. Gap. The gap is accepted if no predicted road user (lane following at constant speed along its own
   route, over the whole go profile) overlaps the ego's box on the go profile, with the other box
   stretched by ``v · junction_gap_s`` along its heading: a time gap of ``junction_gap_s`` both before
   and after. A road user bound for the road the ego leaves the junction on (merging into the ego's lane
   there, or already on it) gets ``junction_merge_gap_s`` instead: whichever of the two reaches the merge
   second must follow the other, which a crossing gap does not leave room for. With 0.3 s for it too, the
   ego entered just behind or beside such a car and stopped in the junction once its go plan ran into it
   (intersection-v0 seeds 2119 and 2120, unseen: hit there by a car from its own entry and by a crossing
   car).
4. Otherwise the gate is closed: the reference speed is capped so that the ego stops with
   ``comfort_decel`` at the stop line, and edges whose front passes it, or that end too fast to stop behind it
   with ``emergency_decel``, are discarded — unless the ego can no longer stop with ``emergency_decel`` before
   its front is :data:`ENTRY_TOLERANCE_M` past the junction entry (then it is committed and drives on).

The planner (:func:`planner._search.build_context`) adds a second condition before the line: the go
profile must also pass the search's own collision check over the planning horizon. Once the ego is committed
(rule 4) or inside the junction, it follows the go profile unless that overlaps a road user ahead of or beside it:
left to the search, it would creep in and stop where crossing traffic does not yield to it.

Road users standing still (``v < 0.5`` m/s, for instance those yielding at their own stop lines) are
predicted to stay, so a queue on a side road does not block the gate. One standing inside the junction is
yielding there and may move off at any moment: it is checked standing and moving off after each of
:data:`MOVE_OFF_DELAYS`.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from highway_env.road.regulation import RegulatedRoad
from highway_env.road.road import RoadNetwork
from numpy.typing import NDArray

from planner._collision import boxes_overlap
from planner._prediction import IDM_DEFAULTS, predict_vehicle
from planner._road import ReferencePath, inside_junction
from planner._world import OtherVehicle, WorldState

__all__ = ["JunctionGate", "junction_span", "junction_gate", "approach_profile", "can_stop_before_entry",
           "cap_at_stop_line", "APPROACH_DECELS", "APPROACH_FLOOR_MPS"]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class JunctionGate:
    """Outcome of the gap-acceptance rule at one decision.

    Attributes
    ----------
    s_entry, s_exit : float
        Path arc lengths of the junction's entry (stop line) and exit [m].
    is_open : bool
        The ego may enter (gap accepted, already committed or inside).
    s_stop : float
        Largest path arc length of the ego's centre while the gate is closed [m].
    blocker : int
        Index in ``state.others`` of the road user that closed the gate (-1 if open).
    conflict_t : float
        Time on the go profile of the first conflict with it [s] (nan if open).
    approach_decel : float
        With the gate closed: the gentlest deceleration of a *timed approach* (slow down at this rate, not
        below :data:`APPROACH_FLOOR_MPS`, until the front reaches the entry, then go) whose profile passes the
        gap test, so that the ego reaches the line as the gap opens instead of stopping there [m/s²]; nan if
        none does (or the gate is open).
    """

    s_entry: float
    s_exit: float
    is_open: bool
    s_stop: float
    blocker: int = -1
    conflict_t: float = float("nan")
    approach_decel: float = float("nan")


def junction_span(state: WorldState, path: ReferencePath) -> tuple[float, float] | None:
    """Return the path arc lengths ``(s_entry, s_exit)`` of the first junction on the ego's path, or None.

    Parameters
    ----------
    state : WorldState
        The snapshot (road and network).
    path : ReferencePath
        The ego's reference path.

    Returns
    -------
    tuple of float or None
        Entry and exit [m]; None on roads without junctions (not a ``RegulatedRoad``).
    """
    if not isinstance(state.road, RegulatedRoad):
        return None
    run = _first_junction(state.road.network, path.lane_indices)
    if run is None:
        return None
    first = state.road.network.get_lane(path.lane_indices[run[0]])
    last = state.road.network.get_lane(path.lane_indices[run[1] - 1])
    ends = np.array([first.position(0.0, 0.0), last.position(float(last.length), 0.0)])
    s, _ = path.project(ends)
    return float(s[0]), float(s[1])


def _go_profile(path: ReferencePath, s0: float, v0: float, s_end: float, accel: float, dt: float,
                t_max: float) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Return times, arc lengths and speeds of accelerating along the path until ``s_end`` (or ``t_max``)."""
    n = int(np.ceil(t_max / dt)) + 1
    t: FloatArray = np.arange(n, dtype=np.float64) * dt
    s = np.empty(n)
    v = np.empty(n)
    s[0], v[0] = s0, v0
    for k in range(1, n):
        v_ref = float(path.speed_at(s[k - 1]))
        v[k] = min(max(v[k - 1], v_ref), v[k - 1] + accel * dt) if v[k - 1] < v_ref else v_ref
        v[k] = max(v[k], 1.0)
        s[k] = s[k - 1] + 0.5 * (v[k] + v[k - 1]) * dt
        if s[k] >= s_end:
            return t[: k + 1], s[: k + 1], v[: k + 1]
    return t, s, v


#: Decelerations of the timed approaches tried while the gate is closed [m/s²], gentlest first.
APPROACH_DECELS = (0.5, 1.0, 1.5, 2.0, 2.5, 3.0)
#: How far the ego's front may stand past the junction entry before it counts as inside [m]. An ego braked to
#: stop its front at the entry stood 0.03 m past it, counted as committed, and crept in on search plans while the
#: go plan failed the search's check (intersection-v0 seed 41); crossing traffic is 6 m farther in.
ENTRY_TOLERANCE_M = 0.5
#: Slowest speed of a timed approach before the entry [m/s].
APPROACH_FLOOR_MPS = 2.0


def approach_profile(path: ReferencePath, s0: float, v0: float, s_front_entry: float, s_end: float, decel: float,
                     accel: float, dt: float, t_max: float) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Return times, arc lengths and speeds of a timed approach, until ``s_end`` (or ``t_max``).

    The ego slows at ``decel`` (not below :data:`APPROACH_FLOOR_MPS`, nor below its current speed if that is
    lower; faster, at up to ``max(decel, accel)``, down to the path's reference speed where it is above it) while its
    centre is before ``s_front_entry`` (the centre's arc length when the front reaches the entry), then accelerates
    at ``accel`` up to the path's reference speed, as :func:`_go_profile` does.
    """
    n = int(np.ceil(t_max / dt)) + 1
    t: FloatArray = np.arange(n, dtype=np.float64) * dt
    s = np.empty(n)
    v = np.empty(n)
    s[0], v[0] = s0, v0
    floor = min(APPROACH_FLOOR_MPS, v0)
    for k in range(1, n):
        v_ref = float(path.speed_at(s[k - 1]))
        if s[k - 1] < s_front_entry:
            # down to the reference speed at ``accel`` at most, as after the entry: an ego above the lane's limit
            # (11.2 m/s against 10) dropped to it in one 0.1 s step, an 11.6 m/s² frame (intersection-v0 seed 39)
            v[k] = max(min(max(v[k - 1] - decel * dt, floor), v_ref), v[k - 1] - max(decel, accel) * dt)
        else:
            v[k] = min(v[k - 1] + accel * dt, max(v_ref, v[k - 1] - accel * dt))
        # at least 1 m/s, as the go profile, but reached at ``accel``: the profile is also driven (a jump from
        # standstill to 1 m/s in one step was a 9.6 m/s² frame, intersection-v0 seed 11)
        v[k] = max(v[k], min(1.0, v[k - 1] + accel * dt))
        s[k] = s[k - 1] + 0.5 * (v[k] + v[k - 1]) * dt
        if s[k] >= s_end:
            return t[: k + 1], s[: k + 1], v[: k + 1]
    return t, s, v


def _first_junction(network: RoadNetwork, lane_indices: list) -> tuple[int, int] | None:
    """Return the slice ``(start, stop)`` of ``lane_indices`` that is the first run of junction lanes, or None."""
    start = next((k for k, li in enumerate(lane_indices) if inside_junction(network, li)), None)
    if start is None:
        return None
    stop = start + 1
    while stop < len(lane_indices) and inside_junction(network, lane_indices[stop]):
        stop += 1
    return start, stop


def _exit_road(state: WorldState, path: ReferencePath) -> tuple[str, str] | None:
    """Return the road segment ``(from, to)`` the ego's path takes after its first junction, or None."""
    run = _first_junction(state.road.network, path.lane_indices)
    if run is None or run[1] >= len(path.lane_indices):
        return None
    li = path.lane_indices[run[1]]
    return li[0], li[1]


def _merges_into(route: list[tuple] | None, lane_index: tuple | None, exit_road: tuple[str, str] | None) -> bool:
    """Whether a road user's lane or route is on the ego's exit road (it merges into the ego's lane there)."""
    if exit_road is None:
        return False
    lanes = [*(route or []), lane_index]
    return any(li is not None and (li[0], li[1]) == exit_road for li in lanes)


#: [s] delays after which a road user standing inside the junction (yielding) is checked moving off: highway-env
#: lets it go once its conflict is gone, which the gate does not predict
MOVE_OFF_DELAYS = (0.0, 0.5, 1.0, 1.5, 2.0, 3.0)
#: [s] integration step of :func:`_moving_off`
_MOVE_OFF_STEP = 0.05


def _hypotheses(network: RoadNetwork, other: OtherVehicle, t: FloatArray, gap_s: float, merge_gap_s: float,
                exit_road: tuple[str, str] | None, dt_sim: float) -> list[tuple[FloatArray, FloatArray, float]]:
    """Return the gate's predictions of one road user, ``(xy (K, 2), heading (K,), stretch [m])`` each; all are checked.

    A moving road user follows its route at constant speed, its box stretched by its time gap. One standing
    (``v < 0.5`` m/s) on its approach, a queue at its own stop line, stays. One standing inside the junction is
    yielding there, and drives on as soon as its conflict is gone (highway-env re-decides yielding every frame),
    so it is checked standing and moving off after each of :data:`MOVE_OFF_DELAYS`, as highway-env's IDM pulls away
    on a free road (:func:`_moving_off`). The gate took a straight-on car stopped short of the crossing for
    standing, it moved off into the ego's path, and the ego stopped in the junction (intersection-v0 seed 2356,
    unseen). Until mplib 0.6.13 it moved off at once and at the ego's ``junction_accel``: a right-turner bound for
    the ego's exit road, yielding to a car ahead of it, was then predicted clear of the ego in either case, but
    moved off 1 s later, and the ego stopped in the junction behind it (seed 499 with 6.0 m/s² curve speeds).
    """
    v_o = float(other.state[3])
    standing = other.static or v_o < 0.5
    if not standing:
        o_xy, o_h = predict_vehicle(network, other, t, dt_sim=dt_sim)
        gap = merge_gap_s if _merges_into(other.route, other.lane_index, exit_road) else gap_s
        return [(o_xy, o_h, v_o * gap)]
    stay = (np.broadcast_to(other.state[:2], (t.shape[0], 2)), np.full(t.shape, float(other.state[2])), 0.0)
    if other.static or not inside_junction(network, other.lane_index):
        return [stay]
    v_max = max(float(network.get_lane(other.lane_index).speed_limit or 10.0), 1.0)
    t_fine, d_fine = _moving_off(float(t[-1]) if t.shape[0] else 0.0, max(v_o, 0.0), v_max)
    out = [stay]
    for delay in MOVE_OFF_DELAYS:
        dist = np.interp(t - delay, t_fine, d_fine, left=0.0)
        o_xy, o_h = predict_vehicle(network, other, t, dist=dist, dt_sim=dt_sim)
        out.append((o_xy, o_h, 0.0))
    return out


def _moving_off(t_max: float, v_start: float, v_max: float) -> tuple[FloatArray, FloatArray]:
    """Return times and distances [s], [m] of a highway-env IDM car pulling away on a free road, up to ``t_max``.

    IDM's free-road term, a = ACC_MAX (1 − (v / v_max)^DELTA) from ``v_start`` towards ``v_max``, integrated on a
    0.05 s grid: from standstill it pulls away at ACC_MAX = 6 m/s², twice the ego's go profile.
    """
    acc_max, delta = IDM_DEFAULTS[0], IDM_DEFAULTS[5]
    n = int(np.ceil(t_max / _MOVE_OFF_STEP)) + 2
    v = np.empty(n)
    d = np.empty(n)
    v[0], d[0] = v_start, 0.0
    for k in range(1, n):
        a = acc_max * (1.0 - (max(v[k - 1], 0.0) / v_max) ** delta)
        v[k] = v[k - 1] + a * _MOVE_OFF_STEP
        d[k] = d[k - 1] + 0.5 * (v[k] + v[k - 1]) * _MOVE_OFF_STEP
    t: FloatArray = np.arange(n, dtype=np.float64) * _MOVE_OFF_STEP
    return t, d


def junction_gate(state: WorldState, path: ReferencePath, *, gap_s: float, accel: float, margin: float,
                  emergency_decel: float, dt: float = 0.2, t_max: float = 12.0,
                  max_range: float = 120.0, merge_gap_s: float | None = None,
                  approach_decels: tuple[float, ...] = ()) -> JunctionGate | None:
    """Apply the gap-acceptance rule of the module docstring.

    Parameters
    ----------
    state : WorldState
        The snapshot.
    path : ReferencePath
        The ego's reference path.
    gap_s : float
        Accepted time gap before and after each crossing road user [s].
    accel : float
        Acceleration of the go profile [m/s²].
    margin : float
        Extra half-size of the other boxes [m].
    emergency_decel : float
        Deceleration that decides whether the ego can still stop before the line [m/s²].
    dt : float
        Step of the go profile [s].
    t_max : float
        Longest go profile [s].
    max_range : float
        Road users farther than this from the ego are ignored [m].
    merge_gap_s : float or None
        Time gap to road users bound for the ego's exit road [s] (None: ``gap_s``).
    approach_decels : tuple of float
        Decelerations of the timed approaches to try when the gate is closed (:func:`approach_profile`,
        gentlest first; :data:`APPROACH_DECELS`); none by default.

    Returns
    -------
    JunctionGate or None
        None where the path has no junction ahead (or the ego is past its entry).
    """
    span = junction_span(state, path)
    if span is None:
        return None
    s_entry, s_exit = span
    half_len = 0.5 * state.ego_length
    s_ego = path.s_ego
    s_stop = s_entry - half_len - 0.5
    if s_ego + half_len > s_entry + ENTRY_TOLERANCE_M or s_exit <= s_entry:  # inside (or past): committed
        return JunctionGate(s_entry, s_exit, True, s_stop)
    # committed once the ego cannot stop before its front reaches the entry (the stop line s_stop keeps 0.5 m
    # in hand: an ego creeping up to the line is not committed by it)
    if not can_stop_before_entry(state, s_entry, s_ego, emergency_decel):
        return JunctionGate(s_entry, s_exit, True, s_stop)
    v0 = max(float(state.ego[3]), 0.0)
    s_end = s_exit + half_len + 1.0
    ego_half = np.array([half_len + margin, 0.5 * state.ego_width + margin])
    network = state.road.network
    exit_road = _exit_road(state, path)
    merge_gap = gap_s if merge_gap_s is None else merge_gap_s
    users = [(i, o) for i, o in enumerate(state.others)
             if float(np.hypot(*(o.state[:2] - state.ego[:2]))) <= max_range
             # the search handles road users ahead in the ego's own lane and road (followers, leaders)
             and not (o.lane_index is not None and o.lane_index[:2] == state.ego_lane_index[:2])]

    # the timed approaches all run on prefixes of one time grid: their road users' hypotheses are predicted once on
    # the whole grid and sliced (six approaches each predicted on its own grid doubled the gate's share of a plan)
    t_all: FloatArray = np.arange(int(np.ceil(t_max / dt)) + 1, dtype=np.float64) * dt
    on_all: dict[int, list[tuple[FloatArray, FloatArray, float]]] = {}

    def first_conflict(t: FloatArray, s: FloatArray, shared: bool = False) -> tuple[int, float] | None:
        xy = np.column_stack([np.interp(s, path.s, path.points[:, 0]), np.interp(s, path.s, path.points[:, 1])])
        head = path.heading_at(s)
        k = t.shape[0]
        for i, other in users:
            if shared:
                if i not in on_all:
                    on_all[i] = _hypotheses(network, other, t_all, gap_s, merge_gap, exit_road, state.dt_sim)
                hypotheses = [(o_xy[:k], o_h[:k], stretch) for o_xy, o_h, stretch in on_all[i]]
            else:
                hypotheses = _hypotheses(network, other, t, gap_s, merge_gap, exit_road, state.dt_sim)
            for o_xy, o_h, stretch in hypotheses:
                o_half = np.array([0.5 * other.length + stretch, 0.5 * other.width])
                hit = boxes_overlap(xy, head, ego_half, o_xy, o_h, o_half)
                if np.any(hit):
                    return i, float(t[np.argmax(hit)])
        return None

    t, s, _ = _go_profile(path, s_ego, v0, s_end, accel, dt, t_max)
    conflict = first_conflict(t, s)
    if conflict is None:
        return JunctionGate(s_entry, s_exit, True, s_stop)
    approach = float("nan")
    for decel in approach_decels:
        ta, sa, _ = approach_profile(path, s_ego, v0, s_entry - half_len, s_end, decel, accel, dt, t_max)
        if first_conflict(ta, sa, shared=True) is None:
            approach = float(decel)
            break
    return JunctionGate(s_entry, s_exit, False, s_stop, conflict[0], conflict[1], approach)


def can_stop_before_entry(state: WorldState, s_entry: float, s_ego: float, emergency_decel: float) -> bool:
    """Whether the ego's front can still stop before the junction entry: the gate's commitment test.

    Parameters
    ----------
    state : WorldState
        The snapshot (the ego's speed and length).
    s_entry, s_ego : float
        Path arc lengths of the junction entry and of the ego's centre [m].
    emergency_decel : float
        Braking [m/s²].

    Returns
    -------
    bool
        False once the ego is committed: it cannot stop with its front at most :data:`ENTRY_TOLERANCE_M` past the
        entry.
    """
    v = max(float(state.ego[3]), 0.0)
    return s_entry + ENTRY_TOLERANCE_M - 0.5 * state.ego_length - s_ego >= v * v / (2.0 * emergency_decel)


def cap_at_stop_line(path: ReferencePath, s_stop: float, decel: float) -> ReferencePath:
    """Return a reference path whose speed profile stops at ``s_stop`` with deceleration ``decel``.

    Parameters
    ----------
    path : ReferencePath
        The reference path.
    s_stop : float
        Arc length where the speed reaches zero [m].
    decel : float
        Deceleration [m/s²].

    Returns
    -------
    ReferencePath
        A copy with ``v_ref ≤ sqrt(2 decel (s_stop − s))₊``.
    """
    cap = np.sqrt(2.0 * decel * np.maximum(s_stop - path.s, 0.0))
    return replace(path, v_ref=np.minimum(path.v_ref, cap))
