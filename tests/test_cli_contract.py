"""The contract every ``mplib`` command keeps (mplib._cliutil): exit codes, strict JSON, errors as JSON, Ctrl-C,
``-o`` checks, temporary files, flag names in errors, help text, light imports, quiet dependency warnings."""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import pytest

from mplib import planted_tracks, write_log
from mplib._cliutil import atomic_write, dumps_strict, emit, notes, recorded_warnings
from mplib.cli import build_parser, main

HEAVY = ("highway_env", "gymnasium", "sklearn", "scipy", "matplotlib")


@pytest.fixture(scope="module")
def log(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("contract") / "train.csv"
    write_log(path, planted_tracks(6, seed=1).tracks)
    return path


def _strict(text: str):
    return json.loads(text, parse_constant=lambda c: pytest.fail(f"non-strict JSON constant {c}"))


# ------------------------------------------------------------------------------------------------ JSON
def test_dumps_strict_replaces_non_finite_and_converts_numpy():
    import numpy as np

    text = dumps_strict({"a": float("nan"), "b": [float("inf"), -float("inf"), 1.5], "c": np.float64(2.0),
                         "d": np.array([1, 2]), "e": Path("x"), "f": (np.nan,)})
    assert _strict(text) == {"a": None, "b": [None, None, 1.5], "c": 2.0, "d": [1, 2], "e": "x", "f": [None]}


def test_emit_adds_notes_in_words(capsys):
    class ConvergenceWarning(UserWarning):
        pass

    args = argparse.Namespace(json=True)
    with recorded_warnings():
        warnings.warn("did not converge", ConvergenceWarning, stacklevel=1)
        warnings.warn("overflow encountered", RuntimeWarning, stacklevel=1)
        emit(args, {"x": float("nan")}, "text")
        assert len(notes()) == 2
    out = _strict(capsys.readouterr().out)
    assert out["x"] is None and "iteration limit" in out["notes"][0] and "RuntimeWarning" in out["notes"][1]
    assert notes() == []  # outside a command nothing is recorded


@pytest.mark.parametrize("argv, kind", [
    (["inspect", "{missing}", "--json"], "DataError"),
    (["learn", "{log}", "-o", "{out}", "--primitives", "0", "--json"], "usage"),
    (["library", "show", "{missing}", "--json"], "LibraryFileError"),
    (["score", "{log}", "--json"], "usage"),  # --library is required
])
def test_json_errors_are_one_object_and_exit_2(argv, kind, log, tmp_path, capsys):
    names = {"missing": tmp_path / "missing.csv", "log": log, "out": tmp_path / "o.json"}
    assert main([a.format(**names) for a in argv]) == 2
    out, err = capsys.readouterr()
    payload = _strict(out)
    assert out.count("\n") == 1 and set(payload) == {"error"} and payload["error"]["type"] == kind
    assert payload["error"]["message"] and payload["error"]["command"].split()[0] == argv[0]
    assert err.count("\n") == 1


def test_successful_json_is_strict(log, tmp_path, capsys):
    lib = tmp_path / "lib.json"
    assert main(["learn", str(log), "-o", str(lib), "--primitives", "3", "--json", "--quiet"]) == 0
    for argv in (["inspect", str(log), "--json"], ["score", str(log), "--library", str(lib), "--json"],
                 ["library", "show", str(lib), "--json"], ["segment", str(log), "--library", str(lib), "--json"]):
        capsys.readouterr()
        assert main(argv) == 0
        out = capsys.readouterr().out
        assert out.count("\n") == 1 and isinstance(_strict(out), dict)


# ------------------------------------------------------------------------------------------------ -o and files
def test_output_directory_is_refused_before_any_work(log, tmp_path, capsys):
    t0 = time.perf_counter()
    assert main(["learn", str(log), "-o", str(tmp_path), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "-o" in err and "is a directory" in err and err.count("\n") == 1
    assert time.perf_counter() - t0 < 2.0  # refused before loading or learning
    afile = tmp_path / "file.txt"
    afile.write_text("x")
    assert main(["split", str(log), "-o", str(afile)]) == 2
    assert "not a folder" in capsys.readouterr().err
    assert main(["learn", str(log), "-o", str(afile / "lib.json")]) == 2  # parent is a file
    assert "not a folder" in capsys.readouterr().err


def test_missing_parent_is_created(log, tmp_path):
    out = tmp_path / "new" / "deeper" / "lib.json"
    assert main(["learn", str(log), "-o", str(out), "--primitives", "2", "--quiet"]) == 0
    assert out.is_file()
    assert main(["split", str(log), "-o", str(tmp_path / "a" / "b")]) == 0
    assert (tmp_path / "a" / "b" / "held_out.csv").is_file()


def test_failed_learn_leaves_no_temporary_file(log, tmp_path, capsys):
    out = tmp_path / "lib.json"
    assert main(["learn", str(log), "-o", str(out), "--primitives", "500", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "--primitives 500" in err and "initial segments" in err and str(log) in err
    assert list(tmp_path.iterdir()) == []


def test_atomic_write_removes_its_temporary_file_on_every_exit(tmp_path, monkeypatch):
    target = tmp_path / "x.json"
    target.write_text("old")

    def boom(*_a):
        raise KeyboardInterrupt

    monkeypatch.setattr(os, "replace", boom)
    with pytest.raises(KeyboardInterrupt):
        atomic_write(target, "new")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x.json"] and target.read_text() == "old"
    monkeypatch.undo()
    atomic_write(target, "new")
    atomic_write(target, b"newer")
    assert target.read_bytes() == b"newer" and sorted(p.name for p in tmp_path.iterdir()) == ["x.json"]


# ------------------------------------------------------------------------------------------------ arguments
@pytest.mark.parametrize("argv, flag", [
    (["learn", "-o", "x.json", "--min-duration", "-1"], "--min-duration"),
    (["inspect", "--dead-band", "-1"], "--dead-band"),
    (["inspect", "--smooth-window", "0"], "--smooth-window"),
    (["learn", "-o", "x.json", "--max-span", "0"], "--max-span"),
    (["record", "highway-fast-v0", "-o", "x.csv", "--rate", "0"], "--rate"),
    (["record", "highway-fast-v0", "-o", "x.csv", "--duration", "nan"], "--duration"),
    (["evaluate", "--env", "highway-fast-v0", "--policy", "idm", "-n", "0"], "--episodes"),
    (["segment", "--method", "emgmm", "--primitives", "-2"], "--primitives"),
])
def test_errors_name_the_flag(argv, flag, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert flag in err and err.count("\n") == 1 and "_s'" not in err and "parameter" not in err, err


def test_record_and_evaluate_check_outputs_first(tmp_path, capsys):
    assert main(["record", "highway-fast-v0", "-o", str(tmp_path / "x.txt")]) == 2
    assert "must end in .csv or .csv.gz" in capsys.readouterr().err
    assert main(["record", "highway-fast-v0", "-o", str(tmp_path)]) == 2
    assert "is a directory" in capsys.readouterr().err
    assert main(["evaluate", "--env", "highway-fast-v0", "--policy", "idm", "--video", str(tmp_path / "v.avi")]) == 2
    assert "--video" in capsys.readouterr().err


def _walk(parser: argparse.ArgumentParser, prefix: str = ""):
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from _walk(sub, f"{prefix} {name}".strip())
        else:
            yield prefix, action


def test_every_argument_of_every_command_has_help():
    missing = [f"{cmd}: {a.option_strings or a.dest}" for cmd, a in _walk(build_parser())
               if not a.help or a.help == argparse.SUPPRESS]
    assert missing == []
    commands = {cmd for cmd, _ in _walk(build_parser())}
    assert {"inspect", "learn", "segment", "score", "split", "library show", "plot dmp", "evaluate",
            "record"} <= commands


def test_version(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0 and capsys.readouterr().out.startswith("mplib ")


# ------------------------------------------------------------------------------------------------ processes
@pytest.mark.parametrize("argv", [["--help"], ["--version"], ["learn"], ["bogus"], ["inspect", "--dead-band", "x"]])
def test_help_version_and_usage_errors_import_nothing_heavy(argv):
    code = ("import sys\nfrom mplib.cli import main\ntry:\n    rc = main(ARGV)\nexcept SystemExit as e:\n"
            "    rc = e.code\nheavy = sorted({m.split('.')[0] for m in sys.modules} & set(HEAVY))\n"
            "print('HEAVY', heavy, rc)\n").replace("ARGV", repr(argv)).replace("HEAVY)", repr(HEAVY) + ")")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    line = [ln for ln in proc.stdout.splitlines() if ln.startswith("HEAVY")][-1]
    assert line.startswith("HEAVY []"), line
    assert line.endswith(" 0") if argv[0].startswith("--") else line.endswith(" 2")
    assert "Traceback" not in proc.stderr


@pytest.fixture(scope="module")
def startup_s() -> float:
    """Wall time of the interpreter start and ``import mplib.cli``: before that, no code of ours runs yet."""
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", "import mplib.cli"], check=True, timeout=60)
    return time.perf_counter() - t0


@pytest.mark.parametrize("delay", [0.0, 0.2, 0.5, 1.0, 2.0])
def test_ctrl_c_at_any_moment_exits_130_with_one_line(delay, startup_s, log, tmp_path):
    """From the first line of mplib.cli on: module imports, parser, handler imports (sklearn...), learning."""
    out = tmp_path / "lib.json"
    proc = subprocess.Popen([sys.executable, "-m", "mplib.cli", "learn", str(log), "-o", str(out), "--quiet"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    time.sleep(max(2.0 * startup_s, 0.2) + delay)  # margin: the start time varies with the machine's load
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=120)
    if proc.returncode == 0:  # finished before the signal: nothing to check
        pytest.skip("the command finished before the signal")
    assert proc.returncode == 130, stderr
    assert stderr == "mplib: interrupted\n", stderr
    assert [p.name for p in tmp_path.iterdir() if p.name != "lib.json"] == []  # no temporary file left


def test_ctrl_c_through_the_console_script(startup_s, tmp_path):
    script = Path(sys.executable).with_name("mplib")
    if not script.exists():
        pytest.skip("no console script next to this interpreter")
    # the bundled data (several seconds of learning): on a quiet machine the small test log was learned before the
    # signal came, and the command exited 0
    proc = subprocess.Popen([str(script), "learn", "-o", str(tmp_path / "l.json"), "--quiet"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    time.sleep(max(2.0 * startup_s, 0.2) + 0.3)
    proc.send_signal(signal.SIGINT)
    _, stderr = proc.communicate(timeout=120)
    assert (proc.returncode, stderr) == (130, "mplib: interrupted\n")


def test_importing_the_cli_leaves_ctrl_c_alone():
    code = "import signal, mplib.cli; print(signal.getsignal(signal.SIGINT) is signal.default_int_handler)"
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert proc.stdout.strip() == "True"


def test_successful_run_keeps_dependency_warnings_off_stderr(log, tmp_path):
    proc = subprocess.run([sys.executable, "-W", "always", "-m", "mplib.cli", "segment", str(log), "--method",
                           "emgmm", "--primitives", "3"], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0 and proc.stderr == "", proc.stderr


def test_atomic_write_gives_the_umask_mode(tmp_path) -> None:
    import os
    import stat

    from mplib._cliutil import atomic_write

    old = os.umask(0o022)
    try:
        out = atomic_write(tmp_path / "lib.json", "{}")
    finally:
        os.umask(old)
    assert stat.S_IMODE(out.stat().st_mode) == 0o644  # not mkstemp's 0600
    assert [p.name for p in tmp_path.iterdir()] == ["lib.json"]  # no temporary file left


def test_an_interrupt_wrapped_by_the_interpreter_exits_130(monkeypatch, capsys):
    """A Ctrl-C that lands in a class body's ``__set_name__`` (a dataclass being defined while a handler imports)
    reaches the CLI as ``RuntimeError`` caused by ``KeyboardInterrupt``; it is still an interrupt (seen in CI)."""
    import mplib.cli as cli

    def handler(args):
        try:
            raise KeyboardInterrupt
        except KeyboardInterrupt as exc:
            raise RuntimeError("Error calling __set_name__ on 'Field' instance 'cuts'") from exc

    real = cli.build_parser

    def parser_calling(func):
        def build():
            p = real()
            parse = p.parse_args

            def parse_args(argv):
                ns = parse(argv)
                ns.func = func
                return ns

            p.parse_args = parse_args
            return p
        return build

    monkeypatch.setattr(cli, "build_parser", parser_calling(handler))
    assert cli.main(["inspect", "x.json"]) == 130
    assert capsys.readouterr().err == "mplib: interrupted\n"

    def broken(args):
        raise RuntimeError("a real bug")

    monkeypatch.setattr(cli, "build_parser", parser_calling(broken))
    with pytest.raises(RuntimeError, match="a real bug"):
        cli.main(["inspect", "x.json"])
