from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mplib._cuts import (
    CutConfig,
    _merge_short,
    initial_cuts,
    segment_bounds,
    segment_coordinates,
    smooth_heading_rate,
)
from mplib._logs import make_track
from mplib.errors import ParameterError


def _track(heading, dt=0.1, speed=None):
    n = len(heading)
    t = np.arange(n) * dt
    v = np.full(n, 12.0) if speed is None else speed
    return make_track("L", "S", "1", t, v * t, 0 * t, heading, v)


# ----------------------------------------------------------------------------- config


def test_defaults():
    c = CutConfig()
    assert (c.smooth_window_s, c.polyorder) == (2.0, 2)
    assert 0 < c.dead_band_rad_s < 0.05 and 0 < c.min_segment_s <= 1.0


@pytest.mark.parametrize("kwargs, name", [
    ({"smooth_window_s": 0.0}, "smooth_window_s"),
    ({"smooth_window_s": float("nan")}, "smooth_window_s"),
    ({"polyorder": 0}, "polyorder"),
    ({"polyorder": 2.0}, "polyorder"),
    ({"dead_band_rad_s": -0.1}, "dead_band_rad_s"),
    ({"min_segment_s": "1"}, "min_segment_s"),
    ({"min_segment_s": True}, "min_segment_s"),
])
def test_config_validation(kwargs, name):
    with pytest.raises(ParameterError, match=f"'{name}' parameter of CutConfig") as exc:
        CutConfig(**kwargs)
    assert "Got" in str(exc.value)


# ----------------------------------------------------------------------------- smoothing


def test_smooth_rate_exact_for_polynomials():
    t = np.arange(80) * 0.1
    assert np.allclose(smooth_heading_rate(_track(0.3 + 0.05 * t)), 0.05, atol=1e-12)
    # polyorder 2 reproduces a quadratic exactly, including the ends (mode="interp")
    assert np.allclose(smooth_heading_rate(_track(0.01 * t**2)), 0.02 * t, atol=1e-10)


def test_smooth_rate_short_track_and_units():
    rate = smooth_heading_rate(_track(np.array([0.0, 0.1, 0.2, 0.3])))  # shorter than the window
    assert rate.shape == (4,) and np.allclose(rate, 1.0)  # [rad/s] at dt = 0.1 s
    rate = smooth_heading_rate(_track(np.array([0.0, 0.05])), CutConfig(polyorder=2))
    assert np.allclose(rate, 0.5)


# ----------------------------------------------------------------------------- planted truth


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_sine_rate_cuts_at_zero_crossings_default_config(seed):
    # heading rate 0.1 sin(2 pi t / 6): sign changes every 3 s; small position noise on the heading
    rng = np.random.default_rng(seed)
    dt, n = 0.1, 211
    t = np.arange(n) * dt
    heading = -0.1 * 6 / (2 * np.pi) * np.cos(2 * np.pi * t / 6) + rng.normal(0, 2e-4, n)
    cuts = initial_cuts(_track(heading))
    planted = np.arange(3.0, 21.0, 3.0)  # 3, 6, ..., 18 s; 21 s is the last sample
    assert len(cuts) == len(planted)
    assert np.all(np.abs(t[cuts] - planted) <= 0.15)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_bumps_with_straights_cut_in_the_middle(seed):
    # Gaussian bumps in the heading rate: + at 3 s, - at 7 s, - at 11 s, + at 15 s, straights between.
    rng = np.random.default_rng(seed)
    dt, n = 0.1, 181
    t = np.arange(n) * dt
    centres, signs = np.array([3.0, 7.0, 11.0, 15.0]), np.array([1, -1, -1, 1])
    rate = sum(s * 0.15 * np.exp(-0.5 * ((t - c) / 0.5) ** 2) for c, s in zip(centres, signs, strict=True))
    heading = np.cumsum(rate) * dt + rng.normal(0, 3e-3, n)
    cfg = CutConfig(dead_band_rad_s=0.01, min_segment_s=1.0)
    cuts = initial_cuts(_track(heading), cfg)
    # sign changes + -> - between 3 and 7 s (middle 5 s) and - -> + between 11 and 15 s (middle 13 s);
    # the two left bumps at 7 and 11 s share a sign: no cut between them
    assert np.allclose(t[cuts], [5.0, 13.0], atol=0.35)


