"""The residual noise model: AR(2) profile statistics against dense algebra, and ``residual_corr="auto"``."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mplib import (
    DMPConfig,
    MotionPrimitiveLibrary,
    ParameterError,
    ProbabilisticSegmenter,
    SegmenterConfig,
    learn,
    planted_tracks,
)
from mplib._kernel import (
    Model,
    _design,
    ar_autocorrelation,
    best_noise,
    candidate_statistics,
    noise_grid,
    noise_statistics,
    residual_correlation,
)

CFG = DMPConfig(n_basis=6)


def _lag_one(roots: tuple[float, float]) -> float:
    return float(ar_autocorrelation(roots, 1)[1])


def test_noise_statistics_are_the_dense_quadratic_forms_and_log_dets():
    """Σ rᵀC⁻¹r and Σ log det C per primitive and dimension, against residuals built and inverted densely."""
    p = planted_tracks(3, seed=2, config=CFG)
    cand = candidate_statistics(p.tracks, p.candidate_cuts, 2, CFG, 0.0)
    rng = np.random.default_rng(0)
    m, k1 = 2, CFG.n_basis + 1
    model = Model(log_prior=np.log([0.5, 0.5]), mu=rng.normal(0, 0.5, (m, 2, k1)), load=np.zeros((m, 2, k1, 0)),
                  sig2=np.ones((m, 2)), gmu=np.zeros((m, 2)), gs2=np.ones((m, 2)), vmu=np.full(m, 10.0),
                  vs2=np.ones(m), speed_ref=(10.0, 3.0))
    sel = np.flatnonzero((cand.span == 1) & (cand.n > 3))
    labels = rng.integers(0, m, sel.size)
    grid = [(0.0, 0.0), (0.9, 0.0), (0.8, 0.5), (0.99, 0.95)]
    stats = noise_statistics(cand, sel, labels, model, p.tracks, CFG, grid)
    offsets = np.concatenate([[0], np.cumsum([t.n for t in p.tracks])])
    theta = np.concatenate([t.heading for t in p.tracks])
    speed = np.concatenate([t.speed for t in p.tracks])
    for q, roots in enumerate(grid):
        want = np.zeros((2, m, 3))
        for s, lab in zip(sel, labels, strict=True):
            n = int(cand.n[s])
            agoal, design = _design(n, CFG)
            a = offsets[cand.track[s]] + cand.a[s]
            y = np.stack([theta[a:a + n] - theta[a], speed[a:a + n] - speed[a]], axis=1)
            corr = residual_correlation(n - 2, roots)
            for d in range(2):
                r = y[1:-1, d] - y[-1, d] * agoal - cand.eta[s, d] * design @ model.mu[lab, d]
                want[d, lab] += [r @ np.linalg.solve(corr, r), n - 2, np.linalg.slogdet(corr)[1]]
        np.testing.assert_allclose(stats[q], want, rtol=1e-6, atol=1e-9)


def test_best_noise_maximises_the_profile_likelihood():
    """With σ² at its maximum Q/N, the chosen pair has the highest Gaussian log-likelihood of the grid."""
    grid = noise_grid()
    assert len(grid) == 91 and (0.0, 0.0) in grid and (0.99, 0.99) in grid
    assert all(r1 >= r2 for r1, r2 in grid)
    rng = np.random.default_rng(1)
    stats = np.zeros((len(grid), 2, 3, 3))
    stats[..., 0] = rng.uniform(1.0, 2.0, (len(grid), 2, 3))
    stats[..., 1] = 100.0
    stats[..., 2] = rng.uniform(-5.0, 0.0, (len(grid), 2, 3))
    stats[17, 0, :, 0] = 0.1  # a much smaller residual for pair 17 in Δθ, and pair 40 in Δv
    stats[40, 1, :, 0] = 0.1
    noise, prof = best_noise(stats, grid, (1e-6, 1e-6))
    assert noise == (grid[17], grid[40])
    q, d = 17, 0
    sig2 = stats[q, d, :, 0] / 100.0
    manual = -0.5 * np.sum(100.0 * (np.log(2 * math.pi * sig2) + 1.0) + stats[q, d, :, 2])
    assert prof[q, d] == pytest.approx(manual)


def test_auto_noise_finds_white_noise_on_white_planted_tracks():
    p = planted_tracks(20, seed=7)
    seg = ProbabilisticSegmenter(SegmenterConfig(n_primitives=5, residual_corr="auto"), seed=0).fit(
        p.tracks, p.candidate_cuts)
    assert all(_lag_one(r) <= 0.5 for r in seg.noise_), seg.noise_
    assert seg.library_.segmentation.residual_corr == seg.noise_
    kept = sum(len(set(s.cuts.tolist()) & set(t.tolist())) for s, t in zip(seg.segmentations_, p.true_cuts,
                                                                          strict=True))
    assert kept == sum(len(t) for t in p.true_cuts) == sum(s.n2 for s in seg.segmentations_)


def test_auto_noise_recovers_planted_ar2_noise_and_is_deterministic(tmp_path):
    """Planted AR(2) noise with roots (0.9, 0.5) (lag-one correlation 0.966): "auto" finds it to within 0.05."""
    planted = (0.9, 0.5)
    p = planted_tracks(20, seed=7, noise_roots=planted)
    cfg = SegmenterConfig(n_primitives=5, residual_corr="auto")
    seg = ProbabilisticSegmenter(cfg, seed=0).fit(p.tracks, p.candidate_cuts)
    for roots in seg.noise_:
        assert abs(_lag_one(roots) - _lag_one(planted)) <= 0.05, seg.noise_
    assert seg.noise_ != cfg.noise_start
    again = ProbabilisticSegmenter(cfg, seed=0).fit(p.tracks, p.candidate_cuts)
    assert again.noise_ == seg.noise_
    assert [s.cuts.tolist() for s in again.segmentations_] == [s.cuts.tolist() for s in seg.segmentations_]
    path = tmp_path / "lib.json"
    seg.library_.save(path)
    assert MotionPrimitiveLibrary.load(path).segmentation.residual_corr == seg.noise_


def test_planted_ar2_noise_has_unit_variance_and_the_planted_autocorrelation():
    from mplib._synth import _ar_noise

    x = _ar_noise(np.random.default_rng(4), 200_000, (0.9, 0.5))
    assert x.std() == pytest.approx(1.0, abs=0.05)
    x = x - x.mean()
    np.testing.assert_allclose([float(x[k:] @ x[:len(x) - k] / (x @ x)) for k in range(4)],
                               ar_autocorrelation((0.9, 0.5), 3), atol=0.02)
    with pytest.raises(ParameterError, match="noise_roots"):
        planted_tracks(2, noise_roots=(1.0, 0.0))


def test_learn_takes_named_noise_models():
    p = planted_tracks(8, seed=3)
    lib, _ = learn(p.tracks, n_primitives=3, seed=0, noise="iid")
    assert lib.segmentation.residual_corr == ((0.0, 0.0), (0.0, 0.0))
    lib, _ = learn(p.tracks, n_primitives=3, seed=0, noise="ar1")
    assert lib.segmentation.residual_corr == ((0.9, 0.0), (0.99, 0.0))
    with pytest.raises(ParameterError, match="residual_corr"):
        learn(p.tracks, n_primitives=3, seed=0, noise="pink")
