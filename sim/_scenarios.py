"""The highway-env scenarios mplib drives in: ids, time limits and what success means.

This module imports nothing heavy (no gymnasium, no highway-env), so that the command line can offer the
scenario names in its help and usage errors without loading the simulator.

Every scenario has a time limit ``time_limit_s`` [s]: highway-env's own ``duration`` where it has one, and a
fixed cap where it has none (merge-v0, two-way-v0). An episode *succeeds* when it ends by that limit, or by
the scenario's own arrival (intersection-v0: the ego reached its destination; exit-v0: it took the exit),
without a crash and without leaving the road.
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
    """

    env_id: str
    gym_id: str
    time_limit_s: float  # [s]
    has_destination: bool = False
    junction: bool = False


SCENARIOS: dict[str, Scenario] = {s.env_id: s for s in (
    Scenario("highway-fast-v0", "mplib/PrimitiveHighwayFast-v0", 30.0),
    Scenario("highway-v0", "mplib/PrimitiveHighway-v0", 40.0),
    Scenario("merge-v0", "mplib/PrimitiveMerge-v0", 60.0),
    Scenario("roundabout-v0", "mplib/PrimitiveRoundabout-v0", 11.0, junction=True),
    Scenario("intersection-v0", "mplib/PrimitiveIntersection-v0", 13.0, has_destination=True, junction=True),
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
