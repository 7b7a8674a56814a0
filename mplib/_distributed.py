"""Fleet-scale learning on Dask distributed: a :class:`mplib._parallel.Mapper` whose partitions live on workers.

The probabilistic segmentation learns by map-reduce (:meth:`mplib.ProbabilisticSegmenter.fit_partitions`): each
partition of the logs is *placed* once (loaded where it is read and turned into candidate-segment statistics,
which stay in that worker's memory), then every EM iteration *maps* a function over the placed partitions
with the current model and reduces the small sufficient statistics in the caller, where the M-step runs.

:class:`DaskMapper` implements that protocol on a :class:`distributed.Client`:

- ``place(fn, items)`` is ``client.map(fn, items)``; the results stay on the workers as futures (the handles).
  A worker that dies takes its partitions with it, and Dask recomputes them from their lineage (the partition
  descriptor and ``fn``) on another worker, so the fit goes on.
- ``map(fn, handles, *args)`` broadcasts ``args`` (the model: kilobytes) to every worker once, runs
  ``fn(state, *args)`` where each state lives, and gathers the results in partition order. The reduction order
  is therefore fixed, and a distributed fit gives the library of :class:`mplib._parallel.LocalMapper` within
  floating-point tolerance.

Partitions of log files: :func:`file_partitions` cuts a list of files into contiguous groups of about equal
size (contiguous, so that the tracks come in the order ``load_logs`` gives them in one process).
:func:`load_partition` reads a group with :func:`mplib.load_logs`, wherever it is: a local path or any fsspec
URL (``s3://``, ``gs://``, ``https://``, ...; the workers need the filesystem's fsspec package and
credentials). A track must lie in one partition: rows of one key in files of two partitions become two tracks.
"""

from __future__ import annotations

import contextlib
import functools
import os
import pickle
import sys
from collections.abc import Callable, Iterator, Sequence
from typing import Any, TypeVar, cast

from mplib._logs import LoadReport, Track
from mplib.errors import ParameterError

__all__ = ["DaskMapper", "dask_client", "file_partitions", "load_partition", "learn_files", "learn_cli"]

T = TypeVar("T")
R = TypeVar("R")

_INLINE_BYTES = 4 * 2**20  # [B] map arguments up to this size, summed over partitions, go inside the tasks

#: per process: the load reports of the partitions :func:`load_partition` read here (collected after a fit).
_REPORTS: dict[tuple[str, ...], dict[str, Any]] = {}


def _call(state: Any, fn: Callable[..., Any], args: tuple[Any, ...]) -> Any:
    return fn(state, *args)


def _pop_reports() -> dict[tuple[str, ...], dict[str, Any]]:
    out = dict(_REPORTS)
    _REPORTS.clear()
    return out


class DaskMapper:
    """The :class:`mplib._parallel.Mapper` of a Dask cluster: partition state stays on the workers.

    Parameters
    ----------
    client : distributed.Client
        A connected client (neither created nor closed here).
    """

    def __init__(self, client: Any) -> None:
        self.client = client

    @property
    def n_workers(self) -> int:
        """Workers of the cluster now."""
        return len(self.client.scheduler_info().get("workers", {}))

    def place(self, fn: Callable[[T], Any], items: Sequence[T]) -> list[Any]:
        """Run ``fn(item)`` on the workers and keep the results there; return their futures, in order.

        Raises the first error of a partition (in partition order), e.g. a :class:`mplib.DataError` of a log.
        """
        from distributed import wait

        futures = self.client.map(fn, list(items), pure=False)
        wait(futures)
        for f in futures:
            if f.status == "error":
                f.result()  # re-raises the partition's own exception here
        return list(futures)

    def map(self, fn: Callable[..., R], handles: Sequence[Any], *args: Any) -> list[R]:
        """Run ``fn(state, *args)`` where every state lives; return the results here, in order."""
        if not handles:
            return []
        # small arguments travel inside the tasks (one scheduler round trip less per EM iteration); large ones
        # are sent to every worker once and referenced
        shared: Any = args
        if len(pickle.dumps(args, protocol=pickle.HIGHEST_PROTOCOL)) * len(handles) > _INLINE_BYTES:
            [shared] = self.client.scatter([args], broadcast=True, hash=False)
        futures = self.client.map(_call, list(handles), fn=fn, args=shared, pure=False)
        try:
            return list(self.client.gather(futures))
        finally:
            for f in futures:
                f.release()
            if shared is not args:
                shared.release()

    def load_reports(self) -> dict[tuple[str, ...], dict[str, Any]]:
        """Collect (and clear) the load reports the workers kept for the partitions they read."""
        merged: dict[tuple[str, ...], dict[str, Any]] = {}
        for reports in self.client.run(_pop_reports).values():
            merged.update(reports)
        return merged


