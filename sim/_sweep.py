"""Evaluation sweeps: a grid of closed-loop episodes run as Dask tasks, streamed into a tidy table.

A sweep spec (TOML) is the product of lists::

    envs = ["highway-fast-v0", "merge-v0"]          # required, ids of sim.ENVS
    policies = ["idm", "primitives"]                 # required, names of sim.POLICIES
    seeds = {start = 0, count = 100}                 # required: seeds start .. start + count - 1
    env_configs = [{}, {vehicles_density = 2.0}]     # optional: highway-env config overrides
    planner_configs = [{}, {beam_width = 8}]         # optional: PlannerConfig field overrides
    libraries = ["bundled", "runs/lib.json"]         # optional: library files (relative to the spec)

A *cell* is one point of the grid. Axes that a policy ignores collapse: ``idm`` and ``idle`` use no library,
and ``idm`` no planner config, so they get one cell per (env, env config) instead of repeating identical
episodes. Every (cell, seed) pair is one *episode*, one Dask task. A worker keeps an :class:`EpisodeRunner` per
cell (a small LRU), so the env, the planner and the library are built once per worker, not per episode.

Results
    ``DIR/episodes.parquet`` (or ``.csv``): one row per episode, with the cell's parameters (``env``,
    ``policy``, ``env_config`` and ``planner_config`` as canonical JSON, ``library``), ``seed``, every key of
    :attr:`EpisodeResult.metrics` (so metrics added to the runner appear without change here) and ``error``
    (``None``, or the exception of an episode that raised). Rows are sorted by (cell parameters, seed), so the
    same spec gives the same table whatever the number of workers or the order episodes finish in; only the
    :data:`TIMING_KEYS` columns (wall-clock times) differ between runs. The table is rewritten atomically
    (temporary file + ``os.replace``) at most every ``flush_s`` seconds and at the end: an interrupted sweep
    loses at most the episodes of the last ``flush_s`` seconds, never the file.

    ``DIR/summary.csv``: one row per cell of the spec, over its seeds: ``episodes``, ``errors``, and per metric
    either a rate with its 95 % Wilson interval (boolean metrics: ``crashed_rate``, ``crashed_rate_lo``,
    ``crashed_rate_hi``) or a mean with a 95 % percentile-bootstrap interval (numeric metrics:
    ``mean_speed_mps_mean``, ``_lo``, ``_hi``; 2000 resamples, seeded by the cell). Means are means of the
    per-episode values (``mplib evaluate``'s ``mean_speed_mps`` weights episodes by their duration instead).

    ``DIR/plots/cells.png`` (bars per cell with intervals) and ``DIR/plots/speed_vs_collision.png``.

Resuming
    Rerunning a spec on the same ``DIR`` skips every episode already in the table without an error; episodes
    that raised are run again and their rows replaced. Rows of other specs in the table are kept.

Faults
    A worker that dies is restarted by its nanny and the scheduler reruns its episodes elsewhere (up to
    ``distributed.scheduler.allowed-failures`` times, then the episode is recorded with the error). An episode
    that raises is recorded with ``error`` set and the sweep goes on.
"""

from __future__ import annotations

import dataclasses
import inspect
import json
import math
import os
import sys
import time
import zlib
from collections import OrderedDict
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mplib.errors import MplibError, ParameterError
from sim._scenarios import ENVS, POLICIES

__all__ = ["Cell", "SweepSpec", "SweepResult", "load_spec", "parse_spec", "run_sweep", "run_episode",
           "read_table", "summarize_table", "wilson_interval", "bootstrap_interval", "plot_summary",
           "CELL_COLUMNS", "BUNDLED"]

#: the table columns that identify a cell (with ``seed`` they identify an episode).
CELL_COLUMNS: tuple[str, ...] = ("env", "policy", "env_config", "planner_config", "library")
#: the ``libraries`` entry that means :func:`mplib.bundled_library`.
BUNDLED = "bundled"
_SPEC_KEYS = ("envs", "policies", "seeds", "env_configs", "planner_configs", "libraries")
_Z95 = 1.959963984540054  # [-] two-sided 95 % normal quantile
_BOOTSTRAP = 2000  # [-] bootstrap resamples per mean
_MAX_RUNNERS = 8  # [-] EpisodeRunners (envs) a worker keeps alive at once


# ------------------------------------------------------------------------------------------------ spec
def _canonical(table: dict[str, Any]) -> str:
    """Canonical JSON of a config table (sorted keys, no spaces): the cell's identity in the table."""
    return json.dumps(table, sort_keys=True, separators=(",", ":"))


