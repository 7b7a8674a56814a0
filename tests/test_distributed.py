"""Learning on Dask: the DaskMapper protocol, file partitions, fsspec logs, and distributed == local learning."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import fsspec
import numpy as np
import pytest

from mplib import MotionPrimitiveLibrary, libraries_close
from mplib._distributed import DaskMapper, file_partitions, learn_files, load_partition
from mplib._learn import learn
from mplib._logs import Track, load_logs, write_log
from mplib._parallel import LocalMapper
from mplib.cli import main as cli_main
from mplib.errors import DataError, ParameterError

M = 4  # primitives of the small libraries here


@pytest.fixture(scope="module")
def client() -> Any:
    from distributed import Client, LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0") as cluster, \
            Client(cluster) as c:
        c.wait_for_workers(2, timeout=60)
        yield c


@pytest.fixture(scope="module")
def subset(tmp_path_factory: pytest.TempPathFactory) -> tuple[list[Path], list[Track]]:
    """80 NGSIM tracks written to three log files, and the tracks as ``load_logs`` reads those files back."""
    tracks, _ = load_logs()
    sub = [t for t in tracks if t.location.startswith("USA_")][:80]
    folder = tmp_path_factory.mktemp("logs")
    paths = []
    for i, (a, b) in enumerate(((0, 30), (30, 50), (50, 80))):
        p = folder / f"part{i}.csv"
        write_log(p, sub[a:b])
        paths.append(p)
    loaded, _ = load_logs(paths)
    return paths, loaded


@pytest.fixture(scope="module")
def local_library(subset: tuple[list[Path], list[Track]]) -> MotionPrimitiveLibrary:
    lib, _ = learn(subset[1], n_primitives=M, seed=0)
    return lib


def _square(x: int) -> dict[str, Any]:
    return {"x": x, "sq": np.arange(x, dtype=float) ** 2}


def _scaled_sum(state: dict[str, Any], scale: float, offset: float) -> float:
    return float(state["sq"].sum() * scale + offset)


def _fail_on_two(x: int) -> int:
    if x == 2:
        raise DataError("planted", path=f"part{x}.csv", row=7)
    return x


def test_dask_mapper_matches_local_mapper(client: Any) -> None:
    items = [3, 1, 4, 1, 5]
    dask, local = DaskMapper(client), LocalMapper()
    handles = dask.place(_square, items)
    assert len(handles) == 5 and all(type(h).__name__ == "Future" for h in handles)  # states stay on workers
    assert dask.map(_scaled_sum, handles, 2.0, 0.5) == local.map(_scaled_sum, local.place(_square, items), 2.0, 0.5)
    assert dask.map(_scaled_sum, [], 1.0, 0.0) == []
    assert dask.n_workers == 2


def test_dask_mapper_raises_the_partitions_own_error(client: Any) -> None:
    with pytest.raises(DataError, match=r"part2.csv, row 7: planted"):
        DaskMapper(client).place(_fail_on_two, [0, 1, 2, 3])


def test_file_partitions_are_contiguous_balanced_and_complete(tmp_path: Path) -> None:
    sizes = [100, 100, 100, 100, 400, 100, 100]
    paths = []
    for i, s in enumerate(sizes):
        p = tmp_path / f"f{i}.csv"
        p.write_bytes(b"x" * s)
        paths.append(str(p))
    parts = file_partitions(paths, 3)
    assert [f for part in parts for f in part] == paths
    assert len(parts) == 3 and all(parts)
    totals = [sum(sizes[paths.index(f)] for f in part) for part in parts]
    assert max(totals) <= 500  # 1000 bytes in 3 contiguous parts: the 400 B file cannot share much
    assert file_partitions(paths[:2], 5) == [(paths[0],), (paths[1],)]
    with pytest.raises(ParameterError):
        file_partitions([], 2)


def test_fsspec_urls_load_like_local_files(subset: tuple[list[Path], list[Track]]) -> None:
    paths, tracks = subset
    urls = []
    for p in paths:
        url = f"memory://mplib-test/{p.name}"
        with fsspec.open(url, "wb") as fh:
            fh.write(p.read_bytes())
        urls.append(url)
    loaded, report = load_logs(urls)
    assert report.files == urls
    assert [t.key for t in loaded] == [t.key for t in tracks]
    assert all(np.array_equal(a.x, b.x) and np.array_equal(a.speed, b.speed) for a, b in zip(loaded, tracks,
                                                                                              strict=True))
    with pytest.raises(DataError, match="memory://mplib-test/missing.csv: no such file"):
        load_logs(["memory://mplib-test/missing.csv"])
    assert [t.key for t in load_partition(urls[:1])] == [t.key for t in tracks[:30]]


def test_distributed_learning_equals_local(client: Any, subset: tuple[list[Path], list[Track]],
                                           local_library: MotionPrimitiveLibrary) -> None:
    paths, tracks = subset
    files = [str(paths[0]), paths[1].resolve().as_uri(), str(paths[2])]  # one read through fsspec (file://)
    lib, seg, report = learn_files(files, mapper=DaskMapper(client), n_primitives=M, seed=0)
    assert libraries_close(lib, local_library)
    assert lib.provenance["n_partitions"] == 3
    assert report.files == files and report.n_tracks == len(tracks)
    assert [s.key for s in seg.segmentations_] == [t.key for t in tracks]
    # in-memory tracks spread over the workers give it too
    lib2, _ = learn(tracks, n_primitives=M, seed=0, mapper=DaskMapper(client))
    assert lib2.provenance["n_partitions"] == 2 and libraries_close(lib2, local_library)


def test_cli_learn_on_a_running_scheduler(client: Any, subset: tuple[list[Path], list[Track]],
                                          local_library: MotionPrimitiveLibrary, tmp_path: Path,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    paths, tracks = subset
    out = tmp_path / "lib.json"
    rc = cli_main(["learn", *map(str, paths), "-o", str(out), "--primitives", str(M), "--seed", "0", "--json",
                   "--scheduler", client.scheduler.address])
    assert rc == 0
    payload = json.loads(capsys.readouterr().out)
    assert payload["n_tracks"] == len(tracks) and payload["n_partitions"] == 3
    assert payload["load"]["n_tracks"] == len(tracks)
    assert libraries_close(MotionPrimitiveLibrary.load(out), local_library)


def test_cli_learn_distributed_refuses_emgmm_and_bad_workers(tmp_path: Path,
                                                             capsys: pytest.CaptureFixture[str]) -> None:
    assert cli_main(["learn", "-o", str(tmp_path / "l.json"), "--method", "emgmm", "--workers", "2"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--method probs" in err
    assert cli_main(["learn", "-o", str(tmp_path / "l.json"), "--workers", "0"]) == 2
    with pytest.raises(ParameterError, match="method 'probs'"):
        learn([], method="emgmm", n_primitives=2, mapper=LocalMapper())
