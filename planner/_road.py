"""Vectorised lane geometry on highway-env roads, and the ego's reference path.

highway-env's lanes answer one point at a time (``lane.local_coordinates(position)``). The planner asks
about thousands of candidate states per decision, so this module re-implements, as array functions, the
exact formulas of highway-env 1.12's :class:`StraightLane`, :class:`SineLane` and :class:`CircularLane`
(``local_coordinates``, ``position``, ``heading_at``), falling back to a per-point loop for any other lane
class. A test checks them against highway-env point by point.

The *reference path* is the centre line of the lane the ego is in, continued along its route (or, without
a route or once the ego has left it, along ``RoadNetwork.next_lane``), sampled every ``spacing`` metres. It
carries a reference-speed profile: the target speed, capped by each lane's speed limit and by a comfortable
lateral acceleration in curves (v ≤ sqrt(a_lat / κ)), then propagated backwards with a comfortable deceleration
so that the planner slows down *before* a curve or the end of the road, not in it.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numba
import numpy as np
from highway_env.road.lane import AbstractLane, CircularLane, SineLane, StraightLane
from highway_env.road.road import RoadNetwork
from numpy.typing import NDArray

from mplib import wrap_angle

__all__ = [
    "lane_local",
    "lane_position",
    "lane_heading",
    "ReferencePath",
    "reference_path",
    "nearby_lanes",
    "lane_gaps",
    "strip_centre",
    "route_lanes",
    "route_lane_chain",
    "lane_table",
    "nearest_lane",
    "inside_junction",
]

LaneIndex = tuple[str, str, int]
FloatArray = NDArray[np.float64]


def lane_local(lane: AbstractLane, points: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Lane coordinates of world points, vectorised ``lane.local_coordinates``.

    Parameters
    ----------
    lane : highway_env.road.lane.AbstractLane
        The lane.
    points : ndarray of shape (..., 2)
        World positions [m].

    Returns
    -------
    s, r : ndarray of shape (...)
        Longitudinal and lateral lane coordinates [m] (lateral positive to the left of a straight lane,
        highway-env's sign convention for the other lane types).
    """
    p = np.asarray(points, dtype=np.float64)
    if isinstance(lane, StraightLane):  # SineLane is a StraightLane
        d = p - lane.start
        s = d @ lane.direction
        r = d @ lane.direction_lateral
        if isinstance(lane, SineLane):
            r = r - lane.amplitude * np.sin(lane.pulsation * s + lane.phase)
        return s, r
    if isinstance(lane, CircularLane):
        d = p - lane.center
        phi = np.arctan2(d[..., 1], d[..., 0])
        phi = lane.start_phase + wrap_angle(phi - lane.start_phase)
        rad = np.hypot(d[..., 0], d[..., 1])
        return lane.direction * (phi - lane.start_phase) * lane.radius, lane.direction * (lane.radius - rad)
    flat = p.reshape(-1, 2)
    out = np.array([lane.local_coordinates(q) for q in flat], dtype=np.float64).reshape(*p.shape[:-1], 2)
    return out[..., 0], out[..., 1]


def lane_position(lane: AbstractLane, s: FloatArray, r: FloatArray | float = 0.0) -> FloatArray:
    """World positions of lane coordinates, vectorised ``lane.position``.

    Parameters
    ----------
    lane : highway_env.road.lane.AbstractLane
        The lane.
    s : ndarray of shape (...)
        Longitudinal lane coordinates [m].
    r : ndarray of shape (...) or float
        Lateral lane coordinates [m].

    Returns
    -------
    ndarray of shape (..., 2)
        World positions [m].
    """
    s = np.asarray(s, dtype=np.float64)
    rr: FloatArray = np.array(np.broadcast_to(np.asarray(r, dtype=np.float64), s.shape))
    if isinstance(lane, StraightLane):
        if isinstance(lane, SineLane):
            rr = rr + lane.amplitude * np.sin(lane.pulsation * s + lane.phase)
        return lane.start + s[..., None] * lane.direction + rr[..., None] * lane.direction_lateral
    if isinstance(lane, CircularLane):
        phi = lane.direction * s / lane.radius + lane.start_phase
        rad = lane.radius - rr * lane.direction
        return lane.center + np.stack([rad * np.cos(phi), rad * np.sin(phi)], axis=-1)
    flat_s, flat_r = s.ravel(), rr.ravel()
    out = np.array([lane.position(a, b) for a, b in zip(flat_s, flat_r, strict=True)], dtype=np.float64)
    return out.reshape(*s.shape, 2)


