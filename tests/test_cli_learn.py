"""`mplib learn / segment / score / library show`: JSON contract and exit code 2 on bad input."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from mplib import planted_tracks, write_log
from mplib.cli import main


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    root = tmp_path_factory.mktemp("logs")
    train, test = root / "train.csv.gz", root / "test.csv"
    write_log(train, planted_tracks(16, seed=1).tracks)
    write_log(test, planted_tracks(6, seed=2).tracks)
    return train, test


@pytest.fixture(scope="module")
def lib(logs, tmp_path_factory):
    path = tmp_path_factory.mktemp("lib") / "lib.json"
    assert main(["learn", str(logs[0]), "-o", str(path), "--primitives", "5", "--seed", "3", "--quiet"]) == 0
    return path


def _json(capsys):
    out = capsys.readouterr().out
    assert out.count("\n") == 1, out
    return json.loads(out)


def test_learn_json(logs, tmp_path, capsys):
    path = tmp_path / "l.json"
    assert main(["learn", str(logs[0]), "-o", str(path), "--primitives", "4", "--json"]) == 0
    out = _json(capsys)
    assert out["n_primitives"] == 4 and out["method"] == "probs" and out["library"] == str(path)
    assert 0 < out["n2"] <= out["n1"] and len(out["primitives"]) == 4
    assert path.exists()


def test_learn_noise_auto_stores_the_estimated_roots(logs, tmp_path, capsys):
    """--noise auto writes the roots it estimated (not the AR(1) it starts from) and records the request."""
    from mplib import MotionPrimitiveLibrary
    from mplib._kernel import noise_grid

    path = tmp_path / "auto.json"
    assert main(["learn", str(logs[0]), "-o", str(path), "--primitives", "5", "--noise", "auto", "--json"]) == 0
    _json(capsys)
    lib = MotionPrimitiveLibrary.load(path)
    roots = lib.segmentation.residual_corr
    assert all(r in noise_grid() for r in roots) and roots != ((0.9, 0.0), (0.99, 0.0))
    assert lib.provenance["config"]["residual_corr"] == "auto"


def test_learn_emgmm(logs, tmp_path, capsys):
    assert main(["learn", str(logs[0]), "-o", str(tmp_path / "g.json"), "--method", "emgmm",
                 "--primitives", "3", "--json"]) == 0
    out = _json(capsys)
    assert out["method"] == "emgmm" and out["n_primitives"] == 3


def test_segment_with_library_and_emgmm(logs, lib, capsys):
    assert main(["segment", str(logs[1]), "--library", str(lib), "--json"]) == 0
    out = _json(capsys)
    assert out["n1"] == sum(t["n1"] for t in out["tracks"]) and out["n2"] == sum(t["n2"] for t in out["tracks"])
    assert len(out["tracks"]) == 6
    assert main(["segment", str(logs[1]), "--method", "emgmm", "--primitives", "3", "--json"]) == 0
    gm = _json(capsys)
    assert gm["method"] == "emgmm" and gm["n1"] == gm["n2"] == sum(t["n2"] for t in gm["tracks"])


def test_score(logs, lib, capsys):
    assert main(["score", str(logs[1]), "--library", str(lib), "--json"]) == 0
    out = _json(capsys)
    assert out["d_pos_m"] < 0.5 * out["d_pos_shapefree_m"]
    assert {"n_segments", "d_pos_p95_m", "d_vel_mps", "d_pos_p95_shapefree_m", "d_vel_shapefree_mps",
            "loglik_per_point"} <= set(out)


def test_library_show(lib, capsys):
    assert main(["library", "show", str(lib), "--json"]) == 0
    out = _json(capsys)
    assert out["n_primitives"] == 5 and all(p["description"] for p in out["primitives"])
    assert main(["library", "show", str(lib)]) == 0
    assert "λ=" in capsys.readouterr().out


def test_learning_is_deterministic(logs, tmp_path):
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    for p in (a, b):
        assert main(["learn", str(logs[0]), "-o", str(p), "--primitives", "3", "--seed", "9", "--quiet"]) == 0
    da, db = json.loads(a.read_text()), json.loads(b.read_text())
    for d in (da, db):
        d["provenance"].pop("fit_seconds")
    assert da == db


@pytest.mark.parametrize("argv, needle", [
    (["score", "--library", "{missing}"], "no such library file"),
    (["score", "{bad_csv}", "--library", "{lib}"], "row 3"),
    (["segment", "{test}"], "--library"),
    (["learn", "{test}", "-o", "{out}", "--primitives", "0"], "--primitives"),
    (["learn", "{test}", "-o", "{out}", "--p-c", "2"], "--p-c"),
    (["learn", "{nofile}", "-o", "{out}"], "nofile.csv"),
])
def test_bad_input_exit_2_one_line(tmp_path, logs, lib, argv, needle):
    bad_csv = tmp_path / "bad.csv"
    bad_csv.write_text("location,scenario,track_id,t_s,x_m,y_m,heading_rad,speed_mps\n"
                       "L,S,1,0.0,0,0,0,10\nL,S,1,0.1,1,0,zero,10\n")
    names = {"missing": tmp_path / "missing.json", "bad_csv": bad_csv, "lib": lib, "test": logs[1],
             "out": tmp_path / "o.json", "nofile": tmp_path / "nofile.csv"}
    args = [a.format(**names) for a in argv]
    proc = subprocess.run([sys.executable, "-m", "mplib.cli", *args], capture_output=True, text=True)
    assert proc.returncode == 2, proc.stderr
    assert needle in proc.stderr
    assert "Traceback" not in proc.stderr and proc.stderr.strip().count("\n") == 0, proc.stderr


def test_split_is_stratified_and_seeded(bundled):
    from mplib import split_tracks

    tracks = bundled[0]
    tr1, te1 = split_tracks(tracks, 0.25, seed=0)
    tr2, te2 = split_tracks(tracks, 0.25, seed=0)
    assert [t.key for t in te1] == [t.key for t in te2]
    assert len(tr1) + len(te1) == len(tracks) and not {t.key for t in tr1} & {t.key for t in te1}
    locs = {t.location for t in tracks}
    for loc in locs:
        n = sum(t.location == loc for t in tracks)
        if n > 4:
            assert np.isclose(sum(t.location == loc for t in te1) / n, 0.25, atol=0.1)