@contextlib.contextmanager
def dask_client(workers: int | None = None, scheduler: str | None = None, *,
                dashboard_address: str | None = ":0") -> Iterator[Any]:
    """Open a Dask client: of a new local cluster, or of a running scheduler.

    Parameters
    ----------
    workers : int, optional
        Worker processes of a new :class:`distributed.LocalCluster`, one thread each (default: one per core).
    scheduler : str, optional
        Address of a running scheduler (``tcp://host:8786``); then ``workers`` is ignored.
    dashboard_address : str, optional
        Where the local cluster serves its dashboard (``":0"``: a free port).

    Yields
    ------
    distributed.Client
    """
    from distributed import Client, LocalCluster

    if scheduler is not None:
        with Client(scheduler) as client:
            yield client
        return
    n = workers if workers is not None else (os.cpu_count() or 1)
    if n < 1:
        raise ParameterError(f"--workers must be an int >= 1. Got {n} instead.")
    with LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                      dashboard_address=dashboard_address) as cluster, Client(cluster) as client:
        client.wait_for_workers(n)
        yield client


def _size(path: str) -> int:
    """Size of a log in bytes (local or fsspec URL); 1 when it cannot be known (it is then read to fail there)."""
    try:
        if "://" in path:
            import fsspec

            fs, p = fsspec.core.url_to_fs(path)
            return int(fs.size(p) or 1)
        return max(os.path.getsize(path), 1)
    except (OSError, ValueError, ImportError):
        return 1


def file_partitions(paths: Sequence[str | os.PathLike[str]], n_partitions: int) -> list[tuple[str, ...]]:
    """Cut a list of log files into at most ``n_partitions`` contiguous groups of about equal size.

    Parameters
    ----------
    paths : sequence of str or path-like
        Local paths or fsspec URLs, in track order.
    n_partitions : int
        Groups wanted, >= 1 (fewer when there are fewer files).

    Returns
    -------
    list of tuple of str
        The groups, in order; together they hold every path once.
    """
    files = [os.fspath(p) for p in paths]
    if not files:
        raise ParameterError("Distributed learning needs at least one log file. Got none.")
    if not (isinstance(n_partitions, int) and n_partitions >= 1):
        raise ParameterError(f"The number of partitions must be an int >= 1. Got {n_partitions!r} instead.")
    n = min(n_partitions, len(files))
    sizes = [_size(f) for f in files]
    total = float(sum(sizes))
    groups: list[tuple[str, ...]] = []
    start, acc = 0, 0.0
    for i, s in enumerate(sizes):
        acc += s
        left_files = len(files) - (i + 1)
        left_groups = n - len(groups) - 1
        # close the group at its share of the bytes, keeping a file for every group still to come
        if left_groups > 0 and (acc >= total * (len(groups) + 1) / n or left_files == left_groups):
            groups.append(tuple(files[start:i + 1]))
            start = i + 1
    groups.append(tuple(files[start:]))
    return groups


def load_partition(files: Sequence[str], *, skip_bad_rows: bool = False, min_duration_s: float = 2.0
                   ) -> list[Track]:
    """Load one partition of log files (where the mapper runs it) and keep its load report in this process.

    Parameters
    ----------
    files : sequence of str
        Local paths or fsspec URLs.
    skip_bad_rows, min_duration_s
        As for :func:`mplib.load_logs`.

    Returns
    -------
    list of Track
    """
    from mplib._logs import load_logs

    tracks, report = load_logs(list(files), skip_bad_rows=skip_bad_rows, min_duration_s=min_duration_s)
    _REPORTS[tuple(files)] = report.to_dict()
    return tracks