@dataclass(frozen=True)
class Cell:
    """One point of the sweep grid.

    Attributes
    ----------
    env, policy : str
        Scenario id and policy name.
    env_config, planner_config : str
        Canonical JSON of the highway-env and :class:`planner.PlannerConfig` overrides (``"{}"``: none).
    library : str
        ``""`` (the policy uses no library), ``"bundled"``, or the library path as written in the spec.
    library_path : str or None
        The path the workers load (resolved against the spec's folder); ``None`` for ``""`` and ``"bundled"``.
    """

    env: str
    policy: str
    env_config: str = "{}"
    planner_config: str = "{}"
    library: str = ""
    library_path: str | None = None

    def params(self) -> dict[str, str]:
        """Return the table columns of the cell (:data:`CELL_COLUMNS`)."""
        return {"env": self.env, "policy": self.policy, "env_config": self.env_config,
                "planner_config": self.planner_config, "library": self.library}

    @property
    def key(self) -> tuple[str, ...]:
        """The cell's identity: the values of :data:`CELL_COLUMNS`."""
        return (self.env, self.policy, self.env_config, self.planner_config, self.library)

    @property
    def label(self) -> str:
        """Short human-readable name for plots."""
        parts = [self.env, self.policy]
        if self.env_config != "{}":
            parts.append(f"env{self.env_config}")
        if self.planner_config != "{}":
            parts.append(f"plan{self.planner_config}")
        if self.library not in ("", BUNDLED):
            parts.append(Path(self.library).stem)
        return " ".join(parts)


@dataclass(frozen=True)
class SweepSpec:
    """A validated sweep spec (see the module docstring).

    Attributes
    ----------
    path : str
        The spec file (for messages).
    envs, policies : tuple of str
    seed_start : int
        First seed.
    seed_count : int
        Seeds per cell, >= 1.
    env_configs, planner_configs : tuple of str
        Canonical JSON of each override table.
    libraries : tuple of (str, str or None)
        (name as written, resolved path or None for ``"bundled"``).
    """

    path: str
    envs: tuple[str, ...]
    policies: tuple[str, ...]
    seed_start: int
    seed_count: int
    env_configs: tuple[str, ...] = ("{}",)
    planner_configs: tuple[str, ...] = ("{}",)
    libraries: tuple[tuple[str, str | None], ...] = ((BUNDLED, None),)

    @property
    def seeds(self) -> range:
        """The seeds of every cell."""
        return range(self.seed_start, self.seed_start + self.seed_count)

    def cells(self) -> list[Cell]:
        """Return the grid's cells in spec order, axes a policy ignores collapsed (see the module docstring)."""
        out: dict[tuple[str, ...], Cell] = {}
        for env in self.envs:
            for env_cfg in self.env_configs:
                for policy in self.policies:
                    for plan_cfg in self.planner_configs:
                        for lib_name, lib_path in self.libraries:
                            cell = Cell(env, policy, env_cfg, "{}" if policy == "idm" else plan_cfg,
                                        lib_name if policy == "primitives" else "",
                                        lib_path if policy == "primitives" else None)
                            out.setdefault(cell.key, cell)
        return list(out.values())

    def episodes(self) -> list[tuple[Cell, int]]:
        """Every (cell, seed) of the sweep, cell-major."""
        return [(c, s) for c in self.cells() for s in self.seeds]


def _spec_error(path: str, key: str, message: str) -> ParameterError:
    return ParameterError(f"{path}: key '{key}': {message}")


def _str_list(data: dict[str, Any], key: str, path: str, allowed: Sequence[str] | None) -> tuple[str, ...]:
    value = data[key]
    if not isinstance(value, list) or not value:
        raise _spec_error(path, key, f"expected a non-empty list of strings. Got {value!r} instead.")
    for i, item in enumerate(value):
        if not isinstance(item, str):
            raise _spec_error(path, f"{key}[{i}]", f"expected a string. Got {item!r} instead.")
        if allowed is not None and item not in allowed:
            raise _spec_error(path, f"{key}[{i}]", f"expected one of {', '.join(allowed)}. Got {item!r} instead.")
    if len(set(value)) != len(value):
        raise _spec_error(path, key, f"has duplicates: {value!r}.")
    return tuple(value)