def lane_heading(lane: AbstractLane, s: FloatArray) -> FloatArray:
    """Lane heading at longitudinal coordinates, vectorised ``lane.heading_at``.

    Parameters
    ----------
    lane : highway_env.road.lane.AbstractLane
        The lane.
    s : ndarray of shape (...)
        Longitudinal lane coordinates [m].

    Returns
    -------
    ndarray of shape (...)
        Heading [rad], not wrapped.
    """
    s = np.asarray(s, dtype=np.float64)
    if isinstance(lane, StraightLane):
        h = np.full(s.shape, float(lane.heading))
        if isinstance(lane, SineLane):
            h = h + np.arctan(lane.amplitude * lane.pulsation * np.cos(lane.pulsation * s + lane.phase))
        return h
    if isinstance(lane, CircularLane):
        return lane.direction * s / lane.radius + lane.start_phase + np.pi / 2 * lane.direction
    return np.array([lane.heading_at(a) for a in s.ravel()], dtype=np.float64).reshape(s.shape)


_PI = math.pi
_TWO_PI = 2.0 * math.pi


def lane_table(lanes: Sequence[AbstractLane]) -> FloatArray | None:
    """Geometry of straight, sine and circular lanes as one table for :func:`nearest_lane`, or None.

    Row j: ``[kind, start or centre (2), direction (2), lateral direction (2), heading, radius, start phase,
    direction sign, length, width, amplitude, pulsation, phase]``, kind 0 for a :class:`StraightLane`, 1 for a
    :class:`CircularLane`, 2 for a :class:`SineLane`. None when some lane is of another class: the caller then
    uses the per-lane array functions above.
    """
    rows = np.zeros((len(lanes), 16))
    for j, lane in enumerate(lanes):
        if type(lane) is StraightLane or type(lane) is SineLane:
            rows[j, 0] = 0.0 if type(lane) is StraightLane else 2.0
            rows[j, 1:3] = lane.start
            rows[j, 3:5] = lane.direction
            rows[j, 5:7] = lane.direction_lateral
            rows[j, 7] = float(lane.heading)
            if type(lane) is SineLane:
                rows[j, 13:16] = (float(lane.amplitude), float(lane.pulsation), float(lane.phase))
        elif type(lane) is CircularLane:
            rows[j, 0] = 1.0
            rows[j, 1:3] = lane.center
            rows[j, 8] = float(lane.radius)
            rows[j, 9] = float(lane.start_phase)
            rows[j, 10] = float(lane.direction)
        else:
            return None
        rows[j, 11] = float(lane.length)
        rows[j, 12] = float(lane.width_at(0.0))
    return rows


@numba.njit(cache=True)
def _wrap(a: float) -> float:  # pragma: no cover - compiled
    """Return ``mplib.wrap_angle`` of one angle, the same operations (compiled; also called from Python)."""
    if a < -_PI or a >= _PI:
        a = (a + _PI) % _TWO_PI - _PI
        if a >= _PI:
            a = -_PI
    return a


@numba.njit(cache=True)
def _lane_point(table: FloatArray, j: int, x: float, y: float
                ) -> tuple[float, float, float, float]:  # pragma: no cover - compiled
    """Lane coordinates ``(s, r)`` of a point on lane row ``j`` of :func:`lane_table`, and two lane headings.

    The heading at ``s`` clipped to the lane (as :func:`lane_heading`) and unclipped (as highway-env's
    ``heading_at``).
    """
    length = table[j, 11]
    d0 = x - table[j, 1]
    d1 = y - table[j, 2]
    if table[j, 0] == 0.0:
        s = d0 * table[j, 3] + d1 * table[j, 4]
        r = d0 * table[j, 5] + d1 * table[j, 6]
        return s, r, table[j, 7], table[j, 7]
    if table[j, 0] == 2.0:
        amp = table[j, 13]
        puls = table[j, 14]
        s = d0 * table[j, 3] + d1 * table[j, 4]
        r = d0 * table[j, 5] + d1 * table[j, 6] - amp * math.sin(puls * s + table[j, 15])
        sc = min(max(s, 0.0), length)
        return (s, r, table[j, 7] + math.atan(amp * puls * math.cos(puls * sc + table[j, 15])),
                table[j, 7] + math.atan(amp * puls * math.cos(puls * s + table[j, 15])))
    radius = table[j, 8]
    phase = table[j, 9]
    sign = table[j, 10]
    phi = phase + _wrap(math.atan2(d1, d0) - phase)
    s = sign * (phi - phase) * radius
    r = sign * (radius - math.hypot(d0, d1))
    sc = min(max(s, 0.0), length)
    return s, r, sign * sc / radius + phase + _PI / 2 * sign, sign * s / radius + phase + _PI / 2 * sign


