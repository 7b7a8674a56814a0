"""Receding-horizon search over sequences of retargeted motion primitives.

Graph. A node is an end state ``(x, y, θ, v, t)`` plus the DMP velocity ``(ω, a)`` there (so that the
next primitive starts with continuous heading rate and acceleration). An edge is primitive ``m``
retargeted to a goal ``g = (Δθ, Δv)`` and a duration ``T`` from a grid inside that primitive's training
ranges (``goal_min..goal_max``, ``duration_min..duration_max``), rolled out from the node. The heading
grid is extended by *lane-aligned* goals, the Δθ that makes the ego's heading equal the heading of the
reference path (its lane continued along its route) and of its nearest lane where it will be after
``T`` — so turns at intersections and roundabouts follow the lane geometry — and the speed grid by the Δv
that reaches the reference speed there; both are clipped to the primitive's range.

Search. A bounded beam search, not A*: with a branching factor of a few hundred edges per node and a
10 ms budget per decision, A* with an admissible heuristic (here the zero heuristic: every cost term
is non-negative except a small progress surplus) would expand breadth-first-like and blow the budget
on any scene where progress and safety conflict. The beam search expands, level by level, at most
``beam_width`` nodes (all their edges in ONE batched DMP rollout and ``to_kinematic``, a compiled pass), keeps
the cheapest children with lane/speed diversity, stops at ``max_depth`` levels, ``max_expansions``
expansions or when every kept node reaches ``horizon_s``; it returns the cheapest leaf (costs beyond the
horizon are not counted; a leaf short of the horizon is charged its cost rate up to the horizon). It is
complete only up to the beam: a sequence whose first edge is not among the best ``beam_width`` is not
found. The plan returned is that leaf's sequence; the closed loop executes ``replan_period_s`` of it.

Safety. Edges that collide with a predicted road user (inflated boxes), leave the road, or exceed the
curvature or lateral-acceleration limits are discarded. A whole plan that takes the ego where a follower's IDM
stops seeing it (more than 5 m past the end of the follower's lane, :mod:`planner._blind`), too close for the
follower to brake once it sees it again, is discarded too, and the next cheapest leaf is taken. When no first
edge survives, the plan is a stop in lane (the gentlest braking from ``comfort_decel`` to ``emergency_decel``
that passes the checks, else :func:`emergency_plan`: ``emergency_decel``, or ``max_brake``, the vehicle's braking
limit, where only that avoids a predicted box overlap; lane centre; mid lane change, along the other lane the ego
overlaps where only that stays clear; at walking pace, where every stop meets a predicted box, backing away in
its lane, :func:`reverse_escape`). When no sequence reaches the horizon and the best short one, continued
by a hard stop (``emergency_decel``, straight on), fails the collision check, the plan is the gentlest in-lane
braking (``comfort_decel`` .. ``emergency_decel``) that passes it: without this the ego kept executing 1 s plans
that did not brake while closing on a slow leader with the next lane taken (highway-fast-v0 seed 37). ``plan`` has
no failure path: every branch returns an array of shape (n, 5).

Oncoming lanes. A lane that lies on top of a lane of the opposite direction (two-way-v0's lane 0,
:func:`shared_opposite_lanes`) is for overtaking only: a leaf may end in it only while the ego is already in it
and no leaf gets it out. With a 4 s horizon and a 150 m perception range no pass of a 17 m/s car can be verified
against oncoming traffic, so in practice the ego does not overtake there.

Junctions. With an open junction gate (:mod:`planner._junction`) the gate's go profile on the path's
centre line is checked with the same collision test; if it fails while the ego can still stop at the
line, the gate is closed again (the gate accepts a small time gap, this check has the search's growing
margins over the whole horizon); if it passes, it replaces a search plan that travels less far, so that
the ego clears the junction instead of creeping into it. Inside the junction, where the go profile runs into
a road user ahead on the ego's own path (a slower car on the exit road), the same path at the speed that
follows that road user is the candidate instead (``_following_go_plan``).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field, replace

import numpy as np
from highway_env.road.lane import AbstractLane, StraightLane
from numpy.typing import NDArray

from mplib import MotionPrimitiveLibrary, wrap_angle
from planner._blind import BlindFollower, blind_followers, blind_threat
from planner._config import PlannerConfig
from planner._costs import follower_deficits, interaction_terms, kinematic_terms, warm_up_kernels
from planner._junction import (
    APPROACH_DECELS,
    ENTRY_TOLERANCE_M,
    JunctionGate,
    approach_profile,
    can_stop_before_entry,
    cap_at_stop_line,
    junction_gate,
)
from planner._prediction import (
    Prediction,
    predict_constant_speed,
    predict_idm,
    widen_wreck_zone,
    with_lane_changes,
)
from planner._road import (
    ReferencePath,
    _wrap,
    inside_junction,
    lane_gaps,
    lane_heading,
    lane_local,
    lane_position,
    lane_table,
    nearby_lanes,
    nearest_lane,
    on_closest_lane,
    reference_path,
    route_lane_chain,
    route_lanes,
    stays_on_closest,
    strip_centre,
)
from planner._rollout import RolloutCache
from planner._safety import RSSParams
from planner._world import WorldState

__all__ = ["PrimitivePlanner", "SearchContext", "lane_following_plan", "PlanInfo"]

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]
#: highway-env's own road rule (the lane closest by distance and heading must contain the ego's centre) is
#: checked between the plan's samples too, at this many points per step: the simulator's frames fall between
#: them (at 15 Hz, every 1/15 s, a multiple of 1/30 s), and where the closest lane changes between two samples
#: the centre can leave it by about 1 cm (roundabout-v0 seed 44)
CLOSEST_RULE_SUBSTEPS = 3
#: a lane-following plan's lateral offset to the centre line decays over ``max(tau_lateral * v0, CENTRING_MIN_M)``
#: metres of travel [m]: from 1.75 m (half a lane) off, at most 19 degrees of heading, on a curve of radius 14 m or
#: more (highway-env's steering limit allows 2.9 m). 10 m was tried: centring that slowly, the curve candidate on
#: roundabout-v0 seed 1914 failed its checks, and the ego stopped on the ring and was run into
CENTRING_MIN_M = 5.0


@dataclass
class SearchContext:
    """Per-decision precomputation shared by all expansions.

    Attributes
    ----------
    state : WorldState
        The snapshot.
    path : ReferencePath
        Ego reference path and speed profile.
    reach : float
        Length of the reference paths ahead of the ego [m].
    lanes : list
        ``(lane index, lane)`` pairs near the ego (for on-road and lane-centring tests).
    prediction : Prediction
        Predicted road users on the common time grid.
    exempt_follower : ndarray of bool, shape (N,)
        Road users behind the ego in its own lane (they brake for it; not checked while the ego stays in
        that lane).
    branching : ndarray of bool, shape (N,)
        Followers on the lane before the ego's whose route leaves it for another branch (``_branches_off``): never
        exempt, since highway-env's IDM does not see the ego from another lane.
    lane_boxes : ndarray of shape (L, 4)
        Axis-aligned boxes ``[xmin, ymin, xmax, ymax]`` [m] around each nearby lane, inflated by its half
        width and a vehicle length (a cheap pre-test of the lane queries).
    lane_geometry : ndarray of shape (L, 16) or None
        The nearby lanes as :func:`planner._road.lane_table` (None: some lane is not straight, sine or circular).
    stop_s : float
        Largest reference-path arc length of the ego's centre on any edge [m] (a closed junction gate's
        stop line, see :mod:`planner._junction`; inf without one).
    gate : JunctionGate or None
        The junction gate of this decision.
    go_plan : ndarray of shape (n, 5) or None
        Collision-free go profile through an open junction gate (see ``PrimitivePlanner._junction_go``).
    way_out : ndarray of shape (n, 5) or None
        Inside a junction and off the route's lane: the go profile along the ego's own lane, collision-free; used
        where ``go_plan`` is missing or leaves the road.
    route_path : ReferencePath or None
        The lanes the route needs (:func:`planner._road.route_lanes`); the route cost measures the distance to
        it. ``path`` where the route's roads join lane to lane.
    rss_allow : ndarray of shape (N,) or None
        RSS deficit each follower had at the decision (:func:`planner._costs.follower_deficits`).
    rss : RSSParams or None
        The RSS check of this decision (None: off); oncoming traffic is checked off junction roads.
    keep_route : bool
        At a regulated junction, reject edges that end off the route's lane (see ``PrimitivePlanner.plan``).
    closest_rule : bool
        Edges must also stay on the road as highway-env judges it (:meth:`PrimitivePlanner._on_closest`); off
        while the ego itself is not (nothing could pass).
    lane_gap : ndarray of bool, shape (L, L)
        Pairs of ``lanes`` with a strip of non-road between them (:func:`planner._road.lane_gaps`): no edge may
        cross it.
    contraflow : ndarray of bool, shape (L,)
        Which ``lanes`` lie on top of a lane of the opposite direction (:func:`shared_opposite_lanes`): a plan
        that enters one (to overtake) must leave it again within the horizon.
    lane_changes : int
        How many of the prediction's road users, the last ones, are lane changes that MOBIL may start
        (:func:`planner._prediction.with_lane_changes`) rather than road users.
    blind : tuple of BlindFollower
        Road users behind the ego that lose sight of it where it leaves their lane (:mod:`planner._blind`): a plan
        that stands in such a blind stretch too close ahead of one is rejected like a colliding one.
    """

    state: WorldState
    path: ReferencePath
    reach: float
    lanes: list[tuple[tuple[str, str, int], object]]
    prediction: Prediction
    exempt_follower: NDArray[np.bool_]
    branching: NDArray[np.bool_] = field(default_factory=lambda: np.zeros(0, dtype=bool))
    lane_boxes: FloatArray = field(default_factory=lambda: np.zeros((0, 4)))
    lane_geometry: FloatArray | None = None
    stop_s: float = math.inf
    gate: JunctionGate | None = None
    go_plan: FloatArray | None = None
    way_out: FloatArray | None = None
    route_path: ReferencePath | None = None
    rss_allow: FloatArray | None = None
    rss: RSSParams | None = None
    keep_route: bool = True
    closest_rule: bool = False
    lane_gap: NDArray[np.bool_] = field(default_factory=lambda: np.zeros((0, 0), dtype=bool))
    contraflow: NDArray[np.bool_] = field(default_factory=lambda: np.zeros(0, dtype=bool))
    lane_changes: int = 0
    blind: tuple[BlindFollower, ...] = ()


def _crosses_strips(ctx: SearchContext, pts: FloatArray, valid: NDArray[np.bool_], end_xy: FloatArray
                    ) -> NDArray[np.bool_]:
    """Edges whose path crosses the centre line of a strip of non-road between two lanes (B,).

    ``pts`` (B, C, 2) are the on-road check samples, ``valid`` (B, C) which of them lie within the edge; the end
    point closes each edge. A crossing counts within a vehicle length of the strip's lane segment, where the
    sampled on-road check (every 0.3 s) can step over a strip a few centimetres wide.
    """
    seq = np.concatenate([np.where(valid[..., None], pts, end_xy[:, None, :]), end_xy[:, None, :]], axis=1)
    out = np.zeros(seq.shape[0], dtype=bool)
    reach = float(AbstractLane.VEHICLE_LENGTH)
    for i, j in zip(*np.nonzero(np.triu(ctx.lane_gap | ctx.lane_gap.T)), strict=True):
        lane_i, lane_j = ctx.lanes[i][1], ctx.lanes[j][1]
        s_i, r_i = lane_local(lane_i, seq)
        side = r_i - strip_centre(lane_i, lane_j)
        near = (s_i >= -reach) & (s_i <= float(lane_i.length) + reach)
        out |= np.any((side[:, :-1] * side[:, 1:] <= 0.0) & (near[:, :-1] | near[:, 1:]), axis=1)
    return out


def lane_path(state: WorldState, config: PlannerConfig, lane_index: tuple, route: list | None, reach: float, *,
              jumps: bool = False) -> ReferencePath:
    """Return the reference path from the ego's position on ``lane_index`` along ``route`` (config's speeds)."""
    return reference_path(state.road.network, lane_index, state.ego[:2], route, reach, jumps=jumps,
                          target_speed=config.target_speed, respect_speed_limit=config.respect_speed_limit,
                          comfort_lat_acc=config.comfort_lat_acc, comfort_decel=config.comfort_decel)


def straddled_lanes(state: WorldState) -> list[tuple]:
    """Return the lanes beside the ego's own (same road segment) that its body overlaps.

    Mid lane change that is the lane the ego comes from or goes to; none while it drives within its lane.
    """
    network = state.road.network
    out = []
    for side in network.side_lanes(state.ego_lane_index):
        lane = network.get_lane(side)
        s, r = lane_local(lane, state.ego[:2])
        if abs(float(r)) < 0.5 * (float(lane.width_at(float(s))) + state.ego_width):
            out.append(side)
    return out


def build_context(state: WorldState, config: PlannerConfig, t_max: float, imminent_lane_changes: bool = False
                  ) -> SearchContext:
    """Precompute the reference path, nearby lanes and the prediction for one decision.

    Parameters
    ----------
    state : WorldState
        The snapshot.
    config : PlannerConfig
        Planner configuration.
    t_max : float
        Longest time any edge may reach [s].
    imminent_lane_changes : bool
        With ``config.predict_lane_changes``: only the lane changes of road users ahead of the ego that MOBIL
        decides before the next plan, within ``config.replan_period_s``
        (:func:`planner._prediction.mobil_lane_changes`); all of them by default.

    Returns
    -------
    SearchContext
    """
    x, y, _, v = (float(c) for c in state.ego)
    reach = max(v, config.target_speed) * t_max + 30.0

    def path_from(lane_index: tuple, route: list | None, jumps: bool = False) -> ReferencePath:
        return lane_path(state, config, lane_index, route, reach, jumps=jumps)

    path = path_from(state.ego_lane_index, state.route)
    route_path = path
    if state.route:
        chain = route_lane_chain(state.road.network, state.ego_lane_index, state.ego[:2], state.route)
        lanes_needed = route_lanes(state.road.network, chain)
        if lanes_needed is not None:  # e.g. exit-v0: the ramp starts at the end of the rightmost lane
            route_path = path_from(lanes_needed[0], lanes_needed, jumps=True)
    gate = junction_gate(state, path, gap_s=config.junction_gap_s, accel=config.junction_accel,
                         margin=config.margin_lat, emergency_decel=config.emergency_decel,
                         merge_gap_s=config.junction_merge_gap_s,
                         approach_decels=APPROACH_DECELS if config.junction_timed_approach else ())
    lanes = nearby_lanes(state.road.network, state.ego[:2], reach)
    n_k = int(math.ceil(t_max / config.dt)) + 2
    times = np.arange(n_k, dtype=np.float64) * config.dt
    predict = predict_idm if config.prediction == "idm" else predict_constant_speed
    prediction = predict(state, times, max_range=config.perception_range)
    n_own = prediction.n
    if config.predict_lane_changes:
        prediction = with_lane_changes(prediction, state, times, predict, config.perception_range,
                                       due_s=config.replan_period_s if imminent_lane_changes else None,
                                       ahead=imminent_lane_changes)
    prediction = widen_wreck_zone(prediction, state.ego[:2], float(state.ego[2]),
                                  np.array([state.ego_length, state.ego_width]) / 2.0, dt_sim=state.dt_sim,
                                  margin=(config.margin_long, config.margin_lat))
    exempt = np.zeros(prediction.n, dtype=bool)
    branching = np.zeros(prediction.n, dtype=bool)
    ego_lane = state.road.network.get_lane(state.ego_lane_index)
    s_ego, _ = lane_local(ego_lane, state.ego[:2])
    ego_index = state.ego_lane_index
    for i, li in enumerate(prediction.lane_index):
        if li is None:
            continue
        same = li == ego_index
        # the same lane on the road segment before the ego's (highway-env numbers the lanes of consecutive
        # segments alike): a follower there was not recognised as one, and braking in lane for a leader failed
        # against its prediction, which does not react to the ego (exit-v0 seed 20). It must drive along the
        # ego's lane: two-way-v0's oncoming lane ends where the ego's starts and lies on top of it
        before = len(li) == 3 and len(ego_index) == 3 and li[1] == ego_index[0] and li[2] == ego_index[2]
        if not (same or before):
            continue
        s_o, r_o = lane_local(ego_lane, prediction.xy[i, 0])
        behind = float(s_o) < float(s_ego) - 0.5 * (state.ego_length + prediction.length[i])
        if before and not same:
            along = abs(float(wrap_angle(prediction.heading[i, 0] - lane_heading(ego_lane, s_o)))) < 0.25 * math.pi
            behind = behind and along and abs(float(r_o)) < 0.5 * float(ego_lane.width_at(0.0))
            # measured in the ego's lane, that fails where the road's curvature changes sign at the joint
            # (racetrack-v0's S-bends): then the follower must drive along its own lane, which runs into the ego's
            # and into no other (at a junction it may go straight on and never see the ego: intersection-v0 seed 85)
            network = state.road.network
            behind = behind or (len(network.graph.get(li[1], {})) == 1 and _follows_into(
                network.get_lane(li), ego_lane, prediction.xy[i, 0], float(prediction.heading[i, 0]),
                float(s_ego) - 0.5 * (state.ego_length + prediction.length[i])))
            # where its lane branches (a junction's entry), a follower whose route takes another branch does not
            # brake for the ego: highway-env's IDM sees a car on its own lane's geometry only (intersection-v0 seed
            # 5148 at spawn_probability 0.8, unseen: a right-turner from the ego's entry lane, exempt as its
            # follower, clipped the rear of the ego standing at the fork behind a slow car on its left turn)
            branching[i] = _branches_off(network, li, None if prediction.route is None else prediction.route[i],
                                         ego_index)
            behind = behind and not branching[i]
        # a wreck behind does not brake for the ego as a follower does: it slides on, and its box is checked (planted:
        # a wreck sliding up behind the ego standing at its line was exempt, and the emergency stop counted as clear)
        exempt[i] = behind and not (prediction.crashed is not None and bool(prediction.crashed[i]))
    boxes = np.ascontiguousarray(np.array([_lane_box(lane) for _, lane in lanes]).reshape(-1, 4))
    shared = shared_opposite_lanes(state.road.network)
    contraflow = np.array([li in shared for li, _ in lanes], dtype=bool)  # both keyed by RoadNetwork.lanes_dict
    allow = None
    rss = None
    if config.rss:
        from highway_env.road.regulation import RegulatedRoad

        rss = replace(RSSParams.from_config(config),
                      oncoming=not isinstance(state.road, RegulatedRoad) and bool(shared))
    if rss is not None and prediction.n:
        allow = follower_deficits(state.ego, np.array([state.ego_length, state.ego_width]) / 2.0,
                                  prediction.xy[:, 0], prediction.heading[:, 0], prediction.speed,
                                  np.column_stack([prediction.length, prediction.width]) / 2.0, exempt,
                                  margin_lat=config.margin_lat, rss=rss,
                                  pred_frame0=None if prediction.frame is None else prediction.frame[:, 0])
    ctx = SearchContext(state=state, path=path, reach=reach, lanes=lanes, prediction=prediction,
                        exempt_follower=exempt, branching=branching, lane_boxes=boxes,
                        lane_geometry=lane_table([lane for _, lane in lanes]), gate=gate, route_path=route_path,
                        rss_allow=allow, rss=rss, lane_gap=lane_gaps(lanes), contraflow=contraflow,
                        lane_changes=prediction.n - n_own,
                        blind=blind_followers(state, float(times[-1]), config.perception_range))
    if gate is not None and gate.is_open and path.s_ego <= gate.s_exit:
        go = lane_following_plan(state, path, decel=0.0, horizon_s=config.horizon_s, dt=config.dt,
                                 accel=config.junction_accel)
        if not _plan_collides(ctx, config, go):
            ctx.go_plan = go
        elif can_stop_before_entry(state, gate.s_entry, path.s_ego, config.emergency_decel):
            # gap accepted by the gate but the go plan fails the search's own (wider, 4 s) check: keep
            # waiting rather than creeping into the junction. The test is the gate's own for commitment (the
            # front can still stop before the entry): until mplib 0.6.6 it was the stop line, which a closed
            # gate lets the ego pass by 0.3 m, so an ego standing there counted as committed and crept in while
            # the go plan failed (intersection-v0 seed 2318, unseen: it stopped in the junction and was hit)
            ctx.gate = gate = replace(gate, is_open=False)
        else:
            # inside the junction, or committed to it (it can no longer stop at the line): standing in it is the
            # worst outcome (crossing traffic does not yield to the ego and traffic behind it on other lanes does
            # not see it), so clear it unless the go plan runs into a road user ahead of or beside the ego; those
            # behind are left to brake for it. A committed ego left to the search used to creep in at 2 m/s and
            # stop inside (intersection-v0 seed 103, rear-ended by a right-turner from its own entry)
            clear = _ahead_only(ctx)
            if not _plan_collides(clear, config, go):
                ctx.go_plan = go
            else:
                follow = _following_go_plan(state, path, prediction, config, go)
                if follow is not None and not _plan_collides(clear, config, follow):
                    ctx.go_plan = follow
        if (inside_junction(state.road.network, state.ego_lane_index)
                and state.ego_lane_index[:2] not in {li[:2] for li in path.lane_indices}):
            # off the route's lane inside the junction (after the off-route fallback): the go plan back onto the
            # route's arc may not be drivable from here, so the way out along the ego's own lane is a candidate too
            # (see PrimitivePlanner._junction_go)
            out = lane_following_plan(state, path_from(state.ego_lane_index, None), decel=0.0,
                                      horizon_s=config.horizon_s, dt=config.dt, accel=config.junction_accel)
            if not _plan_collides(_ahead_only(ctx), config, out):
                ctx.way_out = out
    elif gate is None and _curvy(path, config.curvy_radius):
        # tight curves ahead (roundabouts, turns): the library's turn primitives were learned at low speed
        # and slow the ego down well below the curve speed; following the centre line at the reference speed
        # is a candidate plan too, checked like any other (see PrimitivePlanner._junction_go)
        go = lane_following_plan(state, path, decel=0.0, horizon_s=config.horizon_s, dt=config.dt,
                                 accel=config.junction_accel)
        if not _plan_collides(ctx, config, go):
            ctx.go_plan = go
    if gate is not None and not gate.is_open and math.isfinite(gate.approach_decel):
        # a timed approach passes the gap test: slow down to reach the line as the gap opens, rather than
        # stopping there and starting again from standstill; the search's own plans still keep the stop line.
        # Rebuilt here on the plan's step (config.dt), finer than the gate's 0.2 s check grid
        half_len = 0.5 * state.ego_length
        ta, _, va = approach_profile(path, path.s_ego, max(float(state.ego[3]), 0.0), gate.s_entry - half_len,
                                     gate.s_exit + half_len + 1.0, gate.approach_decel, config.junction_accel,
                                     config.dt, config.horizon_s + config.dt)
        timed = lane_following_plan(state, path, decel=0.0, horizon_s=config.horizon_s, dt=config.dt,
                                    profile=(ta, va))
        if not _plan_collides(ctx, config, timed):
            ctx.go_plan = timed
    if gate is not None and not gate.is_open:
        ctx.path = cap_at_stop_line(path, gate.s_stop, config.junction_stop_decel)
        ctx.stop_s = gate.s_stop + 0.3
    return ctx


_SHARED_CACHE: dict[int, tuple[object, frozenset[tuple[str, str, int]]]] = {}


def shared_opposite_lanes(network: object) -> frozenset[tuple[str, str, int]]:
    """Straight lanes of the network that lie on top of a lane of the opposite direction (two-way-v0's lane 0).

    Only there can an oncoming vehicle be in the ego's lane; elsewhere (a roundabout's far side, exits beside
    entries) the oncoming RSS check would only see false conflicts. Cached per network object.
    """
    hit = _SHARED_CACHE.get(id(network))
    if hit is not None and hit[0] is network:
        return hit[1]
    lanes = [(index, lane) for index, lane in network.lanes_dict().items()  # type: ignore[attr-defined]
             if isinstance(lane, StraightLane)]
    found: set[tuple[str, str, int]] = set()
    for i, (ia, a) in enumerate(lanes):
        for ib, b in lanes[i + 1:]:
            if float(np.dot(a.direction, b.direction)) < -0.99:
                s_b, r = lane_local(a, b.position(0.5 * float(b.length), 0.0))
                if abs(float(r)) < 0.5 * float(a.width_at(0.0)) and 0.0 <= float(s_b) <= float(a.length):
                    found.update({ia, ib})
    if len(_SHARED_CACHE) > 64:
        _SHARED_CACHE.clear()
    _SHARED_CACHE[id(network)] = (network, frozenset(found))
    return _SHARED_CACHE[id(network)][1]


def _curvy(path: ReferencePath, radius: float) -> bool:
    """Whether the reference path ahead of the ego has a curve tighter than ``radius`` [m]."""
    ahead = path.s >= path.s_ego
    if np.count_nonzero(ahead) < 3:
        return False
    kappa = np.abs(np.gradient(path.heading[ahead], path.s[ahead]))
    return bool(np.max(kappa) > 1.0 / radius)


def _exempt_pairs(ctx: SearchContext, traj: FloatArray) -> NDArray[np.bool_]:
    """Pairs (plan, road user, sample) where a follower in the ego's start lane is not checked."""
    b, n_steps = traj.shape[0], traj.shape[1]
    n_other = ctx.prediction.n
    if n_other == 0 or not np.any(ctx.exempt_follower):
        return np.zeros((b, n_other, n_steps), dtype=bool)
    lane = ctx.state.road.network.get_lane(ctx.state.ego_lane_index)
    _, r = lane_local(lane, traj[..., 1:3])
    in_lane = np.abs(r) < 0.5 * float(lane.width_at(0.0)) - 0.25 * ctx.state.ego_width
    return in_lane[:, None, :] & ctx.exempt_follower[None, :, None]