def _table_list(data: dict[str, Any], key: str, path: str) -> tuple[dict[str, Any], ...]:
    value = data[key]
    if not isinstance(value, list) or not value:
        raise _spec_error(path, key, f"expected a non-empty list of tables. Got {value!r} instead.")
    for i, item in enumerate(value):
        if not isinstance(item, dict):
            raise _spec_error(path, f"{key}[{i}]", f"expected a table. Got {item!r} instead.")
    canon = [_canonical(t) for t in value]
    if len(set(canon)) != len(canon):
        raise _spec_error(path, key, "has duplicate tables.")
    return tuple(value)


def _runner_accepts_env_config() -> bool:
    from sim._evaluate import EpisodeRunner

    return "env_config" in inspect.signature(EpisodeRunner.__init__).parameters


def parse_spec(data: dict[str, Any], path: str = "<spec>", *, check_files: bool = True) -> SweepSpec:
    """Validate a parsed spec table.

    Parameters
    ----------
    data : dict
        The spec's TOML document.
    path : str
        The spec file: named in every error, and the folder relative library paths are resolved against.
    check_files : bool
        Load every library file now, so that a bad path fails before any episode runs.

    Returns
    -------
    SweepSpec

    Raises
    ------
    ParameterError
        One line naming the file and the key.
    """
    unknown = sorted(set(data) - set(_SPEC_KEYS))
    if unknown:
        raise _spec_error(path, unknown[0], f"unknown key; expected {', '.join(_SPEC_KEYS)}.")
    for key in ("envs", "policies", "seeds"):
        if key not in data:
            raise _spec_error(path, key, "required key is missing.")
    envs = _str_list(data, "envs", path, ENVS)
    policies = _str_list(data, "policies", path, POLICIES)
    seeds = data["seeds"]
    if not isinstance(seeds, dict):
        raise _spec_error(path, "seeds", f"expected a table {{start = S, count = N}}. Got {seeds!r} instead.")
    extra = sorted(set(seeds) - {"start", "count"})
    if extra:
        raise _spec_error(path, f"seeds.{extra[0]}", "unknown key; expected start and count.")
    for sub in ("start", "count"):
        if sub not in seeds:
            raise _spec_error(path, f"seeds.{sub}", "required key is missing.")
        v = seeds[sub]
        if not isinstance(v, int) or isinstance(v, bool) or v < (1 if sub == "count" else 0):
            raise _spec_error(path, f"seeds.{sub}", f"expected an int >= {1 if sub == 'count' else 0}. "
                                                    f"Got {v!r} instead.")
    env_cfgs: tuple[dict[str, Any], ...] = ({},)
    if "env_configs" in data:
        env_cfgs = _table_list(data, "env_configs", path)
        if any(env_cfgs) and not _runner_accepts_env_config():
            raise _spec_error(path, "env_configs", "this version of sim.EpisodeRunner takes no env_config; "
                                                   "use [{}] or leave the key out.")
    plan_cfgs: tuple[dict[str, Any], ...] = ({},)
    if "planner_configs" in data:
        plan_cfgs = _table_list(data, "planner_configs", path)
        from planner import PlannerConfig

        fields = {f.name for f in dataclasses.fields(PlannerConfig)}
        for i, cfg in enumerate(plan_cfgs):
            bad = sorted(set(cfg) - fields)
            if bad:
                raise _spec_error(path, f"planner_configs[{i}].{bad[0]}", "not a field of planner.PlannerConfig.")
            for env in envs:
                try:
                    dataclasses.replace(PlannerConfig.for_env(env), **cfg)
                except (MplibError, ValueError, TypeError) as exc:
                    raise _spec_error(path, f"planner_configs[{i}]", str(exc).splitlines()[0]) from None
    libs: tuple[tuple[str, str | None], ...] = ((BUNDLED, None),)
    if "libraries" in data:
        names = _str_list(data, "libraries", path, None)
        base = Path(path).parent
        resolved: list[tuple[str, str | None]] = []
        for i, name in enumerate(names):
            if name == BUNDLED:
                resolved.append((name, None))
                continue
            p = Path(name) if Path(name).is_absolute() else base / name
            if check_files:
                from mplib import MotionPrimitiveLibrary

                try:
                    MotionPrimitiveLibrary.load(p)
                except (MplibError, OSError) as exc:
                    raise _spec_error(path, f"libraries[{i}]", str(exc).splitlines()[0]) from None
            resolved.append((name, str(p.resolve())))
        libs = tuple(resolved)
    return SweepSpec(path=path, envs=envs, policies=policies, seed_start=int(seeds["start"]),
                     seed_count=int(seeds["count"]), env_configs=tuple(_canonical(t) for t in env_cfgs),
                     planner_configs=tuple(_canonical(t) for t in plan_cfgs), libraries=libs)