@numba.njit(cache=True)
def nearest_lane(xy: FloatArray, theta: FloatArray, table: FloatArray, boxes: FloatArray, margin: float,
                 vehicle_length: float) -> tuple[NDArray[np.intp], FloatArray, FloatArray,
                                                 NDArray[np.bool_]]:  # pragma: no cover - compiled
    """Nearest lane of each point (by ``|r| + 5 |heading error|``), its offset and heading error, on-road flag.

    The compiled form of ``PrimitivePlanner._nearest_lane`` for roads of straight, sine and circular lanes
    (:func:`lane_table`): the same formulas as :func:`lane_local` and :func:`lane_heading`, in the same
    order, so that both give the same bits. ``boxes`` (L, 4) are the lanes' bounding boxes ``[xmin, ymin, xmax,
    ymax]``, inflated by half a lane width + 1 m: a lane is only looked at for the points inside its box.

    Returns
    -------
    lane : (P,) index of the lane (-1 if none); r : (P,) lateral offset to its centre [m]; herr : (P,) heading
    error to it [rad]; on_road : (P,) the centre within some lane, ``margin`` tolerated [m].
    """
    n_p = xy.shape[0]
    n_l = table.shape[0]
    lane_id = np.full(n_p, -1, dtype=np.intp)
    r_best = np.zeros(n_p)
    h_best = np.zeros(n_p)
    on_road = np.zeros(n_p, dtype=np.bool_)
    for p in range(n_p):
        x = xy[p, 0]
        y = xy[p, 1]
        best = np.inf
        for j in range(n_l):
            if x < boxes[j, 0] or x > boxes[j, 2] or y < boxes[j, 1] or y > boxes[j, 3]:
                continue
            length = table[j, 11]
            s, r, head, _ = _lane_point(table, j, x, y)
            inside = s >= -vehicle_length and s < length + vehicle_length
            if inside and abs(r) <= table[j, 12] / 2 + margin:
                on_road[p] = True
            if not inside:
                continue
            herr = _wrap(theta[p] - head)
            score = abs(r) + 5.0 * abs(herr)
            if score < best:
                best = score
                lane_id[p] = j
                r_best[p] = r
                h_best[p] = herr
    return lane_id, r_best, h_best, on_road


@numba.njit(cache=True)
def _exact_within(table: FloatArray) -> float:  # pragma: no cover - compiled
    """Distance (highway-env's) within which a point's closest lane is among the lanes whose box holds it [m].

    A lane whose box (:func:`nearest_lane`) leaves a point out is at least the box's inflation, half its width +
    1 m, away by ``AbstractLane.distance_with_heading``; 0.1 m are kept in hand for the sampled box outline.
    """
    exact = np.inf
    for j in range(table.shape[0]):
        exact = min(exact, table[j, 12] / 2 + 1.0 - 0.1)
    return exact


@numba.njit(cache=True)
def _on_closest(table: FloatArray, boxes: FloatArray, exact: float, x: float, y: float, theta: float,
                margin: float, vehicle_length: float) -> bool:  # pragma: no cover - compiled
    """highway-env's own road rule (``Vehicle.on_road``) at one point.

    The centre must lie within the lane closest by ``AbstractLane.distance_with_heading`` (``margin`` tolerated).
    The lanes whose box holds the point are compared first, and every lane only when none of them is within
    ``exact`` (:func:`_exact_within`).
    """
    n_l = table.shape[0]
    best_hw = np.inf
    ok = False
    for sweep in range(2):
        for j in range(n_l):
            if sweep == 0 and (x < boxes[j, 0] or x > boxes[j, 2] or y < boxes[j, 1] or y > boxes[j, 3]):
                continue
            length = table[j, 11]
            s, r, _, head_hw = _lane_point(table, j, x, y)
            hw = abs(r) + max(s - length, 0.0) + max(-s, 0.0) + abs(_wrap(theta - head_hw))
            if hw < best_hw:
                best_hw = hw
                ok = s >= -vehicle_length and s < length + vehicle_length and abs(r) <= table[j, 12] / 2 + margin
        if best_hw <= exact:
            break
    return ok


@numba.njit(cache=True)
def on_closest_lane(xy: FloatArray, theta: FloatArray, table: FloatArray, boxes: FloatArray, margin: float,
                    vehicle_length: float) -> NDArray[np.bool_]:  # pragma: no cover - compiled
    """highway-env's own road rule (:func:`_on_closest`) at each point.

    The compiled form of ``PrimitivePlanner._on_closest``.
    """
    exact = _exact_within(table)
    out = np.zeros(xy.shape[0], dtype=np.bool_)
    for p in range(xy.shape[0]):
        out[p] = _on_closest(table, boxes, exact, xy[p, 0], xy[p, 1], theta[p], margin, vehicle_length)
    return out