def _with_hard_stop(plan: FloatArray, horizon_k: int, cfg: PlannerConfig) -> FloatArray:
    """Extend a plan shorter than the horizon by an ``emergency_decel`` stop straight along its end heading."""
    n_rest = horizon_k + 1 - plan.shape[0]
    if n_rest <= 0:
        return plan
    t_end, x, y, th, v = (float(c) for c in plan[-1])
    tt = np.arange(1, n_rest + 1) * cfg.dt
    t_stop = v / cfg.emergency_decel
    tc = np.minimum(tt, t_stop)
    dist = v * tc - 0.5 * cfg.emergency_decel * tc**2
    tail = np.column_stack([t_end + tt, x + dist * math.cos(th), y + dist * math.sin(th), np.full(n_rest, th),
                            np.maximum(v - cfg.emergency_decel * tt, 0.0)])
    return np.concatenate([plan, tail])


#: [s] time headway and [m] standstill gap of the junction's leader-following go plan
FOLLOW_HEADWAY_S = 1.0
FOLLOW_GAP_M = 2.0


def _following_go_plan(state: WorldState, path: ReferencePath, prediction: Prediction, cfg: PlannerConfig,
                       go: FloatArray) -> FloatArray | None:
    """Return the junction go plan slowed to follow the road user predicted ahead on the ego's path (None: none).

    Inside a junction the go plan accelerates to the reference speed whatever leads on the exit road; where that
    runs into a slower leader, braking in lane would leave the ego standing in the crossing (intersection-v0 seed
    2511, unseen). This plan keeps the go plan's path and caps its speed so that the ego keeps
    ``FOLLOW_GAP_M + v · FOLLOW_HEADWAY_S`` behind the leader's predicted rear (speed changes within
    ``junction_accel`` and ``emergency_decel``).
    """
    if prediction.n == 0:
        return None
    n, k_max = go.shape[0], prediction.xy.shape[1] - 1
    kk = np.minimum(np.arange(n), k_max)
    xy = prediction.xy[:, kk]  # (N, n, 2)
    s_o, r_o = path.project(xy.reshape(-1, 2))
    s_o, r_o = s_o.reshape(xy.shape[:2]), r_o.reshape(xy.shape[:2])
    along = np.abs(wrap_angle(prediction.heading[:, kk] - path.heading_at(s_o))) < 0.25 * math.pi
    on_path = along & (np.abs(r_o) < 0.5 * (state.ego_width + prediction.width[:, None]))
    rear = s_o - 0.5 * prediction.length[:, None]  # (N, n)
    s0 = path.s_ego
    if not np.any(on_path[:, 0] & (rear[:, 0] > s0)):
        return None
    speed = prediction.speeds()[:, kk]
    dt = cfg.dt
    v = np.empty(n)
    dist = np.empty(n)
    v[0], dist[0] = max(float(state.ego[3]), 0.0), 0.0
    front = 0.5 * state.ego_length
    for q in range(1, n):
        s_front = s0 + dist[q - 1] + front
        lead = on_path[:, q - 1] & (rear[:, q - 1] > s_front - 0.5)
        cap = float(go[q, 4])
        if np.any(lead):
            j = int(np.flatnonzero(lead)[np.argmin(rear[lead, q - 1])])
            if prediction.crashed is not None and prediction.crashed[j]:
                # a wreck does not drive on: following it is standing in the junction, out of the place where the
                # ego stands now (intersection-v0 seed 14192, unseen: it left a place at the entry where its
                # follower saw it, for one in the crossing, and braked short of it where the follower did not)
                return None
            gap = float(rear[j, q - 1]) - s_front - FOLLOW_GAP_M
            cap = min(cap, max(float(speed[j, q - 1]) + gap / FOLLOW_HEADWAY_S, 0.0))
        v[q] = min(max(cap, v[q - 1] - cfg.emergency_decel * dt, 0.0), v[q - 1] + cfg.junction_accel * dt)
        dist[q] = dist[q - 1] + 0.5 * (v[q] + v[q - 1]) * dt
    # the go plan's points at the new arc lengths (the go plan starts at the ego and follows the path)
    d_go = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(go[:, 1:3], axis=0).T))])
    out = go.copy()
    out[:, 1] = np.interp(dist, d_go, go[:, 1])
    out[:, 2] = np.interp(dist, d_go, go[:, 2])
    out[:, 3] = np.interp(dist, d_go, go[:, 3])
    out[:, 4] = v
    return out


