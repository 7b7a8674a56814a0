"""The one definition of the project's conventions: angle wrap, heading sign, primitive -> trajectory."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from mplib import primitive_trajectory, to_kinematic, toy_library, wrap_angle


def test_wrap_angle_range_and_identity() -> None:
    h = np.array([-np.pi, np.pi, 3 * np.pi, -3.5 * np.pi, 0.2, 7.0, -1e-17])
    w = wrap_angle(h)
    assert np.all(w >= -np.pi) and np.all(w < np.pi)
    np.testing.assert_allclose(np.cos(w), np.cos(h), atol=1e-12)
    np.testing.assert_allclose(np.sin(w), np.sin(h), atol=1e-12)
    assert w[0] == -np.pi and w[1] == -np.pi  # [-π, π): π maps to -π
    assert w[4] == 0.2 and w[6] == -1e-17  # in range: bit-exact


@given(st.floats(min_value=-1e6, max_value=1e6, allow_nan=False))
def test_wrap_angle_property(a: float) -> None:
    w = float(wrap_angle(a))
    assert -math.pi <= w < math.pi
    assert math.isclose(math.cos(w), math.cos(a), abs_tol=1e-6)
    assert math.isclose(math.sin(w), math.sin(a), abs_tol=1e-6)


def test_heading_sign_positive_turns_towards_plus_y() -> None:
    # a constant positive heading rate from heading 0 moves the car towards +y: the one sign convention
    n, dt = 31, 0.1
    y = np.stack([np.linspace(0.0, 0.5, n), np.zeros(n)], axis=1)
    traj = to_kinematic(y, dt, 0.0, 0.0, 0.0, 10.0)
    assert traj[-1, 2] > 0.5 and traj[-1, 3] == pytest.approx(0.5)


def test_primitive_trajectory_matches_rollout_plus_kinematics() -> None:
    lib = toy_library()
    goal, dur, dt = np.array([0.05, 1.0]), 3.0, 0.1
    start = np.array([5.0, -2.0, 0.3, 20.0])
    traj = primitive_trajectory(lib, 2, goal, dur, start, dt)
    assert traj.shape == (31, 5)
    np.testing.assert_allclose(traj[0, 1:], start, atol=1e-12)
    # a DMP is near its goal at T, not on it (it converges after): within 10% of each goal here
    np.testing.assert_allclose(traj[-1, 3] - start[2], goal[0], rtol=0.1)
    np.testing.assert_allclose(traj[-1, 4] - start[3], goal[1], rtol=0.1)
    _, y, _ = lib.rollout([2], goal[None], [dur], dt, n_steps=31)
    np.testing.assert_array_equal(traj, to_kinematic(y[0], dt, *start))