@numba.njit(cache=True)
def stays_on_closest(traj: FloatArray, n_valid: NDArray[np.intp], substeps: int, table: FloatArray,
                     boxes: FloatArray, margin: float, vehicle_length: float) -> NDArray[np.bool_]:  # pragma: no cover
    """Whether each trajectory stays on the road by highway-env's rule (:func:`_on_closest`).

    ``traj`` (B, n, >= 4) is ``[t, x, y, θ, ...]``; the rule is checked at ``substeps`` points per step, linearly
    interpolated, over each trajectory's first ``n_valid`` samples (sample 0 not checked), and the check of a
    trajectory stops at its first failing point.
    """
    b = traj.shape[0]
    exact = _exact_within(table)
    out = np.ones(b, dtype=np.bool_)
    for i in range(b):
        for k in range(1, n_valid[i]):
            for q in range(1, substeps + 1):
                f = q / substeps
                x = traj[i, k - 1, 1] + f * (traj[i, k, 1] - traj[i, k - 1, 1])
                y = traj[i, k - 1, 2] + f * (traj[i, k, 2] - traj[i, k - 1, 2])
                th = traj[i, k - 1, 3] + f * (traj[i, k, 3] - traj[i, k - 1, 3])
                if not _on_closest(table, boxes, exact, x, y, th, margin, vehicle_length):
                    out[i] = False
                    break
            if not out[i]:
                break
    return out


def nearby_lanes(network: RoadNetwork, position: FloatArray, radius: float) -> list[tuple[LaneIndex, AbstractLane]]:
    """Lanes of a network that pass within ``radius`` of a position.

    Parameters
    ----------
    network : highway_env.road.road.RoadNetwork
        The road network.
    position : ndarray of shape (2,)
        World position [m].
    radius : float
        Search radius [m].

    Returns
    -------
    list of (lane index, lane)
        In the network's (deterministic) order.
    """
    out = []
    for index, lane in network.lanes_dict().items():
        s, r = lane_local(lane, np.asarray(position, dtype=np.float64))
        s_f, r_f = float(s), float(r)
        # L1 distance to the lane's centre-line segment, as in AbstractLane.distance
        dist = abs(r_f) + max(s_f - lane.length, 0.0) + max(-s_f, 0.0)
        if dist <= radius:
            out.append((index, lane))
    return out


#: Facing lane edges farther apart than this leave road between two lanes of a segment [m].
LANE_GAP_TOL_M = 0.01


def lane_gaps(lanes: list[tuple[LaneIndex, AbstractLane]]) -> NDArray[np.bool_]:
    """Which pairs of lanes of one road segment do not touch, so that moving between them leaves the road.

    highway-env's on-road test asks whether the ego's centre lies within its closest lane. Where two lanes of a
    segment leave a strip between their facing edges, a lane change across it is off the road for a frame or two.
    The on-road check samples every 0.3 s and steps over such a strip, so the search rejects every edge whose path
    crosses the strip's centre line (``planner._search._crosses_strips``). The one strip in highway-env's maps is
    racetrack-v0's slant ``f -> g``: its lane centres lie 5.087 m apart at a width of 5 m, which left 8 of its 10
    off-road episodes on seeds 500-539.

    Parameters
    ----------
    lanes : list of (lane index, lane)
        As :func:`nearby_lanes` returns them.

    Returns
    -------
    ndarray of bool, shape (L, L)
        ``[i, j]``: lanes i and j are neighbours on one road segment (same start and end nodes, lane numbers one
        apart), and the median gap between their facing edges, over five points along lane i, exceeds
        :data:`LANE_GAP_TOL_M`.
    """
    n = len(lanes)
    out = np.zeros((n, n), dtype=bool)
    for i, (li, lane_i) in enumerate(lanes):
        for j, (lj, lane_j) in enumerate(lanes):
            if li[:2] == lj[:2] and abs(li[2] - lj[2]) == 1:  # neighbours across one road segment only
                out[i, j] = _apart(lane_i, lane_j)
    return out