def _branches_off(network: object, lane_index: tuple, route: list | None, ego_index: tuple) -> bool:
    """Whether a road user on ``lane_index`` leaves it, by its route, for a lane that is not the ego's lane.

    Only where the lane's end node branches; a road user without a route (or whose route does not say) does not.
    """
    if not route or len(network.graph.get(lane_index[1], {})) < 2:  # type: ignore[attr-defined]
        return False
    nxt = next((r for r in route if r[0] == lane_index[1]), None)
    return nxt is not None and nxt[1] != ego_index[1]


def _ahead_only(ctx: SearchContext) -> SearchContext:
    """``ctx`` with the road users behind the ego exempt and without RSS: the check of a plan out of a junction.

    Followers that branch off at the ego's junction entry (``SearchContext.branching``) stay checked: they do not brake
    for the ego.
    """
    heading = float(ctx.state.ego[2])
    rel = ctx.prediction.xy[:, 0] - ctx.state.ego[None, :2]
    behind = (rel @ np.array([math.cos(heading), math.sin(heading)]) < 0.0) & ~ctx.branching
    return replace(ctx, exempt_follower=ctx.exempt_follower | behind, rss=None)


def _plan_collides(ctx: SearchContext, cfg: PlannerConfig, plan: FloatArray) -> bool:
    """Whether one plan ``(n, 5)`` (t from 0 on the prediction grid) fails the search's collision check."""
    pred = ctx.prediction
    n = plan.shape[0]
    k_index = np.minimum(np.arange(n), pred.times.shape[0] - 1)[None, :]
    collides, _, _ = interaction_terms(
        plan[None], np.ones((1, n), dtype=bool), k_index, pred.xy, pred.heading, pred.speed,
        np.column_stack([pred.length, pred.width]) / 2.0,
        np.array([ctx.state.ego_length, ctx.state.ego_width]) / 2.0, _exempt_pairs(ctx, plan[None]),
        margin_long=cfg.margin_long, margin_lat=cfg.margin_lat, margin_growth=cfg.margin_growth, dt=cfg.dt,
        ttc_margin_s=cfg.ttc_margin_s, headway_s=cfg.headway_s, pred_speed_t=pred.speed_t,
        pred_crashed=pred.crashed, rss=ctx.rss, rss_allow=ctx.rss_allow, pred_frame=pred.frame)
    return bool(collides[0]) or blind_threat(ctx.blind, plan, (0.5 * ctx.state.ego_length, 0.5 * ctx.state.ego_width))


_BOX_CACHE: dict[int, tuple[object, FloatArray]] = {}


@functools.lru_cache(maxsize=64)
def _road_check_columns(n_steps: int) -> IntArray:
    """Return the samples of an ``n_steps`` edge that the on-road check looks at: every third one and the last."""
    cols = np.unique(np.concatenate([np.arange(0, n_steps, 3), [n_steps - 1]]))
    cols.setflags(write=False)
    return cols


def _follows_into(lane: AbstractLane, ego_lane: AbstractLane, xy: FloatArray, heading: float, s_rear: float) -> bool:
    """Whether a road user on ``lane``, the ego lane's predecessor, drives along it into the ego's lane behind the ego.

    The caller makes sure that ``lane`` leads into no other road segment (a junction's approach lane branches).

    ``lane`` must end where ``ego_lane`` starts, in its direction (two-way-v0's oncoming lane ends there too, the
    other way round); the road user must be on ``lane`` heading along it, and ``s_rear`` [m] (the ego's rear less
    the road user's half length, in ``ego_lane``) must lie ahead of its centre, measured along both lanes.
    """
    length = float(lane.length)
    joint = lane_position(lane, np.array([length]), 0.0)[0] - lane_position(ego_lane, np.array([0.0]), 0.0)[0]
    half_width = 0.5 * float(ego_lane.width_at(0.0))
    turn = float(wrap_angle(lane_heading(lane, np.array([length]))[0] - lane_heading(ego_lane, np.array([0.0]))[0]))
    if float(np.hypot(*joint)) > half_width or abs(turn) > 0.25 * math.pi:
        return False
    s_arr, r_arr = lane_local(lane, np.asarray(xy, dtype=np.float64)[None])
    s_o, r_o = float(s_arr[0]), float(r_arr[0])
    if not 0.0 <= s_o <= length or abs(r_o) > 0.5 * float(lane.width_at(s_o)):
        return False
    along = abs(float(wrap_angle(heading - lane_heading(lane, np.array([s_o]))[0]))) < 0.25 * math.pi
    return bool(along and (length - s_o) + s_rear > 0.0)


def _heading_at(lane: AbstractLane, s: FloatArray) -> FloatArray:
    """highway-env's ``lane.heading_at`` at every arc length of ``s`` (unclipped), in one call where it vectorises."""
    try:
        head = np.asarray(lane.heading_at(s), dtype=np.float64)
    except (TypeError, ValueError):  # a lane class whose heading_at takes one float
        head = np.array([float(lane.heading_at(float(q))) for q in s])
    return np.broadcast_to(head, s.shape) if head.ndim == 0 else head


def _lane_box(lane: object) -> FloatArray:
    """Inflated bounding box of a lane's centre line (cached per lane object)."""
    hit = _BOX_CACHE.get(id(lane))
    if hit is not None and hit[0] is lane:
        return hit[1]
    length = float(lane.length)  # type: ignore[attr-defined]
    extra = float(lane.VEHICLE_LENGTH)  # type: ignore[attr-defined]
    s = np.linspace(-extra, length + extra, max(int(length / 2.0), 2) + 2)
    pts = lane_position(lane, s, 0.0)
    pad = 0.5 * float(lane.width_at(0.0)) + 1.0  # type: ignore[attr-defined]
    box = np.array([pts[:, 0].min() - pad, pts[:, 1].min() - pad, pts[:, 0].max() + pad, pts[:, 1].max() + pad])
    if len(_BOX_CACHE) > 4096:
        _BOX_CACHE.clear()
    _BOX_CACHE[id(lane)] = (lane, box)
    return box


@dataclass
class PlanInfo:
    """Diagnostics of the last :meth:`PrimitivePlanner.plan` call.

    Attributes
    ----------
    emergency : bool
        The emergency stop was returned.
    expansions : int
        Nodes expanded.
    edges : int
        Edges rolled out.
    cost : float
        Cost of the returned plan (inf for the emergency plan).
    junction_go : bool
        The go profile through an open junction gate replaced the search plan.
    braking : bool
        No plan reached the horizon and an in-lane braking plan was returned instead.
    way_out : bool
        The go profile along the ego's own lane (``SearchContext.way_out``) replaced the search plan.
    reverse : bool
        The ego backs away from a predicted impact that no stop avoids, or stops backing (:func:`reverse_escape`).
    creep : bool
        The ego creeps into a neighbouring lane out of a predicted impact that no stop avoids, or goes on with that
        creep (:func:`_creep_plan`).
    forward : bool
        The ego rolls on a little in its lane out of a predicted impact that nothing else avoids
        (:func:`forward_escape`).
    sequence : list of (primitive index, Δθ, Δv, T)
        The primitives of the returned plan.
    """

    emergency: bool = False
    expansions: int = 0
    edges: int = 0
    cost: float = math.inf
    sequence: list[tuple[int, float, float, float]] = field(default_factory=list)
    junction_go: bool = False
    braking: bool = False
    way_out: bool = False
    reverse: bool = False
    creep: bool = False
    forward: bool = False


def lane_following_plan(state: WorldState, path: ReferencePath, *, decel: float, horizon_s: float, dt: float,
                        tau_lateral: float = 1.0, accel: float = 0.0,
                        profile: tuple[FloatArray, FloatArray] | None = None, offset: float = 0.0) -> FloatArray:
    """Follow the reference path's centre line with constant deceleration (0: constant speed).

    With ``accel > 0`` (and ``decel == 0``) the speed instead rises at ``accel`` up to the path's
    reference speed and then follows it.

    The lateral offset to the centre line decays over the distance travelled, with length constant
    ``max(tau_lateral * v0, CENTRING_MIN_M)``, and the initial heading error over half of it, so the plan starts
    exactly at the ego state, and moves sideways and turns only as it moves on (standing, it stands still).

    Parameters
    ----------
    state : WorldState
        The snapshot (ego state).
    path : ReferencePath
        The centre line to follow.
    decel : float
        Deceleration [m/s²], ≥ 0; the plan stops at zero speed.
    horizon_s : float
        Plan length [s].
    dt : float
        Sample step [s].
    tau_lateral : float
        Lateral convergence time at the initial speed [s] (see :data:`CENTRING_MIN_M`).
    accel : float
        Acceleration towards the reference speed [m/s²], ≥ 0 (used when ``decel`` is 0).
    profile : (ndarray, ndarray), optional
        Times [s] and speeds [m/s] to follow instead (a junction's timed approach); the last speed is held.
    offset : float
        Lateral offset from the centre line that the plan converges to instead [m], positive to the left
        (:func:`_aside_offset`: stopping at the far side of the lane from a wreck beside it).

    Returns
    -------
    ndarray of shape (n, 5)
        ``[t, x, y, θ, v]`` with ``t`` from 0 [s].
    """
    x0, y0, th0, v0 = (float(c) for c in state.ego)
    v0 = max(v0, 0.0)
    n = max(int(math.ceil(horizon_s / dt)) + 1, 2)
    t = np.arange(n) * dt
    if decel > 0:
        t_stop = v0 / decel
        tt = np.minimum(t, t_stop)
        v = np.maximum(v0 - decel * t, 0.0)
        dist = v0 * tt - 0.5 * decel * tt**2
    s0_arr, r0_arr = path.project(state.ego[None, :2])
    s0, r0 = float(s0_arr[0]), float(r0_arr[0])
    if profile is not None:
        v = np.interp(t, profile[0], profile[1])
        dist = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * dt)])
    elif decel <= 0 and accel > 0:
        v = np.empty(n)
        dist = np.empty(n)
        v[0], dist[0] = v0, 0.0
        for q in range(1, n):
            v_ref = float(path.speed_at(s0 + dist[q - 1]))
            v[q] = min(v[q - 1] + accel * dt, max(v_ref, v[q - 1] - accel * dt))
            dist[q] = dist[q - 1] + 0.5 * (v[q] + v[q - 1]) * dt
    elif decel <= 0:
        v = np.full(n, v0)
        dist = v0 * t
    s = s0 + dist
    h = path.heading_at(s)
    pts = np.column_stack([np.interp(s, path.s, path.points[:, 0]), np.interp(s, path.s, path.points[:, 1])])
    beyond = np.maximum(s - path.s[-1], 0.0)  # past the path's end: straight on
    pts += beyond[:, None] * np.column_stack([np.cos(h), np.sin(h)])
    # over distance, not time: a car moves sideways and turns only as it moves on. Decaying over time, a plan from
    # standstill turned the ego 63 degrees and slid it 1.16 m sideways in 0.4 s while it stood in the junction
    # (intersection-v0 seed 3526), and an emergency stop at walking pace swung its nose by up to 33 degrees
    # (exit-v0 seed 3905, three heading goals per primitive). At constant speed v0 >= CENTRING_MIN_M / tau_lateral
    # it is the same decay as over time
    reach = max(tau_lateral * v0, CENTRING_MIN_M)  # [m]
    decay = np.exp(-dist / reach)
    r = offset + (r0 - offset) * decay
    pts += r[:, None] * np.column_stack([-np.sin(h), np.cos(h)])
    theta = h + np.arctan2(-(r - offset) / reach, 1.0)
    theta += 2.0 * np.pi * np.round((th0 - theta[0]) / (2.0 * np.pi))
    theta += (th0 - theta[0]) * np.exp(-dist / (0.5 * reach))
    pts += (np.array([x0, y0]) - pts[0]) * decay[:, None]
    return np.column_stack([t, pts, theta, v])


def braking_plan(ctx: SearchContext, cfg: PlannerConfig) -> FloatArray | None:
    """Gentlest in-lane braking plan (comfort to emergency deceleration) that passes the collision check.

    Before a closed junction gate (``ctx.stop_s`` finite) only decelerations that stop the ego's centre by
    ``stop_s`` are tried, the smallest of them first: a gentler one would carry the ego past the stop line into
    the junction, where it is committed and ends up standing in the crossing traffic (intersection-v0 seeds 23,
    25, 44 before this rule). A plan that would stand the ego beside a wreck in a neighbouring lane brakes to the
    far side of its lane instead where that passes (:func:`_aside_offset`). None where no braking plan passes.
    """
    decels = np.linspace(cfg.comfort_decel, cfg.emergency_decel, 5)  # [m/s^2]
    if math.isfinite(ctx.stop_s):
        v0 = max(float(ctx.state.ego[3]), 0.0)
        room = ctx.stop_s - ctx.path.s_ego  # [m] the ego's centre may advance this far
        need = v0 * v0 / (2.0 * room) if room > 1e-3 else math.inf
        if need > cfg.emergency_decel and ctx.gate is not None:
            # the stop line is out of reach, but the entry, the gate's own commitment boundary, may not be: stop
            # the front there rather than roll into the junction at comfort_decel (intersection-v0 seed 5148,
            # unseen: 0.7 m short of the entry at 2.5 m/s the ego needed 6.25 m/s² for the line, rolled in at 2 m/s²,
            # and was committed at the next decision)
            room = ctx.gate.s_entry - 0.5 * ctx.state.ego_length - ctx.path.s_ego
            need = v0 * v0 / (2.0 * room) if room > 1e-3 else math.inf
        if need <= cfg.emergency_decel:
            decels = np.concatenate([[need] if need > cfg.comfort_decel else [], decels[decels > need]])
    for decel in decels.tolist():
        plan = lane_following_plan(ctx.state, ctx.path, decel=decel, horizon_s=cfg.horizon_s, dt=cfg.dt)
        aside = _aside_plan(ctx, cfg, ctx, _aside_offset(ctx, plan), [decel])
        if aside is not None:
            return aside
        if not _plan_collides(ctx, cfg, plan):
            return plan
    return None