def load_spec(path: str | os.PathLike[str], *, check_files: bool = True) -> SweepSpec:
    """Read and validate a sweep spec file (TOML); see :func:`parse_spec`.

    Raises
    ------
    ParameterError
        The file is missing or not TOML, or a key is wrong (one line naming the file and key).
    """
    try:
        import tomllib
    except ModuleNotFoundError:  # Python 3.10
        import tomli as tomllib  # type: ignore[no-redef]

    p = os.fspath(path)
    try:
        with open(p, "rb") as fh:
            data = tomllib.load(fh)
    except FileNotFoundError:
        raise ParameterError(f"{p}: no such spec file.") from None
    except IsADirectoryError:
        raise ParameterError(f"{p}: is a directory, not a spec file.") from None
    except tomllib.TOMLDecodeError as exc:
        raise ParameterError(f"{p}: not valid TOML ({exc}).") from None
    return parse_spec(data, p, check_files=check_files)


# ------------------------------------------------------------------------------------------------ one episode
# Per worker process: the runners of the cells it has seen (LRU) and the libraries it has loaded.
_RUNNERS: OrderedDict[tuple[str, ...], Any] = OrderedDict()
_LIBRARIES: dict[str, Any] = {}


def _library(cell: Cell) -> Any:
    if cell.policy != "primitives":
        return None
    name = cell.library_path or BUNDLED
    if name not in _LIBRARIES:
        from mplib import MotionPrimitiveLibrary, bundled_library

        _LIBRARIES[name] = bundled_library() if cell.library_path is None else \
            MotionPrimitiveLibrary.load(cell.library_path)
    return _LIBRARIES[name]


def _runner(cell: Cell) -> Any:
    runner = _RUNNERS.get(cell.key)
    if runner is not None:
        _RUNNERS.move_to_end(cell.key)
        return runner
    from planner import PlannerConfig
    from sim._evaluate import EpisodeRunner

    config = dataclasses.replace(PlannerConfig.for_env(cell.env), **json.loads(cell.planner_config))
    kwargs: dict[str, Any] = {"config": config}
    env_config = json.loads(cell.env_config)
    if env_config:
        kwargs["env_config"] = env_config  # parse_spec checked that the runner takes it
    runner = EpisodeRunner(cell.env, cell.policy, _library(cell), **kwargs)
    _RUNNERS[cell.key] = runner
    while len(_RUNNERS) > _MAX_RUNNERS:
        _, old = _RUNNERS.popitem(last=False)
        old.close()
    return runner


def _drop_runner(cell: Cell) -> None:
    runner = _RUNNERS.pop(cell.key, None)
    if runner is not None:
        try:
            runner.close()
        except Exception:  # noqa: BLE001 - a broken env must not hide the episode's own error
            pass


def _cell_value(v: Any) -> Any:
    """Return a metric as a flat table value: numpy scalars as Python ones, nested values as JSON text."""
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, np.ndarray):
        v = v.tolist()
    if isinstance(v, (dict, list, tuple)):
        return json.dumps(v, sort_keys=True, default=str)
    return v


def run_episode(cell: Cell, seed: int) -> dict[str, Any]:
    """Run one episode of a cell (in a worker) and return its table row.

    The row holds the cell's parameters, ``seed``, every metric of :attr:`EpisodeResult.metrics` (a metric
    named like a cell column is stored as ``metric_<name>``) and ``error``: ``None``, or
    ``"ExceptionType: message"`` when the episode raised (the runner is then rebuilt for the next episode).
    """
    row: dict[str, Any] = {**cell.params(), "seed": int(seed)}
    try:
        result = _runner(cell).run(int(seed))
    except Exception as exc:  # noqa: BLE001 - recorded in the table, the sweep goes on
        _drop_runner(cell)
        row["error"] = f"{type(exc).__name__}: {exc}".splitlines()[0]
        return row
    for k, v in result.metrics.items():
        if k == "seed":
            continue
        row[f"metric_{k}" if k in row else k] = _cell_value(v)
    row["error"] = None
    return row


# ------------------------------------------------------------------------------------------------ the table
def _row_key(row: dict[str, Any]) -> tuple[Any, ...]:
    return (*(str(row[c]) for c in CELL_COLUMNS), int(row["seed"]))


