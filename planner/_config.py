"""Configuration of the motion-primitive planner: every weight and limit in one frozen dataclass.

All quantities are SI: metres, seconds, radians. Cost weights are dimensionless multipliers of cost
terms whose units are given beside each weight; the terms are defined in :mod:`planner._costs`.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any

from mplib.errors import ParameterError

__all__ = ["PlannerConfig", "PREDICTIONS"]

#: values of ``PlannerConfig.prediction``.
PREDICTIONS: tuple[str, ...] = ("idm", "constant_speed")


def _check_range(name: str, value: object, low: float, high: float, *, integer: bool = False,
                 low_open: bool = False) -> None:
    kind = "an int" if integer else "a float"
    ok = isinstance(value, int) and not isinstance(value, bool) if integer else (
        isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(float(value)))
    if ok:
        v = float(value)  # type: ignore[arg-type]
        ok = (low < v if low_open else low <= v) and v <= high
    if not ok:
        bracket = "(" if low_open else "["
        raise ParameterError(
            f"The '{name}' parameter of PlannerConfig must be {kind} in {bracket}{low}, {high}]. "
            f"Got {value!r} instead."
        )


@dataclass(frozen=True)
class PlannerConfig:
    """Weights and limits of :class:`planner.PrimitivePlanner`.

    The search is a bounded beam search over sequences of retargeted primitives (see
    :mod:`planner._search`); each edge is one primitive rolled out to a goal ``(Δθ, Δv)`` and a
    duration ``T`` taken from a grid inside that primitive's training ranges.

    Raises
    ------
    ParameterError
        If a field is out of its documented range.
    """

    # --- search -------------------------------------------------------------------------------
    horizon_s: float = 4.0  # [s] plans are expanded until their end time reaches this
    replan_period_s: float = 0.4  # [s] closed loop executes this much of each plan, then replans
    dt: float = 0.1  # [s] rollout / collision-check time step
    max_depth: int = 2  # [-] maximum number of primitives in a sequence
    beam_width: int = 4  # [-] nodes kept per depth level
    max_expansions: int = 16  # [-] node expansions per plan() call (root included)
    max_primitives: int = 4  # [-] most applicable primitives (by log-prior) offered at a node
    max_primitives_deep: int = 3  # [-] primitives offered at nodes below the root
    n_goal_speed_deep: int = 2  # [-] speed-goal grid points below the root (plus the reference-speed goal)
    n_goal_heading: int = 1  # [-] heading-goal grid points per primitive, within [goal_min, goal_max]
    n_goal_speed: int = 3  # [-] speed-goal grid points per primitive, within [goal_min, goal_max]
    n_duration: int = 2  # [-] duration grid points per primitive, within [duration_min, duration_max]
    min_edge_s: float = 1.0  # [s] shortest edge duration offered (within each primitive's range)
    max_edge_s: float = 3.0  # [s] longest edge duration offered (within each primitive's range)
    lane_aligned_goals: bool = True  # also offer Δθ that aligns the ego with each nearby lane
    # --- limits -------------------------------------------------------------------------------
    max_curvature: float = 0.2  # [1/m] |dθ/ds| limit (hard)
    max_lat_acc: float = 5.0  # [m/s^2] |v dθ/dt| limit (hard)
    comfort_lat_acc: float = 2.5  # [m/s^2] lateral acceleration used for the curve speed profile
    comfort_decel: float = 2.0  # [m/s^2] deceleration used to anticipate slow-downs along the road
    emergency_decel: float = 6.0  # [m/s^2] strongest braking of checked fallback plans (IDMVehicle.ACC_MAX)
    max_brake: float = 9.0  # [m/s^2] braking limit of the vehicle (sim TrackingController.max_brake): last resort
    max_reverse_speed: float = 3.0  # [m/s] fastest backing away, or rolling on in lane, from an impact no stop
    # avoids (0: neither; planner._search.reverse_escape, forward_escape)
    max_accel: float = 6.0  # [m/s^2] strongest acceleration of the vehicle model (hard, every plan sample)
    target_speed: float = 30.0  # [m/s] desired speed (capped by lane speed limits if below)
    respect_speed_limit: bool = True  # cap target speed at the lane speed limit
    cap_speed_goals: bool = False  # cap every speed goal at the reference speed (no overshoot of the limit)
    # --- safety -------------------------------------------------------------------------------
    margin_long: float = 1.0  # [m] added to each vehicle's half-length in the collision check
    margin_lat: float = 0.3  # [m] added to each vehicle's half-width in the collision check
    margin_growth: float = 0.3  # [m/s] extra longitudinal margin per second of prediction time
    # [s] passing a road user that drives its way (within 26°), the lateral margin is at least margin_lat plus this
    # times the speed difference, ramped in over the first second of the prediction (planner._costs)
    margin_pass: float = 0.1
    offroad_margin: float = 0.0  # [m] tolerated excess of the ego centre beyond a lane edge
    ttc_margin_s: float = 2.0  # [s] time-to-collision below which the TTC cost applies
    headway_s: float = 0.6  # [s] time headway to a leader below which the TTC cost applies
    perception_range: float = 150.0  # [m] other vehicles farther than this are ignored
    junction_gap_s: float = 0.3  # [s] time gap accepted before entering a junction (planner._junction)
    junction_merge_gap_s: float = 1.0  # [s] the same, to road users bound for the ego's exit road
    junction_accel: float = 2.5  # [m/s^2] acceleration assumed when checking a junction gap
    junction_stop_decel: float = 3.5  # [m/s^2] braking towards a closed junction gate's stop line
    # slow down to reach a closed gate's line as its gap opens (planner._junction.approach_profile); on in the
    # intersection-v0 preset (for_env), off here so that other configurations keep their checked behaviour
    junction_timed_approach: bool = False
    curvy_radius: float = 60.0  # [m] curves tighter than this ahead make lane following a candidate plan
    # --- RSS (Shalev-Shwartz, Shammah, Shashua 2017; see planner._safety) ----------------------
    rss: bool = True  # reject plans that violate the RSS safe longitudinal distance (hard)
    rss_response_s: float = 0.4  # [s] ego response time: it follows its plan this long before braking
    rss_ego_brake: float = 5.0  # [m/s^2] braking the ego is guaranteed to apply after its response time
    rss_other_brake: float = 6.0  # [m/s^2] worst-case braking of a leader (highway-env IDMVehicle.ACC_MAX)
    rss_follower_response_s: float = 0.5  # [s] response time of a new follower (IDM reacts once we are in lane)
    rss_follower_brake: float = 4.0  # [m/s^2] braking a new follower is assumed to apply after responding
    rss_min_gap: float = 1.0  # [m] gap left when both have stopped
    rss_follower_exit_s: float = 1.5  # [s] a follower too close at the decision must be safe again within this
    prediction: str = "idm"  # "idm" (interaction-aware, planner._prediction) or "constant_speed"
    # also predict the lane changes highway-env's MOBIL would start now, beside the road user staying in lane
    # (planner._prediction.mobil_lane_changes)
    predict_lane_changes: bool = True
    # --- cost weights -------------------------------------------------------------------------
    w_progress: float = 1.0  # per [m] of progress deficit vs. the reference speed
    w_speed: float = 0.3  # per [(m/s)^2 s] squared deviation from the reference speed
    w_lane_center: float = 2.0  # per [m^2] squared lateral offset from the nearest lane centre at node ends
    w_lane_heading: float = 20.0  # per [rad^2] squared heading error to that lane at node ends
    w_jerk: float = 0.02  # per [(m/s^3)^2 s] squared longitudinal jerk
    w_lat_acc: float = 0.1  # per [(m/s^2)^2 s] squared lateral acceleration
    w_ttc: float = 30.0  # per [s^2] squared TTC / headway shortfall
    w_route: float = 10.0  # per [m^2] squared distance off the route's lanes at node ends
    w_prior: float = 0.2  # per [nat] negative log-prior of the primitive at its start speed
    w_lane_change: float = 0.5  # per lane change (node end on a different lane than its start)

    @classmethod
    def for_env(cls, env_id: str) -> PlannerConfig:
        """Return the preset configuration of a scenario (the defaults where it has none).

        ``highway-fast-v0`` and ``highway-v0``: no primitive prior cost, lighter jerk cost, shorter TTC
        margin (1.5 s) and headway (0.4 s), five primitives at the root, stronger progress / speed weights
        (3.0 / 0.6) and speed goals capped at the reference speed (the lane limit; the defaults offer speed
        goals above it). They were chosen before the RSS checks existed, when they raised the mean ego speed
        on highway-fast-v0 over seeds 0..99 from 27.74 to 28.19 m/s; with the RSS checks of mplib 0.5 and
        later the ego drives 22.8 m/s there (seeds 0-49, the README's closed-loop table).

        ``intersection-v0``: curve speeds from 4.0 m/s² of lateral acceleration (7.2 m/s on the 13 m left-turn
        arcs, against 5.7 m/s at the default 2.5; highway-env's own traffic takes them at its 10 m/s limit,
        7.7 m/s²) and a go profile at 3.0 m/s² (``IDMVehicle.COMFORT_ACC_MAX``): the shorter the time the ego
        needs to clear the junction, the more gaps it accepts. Arrived 44% -> 54% on seeds 0-49 and 34% ->
        46% on seeds 50-119, with no collision either way. Tried in mplib 0.6.10 and not kept: 6.0 m/s² (also as
        the edges' hard limit), alone (seeds 0-49: 25 -> 29 arrivals) or with the timed approach
        (``junction_timed_approach``: 25 -> 32, and 26 -> 33 on unseen seeds 3000-3049); both collide on unseen
        seed 499, where 4.0 does not, and the pair also on 479. Tried again in mplib 0.6.13 with the timed approach:
        with 0.6.12's changes and the gate's late move-off, 479 and 499 no longer collide, and it arrived in 113 of
        seeds 0-99 and 400-499 against the preset's 108, but collided on unseen seed 6025 (the box check's miss
        between samples, since fixed) and 6011 (a wreck pushed into the ego at its line, which meets the preset
        too); five arrivals in 200 do not pay for 6 m/s² of lateral acceleration. The timed approach with 4.0 m/s²
        is the preset since mplib 0.6.11 (``junction_timed_approach=True``: while the gate is closed, slow down to
        reach the line as the gap opens): arrived 25 -> 28 of seeds 0-49, 103 -> 110 of seeds 0-99 and 400-499
        (mplib 0.6.12 and 0.6.13: 108; 0.6.14, whose plans must be able to stop behind a closed gate's line:
        107), and on unseen seeds 3000-3149 and 5000-5049 78 -> 84, with no collision in any of these 350 episodes
        nor in 40
        at ``spawn_probability`` 0.9. On three later fresh batches (130 episodes) it arrived 85 against 80 and met
        one collision, seed 5148 at ``spawn_probability`` 0.8, which collides without it too (README, closed loop).

        ``exit-v0`` (since mplib 0.6.27): three heading goals per primitive at the root (``n_goal_heading=3``: goal
        mean and mean ± std), five speed goals (``n_goal_speed=5``) and a 6 s horizon of three edges
        (``horizon_s=6.0``, ``max_depth=3``). The exit needs up to six lane changes into ever slower lanes within
        about 360 m; each must leave the RSS distance to the new leader, which at the ego's speed means first
        dropping back behind a slower car of the next lane. One heading goal drifts across at 0.3-1 m/s, and a
        4 s horizon of two edges does not see the lane change that braking makes possible. Arrived on seeds 0-49:
        2 (the defaults), 9 (three heading goals alone), 19 (and the 6 s horizon), 24 (and five speed goals); on
        the 889 episodes of exit-v0 checked with it in mplib 0.6.27 (seeds 0-49, the 29 exit-v0 seeds of earlier
        releases' wrecks and piles, and unseen batches of 2 to 7 lanes, densities 1.0 to 3.0, aggressive and
        defensive traffic), 426 arrivals and no collision. Plan CPU p50 about 23 ms against 15 ms. Three heading goals
        alone were tried since mplib 0.6.9 and met collisions on unseen traffic (3926, 3933, 3905, 8263, 8267,
        17447: wrecks and piles in the crowded right-hand lanes), each fixed since by the wreck zone, the emergency
        stop mid lane change, the braking and creeping into a free neighbouring lane and the passing margin
        (:mod:`planner._search`, :func:`planner._prediction.widen_wreck_zone`); all of them pass with this preset.

        Every other scenario uses the defaults, because the heavier progress/speed weights made the roundabout
        less human-like (0.52 -> 0.76).

        Parameters
        ----------
        env_id : str
            highway-env id, e.g. ``"highway-fast-v0"``.

        Returns
        -------
        PlannerConfig
        """
        if env_id in ("highway-fast-v0", "highway-v0"):
            return cls(w_prior=0.0, w_jerk=0.005, ttc_margin_s=1.5, headway_s=0.4, max_primitives=5,
                       w_progress=3.0, w_speed=0.6, cap_speed_goals=True)
        if env_id == "intersection-v0":
            return cls(comfort_lat_acc=4.0, junction_accel=3.0, junction_timed_approach=True)
        if env_id == "exit-v0":
            return cls(n_goal_heading=3, n_goal_speed=5, horizon_s=6.0, max_depth=3)
        return cls()

    def with_overrides(self, overrides: Mapping[str, Any]) -> PlannerConfig:
        """Return a copy with some fields replaced (``mplib evaluate --planner-config``).

        Parameters
        ----------
        overrides : mapping of str to value
            Field names and their new values; every value is validated.

        Returns
        -------
        PlannerConfig

        Raises
        ------
        ParameterError
            For a name that is not a field, or a value out of its range.
        """
        if not isinstance(overrides, Mapping):
            raise ParameterError(f"PlannerConfig overrides must be a JSON object. Got {type(overrides).__name__}.")
        names = {f.name for f in fields(self)}
        unknown = sorted(str(k) for k in overrides if k not in names)
        if unknown:
            raise ParameterError(f"Unknown PlannerConfig field(s) {', '.join(unknown)}; expected some of "
                                 f"{', '.join(sorted(names))}.")
        return dataclasses.replace(self, **dict(overrides))

    def __post_init__(self) -> None:
        ints = {"max_depth": (1, 10), "beam_width": (1, 1000), "max_expansions": (1, 10000),
                "max_primitives": (1, 1000), "max_primitives_deep": (1, 1000), "n_goal_speed_deep": (1, 50),
                "n_goal_heading": (1, 50), "n_goal_speed": (1, 50),
                "n_duration": (1, 50)}
        for name, (ilow, ihigh) in ints.items():
            _check_range(name, getattr(self, name), ilow, ihigh, integer=True)
        positive: dict[str, float] = {"horizon_s": 60.0, "replan_period_s": 60.0, "dt": 1.0, "max_curvature": 10.0,
                    "max_lat_acc": 50.0, "comfort_lat_acc": 50.0, "comfort_decel": 20.0,
                    "emergency_decel": 20.0, "max_brake": 20.0, "max_accel": 20.0, "rss_ego_brake": 20.0,
                    "rss_other_brake": 50.0, "rss_follower_brake": 50.0, "target_speed": 100.0, "ttc_margin_s": 60.0,
                    "perception_range": 10000.0, "junction_accel": 20.0,
                    "junction_stop_decel": 20.0, "min_edge_s": 60.0, "max_edge_s": 60.0,
                    "rss_follower_exit_s": 10.0, "curvy_radius": 1e6}
        for name, high in positive.items():
            _check_range(name, getattr(self, name), 0.0, high, low_open=True)
        nonneg: dict[str, float] = {"margin_long": 20.0, "margin_lat": 20.0, "margin_growth": 20.0,
                                    "margin_pass": 1.0, "offroad_margin": 20.0, "headway_s": 60.0,
                                    "junction_gap_s": 60.0, "junction_merge_gap_s": 60.0, "rss_response_s": 5.0,
                                    "rss_follower_response_s": 5.0, "rss_min_gap": 20.0}
        for name, high in nonneg.items():
            _check_range(name, getattr(self, name), 0.0, high)
        for f in fields(self):
            if f.name.startswith("w_"):
                _check_range(f.name, getattr(self, f.name), 0.0, 1e6)
            elif f.type in ("bool", bool) and not isinstance(getattr(self, f.name), bool):
                raise ParameterError(
                    f"The '{f.name}' parameter of PlannerConfig must be a bool. Got {getattr(self, f.name)!r}"
                    " instead.")
        if self.prediction not in PREDICTIONS:
            raise ParameterError(
                f"The 'prediction' parameter of PlannerConfig must be one of {PREDICTIONS}. "
                f"Got {self.prediction!r} instead.")
        if self.rss_ego_brake > self.emergency_decel:
            raise ParameterError(
                "The 'rss_ego_brake' parameter of PlannerConfig must not exceed emergency_decel "
                f"({self.emergency_decel}), the strongest braking of the fallback. Got {self.rss_ego_brake!r} instead.")
        if self.max_brake < self.emergency_decel:
            raise ParameterError(
                "The 'max_brake' parameter of PlannerConfig must be at least emergency_decel "
                f"({self.emergency_decel}): it is the vehicle's braking limit. Got {self.max_brake!r} instead.")
        if self.min_edge_s > self.max_edge_s:
            raise ParameterError(
                "The 'min_edge_s' parameter of PlannerConfig must not exceed max_edge_s "
                f"({self.max_edge_s}). Got {self.min_edge_s!r} instead.")
        if self.replan_period_s > self.horizon_s:
            raise ParameterError(
                "The 'replan_period_s' parameter of PlannerConfig must not exceed horizon_s "
                f"({self.horizon_s}). Got {self.replan_period_s!r} instead.")
        if self.dt > self.replan_period_s:
            raise ParameterError(
                "The 'dt' parameter of PlannerConfig must not exceed replan_period_s "
                f"({self.replan_period_s}). Got {self.dt!r} instead.")