#: [m] what the aside stop keeps between the ego's body and its lane's edge (:func:`_aside_offset`)
ASIDE_EDGE_M = 0.2
#: [s] the aside stop's lateral convergence time (:func:`lane_following_plan`): braking from 14 m/s at 6 m/s² it
#: covers 90% of the move before it stands
ASIDE_TAU_S = 0.5
#: [m] how far behind a wreck's rear the aside stop reckons with a car pushed across off it: one car's length
ASIDE_REACH_M = 5.0


def _aside_offset(ctx: SearchContext, plan: FloatArray) -> float:
    """Return the lateral offset [m] at which a braking plan should stand beside a wreck in a neighbouring lane.

    A car that runs into the rear of a wreck can be pushed across, out of its lane, by up to the sum of the two
    half-widths (:func:`planner._prediction.widen_wreck_zone`): for two 2 m-wide cars its near side ends up 1 m from
    the centre line of the neighbouring lane, exactly where the side of an ego standing on that centre line is.
    Which car runs in, and when, the prediction often misses (IDM brakes it to a stop behind the wreck; in
    highway-env it does not stop in time). So where the plan stands by its end beside a crashed road user in a
    neighbouring lane (the ego's body alongside the wreck or within :data:`ASIDE_REACH_M` behind it), it should stand
    at the far side of its lane, :data:`ASIDE_EDGE_M` inside its edge. 0.0 where the plan is still moving at its
    end, where there is no such wreck, or where there are wrecks on both sides. (Offset wherever a braking plan merely
    ended beside a wreck, still moving, the ego of exit-v0 seed 22522, unseen, drove on off its lane's centre and,
    four seconds later, stood harder in front of a follower, which ran into it.)

    Since mplib 0.6.25 (exit-v0 with ``lanes_count`` 3, seed 21592, unseen): braking from 14 m/s in lane 0 for a
    pile forming in lane 1, the ego stood on its lane's centre line beside the pile, and a car that ran into the
    pile's rear at 7 m/s was pushed 1.75 m across into it.
    """
    pred = ctx.prediction
    if (pred.crashed is None or not bool(np.any(pred.crashed)) or ctx.state.ego_lane_index is None
            or plan[-1, 4] > 0.0):
        return 0.0
    j = np.flatnonzero(pred.crashed)
    k = min(plan.shape[0], pred.times.shape[0]) - 1
    s_j, r_j = ctx.path.project(pred.xy[j, k])
    s_e, _ = ctx.path.project(plan[-1:, 1:3])
    lane = ctx.state.road.network.get_lane(ctx.state.ego_lane_index)
    width = float(lane.width_at(float(lane.local_coordinates(plan[-1, 1:3])[0])))
    half_l = 0.5 * ctx.state.ego_length
    beside = ((np.abs(r_j) > 0.75 * width) & (np.abs(r_j) < 1.5 * width)
              & (s_e[0] + half_l > s_j - 0.5 * pred.length[j] - ASIDE_REACH_M)
              & (s_e[0] - half_l < s_j + 0.5 * pred.length[j]))
    if not beside.any():
        return 0.0
    left, right = bool(np.any(beside & (r_j > 0))), bool(np.any(beside & (r_j < 0)))
    if left == right:
        return 0.0
    room = max(0.5 * width - 0.5 * ctx.state.ego_width - ASIDE_EDGE_M, 0.0)
    return -room if left else room


def _aside_plan(ctx: SearchContext, cfg: PlannerConfig, checked: SearchContext, offset: float,
                decels: list[float]) -> FloatArray | None:
    """Brake along the ego's lane to stand ``offset`` [m] off its centre line (:func:`_aside_offset`), if clear.

    The plans at ``decels`` are checked against ``checked`` in turn. None where ``offset`` is 0 (no wreck beside the
    stand), or no offset plan clears.
    """
    if offset == 0.0:
        return None
    for decel in decels:
        aside = lane_following_plan(ctx.state, ctx.path, decel=decel, horizon_s=cfg.horizon_s, dt=cfg.dt,
                                    tau_lateral=ASIDE_TAU_S, offset=offset)
        if not _plan_collides(checked, cfg, aside):
            return aside
    return None


def emergency_plan(ctx: SearchContext, cfg: PlannerConfig) -> FloatArray:
    """In-lane braking when no plan passes the checks: ``emergency_decel``, or ``max_brake`` where it may help.

    ``max_brake`` (the vehicle's limit) is used when braking at ``emergency_decel`` runs into a predicted road
    user's box (the RSS distance is already lost, typically a spawn behind a car that brakes itself), whether or
    not braking at ``max_brake`` is predicted to stay clear: the prediction brakes a leader as hard as IDM may, and
    the harder the ego brakes the later and slower any contact. Otherwise harder braking helps nobody, and the
    followers (highway-env's IDM brakes at most 6 m/s²) would be put at risk by it. Until mplib 0.6.2 the softer
    plan was kept when both collided: highway-fast-v0 @2.5 seed 525 (unseen) spawned 3.3 m behind a car 4 m/s
    slower that then braked at 3.8 m/s²; 6 m/s² hit it after 1.2 s, 9 m/s² does not.

    Mid lane change, "in lane" has two answers: the ego's body overlaps the lane it comes from or goes to
    (:func:`straddled_lanes`) as well as the nearest one, which ``ctx.path`` follows. Where braking along the
    nearest lane runs into a predicted box at both decelerations, braking along the other lane, the lane change
    aborted or completed, is taken if it stays clear of every box (exit-v0 seed 3905 with ``lanes_count`` 4 and
    three heading goals, unseen: 2.3 m into a lane change towards a pile of wrecks, the ego stopped beside the pile,
    where a car that ran into it was pushed into the ego; braking back in its own lane stayed 4 m clear).

    Before all of these, where the stop would stand the ego beside a wreck in a neighbouring lane, braking to the
    far side of its lane is taken if it stays clear of every box (:func:`_aside_offset`; since mplib 0.6.25: a car
    that runs into the wreck's rear is pushed across towards the ego's lane centre). Where nothing clears, the last
    resort, braking at the hardest of those decelerations, goes to that far side too (exit-v0 with ``lanes_count``
    3, seed 19822 with three heading goals, unseen: twice nothing cleared, the centred stop stood the ego 0.44 m off
    its lane's centre towards the pile, and a car pushed 1.5 m across off it hit the ego).

    Where these all run into a predicted box, braking into a neighbouring lane of the same road is taken if it stays
    clear of every box (:func:`_swerve_plan`; since mplib 0.6.22: passing a pile of wrecks whose widened boxes close
    the ego's lane beside it; since mplib 0.6.24 also at :data:`SWERVE_GENTLE_DECEL`, which leaves the lane where
    the harder braking stands the ego straddling it). Where that runs into one as well, the ego at walking pace
    backs away in its lane if that stays clear (:func:`reverse_escape`; since mplib 0.6.21: a wreck sliding at an
    ego standing at its line), and where it cannot, an ego too slow for braking to leave its lane rolls into a
    neighbouring lane and stands there (:func:`_creep_plan`; since mplib 0.6.23: standing beside a pile as it
    forms). Backing comes first: creeping first, the ego rolled past a car backing up in a jam, whose reversing
    swung it into the ego (highway-fast-v0 at ``vehicles_density`` 3.5, seed 19758, unseen), where backing, as
    before, kept clear. The last answer before the fallback stop is the rolling swerve: into a neighbouring lane at
    nearly the ego's speed (:data:`SWERVE_ROLLING_DECEL`; since mplib 0.6.26: a car backing down the ego's lane at
    12-20 m/s, which no stop, backing or harder swerve escapes, and the ego too fast to creep; highway-fast-v0 at
    ``vehicles_density`` 3.5, seed 26077, unseen).
    """
    return emergency_manoeuvre(ctx, cfg)[0]


def emergency_manoeuvre(ctx: SearchContext, cfg: PlannerConfig) -> tuple[FloatArray, str]:
    """Return :func:`emergency_plan`'s plan and which of its answers it is.

    The kind is ``"aside"`` (braking along the nearest lane to its far side from a wreck beside the stop:
    :func:`_aside_offset`), ``"stop"`` (braking along the nearest lane, clear), ``"straddled"``, ``"swerve"`` (the
    rolling swerve too), ``"creep"``, ``"reverse"``, ``"forward"`` (:func:`forward_escape`), or ``"fallback"``
    (braking along the nearest lane that meets a box: nothing cleared them).
    """
    boxes_only = replace(ctx, rss=None)
    soft = lane_following_plan(ctx.state, ctx.path, decel=cfg.emergency_decel, horizon_s=cfg.horizon_s, dt=cfg.dt)
    decels = [cfg.emergency_decel, *([cfg.max_brake] if cfg.max_brake > cfg.emergency_decel else [])]
    offset = _aside_offset(ctx, soft)
    aside = _aside_plan(ctx, cfg, boxes_only, offset, decels)
    if aside is not None:
        return aside, "aside"
    if not _plan_collides(boxes_only, cfg, soft):
        return soft, "stop"
    fallback = soft
    if len(decels) > 1:
        fallback = lane_following_plan(ctx.state, ctx.path, decel=cfg.max_brake, horizon_s=cfg.horizon_s, dt=cfg.dt)
        if not _plan_collides(boxes_only, cfg, fallback):
            return fallback, "stop"
    straddled = straddled_lanes(ctx.state)
    plan = _first_clear_braking(ctx, cfg, boxes_only, [(lane, decel) for lane in straddled for decel in decels])
    if plan is not None:
        return plan, "straddled"
    plan = _swerve_plan(ctx, cfg, boxes_only, decels, exclude=straddled)
    if plan is not None:
        return plan, "swerve"
    plan = reverse_escape(ctx, cfg)
    if plan is not None:
        return plan, "reverse"
    plan = _creep_plan(ctx, cfg, boxes_only)
    if plan is not None:
        return plan, "creep"
    plan = _swerve_plan(ctx, cfg, boxes_only, list(SWERVE_ROLLING_DECEL), exclude=straddled)
    if plan is not None:
        return plan, "swerve"
    plan = forward_escape(ctx, cfg)
    if plan is not None:
        return plan, "forward"
    if offset != 0.0:  # nothing clears: brake as hard, to the far side of the lane from the wreck (exit-v0 19822)
        fallback = lane_following_plan(ctx.state, ctx.path, decel=decels[-1], horizon_s=cfg.horizon_s, dt=cfg.dt,
                                       tau_lateral=ASIDE_TAU_S, offset=offset)
    return fallback, "fallback"


def _first_clear_braking(ctx: SearchContext, cfg: PlannerConfig, checked: SearchContext,
                         candidates: list[tuple[tuple, float]]) -> FloatArray | None:
    """Return the first of ``candidates`` (lane index, deceleration) whose braking along that lane clears ``checked``.

    Each plan follows the lane's centre line (:func:`lane_following_plan`) from the ego state; each lane's path is
    built once, however many decelerations are tried on it.
    """
    paths: dict[tuple, ReferencePath] = {}
    for lane_index, decel in candidates:
        if lane_index not in paths:
            paths[lane_index] = lane_path(ctx.state, cfg, lane_index, ctx.state.route, ctx.reach)
        plan = lane_following_plan(ctx.state, paths[lane_index], decel=decel, horizon_s=cfg.horizon_s, dt=cfg.dt)
        if not _plan_collides(checked, cfg, plan):
            return plan
    return None


def _swerve_plan(ctx: SearchContext, cfg: PlannerConfig, boxes_only: SearchContext, decels: list[float], *,
                 exclude: list[tuple]) -> FloatArray | None:
    """Brake into a neighbouring lane of the ego's road that stays clear of every predicted box, if one does.

    The last braking answer: braking along the ego's lane and along any lane its body overlaps
    runs into a predicted box at every deceleration. The plan follows the neighbour lane's centre line
    (:func:`lane_following_plan`: the sideways move spread over ``tau_lateral * v`` of travel), at
    ``emergency_decel``, then ``max_brake``, and is checked as the other emergency plans are (``boxes_only``: the
    predicted boxes, without RSS); the side lanes in ``exclude`` were tried already. None for a standing ego, which
    a lane-following plan does not move sideways (:func:`_creep_plan` may move it). Since mplib 0.6.22
    (exit-v0 with ``lanes_count`` 3, seeds 14715, 14918, 14919, 14931 and 16118, unseen): passing a pile of wrecks
    in the exit lane, whose widened boxes close the ego's lane beside it, the emergency stop left the ego standing
    beside the pile, where the next push or a follower that could not see it ran into it; braking into the free
    lane on the other side cleared every predicted box in all five. Since mplib 0.6.24 it also tries the gentler
    :data:`SWERVE_GENTLE_DECEL` after those (exit-v0 seed 21179 with ``lanes_count`` 3, unseen): at 10 m/s in lane 1,
    in the blind stretch of a follower (:mod:`planner._blind`) and beside a car about to be pushed off a crash in
    lane 2, the harder swerves into lane 0 stood the ego straddling the lanes, still in the follower's path, and the
    follower ran into its emergency stop; braking at 3 m/s² it reaches lane 0 and drives on. The gentler braking is
    added only below ``decels``: the rolling swerve's call (:data:`SWERVE_ROLLING_DECEL`, 1 and 0 m/s², since mplib
    0.6.26) tries its own decelerations alone.
    """
    if ctx.state.ego_lane_index is None or float(ctx.state.ego[3]) <= 0.0:
        return None
    sides = [lane for lane in ctx.state.road.network.side_lanes(ctx.state.ego_lane_index) if lane not in exclude]
    gentle = [d for d in SWERVE_GENTLE_DECEL if d < min(decels)]
    return _first_clear_braking(ctx, cfg, boxes_only, [(lane, decel) for decel in [*decels, *gentle] for lane in sides])


#: [m/s^2] the swerve's gentler braking, tried after ``emergency_decel`` and ``max_brake``: from 10 m/s these stand
#: the ego within 8.3 and 5.6 m, before the lane-following plan has taken it out of its lane; at 3 m/s² it rolls
#: 17 m and is in the side lane (exit-v0 seed 21179)
SWERVE_GENTLE_DECEL = (3.0,)

#: [m/s^2] the rolling swerve's braking: into a neighbouring lane at (nearly) the ego's speed, the last answer before
#: the fallback stop, where every stop, backing and creep would be hit (highway-fast-v0 at vehicles_density 3.5,
#: seed 26077: a car backing down the ego's lane at 12-20 m/s)
SWERVE_ROLLING_DECEL = (1.0, 0.0)


