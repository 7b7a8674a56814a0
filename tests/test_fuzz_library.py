"""Hostile library files through every command that reads one: exit 2, one line naming the file, bounded cost.

The cases of issue 8 (duration_max 1e6, weights 1e300, an inverted goal range, deep nesting, a BOM) and
hypothesis-generated mutations of a valid file. Commands run in-process through ``mplib.cli.main``.
"""

from __future__ import annotations

import copy
import json
import math
import time
import tracemalloc
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mplib import MotionPrimitiveLibrary, planted_tracks, primitive_trajectory, write_log
from mplib._conventions import MAX_SPEED_MPS
from mplib._validation import MAX_DURATION_S, MAX_JSON_DEPTH, check_library_envelope
from mplib.cli import main
from mplib.errors import LibraryFileError

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "mplib" / "data" / "default_library.json"


@pytest.fixture(scope="module")
def base() -> dict:
    return json.loads(SHIPPED.read_text())


@pytest.fixture(scope="module")
def log(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("fuzzlog") / "small.csv"
    write_log(path, planted_tracks(3, seed=4).tracks)
    return path


def _mutate(data: dict, path: tuple, value) -> dict:
    out = copy.deepcopy(data)
    node = out
    for key in path[:-1]:
        node = node[key]
    node[path[-1]] = value
    return out


def _write(tmp_path: Path, data, name: str = "lib.json") -> Path:
    p = tmp_path / name
    p.write_text(json.dumps(data) if not isinstance(data, str) else data)
    return p


def _commands(lib: Path, log: Path) -> list[list[str]]:
    return [["library", "show", str(lib)], ["score", str(log), "--library", str(lib)],
            ["segment", str(log), "--library", str(lib)],
            ["evaluate", "--env", "highway-fast-v0", "--policy", "primitives", "--library", str(lib), "-n", "1"]]


def _assert_exit_2_one_line(capsys, argv, needle: str) -> None:
    assert main(argv) == 2, argv
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    assert needle in err, err


CASES = {
    "duration_max 1e6": ((("primitives", 0, "duration_max"), 1e6), "duration_max"),
    "weights 1e300": ((("primitives", 2, "weights", 0, 3), 1e300), "weights"),
    "inverted goal range": ((("primitives", 1, "goal_min", 1), 50.0), "goal_min"),
    "duration_min > duration_max": ((("primitives", 3, "duration_min"), 9.5), "duration_min"),
    "zero duration_min": ((("primitives", 3, "duration_min"), 0.0), "duration_min"),
    "dt 0": ((("dt",), 0.0), "dt"),
    "negative std": ((("primitives", 4, "goal_std", 0), -0.1), "goal_std"),
    "negative weights_std": ((("primitives", 4, "weights_std", 1, 2), -1.0), "weights_std"),
    "NaN weight": ((("primitives", 5, "weights", 1, 1), math.nan), "weights"),
    "infinite prior": ((("prior", 0), math.inf), "prior"),
    "speed 1e4": ((("primitives", 6, "v_init_mean"), 1e4), "v_init_mean"),
    "boolean dt": ((("dt",), True), "dt"),
    "huge unknown field": ((("primitives", 0, "new_field_of_v3"), [1.0, 1e12]), "new_field_of_v3"),
    # JSON null inside a number field loaded as nan and failed later, in a rollout, without the file's name (found by
    # the hypothesis test below)
    "null in yd0_mean": ((("primitives", 3, "yd0_mean", 1), None), "yd0_mean"),
    "null v_init_std": ((("primitives", 3, "v_init_std"), None), "v_init_std"),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_hostile_library_every_command_exit_2(case, base, log, tmp_path, capsys):
    (path, value), needle = CASES[case]
    lib = _write(tmp_path, _mutate(base, path, value))
    for argv in _commands(lib, log):
        _assert_exit_2_one_line(capsys, argv, str(lib))
    with pytest.raises(LibraryFileError, match=needle):
        MotionPrimitiveLibrary.load(lib)


def test_inverted_goal_range_message_names_both_fields(base, tmp_path):
    lib = _write(tmp_path, _mutate(base, ("primitives", 1, "goal_min", 1), 50.0))
    with pytest.raises(LibraryFileError, match=r"primitives\[1\]\.goal_min\[1\] = 50 is above primitives\[1\]"
                                               r"\.goal_max\[1\]"):
        MotionPrimitiveLibrary.load(lib)


def test_duration_cap_is_documented_bound(base, tmp_path):
    ok = _mutate(base, ("primitives", 0, "duration_max"), MAX_DURATION_S)
    MotionPrimitiveLibrary.load(_write(tmp_path, ok))
    over = _mutate(base, ("primitives", 0, "duration_max"), MAX_DURATION_S * 1.01)
    with pytest.raises(LibraryFileError, match=r"duration_max = 10.1 is outside \(0, 10\]"):
        MotionPrimitiveLibrary.load(_write(tmp_path, over))


def test_moderate_weights_that_overshoot_fail_the_envelope(base, tmp_path):
    # every single number is in range, but the rolled-out speed change is not physical
    data = copy.deepcopy(base)
    data["primitives"][0]["weights"][1] = [9e5] * len(data["primitives"][0]["weights"][1])
    with pytest.raises(LibraryFileError, match=r"primitives\[0\] rolled out .* not physical"):
        MotionPrimitiveLibrary.from_dict(data, source="x.json")


@pytest.mark.parametrize("depth", [MAX_JSON_DEPTH + 1, 100_000])
def test_deep_nesting_is_refused_quickly(depth, log, tmp_path, capsys):
    lib = _write(tmp_path, "[" * depth + "]" * depth)
    t0 = time.perf_counter()
    for argv in _commands(lib, log)[:2]:
        _assert_exit_2_one_line(capsys, argv, "nested")
    assert time.perf_counter() - t0 < 10.0
    bracket_in_string = {"format": "mplib-library", "note": "[" * 10_000}
    with pytest.raises(LibraryFileError, match="version"):  # brackets inside strings do not count
        MotionPrimitiveLibrary.load(_write(tmp_path, json.dumps(bracket_in_string), "s.json"))


def test_bom_is_accepted(base, tmp_path, capsys):
    p = tmp_path / "bom.json"
    p.write_bytes(b"\xef\xbb\xbf" + json.dumps(base).encode())
    assert main(["library", "show", str(p), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["n_primitives"] == len(base["primitives"])


@pytest.mark.parametrize("content", [b"", b"{", b"\xff\xfe{}", b"[]", b'{"format": "mplib-library"}', b"NaN"])
def test_garbage_files(content, log, tmp_path, capsys):
    p = tmp_path / "g.json"
    p.write_bytes(content)
    for argv in _commands(p, log)[:3]:
        _assert_exit_2_one_line(capsys, argv, str(p))


def test_directory_as_library(log, tmp_path, capsys):
    _assert_exit_2_one_line(capsys, ["library", "show", str(tmp_path)], str(tmp_path))


def _physical(lib: MotionPrimitiveLibrary) -> None:
    """Every primitive at its range corners: speed within the clamp, finite, bounded cost."""
    for m, p in enumerate(lib.primitives):
        for g in ((p.goal_min[0], p.goal_max[1]), (p.goal_max[0], p.goal_min[1])):
            traj = primitive_trajectory(lib, m, g, p.duration_max, [0.0, 0.0, 0.0, 30.0], lib.dt)
            assert np.all(np.isfinite(traj)) and traj.shape[0] <= MAX_DURATION_S / 0.01 + 2
            assert np.all(traj[:, 4] <= MAX_SPEED_MPS) and np.all(traj[:, 4] >= 0)


_LEAVES = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-10**12, 10**12),
                    st.sampled_from([0, -1, 1e6, 1e300, -1e-300, 30.0, 10.0, 1e9]), st.booleans(), st.none(),
                    st.text(max_size=3), st.lists(st.floats(-1e3, 1e3), max_size=3))
_PATHS = st.sampled_from([
    ("dt",), ("prior", 0), ("primitives", 0, "duration_max"), ("primitives", 0, "duration_min"),
    ("primitives", 1, "goal_min", 0), ("primitives", 1, "goal_max", 1), ("primitives", 2, "weights", 0, 0),
    ("primitives", 2, "weights_std", 1, 5), ("primitives", 3, "v_init_mean"), ("primitives", 3, "yd0_mean", 1),
    ("primitives", 4, "noise_std", 0), ("primitives", 5, "n_segments"), ("dmp", "alpha_y"), ("dmp", "n_basis"),
    ("dmp", "eta_min", 1), ("primitives", 6, "goal_mean", 0), ("primitives", 7, "duration_std"),
])


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(mutations=st.lists(st.tuples(_PATHS, _LEAVES), min_size=1, max_size=3))
def test_hypothesis_library_files(mutations, base, tmp_path, capsys):
    data = base
    for path, value in mutations:
        data = _mutate(data, path, value)
    try:
        text = json.dumps(data)
    except ValueError:
        return
    lib_path = _write(tmp_path, text, "h.json")
    tracemalloc.start()
    t0 = time.perf_counter()
    rc = main(["library", "show", str(lib_path), "--json"])
    seconds = time.perf_counter() - t0
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    out, err = capsys.readouterr()
    assert seconds < 5.0 and peak < 200e6
    if rc == 0:
        json.loads(out, parse_constant=lambda c: pytest.fail(f"non-strict JSON constant {c}"))
        lib = MotionPrimitiveLibrary.load(lib_path)
        check_library_envelope(lib, "again")
        _physical(lib)
    else:
        assert rc == 2 and err.count("\n") == 1 and str(lib_path) in err and "Traceback" not in err, err


def test_valid_library_at_the_caps_keeps_an_env_step_bounded(base, tmp_path):
    """Durations at the cap: one env step simulates at most MAX_DURATION_S and stays below physical speed."""
    gym = pytest.importorskip("gymnasium")
    import sim  # noqa: F401  (registers the envs)

    data = copy.deepcopy(base)
    for p in data["primitives"]:
        p["duration_max"] = MAX_DURATION_S
    lib = MotionPrimitiveLibrary.from_dict(data, source="caps")
    env = gym.make("PrimitiveHighwayFast-v0", library=lib)
    env.reset(seed=0)
    m = int(np.argmax([p.goal_max[1] for p in lib.primitives]))
    p = lib.primitives[m]
    action = {"primitive": m, "goal": np.array(p.goal_max, dtype=np.float32),
              "duration": np.array([MAX_DURATION_S], dtype=np.float32)}
    tracemalloc.start()
    t0 = time.perf_counter()
    _, _, _, _, info = env.step(action)
    seconds = time.perf_counter() - t0
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    env.close()
    executed = np.asarray(info["executed"])
    assert executed[-1, 0] - executed[0, 0] <= MAX_DURATION_S + 1e-6
    assert np.all(executed[:, 4] <= MAX_SPEED_MPS)
    assert seconds < 10.0 and peak < 300e6  # a generous bound in a shared CI; measured ~0.2 s (see notes)
