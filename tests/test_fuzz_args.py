"""Hostile argument values through every command (plot, record, evaluate included): exit 2 and one line naming
the flag, decided before any simulation or learning starts (so each case takes milliseconds)."""

from __future__ import annotations

import json
import time

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mplib.cli import main

_BAD_NUMBERS = st.sampled_from(["nan", "inf", "-inf", "-1", "0", "1e400", "abc", "", "0x1", "1,5", "--", "1e-400"])

# (argv template, flag, values that argparse must refuse for that flag)
_FLAGS = [
    (["learn", "-o", "{tmp}/l.json", "--min-duration", "{v}"], "--min-duration", {"nan", "inf", "-inf", "-1",
                                                                                  "1e400", "abc", "", "0x1", "1,5"}),
    (["learn", "-o", "{tmp}/l.json", "--primitives", "{v}"], "--primitives", {"nan", "-1", "0", "abc", ""}),
    (["learn", "-o", "{tmp}/l.json", "--p-c", "{v}"], "--p-c", {"nan", "inf", "-1", "0", "abc", "", "1e400"}),
    (["split", "-o", "{tmp}/s", "--holdout", "{v}"], "--holdout", {"nan", "inf", "-1", "1e400", "abc", ""}),
    (["inspect", "--dead-band", "{v}"], "--dead-band", {"nan", "inf", "-1", "abc", "", "1e400"}),
    (["record", "highway-fast-v0", "-o", "{tmp}/r.csv", "--rate", "{v}"], "--rate",
     {"nan", "inf", "-1", "0", "abc", "", "1e400", "-inf", "1e-400"}),
    (["record", "highway-fast-v0", "-o", "{tmp}/r.csv", "--episodes", "{v}"], "--episodes",
     {"nan", "-1", "0", "abc", ""}),
    (["record", "highway-fast-v0", "-o", "{tmp}/r.csv", "--noise", "--speed-std", "{v}"], "--speed-std",
     {"nan", "inf", "-1", "abc", "", "1e400"}),
    (["evaluate", "--env", "highway-fast-v0", "--policy", "idm", "--episodes", "{v}"], "--episodes",
     {"nan", "-1", "0", "abc", ""}),
    (["plot", "dmp", "--out", "{tmp}", "--seed", "{v}"], "--seed", {"nan", "abc", "", "1,5", "inf"}),
]


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(case=st.sampled_from(_FLAGS), value=_BAD_NUMBERS, as_json=st.booleans())
def test_bad_flag_values(case, value, as_json, tmp_path, capsys):
    template, flag, refused = case
    if value not in refused:
        return
    argv = [a.format(tmp=tmp_path, v=value) for a in template] + (["--json"] if as_json else [])
    t0 = time.perf_counter()
    assert main(argv) == 2, argv
    out, err = capsys.readouterr()
    assert time.perf_counter() - t0 < 2.0
    assert err.count("\n") == 1 and flag in err and "Traceback" not in err, err
    if as_json:
        assert json.loads(out)["error"]["type"] == "usage"


@pytest.mark.parametrize("argv, needle", [
    (["plot", "dmp", "--out", "{file}"], "--out"),
    (["record", "highway-fast-v0", "-o", "{tmp}"], "is a directory"),
    (["record", "nope-v0", "-o", "{tmp}/r.csv", "--episodes", "1"], "nope-v0"),
    (["evaluate", "--env", "nope-v0", "--policy", "idm"], "--env"),
    (["evaluate", "--env", "highway-fast-v0", "--policy", "primitives", "--library", "{file}"], "{file}"),
    (["evaluate", "--env", "highway-fast-v0", "--policy", "idm", "--video", "{tmp}"], "--video"),
])
def test_bad_outputs_and_choices(argv, needle, tmp_path, capsys):
    afile = tmp_path / "a.txt"
    afile.write_text("not json")
    names = {"tmp": tmp_path, "file": afile}
    assert main([a.format(**names) for a in argv]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and needle.format(**names) in err and "Traceback" not in err, err
