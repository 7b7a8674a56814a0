"""Responsibility-Sensitive Safety (RSS): the safe longitudinal distance every plan must keep.

Shalev-Shwartz, Shammah, Shashua (2017), "On a Formal Model of Safe and Scalable Self-driving Cars",
Definition 1. A rear vehicle at speed ``v_r`` behind a front vehicle at speed ``v_f`` in the same lane is at a
safe distance when, if the front vehicle brakes at its worst case ``b_f,max`` from now on while the rear one
keeps its course for its response time ``ρ`` and then brakes at least ``b_r,min``, the rear one stops
behind the front one:

    d_min = [ d_resp + v_ρ² / (2 b_r,min) − v_f² / (2 b_f,max) ]₊ + d_0,
    d_resp = v_r ρ + ½ a ρ²  (or v_r² / (2 |a|) when the rear vehicle stops within ρ),
    v_ρ = [v_r + a ρ]₊,

with ``a`` the rear vehicle's acceleration during its response and ``d_0`` the gap left when both stand
(``rss_min_gap``). RSS takes ``a`` as the worst-case acceleration; the ego follows its plan exactly during the
response (kinematic mode: the driver sets the state from the plan), so for the ego ``a`` is the plan's own
acceleration at that sample, which is known. For another vehicle behind the ego (a new follower after a
lane change) ``a = 0``: IDM followers do not accelerate into a closing gap.

Parameters used (:class:`planner.PlannerConfig`, SI units):

==========================  =========  ========================================================================
field                       default    meaning
==========================  =========  ========================================================================
``rss_response_s``          0.4 s      ρ of the ego: the replanning period; the next plan brakes
``rss_ego_brake``           5.0 m/s²   b_r,min of the ego; the fallback brakes at ``emergency_decel`` (6 m/s²)
``rss_other_brake``         6.0 m/s²   b_f,max of every other vehicle: highway-env's ``IDMVehicle.ACC_MAX``
``rss_follower_response_s`` 0.5 s      ρ of a new follower (IDM reacts once the ego is on its lane)
``rss_follower_brake``      4.0 m/s²   b_r,min of a new follower (IDM brakes between 5 and 6 m/s² when close)
``emergency_decel``         6.0 m/s²   b_f,max of the ego towards its followers, and the checked fallbacks' braking
``max_brake``               9.0 m/s²   the vehicle's braking limit: the last resort when no checked plan passes
``rss_min_gap``             1.0 m      d_0
``rss_follower_exit_s``     1.5 s      a follower already too close at the decision must be safe again within
                                       this time (its deficit at the decision is tolerated, fading linearly)
==========================  =========  ========================================================================

A leader that is already too close at the decision (a cut-in) gets no tolerance: the proper response is to
brake, and when no plan passes, the fallback is the gentlest in-lane braking (``comfort_decel`` ..
``emergency_decel``, 6 m/s², highway-env's ``IDMVehicle.ACC_MAX``) that passes, else braking at ``emergency_decel``
unchecked, or at ``max_brake`` (9 m/s², the braking limit of the vehicle: tyre–road friction μ ≈ 0.9, the dynamic
controller's ``TrackingController.max_brake``) where only that avoids a predicted box overlap: highway-env spawns
the ego behind cars that already brake at 6 m/s², where no 6 m/s² plan avoids the crash; elsewhere braking harder
than IDM followers can (6 m/s²) only endangers them. Every other plan keeps ``-emergency_decel ≤ dv/dt ≤
max_accel``. A follower that is
already too close (the ego straddles its lane, or it closes in fast from behind) must instead be left: braking
in front of it makes it worse.

A crashed vehicle in highway-env brakes with ``a = −v`` (it stops within ``v · 1 s``), harder than
``rss_other_brake`` above 12 m/s: its stopping distance is taken as ``min(v² / (2 b_f,max), v · 1 s)``.

Where the check applies (:func:`planner._costs.interaction_terms`): at every checked sample of a plan, to
every predicted road user whose box overlaps the ego's path laterally in the ego's frame (the lanes the ego
occupies, both of them during a lane change) and whose heading is within 60° of the ego's. Road users ahead
are leaders (ego rear); road users behind are followers (ego front) unless they were already behind the ego in
its own lane at the decision: those must keep their own distance (RSS puts the responsibility on the rear
vehicle), so braking in lane is always allowed. Oncoming road users (heading more than 120° away) in the lane
the ego occupies and approaching it (two-way-v0: overtaking on the other carriageway's lane) need the sum of
both stopping distances, RSS's rule for opposite directions: the ego's (its plan for ρ, then ``rss_ego_brake``)
plus the oncoming one's (``rss_follower_response_s``, then ``rss_follower_brake``: highway-env's IDM brakes for
the ego once it is on its lane) plus ``rss_min_gap``. That check is off on roads with junction rules
(``RegulatedRoad``: intersection, roundabout), where crossing and turning traffic is left to the box collision
check, the junction gate and the prediction.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np
from numpy.typing import NDArray

__all__ = ["RSSParams", "rss_safe_distance", "rss_safe_distance_one", "stopping_distance", "stopping_distance_one"]

FloatArray = NDArray[np.float64]

#: a crashed highway-env vehicle decelerates at −v per second (``Vehicle.clip_actions``) [s]
CRASH_STOP_TIME = 1.0


@dataclass(frozen=True)
class RSSParams:
    """RSS parameters of one check (see the module docstring; taken from :class:`planner.PlannerConfig`).

    Attributes
    ----------
    response_s : float
        Ego response time ρ [s].
    ego_brake : float
        Ego braking after its response b_r,min [m/s²].
    other_brake : float
        Worst-case braking of a leader b_f,max [m/s²].
    follower_response_s : float
        Response time of a new follower [s].
    follower_brake : float
        Braking of a new follower after responding [m/s²].
    ego_max_brake : float
        Worst-case braking of the ego seen by its followers [m/s²].
    min_gap : float
        d_0 [m].
    follower_exit_s : float
        Time within which a follower that is already too close at the decision must be safe again [s].
    oncoming : bool
        Also check oncoming road users in the ego's lane (roads without junction rules, see the module
        docstring).
    """

    response_s: float
    ego_brake: float
    other_brake: float
    follower_response_s: float
    follower_brake: float
    ego_max_brake: float
    min_gap: float
    follower_exit_s: float = 1.5
    oncoming: bool = False

    @classmethod
    def from_config(cls, cfg: object) -> RSSParams:
        """Build from a :class:`planner.PlannerConfig`."""
        return cls(response_s=cfg.rss_response_s, ego_brake=cfg.rss_ego_brake,  # type: ignore[attr-defined]
                   other_brake=cfg.rss_other_brake,  # type: ignore[attr-defined]
                   follower_response_s=cfg.rss_follower_response_s,  # type: ignore[attr-defined]
                   follower_brake=cfg.rss_follower_brake,  # type: ignore[attr-defined]
                   ego_max_brake=cfg.emergency_decel, min_gap=cfg.rss_min_gap,  # type: ignore[attr-defined]
                   follower_exit_s=cfg.rss_follower_exit_s)  # type: ignore[attr-defined]


def stopping_distance(v: FloatArray, brake: float, crashed: NDArray[np.bool_] | None = None) -> FloatArray:
    """Distance to stop from speed ``v`` [m/s] braking at ``brake`` [m/s²] (crashed: ``min(., v · 1 s)``) [m]."""
    v = np.maximum(np.asarray(v, dtype=np.float64), 0.0)
    d = v * v / (2.0 * brake)
    if crashed is not None:
        d = np.where(crashed, np.minimum(d, v * CRASH_STOP_TIME), d)
    return np.asarray(d)


def rss_safe_distance(v_rear: FloatArray, a_rear: FloatArray, d_front_stop: FloatArray, *, response_s: float,
                      rear_brake: float, min_gap: float) -> FloatArray:
    """RSS safe longitudinal gap (bumper to bumper) [m], element-wise.

    Parameters
    ----------
    v_rear : ndarray
        Speed of the rear vehicle [m/s].
    a_rear : ndarray
        Its acceleration during the response time [m/s²] (negative: braking).
    d_front_stop : ndarray
        Stopping distance of the front vehicle under its worst-case braking [m]
        (:func:`stopping_distance`).
    response_s : float
        Response time ρ of the rear vehicle [s].
    rear_brake : float
        Braking of the rear vehicle after ρ [m/s²].
    min_gap : float
        Gap left at standstill [m].

    Returns
    -------
    ndarray
        ``d_min`` of the module docstring [m], broadcast shape.
    """
    v = np.maximum(np.asarray(v_rear, dtype=np.float64), 0.0)
    a = np.asarray(a_rear, dtype=np.float64)
    rho = float(response_s)
    v_end = v + a * rho
    stops = v_end < 0.0
    d_resp = np.where(stops, v * v / (2.0 * np.maximum(-a, 1e-9)), v * rho + 0.5 * a * rho * rho)
    v_end = np.maximum(v_end, 0.0)
    d = d_resp + v_end * v_end / (2.0 * rear_brake) - np.asarray(d_front_stop, dtype=np.float64)
    return np.asarray(np.maximum(d, 0.0) + min_gap)


# The same two formulas on one pair, compiled for the interaction kernel (planner._costs): the same floating-point
# operations in the same order as the array forms above, which a test checks bit for bit.
@numba.njit(cache=True, inline="always")
def stopping_distance_one(v: float, brake: float, crashed: bool) -> float:  # pragma: no cover - compiled
    """:func:`stopping_distance` of one speed."""
    v = max(v, 0.0)
    d = v * v / (2.0 * brake)
    if crashed:
        d = min(d, v * CRASH_STOP_TIME)
    return d


@numba.njit(cache=True, inline="always")
def rss_safe_distance_one(v_rear: float, a: float, d_front_stop: float, rho: float, rear_brake: float,
                          min_gap: float) -> float:  # pragma: no cover - compiled
    """:func:`rss_safe_distance` of one pair (``rho``: the response time)."""
    v = max(v_rear, 0.0)
    v_end = v + a * rho
    d_resp = v * v / (2.0 * max(-a, 1e-9)) if v_end < 0.0 else v * rho + 0.5 * a * rho * rho
    v_end = max(v_end, 0.0)
    d = d_resp + v_end * v_end / (2.0 * rear_brake) - d_front_stop
    return max(d, 0.0) + min_gap
