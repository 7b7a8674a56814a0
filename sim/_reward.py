r"""The reward of :class:`~sim._envs.PrimitiveEnv`: pay for driving as intended, never for standing still.

highway-env's own reward is normalised into ``[0, 1]`` with the crash value mapped to 0, so an ego that stands
still earns about 0.67 per second on the highways, and a braking agent learns to stop (an IDM driver never hits a
stopped car). This reward is a *rate* [1/s], integrated over the simulation frames of a step, plus one-off terms
at the end of an episode:

.. math::

    r_{step} = \sum_{frames} \Big( w_v\, f(v_{lon}) - w_c\, \min(1, (d / (w_{lane}/2))^2)
               - w_j\, \min(1, (j / j_{ref})^2) \Big)\, \Delta t_{sim}
               + r_{crash}[\text{crashed}] + r_{off}[\text{off road}] + r_{arr}[\text{arrived}]

- ``v_lon = v cos(θ - θ_lane)`` [m/s] is the progress rate along the closest lane (the route on junction roads),
  and ``f`` is piecewise linear through ``(0, 0)``, ``(v_lo, 0.5)``, ``(v_hi, 1)``, falling back to 0 at
  ``2 v_hi - v_lo``: the speed term pays most inside the target band ``[v_lo, v_hi]`` and nothing at a stop or
  when reversing.
- ``d`` [m] is the lateral offset from the closest lane's centre, ``w_lane`` its width (lane keeping).
- ``j`` [m/s³] is the longitudinal jerk between frames (comfort), ``j_ref`` = :data:`JERK_REF`.

Every term except the speed term is ≤ 0, so standing still earns at most 0 per second, less than driving at the
traffic's speed (about 0.5 per second at ``v_lo``). Where traffic stops (a yield at a junction), waiting costs
nothing either.

Configuration, highway-env style, through the env's ``config`` (keys and defaults in :data:`REWARD_DEFAULTS`):
``reward_type`` (``"mplib"`` or ``"highway-env"``: the underlying env's own reward, accumulated per frame as
before), ``speed_reward`` [1/s], ``reward_speed_range`` [m/s] (shared with highway-env; default the scenario's
own, else half the lane speed limit to the limit), ``lane_centering_reward`` [1/s], ``comfort_reward`` [1/s],
``crash_penalty``, ``offroad_penalty``, ``arrival_reward``, ``shield_penalty`` (charged once for every step whose
action the safety shield replaced, ``config["safety_shield"] = True`` only: the agent learns to propose safe
actions instead of leaning on the shield).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from mplib import wrap_angle
from mplib.errors import ParameterError

__all__ = ["REWARD_DEFAULTS", "REWARD_KEYS", "RewardConfig", "RewardTerms", "speed_score", "step_reward"]

#: Jerk at which the comfort term reaches its full weight [m/s³].
JERK_REF = 5.0

#: Defaults of the reward keys of a PrimitiveEnv ``config`` (``reward_speed_range`` defaults per scenario).
REWARD_DEFAULTS: dict[str, Any] = {
    "reward_type": "mplib",
    "speed_reward": 1.0,  # [1/s] at the top of the speed band
    "lane_centering_reward": 0.1,  # [1/s] at the lane edge
    "comfort_reward": 0.05,  # [1/s] at JERK_REF
    "crash_penalty": -10.0,  # once, about 12 s of driving inside the band
    "offroad_penalty": -10.0,  # once
    "arrival_reward": 5.0,  # once, on reaching the destination (intersection-v0, exit-v0)
    "shield_penalty": -1.0,  # once per step the safety shield replaced (config["safety_shield"] only)
}
#: Every reward key read from ``config`` (the others go to highway-env unchanged).
REWARD_KEYS: tuple[str, ...] = (*REWARD_DEFAULTS, "reward_speed_range")
REWARD_TYPES: tuple[str, ...] = ("mplib", "highway-env")


def _number(config: dict[str, Any], key: str, default: float, *, sign: int = 0) -> float:
    """Read one real number of the reward config; bools, strings and non-finite values are refused."""
    value = config.get(key, default)
    ok = isinstance(value, int | float | np.integer | np.floating) and not isinstance(value, bool | np.bool_)
    if ok:
        value = float(value)
        ok = math.isfinite(value) and (sign == 0 or value * sign >= 0)
    if not ok:
        want = {0: "a finite number", 1: "a finite number ≥ 0", -1: "a finite number ≤ 0"}[sign]
        raise ParameterError(f"The '{key}' key of the PrimitiveEnv config must be {want}. "
                             f"Got {config.get(key)!r} instead.")
    return float(value)


@dataclass(frozen=True)
class RewardConfig:
    """Resolved reward weights (see the module docstring for the formula).

    Attributes
    ----------
    reward_type : {"mplib", "highway-env"}
        This reward, or the underlying env's own one.
    speed_reward : float
        Weight of the speed term [1/s].
    speed_range : tuple of float
        Target band ``(v_lo, v_hi)`` [m/s], ``0 ≤ v_lo < v_hi``.
    lane_centering_reward : float
        Weight of the lane-keeping penalty [1/s] (≥ 0).
    comfort_reward : float
        Weight of the jerk penalty [1/s] (≥ 0).
    crash_penalty, offroad_penalty : float
        One-off penalties (≤ 0).
    arrival_reward : float
        One-off reward on arrival (≥ 0).
    shield_penalty : float
        Charged for each step the safety shield replaced (≤ 0).
    """

    reward_type: str = "mplib"
    speed_reward: float = 1.0
    speed_range: tuple[float, float] = (20.0, 30.0)
    lane_centering_reward: float = 0.1
    comfort_reward: float = 0.05
    crash_penalty: float = -10.0
    offroad_penalty: float = -10.0
    arrival_reward: float = 5.0
    shield_penalty: float = -1.0

    @classmethod
    def from_config(cls, config: dict[str, Any], default_range: tuple[float, float]) -> RewardConfig:
        """Validate the reward keys of an env ``config``.

        Parameters
        ----------
        config : dict
            The env's config overrides (other keys are ignored).
        default_range : tuple of float
            ``reward_speed_range`` when the config has none [m/s].

        Raises
        ------
        ParameterError
            For an unknown ``reward_type``, a non-number (a bool or a string included), a weight of the wrong
            sign or a bad speed range.
        """
        reward_type = config.get("reward_type", "mplib")
        if reward_type not in REWARD_TYPES:
            raise ParameterError(f"The 'reward_type' key of the PrimitiveEnv config must be one of {REWARD_TYPES}. "
                                 f"Got {reward_type!r} instead.")
        raw = config.get("reward_speed_range", default_range)
        band = None
        if isinstance(raw, list | tuple | np.ndarray) and len(raw) == 2:
            try:
                band = (_number({"v": raw[0]}, "v", 0.0), _number({"v": raw[1]}, "v", 0.0))
            except ParameterError:
                band = None
        if band is None or not 0.0 <= band[0] < band[1]:
            raise ParameterError("The 'reward_speed_range' key of the PrimitiveEnv config must be two numbers "
                                 f"0 ≤ v_lo < v_hi [m/s]. Got {raw!r} instead.")
        d = REWARD_DEFAULTS
        return cls(
            reward_type=str(reward_type),
            speed_reward=_number(config, "speed_reward", d["speed_reward"], sign=1),
            speed_range=band,
            lane_centering_reward=_number(config, "lane_centering_reward", d["lane_centering_reward"], sign=1),
            comfort_reward=_number(config, "comfort_reward", d["comfort_reward"], sign=1),
            crash_penalty=_number(config, "crash_penalty", d["crash_penalty"], sign=-1),
            offroad_penalty=_number(config, "offroad_penalty", d["offroad_penalty"], sign=-1),
            arrival_reward=_number(config, "arrival_reward", d["arrival_reward"], sign=1),
            shield_penalty=_number(config, "shield_penalty", d["shield_penalty"], sign=-1),
        )


@dataclass(frozen=True)
class RewardTerms:
    """The parts of one step's reward (each already weighted and integrated over the step).

    Attributes
    ----------
    speed, lane, comfort, crash, offroad, arrival, shield : float
        The terms; their sum is the step's reward.
    """

    speed: float = 0.0
    lane: float = 0.0
    comfort: float = 0.0
    crash: float = 0.0
    offroad: float = 0.0
    arrival: float = 0.0
    shield: float = 0.0

    @property
    def total(self) -> float:
        """Sum of the terms."""
        return self.speed + self.lane + self.comfort + self.crash + self.offroad + self.arrival + self.shield

    def as_dict(self) -> dict[str, float]:
        """Return the terms by name."""
        return {"speed": self.speed, "lane": self.lane, "comfort": self.comfort, "crash": self.crash,
                "offroad": self.offroad, "arrival": self.arrival, "shield": self.shield}


def speed_score(v_lon: NDArray[np.float64] | float, v_lo: float, v_hi: float) -> NDArray[np.float64]:
    """Speed term ``f(v_lon)`` in ``[0, 1]``: through (0, 0), (v_lo, 0.5), (v_hi, 1), 0 again at ``2 v_hi - v_lo``.

    Parameters
    ----------
    v_lon : float or ndarray
        Progress rate along the lane [m/s] (negative when reversing).
    v_lo, v_hi : float
        Target band [m/s].

    Returns
    -------
    ndarray
        Same shape as ``v_lon``.
    """
    v = np.asarray(v_lon, dtype=np.float64)
    knots_v = [0.0, v_lo, v_hi, 2.0 * v_hi - v_lo] if v_lo > 0 else [0.0, v_hi, 2.0 * v_hi]
    knots_f = [0.0, 0.5, 1.0, 0.0] if v_lo > 0 else [0.0, 1.0, 0.0]
    return np.interp(v, knots_v, knots_f, left=0.0, right=0.0)


def lane_frame(road: Any, xy: NDArray[np.float64], theta: NDArray[np.float64]
               ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Lateral offset, lane half width and heading error of poses in their closest lane.

    Parameters
    ----------
    road : highway_env Road
        The road (``road.network`` finds the lanes).
    xy : ndarray of shape (n, 2)
        Positions [m].
    theta : ndarray of shape (n,)
        Headings [rad].

    Returns
    -------
    lateral, half_width, heading_error : ndarray of shape (n,)
        [m], [m], [rad] (wrapped).
    """
    n = len(theta)
    lateral, half, err = np.zeros(n), np.ones(n), np.zeros(n)
    network = road.network
    for i in range(n):
        index = network.get_closest_lane_index(xy[i], float(theta[i]))
        lane = network.get_lane(index)
        s, lat = lane.local_coordinates(xy[i])
        lateral[i] = float(lat)
        half[i] = max(float(lane.width_at(s)) / 2.0, 1e-3)
        err[i] = float(wrap_angle(float(theta[i]) - float(lane.heading_at(s))))
    return lateral, half, err


