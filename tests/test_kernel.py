"""The segmentation kernel against brute force: the marginal family likelihood, AR(1)/AR(2) whitening, statistics."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.stats import multivariate_normal

from mplib import DMPConfig, ParameterError, make_track, planted_tracks
from mplib._config import _check_corr
from mplib._kernel import (
    Model,
    SuffStats,
    _ar_filter,
    _ar_logdet,
    _design,
    ar_autocorrelation,
    candidate_statistics,
    log_likelihood,
    residual_correlation,
    suff_stats,
)

CFG = DMPConfig(n_basis=6)


def _track(seed: int, n: int = 23):
    rng = np.random.default_rng(seed)
    t = np.arange(n) * 0.1
    heading = 0.3 + np.cumsum(rng.normal(0, 0.01, n))
    speed = 10 + np.cumsum(rng.normal(0, 0.05, n))
    x = np.cumsum(speed * np.cos(heading)) * 0.1
    y = np.cumsum(speed * np.sin(heading)) * 0.1
    return make_track("L", "S", str(seed), t, x, y, heading, speed)


def _model(rank: int, seed: int = 0) -> Model:
    rng = np.random.default_rng(seed)
    m, k1 = 3, CFG.n_basis + 1
    return Model(log_prior=np.log(np.full(m, 1 / m)), mu=rng.normal(0, 0.5, (m, 2, k1)),
                 load=rng.normal(0, 0.3, (m, 2, k1, rank)), sig2=rng.uniform(0.5, 2, (m, 2)) * [[1e-4, 1e-2]],
                 gmu=rng.normal(0, 0.1, (m, 2)), gs2=rng.uniform(0.01, 0.1, (m, 2)),
                 vmu=rng.uniform(8, 12, m), vs2=rng.uniform(0.5, 2, m), speed_ref=(10.0, 3.0))


@pytest.mark.parametrize("rank, phi", [(0, 0.0), (1, 0.0), (2, 0.0), (1, 0.8), (0, 0.9),
                                       (0, ((0.8, 0.5), (0.99, 0.95))), (1, ((0.7, 0.7), (0.9, 0.0)))])
def test_segment_likelihood_is_the_gaussian_marginal(rank, phi):
    """log p(s|φ_m) from the sufficient statistics equals the dense Gaussian density of the interior samples."""
    trk = _track(1)
    cand = candidate_statistics([trk], [np.array([], dtype=np.intp)], 1, CFG, phi)
    assert cand.size == 1
    model = _model(rank)
    ll, _, _ = log_likelihood(cand, model)
    n = trk.n
    agoal, design = _design(n, CFG)
    y = np.stack([trk.heading - trk.heading[0], trk.speed - trk.speed[0]], axis=1)
    goal = y[-1]
    roots = _check_corr("test", phi)
    for m in range(model.m):
        total = 0.0
        for d in range(2):
            corr = residual_correlation(n - 2, roots[d])
            r = y[1:-1, d] - goal[d] * agoal
            eta = cand.eta[0, d]
            lm = design @ model.load[m, d]  # (n-2, r)
            cov = model.sig2[m, d] * corr + eta**2 * lm @ lm.T
            total += multivariate_normal(eta * design @ model.mu[m, d], cov).logpdf(r)
            total += -0.5 * math.log(2 * math.pi * model.gs2[m, d]) - 0.5 * (goal[d] - model.gmu[m, d]) ** 2 \
                / model.gs2[m, d]
        v = trk.speed[0]
        total += -0.5 * (math.log(model.vs2[m]) + (v - model.vmu[m]) ** 2 / model.vs2[m])
        total -= -math.log(3.0) - 0.5 * ((v - 10.0) / 3.0) ** 2
        assert ll[0, m] == pytest.approx(total, rel=1e-9, abs=1e-7)


def test_residual_correlation_reduces_to_iid_with_a_shared_start():
    np.testing.assert_allclose(residual_correlation(5, 0.0), np.eye(5) + 1.0)
    c = residual_correlation(6, 0.7)
    assert np.all(np.linalg.eigvalsh(c) > 0)
    # r_i = e_i - e_0 with e AR(1): Var(r_1) = 2 (1 - φ)
    assert c[0, 0] == pytest.approx(2 * (1 - 0.7))


def test_ar2_autocorrelation_matches_a_long_simulation():
    """ρ(k) of the AR(2) with roots (0.9, 0.6) against the sample autocorrelation of 400k simulated steps."""
    rng = np.random.default_rng(0)
    a1, a2 = 1.5, -0.54
    e = rng.standard_normal(400_000)
    x = np.zeros_like(e)
    for t in range(2, len(e)):  # a plain loop: the reference must not share code with the implementation
        x[t] = a1 * x[t - 1] + a2 * x[t - 2] + e[t]
    x = x[1000:] - x[1000:].mean()
    sample = [float(np.dot(x[k:], x[:len(x) - k]) / np.dot(x, x)) for k in range(6)]
    np.testing.assert_allclose(ar_autocorrelation((0.9, 0.6), 5), sample, atol=0.01)
    np.testing.assert_allclose(ar_autocorrelation(0.7, 4), 0.7 ** np.arange(5))


def test_ar2_whitening_filter_inverts_the_stationary_correlation():
    """F R Fᵀ = I (so FᵀF = R⁻¹) and log det R from the filter's variances, against the dense Toeplitz matrix."""
    from scipy.linalg import toeplitz

    for roots in ((0.8, 0.5), (0.99, 0.95), (0.6, 0.0)):
        r = toeplitz(ar_autocorrelation(roots, 11)[:12])
        f = _ar_filter(np.eye(12), roots)
        np.testing.assert_allclose(f @ r @ f.T, np.eye(12), atol=1e-9)
        assert _ar_logdet(12, roots) == pytest.approx(np.linalg.slogdet(r)[1], rel=1e-9)


def test_residual_noise_forms_are_normalised_and_checked():
    assert _check_corr("x", 0.9) == ((0.9, 0.0), (0.9, 0.0))
    assert _check_corr("x", (0.9, 0.99)) == ((0.9, 0.0), (0.99, 0.0))
    assert _check_corr("x", [[0.5, 0.8], [0.99, 0.95]]) == ((0.8, 0.5), (0.99, 0.95))
    for bad in (1.0, (0.9,), ((0.9, 1.2), 0.5), ((0.9, 0.5, 0.1), 0.5), "0.9", True):
        with pytest.raises(ParameterError, match="residual_corr"):
            _check_corr("x", bad)


def test_statistics_add_across_partitions():
    p = planted_tracks(6, seed=2)
    cuts = p.candidate_cuts
    whole = candidate_statistics(p.tracks, cuts, 3, CFG)
    rng = np.random.default_rng(0)
    omega = rng.uniform(0, 1, (whole.size, 3))
    ez = rng.normal(0, 1, (whole.size, 3, 2, 1))
    ezz = ez[..., None] * ez[..., None, :] + 0.5
    full = suff_stats(whole, omega, 1, ez, ezz)
    parts = []
    for lo, hi in ((0, 2), (2, 6)):
        c = candidate_statistics(p.tracks[lo:hi], cuts[lo:hi], 3, CFG)
        sel = np.isin(whole.track, np.arange(lo, hi))
        parts.append(suff_stats(c, omega[sel], 1, ez[sel], ezz[sel]))
    total = SuffStats.total(parts)
    for name in ("nm", "pts", "rr", "h", "rhs", "g1", "g2", "v1", "v2"):
        np.testing.assert_allclose(getattr(total, name), getattr(full, name), rtol=1e-10, atol=1e-12)
