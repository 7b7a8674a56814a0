"""Library files, retargeting through the library, descriptions, EM-GMM baseline and held-out scoring."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from mplib import (
    EMGMMSegmenter,
    LibraryFileError,
    MotionPrimitiveLibrary,
    ParameterError,
    ProbabilisticSegmenter,
    SegmenterConfig,
    make_track,
    planted_tracks,
    score_library,
    toy_library,
)
from mplib._library import describe_primitive


@pytest.fixture(scope="module")
def planted():
    return planted_tracks(24, seed=5)


@pytest.fixture(scope="module")
def library(planted):
    seg = ProbabilisticSegmenter(SegmenterConfig(n_primitives=5), seed=0).fit(planted.tracks, planted.candidate_cuts)
    return seg.library_


def test_save_load_round_trip(tmp_path, library):
    path = library.save(tmp_path / "lib.json")
    loaded = MotionPrimitiveLibrary.load(path)
    assert len(loaded) == len(library)
    np.testing.assert_array_equal(loaded.prior, library.prior)
    assert loaded.config == library.config
    for p, q in zip(library.primitives, loaded.primitives, strict=True):
        np.testing.assert_array_equal(p.weights, q.weights)
        np.testing.assert_array_equal(p.goal_min, q.goal_min)
        assert p.description == q.description
    data = json.loads(path.read_text())
    assert data["format"] == "mplib-library" and data["version"] == 3
    assert loaded.segmentation == library.segmentation
    assert "segmentation" not in data["provenance"]  # model state lives in the typed config, not provenance
    assert data["provenance"]["method"] == "probs" and data["provenance"]["seed"] == 0


@pytest.mark.parametrize("damage, message", [
    (lambda t: t[: len(t) // 2], "truncated"),
    (lambda t: "garbage\x00" + t, "corrupted"),
    (lambda t: t.replace('"version": 3', '"version": 99'), "version 99"),
    (lambda t: t.replace('"likelihood": "fixed"', '"likelihood": "magic"'), "segmentation"),
    (lambda t: t.replace('"format": "mplib-library"', '"format": "other"'), "not an mplib library"),
    (lambda t: t.replace('"weights"', '"wheights"', 1), "weights"),
    (lambda t: t.replace('"duration_min"', '"duration_min": -1, "x"', 1), "duration"),
])
def test_damaged_files_give_clear_errors(tmp_path, library, damage, message):
    path = library.save(tmp_path / "lib.json")
    path.write_text(damage(path.read_text()))
    with pytest.raises(LibraryFileError, match=message) as info:
        MotionPrimitiveLibrary.load(path)
    assert str(path) in str(info.value) and "\n" not in str(info.value)


def test_a_large_residual_noise_round_trips_and_an_unloadable_library_is_never_written(tmp_path, library):
    """``--noise auto`` learned noise_std[1] = 74 on the bundled data (a near-unit-root AR(2)): it saves and loads.

    A library the loader would refuse is not written at all, and the error names the field.
    """
    data = json.loads(library.save(tmp_path / "noisy.json").read_text())
    data["primitives"][0]["noise_std"] = [0.5, 74.13]
    lib = MotionPrimitiveLibrary.from_dict(data)
    loaded = MotionPrimitiveLibrary.load(lib.save(tmp_path / "noisy.json"))
    np.testing.assert_array_equal(loaded.primitives[0].noise_std, [0.5, 74.13])
    prims = [dataclasses.replace(p, duration_max=1e6) if i == 1 else p for i, p in enumerate(lib.primitives)]
    lib = MotionPrimitiveLibrary(lib.config, prims, lib.prior, lib.dt, lib.provenance, segmentation=lib.segmentation)
    with pytest.raises(LibraryFileError, match=r"not written.*primitives\[1\]\.duration_max") as info:
        lib.save(tmp_path / "bad.json")
    assert "\n" not in str(info.value)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["noisy.json"]  # no file, no temporary left behind


def test_missing_file(tmp_path):
    with pytest.raises(LibraryFileError, match="no such library file"):
        MotionPrimitiveLibrary.load(tmp_path / "nope.json")


def test_retargeted_rollout_reaches_goal_at_duration(library):
    m = len(library)
    goals = np.array([[0.3, -1.0], [-0.5, 2.0], [0.0, 0.0], [1.0, 0.5], [0.05, -3.0]])[:m]
    durations = np.linspace(2.0, 6.0, m)
    t, y, _ = library.rollout(np.arange(m), goals, durations, dt=0.05)
    for j in range(m):
        k = int(round(durations[j] / 0.05))
        eta = np.sqrt(goals[j] ** 2 + np.asarray(library.config.eta_min) ** 2)
        np.testing.assert_array_less(np.abs(y[j, k] - goals[j]), 0.05 * eta)
        np.testing.assert_allclose(y[j, 0], 0.0, atol=1e-12)


def test_rollout_rejects_bad_parameters(library):
    with pytest.raises(ParameterError, match="Primitive indices"):
        library.rollout([len(library)], [[0.0, 0.0]], [2.0], 0.1)
    with pytest.raises(ParameterError, match="finite"):
        library.rollout([0], [[math.nan, 0.0]], [2.0], 0.1)
    with pytest.raises(ParameterError, match="positive"):
        library.rollout([0], [[0.0, 0.0]], [0.0], 0.1)


def test_log_prior_speed_prefers_primitives_learned_at_that_speed(library):
    fast = max(range(len(library)), key=lambda m: library.primitives[m].v_init_mean)
    slow = min(range(len(library)), key=lambda m: library.primitives[m].v_init_mean)
    v_fast = library.primitives[fast].v_init_mean
    lp = library.log_prior_speed([fast, slow], v_fast)
    assert lp.shape == (2,) and np.all(np.isfinite(lp))
    assert lp[0] - math.log(library.prior[fast]) >= lp[1] - math.log(library.prior[slow])


@pytest.mark.parametrize("goal, peak, expected", [
    ((math.radians(85), -4.0), 0.0, "left turn 85°, slowing 4.0 m/s"),
    ((math.radians(-30), 0.0), 0.0, "right turn 30°, steady speed"),
    ((0.0, 1.0), math.radians(5), "lane change left (peak 5°), speeding up 1.0 m/s"),
    ((math.radians(0.5), 0.1), math.radians(0.6), "straight, steady speed"),
])
def test_descriptions(goal, peak, expected):
    assert describe_primitive(np.array(goal), 10.0, 3.0, peak).startswith(expected)


def test_toy_library_is_deterministic():
    a, b = toy_library(seed=0), toy_library.__wrapped__(seed=0)
    assert len(a) == 8
    for p, q in zip(a.primitives, b.primitives, strict=True):
        np.testing.assert_array_equal(p.weights, q.weights)


def test_emgmm_cuts_where_the_label_changes():
    # two clearly separated regimes in [Δθ, v]: slow straight, then fast; EM-GMM must cut at the change
    t = np.arange(120) * 0.1
    v = np.where(t < 6.0, 5.0, 20.0) + np.random.default_rng(0).normal(0, 0.05, t.size)
    heading = np.zeros_like(t)
    x = np.cumsum(v) * 0.1
    track = make_track("L", "S", "0", t, x, np.zeros_like(t), heading, v)
    gm = EMGMMSegmenter(2, seed=0).fit([track])
    seg = gm.segmentations_[0]
    assert seg.cuts.tolist() == [60]
    assert len(set(seg.labels.tolist())) == 2
    assert len(gm.library_) == 2


def test_emgmm_over_segments_noisy_real_data(bundled):
    tracks = bundled[0][::20]
    gm = EMGMMSegmenter(8, seed=0).fit(tracks)
    probs = ProbabilisticSegmenter(SegmenterConfig(n_primitives=8, n_init=1), seed=0).fit(tracks)
    # the paper's point: per-point clustering cuts far more often than the probabilistic segmentation
    assert sum(s.n2 for s in gm.segmentations_) > 2 * sum(s.n2 for s in probs.segmentations_)


def test_score_on_planted_tracks(library):
    held_out = planted_tracks(10, seed=99)
    result = score_library(library, held_out.tracks)
    for key in ("n_segments", "d_pos_m", "d_pos_p95_m", "d_vel_mps", "d_pos_shapefree_m",
                "d_pos_p95_shapefree_m", "d_vel_shapefree_mps", "loglik_per_point"):
        assert key in result and np.isfinite(result[key])
    assert result["n_segments"] > 20
    # the generating shapes are in the library: reconstructions must be far better than shape-free ones
    assert result["d_pos_m"] < 0.3 * result["d_pos_shapefree_m"]
    assert result["d_pos_p95_m"] >= result["d_pos_m"]


def test_version_1_files_load_with_their_legacy_segmentation(tmp_path, library):
    data = library.to_dict()
    data["version"] = 1
    seg = data.pop("segmentation")
    for p in data["primitives"]:
        p.pop("shape_factors")
    data["provenance"] = {"segmentation": {"p_c": 0.25, "max_span": 5, "speed_ref": seg["speed_ref"],
                                           "cuts": seg["cuts"], "goal_std": [[0.1, 0.1]]}}
    path = tmp_path / "v1.json"
    path.write_text(json.dumps(data))
    old = MotionPrimitiveLibrary.load(path)
    assert old.segmentation.p_c == 0.25 and old.segmentation.max_span == 5
    assert old.segmentation.likelihood == "fixed"
    assert all(p.shape_factors.shape[0] == 0 for p in old.primitives)
    # a version-1 file without the legacy record gets the defaults
    data["provenance"] = {}
    path.write_text(json.dumps(data))
    assert MotionPrimitiveLibrary.load(path).segmentation.p_c == 0.5


def test_version_2_files_load_their_ar1_noise_as_ar2_roots(tmp_path, library):
    """A version-2 file stores residual_corr as the AR(1) pair [φ_Δθ, φ_Δv]; it reads as roots (φ, 0)."""
    data = library.to_dict()
    data["version"] = 2
    data["segmentation"]["residual_corr"] = [0.9, 0.99]
    path = tmp_path / "v2.json"
    path.write_text(json.dumps(data))
    old = MotionPrimitiveLibrary.load(path)
    assert old.segmentation.residual_corr == ((0.9, 0.0), (0.99, 0.0))
    data["segmentation"]["residual_corr"] = [0.9, 1.5]
    path.write_text(json.dumps(data))
    with pytest.raises(LibraryFileError, match="residual_corr"):
        MotionPrimitiveLibrary.load(path)