@functools.lru_cache(maxsize=4096)
def _apart(lane_i: AbstractLane, lane_j: AbstractLane) -> bool:
    """Whether the facing edges of two lanes lie more than :data:`LANE_GAP_TOL_M` apart.

    Cached (lanes hash by identity), as every decision asks it again of the same lanes.
    """
    gaps = []
    for s in np.linspace(0.1, 0.9, 5) * float(lane_i.length):
        s_j, r_j = lane_local(lane_j, np.asarray(lane_i.position(float(s), 0.0), dtype=np.float64))
        half = 0.5 * (float(lane_i.width_at(float(s))) + float(lane_j.width_at(float(s_j))))
        gaps.append(abs(float(r_j)) - half)
    return float(np.median(gaps)) > LANE_GAP_TOL_M


@functools.lru_cache(maxsize=4096)
def strip_centre(lane_i: AbstractLane, lane_j: AbstractLane) -> float:
    """Lateral offset, in lane i's frame, of the centre line of the strip between lanes i and j [m].

    The strip runs from lane i's edge to lane j's, measured at lane i's middle (see :func:`lane_gaps`). Cached
    like :func:`_apart`.
    """
    s_mid = 0.5 * float(lane_i.length)
    r_ij = float(lane_local(lane_i, np.asarray(lane_j.position(s_mid, 0.0), dtype=np.float64))[1])
    return math.copysign(0.5 * (0.5 * float(lane_i.width_at(s_mid)) + abs(r_ij)
                                - 0.5 * float(lane_j.width_at(s_mid))), r_ij)