#: [m/s] top speed of the creep into a side lane (:func:`_creep_plan`); a faster ego holds its speed
CREEP_MPS = 3.0
#: [m/s] the fastest ego that creeps: braking at ``emergency_decel`` from here stops within 2.1 m, too short for the
#: lane-following plan (:data:`CENTRING_MIN_M`) to leave the lane
CREEP_FROM_MPS = 5.0
#: [m/s^2] its acceleration and braking
CREEP_ACCEL = 2.0
#: [m] the distances along the side lane it creeps before it stands, the farthest first
CREEP_DIST_M = (12.0, 8.0, 4.0)


def _to_a_stand(u0: float, dist: float, top: float, accel: float) -> list[tuple[float, float, float]]:
    """Return the constant-acceleration phases that roll ``dist`` [m] from ``u0`` ≥ 0 [m/s] and stand.

    Each phase is ``(duration [s], start speed [m/s], acceleration [m/s^2])``: up to ``top`` (or ``u0`` if faster)
    at ``accel``, on at ``top``, and braking at ``accel`` (triangular where ``top`` is not reached; where ``dist`` is
    shorter than the stopping distance, braking at once).
    """
    top = max(top, u0)
    if dist <= u0 * u0 / (2.0 * accel):
        return [(u0 / accel, u0, -accel)]
    peak = math.sqrt(accel * dist + 0.5 * u0 * u0)  # [m/s] of a triangular profile
    if peak <= top:
        return [((peak - u0) / accel, u0, accel), (peak / accel, peak, -accel)]
    cruise = dist - (2.0 * top * top - u0 * u0) / (2.0 * accel)  # [m] at top speed
    return [((top - u0) / accel, u0, accel), (cruise / top, top, 0.0), (top / accel, top, -accel)]


def _sample_phases(phases: list[tuple[float, float, float]], horizon_s: float, dt: float
                   ) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Sample constant-acceleration ``phases`` every ``dt``: times [s], speeds [m/s] and travel [m] from 0.

    At least ``horizon_s`` long, longer where the phases end later; after their end the speed is 0 and the travel
    holds.
    """
    t_end = sum(p[0] for p in phases)  # [s] standing from here on
    n = max(int(math.ceil(max(horizon_s, t_end) / dt - 1e-9)) + 1, 2)
    t: FloatArray = np.arange(n, dtype=np.float64) * dt
    v = np.zeros(n)
    s = np.zeros(n)
    t_start = s_start = 0.0
    for duration, v_start, a in phases:
        later = t >= t_start
        tau = np.minimum(t[later] - t_start, duration)
        s[later] = s_start + v_start * tau + 0.5 * a * tau * tau
        inside = later & (t < t_start + duration)
        v[inside] = v_start + a * (t[inside] - t_start)
        s_start += v_start * duration + 0.5 * a * duration * duration
        t_start += duration
    return t, v, s


def creep_profile(v0: float, dist: float, *, top: float, accel: float, horizon_s: float, dt: float
                  ) -> tuple[FloatArray, FloatArray]:
    """Return the times [s] and speeds [m/s] that roll ``dist`` [m] from ``v0`` and stand, sampled every ``dt``.

    The profile is exact in its phases (:func:`_to_a_stand`, as :func:`reverse_plan`'s): up to ``top`` at
    ``accel``, on at ``top``, and braking at ``accel`` to a stand at ``dist`` (an ego already too fast to stop
    within ``dist`` at ``accel`` brakes at once). At least ``horizon_s`` long, longer where the stand comes later.
    """
    t, v, _ = _sample_phases(_to_a_stand(max(v0, 0.0), dist, top, accel), horizon_s, dt)
    return t, np.maximum(v, 0.0, out=v)


def _creep_plan(ctx: SearchContext, cfg: PlannerConfig, boxes_only: SearchContext) -> FloatArray | None:
    """Roll from (nearly) standing into a neighbouring lane, and stand in it, where that stays clear of every box.

    For an ego at or below :data:`CREEP_FROM_MPS`, which braking moves too little to leave its lane: along each
    side lane's centre line (:func:`lane_following_plan`, which moves the ego sideways as it travels), the profile
    of :func:`creep_profile` (up to :data:`CREEP_MPS` at :data:`CREEP_ACCEL`) for each of :data:`CREEP_DIST_M`, the
    farthest that stays clear of the predicted boxes and of the followers that cannot see the ego (``boxes_only``)
    first, as the reverse escape takes its farthest clear distance. None where nothing passes.
    Since mplib 0.6.23 (exit-v0 with ``lanes_count`` 3, seed 18079, unseen): stopped in lane 1 behind two wrecks,
    the ego stood beside a pile forming in lane 2, every plan met a box for 2.6 s, and a car pushed off the pile
    hit it; rolling into the free lane 0 cleared every predicted box and, in highway-env's simulation, the push.
    In exit-v0 seed 19099 (``lanes_count`` 3, unseen) wrecks ahead in lanes 1 and 2 stopped the ego at 3.5 m/s in
    lane 2 just past the end of a road segment, where a follower on the segment before could not see it and ran
    into it; rolling 8 m into the exit lane clears it.
    """
    v0 = float(ctx.state.ego[3])
    if ctx.state.ego_lane_index is None or v0 > CREEP_FROM_MPS:
        return None
    sides = ctx.state.road.network.side_lanes(ctx.state.ego_lane_index)
    paths = [lane_path(ctx.state, cfg, lane, ctx.state.route, ctx.reach) for lane in sides]
    for dist in CREEP_DIST_M:
        profile = creep_profile(v0, dist, top=CREEP_MPS, accel=CREEP_ACCEL, horizon_s=cfg.horizon_s, dt=cfg.dt)
        for path in paths:
            plan = lane_following_plan(ctx.state, path, decel=0.0, horizon_s=float(profile[0][-1]), dt=cfg.dt,
                                       profile=profile)
            if not _plan_collides(boxes_only, cfg, plan):
                return plan
    return None


#: [m/s] an ego slower than minus this is backing away (:meth:`PrimitivePlanner.plan` then only stops or backs on)
REVERSING_MPS = 1e-3
#: [m] back distances the reverse escape tries, the farthest first (:func:`reverse_escape`)
REVERSE_BACK_M = (0.5, 1.0, 1.5, 2.0, 3.0, 4.0, 6.0, 8.0)
#: the reverse escape's box margins (``margin_long``, ``margin_lat``, ``margin_growth``) as shares of the search's,
#: tried in turn: where standing is predicted to be hit, a way back that keeps less margin beats none
REVERSE_MARGIN_SCALES = (1.0, 0.5, 0.0)
#: [m/s^2] accelerations of the reverse escape, gentlest first (capped at ``emergency_decel``)
REVERSE_ACCEL = (2.0, 4.0, 6.0)


def reverse_plan(state: WorldState, *, accel: float, back_m: float, max_speed: float, horizon_s: float,
                 dt: float) -> FloatArray:
    """Back straight away along the ego's heading by ``back_m`` and stand, at ``accel`` and up to ``max_speed``.

    Rolling forward, the ego first brakes to a stand at ``accel``, and ``back_m`` counts from there. Backing already,
    it counts from here, and a ``back_m`` shorter than its stopping distance at ``accel`` brakes at once. The speed
    profile is exact (constant-acceleration phases, sampled every ``dt``): triangular, or trapezoidal at
    ``max_speed``. The heading stays the ego's: highway-env's vehicles reverse along their heading, and the escape
    is only tried where the ego stands in its lane (:func:`reverse_escape`).

    Returns
    -------
    ndarray of shape (n, 5)
        ``[t, x, y, θ, v]`` with ``t`` from 0 [s], ``v`` < 0 while backing; ``horizon_s`` long, or longer, up to
        the stand, where the profile takes longer (so that :func:`keep_backing` can follow it to its end).
    """
    x0, y0, th0, v0 = (float(c) for c in state.ego)
    phases: list[tuple[float, float, float]] = []  # (duration [s], start speed [m/s], acceleration [m/s^2]), signed
    if v0 > 0.0:
        phases.append((v0 / accel, v0, -accel))
    # the backing, a roll to a stand mirrored: speeds and accelerations negative
    phases += [(d, -u, -a) for d, u, a in _to_a_stand(max(-v0, 0.0), back_m, max_speed, accel)]
    t, v, s = _sample_phases(phases, horizon_s, dt)  # s: [m] signed travel along the heading
    n = t.shape[0]
    return np.column_stack([t, x0 + s * math.cos(th0), y0 + s * math.sin(th0), np.full(n, th0), v])


def reverse_escape(ctx: SearchContext, cfg: PlannerConfig) -> FloatArray | None:
    """Back away from a predicted impact that no stop avoids, as far as stays clear.

    Tried only where every in-lane braking plan runs into a predicted road user's box (:func:`emergency_plan`), and
    only at walking pace (``|v| ≤ max_reverse_speed``). The typical case is a wreck of two other cars that slides at
    its crash heading into the ego standing at a junction's line (intersection-v0 seeds 192 and 16080 at
    ``spawn_probability`` 0.9): highway-env's crashed vehicles brake to a stop within ``v · 1 s``, so a few metres
    backwards clear them where standing cannot. The farthest clear distance is taken, not the shortest, because a
    wreck's slide is the least certain part of the prediction: a pile of wrecks pushes on (intersection-v0 seed 554:
    backing 0.6 m, the shortest that cleared the prediction, left the ego in the pile's way). It also takes an ego
    stopped inside a junction out of a crossing car's path (intersection-v0 seed 16305 with ``duration`` 20, unseen).

    Each plan (:func:`reverse_plan`, back distances :data:`REVERSE_BACK_M`, accelerations :data:`REVERSE_ACCEL` up to
    ``emergency_decel``, the gentlest that passes) must stay in the ego's lane and clear every predicted box. The
    followers behind the ego in its lane, whose predicted boxes do not brake for a reversing ego, are checked by the
    RSS rule for a new follower instead (:func:`_room_behind`); a follower that may not see the ego
    (:mod:`planner._blind`) and every other road user keep the box check. None where nothing passes, or where
    ``max_reverse_speed`` is 0.
    """
    state = ctx.state
    v0 = float(state.ego[3])
    if cfg.max_reverse_speed <= 0.0 or abs(v0) > cfg.max_reverse_speed:
        return None
    lane = state.road.network.get_lane(state.ego_lane_index)
    checked = replace(ctx, rss=None)
    room = _room_behind(ctx, cfg, lane)
    accels = _escape_accels(cfg)
    plans = []
    for back in sorted((b for b in REVERSE_BACK_M if b <= room), reverse=True):
        for accel in accels:
            plan = reverse_plan(state, accel=accel, back_m=back, max_speed=cfg.max_reverse_speed,
                                horizon_s=cfg.horizon_s, dt=cfg.dt)
            if not _stays_in_lane(plan, lane):
                break  # the same distance at another acceleration leaves it too
            plans.append(plan)
    return _first_clear_at_shrinking_margins(checked, cfg, plans)


#: [m] forward moves the forward escape tries, the shortest first (:func:`forward_escape`)
FORWARD_M = (0.5, 1.0, 1.5, 2.0, 3.0, 4.0)


def forward_escape(ctx: SearchContext, cfg: PlannerConfig) -> FloatArray | None:
    """Roll on a little in the ego's lane, out of a predicted impact that no stop, backing or creep avoids.

    The last answer of :func:`emergency_manoeuvre` before the fallback, and only at walking pace (``0 ≤ v ≤
    max_reverse_speed``). intersection-v0 seed 31496 at ``spawn_probability`` 0.8, unseen: two other cars crashed
    on the road out beside the ego's entry lane, and one wreck slid on towards the rear of the ego, standing 0.9 m
    before the end of its lane. Backing met the slide, and standing met its predicted box at the ego's rear corner;
    the wreck came to rest 2 cm into the ego's box. A move forward along the ego's heading, at the gentlest of
    :data:`REVERSE_ACCEL` that stops within it, clears it. The shortest move that clears every predicted box is
    taken, at the search's margins, else half of them, else none (:data:`REVERSE_MARGIN_SCALES`), and the ego's
    front may not pass the end of its lane by more than :data:`planner._junction.ENTRY_TOLERANCE_M` (a junction's
    entry, where crossing traffic does not yield), nor its centre leave the lane. Never inside a junction
    (:func:`planner._road.inside_junction`): intersection-v0 seed 5318 at ``spawn_probability`` 0.8 (unseen), where
    the ego stood on its left turn, rolled on 0.7 m along its heading into the path of a car from its own entry
    lane bound straight on, which highway-env's IDM does not let see it, and was hit. None where nothing passes.
    """
    state = ctx.state
    v0 = float(state.ego[3])
    if (cfg.max_reverse_speed <= 0.0 or v0 < 0.0 or v0 > cfg.max_reverse_speed
            or inside_junction(state.road.network, state.ego_lane_index)):
        return None
    lane = state.road.network.get_lane(state.ego_lane_index)
    s0 = float(lane_local(lane, state.ego[None, :2])[0][0])
    room = float(lane.length) + ENTRY_TOLERANCE_M - s0 - 0.5 * state.ego_length
    checked = replace(ctx, rss=None)
    x0, y0, th0, _ = (float(c) for c in state.ego)
    accels = _escape_accels(cfg)
    plans = []
    for ahead in (d for d in FORWARD_M if d <= room):
        # the gentlest acceleration that stops within the move
        accel = next((a for a in accels if ahead >= v0 * v0 / (2.0 * a)), None)
        if accel is None:
            continue
        t, v, s = _sample_phases(_to_a_stand(v0, ahead, cfg.max_reverse_speed, accel), cfg.horizon_s, cfg.dt)
        plan = np.column_stack([t, x0 + s * math.cos(th0), y0 + s * math.sin(th0), np.full(t.shape[0], th0), v])
        if _stays_in_lane(plan, lane):
            plans.append(plan)
    return _first_clear_at_shrinking_margins(checked, cfg, plans)


def _escape_accels(cfg: PlannerConfig) -> list[float]:
    """Return the accelerations [m/s²] of the reverse and forward escapes, gentlest first.

    :data:`REVERSE_ACCEL` up to ``emergency_decel``; ``emergency_decel`` alone where all of them exceed it.
    """
    return [a for a in REVERSE_ACCEL if a <= cfg.emergency_decel + 1e-9] or [cfg.emergency_decel]


def _first_clear_at_shrinking_margins(checked: SearchContext, cfg: PlannerConfig, plans: list[FloatArray]
                                      ) -> FloatArray | None:
    """Return the first of ``plans`` that clears every predicted box, at shrinking margins.

    At the search's margins, else at half of them, else at none (:data:`REVERSE_MARGIN_SCALES`): where standing is
    predicted to be hit, a way out that keeps less margin beats none. None where none clears even then.
    """
    for scale in REVERSE_MARGIN_SCALES:
        margins = cfg if scale == 1.0 else replace(cfg, margin_long=scale * cfg.margin_long,
                                                   margin_lat=scale * cfg.margin_lat,
                                                   margin_growth=scale * cfg.margin_growth)
        for plan in plans:
            if not _plan_collides(checked, margins, plan):
                return plan
    return None


def _stays_in_lane(plan: FloatArray, lane: AbstractLane) -> bool:
    """Whether every sample's centre of ``plan`` lies within ``lane`` (between its start and end, inside its edges)."""
    s, r = lane_local(lane, plan[:, 1:3])
    return bool(np.all(s >= 0.0) and np.all(s <= float(lane.length))
                and np.all(np.abs(r) <= 0.5 * float(lane.width_at(0.0))))