@pytest.mark.parametrize("seed", [0, 1, 2, 3, 4])
def test_no_cuts_on_noisy_straight_drive(seed):
    rng = np.random.default_rng(seed)
    heading = 0.7 + rng.normal(0, 3e-3, 300)
    assert initial_cuts(_track(heading), CutConfig(dead_band_rad_s=0.01)).size == 0
    # default dead band with GNSS-grade noise
    assert initial_cuts(_track(0.7 + rng.normal(0, 1e-4, 300))).size == 0
    # without the dead band and the minimum duration, the same noise does produce cuts
    assert initial_cuts(_track(heading), CutConfig(dead_band_rad_s=0.0, min_segment_s=0.0)).size > 3


def test_no_cuts_while_standing():
    # a held heading gives a smoothed rate of rounding noise only (~1e-17 rad/s)
    n = 200
    speed = np.r_[np.full(50, 8.0), np.zeros(100), np.full(50, 8.0)]
    heading = np.r_[np.full(50, 1.0), np.random.default_rng(0).uniform(-3, 3, 100), np.full(50, 1.0)]
    tr = _track(heading, speed=speed)
    assert np.all(tr.heading == tr.heading[0])
    assert initial_cuts(tr).size == 0
    assert tr.n == n


def test_dead_band_crossing_placement_symmetric():
    # rate: +0.05 for 4 s, 0 for 3 s (inside the band), -0.05 for 4 s: cut in the middle of the band run
    dt = 0.1
    rate = np.r_[np.full(40, 0.05), np.zeros(31), np.full(40, -0.05)]
    heading = np.cumsum(rate) * dt
    cfg = CutConfig(smooth_window_s=0.5, dead_band_rad_s=0.01, min_segment_s=0.5)
    cuts = initial_cuts(_track(heading), cfg)
    assert cuts.tolist() == [55]  # middle of samples 40..70 (in band), up to the smoothing


def test_merge_short_drops_both_cuts_of_a_blip():
    # segments of 50, 3, 50 samples: the 3-sample reversal disappears with both its cuts
    assert _merge_short([50, 53], 104, 10) == []
    # a short first or last segment loses its only cut
    assert _merge_short([3, 60], 120, 10) == [60]
    assert _merge_short([40, 115], 120, 10) == [40]
    # shortest first: lengths [20, 4, 6, 40] -> the 4 merges with both neighbours: [30, 40]
    assert _merge_short([20, 24, 30], 71, 10) == [30]
    assert _merge_short([20, 24, 30], 71, 0) == [20, 24, 30]


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(3, 400),
       min_seg=st.floats(0.0, 3.0), band=st.floats(0.0, 0.05), window=st.floats(0.2, 4.0))
def test_cut_invariants_random_signals(seed, n, min_seg, band, window):
    rng = np.random.default_rng(seed)
    heading = np.cumsum(rng.normal(0, 0.02, n)) + np.cumsum(rng.normal(0, 0.002, n)).cumsum() * 0.1
    tr = _track(heading)
    cfg = CutConfig(smooth_window_s=window, dead_band_rad_s=band, min_segment_s=min_seg)
    cuts = initial_cuts(tr, cfg)
    assert cuts.dtype.kind == "i"
    assert np.all(np.diff(cuts) > 0)
    if cuts.size:
        assert cuts[0] >= 1 and cuts[-1] <= n - 2
    bounds = segment_bounds(cuts, n)
    assert np.all((bounds[:, 1] - bounds[:, 0]) * tr.dt >= min_seg - 1e-9) or cuts.size == 0
    assert np.array_equal(initial_cuts(tr, cfg), cuts)  # deterministic
    # every cut separates a positive from a negative heading-rate stretch (outside the band)
    rate = smooth_heading_rate(tr, cfg)
    # (samples strictly between two cuts; a cut sample itself may carry either sign)
    signs = [np.sign(rate[a + 1:b][np.abs(rate[a + 1:b]) > band]) for a, b in bounds]
    if min_seg == 0.0:
        for s in signs:
            assert s.size == 0 or np.all(s == s[0])


