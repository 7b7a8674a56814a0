"""The change-point baseline: exact optimal partitioning equals ruptures' PELT; the penalty is chosen on the data."""

from __future__ import annotations

import numpy as np
import pytest

from mplib import PELTSegmenter, observations, planted_tracks
from mplib._changepoint import optimal_partition_l2


@pytest.mark.parametrize("pen", [0.5, 3.0, 20.0])
def test_optimal_partition_equals_ruptures_pelt(pen):
    ruptures = pytest.importorskip("ruptures")
    p = planted_tracks(6, seed=1)
    for trk in p.tracks:
        x = observations(trk)
        x = x / x.std(axis=0)
        ours = optimal_partition_l2(x, pen, 4).tolist()
        theirs = ruptures.Pelt(model="l2", min_size=4, jump=1).fit(x).predict(pen=pen)[:-1]
        assert ours == theirs


def test_optimal_partition_finds_planted_mean_shifts():
    rng = np.random.default_rng(0)
    x = np.concatenate([rng.normal(m, 0.1, (30, 2)) for m in (0.0, 2.0, -1.0)])
    assert optimal_partition_l2(x, 1.0, 4).tolist() == [30, 60]


def test_pelt_segmenter_chooses_a_penalty_from_the_grid():
    p = planted_tracks(10, seed=2)
    seg = PELTSegmenter(5, penalties=(2.0, 20.0), seed=0).fit(p.tracks)
    assert seg.penalty_ in (2.0, 20.0) and set(seg.penalty_scores_) == {2.0, 20.0}
    assert seg.penalty_scores_[seg.penalty_] == min(seg.penalty_scores_.values())  # BIC
    assert len(seg.library_) == seg.n_primitives_ == 5
    again = seg.segment(p.tracks)
    for s, t in zip(again, seg.segmentations_, strict=True):
        np.testing.assert_array_equal(s.cuts, t.cuts)