def _room_behind(ctx: SearchContext, cfg: PlannerConfig, lane: AbstractLane) -> float:
    """How far [m] the ego may back in its lane and leave every follower its RSS distance (inf: none behind).

    The followers are ``ctx.exempt_follower``: behind the ego in its lane, where highway-env's IDM sees it. Each at
    bumper gap ``d`` and speed ``v`` leaves ``d − v ρ − v² / (2 b) − rss_min_gap``.
    """
    idx = np.flatnonzero(ctx.exempt_follower)
    if idx.size == 0:
        return math.inf
    pred = ctx.prediction
    s_ego = float(lane_local(lane, ctx.state.ego[None, :2])[0][0])
    s_f, _ = lane_local(lane, pred.xy[idx, 0])
    v = np.maximum(pred.speed[idx], 0.0)
    gap = s_ego - s_f - 0.5 * (ctx.state.ego_length + pred.length[idx])
    rho, b = cfg.rss_follower_response_s, cfg.rss_follower_brake
    return float(np.min(gap - v * rho - v * v / (2.0 * b) - cfg.rss_min_gap))


def keep_backing(ctx: SearchContext, cfg: PlannerConfig, previous: FloatArray | None, elapsed: float) -> FloatArray:
    """While the ego backs away (:func:`reverse_escape`): go on with the escape while it stays clear, else stand.

    ``previous`` is the last plan, ``elapsed`` [s] the time since it was made. Its rest (the ego follows it exactly,
    kinematic tracking) is checked again, as :func:`reverse_escape` checks a new one. Where it fails, a new escape
    from here is tried, then the gentlest stop (:data:`REVERSE_ACCEL`) that stays clear, else a stop at
    ``emergency_decel``.
    """
    state = ctx.state
    lane = state.road.network.get_lane(state.ego_lane_index)
    checked = replace(ctx, rss=None)
    if previous is not None and previous.shape[0] > 1:
        rest = _rest_of(previous, elapsed, state, cfg)
        s0 = float(lane_local(lane, state.ego[None, :2])[0][0])
        s_end = float(lane_local(lane, rest[-1:, 1:3])[0][0])
        if (_stays_in_lane(rest, lane) and s0 - s_end <= _room_behind(ctx, cfg, lane)
                and not _plan_collides(checked, cfg, rest)):
            return rest
    escape = reverse_escape(ctx, cfg)
    if escape is not None:
        return escape
    v0 = float(state.ego[3])
    for accel in [a for a in REVERSE_ACCEL if a < cfg.emergency_decel] + [cfg.emergency_decel]:
        plan = reverse_plan(state, accel=accel, back_m=0.0, max_speed=max(-v0, 0.0), horizon_s=cfg.horizon_s,
                            dt=cfg.dt)
        if not _plan_collides(checked, cfg, plan):
            return plan
    return plan


def _rest_of(plan: FloatArray, elapsed: float, state: WorldState, cfg: PlannerConfig) -> FloatArray:
    """Return ``plan`` from ``elapsed`` [s] on, re-timed from 0 and from the ego state, at least the horizon long.

    ``plan`` is a :func:`reverse_plan` or a creep (:func:`_creep_plan`), which end standing: past its end the rest
    stands.
    """
    n = max(int(math.ceil(max(cfg.horizon_s, float(plan[-1, 0]) - elapsed) / cfg.dt - 1e-9)) + 1, 2)
    t = np.arange(n) * cfg.dt
    rest = np.column_stack([t, *(np.interp(t + elapsed, plan[:, 0], plan[:, c]) for c in range(1, 5))])
    rest[0, 1:] = state.ego
    return rest