@dataclass(frozen=True)
class ReferencePath:
    """Sampled centre line the ego follows, with its reference speed.

    Attributes
    ----------
    points : ndarray of shape (K, 2)
        Centre-line samples [m].
    s : ndarray of shape (K,)
        Arc length at each sample [m], ``s[0] = 0`` at the first sample (behind the ego).
    heading : ndarray of shape (K,)
        Centre-line heading [rad], unwrapped along the path.
    v_ref : ndarray of shape (K,)
        Reference speed [m/s] (target, speed limits, curves, end of road).
    lane_indices : list of lane index
        The lanes the path runs through, in order.
    s_ego : float
        Arc length of the ego's projection [m].
    """

    points: FloatArray
    s: FloatArray
    heading: FloatArray
    v_ref: FloatArray
    lane_indices: list[LaneIndex]
    s_ego: float

    def project(self, xy: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Project world points onto the path.

        Parameters
        ----------
        xy : ndarray of shape (P, 2)
            World positions [m].

        Returns
        -------
        s : ndarray of shape (P,)
            Arc length of the closest path point [m] (clamped to the path).
        lateral : ndarray of shape (P,)
            Signed lateral distance, positive to the left of the path [m].
        """
        return _project(np.ascontiguousarray(xy, dtype=np.float64), self.points, self.s)

    def speed_at(self, s: FloatArray) -> FloatArray:
        """Return the reference speed at arc lengths ``s`` [m] (any shape) [m/s]."""
        return np.interp(s, self.s, self.v_ref)

    def heading_at(self, s: FloatArray) -> FloatArray:
        """Return the path heading at arc lengths ``s`` [m] (any shape) [rad]."""
        return np.interp(s, self.s, self.heading)


@numba.njit(cache=True)
def _project(xy: FloatArray, pts: FloatArray, s: FloatArray) -> tuple[FloatArray, FloatArray]:  # pragma: no cover
    """:meth:`ReferencePath.project`, compiled: nearest vertex, then the closer of the two segments at it."""
    n_p = xy.shape[0]
    n_k = pts.shape[0]
    n_seg = n_k - 1
    best_s = np.zeros(n_p)
    best_lat = np.zeros(n_p)
    for p in range(n_p):
        x = xy[p, 0]
        y = xy[p, 1]
        k = 0
        d_min = np.inf
        for i in range(n_k):
            dx = x - pts[i, 0]
            dy = y - pts[i, 1]
            d2 = dx * dx + dy * dy
            if d2 < d_min:
                d_min = d2
                k = i
        best_d = np.inf
        for c in range(2):
            cand = min(max(k - 1, 0), n_seg - 1) if c == 0 else min(k, n_seg - 1)
            a0 = pts[cand, 0]
            a1 = pts[cand, 1]
            g0 = pts[cand + 1, 0] - a0
            g1 = pts[cand + 1, 1] - a1
            seg_len2 = max(g0 * g0 + g1 * g1, 1e-12)
            d0 = x - a0
            d1 = y - a1
            u = min(max((d0 * g0 + d1 * g1) / seg_len2, 0.0), 1.0)
            dist = math.hypot(x - (a0 + u * g0), y - (a1 + u * g1))
            cross = g0 * d1 - g1 * d0
            if dist < best_d:
                best_d = dist
                best_s[p] = s[cand] + u * (s[cand + 1] - s[cand])
                best_lat[p] = (1.0 if cross >= 0 else -1.0) * dist
    return best_s, best_lat


def inside_junction(network: RoadNetwork, lane_index: tuple | None) -> bool:
    """Whether a lane is one of a junction's inner lanes (its start node branches to two or more nodes)."""
    return lane_index is not None and len(network.graph.get(lane_index[0], {})) >= 2


def _next_lane(network: RoadNetwork, index: LaneIndex, route: list[LaneIndex] | None,
               position: FloatArray) -> LaneIndex | None:
    """Return the lane after ``index`` along ``route`` (consumed in place) or the closest continuation."""
    _from, _to, _id = index
    if _to not in network.graph or not network.graph[_to]:
        return None
    if route:
        if route[0][:2] == index[:2]:
            route.pop(0)
        if route and route[0][0] == _to:
            _, next_to, next_id = route[0]
            if next_to in network.graph[_to]:
                n_next = len(network.graph[_to][next_to])
                if next_id is None or next_id >= n_next:
                    next_id = _id if n_next == len(network.graph[_from][_to]) and _id < n_next else min(
                        range(n_next), key=lambda i: network.get_lane((_to, next_to, i)).distance(position))
                return (_to, next_to, int(next_id))
    nxt = network.next_lane(index, route=None, position=position)
    return None if tuple(nxt) == tuple(index) else (nxt[0], nxt[1], int(nxt[2]))


def _starts_beside(network: RoadNetwork, lane: AbstractLane, nxt: LaneIndex) -> bool:
    """Whether lane ``nxt`` starts beside the end of ``lane`` (a lane change away), not ahead of it.

    exit-v0's ramp starts level with the end of the rightmost lane, 4-16 m to the side of the others; the
    roundabout's ring lanes start 5 m *ahead* of where its entries end (inside the ring), which is a
    continuation.
    """
    end = float(lane.length)
    d = network.get_lane(nxt).position(0.0, 0.0) - lane.position(end, 0.0)
    h = float(lane.heading_at(end))
    lon = float(d[0] * np.cos(h) + d[1] * np.sin(h))
    lat = float(-d[0] * np.sin(h) + d[1] * np.cos(h))
    half = 0.5 * float(lane.width_at(end))
    return abs(lon) < half and abs(lat) > half


#: How far from the nearest lane of its route, in that lane's widths, the ego counts as having left the route.
#: Where its lanes fork or merge (a roundabout's exits and entries, a junction's branches) highway-env may already
#: put the ego on the other branch while the route's lane is up to 3.4 m away (roundabout-v0 seeds 0-24).
OFF_ROUTE_WIDTHS = 1.5


def _start_on_route(network: RoadNetwork, lane_index: LaneIndex, position: FloatArray,
                    route: list[LaneIndex]) -> LaneIndex | None:
    """Return the ego's lane if its road is on the route, else the closest lane of a route road.

    None where that lane is more than :data:`OFF_ROUTE_WIDTHS` of its widths away: the ego has left its route, and a
    path that starts on the route's lane would start that far to the side. 20 m up the wrong exit road of
    intersection-v0 (seed 15446, unseen: it went straight on where the route turned left) the in-lane braking plan,
    which follows the path, jumped 2.5 m sideways in its first 0.1 s step and took the ego off the road.
    """
    if any(r[:2] == lane_index[:2] for r in route):
        return lane_index
    best: tuple[float, LaneIndex] | None = None
    for r in route:
        lanes = network.graph.get(r[0], {}).get(r[1], [])
        for i, lane in enumerate(lanes):
            d = float(lane.distance(position))
            if best is None or d < best[0]:
                best = (d, (r[0], r[1], i))
    if best is None:
        return lane_index
    lane = network.get_lane(best[1])
    width = float(lane.width_at(float(lane.local_coordinates(position)[0])))
    return best[1] if best[0] <= OFF_ROUTE_WIDTHS * width else None


def reference_path(network: RoadNetwork, lane_index: LaneIndex, position: FloatArray,
                   route: Sequence[LaneIndex] | None, length_ahead: float, *, target_speed: float,
                   respect_speed_limit: bool, comfort_lat_acc: float, comfort_decel: float,
                   spacing: float = 2.0, length_behind: float = 10.0, jumps: bool = False) -> ReferencePath:
    """Build the ego's reference path from its lane along its route.

    Parameters
    ----------
    network : highway_env.road.road.RoadNetwork
        The road network.
    lane_index : tuple (str, str, int)
        The ego's current lane.
    position : ndarray of shape (2,)
        The ego's position [m].
    route : sequence of lane index or None
        The ego's route (lane ids may be None); None follows ``RoadNetwork.next_lane``.
    length_ahead : float
        Path length to build ahead of the ego [m].
    target_speed : float
        Desired speed [m/s].
    respect_speed_limit : bool
        Cap the reference speed at each lane's ``speed_limit``.
    comfort_lat_acc : float
        Lateral acceleration that sets the curve speed [m/s^2].
    comfort_decel : float
        Deceleration used to anticipate lower reference speeds ahead [m/s^2].
    spacing : float
        Sample spacing [m].
    length_behind : float
        Path length kept behind the ego [m].
    jumps : bool
        Follow the route onto a next road that starts beside the lane's end (:func:`_starts_beside`: exit-v0's ramp
        starts at the end of the rightmost lane). By default the path goes on along the lane instead: a path that
        jumps sideways made the in-lane braking and emergency plans, which follow it, jump 16 m across five
        lanes at the end of exit-v0's exit section (seed 80). :func:`route_lanes` paths pass True.

    Returns
    -------
    ReferencePath
        The sampled path; it ends early (with the reference speed dropping to zero at its end) where the
        road ends.
    """
    pos = np.asarray(position, dtype=np.float64)
    route_left: list[LaneIndex] | None = [(r[0], r[1], r[2]) for r in route] if route else None
    if route_left:
        on_route = _start_on_route(network, lane_index, pos, route_left)
        if on_route is None:  # off its route: along the ego's own lane
            route_left = None
        else:
            lane_index = on_route
            k = next(i for i, r in enumerate(route_left) if r[:2] == lane_index[:2])
            route_left = route_left[k:]
    lane = network.get_lane(lane_index)
    s0, _ = lane_local(lane, pos)
    start = float(s0) - length_behind
    remaining = length_ahead + length_behind
    pts: list[FloatArray] = []
    heads: list[FloatArray] = []
    limits: list[FloatArray] = []
    indices: list[LaneIndex] = []
    index: LaneIndex = (lane_index[0], lane_index[1], int(lane_index[2]))
    road_ends = True
    for _ in range(64):  # bounded: a route never needs more lanes than this within the horizon
        lane = network.get_lane(index)
        end = min(float(lane.length), start + remaining)
        n = max(int(np.ceil((end - start) / spacing)), 1)
        s_samples = np.linspace(start, end, n + 1)[:-1] if n > 0 else np.array([start])
        pts.append(lane_position(lane, s_samples))
        heads.append(lane_heading(lane, s_samples))
        limit = lane.speed_limit if (respect_speed_limit and lane.speed_limit is not None) else np.inf
        limits.append(np.full(s_samples.shape, float(min(target_speed, limit))))
        indices.append(index)
        remaining -= end - start
        if remaining <= 1e-9:
            pts.append(lane_position(lane, np.array([end])))
            heads.append(lane_heading(lane, np.array([end])))
            limits.append(limits[-1][-1:])
            road_ends = False
            break
        nxt = _next_lane(network, index, route_left, lane.position(end, 0.0))
        if nxt is not None and not jumps and route_left is not None and _starts_beside(network, lane, nxt):
            route_left = None  # the route leaves from another lane: go on along this one
            nxt = _next_lane(network, index, None, lane.position(end, 0.0))
        if nxt is not None:
            turn = wrap_angle(lane_heading(network.get_lane(nxt), np.array(0.0)) - lane.heading_at(end))
            if abs(float(turn)) > np.pi / 2:  # a U-turn onto the opposite carriageway is not a continuation
                nxt = None
        if nxt is None:
            pts.append(lane_position(lane, np.array([end])))
            heads.append(lane_heading(lane, np.array([end])))
            limits.append(limits[-1][-1:])
            break
        index = nxt
        start = 0.0
    points = np.concatenate(pts)
    heading = np.unwrap(np.concatenate(heads))
    v_lim = np.concatenate(limits)
    # drop duplicate consecutive points (lane junctions)
    keep = np.ones(points.shape[0], dtype=bool)
    keep[1:] = np.hypot(*(points[1:] - points[:-1]).T) > 1e-6
    points, heading, v_lim = points[keep], heading[keep], v_lim[keep]
    if points.shape[0] < 2:
        points = np.vstack([points, points + 1e-3 * np.array([np.cos(heading[0]), np.sin(heading[0])])])
        heading = np.repeat(heading, 2)
        v_lim = np.repeat(v_lim, 2)
    ds = np.hypot(*(points[1:] - points[:-1]).T)
    s = np.concatenate([[0.0], np.cumsum(ds)])
    # curvature from heading change per arc length (central differences)
    kappa = np.abs(np.gradient(heading, s)) if s.shape[0] > 2 else np.zeros_like(s)
    v_curve = np.sqrt(comfort_lat_acc / np.maximum(kappa, 1e-9))
    v_ref = np.minimum(v_lim, v_curve)
    if road_ends:
        v_ref[-1] = 0.0
    # backward pass: v(s)^2 <= v(s')^2 + 2 a (s' - s)
    for k in range(v_ref.shape[0] - 2, -1, -1):
        v_ref[k] = min(v_ref[k], np.sqrt(v_ref[k + 1] ** 2 + 2.0 * comfort_decel * ds[k]))
    path = ReferencePath(points=points, s=s, heading=heading, v_ref=v_ref, lane_indices=indices, s_ego=0.0)
    s_ego, _ = path.project(pos[None, :])
    return ReferencePath(points=points, s=s, heading=heading, v_ref=v_ref, lane_indices=indices,
                         s_ego=float(s_ego[0]))


def route_lanes(network: RoadNetwork, lane_indices: Sequence[LaneIndex]) -> list[LaneIndex] | None:
    """Lanes that *connect* along a route whose next road starts off the ego's lane, or None.

    A reference path follows the ego's lane and continues on the route's next road; where that road starts
    beside the lane's end rather than at it (exit-v0: the exit ramp starts at the end of the rightmost lane,
    five lanes away), the path jumps. This returns, for the roads up to the last jump, the lane of each road whose
    end is nearest to the start of the chosen lane of the road after it (chosen backwards from the jump), so
    that the route cost pulls the ego towards the lanes it must be in, one lane change at a time; None where the
    path has no jump (every other scenario: the route's roads join lane to lane).

    Parameters
    ----------
    network : highway_env.road.road.RoadNetwork
        The road network.
    lane_indices : sequence of lane index
        The reference path's lanes (``ReferencePath.lane_indices``).

    Returns
    -------
    list of lane index or None
    """
    lanes: list[LaneIndex] = [(str(li[0]), str(li[1]), int(li[2])) for li in lane_indices]
    last_jump = -1
    for i in range(len(lanes) - 1):
        a, b = network.get_lane(lanes[i]), network.get_lane(lanes[i + 1])
        gap = float(np.hypot(*(a.position(a.length, 0.0) - b.position(0.0, 0.0))))
        if gap > 0.5 * float(a.width_at(a.length)):
            last_jump = i
    if last_jump < 0:
        return None
    chosen: list[LaneIndex] = list(lanes)
    for i in range(last_jump, -1, -1):
        _from, _to, _ = chosen[i]
        nxt = network.get_lane(chosen[i + 1])
        start = nxt.position(0.0, 0.0)
        options = network.graph[_from][_to]
        best = min(range(len(options)), key=lambda j: float(np.hypot(*(options[j].position(options[j].length, 0.0)
                                                                        - start))))
        chosen[i] = (_from, _to, int(best))
    return chosen


def route_lane_chain(network: RoadNetwork, lane_index: LaneIndex, position: FloatArray,
                     route: Sequence[LaneIndex], max_lanes: int = 16) -> list[LaneIndex]:
    """Lanes from the ego's lane to the end of its route, as :func:`reference_path` would chain them.

    Unlike the reference path this does not stop at the planning reach: ``exit-v0``'s ramp is 400 m ahead at
    the start, and the lane changes it needs have to start long before the path reaches it.

    Parameters
    ----------
    network : highway_env.road.road.RoadNetwork
        The road network.
    lane_index : tuple (str, str, int)
        The ego's lane.
    position : ndarray of shape (2,)
        The ego's position [m].
    route : sequence of lane index
        The ego's route.
    max_lanes : int
        Bound on the chain's length.

    Returns
    -------
    list of lane index
    """
    route_left: list[LaneIndex] = [(r[0], r[1], r[2]) for r in route]
    own = (str(lane_index[0]), str(lane_index[1]), int(lane_index[2]))
    index = _start_on_route(network, own, np.asarray(position, dtype=np.float64), route_left)
    if index is None:  # off its route: nothing to chain
        return [own]
    k = next((i for i, r in enumerate(route_left) if r[:2] == index[:2]), 0)
    route_left = route_left[k:]
    chain = [index]
    last_road = route_left[-1][:2] if route_left else index[:2]
    for _ in range(max_lanes):
        if index[:2] == last_road:  # the route ends here (beyond it highway-env's next_lane wanders on)
            break
        lane = network.get_lane(index)
        nxt = _next_lane(network, index, route_left, lane.position(lane.length, 0.0))
        if nxt is None or nxt in chain:
            break
        chain.append(nxt)
        index = nxt
    return chain
