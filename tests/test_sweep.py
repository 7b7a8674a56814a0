"""``mplib sweep``: spec validation, in-process vs Dask results, resuming, errors, a killed worker, statistics."""

from __future__ import annotations

import json
import math
import os
import signal
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from mplib.cli import main as cli_main
from sim._evaluate import TIMING_KEYS, EpisodeRunner
from sim._sweep import (
    CELL_COLUMNS,
    _cell_value,
    bootstrap_interval,
    load_spec,
    parse_spec,
    read_table,
    run_sweep,
    summarize_table,
    wilson_interval,
)

ENV = "highway-fast-v0"
SPEC = {"envs": [ENV], "policies": ["idm", "idle"], "seeds": {"start": 3, "count": 3}}


def _comparable(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    return [{k: v for k, v in r.items() if k not in TIMING_KEYS} for r in rows]


def _close(a: list[dict[str, Any]], b: list[dict[str, Any]]) -> None:
    """Same rows; floats equal to 1e-9 relative (BLAS threads differ between the test process and workers)."""
    assert len(a) == len(b)
    for ra, rb in zip(a, b, strict=True):
        assert ra.keys() == rb.keys()
        for k in ra:
            va, vb = ra[k], rb[k]
            if isinstance(va, float) and not isinstance(va, bool):
                assert math.isclose(va, vb, rel_tol=1e-9, abs_tol=1e-12), (k, va, vb)
            else:
                assert va == vb, (k, va, vb)


@pytest.fixture(scope="module")
def reference() -> list[dict[str, Any]]:
    """The spec's episodes run directly with EpisodeRunner in this process, in table order."""
    rows = []
    for policy in sorted(SPEC["policies"]):
        runner = EpisodeRunner(ENV, policy)
        try:
            for seed in range(3, 6):
                m = {k: _cell_value(v) for k, v in runner.run(seed).metrics.items() if k != "seed"}
                rows.append({"env": ENV, "policy": policy, "env_config": "{}", "planner_config": "{}",
                             "library": "", "seed": seed, **m, "error": None})
        finally:
            runner.close()
    return _comparable(rows)


@pytest.fixture(scope="module")
def client() -> Any:
    from distributed import Client

    from sim._sweep import local_cluster

    with local_cluster(2, dashboard_address=":0") as cluster, Client(cluster) as c:
        c.wait_for_workers(2, timeout=60)
        yield c


@pytest.fixture(scope="module")
def dask_rows(client: Any, tmp_path_factory: pytest.TempPathFactory) -> list[dict[str, Any]]:
    out = tmp_path_factory.mktemp("sweep_dask")
    res = run_sweep(parse_spec(SPEC), out, client=client, progress=False, plots=True)
    assert (res.episodes_total, res.episodes_run, res.episodes_skipped, res.episodes_failed) == (6, 6, 0, 0)
    assert res.workers == 2
    assert sorted(Path(p).name for p in res.plots) == ["cells.png", "speed_vs_collision.png"]
    return read_table(res.episodes_table)


# ------------------------------------------------------------------------------------------------ results
def test_dask_sweep_matches_in_process_runner(dask_rows: list[dict[str, Any]],
                                              reference: list[dict[str, Any]]) -> None:
    _close(_comparable(dask_rows), reference)
    assert [(r["policy"], r["seed"]) for r in dask_rows] == [(p, s) for p in ("idle", "idm") for s in (3, 4, 5)]
    assert all(r["error"] is None for r in dask_rows)


def test_killed_worker_is_replaced_and_its_episodes_rerun(client: Any, dask_rows: list[dict[str, Any]],
                                                          tmp_path: Path) -> None:
    killed: list[int] = []

    def on_row(row: dict[str, Any]) -> None:
        if not killed:  # after the first finished episode the two workers each hold a running one
            _, pid = sorted(client.run(os.getpid).items())[0]
            os.kill(pid, signal.SIGKILL)
            killed.append(pid)

    res = run_sweep(parse_spec(SPEC), tmp_path, client=client, progress=False, plots=False, on_row=on_row)
    assert killed
    assert res.episodes_failed == 0
    rows = read_table(res.episodes_table)
    assert _comparable(rows) == _comparable(dask_rows)  # same processes' arithmetic: exactly equal
    client.wait_for_workers(2, timeout=60)  # the nanny started a new worker process
    assert killed[0] not in client.run(os.getpid).values()


def test_cli_sweep_on_a_running_scheduler(client: Any, dask_rows: list[dict[str, Any]], tmp_path: Path,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    spec = tmp_path / "spec.toml"
    spec.write_text('envs = ["highway-fast-v0"]\npolicies = ["idle"]\nseeds = {start = 4, count = 2}\n')
    out = tmp_path / "out"
    assert cli_main(["sweep", str(spec), "-o", str(out), "--scheduler", client.scheduler.address, "--json",
                     "--quiet"]) == 0
    payload = json.loads(capsys.readouterr().out)
    assert (payload["episodes_run"], payload["workers"], len(payload["plots"])) == (2, 2, 2)
    want = [r for r in _comparable(dask_rows) if r["policy"] == "idle" and r["seed"] in (4, 5)]
    assert _comparable(read_table(out / "episodes.parquet")) == want


def test_in_process_sweep_and_resume(tmp_path: Path, reference: list[dict[str, Any]]) -> None:
    spec2 = parse_spec({**SPEC, "seeds": {"start": 3, "count": 2}})
    first = run_sweep(spec2, tmp_path, workers=0, progress=False, plots=False)
    assert (first.episodes_total, first.episodes_run, first.episodes_skipped) == (4, 4, 0)
    before = read_table(first.episodes_table)
    again = run_sweep(parse_spec(SPEC), tmp_path, workers=0, progress=False, plots=False)
    assert (again.episodes_total, again.episodes_run, again.episodes_skipped) == (6, 2, 4)
    rows = read_table(again.episodes_table)
    _close(_comparable(rows), reference)
    kept = {(r["policy"], r["seed"]): r for r in rows}
    for r in before:  # the episodes of the first run were not rerun: even their timings are unchanged
        assert kept[(r["policy"], r["seed"])] == r
    third = run_sweep(parse_spec(SPEC), tmp_path, workers=0, progress=False, plots=False)
    assert (third.episodes_run, third.episodes_skipped) == (0, 6)


def test_interrupted_sweep_keeps_finished_episodes(tmp_path: Path) -> None:
    seen: list[dict[str, Any]] = []

    def stop(row: dict[str, Any]) -> None:
        seen.append(row)
        if len(seen) == 2:
            raise KeyboardInterrupt

    spec = parse_spec({"envs": [ENV], "policies": ["idle"], "seeds": {"start": 0, "count": 4}})
    with pytest.raises(KeyboardInterrupt):
        run_sweep(spec, tmp_path, workers=0, progress=False, plots=False, on_row=stop, flush_s=3600.0)
    rows = read_table(tmp_path / "episodes.parquet")
    assert [r["seed"] for r in rows] == [0, 1]
    res = run_sweep(spec, tmp_path, workers=0, progress=False, plots=False)
    assert (res.episodes_run, res.episodes_skipped) == (2, 2)
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temporary file left behind


def test_failing_episode_is_recorded_and_rerun(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import sim._sweep as sweep

    real = sweep._runner

    class Broken:
        def run(self, seed: int) -> Any:
            raise RuntimeError(f"planted failure at seed {seed}")

        def close(self) -> None:
            pass

    monkeypatch.setattr(sweep, "_runner", lambda cell: Broken() if cell.policy == "idle" else real(cell))
    spec = parse_spec({"envs": [ENV], "policies": ["idm", "idle"], "seeds": {"start": 0, "count": 1}})
    res = run_sweep(spec, tmp_path, workers=0, progress=False, plots=True, table_format="csv")
    assert (res.episodes_run, res.episodes_failed) == (2, 1)
    rows = {r["policy"]: r for r in read_table(res.episodes_table)}
    assert rows["idle"]["error"] == "RuntimeError: planted failure at seed 0"
    assert rows["idm"]["error"] is None and rows["idm"]["crashed"] is False
    monkeypatch.setattr(sweep, "_runner", real)
    res = run_sweep(spec, tmp_path, workers=0, progress=False, plots=False, table_format="csv")
    assert (res.episodes_run, res.episodes_skipped, res.episodes_failed) == (1, 1, 0)
    assert all(r["error"] is None for r in read_table(res.episodes_table))


# ------------------------------------------------------------------------------------------------ spec
def test_cells_collapse_axes_a_policy_ignores(tmp_path: Path) -> None:
    from mplib import bundled_library

    lib = tmp_path / "lib.json"
    bundled_library().save(lib)
    spec = parse_spec({"envs": [ENV], "policies": ["idm", "idle", "primitives"], "seeds": {"start": 0, "count": 2},
                       "planner_configs": [{}, {"beam_width": 8}], "libraries": ["bundled", "lib.json"]},
                      str(tmp_path / "spec.toml"))
    cells = spec.cells()
    assert [(c.policy, c.planner_config, c.library) for c in cells] == [
        ("idm", "{}", ""), ("idle", "{}", ""), ("idle", '{"beam_width":8}', ""),
        ("primitives", "{}", "bundled"), ("primitives", "{}", "lib.json"),
        ("primitives", '{"beam_width":8}', "bundled"), ("primitives", '{"beam_width":8}', "lib.json")]
    assert cells[4].library_path == str(lib.resolve()) and cells[3].library_path is None
    assert len(spec.episodes()) == 14


@pytest.mark.parametrize(("text", "message"), [
    ('policies = ["idm"]\nseeds = {start = 0, count = 1}', "key 'envs': required key is missing."),
    ('envs = ["nope-v0"]\npolicies = ["idm"]\nseeds = {start = 0, count = 1}', "key 'envs[0]': expected one of"),
    ('envs = []\npolicies = ["idm"]\nseeds = {start = 0, count = 1}', "key 'envs': expected a non-empty list"),
    ('envs = ["highway-fast-v0"]\npolicies = ["fast"]\nseeds = {start = 0, count = 1}', "key 'policies[0]'"),
    ('envs = ["highway-fast-v0"]\npolicies = ["idm"]\nseeds = {start = 0, count = 0}',
     "key 'seeds.count': expected an int >= 1. Got 0 instead."),
    ('envs = ["highway-fast-v0"]\npolicies = ["idm"]\nseeds = 5', "key 'seeds': expected a table"),
    ('envs = ["highway-fast-v0"]\npolicies = ["idm"]\nseeds = {start = 0, n = 3}', "key 'seeds.n': unknown key"),
    ('envs = ["highway-fast-v0"]\npolicies = ["idm"]\nseeds = {start = 0, count = 2}\nepisodes = 3',
     "key 'episodes': unknown key"),
    ('envs = ["highway-fast-v0"]\npolicies = ["idm"]\nseeds = {start = 0, count = 2}\n'
     'planner_configs = [{beamwidth = 3}]', "key 'planner_configs[0].beamwidth': not a field"),
    ('envs = ["highway-fast-v0"]\npolicies = ["idm"]\nseeds = {start = 0, count = 2}\nplanner_configs = [3]',
     "key 'planner_configs[0]': expected a table"),
    ('envs = ["highway-fast-v0"]\npolicies = ["primitives"]\nseeds = {start = 0, count = 2}\n'
     'libraries = ["missing.json"]', "key 'libraries[0]':"),
    ('envs = ["highway-fast-v0"', "not valid TOML"),
])
def test_spec_errors_are_one_line_naming_file_and_key(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                      text: str, message: str) -> None:
    spec = tmp_path / "bad.toml"
    spec.write_text(text + "\n")
    with pytest.raises(ValueError, match=None) as info:
        load_spec(spec)
    assert str(info.value).startswith(f"{spec}: ") and message in str(info.value)
    assert cli_main(["sweep", str(spec), "-o", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and message in err and str(spec) in err
    assert not (tmp_path / "out").exists()


def test_cli_json_in_process_csv(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    spec = tmp_path / "spec.toml"
    spec.write_text('envs = ["highway-fast-v0"]\npolicies = ["idle"]\nseeds = {start = 0, count = 2}\n')
    out = tmp_path / "out"
    assert cli_main(["sweep", str(spec), "-o", str(out), "--workers", "0", "--format", "csv", "--json",
                     "--no-plots"]) == 0
    payload = json.loads(capsys.readouterr().out)
    assert {k: payload[k] for k in ("episodes_total", "episodes_run", "episodes_skipped")} == \
        {"episodes_total": 2, "episodes_run": 2, "episodes_skipped": 0}
    assert payload["episodes_table"] == str(out / "episodes.csv")
    assert payload["summary_table"] == str(out / "summary.csv")
    import csv

    with open(out / "summary.csv") as fh:
        (row,) = list(csv.DictReader(fh))
    assert row["policy"] == "idle" and row["episodes"] == "2" and row["errors"] == "0"
    rows = read_table(out / "episodes.csv")
    crashed = [r["crashed"] for r in rows]
    assert float(row["crashed_rate"]) == pytest.approx(sum(crashed) / 2)
    assert set(CELL_COLUMNS) <= rows[0].keys()


# ------------------------------------------------------------------------------------------------ statistics
def test_wilson_interval_known_values() -> None:
    lo, hi = wilson_interval(0, 10)
    assert lo == 0.0 and hi == pytest.approx(0.27753, abs=1e-5)
    lo, hi = wilson_interval(5, 10)
    assert (lo, hi) == pytest.approx((0.23659, 0.76341), abs=1e-5)
    assert wilson_interval(10, 10)[1] == 1.0


def test_bootstrap_interval_covers_the_mean_and_is_seeded() -> None:
    x = np.random.default_rng(1).normal(5.0, 2.0, 200)
    a = bootstrap_interval(x, np.random.default_rng(0))
    assert a == bootstrap_interval(x, np.random.default_rng(0))
    se = x.std(ddof=1) / math.sqrt(x.size)
    assert a[0] < x.mean() < a[1]
    assert a[1] - a[0] == pytest.approx(2 * 1.96 * se, rel=0.15)


def test_summary_counts_errors_and_rates() -> None:
    spec = parse_spec({"envs": [ENV], "policies": ["idle"], "seeds": {"start": 0, "count": 4}})
    (cell,) = spec.cells()
    base = cell.params()
    rows = [{**base, "seed": 0, "crashed": True, "distance_m": 1.0, "error": None},
            {**base, "seed": 1, "crashed": False, "distance_m": 3.0, "error": None},
            {**base, "seed": 2, "error": "RuntimeError: x"},
            {**base, "seed": 9, "crashed": True, "distance_m": 100.0, "error": None}]  # not a seed of the spec
    (s,) = summarize_table(rows, spec.cells(), spec.seeds)
    assert (s["episodes"], s["errors"]) == (2, 1)
    assert s["crashed_rate"] == 0.5 and (s["crashed_rate_lo"], s["crashed_rate_hi"]) == wilson_interval(1, 2)
    assert s["distance_m_mean"] == 2.0 and 1.0 <= s["distance_m_mean_lo"] <= 2.0 <= s["distance_m_mean_hi"] <= 3.0