class PrimitivePlanner:
    """Plan with a motion-primitive library by beam search (see the module docstring).

    Parameters
    ----------
    library : mplib.MotionPrimitiveLibrary
        The primitives.
    config : PlannerConfig
        Weights and limits.

    Attributes
    ----------
    info : PlanInfo
        Diagnostics of the last call.
    """

    def __init__(self, library: MotionPrimitiveLibrary, config: PlannerConfig | None = None) -> None:
        self.library = library
        self.config = config if config is not None else PlannerConfig()
        self.info = PlanInfo()
        self._last_plan: FloatArray | None = None
        self._last_time = -math.inf
        self._prims = list(library.primitives)
        self._dur_grid = self._duration_grid()
        self._dur_mid = np.array([float(g[len(g) // 2]) for g in self._dur_grid])  # [s] typical duration
        cfg = self.config
        self._head_grid = [self._goal_grid(m, 0, cfg.n_goal_heading) for m in range(len(self._prims))]
        self._speed_grid = [self._goal_grid(m, 1, cfg.n_goal_speed) for m in range(len(self._prims))]
        self._hmin = np.array([float(p.goal_min[0]) for p in self._prims])
        self._hmax = np.array([float(p.goal_max[0]) for p in self._prims])
        self._speed_grid_deep = [self._goal_grid(m, 1, cfg.n_goal_speed_deep) for m in range(len(self._prims))]
        # the same grids as (M, n) tables, and the goal ranges as columns, for the vectorised edge table
        self._head_table = np.array(self._head_grid).reshape(len(self._prims), -1)
        self._speed_table = np.array(self._speed_grid).reshape(len(self._prims), -1)
        self._speed_table_deep = np.array(self._speed_grid_deep).reshape(len(self._prims), -1)
        self._slo = np.array([float(p.goal_min[1]) for p in self._prims])
        self._shi = np.array([float(p.goal_max[1]) for p in self._prims])
        # log_prior_speed(m, v) = c_m - 0.5 ((v - mu_m) / sd_m)^2: recover c, mu, sd from three speeds once
        lp = np.stack([np.asarray(library.log_prior_speed(np.arange(len(self._prims)), v), dtype=np.float64)
                       for v in (0.0, 1.0, 2.0)])
        curv = lp[0] - 2.0 * lp[1] + lp[2]  # = -1 / sd^2
        self._lp_a = -0.5 * curv  # logp(v) = lp0 + b v - a v^2
        self._lp_b = lp[1] - lp[0] + self._lp_a
        self._lp_c = lp[0]
        n_cache = int(round(max(float(g[-1]) for g in self._dur_grid) / cfg.dt)) + 1
        self._rollouts = RolloutCache(library, self._dur_grid, cfg.dt, n_cache)
        self._rss_base = RSSParams.from_config(cfg) if cfg.rss else None
        self._rss: RSSParams | None = self._rss_base
        warm_up_kernels()

    # -- grids --------------------------------------------------------------------------------
    def _duration_grid(self) -> list[FloatArray]:
        """Per primitive: durations on the dt grid, spanning mean ± std within the training range."""
        cfg = self.config
        dt = cfg.dt
        grids = []
        for p in self._prims:
            lo = max(float(p.duration_min), float(p.duration_mean) - float(p.duration_std), cfg.min_edge_s)
            hi = min(float(p.duration_max), float(p.duration_mean) + float(p.duration_std), cfg.max_edge_s)
            if hi < lo:  # training range outside [min_edge_s, max_edge_s]: use its nearest end
                lo = hi = min(max(float(p.duration_mean), float(p.duration_min)), float(p.duration_max))
            g = np.linspace(lo, hi, cfg.n_duration) if cfg.n_duration > 1 else np.array([0.5 * (lo + hi)])
            grids.append(np.unique(np.maximum(np.round(g / dt), 2) * dt))
        return grids

    def _deep_duration(self, m: int, remaining: float) -> FloatArray:
        """Return the shortest grid duration of primitive m that reaches the horizon (else its longest)."""
        g = self._dur_grid[m]
        ok = g[g >= remaining - 1e-9]
        return ok[:1] if ok.size else g[-1:]

    def _goal_grid(self, m: int, dim: int, n: int) -> FloatArray:
        """Grid of goal component ``dim`` of primitive ``m``: mean ± std within [goal_min, goal_max]."""
        p = self._prims[m]
        lo = max(float(p.goal_min[dim]), float(p.goal_mean[dim]) - float(p.goal_std[dim]))
        hi = min(float(p.goal_max[dim]), float(p.goal_mean[dim]) + float(p.goal_std[dim]))
        if hi < lo:
            lo = hi = float(np.clip(p.goal_mean[dim], p.goal_min[dim], p.goal_max[dim]))
        return np.linspace(lo, hi, n) if n > 1 else np.array([0.5 * (lo + hi)])

    def reset(self) -> None:
        """Forget the previous plan (call at the start of an episode)."""
        self._last_plan = None
        self._last_time = -math.inf

    # -- public -------------------------------------------------------------------------------
    def plan(self, state: WorldState) -> FloatArray:
        """Plan a trajectory from the current state.

        Parameters
        ----------
        state : WorldState
            The snapshot.

        Returns
        -------
        ndarray of shape (n, 5)
            ``[t, x, y, θ, v]``, ``t`` relative to now from 0 [s]; starts at the ego state.
        """
        cfg = self.config
        state.validate()
        if state.time < self._last_time:
            self.reset()
        t_max = cfg.horizon_s + max(float(g[-1]) for g in self._dur_grid) + cfg.dt
        ctx = build_context(state, cfg, t_max)
        self._rss = ctx.rss
        rest = None
        if self.info.creep and self._last_plan is not None and float(state.ego[3]) > 0.0:
            rest = _rest_of(self._last_plan, state.time - self._last_time, state, cfg)
        if float(state.ego[3]) < -REVERSING_MPS:  # backing away (reverse_escape): go on while that stays clear
            traj = keep_backing(ctx, cfg, self._last_plan, state.time - self._last_time)
            info = PlanInfo(emergency=True, reverse=True)
        elif rest is not None and not _plan_collides(replace(ctx, rss=None), cfg, rest):
            # creeping into a neighbouring lane (_creep_plan): go on to its stand while that stays clear. Where the
            # search took over halfway, it steered the ego back towards its old lane and the follower there (exit-v0
            # seed 19099 with lanes_count 3, unseen)
            traj, info = rest, PlanInfo(emergency=True, creep=True)
        else:
            traj, info = self._decide(state, ctx, t_max)
        self.info = info
        self._last_plan = traj
        self._last_time = state.time
        return traj

    def _decide(self, state: WorldState, ctx: SearchContext, t_max: float) -> tuple[FloatArray, PlanInfo]:
        """Plan a decision while not backing: search, junction go, fallbacks, else the emergency plan."""
        cfg = self.config
        yd0 = self._initial_rates(state)
        info = PlanInfo()
        traj = self._search(ctx, yd0, info)
        traj = self._junction_go(ctx, traj, info)
        traj, info = self._fallbacks(ctx, traj, yd0, info)
        if traj is None and ctx.lane_changes:
            # neither a plan nor braking in lane clears both the road users and the lane changes MOBIL may start:
            # plan for the road users as they drive, rather than brake hard for a lane change that may not come
            # (highway-fast-v0 at vehicles_density 1.5, seed 28: a car beside and just behind the ego at 30 m/s,
            # whose lane change into the ego's lane did come, behind it; every plan and every braking met its
            # predicted box, and the emergency stop braked at 9 m/s² for nothing). Except the lane changes ahead of
            # the ego that MOBIL decides before the ego plans again (its timer says when): those are as certain as
            # the rest, and braking is the ego's answer to them (merge-v0 with AggressiveVehicle traffic, seed 13704,
            # unseen: a car 4.8 m ahead in the next lane and 4.8 m/s slower, its decision due, cut in; the ego,
            # planning as if it stayed, drove on into it). A car behind that cuts in is its follower's to answer
            ctx = build_context(state, cfg, t_max, imminent_lane_changes=True)
            self._rss = ctx.rss
            info = PlanInfo()
            traj = self._search(ctx, yd0, info)
            traj = self._junction_go(ctx, traj, info)
            traj, info = self._fallbacks(ctx, traj, yd0, info)
        if traj is None:  # nothing passes the checks: emergency braking in lane (or swerving, creeping, backing)
            info.emergency = True
            traj, kind = emergency_manoeuvre(ctx, cfg)
            info.reverse = kind == "reverse"
            info.creep = kind == "creep"
            info.forward = kind == "forward"
        return traj, info

    # -- internals ------------------------------------------------------------------------------
    def _fallbacks(self, ctx: SearchContext, traj: FloatArray | None, yd0: FloatArray, info: PlanInfo
                   ) -> tuple[FloatArray | None, PlanInfo]:
        """Where the search found no plan: braking in lane, then at a junction any edge off the route's lane."""
        if traj is None:  # no edge passes: the gentlest in-lane braking that passes the checks
            traj = self._braking_plan(ctx)
            info.braking = traj is not None
        if traj is None and ctx.gate is not None and ctx.state.route:
            # at a junction, neither an edge along the route nor braking in lane passes: any edge that does
            # (off the route's lane) beats standing in the crossing (intersection-v0 seed 85, unseen: the ego
            # stopped inside the junction, in the path of a straight-on follower whose lane had branched off)
            info = PlanInfo()
            traj = self._search(replace(ctx, keep_route=False), yd0, info)
            self._ctx = ctx
        return traj, info

    def _junction_go(self, ctx: SearchContext, traj: FloatArray | None, info: PlanInfo) -> FloatArray | None:
        """Drive through an open junction gate on the reference path if the search dawdles.

        Once the gap is accepted the ego must clear the junction briskly: a beam-search plan that slows
        down in front of or inside the junction (its primitives from standstill cannot follow a tight turn
        at speed, and a stop is always collision-free against constant-speed predictions) leaves it
        standing in the crossing traffic's path. The candidate is the gate's go profile (accelerate at
        ``junction_accel`` up to the reference speed, on the path's centre line), checked in
        :func:`build_context` with the search's collision test; it replaces the search plan when that
        travels less far within the horizon.
        """
        def leaves_road(plan: FloatArray) -> bool:
            return ctx.closest_rule and not self._stays_on_closest(plan[None], None)[0]

        go = ctx.go_plan
        if go is not None and leaves_road(go):
            # the candidate leaves the road as highway-env judges it: the curve candidate (roundabout seed 44), and
            # at a junction the go plan from off its route's lane (intersection-v0 seed 3526, unseen: standing on
            # the straight lane after the off-route fallback, it steered back towards the turn's arc off the road)
            go = None
        if go is None and ctx.way_out is not None and not leaves_road(ctx.way_out):
            # off the route's lane inside the junction: leave it along the ego's own lane rather than stand in it
            # (3526 again, once plans no longer slide a standing ego sideways: it stood there for the last 5 s)
            go = ctx.way_out
        if go is None:
            return traj
        if traj is not None:
            k = min(go.shape[0], traj.shape[0]) - 1
            d_go = float(np.sum(np.hypot(*np.diff(go[: k + 1, 1:3], axis=0).T)))
            d_plan = float(np.sum(np.hypot(*np.diff(traj[: k + 1, 1:3], axis=0).T)))
            # at a junction the gate's gap holds for the go profile's timing: a short search plan that ends
            # slower falls behind it after its end (intersection-v0 seed 2758, unseen: it crept into the crossing)
            slower = ctx.gate is not None and float(traj[k, 4]) < float(go[k, 4]) - 1.0
            if d_plan >= d_go - 1.0 and not slower:
                return traj
        info.junction_go = True
        info.way_out = go is ctx.way_out
        return go

    def _initial_rates(self, state: WorldState) -> FloatArray:
        """Heading rate and acceleration of the previous plan now, for continuity [rad/s, m/s²]."""
        plan = self._last_plan
        if plan is None or plan.shape[0] < 3:
            return np.zeros(2)
        t = state.time - self._last_time
        if t > plan[-1, 0]:
            return np.zeros(2)
        w = np.gradient(plan[:, 3], plan[:, 0])
        a = np.gradient(plan[:, 4], plan[:, 0])
        return np.array([np.interp(t, plan[:, 0], w), np.interp(t, plan[:, 0], a)])

    def _search(self, ctx: SearchContext, yd0: FloatArray, info: PlanInfo) -> FloatArray | None:
        cfg = self.config
        self._ctx = ctx
        st = ctx.state
        x, y, th, v = (float(c) for c in st.ego)
        s_root, _ = ctx.path.project(st.ego[None, :2])
        root_lane = self._nearest_lane(np.array([[x, y]]), np.array([th]))[0][0]
        ctx.closest_rule = bool(self._on_closest(np.array([[x, y]]), np.array([th]))[0])
        # node table (struct of lists): state, rates, time index, cost, parent, edge
        nodes: dict[str, list] = {"x": [x], "y": [y], "th": [th], "v": [v], "w": [float(yd0[0])],
                                  "a": [float(yd0[1])], "k": [0], "cost": [0.0], "parent": [-1],
                                  "s": [float(s_root[0])], "lane": [int(root_lane)], "edge": [None], "depth": [0]}
        frontier = [0]
        leaves: list[tuple[float, int]] = []
        horizon_k = int(round(cfg.horizon_s / cfg.dt))
        expansions = 0
        for depth in range(cfg.max_depth):
            if not frontier:
                break
            children = self._expand(ctx, nodes, frontier, depth, info)
            expansions += len(frontier)
            if depth == 0 and not children:
                info.expansions = expansions
                return None
            complete: list[int] = []
            open_: list[int] = []
            for ci in children:
                (complete if nodes["k"][ci] >= horizon_k else open_).append(ci)
            for ci in complete:
                leaves.append((nodes["cost"][ci], ci))
            last_level = depth == cfg.max_depth - 1 or expansions >= cfg.max_expansions
            if last_level:
                for ci in open_:
                    k = max(nodes["k"][ci], 1)
                    leaves.append((nodes["cost"][ci] * horizon_k / k, ci))
                break
            budget = min(cfg.beam_width, cfg.max_expansions - expansions)
            frontier = self._select(nodes, open_, budget, horizon_k)
            if len(frontier) < len(open_):  # unexpanded open nodes are leaves too (charged to the horizon)
                kept = set(frontier)
                for ci in open_:
                    if ci not in kept:
                        k = max(nodes["k"][ci], 1)
                        leaves.append((nodes["cost"][ci] * horizon_k / k, ci))
        info.expansions = expansions
        if ctx.contraflow.any():
            # a lane shared with oncoming traffic is for overtaking only: a plan that enters it must be back out
            # by the horizon. Overtakes begun on a 4 s look at oncoming traffic could not always be finished, and
            # the ego, unable to cut back in behind the car it was passing, stopped in the oncoming lane nose to
            # nose with an oncoming car that had stopped for it (two-way-v0: 10 of seeds 1000-1011, 16-19 s each).
            # Once in it, a plan that gets out is preferred, and one that stays is still better than stopping
            outside = [(c, i) for c, i in leaves if nodes["lane"][i] < 0 or not ctx.contraflow[nodes["lane"][i]]]
            inside_now = root_lane >= 0 and bool(ctx.contraflow[root_lane])
            leaves = outside if outside or not inside_now else leaves
        if not leaves:
            return None
        # a plan that is verified (collision-free, feasible, on the road) up to the horizon beats any
        # shorter one, whatever its extrapolated cost: the shorter one hides what comes after its end
        complete_leaves = [(c, i) for c, i in leaves if nodes["k"][i] >= horizon_k]
        # a follower that loses sight of the ego where the plan takes it (planner._blind) is checked on whole plans
        # only: its IDM depends on the ego's motion from the decision on. The next cheapest leaf takes over
        for q, (cost, leaf) in enumerate(sorted(complete_leaves or leaves)):
            if q:
                info.sequence = []
            best_cost = cost
            plan = self._reconstruct(nodes, leaf, info)
            blind = blind_threat(ctx.blind, plan, (0.5 * st.ego_length, 0.5 * st.ego_width))
            if not blind:
                break
        if blind or (not complete_leaves and _plan_collides(ctx, cfg, _with_hard_stop(plan, horizon_k, cfg))):
            # nothing verified to the horizon, and not even a hard stop after the best short plan is safe
            # (typically closing fast on a slow leader with the neighbour lanes taken): brake in lane now,
            # as gently as passes the check, rather than execute a plan without a continuation
            brake = self._braking_plan(ctx)
            info.sequence = []
            if brake is not None:
                info.braking = True
                return brake
            return None  # the caller's fallback: the strongest in-lane braking of the vehicle model
        info.cost = float(best_cost)
        return plan

    def _braking_plan(self, ctx: SearchContext) -> FloatArray | None:
        return braking_plan(ctx, self.config)

    def _select(self, nodes: dict[str, list], candidates: list[int], budget: int, horizon_k: int) -> list[int]:
        """Best nodes by cost rate, one per (lane, speed bin) first, then the rest by cost."""
        if budget <= 0 or not candidates:
            return []
        score = {ci: nodes["cost"][ci] / max(nodes["k"][ci], 1) for ci in candidates}
        ordered = sorted(candidates, key=lambda ci: score[ci])
        chosen: list[int] = []
        seen: set[tuple[int, int]] = set()
        for ci in ordered:
            key = (nodes["lane"][ci], int(round(nodes["v"][ci] / 2.0)))
            if key not in seen:
                seen.add(key)
                chosen.append(ci)
                if len(chosen) == budget:
                    return chosen
        for ci in ordered:
            if ci not in chosen:
                chosen.append(ci)
                if len(chosen) == budget:
                    break
        return chosen

    def _nearest_lane(self, xy: FloatArray, theta: FloatArray) -> tuple[IntArray, FloatArray, FloatArray,
                                                                           NDArray[np.bool_]]:
        """Nearest lane of each point (by |r| + heading error), its offset and heading error, on-road flag.

        Parameters
        ----------
        xy : ndarray of shape (P, 2)
        theta : ndarray of shape (P,)

        Returns
        -------
        lane : int array (P,) index into the context lanes (-1 if none)
        r : (P,) lateral offset to that lane's centre [m]
        herr : (P,) heading error to that lane [rad]
        on_road : bool (P,) centre within some lane
        """
        ctx = self._ctx
        if ctx.lane_geometry is not None:  # straight and circular lanes only: the compiled form
            return nearest_lane(np.ascontiguousarray(xy, dtype=np.float64),
                                np.ascontiguousarray(theta, dtype=np.float64), ctx.lane_geometry, ctx.lane_boxes,
                                float(self.config.offroad_margin), float(AbstractLane.VEHICLE_LENGTH))
        p = xy.shape[0]
        best = np.full(p, np.inf)
        lane_id = np.full(p, -1, dtype=np.intp)
        r_best = np.zeros(p)
        h_best = np.zeros(p)
        on_road = np.zeros(p, dtype=bool)
        margin = self.config.offroad_margin
        box = ctx.lane_boxes  # (L, 4): xmin, ymin, xmax, ymax, inflated
        inside_box = ((xy[None, :, 0] >= box[:, 0:1]) & (xy[None, :, 0] <= box[:, 2:3])
                      & (xy[None, :, 1] >= box[:, 1:2]) & (xy[None, :, 1] <= box[:, 3:4]))  # (L, P)
        for j, (_, lane) in enumerate(ctx.lanes):
            sel = np.flatnonzero(inside_box[j])
            if sel.size == 0:
                continue
            s, r = lane_local(lane, xy[sel])
            length = float(lane.length)  # type: ignore[attr-defined]
            width = float(lane.width_at(0.0))  # type: ignore[attr-defined]
            inside = (s >= -lane.VEHICLE_LENGTH) & (s < length + lane.VEHICLE_LENGTH)  # type: ignore[attr-defined]
            on_road[sel] |= inside & (np.abs(r) <= width / 2 + margin)
            herr = wrap_angle(theta[sel] - lane_heading(lane, np.minimum(np.maximum(s, 0.0), length)))
            score = np.where(inside, np.abs(r) + 5.0 * np.abs(herr), np.inf)
            better = score < best[sel]
            upd = sel[better]
            best[upd] = score[better]
            lane_id[upd] = j
            r_best[upd] = r[better]
            h_best[upd] = herr[better]
        return lane_id, r_best, h_best, on_road

    def _on_closest(self, xy: FloatArray, theta: FloatArray) -> NDArray[np.bool_]:
        """highway-env's own road rule (``Vehicle.on_road``) at each point.

        The centre must lie within the lane closest by ``AbstractLane.distance_with_heading``, ``offroad_margin``
        tolerated.
        """
        ctx = self._ctx
        margin = self.config.offroad_margin
        if ctx.lane_geometry is not None:  # straight, sine and circular lanes only: the compiled form
            return on_closest_lane(np.ascontiguousarray(xy, dtype=np.float64),
                                   np.ascontiguousarray(theta, dtype=np.float64), ctx.lane_geometry, ctx.lane_boxes,
                                   float(margin), float(AbstractLane.VEHICLE_LENGTH))
        best_hw = np.full(xy.shape[0], np.inf)
        on_closest = np.zeros(xy.shape[0], dtype=bool)
        for _, lane in ctx.lanes:  # every lane, as highway-env compares them
            s, r = lane_local(lane, xy)
            length = float(lane.length)  # type: ignore[attr-defined]
            head = _heading_at(lane, s)
            hw = np.abs(r) + np.maximum(s - length, 0.0) + np.maximum(-s, 0.0) + np.abs(wrap_angle(theta - head))
            closer = hw < best_hw
            best_hw[closer] = hw[closer]
            on_closest[closer] = ((s >= -lane.VEHICLE_LENGTH) & (s < length + lane.VEHICLE_LENGTH)  # type: ignore[attr-defined]
                                  & (np.abs(r) <= float(lane.width_at(0.0)) / 2 + margin))[closer]  # type: ignore[attr-defined]
        return on_closest

    def _stays_on_closest(self, traj: FloatArray, valid: NDArray[np.bool_] | None) -> NDArray[np.bool_]:
        """Whether each trajectory (B, n, 5) stays on the road as highway-env judges it, sample 0 excepted.

        The check runs at :data:`CLOSEST_RULE_SUBSTEPS` points per step, linearly interpolated as
        :class:`sim.TrajectoryVehicle` follows a plan; ``valid`` (B, n) masks samples past an edge's end.
        """
        b, n = traj.shape[:2]
        m = CLOSEST_RULE_SUBSTEPS
        ctx = self._ctx
        if ctx.lane_geometry is not None:  # the compiled form, which stops at each trajectory's first failure
            n_valid = np.full(b, n, dtype=np.intp) if valid is None else valid.sum(axis=1).astype(np.intp)
            return stays_on_closest(np.ascontiguousarray(traj, dtype=np.float64), n_valid, m, ctx.lane_geometry,
                                    ctx.lane_boxes, float(self.config.offroad_margin),
                                    float(AbstractLane.VEHICLE_LENGTH))
        frac = np.arange(1, m + 1) / m  # (m,): the last is the next sample itself
        a, c = traj[:, :-1, 1:4], traj[:, 1:, 1:4]  # (B, n-1, 3) [x, y, θ]
        pts = a[:, :, None, :] + frac[None, None, :, None] * (c - a)[:, :, None, :]  # (B, n-1, m, 3)
        ok = self._on_closest(pts[..., :2].reshape(-1, 2), pts[..., 2].reshape(-1)).reshape(b, n - 1, m)
        if valid is not None:
            ok |= ~valid[:, 1:, None]
        return np.all(ok, axis=(1, 2))

    def _expand(self, ctx: SearchContext, nodes: dict[str, list], parents: list[int], depth: int,
                info: PlanInfo) -> list[int]:
        """Expand nodes in one batched rollout; append the surviving children; return their ids."""
        cfg = self.config
        dt = cfg.dt
        index, goal, dur, par, neg_logp = self._edges(ctx, nodes, parents, depth)
        b = index.shape[0]
        info.edges += b
        px = np.array(nodes["x"])[par]
        py = np.array(nodes["y"])[par]
        pth = np.array(nodes["th"])[par]
        pv = np.array(nodes["v"])[par]
        pyd = np.column_stack([np.array(nodes["w"])[par], np.array(nodes["a"])[par]])
        pk = np.array(nodes["k"])[par]
        n_steps = int(round(float(dur.max()) / dt)) + 1
        traj, yd = self._rollouts.rollout_kinematic(index, goal, dur, pyd, n_steps, px, py, pth, pv)
        n_valid = np.round(dur / dt).astype(np.intp) + 1
        j = np.arange(n_steps)
        valid = j[None, :] < n_valid[:, None]
        last = n_valid - 1
        rows = np.arange(b)
        k_index = np.minimum(pk[:, None] + j[None, :], ctx.prediction.times.shape[0] - 1)
        horizon_k = int(round(cfg.horizon_s / dt))
        in_h = valid & (k_index <= horizon_k)
        # --- hard constraints -----------------------------------------------------------------
        feasible, jerk2, lat2, _ = kinematic_terms(traj, yd, in_h | valid, dt, max_lat_acc=cfg.max_lat_acc,
                                                   max_curvature=cfg.max_curvature, max_accel=cfg.max_accel,
                                                   max_brake=cfg.emergency_decel)
        # on-road check every third sample (0.3 s: lateral motion is slow against a lane's half width) plus
        # each edge's end below
        cols = _road_check_columns(n_steps)
        pts = traj[:, cols, 1:3].reshape(-1, 2)
        ths = traj[:, cols, 3].reshape(-1)
        _, _, _, on_road = self._nearest_lane(pts, ths)
        on_road = on_road.reshape(b, cols.shape[0]) | ~valid[:, cols]
        keep = feasible & np.all(on_road, axis=1)
        end_xy = traj[rows, last, 1:3]
        end_th = traj[rows, last, 3]
        lane_end, r_end, h_end, end_on_road = self._nearest_lane(end_xy, end_th)
        keep &= end_on_road
        if ctx.closest_rule:  # and on the road as highway-env judges it, between the samples too
            alive = np.flatnonzero(keep)
            if alive.size:
                keep[alive] = self._stays_on_closest(traj[alive], valid[alive])
        if ctx.lane_gap.any():  # no crossing of a strip of non-road between two lanes (planner._road.lane_gaps)
            keep &= ~_crosses_strips(ctx, traj[:, cols, 1:3], valid[:, cols], end_xy)
        # the interaction check (the costliest step) computes only the edges that passed the checks above; its
        # road-user pre-filter still sees them all, so the survivors get the results of a check of every edge
        live = np.flatnonzero(keep)
        if live.size == 0:
            return []
        pred = ctx.prediction
        exempt = self._exempt(ctx, traj[live], par[live], live.size, n_steps)
        collides, ttc_live, _ = interaction_terms(
            traj, valid, k_index, pred.xy, pred.heading, pred.speed,
            np.column_stack([pred.length, pred.width]) / 2.0, np.array([ctx.state.ego_length,
                                                                      ctx.state.ego_width]) / 2.0,
            exempt, margin_long=cfg.margin_long, margin_lat=cfg.margin_lat, margin_growth=cfg.margin_growth,
            dt=dt, ttc_margin_s=cfg.ttc_margin_s, headway_s=cfg.headway_s, pred_speed_t=pred.speed_t,
            pred_crashed=pred.crashed, rss=self._rss, rss_allow=ctx.rss_allow, rows=live, pred_frame=pred.frame,
            margin_pass=cfg.margin_pass)
        keep[live[collides]] = False
        if not np.any(keep):
            return []
        ttc_cost = np.zeros(b)
        ttc_cost[live] = ttc_live
        # --- costs ------------------------------------------------------------------------------
        vel = traj[..., 4]
        s_par = np.array(nodes["s"])[par]
        travelled = np.concatenate([np.zeros((b, 1)), np.cumsum(0.5 * (vel[:, 1:] + vel[:, :-1]) * dt, axis=1)],
                                   axis=1)
        s_t = s_par[:, None] + travelled
        if math.isfinite(ctx.stop_s):  # closed junction gate: stay behind the stop line
            keep &= ~np.any(valid & (s_t > ctx.stop_s), axis=1)
            # and ends where the ego can still stop behind it: no continuation brakes harder, so only dead ends go.
            # A one-edge plan, its children having failed, ended 0.5 m short of the line at 9.6 m/s; at the next
            # decision the ego was committed, stopped inside and was rear-ended (intersection-v0 seed 6228 at
            # spawn_probability 0.8, unseen)
            v_last = vel[rows, last]
            keep &= s_t[rows, last] + v_last**2 / (2.0 * cfg.emergency_decel) <= ctx.stop_s
            if not np.any(keep):
                return []
        v_ref_t = ctx.path.speed_at(s_t)
        w_in = np.where(in_h, 1.0, 0.0)
        speed_cost = np.sum(w_in * (vel - v_ref_t) ** 2, axis=1) * dt
        s_end_proj, lat_end = ctx.path.project(end_xy)
        # progress along the path within the horizon: reference distance minus achieved distance
        k_end = np.minimum(pk + last, horizon_k)
        frac = np.clip((k_end - pk) / np.maximum(last, 1), 0.0, 1.0)
        progress_deficit = np.sum(w_in * v_ref_t, axis=1) * dt - frac * (s_end_proj - s_par)
        lane_cost = cfg.w_lane_center * r_end**2 + cfg.w_lane_heading * h_end**2
        if ctx.route_path is not None and ctx.route_path is not ctx.path:
            lat_end = ctx.route_path.project(end_xy)[1]
        route_cost = cfg.w_route * lat_end**2 if ctx.state.route else np.zeros(b)
        if ctx.gate is not None and ctx.state.route and ctx.keep_route:
            # at a regulated junction the route decides the branch: an edge that ends off the route's lane (straight
            # on where the route turns) is rejected like a colliding one. When every turning edge collided, the
            # search took the straight lane and left the route inside the junction (intersection-v0 seed 211 at
            # spawn_probability 0.9, unseen: it then stopped in the crossing and a left-turner crept into it)
            half = 0.5 * float(ctx.state.road.network.get_lane(ctx.path.lane_indices[0]).width_at(0.0))
            keep &= np.abs(lat_end) <= half
        lane_change = (lane_end != np.array(nodes["lane"])[par]) & (lane_end >= 0)
        cost = (cfg.w_progress * progress_deficit + cfg.w_speed * speed_cost
                + cfg.w_jerk * jerk2 * frac + cfg.w_lat_acc * lat2 * frac
                + lane_cost + route_cost + cfg.w_ttc * ttc_cost + cfg.w_prior * neg_logp
                + cfg.w_lane_change * lane_change)
        cost = cost + np.array(nodes["cost"])[par]
        out: list[int] = []
        base = len(nodes["x"])
        sel = np.flatnonzero(keep & np.isfinite(cost))
        end = traj[sel, last[sel]]
        end_yd = yd[sel, last[sel]]
        # bulk appends: per-child Python bookkeeping was a measurable share of the planning time
        nodes["x"].extend(end[:, 1].tolist())
        nodes["y"].extend(end[:, 2].tolist())
        nodes["th"].extend(end[:, 3].tolist())
        nodes["v"].extend(end[:, 4].tolist())
        nodes["w"].extend(end_yd[:, 0].tolist())
        nodes["a"].extend(np.where(end[:, 4] > 0, end_yd[:, 1], 0.0).tolist())
        nodes["k"].extend((pk[sel] + last[sel]).tolist())
        nodes["cost"].extend(cost[sel].tolist())
        nodes["parent"].extend(par[sel].tolist())
        nodes["s"].extend(s_end_proj[sel].tolist())
        nodes["lane"].extend(lane_end[sel].tolist())
        last_l = last[sel].tolist()
        nodes["edge"].extend(zip([traj[e, : n_e + 1] for e, n_e in zip(sel.tolist(), last_l, strict=True)],
                                 index[sel].tolist(), goal[sel, 0].tolist(), goal[sel, 1].tolist(),
                                 dur[sel].tolist(), strict=True))
        nodes["depth"].extend([depth + 1] * sel.shape[0])
        out.extend(range(base, base + sel.shape[0]))
        return out

    def _heading_targets(self, ctx: SearchContext, nodes: dict[str, list], pi: int, durs: FloatArray,
                         side_lanes: bool) -> FloatArray:
        """Road-relative heading goals Δθ of a node for each duration T [rad].

        For each T: the heading of the reference path where the ego will be after T (route following),
        and for the nearest lane (and, if ``side_lanes``, its neighbours on the same road) the heading
        that lines the ego up with that lane after T, tilted by ``Δy / (v T)`` towards its centre line
        (``Δy`` the lateral distance to it), which a following lane-aligned edge of similar duration
        turns back — a lane change in two primitives, a lane-centring correction for the ego's own lane.
        Returns an array of shape (len(durs), n_targets): row q holds the goals of duration ``durs[q]``.
        """
        v = max(float(nodes["v"][pi]), 1.0)
        th = float(nodes["th"][pi])
        xy = np.array([nodes["x"][pi], nodes["y"][pi]])
        s_end = float(nodes["s"][pi]) + v * durs
        out = [wrap_angle(ctx.path.heading_at(s_end) - th)]
        lane_j = nodes["lane"][pi]
        if lane_j >= 0:
            index = ctx.lanes[lane_j][0]
            indices = [index]
            if side_lanes:
                indices += ctx.state.road.network.side_lanes(index)
            normal = np.array([-np.sin(th), np.cos(th)])
            for li in indices:
                lane = ctx.state.road.network.get_lane(li)
                if type(lane) is StraightLane:  # lane_local / lane_heading / lane_position, inlined
                    s_q = float((xy - lane.start) @ lane.direction) + v * durs
                    h_l = np.full(durs.shape[0], _wrap(float(lane.heading) - th))
                    centre = lane.start + s_q[:, None] * lane.direction
                else:
                    s_q = float(lane_local(lane, xy)[0]) + v * durs
                    h_l = wrap_angle(lane_heading(lane, s_q) - th)
                    centre = lane_position(lane, s_q, 0.0)  # (D, 2)
                dy = (centre - xy) @ normal
                out.append(h_l)
                out.append(h_l + np.minimum(np.maximum(dy / (v * durs), -0.2), 0.2))
        return np.stack(out, axis=1)  # (D, n_targets)

    def _edges(self, ctx: SearchContext, nodes: dict[str, list], parents: list[int], depth: int
               ) -> tuple[IntArray, FloatArray, FloatArray, IntArray, FloatArray]:
        """All (parent, primitive, goal, duration) combinations of one expansion, deduplicated.

        Returns primitive index (B,), goal (B, 2), duration (B,), parent node (B,), −log-prior (B,).
        """
        cfg = self.config
        root = depth == 0
        n_prim = cfg.max_primitives if root else cfg.max_primitives_deep
        rows: list[FloatArray] = []
        for pi in parents:
            v = max(float(nodes["v"][pi]), 0.0)
            logp = self._lp_c + self._lp_b * v - self._lp_a * v * v  # library.log_prior_speed(all_m, v)
            # applicability: the prior at this speed, and whether the primitive's heading range can follow
            # the road over its typical duration (a left-turn primitive in a left curve)
            s_mid = float(nodes["s"][pi]) + v * self._dur_mid
            need = wrap_angle(ctx.path.heading_at(s_mid) - float(nodes["th"][pi]))
            outside = np.maximum(self._hmin - need, 0.0) + np.maximum(need - self._hmax, 0.0)
            order = np.argsort(-(logp - 50.0 * outside), kind="stable")[:n_prim]
            remaining = cfg.horizon_s - float(nodes["k"][pi]) * cfg.dt
            # every (primitive, duration) pair of this node, in the order of ``order``, then of each grid
            grids = [self._dur_grid[m] if root else self._deep_duration(m, remaining) for m in order.tolist()]
            pair_t = np.concatenate(grids)
            pair_m = np.repeat(order, [g.shape[0] for g in grids])
            all_durs = np.unique(pair_t)
            q = np.searchsorted(all_durs, pair_t)
            targets = self._heading_targets(ctx, nodes, pi, all_durs, side_lanes=root) \
                if cfg.lane_aligned_goals else np.zeros((all_durs.shape[0], 0))
            v_ref = (ctx.path.speed_at(float(nodes["s"][pi]) + v * all_durs) - v)[q]  # (P,)
            n_pairs = pair_t.shape[0]
            # (np.minimum(np.maximum(...)) is np.clip without its per-call overhead, which showed in the profile)
            base_h = self._head_table[pair_m] if root else np.zeros((n_pairs, 0))
            heads = np.minimum(np.maximum(np.concatenate([base_h, targets[q]], axis=1),
                                          self._hmin[pair_m, None]), self._hmax[pair_m, None])
            base_s = (self._speed_table if root else self._speed_table_deep)[pair_m]
            speeds = np.maximum(np.concatenate([base_s, v_ref[:, None]], axis=1), -v)
            if cfg.cap_speed_goals:  # no grid goal above the reference speed (lane limit)
                speeds = np.minimum(speeds, np.maximum(v_ref, 0.0)[:, None])
            speeds = np.minimum(np.maximum(speeds, self._slo[pair_m, None]), self._shi[pair_m, None])
            n_h, n_s = heads.shape[1], speeds.shape[1]
            block = np.empty((n_pairs, n_h, n_s, 6))  # the (heading, speed) grid of each pair, heading-major
            block[..., 0] = pi
            block[..., 1] = pair_m[:, None, None]
            block[..., 2] = pair_t[:, None, None]
            block[..., 3] = heads[:, :, None]
            block[..., 4] = speeds[:, None, :]
            block[..., 5] = -logp[pair_m][:, None, None]
            rows.append(block.reshape(-1, 6))
        table = np.concatenate(rows)
        key = np.round(table[:, :5] * np.array([1, 1, 100, 1e3, 1e2])).astype(np.int64)
        key -= key.min(axis=0)
        bits = [int(c).bit_length() for c in key.max(axis=0)]
        if sum(bits) <= 62:  # pack the columns into one int64: 1-D unique is ~20x faster than axis=0
            packed = np.zeros(key.shape[0], dtype=np.int64)
            for col, nb in enumerate(bits):
                packed = (packed << nb) | key[:, col]
            _, first = np.unique(packed, return_index=True)
        else:
            _, first = np.unique(key, axis=0, return_index=True)
        table = table[np.sort(first)]
        return (table[:, 1].astype(np.intp), table[:, 3:5].copy(), table[:, 2].copy(),
                table[:, 0].astype(np.intp), table[:, 5].copy())

    def _exempt(self, ctx: SearchContext, traj: FloatArray, par: IntArray, b: int, n_steps: int
                ) -> NDArray[np.bool_]:
        """Pairs (edge, road user, sample) where a follower in the ego's start lane is not checked."""
        return _exempt_pairs(ctx, traj)

    def _reconstruct(self, nodes: dict[str, list], leaf: int, info: PlanInfo) -> FloatArray:
        chain = []
        i = leaf
        while nodes["parent"][i] >= 0:
            chain.append(nodes["edge"][i])
            i = nodes["parent"][i]
        chain.reverse()
        pieces = []
        t0 = 0.0
        for q, (tr, m, gth, gv, dur) in enumerate(chain):
            seg = tr.copy()
            seg[:, 0] = seg[:, 0] + t0
            pieces.append(seg if q == 0 else seg[1:])
            t0 = float(seg[-1, 0])
            info.sequence.append((m, gth, gv, dur))
        return np.concatenate(pieces)
