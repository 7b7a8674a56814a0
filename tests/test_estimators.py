"""One estimator contract for both segmenters, and map-reduce learning equal to in-process learning."""

from __future__ import annotations

import functools
import pickle

import numpy as np
import pytest

from mplib import (
    EMGMMSegmenter,
    NotFittedError,
    ParameterError,
    ProbabilisticSegmenter,
    SegmenterConfig,
    libraries_close,
    planted_tracks,
)
from mplib._parallel import LocalMapper

M = 5  # planted primitives


def _probs(likelihood, **kw):
    cfg = SegmenterConfig(n_primitives=M, n_init=2, max_iter=20, likelihood=likelihood)
    return ProbabilisticSegmenter(cfg, **kw)


FACTORIES = {
    "probs-fixed": functools.partial(_probs, "fixed"),
    "probs-family": functools.partial(_probs, "family"),
    "emgmm": lambda **kw: EMGMMSegmenter(M, max_iter=40, **kw),
}


@pytest.fixture(scope="module")
def data():
    return planted_tracks(12, seed=3)


def _same_segmentations(a, b):
    assert len(a) == len(b)
    for s, t in zip(a, b, strict=True):
        np.testing.assert_array_equal(s.cuts, t.cuts)
        np.testing.assert_array_equal(s.labels, t.labels)


@pytest.mark.parametrize("name", sorted(FACTORIES))
def test_estimator_contract(name, data):
    make = FACTORIES[name]
    est = make(seed=4)
    # use before fit
    with pytest.raises(NotFittedError):
        est.segment(data.tracks[:2])
    assert not [k for k in vars(est) if k.endswith("_") and not k.startswith("_")]  # nothing learned yet
    # fit returns self; learned state ends in an underscore; one name for the number of primitives
    assert est.fit(data.tracks) is est
    assert len(est.library_) == est.n_primitives_ == M
    assert len(est.segmentations_) == len(data.tracks)
    first = est.library_
    # refit of the same object is deterministic
    est.fit(data.tracks)
    assert libraries_close(first, est.library_)
    # the same seed in another object gives the same result
    other = make(seed=4).fit(data.tracks)
    assert libraries_close(first, other.library_)
    _same_segmentations(est.segmentations_, other.segmentations_)
    # pickling round-trips, fitted state included
    back = pickle.loads(pickle.dumps(est))
    assert libraries_close(back.library_, est.library_)
    _same_segmentations(back.segment(data.tracks[:4]), est.segment(data.tracks[:4]))


def test_init_stores_hyperparameters_and_fit_validates(data):
    bad_gmm = EMGMMSegmenter(0)  # no validation in __init__
    assert bad_gmm.n_primitives == 0
    with pytest.raises(ParameterError, match="n_primitives"):
        bad_gmm.fit(data.tracks)
    bad = ProbabilisticSegmenter("not a config")
    assert bad.config == "not a config"
    with pytest.raises(ParameterError, match="config"):
        bad.fit(data.tracks)
    with pytest.raises(ParameterError, match="initial segments"):
        ProbabilisticSegmenter(SegmenterConfig(n_primitives=400)).fit(data.tracks[:1])


def _load_slice(part, tracks):
    return [tracks[i] for i in part]


@pytest.mark.parametrize("likelihood", ["fixed", "family"])
def test_partitions_give_the_same_library(data, likelihood):
    cfg = SegmenterConfig(n_primitives=M, n_init=3, max_iter=15, likelihood=likelihood)
    whole = ProbabilisticSegmenter(cfg, seed=1).fit(data.tracks)
    parts = [range(0, 3), range(3, 3), range(3, 8), range(8, 12)]  # one empty partition
    load = functools.partial(_load_slice, tracks=data.tracks)
    split = ProbabilisticSegmenter(cfg, seed=1).fit_partitions(parts, load, LocalMapper())
    assert libraries_close(whole.library_, split.library_, rtol=1e-6, atol=1e-8)
    _same_segmentations(whole.segmentations_, split.segmentations_)
    np.testing.assert_allclose(whole.log_likelihood_, split.log_likelihood_, rtol=1e-9)
    assert split.library_.provenance["n_partitions"] == 4


class _RecordingMapper(LocalMapper):
    """Records the pickled size of what each map returns, to check that only small statistics come back."""

    def __init__(self):
        self.returned = []

    def map(self, fn, handles, *args):
        out = super().map(fn, handles, *args)
        self.returned.append((fn.__name__, len(pickle.dumps(out))))
        return out


def test_em_iterations_return_only_small_statistics():
    data = planted_tracks(24, seed=8)
    mapper = _RecordingMapper()
    cfg = SegmenterConfig(n_primitives=M, n_init=1, max_iter=4)
    ProbabilisticSegmenter(cfg, seed=0).fit_partitions([range(0, 12), range(12, 24)],
                                                       functools.partial(_load_slice, tracks=data.tracks), mapper)
    em = [size for name, size in mapper.returned if name == "partition_em_stats"]
    assert len(em) >= 2
    k1 = cfg.dmp.n_basis + 1
    per_partition = 8 * (2 * M * k1 * k1 + 50 * M)  # the normal matrices dominate: ~2 M (K+1)^2 floats
    assert max(em) < 2 * per_partition + 4096
