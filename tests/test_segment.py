"""Probabilistic segmentation: exact E-step, planted-truth recovery, EM monotonicity, no length bias."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from mplib import NotFittedError, ParameterError, ProbabilisticSegmenter, SegmenterConfig, planted_tracks
from mplib._kernel import (
    candidate_statistics,
    e_step,
    forward_backward,
    logsumexp,
    model_from_library,
    segment_log_prior,
    viterbi,
)
from mplib._segment import segment_with_library


@pytest.fixture(scope="module")
def planted():
    return planted_tracks(30, seed=7)


@pytest.fixture(scope="module")
def fitted(planted):
    seg = ProbabilisticSegmenter(SegmenterConfig(n_primitives=5), seed=0)
    return seg.fit(planted.tracks, planted.candidate_cuts)


def _precision_recall(found, truth, tol=1):
    tp = fp = fn = 0
    for f, t in zip(found, truth, strict=True):
        f, t = np.asarray(f), np.asarray(t)
        matched_f = np.array([np.any(np.abs(t - x) <= tol) for x in f], dtype=bool)
        matched_t = np.array([np.any(np.abs(f - x) <= tol) for x in t], dtype=bool)
        tp += int(matched_t.sum())
        fn += int((~matched_t).sum())
        fp += int((~matched_f).sum())
    return tp / max(tp + fp, 1), tp / max(tp + fn, 1)


def test_recovers_planted_cut_points(planted, fitted):
    n_spurious = sum(len(c) - len(t) for c, t in zip(planted.candidate_cuts, planted.true_cuts, strict=True))
    assert n_spurious > 20  # the test is only meaningful if there is over-segmentation to undo
    prec, rec = _precision_recall([s.cuts for s in fitted.segmentations_], planted.true_cuts)
    assert prec >= 0.9 and rec >= 0.9, (prec, rec)


def test_recovers_planted_primitives(planted, fitted):
    # each true primitive's segments should land mostly on one learned primitive, and vice versa
    pairs = []
    for seg, tc, lab in zip(fitted.segmentations_, planted.true_cuts, planted.labels, strict=True):
        if not np.array_equal(seg.cuts, tc):
            continue
        pairs.extend(zip(lab.tolist(), seg.labels.tolist(), strict=True))
    pairs_arr = np.array(pairs)
    assert len(pairs_arr) > 50
    purity = []
    for true_m in np.unique(pairs_arr[:, 0]):
        learned = pairs_arr[pairs_arr[:, 0] == true_m, 1]
        purity.append(np.bincount(learned).max() / len(learned))
    assert min(purity) >= 0.9, purity
    assert len({np.bincount(pairs_arr[pairs_arr[:, 0] == m, 1]).argmax() for m in np.unique(pairs_arr[:, 0])}) \
        == len(np.unique(pairs_arr[:, 0]))


def test_learned_shapes_describe_the_planted_ones(fitted):
    text = " | ".join(p.description for p in fitted.library_.primitives)
    assert "left turn" in text and "right turn" in text and "lane change left" in text
    assert "speeding up" in text and "slowing" in text


def test_em_log_likelihood_never_decreases(fitted):
    ll = np.asarray(fitted.log_likelihood_)
    assert len(ll) >= 3
    assert np.all(np.diff(ll) >= -1e-7 * np.abs(ll[:-1])), np.diff(ll)


def test_no_systematic_preference_for_more_or_fewer_segments():
    """p(s|φ) compares segmentations fairly: under the true primitives, neither cuts nor merges are favoured."""
    clean = planted_tracks(20, spurious_per_segment=0.0, seed=3)
    truth = ProbabilisticSegmenter(SegmenterConfig(n_primitives=5), seed=0).fit(clean.tracks, clean.true_cuts)
    # every true cut offered and nothing else: a bias towards fewer segments would merge some
    same = segment_with_library(truth.library_, clean.tracks, clean.true_cuts)
    assert sum(s.n2 for s in same) == sum(len(t) for t in clean.true_cuts)
    # three spurious cuts per segment on average: a bias towards more segments would keep some
    noisy = planted_tracks(20, spurious_per_segment=3.0, seed=3)
    assert sum(len(c) for c in noisy.candidate_cuts) > 3 * sum(len(t) for t in noisy.true_cuts)
    found = segment_with_library(truth.library_, noisy.tracks, noisy.candidate_cuts, max_span=20)
    prec, rec = _precision_recall([s.cuts for s in found], noisy.true_cuts, tol=0)
    assert prec >= 0.97 and rec >= 0.97, (prec, rec)
    # and full EM from the initial segmentation, with no true cut offered twice: n2 matches the truth
    seg = ProbabilisticSegmenter(SegmenterConfig(n_primitives=5), seed=0).fit(clean.tracks, clean.candidate_cuts)
    assert sum(s.n2 for s in seg.segmentations_) == sum(len(t) for t in clean.true_cuts)


def _brute_force(cand, score, n_boundaries, max_span):
    """Posterior of every candidate by enumerating all subsets of interior boundaries."""
    index = {(int(i), int(s)): q for q, (i, s) in enumerate(zip(cand.i, cand.span, strict=True))}
    logs, members = [], []
    for mask in itertools.product([0, 1], repeat=n_boundaries - 2):
        active = [0] + [k + 1 for k, on in enumerate(mask) if on] + [n_boundaries - 1]
        spans = np.diff(active)
        if np.any(spans > max_span):
            continue
        qs = [index[(a, int(s))] for a, s in zip(active[:-1], spans, strict=True)]
        logs.append(sum(score[q] for q in qs))
        members.append(qs)
    logs_arr = np.array(logs)
    log_z = float(logsumexp(logs_arr, axis=0))
    post = np.zeros(cand.size)
    for lg, qs in zip(logs_arr, members, strict=True):
        post[qs] += math.exp(lg - log_z)
    return post, log_z, members[int(np.argmax(logs_arr))]


@pytest.mark.parametrize("max_span", [2, 3, 10])
def test_forward_backward_is_exact(planted, fitted, max_span):
    tracks = planted.tracks[:3]
    cuts = [c[:7] for c in planted.candidate_cuts[:3]]  # at most 2^7 subsets per track
    cand = candidate_statistics(tracks, cuts, max_span, fitted.library_.config)
    model = model_from_library(fitted.library_)
    est = e_step(cand, model, 0.3, max_span)
    log_z, score = est.log_z, est.score
    alpha, log_z2 = forward_backward(cand, score, max_span)
    chosen = viterbi(cand, score, max_span)
    for t in range(len(tracks)):
        sel = np.flatnonzero(cand.track == t)
        sub = candidate_statistics([tracks[t]], [cuts[t]], max_span, fitted.library_.config)
        post, lz, best = _brute_force(sub, score[sel], int(cand.n_boundaries[t]), max_span)
        np.testing.assert_allclose(alpha[sel], post, atol=1e-9)
        assert log_z[t] == pytest.approx(lz, rel=1e-10)
        assert sorted(np.flatnonzero(chosen[sel]).tolist()) == sorted(best)
    np.testing.assert_allclose(log_z, log_z2)


def test_segment_prior_is_the_papers():
    p_c = 0.3
    spans = np.arange(1, 6)
    np.testing.assert_allclose(np.exp(segment_log_prior(spans, p_c)), (1 - p_c) ** (spans - 1) * p_c)
    assert np.exp(segment_log_prior(np.arange(1, 2000), p_c)).sum() == pytest.approx(1.0)


def test_same_seed_same_library(planted):
    a = ProbabilisticSegmenter(SegmenterConfig(n_primitives=4, n_init=2), seed=11).fit(planted.tracks[:12],
                                                                                       planted.candidate_cuts[:12])
    b = ProbabilisticSegmenter(SegmenterConfig(n_primitives=4, n_init=2), seed=11).fit(planted.tracks[:12],
                                                                                       planted.candidate_cuts[:12])
    np.testing.assert_array_equal(a.library_.prior, b.library_.prior)
    for p, q in zip(a.library_.primitives, b.library_.primitives, strict=True):
        np.testing.assert_array_equal(p.weights, q.weights)
    assert a.log_likelihood_ == b.log_likelihood_


def test_segment_with_library_matches_training_segmentation(planted, fitted):
    again = segment_with_library(fitted.library_, planted.tracks, planted.candidate_cuts)
    for s, t in zip(again, fitted.segmentations_, strict=True):
        np.testing.assert_array_equal(s.cuts, t.cuts)
        np.testing.assert_array_equal(s.labels, t.labels)


def test_bic_picks_a_size_from_the_range(planted):
    cfg = SegmenterConfig(n_primitives=None, bic_range=(2, 5), n_init=1)
    seg = ProbabilisticSegmenter(cfg, seed=0).fit(planted.tracks[:15], planted.candidate_cuts[:15])
    assert set(seg.bic_) == {2, 5}
    assert len(seg.library_) == min(seg.bic_, key=seg.bic_.get)
    assert len(seg.library_) == 5  # five planted primitives: two components cannot explain them


def test_outputs_per_track(fitted, planted):
    for s, trk in zip(fitted.segmentations_, planted.tracks, strict=True):
        assert s.bounds[0, 0] == 0 and s.bounds[-1, 1] == trk.n - 1
        np.testing.assert_array_equal(s.bounds[1:, 0], s.bounds[:-1, 1])
        assert len(s.labels) == len(s.posterior) == s.n2 + 1
        assert np.all((s.posterior > 0) & (s.posterior <= 1 + 1e-12))
        assert set(s.cuts.tolist()) <= set(s.initial_cuts.tolist())
    lib = fitted.library_
    assert lib.prior.sum() == pytest.approx(1.0)
    for p in lib.primitives:
        assert np.all(p.goal_min <= p.goal_mean + 1e-9) and np.all(p.goal_mean <= p.goal_max + 1e-9)
        assert 0 < p.duration_min <= p.duration_max


def test_parameter_errors_and_unfitted():
    with pytest.raises(ParameterError, match="p_c"):
        SegmenterConfig(p_c=0.0)
    with pytest.raises(ParameterError, match="max_span"):
        SegmenterConfig(max_span=0)
    assert SegmenterConfig(p_c=0.01).p_c == 0.01  # below the default annealing start: still valid
    with pytest.raises(ParameterError, match="residual_corr"):
        SegmenterConfig(residual_corr=1.0)
    with pytest.raises(NotFittedError):
        ProbabilisticSegmenter().segment([])
    with pytest.raises(ParameterError, match="at least one track"):
        ProbabilisticSegmenter().fit([])


def test_real_data_segmentation_is_sensible(bundled):
    tracks = bundled[0][::8]
    seg = ProbabilisticSegmenter(SegmenterConfig(n_primitives=8, n_init=1), seed=0).fit(tracks)
    n1 = sum(s.n1 for s in seg.segmentations_)
    n2 = sum(s.n2 for s in seg.segmentations_)
    assert 0 < n2 <= n1
    assert np.all(np.diff(seg.log_likelihood_) >= -1e-7 * np.abs(np.asarray(seg.log_likelihood_[:-1])))


@pytest.fixture(scope="module")
def split_lane_changes():
    """Lane changes of different amplitudes, each split by a spurious candidate cut at its heading peak."""
    p = planted_tracks(30, seed=7, peak_cuts=True, amplitude_spread=0.3, spurious_per_segment=0.5)
    lc = p.names.index("lane_change_left")
    inner = []
    for tc, cc, lab in zip(p.true_cuts, p.candidate_cuts, p.labels, strict=True):
        starts, ends = np.concatenate([[0], tc]), np.concatenate([tc, [np.iinfo(np.intp).max]])
        inner.append({int(c) for c in cc for a, b, m in zip(starts, ends, lab, strict=True) if m == lc and a < c < b})
    assert sum(map(len, inner)) >= 40  # every lane change carries its peak cut
    return p, inner


def _kept(seg, inner):
    return sum(len(set(s.cuts.tolist()) & cuts) for s, cuts in zip(seg.segmentations_, inner, strict=True))


def test_planted_lane_changes_split_at_the_heading_peak_are_merged(split_lane_changes):
    p, inner = split_lane_changes
    seg = ProbabilisticSegmenter(SegmenterConfig(n_primitives=5), seed=0).fit(p.tracks, p.candidate_cuts)
    assert _kept(seg, inner) <= 0.05 * sum(map(len, inner))
    assert any(d.startswith("lane change left") for d in (q.description for q in seg.library_.primitives))
    # the cause of the "pieces" optimum: with i.i.d. residuals a smooth misfit (another amplitude) costs
    # so much evidence that the pieces win; with AR(1) residuals (the default) the whole manoeuvre wins
    iid = ProbabilisticSegmenter(SegmenterConfig(n_primitives=5, residual_corr=0.0), seed=0).fit(
        p.tracks, p.candidate_cuts)
    assert _kept(iid, inner) >= 0.3 * sum(map(len, inner))


def test_planted_distinct_primitives_are_not_merged(split_lane_changes):
    p, _ = split_lane_changes
    for likelihood in ("fixed", "family"):
        seg = ProbabilisticSegmenter(SegmenterConfig(n_primitives=5, likelihood=likelihood), seed=0).fit(
            p.tracks, p.candidate_cuts)
        prec, rec = _precision_recall([s.cuts for s in seg.segmentations_], p.true_cuts, tol=0)
        assert rec >= 0.95 and prec >= 0.95, (likelihood, prec, rec)
