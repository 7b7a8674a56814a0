"""The highway-env scenarios mplib drives in: ids, time limits and what success means.

This module imports nothing heavy (no gymnasium, no highway-env), so that the command line can offer the
scenario names in its help and usage errors without loading the simulator.

Every scenario has a time limit ``time_limit_s`` [s]: highway-env's own ``duration`` where the env reads one
(``uses_duration``; a ``duration`` given through ``--env-config`` then counts), and a fixed cap where it has
none (merge-v0, two-way-v0, lane-keeping-v0). An episode *succeeds* when it reaches that limit, or ends by
the scenario's own termination without a crash (intersection-v0: the ego reached its destination; merge-v0:
the ego passed the end of the merge, x > 370 m), in both cases without a crash and without the ego's centre
leaving the road. Where the scenario has a destination (``has_destination``) ``arrived`` says whether the ego
reached it: intersection-v0, highway-env's ``has_arrived``; exit-v0, the ego is on the exit lane
(``("1", "2", lanes_count)``) or the exit ramp (``("2", "exit", 0)``), highway-env's ``_is_success``.

All ten lane-driving highway-env scenarios run (highway-env 1.12.1). Scenarios not listed are not lane
driving: parking-v0 (goal-conditioned parking without lanes) and the ``-v1`` variants (same roads).
racetrack-v0's own duration (300 s) is kept; benchmarks shorten it through ``env_config``.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["Scenario", "SCENARIOS", "ENVS", "POLICIES", "scenario"]


@dataclass(frozen=True)
class Scenario:
    """One highway-env scenario as mplib drives it.

    Attributes
    ----------
    env_id : str
        highway-env id, e.g. ``"highway-fast-v0"``.
    gym_id : str
        The id of the primitive-action gymnasium env, e.g. ``"mplib/PrimitiveHighwayFast-v0"``.
    time_limit_s : float
        Episode length cap [s]; every episode ends here at the latest.
    has_destination : bool
        The ego has a destination, and ``arrived_rate`` is the share of episodes that reach it.
    junction : bool
        The road has junctions with priority rules (turn-scale heading goals, junction prediction).
    uses_duration : bool
        highway-env truncates the episode at ``config["duration"]``; ``time_limit_s`` is that env's default.
    success : str
        What success means there, in words.
    """

    env_id: str
    gym_id: str
    time_limit_s: float  # [s]
    has_destination: bool = False
    junction: bool = False
    uses_duration: bool = True
    success: str = "no crash and on the road until the time limit"


SCENARIOS: dict[str, Scenario] = {s.env_id: s for s in (
    Scenario("highway-fast-v0", "mplib/PrimitiveHighwayFast-v0", 30.0),
    Scenario("highway-v0", "mplib/PrimitiveHighway-v0", 40.0),
    Scenario("merge-v0", "mplib/PrimitiveMerge-v0", 40.0, uses_duration=False,
             success="no crash and on the road until the end of the merge (x > 370 m) or 40 s"),
    Scenario("roundabout-v0", "mplib/PrimitiveRoundabout-v0", 11.0, junction=True),
    Scenario("intersection-v0", "mplib/PrimitiveIntersection-v0", 13.0, has_destination=True, junction=True,
             success="no crash and on the road until the destination is reached or 13 s pass"),
    Scenario("exit-v0", "mplib/PrimitiveExit-v0", 18.0, has_destination=True,
             success="no crash and on the road until 18 s; arrived: took the exit"),
    Scenario("two-way-v0", "mplib/PrimitiveTwoWay-v0", 30.0, uses_duration=False),
    Scenario("u-turn-v0", "mplib/PrimitiveUTurn-v0", 10.0),
    Scenario("racetrack-v0", "mplib/PrimitiveRacetrack-v0", 300.0),
    Scenario("lane-keeping-v0", "mplib/PrimitiveLaneKeeping-v0", 20.0, uses_duration=False),
)}

#: highway-env ids that ``mplib evaluate``, the driver and the gymnasium envs accept.
ENVS: tuple[str, ...] = tuple(SCENARIOS)
#: policy names of ``mplib evaluate``.
POLICIES: tuple[str, ...] = ("primitives", "idm", "idle")


def scenario(env_id: str) -> Scenario:
    """Return the :class:`Scenario` of a highway-env id, or raise ``ParameterError`` naming the known ones."""
    from mplib.errors import ParameterError

    try:
        return SCENARIOS[env_id]
    except KeyError:
        raise ParameterError(f"Unknown scenario {env_id!r}; expected one of {', '.join(ENVS)}.") from None