def step_reward(cfg: RewardConfig, road: Any, executed: NDArray[np.float64], *, crashed: bool, offroad: bool,
                arrived: bool, previous_acceleration: float | None, shielded: bool = False
                ) -> tuple[RewardTerms, float]:
    """Compute the reward of one step from the frames it drove.

    Parameters
    ----------
    cfg : RewardConfig
        Weights.
    road : highway_env Road
        The road of the step (lane geometry).
    executed : ndarray of shape (k + 1, 5)
        ``[t, x, y, theta, v]`` before the first frame, then after each frame ([s], [m], [m], [rad], [m/s]).
    crashed, offroad, arrived : bool
        How the step ended.
    shielded : bool
        Whether the safety shield replaced the step's action.
    previous_acceleration : float or None
        Longitudinal acceleration of the last frame of the previous step [m/s²] (None after a reset).

    Returns
    -------
    terms : RewardTerms
        The weighted terms.
    last_acceleration : float
        Acceleration of this step's last frame [m/s²], for the next call.
    """
    t, xy, theta, v = executed[:, 0], executed[:, 1:3], executed[:, 3], executed[:, 4]
    shield = cfg.shield_penalty if shielded else 0.0
    if len(t) < 2:
        return RewardTerms(shield=shield), previous_acceleration or 0.0
    dt = np.diff(t)
    lateral, half, err = lane_frame(road, xy[1:], theta[1:])
    v_lon = v[1:] * np.cos(err)
    speed = cfg.speed_reward * float(np.sum(speed_score(v_lon, *cfg.speed_range) * dt))
    lane = -cfg.lane_centering_reward * float(np.sum(np.minimum(1.0, (lateral / half) ** 2) * dt))
    accel = np.diff(v) / np.maximum(dt, 1e-9)
    prev = np.concatenate([[accel[0] if previous_acceleration is None else previous_acceleration], accel[:-1]])
    jerk = (accel - prev) / np.maximum(dt, 1e-9)
    comfort = -cfg.comfort_reward * float(np.sum(np.minimum(1.0, (jerk / JERK_REF) ** 2) * dt))
    terms = RewardTerms(
        speed=speed, lane=lane, comfort=comfort,
        crash=cfg.crash_penalty if crashed else 0.0,
        offroad=cfg.offroad_penalty if offroad and not crashed else 0.0,
        arrival=cfg.arrival_reward if arrived and not (crashed or offroad) else 0.0,
        shield=shield,
    )
    return terms, float(accel[-1])