def read_table(path: str | os.PathLike[str]) -> list[dict[str, Any]]:
    """Rows of an episodes table (``.parquet`` or ``.csv``); ``[]`` when the file does not exist."""
    p = Path(path)
    if not p.exists():
        return []
    if p.suffix == ".parquet":
        import pyarrow.parquet as pq

        table = pq.read_table(p)
    else:
        import pyarrow as pa
        import pyarrow.csv as pcsv

        # the cell columns are JSON text: keep them strings whatever they look like
        opts = pcsv.ConvertOptions(column_types={c: pa.string() for c in (*CELL_COLUMNS, "error")},
                                   strings_can_be_null=True)
        table = pcsv.read_csv(p, convert_options=opts)
    rows: list[dict[str, Any]] = table.to_pylist()
    for r in rows:
        for c in CELL_COLUMNS:
            if r.get(c) is None:
                r[c] = ""  # CSV reads an empty library as null
    return rows


def _write_table(path: Path, rows: list[dict[str, Any]]) -> None:
    """Write rows sorted by episode identity, atomically (temporary file in the same folder + replace)."""
    import pyarrow as pa

    rows = sorted(rows, key=_row_key)
    names: dict[str, None] = dict.fromkeys((*CELL_COLUMNS, "seed"))
    for r in rows:
        names.update(dict.fromkeys(r))
    names.pop("error", None)
    names["error"] = None  # last column
    columns = {}
    for name in names:
        values = [r.get(name) for r in rows]
        try:
            columns[name] = pa.array(values)
        except (pa.ArrowInvalid, pa.ArrowTypeError):  # mixed types across cells: keep them as text
            columns[name] = pa.array([None if v is None else str(v) for v in values], type=pa.string())
    table = pa.table(columns)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    if path.suffix == ".parquet":
        import pyarrow.parquet as pq

        pq.write_table(table, tmp)
    else:
        import pyarrow.csv as pcsv

        pcsv.write_csv(table, tmp)
    os.replace(tmp, path)


class _TableWriter:
    """The episodes table in memory, flushed to disk atomically every ``flush_s`` seconds."""

    def __init__(self, path: Path, flush_s: float) -> None:
        self.path = path
        self.flush_s = flush_s
        self.rows: dict[tuple[Any, ...], dict[str, Any]] = {_row_key(r): r for r in read_table(path)}
        self.pending = 0
        self.last = time.monotonic()

    def add(self, row: dict[str, Any]) -> None:
        self.rows[_row_key(row)] = row
        self.pending += 1
        if time.monotonic() - self.last >= self.flush_s:
            self.flush()

    def flush(self) -> None:
        if self.pending or not self.path.exists():
            t0 = time.monotonic()
            _write_table(self.path, list(self.rows.values()))
            # a big table takes a while to rewrite: keep that under a tenth of the sweep's time
            self.flush_s = max(self.flush_s, 10.0 * (time.monotonic() - t0))
        self.pending = 0
        self.last = time.monotonic()


# ------------------------------------------------------------------------------------------------ statistics
def wilson_interval(successes: int, n: int, z: float = _Z95) -> tuple[float, float]:
    """Wilson score interval of a binomial rate.

    Parameters
    ----------
    successes, n : int
        Count of successes among ``n`` trials (``n >= 1``).
    z : float
        Normal quantile (1.96 for 95 %).

    Returns
    -------
    (float, float)
        Lower and upper bound, in [0, 1].
    """
    p = successes / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    # exact ends where the interval touches them (the formula leaves ~1e-17 of rounding there)
    lo = 0.0 if successes == 0 else max(0.0, centre - half)
    hi = 1.0 if successes == n else min(1.0, centre + half)
    return lo, hi


def bootstrap_interval(values: Sequence[float], rng: np.random.Generator, n_resamples: int = _BOOTSTRAP,
                       level: float = 0.95) -> tuple[float, float]:
    """Percentile-bootstrap interval of a mean.

    Parameters
    ----------
    values : sequence of float
        At least one value.
    rng : numpy.random.Generator
        Source of the resamples.
    n_resamples : int
    level : float
        Coverage (0.95 for 95 %).

    Returns
    -------
    (float, float)
    """
    x = np.asarray(values, dtype=float)
    if x.size == 1:
        return float(x[0]), float(x[0])
    means = x[rng.integers(0, x.size, size=(n_resamples, x.size))].mean(axis=1)
    lo, hi = np.percentile(means, [50 * (1 - level), 50 * (1 + level)])
    return float(lo), float(hi)