def _merge_reports(parts: Sequence[tuple[str, ...]], reports: dict[tuple[str, ...], dict[str, Any]]
                   ) -> LoadReport:
    merged = LoadReport()
    for part in parts:
        r = reports.get(tuple(part))
        if r is None:  # cannot happen unless a worker lost its memory after the fit; say so rather than guess
            merged.files.extend(part)
            merged.messages.append(f"no load report for partition {', '.join(part)}")
            continue
        merged.files.extend(r["files"])
        merged.n_rows += r["n_rows"]
        merged.n_tracks += r["n_tracks"]
        merged.n_tracks_resampled += r["n_tracks_resampled"]
        for src, dst in ((r["n_rows_skipped"], merged.n_rows_skipped), (r["n_tracks_skipped"],
                                                                       merged.n_tracks_skipped)):
            for k, v in src.items():
                dst[k] = dst.get(k, 0) + v
        merged.messages.extend(r["messages"])
    return merged


def learn_files(paths: Sequence[str | os.PathLike[str]] | None, *, mapper: Any, n_partitions: int | None = None,
                skip_bad_rows: bool = False, min_duration_s: float = 2.0, provenance: dict[str, Any] | None = None,
                **learn_kwargs: Any) -> tuple[Any, Any, LoadReport]:
    """Learn a library by map-reduce over partitions of log files (probabilistic segmentation).

    Parameters
    ----------
    paths : sequence of str or path-like, optional
        Local paths or fsspec URLs, in track order; the bundled logs when None.
    mapper : Mapper
        :class:`DaskMapper`, or :class:`mplib._parallel.LocalMapper` (in process).
    n_partitions : int, optional
        Partitions of the files (default: one per file, at most four per worker).
    skip_bad_rows, min_duration_s
        As for :func:`mplib.load_logs`, applied where each partition is read.
    provenance : dict, optional
        Extra provenance entries.
    **learn_kwargs
        ``n_primitives``, ``seed``, ``p_c``, ``max_span``, ``progress`` of :func:`mplib.learn`.

    Returns
    -------
    (MotionPrimitiveLibrary, ProbabilisticSegmenter, LoadReport)
        The library, the fitted segmenter and the merged load report of all partitions.
    """
    from mplib._learn import learn
    from mplib._logs import bundled_log_paths

    files = [os.fspath(p) for p in (paths if paths else bundled_log_paths())]
    if n_partitions is None:
        n_partitions = min(len(files), 4 * max(getattr(mapper, "n_workers", 1), 1))
    parts = file_partitions(files, n_partitions)
    load = functools.partial(load_partition, skip_bad_rows=skip_bad_rows, min_duration_s=min_duration_s)
    prov = {"data": files, **(provenance or {})}
    _pop_reports()  # nothing stale from an earlier fit in this process
    # with ``load``, learn's first argument holds partition descriptors, not tracks
    lib, seg = learn(cast(Any, parts), mapper=mapper, load=load, provenance=prov, **learn_kwargs)
    reports = mapper.load_reports() if hasattr(mapper, "load_reports") else _pop_reports()
    report = _merge_reports(parts, reports)
    keys = [s.key for s in seg.segmentations_]
    if len(set(keys)) != len(keys):
        report.messages.append("some tracks span files of different partitions and were learned as separate "
                               "tracks; keep each track's rows in one file (or one partition)")
    lib.provenance.update({"n_rows": report.n_rows, "rows_skipped": report.n_rows_skipped,
                           "tracks_skipped": report.n_tracks_skipped})
    return lib, seg, report


def learn_cli(args: Any) -> tuple[Any, Any, LoadReport, float]:
    """``mplib learn --workers N | --scheduler ADDRESS``: learn on Dask from ``args`` (the parsed arguments).

    Returns
    -------
    (library, segmenter, load report, seconds)
        ``seconds`` is the wall time of loading and learning on the cluster (cluster start excluded).
    """
    import time

    if args.method != "probs":
        raise ParameterError("--workers and --scheduler need --method probs (EM-GMM runs in one process).")
    quiet = args.quiet or args.json
    with dask_client(args.workers, args.scheduler) as client:
        if not quiet:
            print(f"learning on {len(client.scheduler_info()['workers'])} Dask workers; dashboard: "
                  f"{client.dashboard_link}", file=sys.stderr, flush=True)
        started = time.perf_counter()
        lib, seg, report = learn_files(args.logs or None, mapper=DaskMapper(client),
                                       skip_bad_rows=args.skip_bad_rows, min_duration_s=args.min_duration,
                                       n_primitives=args.primitives, seed=args.seed, p_c=args.p_c,
                                       max_span=args.max_span, likelihood=getattr(args, "likelihood", None),
                                       noise=getattr(args, "noise", None),
                                       progress=not quiet and sys.stderr.isatty())
        seconds = time.perf_counter() - started
    return lib, seg, report, seconds