# ----------------------------------------------------------------------------- bounds, coordinates


def test_segment_bounds():
    assert segment_bounds([3, 7], 10).tolist() == [[0, 3], [3, 7], [7, 9]]
    assert segment_bounds(np.array([], dtype=int), 5).tolist() == [[0, 4]]
    assert segment_bounds([], 2).tolist() == [[0, 1]]
    for bad in ([0], [9], [5, 5], [6, 4], [[1, 2]], [1.5]):
        with pytest.raises(ParameterError, match="'cuts' parameter"):
            segment_bounds(bad, 10)
    with pytest.raises(ParameterError, match="'n' parameter"):
        segment_bounds([], 1)


def test_segment_coordinates():
    t = np.arange(30) * 0.1
    heading = 0.5 + 0.1 * t
    speed = 5 + t
    tr = make_track("L", "S", "1", t, t, t, heading, speed)
    v_init, y = segment_coordinates(tr, 4, 14)
    assert v_init == pytest.approx(speed[4])
    assert y.shape == (11, 2)
    assert np.array_equal(y[0], [0.0, 0.0])
    assert np.allclose(y[:, 0], heading[4:15] - heading[4])
    assert np.allclose(y[:, 1], speed[4:15] - speed[4])
    assert np.allclose(y[-1], [0.1, 1.0])  # goal g = y(b): 1 s of 0.1 rad/s and 1 m/s^2
    for a, b in ((5, 5), (-1, 3), (3, 30), (2.0, 5)):
        with pytest.raises(ParameterError):
            segment_coordinates(tr, a, b)  # type: ignore[arg-type]


def test_segments_tile_the_track(bundled):
    tr = bundled[0][5]
    bounds = segment_bounds(initial_cuts(tr), tr.n)
    total = sum(segment_coordinates(tr, int(a), int(b))[1][-1, 0] for a, b in bounds)
    assert total == pytest.approx(tr.heading[-1] - tr.heading[0])


# ----------------------------------------------------------------------------- bundled data


def _stats(tracks, cfg=None):
    cfg = cfg or CutConfig()
    n1, dur, segs = 0, 0.0, []
    for tr in tracks:
        cuts = initial_cuts(tr, cfg)
        n1 += cuts.size
        dur += tr.duration
        b = segment_bounds(cuts, tr.n)
        segs.extend((b[:, 1] - b[:, 0]) * tr.dt)
    return n1, 10 * n1 / dur, float(np.median(segs))


def test_bundled_ngsim_a_little_over_segmented(bundled):
    ngsim = [t for t in bundled[0] if t.location.startswith("USA_")]
    n1, per10, med = _stats(ngsim)
    # measured with the defaults: 2107 cuts, 3.25 per 10 s, median segment 1.5 s
    assert 1_700 <= n1 <= 2_600
    assert 3.0 <= per10 <= 6.0
    assert 1.3 <= med <= 3.0
    # far fewer than the raw zero crossings of the heading differences (~30 per 10 s)
    raw = sum(int(np.sum(np.diff(np.sign(np.diff(t.heading))[np.diff(t.heading) != 0]) != 0))
              for t in ngsim)
    assert raw > 5 * n1


def test_bundled_comma(bundled):
    (comma,) = [t for t in bundled[0] if t.location.startswith("comma")]
    n1, per10, med = _stats([comma])
    assert 15 <= n1 <= 50  # measured: 32 cuts in 59.7 s
    assert 1.2 <= med <= 4.0