def _metric_kinds(rows: Iterable[dict[str, Any]]) -> dict[str, str]:
    """``"rate"`` for boolean metrics, ``"mean"`` for numeric ones, in column order (others skipped)."""
    kinds: dict[str, str] = {}
    skip = {*CELL_COLUMNS, "seed", "error"}
    for r in rows:
        for k, v in r.items():
            if k in skip or v is None:
                continue
            kind = "rate" if isinstance(v, (bool, np.bool_)) else \
                "mean" if isinstance(v, (int, float, np.integer, np.floating)) else "other"
            if kinds.get(k, kind) != kind:
                kind = "other"
            kinds[k] = kind
    return {k: v for k, v in kinds.items() if v != "other"}


def summarize_table(rows: Sequence[dict[str, Any]], cells: Sequence[Cell], seeds: Iterable[int]
                    ) -> list[dict[str, Any]]:
    """One summary row per cell over the given seeds (see the module docstring for the columns).

    Parameters
    ----------
    rows : sequence of dict
        Episode rows (:func:`read_table`).
    cells : sequence of Cell
    seeds : iterable of int

    Returns
    -------
    list of dict
    """
    wanted = set(seeds)
    by_cell: dict[tuple[str, ...], list[dict[str, Any]]] = {c.key: [] for c in cells}
    for r in rows:
        key = tuple(str(r[c]) for c in CELL_COLUMNS)
        if key in by_cell and int(r["seed"]) in wanted:
            by_cell[key].append(r)
    kinds = _metric_kinds(rows)
    out = []
    for cell in cells:
        group = by_cell[cell.key]
        ok = [r for r in group if r.get("error") is None]
        row: dict[str, Any] = {**cell.params(), "episodes": len(ok), "errors": len(group) - len(ok)}
        # seeded by the cell, so a cell's interval does not depend on the other cells
        rng = np.random.default_rng(zlib.crc32(_canonical(cell.params()).encode()))
        for name, kind in kinds.items():
            vals = [r[name] for r in ok if r.get(name) is not None]
            col = f"{name}_rate" if kind == "rate" else f"{name}_mean"
            if not vals:
                row[col] = row[f"{col}_lo"] = row[f"{col}_hi"] = None
                continue
            if kind == "rate":
                k = int(sum(bool(v) for v in vals))
                row[col] = k / len(vals)
                row[f"{col}_lo"], row[f"{col}_hi"] = wilson_interval(k, len(vals))
            else:
                row[col] = float(np.mean(np.asarray(vals, dtype=float)))
                row[f"{col}_lo"], row[f"{col}_hi"] = bootstrap_interval(vals, rng)
        out.append(row)
    return out


def _write_summary(path: Path, summary: list[dict[str, Any]]) -> None:
    import csv

    names: dict[str, None] = {}
    for r in summary:
        names.update(dict.fromkeys(r))
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    with open(tmp, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(names))
        w.writeheader()
        for r in summary:
            w.writerow({k: "" if v is None else v for k, v in r.items()})
    os.replace(tmp, path)


# ------------------------------------------------------------------------------------------------ plots
_BAR_METRICS = (("crashed_rate", "collision rate"), ("success_rate", "success rate"),
                ("mean_speed_mps_mean", "mean speed [m/s]"),
                ("human_likeness_mean", "human-likeness (lower: more human)"))


