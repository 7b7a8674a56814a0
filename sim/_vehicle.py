"""An ego vehicle that follows a planned kinematic trajectory inside highway-env.

A trajectory is an array of shape (n, 5) with columns ``[t, x, y, theta, v]``: absolute
simulation time [s], position [m], course angle counter-clockwise from +x [rad] (continuous,
not wrapped) and speed [m/s]. Times must be strictly increasing.

Two modes:

``"kinematic"``
    At every simulation frame the vehicle's position, heading and speed are set to the plan,
    linearly interpolated at the vehicle's clock. The plan is followed exactly (zero tracking
    error) while highway-env's bookkeeping still runs: collisions detected by
    :meth:`highway_env.road.road.Road.step` set ``crashed``, an ``impact`` displacement is
    applied, ``on_state_update`` refreshes ``lane_index``/``lane`` and the history.
``"dynamic"``
    The state is integrated by highway-env's kinematic bicycle model
    (:meth:`highway_env.vehicle.kinematics.Vehicle.step`) from steering and acceleration chosen
    every frame by a feedback controller (:class:`TrackingController`): feed-forward heading
    rate and acceleration from the plan, a Stanley-type lateral correction, heading and speed
    proportional control and an along-track position term.

Beyond the plan's last sample the reference is extrapolated at the last speed and heading
(``beyond_end="extrapolate"``, the default) or held at the last position with zero speed
(``beyond_end="hold"``). Before its first sample the reference is the first sample. Without a
plan the reference is the vehicle's own state at the time of the last :meth:`set_trajectory`
call (or creation), extrapolated straight ahead at constant speed.

Once crashed, the vehicle stops following the plan in both modes and behaves like any
highway-env vehicle after a crash (zero steering, braking to a stop).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from highway_env.road.road import Road
from highway_env.vehicle.controller import MDPVehicle
from highway_env.vehicle.graphics import VehicleGraphics
from highway_env.vehicle.kinematics import Vehicle
from numpy.typing import ArrayLike, NDArray

from mplib import wrap_angle
from mplib.errors import ParameterError

__all__ = ["TrackingController", "TrajectoryVehicle", "VehicleState", "validate_trajectory",
           "interpolate_trajectory"]

Mode = Literal["kinematic", "dynamic"]
BeyondEnd = Literal["extrapolate", "hold"]
MODES: tuple[str, ...] = ("kinematic", "dynamic")
BEYOND_END: tuple[str, ...] = ("extrapolate", "hold")


def _check_positive(name: str, value: float, owner: str = "TrackingController") -> None:
    if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
        raise ParameterError(
            f"The '{name}' parameter of {owner} must be a positive finite float. Got {value!r} instead."
        )


@dataclass(frozen=True)
class TrackingController:
    """Gains of the trajectory-tracking controller of the ``"dynamic"`` mode.

    The controller runs once per simulation frame. With the reference state
    ``(x_r, y_r, θ_r, v_r)`` at the vehicle clock, the along-track error ``e_s`` and the
    lateral error ``e_l`` (left positive) in the reference frame:

    - desired heading ``θ_d = θ_r − atan(k_lateral · e_l / max(v, v_min))`` (Stanley),
    - heading rate ``ω = ω_r + k_heading · wrap(θ_d − β_r − θ)``, where ``β_r`` is the slip angle
      of the bicycle model at the plan's heading rate (the model moves along ``θ + β``), converted
      to the bicycle model's steering ``δ = atan(2 tan β)`` with ``sin β = ω L / (2 v)`` and
      clipped to ``max_steering``,
    - acceleration ``a = a_r + k_speed · (v_r − v) − k_along · e_s``, clipped to
      ``[-max_brake, max_accel]``,

    where ``ω_r`` and ``a_r`` are the plan's heading rate and acceleration over the coming frame.

    Parameters
    ----------
    k_heading : float
        Heading gain [1/s].
    k_lateral : float
        Stanley lateral gain [1/s] (multiplies ``e_l / v``).
    k_speed : float
        Speed gain [1/s].
    k_along : float
        Along-track position gain [1/s²].
    v_min : float
        Speed floor in the Stanley term [m/s].
    max_steering : float
        Steering limit [rad].
    max_accel : float
        Acceleration limit [m/s²].
    max_brake : float
        Deceleration limit (positive) [m/s²].
    """

    k_heading: float = 3.0  # [1/s]
    k_lateral: float = 1.5  # [1/s]
    k_speed: float = 2.0  # [1/s]
    k_along: float = 1.0  # [1/s^2]
    v_min: float = 2.0  # [m/s]
    max_steering: float = math.pi / 3  # [rad]
    max_accel: float = 6.0  # [m/s^2]
    max_brake: float = 9.0  # [m/s^2]

    def __post_init__(self) -> None:
        for name in ("k_heading", "k_lateral", "k_speed", "k_along", "v_min", "max_steering",
                     "max_accel", "max_brake"):
            _check_positive(name, getattr(self, name))
        if self.max_steering >= math.pi / 2:
            raise ParameterError(
                "The 'max_steering' parameter of TrackingController must be in (0, pi/2) [rad]. "
                f"Got {self.max_steering!r} instead."
            )


def validate_trajectory(trajectory: ArrayLike, name: str = "trajectory") -> NDArray[np.float64]:
    """Check a kinematic trajectory and return it as a float64 array.

    Parameters
    ----------
    trajectory : array_like of shape (n, 5)
        Rows ``[t, x, y, theta, v]`` in [s], [m], [m], [rad], [m/s]; ``n >= 1``, finite values,
        strictly increasing ``t``.
    name : str
        Name used in error messages.

    Returns
    -------
    ndarray of shape (n, 5)
        A contiguous float64 copy.

    Raises
    ------
    ParameterError
        If the shape, the values or the time column are invalid.
    """
    try:
        traj = np.array(trajectory, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ParameterError(f"The '{name}' must be a numeric array of shape (n, 5). Got {exc}.") from None
    if traj.ndim != 2 or traj.shape[1] != 5 or traj.shape[0] < 1:
        raise ParameterError(
            f"The '{name}' must be an array of shape (n, 5) with rows [t, x, y, theta, v], n >= 1. "
            f"Got shape {traj.shape} instead."
        )
    if not np.all(np.isfinite(traj)):
        raise ParameterError(f"The '{name}' must contain only finite values. Got NaN or inf instead.")
    if traj.shape[0] > 1 and not np.all(np.diff(traj[:, 0]) > 0):
        raise ParameterError(f"The time column of the '{name}' must be strictly increasing.")
    return np.ascontiguousarray(traj)


def interpolate_trajectory(
    trajectory: NDArray[np.float64], t: float, beyond_end: BeyondEnd = "extrapolate"
) -> tuple[float, float, float, float]:
    """Interpolate the reference state of a trajectory at one time.

    Parameters
    ----------
    trajectory : ndarray of shape (n, 5)
        Validated trajectory, rows ``[t, x, y, theta, v]`` ([s], [m], [m], [rad], [m/s]).
    t : float
        Query time [s], same clock as ``trajectory[:, 0]``.
    beyond_end : {"extrapolate", "hold"}
        Behaviour after the last sample: constant speed and heading, or stand still at the last
        position (speed 0).

    Returns
    -------
    tuple of float
        ``(x, y, theta, v)`` in [m], [m], [rad], [m/s]. Linear interpolation between samples;
        the first sample before the plan starts.
    """
    times = trajectory[:, 0]
    if t <= times[0]:
        row = trajectory[0]
        return float(row[1]), float(row[2]), float(row[3]), float(row[4])
    if t >= times[-1]:
        row = trajectory[-1]
        x, y, theta, v = float(row[1]), float(row[2]), float(row[3]), float(row[4])
        if beyond_end == "hold":
            return x, y, theta, 0.0
        extra = t - float(times[-1])
        return x + v * math.cos(theta) * extra, y + v * math.sin(theta) * extra, theta, v
    i = int(np.searchsorted(times, t, side="right")) - 1
    t0, t1 = float(times[i]), float(times[i + 1])
    w = (t - t0) / (t1 - t0)
    a, b = trajectory[i], trajectory[i + 1]
    return (
        float(a[1] + w * (b[1] - a[1])),
        float(a[2] + w * (b[2] - a[2])),
        float(a[3] + w * (b[3] - a[3])),
        float(a[4] + w * (b[4] - a[4])),
    )


class VehicleState(np.ndarray):
    """A state array of shape (6, 1) that is also callable: ``state()`` returns ``[x, y, theta, v]``, shape (4,).

    highway-env's ``BicycleVehicle`` exposes ``state`` as an array (``lane-keeping-v0`` indexes it), while
    this package calls ``vehicle.state()``; the substitute ego supports both.
    """

    def __call__(self) -> NDArray[np.float64]:
        """Return ``[x, y, theta, v]`` ([m], [m], [rad], [m/s]), shape (4,)."""
        return np.asarray(self, dtype=np.float64)[:4, 0].copy()


class TrajectoryVehicle(Vehicle):
    """A highway-env vehicle that follows a kinematic trajectory.

    Parameters
    ----------
    road : highway_env.road.road.Road
        The road the vehicle drives on.
    position : array_like of shape (2,)
        Initial position [m].
    heading : float
        Initial heading [rad].
    speed : float
        Initial speed [m/s].
    mode : {"kinematic", "dynamic"}
        Exact state setting, or bicycle model with a tracking controller (see module docstring).
    controller : TrackingController, optional
        Gains of the ``"dynamic"`` mode; defaults to ``TrackingController()``.
    beyond_end : {"extrapolate", "hold"}
        Reference after the plan's last sample.
    clock : float
        Initial value of the vehicle clock [s]; the plan's ``t`` column uses this clock.

    Attributes
    ----------
    clock : float
        Simulation time [s], advanced by ``dt`` at every :meth:`step`.
    errors : list of float
        Position tracking error [m] after each frame since the last :meth:`set_trajectory`.
    """

    #: Speed grid [m/s] that highway-env's MDP-style code expects on an ego (TimeToCollision
    #: observation, roundabout reward); the plan, not this grid, decides the speed.
    target_speeds: NDArray[np.float64] = MDPVehicle.DEFAULT_TARGET_SPEEDS

    def __init__(
        self,
        road: Road,
        position: ArrayLike,
        heading: float = 0.0,
        speed: float = 0.0,
        *,
        mode: Mode = "kinematic",
        controller: TrackingController | None = None,
        beyond_end: BeyondEnd = "extrapolate",
        clock: float = 0.0,
    ) -> None:
        if mode not in MODES:
            raise ParameterError(
                f"The 'mode' parameter of TrajectoryVehicle must be one of {MODES}. Got {mode!r} instead."
            )
        if beyond_end not in BEYOND_END:
            raise ParameterError(
                f"The 'beyond_end' parameter of TrajectoryVehicle must be one of {BEYOND_END}. "
                f"Got {beyond_end!r} instead."
            )
        super().__init__(road, position, float(heading), float(speed))
        self.crashed: bool = False
        self.impact: NDArray[np.float64] | None = None
        self.mode: Mode = mode
        self.controller = controller if controller is not None else TrackingController()
        self.beyond_end: BeyondEnd = beyond_end
        self.clock = float(clock)
        self.color = VehicleGraphics.EGO_COLOR
        self.errors: list[float] = []
        self._yaw_rate = 0.0  # [rad/s] over the last frame
        self._acc = 0.0  # [m/s^2] over the last frame
        # Route (list of lane indices) like highway-env's controlled vehicles; informational only.
        self.route: list[tuple[str, str, int | None]] | None = None
        self._trajectory: NDArray[np.float64] = self._hold_plan()

    @classmethod
    def from_vehicle(cls, vehicle: Vehicle, **kwargs: Any) -> TrajectoryVehicle:
        """Create a trajectory vehicle at another vehicle's state, on the same road.

        Parameters
        ----------
        vehicle : highway_env.vehicle.kinematics.Vehicle
            The vehicle to copy position, heading and speed (and lane) from.
        **kwargs
            Passed to the constructor (``mode``, ``controller``, ``beyond_end``, ``clock``).

        Returns
        -------
        TrajectoryVehicle
            The new vehicle (not yet added to ``road.vehicles``).
        """
        v = cls(vehicle.road, np.array(vehicle.position, dtype=np.float64), float(vehicle.heading),
                float(vehicle.speed), **kwargs)
        v.lane_index = vehicle.lane_index
        v.lane = vehicle.lane
        route = getattr(vehicle, "route", None)
        if route is not None:
            v.route = list(route)
        return v

    @property
    def speed_index(self) -> int:
        """Index of the current speed's nearest value in :attr:`target_speeds` (highway-env compatibility)."""
        speeds = self.target_speeds
        x = (float(self.speed) - speeds[0]) / (speeds[-1] - speeds[0])
        return int(np.clip(np.round(x * (speeds.size - 1)), 0, speeds.size - 1))

    def index_to_speed(self, index: int) -> float:
        """Speed [m/s] of an index of :attr:`target_speeds` (highway-env compatibility)."""
        return float(self.target_speeds[index])

    # -- plan -----------------------------------------------------------------------------------
    def _hold_plan(self) -> NDArray[np.float64]:
        return np.array([[self.clock, self.position[0], self.position[1], self.heading, self.speed]])

    @property
    def trajectory(self) -> NDArray[np.float64]:
        """The plan being followed, shape (n, 5), rows ``[t, x, y, theta, v]`` (absolute clock)."""
        return self._trajectory

    def set_trajectory(self, trajectory: ArrayLike | None) -> None:
        """Follow a new plan from the next frame on.

        Parameters
        ----------
        trajectory : array_like of shape (n, 5) or None
            Rows ``[t, x, y, theta, v]`` with ``t`` on the vehicle clock (absolute) [s], [m], [m],
            [rad], [m/s]. ``None`` drives straight ahead from the current state at constant speed.

        Raises
        ------
        ParameterError
            If the trajectory is malformed (see :func:`validate_trajectory`).
        """
        self._trajectory = self._hold_plan() if trajectory is None else validate_trajectory(trajectory)
        self.errors = []

    def reference(self, t: float | None = None) -> tuple[float, float, float, float]:
        """Return the reference ``(x, y, theta, v)`` ([m], [m], [rad], [m/s]) at time ``t`` (default: now)."""
        return interpolate_trajectory(self._trajectory, self.clock if t is None else t, self.beyond_end)

    @property
    def tracking_error(self) -> float:
        """Distance between the vehicle and the plan's reference at the current clock [m]."""
        x, y, _, _ = self.reference()
        return float(math.hypot(self.position[0] - x, self.position[1] - y))

    # -- simulation -----------------------------------------------------------------------------
    def act(self, action: dict[str, float] | str | None = None) -> None:
        """Ignore external actions: the plan (and, in dynamic mode, the controller) decide."""

    def step(self, dt: float) -> None:
        """Advance the vehicle by one simulation frame.

        Parameters
        ----------
        dt : float
            Frame duration [s].
        """
        t_next = self.clock + dt
        heading_before = float(self.heading)  # type: ignore[has-type]
        speed_before = float(self.speed)  # type: ignore[has-type]
        if self.crashed:
            self.action = {"steering": 0.0, "acceleration": 0.0}
            super().step(dt)
        elif self.mode == "kinematic":
            x, y, theta, v = interpolate_trajectory(self._trajectory, t_next, self.beyond_end)
            self.position[0] = x
            self.position[1] = y
            self.heading = theta
            self.speed = v
            if self.impact is not None:
                self.position += self.impact
                self.crashed = True
                self.impact = None
            self.on_state_update()
        else:
            self.action = self._control(dt)
            super().step(dt)
        self.clock = t_next
        self._yaw_rate = (float(self.heading) - heading_before) / dt
        self._acc = (float(self.speed) - speed_before) / dt
        if not self.crashed:
            self.errors.append(self.tracking_error)

    def _control(self, dt: float) -> dict[str, float]:
        c = self.controller
        xr, yr, thr, vr = self.reference(self.clock)
        _, _, thn, vn = self.reference(self.clock + dt)
        omega_ff = (thn - thr) / dt
        acc_ff = (vn - vr) / dt
        dx = float(self.position[0]) - xr
        dy = float(self.position[1]) - yr
        cr, sr = math.cos(thr), math.sin(thr)
        e_along = cr * dx + sr * dy
        e_lat = -sr * dx + cr * dy
        speed = float(self.speed)
        theta_des = thr - math.atan(c.k_lateral * e_lat / max(abs(speed), c.v_min))
        half_length = self.LENGTH / 2.0
        # The bicycle model moves along heading + slip β, so aim the heading at θ_d − β_ff for the
        # course (what the plan's θ is) to match θ_d in steady turns.
        beta_ff = math.asin(max(-1.0, min(1.0, omega_ff * half_length / max(abs(speed), c.v_min))))
        omega = omega_ff + c.k_heading * float(wrap_angle(theta_des - beta_ff - float(self.heading)))
        if abs(speed) > 1e-3:
            sin_beta = max(-1.0, min(1.0, omega * half_length / speed))
            steering = math.atan(2.0 * math.tan(math.asin(sin_beta)))
        else:
            steering = 0.0
        steering = max(-c.max_steering, min(c.max_steering, steering))
        acc = acc_ff + c.k_speed * (vr - speed) - c.k_along * e_along
        acc = max(-c.max_brake, min(c.max_accel, acc))
        return {"steering": steering, "acceleration": acc}

    @property
    def state(self) -> VehicleState:
        """The current state, both callable and an array (see :class:`VehicleState`).

        ``vehicle.state()`` is ``[x, y, theta, v]`` ([m], [m], [rad], [m/s]), shape (4,); ``vehicle.state`` itself
        is highway-env's ``BicycleVehicle.state`` array of shape (6, 1), ``[x, y, theta, v, v_lat, yaw rate]``
        (lateral speed 0: the plan is followed without slip), which ``lane-keeping-v0`` reads.
        """
        arr = np.array([[self.position[0]], [self.position[1]], [self.heading], [self.speed], [0.0],
                        [self._yaw_rate]], dtype=np.float64)
        return arr.view(VehicleState)

    @property
    def derivative(self) -> NDArray[np.float64]:
        """Time derivative of :attr:`state`, shape (6, 1): ``[ẋ, ẏ, θ̇, v̇, 0, 0]`` over the last frame.

        ``lane-keeping-v0``'s observation reads it, as it reads ``BicycleVehicle.derivative``.
        """
        h, v = float(self.heading), float(self.speed)
        return np.array([[v * math.cos(h)], [v * math.sin(h)], [self._yaw_rate], [self._acc], [0.0], [0.0]])

    @property
    def target_lane_index(self) -> Any:
        """The lane the vehicle is in (highway-env's controlled vehicles' attribute, read by ``two-way-v0``)."""
        return self.lane_index

    @target_lane_index.setter
    def target_lane_index(self, value: Any) -> None:
        """Ignore: the plan, not a target lane, decides where the vehicle goes."""
