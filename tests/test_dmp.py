"""Tests of the DMP representation (mplib._dmp)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mplib._conventions import to_kinematic
from mplib._dmp import (
    DMPBatch,
    DMPConfig,
    basis_functions,
    deviations,
    dmp_fit,
    dmp_integrate,
    dmp_rollout,
    dmp_rollout_each,
    estimate_yd0,
    forcing_scale,
    retarget,
)
from mplib.errors import ParameterError

CFG = DMPConfig()
DT = 0.1  # [s], the NGSIM sample step


def smooth_demo(n: int, dh: float = 0.3, dv: float = -2.0, bump: float = 0.0) -> np.ndarray:
    """A turn-like heading change plus a speed change (and an optional lane-change heading bump)."""
    s = np.linspace(0.0, 1.0, n)
    heading = dh * (10 * s**3 - 15 * s**4 + 6 * s**5) + bump * np.sin(np.pi * s) ** 2 * np.sin(2 * np.pi * s)
    speed = dv * (3 * s**2 - 2 * s**3)
    return np.stack([heading, speed], axis=1)


def lane_change_heading(n: int, amp: float = 0.06) -> np.ndarray:
    """Heading up then down, back exactly to zero; speed constant (g == y0 in both dimensions)."""
    s = np.linspace(0.0, 1.0, n)
    heading = amp * np.sin(2 * np.pi * s) * np.sin(np.pi * s) ** 2
    heading[[0, -1]] = 0.0
    return np.stack([heading, np.zeros(n)], axis=1)


def random_batch(rng: np.random.Generator, b: int = 4, scale: float = 30.0) -> DMPBatch:
    return DMPBatch(weights=rng.normal(size=(b, 2, CFG.n_basis)) * scale, y0=rng.normal(size=(b, 2)) * 0.1,
                    goal=rng.normal(size=(b, 2)), duration=rng.uniform(1.0, 3.0, b),
                    yd0=rng.normal(size=(b, 2)))


# ---------------------------------------------------------------------------------------------------------
# configuration and inputs


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"n_basis": 0}, "The 'n_basis' parameter of DMPConfig must be an int in [2, 200]. Got 0 instead."),
    ({"n_basis": 2.5}, "The 'n_basis' parameter of DMPConfig must be an int in [2, 200]. Got 2.5 instead."),
    ({"n_basis": True}, "must be an int in [2, 200]"),
    ({"alpha_y": -1.0}, "The 'alpha_y' parameter of DMPConfig must be a finite float > 0. Got -1.0 instead."),
    ({"beta_y": float("nan")}, "'beta_y' parameter of DMPConfig must be a finite float > 0"),
    ({"alpha_z": 0}, "'alpha_z' parameter of DMPConfig must be a finite float > 0. Got 0 instead."),
    ({"eta_min": (0.05,)}, "'eta_min' parameter of DMPConfig must be a pair of finite floats > 0"),
    ({"eta_min": (0.05, 0.0)}, "'eta_min' parameter of DMPConfig must be a pair"),
    ({"fit_method": "ols"}, "The 'fit_method' parameter of DMPConfig must be one of ['lstsq', 'lwr']. "
                            "Got 'ols' instead."),
    ({"ridge": -1e-3}, "The 'ridge' parameter of DMPConfig must be a finite float >= 0. Got -0.001 instead."),
])
def test_config_validation(kwargs: dict, message: str) -> None:
    with pytest.raises(ParameterError) as info:
        DMPConfig(**kwargs)
    assert message in str(info.value)
    assert isinstance(info.value, ValueError)


def test_config_round_trip_and_normalisation() -> None:
    cfg = DMPConfig(n_basis=np.int64(12), eta_min=[0.1, 1], alpha_y=24)  # type: ignore[arg-type]
    assert cfg.n_basis == 12 and isinstance(cfg.n_basis, int)
    assert cfg.eta_min == (0.1, 1.0) and cfg.alpha_y == 24.0
    assert DMPConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(ParameterError, match="Unknown DMPConfig field"):
        DMPConfig.from_dict({"n_bases": 3})


def test_bad_inputs() -> None:
    with pytest.raises(ParameterError, match="shape"):
        dmp_fit([np.zeros((1, 2))], DT)
    with pytest.raises(ParameterError, match="shape"):
        dmp_fit([np.zeros((5, 3))], DT)
    with pytest.raises(ParameterError, match="'dt' parameter of dmp_fit"):
        dmp_fit([np.zeros((5, 2))], -0.1)
    with pytest.raises(ParameterError, match="'yd0' parameter of dmp_fit"):
        dmp_fit([np.zeros((5, 2))], DT, yd0=np.zeros((2, 2)))
    with pytest.raises(ParameterError, match="'duration' field of DMPBatch must be > 0"):
        DMPBatch(np.zeros((1, 2, 20)), np.zeros((1, 2)), np.zeros((1, 2)), np.zeros(1))
    with pytest.raises(ParameterError, match="'goal' field of DMPBatch must have shape"):
        DMPBatch(np.zeros((1, 2, 20)), np.zeros((1, 2)), np.zeros((2, 2)), np.ones(1))
    batch = dmp_fit([smooth_demo(20)], DT)
    with pytest.raises(ParameterError, match="basis functions"):
        dmp_rollout(batch, DT, DMPConfig(n_basis=10))
    with pytest.raises(ParameterError, match="'dt' parameter of dmp_rollout"):
        dmp_rollout(batch, 0.0)
    with pytest.raises(ParameterError, match="'substeps' parameter"):
        dmp_integrate(batch, DT, substeps=0)


def test_forcing_scale_and_basis() -> None:
    eta = forcing_scale(np.array([[0.0, 3.0], [-0.3, -4.0]]), np.zeros((2, 2)), CFG)
    np.testing.assert_allclose(eta, [[0.05, np.hypot(3.0, 0.5)], [np.hypot(0.3, 0.05), np.hypot(4.0, 0.5)]])
    # basis: partition of unity times z, centres evenly spaced in time
    z = np.exp(-CFG.alpha_z * np.linspace(0, 1, 50))
    phi = basis_functions(z, CFG)
    np.testing.assert_allclose(phi.sum(axis=1), z, rtol=1e-12)
    peak_times = np.argmax(basis_functions(np.exp(-CFG.alpha_z * np.linspace(0, 1, 191)), CFG)
                           / np.exp(-CFG.alpha_z * np.linspace(0, 1, 191))[:, None], axis=0)
    assert np.all(np.diff(peak_times) > 0)
    np.testing.assert_allclose(np.diff(peak_times), 10, atol=1)


# ---------------------------------------------------------------------------------------------------------
# dynamics


def test_integrator_is_fourth_order() -> None:
    rng = np.random.default_rng(1)
    batch = random_batch(rng)
    t_end = 2.0
    ref_dt = 0.04 / 64
    _, y_ref, _ = dmp_integrate(batch, 0.04, CFG, n_steps=int(round(t_end / 0.04)) + 1, substeps=64)
    errors = []
    for sub in (1, 2, 4):
        _, y, _ = dmp_integrate(batch, 0.04, CFG, n_steps=int(round(t_end / 0.04)) + 1, substeps=sub)
        errors.append(np.abs(y - y_ref).max())
    ratios = np.array(errors[:-1]) / np.array(errors[1:])
    assert np.all(ratios > 12.0) and np.all(ratios < 24.0), (errors, ratios, ref_dt)


def test_tabulated_rollout_matches_integrator_past_duration() -> None:
    rng = np.random.default_rng(2)
    batch = random_batch(rng, b=5)
    dt = 0.02
    n = int(round(5.0 * batch.duration.max() / dt))  # reaches s = 5 > tabulated range for every row
    t, y, yd = dmp_rollout(batch, dt, CFG, n_steps=n)
    t2, y2, yd2 = dmp_integrate(batch, dt, CFG, n_steps=n, substeps=16)
    np.testing.assert_array_equal(t, t2)
    scale = np.abs(y).max()
    assert np.abs(y - y2).max() < 1e-6 * scale
    assert np.abs(yd - yd2).max() < 1e-6 * np.abs(yd).max()


def test_goal_convergence() -> None:
    rng = np.random.default_rng(3)
    batch = random_batch(rng, b=6, scale=100.0)
    dt = 0.05
    n = int(round(6.0 * batch.duration.max() / dt))
    _, y, yd = dmp_rollout(batch, dt, CFG, n_steps=n)
    np.testing.assert_allclose(y[:, -1], batch.goal, atol=1e-6)
    np.testing.assert_allclose(yd[:, -1], 0.0, atol=1e-5)


def test_initial_state_and_velocity_honoured() -> None:
    rng = np.random.default_rng(4)
    batch = random_batch(rng, b=3)
    for fn in (dmp_rollout, dmp_integrate):
        _, y, yd = fn(batch, 1e-4, CFG, n_steps=3)
        np.testing.assert_allclose(y[:, 0], batch.y0, atol=1e-12)
        np.testing.assert_allclose(yd[:, 0], batch.yd0, atol=1e-9)
        # the early slope follows yd0
        np.testing.assert_allclose((y[:, 1] - y[:, 0]) / 1e-4, batch.yd0, atol=0.01 * np.abs(batch.yd0).max())
    demo = smooth_demo(30)
    given = np.array([[0.2, -0.5]])
    fitted = dmp_fit([demo], DT, yd0=given)
    np.testing.assert_array_equal(fitted.yd0, given)
    _, y, yd = dmp_rollout(fitted, DT)
    np.testing.assert_allclose(yd[0, 0], given[0])
    assert np.abs(y[0] - demo).max() < 0.01  # the forcing term absorbs an unusual start velocity


def test_estimate_yd0() -> None:
    t = np.arange(12) * DT
    demo = np.stack([0.3 * t - 0.2 * t**2, -1.0 * t], axis=1)
    np.testing.assert_allclose(estimate_yd0(demo, DT), [0.3, -1.0], atol=1e-12)
    np.testing.assert_allclose(estimate_yd0(demo[:2], DT), (demo[1] - demo[0]) / DT)
    np.testing.assert_allclose(dmp_fit([demo], DT).yd0[0], [0.3, -1.0], atol=1e-12)


# ---------------------------------------------------------------------------------------------------------
# fitting


@pytest.mark.parametrize("method", ["lstsq", "lwr"])
def test_fit_reconstructs_smooth_demo(method: str) -> None:
    cfg = DMPConfig(fit_method=method)  # type: ignore[arg-type]
    demo = smooth_demo(31)
    batch = dmp_fit([demo], DT, cfg)
    np.testing.assert_allclose(batch.duration, [3.0])
    np.testing.assert_array_equal(batch.goal[0], demo[-1])
    _, y, _ = dmp_rollout(batch, DT, cfg)
    assert y.shape == (1, 31, 2)
    tol = np.array([0.3, 2.0]) * (0.01 if method == "lstsq" else 0.08)
    assert np.all(np.abs(y[0] - demo).max(axis=0) < tol)


def test_lstsq_recovers_planted_primitive() -> None:
    rng = np.random.default_rng(5)
    truth = random_batch(rng, b=3, scale=20.0)
    truth = retarget(truth, y0=np.zeros((3, 2)))
    dt = 0.05
    segs = []
    for i in range(3):
        n = int(round(truth.duration[i] / dt)) + 1
        truth_i = retarget(truth.select([i]), duration=(n - 1) * dt)
        _, y, _ = dmp_rollout(truth_i, dt, CFG, n_steps=n)
        segs.append(y[0])
    fitted = dmp_fit(segs, dt, CFG, yd0=truth.yd0)
    for i, seg in enumerate(segs):
        _, y, _ = dmp_rollout(fitted.select([i]), dt, CFG, n_steps=len(seg))
        assert np.abs(y[0] - seg).max() < 1e-4 * np.abs(seg).max()


def test_batch_equals_loop_and_is_deterministic() -> None:
    rng = np.random.default_rng(6)
    segs = [smooth_demo(int(n), dh=rng.normal() * 0.3, dv=rng.normal(), bump=rng.normal() * 0.05)
            + rng.normal(size=(int(n), 2)) * 0.003 for n in rng.integers(5, 60, size=25)]
    dts = rng.uniform(0.05, 0.15, size=len(segs))
    for method in ("lstsq", "lwr"):
        cfg = DMPConfig(fit_method=method)  # type: ignore[arg-type]
        batch = dmp_fit(segs, dts, cfg)
        again = dmp_fit(segs, dts, cfg)
        np.testing.assert_array_equal(batch.weights, again.weights)
        for i, seg in enumerate(segs):
            alone = dmp_fit([seg], dts[i], cfg)
            np.testing.assert_allclose(alone.weights[0], batch.weights[i], rtol=1e-10, atol=1e-9)
            np.testing.assert_allclose(alone.duration[0], batch.duration[i])
            np.testing.assert_allclose(alone.yd0[0], batch.yd0[i])
    # roll-out of a batch equals roll-outs of its rows
    batch = dmp_fit(segs, DT)
    _, y, yd = dmp_rollout(batch, DT)
    for i in (0, 7, 24):
        _, yi, ydi = dmp_rollout(batch.select([i]), DT, n_steps=y.shape[1])
        np.testing.assert_allclose(yi[0], y[i], atol=1e-12)
        np.testing.assert_allclose(ydi[0], yd[i], atol=1e-12)
    each_y, each_yd = dmp_rollout_each(batch, DT)
    for i, seg in enumerate(segs):
        assert each_y[i].shape == seg.shape
        np.testing.assert_allclose(each_y[i], y[i, : len(seg)], atol=1e-12)
        np.testing.assert_allclose(each_yd[i], yd[i, : len(seg)], atol=1e-12)


# ---------------------------------------------------------------------------------------------------------
# retargeting and the lane-change scaling


def normalised_shape(batch: DMPBatch, n: int = 101) -> np.ndarray:
    """(y - y0) / eta against s in [0, 1] on n points, shape (B, n, 2)."""
    out = []
    for i in range(len(batch)):
        dt = float(batch.duration[i]) / (n - 1)
        _, y, _ = dmp_rollout(batch.select([i]), dt, CFG, n_steps=n)
        eta = forcing_scale(batch.goal[i], batch.y0[i], CFG)
        out.append((y[0] - batch.y0[i]) / eta)
    return np.array(out)


def ratio(batch: DMPBatch) -> np.ndarray:
    return (batch.goal[0] - batch.y0[0]) / forcing_scale(batch.goal[0], batch.y0[0], CFG)


def test_retargeting_keeps_shape_and_reaches_goal() -> None:
    demo = smooth_demo(31, dh=0.4, dv=-1.5)
    batch = dmp_fit([demo], DT, yd0=np.zeros((1, 2)))
    base = normalised_shape(batch)[0]
    for goal, dur in (((0.6, -3.0), 2.0), ((0.25, -1.0), 4.5), ((0.5, -2.0), 3.0)):
        new = retarget(batch, goal=goal, duration=dur)
        n = int(round(dur / DT)) + 1
        _, y, _ = dmp_rollout(new, DT, CFG, n_steps=n)
        assert np.all(np.abs(y[0, -1] - goal) < 0.01 * np.abs(goal))
        shape = normalised_shape(new)[0]
        # the forced part scales with eta exactly, the spring part with (g - y0): the change of (g - y0)/eta
        # bounds the change of the normalised shape (zero when eta_min is negligible against g - y0)
        bound = np.abs(ratio(new) - ratio(batch))
        assert np.all(np.abs(shape - base).max(axis=0) < bound + 0.005)


def test_lane_change_heading_bump_is_represented_and_retargeted() -> None:
    demo = lane_change_heading(41, amp=0.06)  # g == y0 exactly: the paper's (g - y0) scaling would be zero
    batch = dmp_fit([demo], DT)
    assert np.all(batch.goal == batch.y0)
    np.testing.assert_allclose(forcing_scale(batch.goal, batch.y0, CFG), [list(CFG.eta_min)])
    _, y, _ = dmp_rollout(batch, DT)
    assert np.abs(y[0, :, 0] - demo[:, 0]).max() < 0.02 * 0.06
    assert np.all(np.abs(batch.weights) < 1e4)
    # retarget to another duration and a small residual heading: the bump survives with its amplitude
    for dur, goal_h in ((2.5, 0.0), (6.0, 0.0), (4.0, 0.01)):
        new = retarget(batch, goal=(goal_h, 0.0), duration=dur)
        n = int(round(dur / DT)) + 1
        _, y, _ = dmp_rollout(new, DT, CFG, n_steps=n)
        head = y[0, :, 0]
        assert head.max() > 0.8 * demo[:, 0].max() and head.min() < 0.8 * demo[:, 0].min() + goal_h
        assert abs(head[-1] - goal_h) < 0.002
        assert np.argmax(head) < np.argmin(head)  # up first, then down, as demonstrated


def test_with_zero_forcing_the_bump_would_be_lost() -> None:
    """Sanity check of the test above: weights matter (a zero-weight primitive has no bump)."""
    batch = dmp_fit([lane_change_heading(41)], DT)
    flat = DMPBatch(np.zeros_like(batch.weights), batch.y0, batch.goal, batch.duration, batch.yd0)
    _, y, _ = dmp_rollout(flat, DT)
    assert np.abs(y[0, :, 0]).max() < 0.3 * 0.06


# ---------------------------------------------------------------------------------------------------------
# kinematics and deviations


def test_to_kinematic() -> None:
    n = 51
    dt = 0.1
    straight = np.zeros((n, 2))
    traj = to_kinematic(straight, dt, x0=1.0, y0=2.0, theta0=0.0, v0=10.0)
    assert traj.shape == (n, 5)
    np.testing.assert_allclose(traj[:, 0], np.arange(n) * dt)
    np.testing.assert_allclose(traj[:, 1], 1.0 + 10.0 * traj[:, 0])
    np.testing.assert_allclose(traj[:, 2], 2.0)
    # constant yaw rate at constant speed: a circle arc of radius v / omega (trapezoid, small error)
    omega, v = 0.3, 5.0
    arc = np.stack([omega * np.arange(n) * dt, np.zeros(n)], axis=1)
    traj = to_kinematic(arc[None], dt, x0=[0.0], y0=[0.0], theta0=[np.pi / 2], v0=[v])[0]
    radius = v / omega
    centre = np.array([-radius, 0.0])
    np.testing.assert_allclose(np.hypot(traj[:, 1] - centre[0], traj[:, 2] - centre[1]), radius, rtol=2e-3)
    np.testing.assert_allclose(traj[:, 3], np.pi / 2 + arc[:, 0])
    # the speed never goes negative
    braking = np.stack([np.zeros(n), -np.linspace(0, 8, n)], axis=1)
    traj = to_kinematic(braking, dt, 0.0, 0.0, 0.0, 5.0)
    assert traj[:, 4].min() == 0.0 and np.all(np.diff(traj[:, 1]) >= 0)


def test_deviations() -> None:
    n = 40
    t = np.arange(n) * DT
    demo = np.stack([np.sin(t), t**2], axis=1)
    dev = deviations(demo, demo + np.array([0.1, -0.2]), DT)
    np.testing.assert_allclose(dev["d_pos"], [0.1, 0.2])
    np.testing.assert_allclose(dev["d_vel"], [0.0, 0.0], atol=1e-12)
    dev = deviations(demo, demo + np.stack([0.5 * t, -2.0 * t], axis=1), DT)
    np.testing.assert_allclose(dev["d_vel"], [0.5, 2.0])
    np.testing.assert_allclose(dev["d_pos"], [0.5 * t.mean(), 2.0 * t.mean()])
    batched = deviations(np.stack([demo, demo]), np.stack([demo, demo + 1.0]), DT)
    assert batched["d_pos"].shape == (2, 2)
    np.testing.assert_allclose(batched["d_pos"][1], [1.0, 1.0])


# ---------------------------------------------------------------------------------------------------------
# the Fig. 2 experiment on the bundled real data (same code as `mplib plot dmp`)


def test_fig2_on_real_segments(tmp_path: Path) -> None:
    import json
    import math

    from mplib import plot_fig2

    summary = plot_fig2(tmp_path, seed=3)
    assert (tmp_path / "fig2_dmp.png").stat().st_size > 50_000
    saved = json.loads((tmp_path / "fig2_dmp_config.json").read_text())
    assert saved["dmp_config"] == DMPConfig().to_dict() and saved["seed"] == 3
    turn, lane = summary["segments"]["turn"], summary["segments"]["lane_change"]
    assert turn["location"].startswith("USA_Lanker") and abs(turn["goal"][0]) >= math.radians(45)
    assert lane["location"].startswith("USA_US101") and abs(lane["lateral_shift_m"]) >= 2.5
    assert abs(lane["goal"][0]) <= 0.25 * math.radians(lane["max_abs_dtheta_deg"])
    # learned primitives follow the demonstrations closely (d_pos in [rad, m/s])
    assert turn["d_pos"][0] < 0.05 and lane["d_pos"][0] < 0.01
    assert turn["d_pos"][1] < 0.1 and lane["d_pos"][1] < 0.1
    for seg in (turn, lane):  # retargeted roll-outs end near their new goals at their new durations
        for r in seg["retargeted"]:
            assert np.all(np.abs(np.subtract(r["reached"], r["goal"])) < 0.05 * np.abs(r["goal"]) + 0.02)