def plot_summary(summary: Sequence[dict[str, Any]], cells: Sequence[Cell], out_dir: str | os.PathLike[str]
                 ) -> list[str]:
    """Bars per cell with 95 % intervals, and mean speed against collision rate; PNGs under ``out_dir``.

    Returns
    -------
    list of str
        The files written.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    labels = [c.label for c in cells]
    shown = [(col, title) for col, title in _BAR_METRICS if any(r.get(col) is not None for r in summary)]
    written = []
    if shown:
        fig, axes = plt.subplots(len(shown), 1, figsize=(max(6.0, 0.6 * len(cells) + 2), 2.4 * len(shown)),
                                 squeeze=False, sharex=True)
        x = np.arange(len(summary))
        for ax, (col, title) in zip(axes[:, 0], shown, strict=True):
            val = np.array([np.nan if r.get(col) is None else r[col] for r in summary], dtype=float)
            lo = np.array([np.nan if r.get(f"{col}_lo") is None else r[f"{col}_lo"] for r in summary], dtype=float)
            hi = np.array([np.nan if r.get(f"{col}_hi") is None else r[f"{col}_hi"] for r in summary], dtype=float)
            ax.bar(x, np.nan_to_num(val), yerr=np.clip(np.nan_to_num(np.vstack([val - lo, hi - val])), 0.0, None),
                   capsize=3, color="tab:blue", alpha=0.8)
            ax.set_ylabel(title, fontsize=8)
            ax.grid(axis="y", alpha=0.3)
        axes[-1, 0].set_xticks(x, labels, rotation=30, ha="right", fontsize=7)
        fig.suptitle("Sweep: per cell, with 95 % intervals (Wilson / bootstrap)", fontsize=9)
        fig.tight_layout()
        p = out / "cells.png"
        fig.savefig(p, dpi=110)
        plt.close(fig)
        written.append(str(p))
    pts = [(i, r) for i, r in enumerate(summary)
           if r.get("mean_speed_mps_mean") is not None and r.get("crashed_rate") is not None]
    if pts:
        fig, ax = plt.subplots(figsize=(6.0, 4.5))
        for i, r in pts:
            sx, sy = r["mean_speed_mps_mean"], r["crashed_rate"]
            xerr = [[max(sx - r["mean_speed_mps_mean_lo"], 0.0)], [max(r["mean_speed_mps_mean_hi"] - sx, 0.0)]]
            yerr = [[max(sy - r["crashed_rate_lo"], 0.0)], [max(r["crashed_rate_hi"] - sy, 0.0)]]
            ax.errorbar(sx, sy, xerr=xerr, yerr=yerr, fmt="o", capsize=3)
            ax.annotate(labels[i], (sx, sy), fontsize=6, xytext=(3, 3), textcoords="offset points")
        ax.set_xlabel("mean speed [m/s]")
        ax.set_ylabel("collision rate")
        ax.set_title("Speed against collisions, per cell (95 % intervals)", fontsize=9)
        ax.grid(alpha=0.3)
        fig.tight_layout()
        p = out / "speed_vs_collision.png"
        fig.savefig(p, dpi=110)
        plt.close(fig)
        written.append(str(p))
    return written


# ------------------------------------------------------------------------------------------------ running
@dataclass
class SweepResult:
    """What :func:`run_sweep` did.

    Attributes
    ----------
    episodes_total, episodes_run, episodes_skipped, episodes_failed : int
        Episodes of the spec; run now; already in the table (skipped); run now and recorded with an error.
    episodes_table, summary_table : str
        Paths of the tables.
    plots : list of str
    dashboard : str or None
        The Dask dashboard address (None in process).
    workers : int
        Workers of the cluster when the sweep started (0: in process).
    seconds : float
        Wall time of the episodes [s].
    """

    episodes_total: int
    episodes_run: int
    episodes_skipped: int
    episodes_failed: int
    episodes_table: str
    summary_table: str
    plots: list[str]
    dashboard: str | None
    workers: int
    seconds: float

    def to_dict(self) -> dict[str, Any]:
        """JSON-able copy."""
        return dataclasses.asdict(self)


def _progress(total: int, enabled: bool) -> Any:
    if not enabled or total == 0:
        return None
    from tqdm import tqdm

    return tqdm(total=total, desc="sweep", unit="episode", file=sys.stderr, leave=False)


def local_cluster(n_workers: int, **kwargs: Any) -> Any:
    """Start a :class:`distributed.LocalCluster` of ``n_workers`` processes with one thread each.

    One thread each because an episode is single-threaded Python (the GIL) and its numpy work is small: a
    process per core is what scales. The dashboard goes to port 8787, or another free port when taken.
    """
    from distributed import LocalCluster

    opts: dict[str, Any] = {"n_workers": n_workers, "threads_per_worker": 1, "processes": True,
                            "dashboard_address": ":8787"}
    opts.update(kwargs)
    return LocalCluster(**opts)


def _dashboard(client: Any) -> str | None:
    try:
        return str(client.dashboard_link)
    except Exception:  # noqa: BLE001 - the dashboard is optional
        return None


def _has_bokeh() -> bool:
    import importlib.util

    return importlib.util.find_spec("bokeh") is not None


def run_sweep(spec: SweepSpec, out_dir: str | os.PathLike[str], *, workers: int | None = None,
              scheduler: str | None = None, client: Any = None, table_format: str = "parquet",
              progress: bool = True, plots: bool = True, flush_s: float = 2.0,
              on_row: Callable[[dict[str, Any]], None] | None = None,
              log: Callable[[str], None] | None = None) -> SweepResult:
    """Run the episodes of a spec that the table lacks, stream them into it, then summarise and plot.

    Parameters
    ----------
    spec : SweepSpec
    out_dir : path-like
        Output folder (created).
    workers : int, optional
        Workers of a new :func:`local_cluster` (default: one per core); ``0`` runs every episode in this
        process, in order, without Dask.
    scheduler : str, optional
        Address of a running Dask scheduler (``tcp://host:8786``) to use instead of a local cluster.
    client : distributed.Client, optional
        A client to use (neither created nor closed here).
    table_format : {"parquet", "csv"}
        Format of ``episodes.<format>``.
    progress : bool
        Progress bar on stderr (when stderr is a terminal).
    plots : bool
        Write the plots.
    flush_s : float
        Longest time between two writes of the table [s].
    on_row : callable, optional
        Called with each finished row (after it is in the table's memory).
    log : callable, optional
        Where to print the dashboard address and other notes (default: stderr).

    Returns
    -------
    SweepResult
    """
    if table_format not in ("parquet", "csv"):
        raise ParameterError(f"The table format must be 'parquet' or 'csv'. Got {table_format!r} instead.")
    if workers is not None and (not isinstance(workers, int) or workers < 0):
        raise ParameterError(f"--workers must be an int >= 0. Got {workers!r} instead.")
    say = log if log is not None else (lambda msg: print(msg, file=sys.stderr, flush=True))
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    table_path = out / f"episodes.{table_format}"
    writer = _TableWriter(table_path, flush_s)
    episodes = spec.episodes()
    done = {k for k, r in writer.rows.items() if r.get("error") is None}
    todo = [(c, s) for c, s in episodes if (*c.key, s) not in done]
    skipped = len(episodes) - len(todo)
    failed = 0
    dashboard: str | None = None
    n_workers = 0
    bar = _progress(len(todo), progress and sys.stderr.isatty())
    t0 = time.perf_counter()

    def record(row: dict[str, Any]) -> None:
        nonlocal failed
        failed += row.get("error") is not None
        writer.add(row)
        if on_row is not None:
            on_row(row)
        if bar is not None:
            bar.update(1)

    own_client = own_cluster = None
    try:
        if todo and workers == 0 and client is None and scheduler is None:
            for cell, seed in todo:
                record(run_episode(cell, seed))
        elif todo:
            from distributed import Client, as_completed

            if client is None:
                if scheduler is not None:
                    own_client = client = Client(scheduler)
                else:
                    own_cluster = local_cluster(workers or os.cpu_count() or 1)
                    own_client = client = Client(own_cluster)
            dashboard = _dashboard(client)
            n_workers = len(client.scheduler_info().get("workers", {}))
            note = "" if scheduler is not None or _has_bokeh() else " (pip install bokeh to serve it)"
            say(f"sweep: {len(todo)} episodes on {n_workers} Dask workers; dashboard: {dashboard}{note}")
            futures = {client.submit(run_episode, cell, seed, pure=False,
                                     key=f"episode-{zlib.crc32(_canonical(cell.params()).encode()):08x}-{seed}"
                                         f"-{os.urandom(4).hex()}"): (cell, seed)
                       for cell, seed in todo}
            for fut in as_completed(futures):
                cell, seed = futures[fut]
                if fut.status == "finished":
                    row = fut.result()
                else:  # the task itself failed (e.g. its workers kept dying): record it, go on
                    exc = fut.exception()
                    row = {**cell.params(), "seed": seed, "error": f"{type(exc).__name__}: {exc}".splitlines()[0]}
                fut.release()
                record(row)
    finally:
        if bar is not None:
            bar.close()
        writer.flush()
        if own_client is not None:
            own_client.close()
        if own_cluster is not None:
            own_cluster.close()
    seconds = time.perf_counter() - t0
    rows = list(writer.rows.values())
    cells = spec.cells()
    summary = summarize_table(rows, cells, spec.seeds)
    summary_path = out / "summary.csv"
    _write_summary(summary_path, summary)
    written = plot_summary(summary, cells, out / "plots") if plots else []
    return SweepResult(episodes_total=len(episodes), episodes_run=len(todo), episodes_skipped=skipped,
                       episodes_failed=failed, episodes_table=str(table_path), summary_table=str(summary_path),
                       plots=written, dashboard=dashboard, workers=n_workers, seconds=round(seconds, 3))
