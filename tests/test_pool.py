"""The process pool of ``--workers``: its workers start while the parent builds the map."""

import multiprocessing
import time
from pathlib import Path

import pytest

from simgen.cluster import run_pool
from simgen.errors import SimgenError


def square(cfg: dict, chunk: int, out: str, progress) -> dict:
    progress.put(chunk)
    return {"chunk": chunk, "value": chunk * chunk}


def fail_first(cfg: dict, chunk: int, out: str, progress) -> dict:
    if chunk == 0:
        raise SimgenError("chunk 0 failed")
    time.sleep(0.2)
    (Path(out) / f"done-{chunk}").touch()
    return {"chunk": chunk}


def test_a_failing_chunk_cancels_the_chunks_not_started(tmp_path):
    with pytest.raises(SimgenError, match="chunk 0 failed"):
        run_pool(fail_first, {}, range(20), str(tmp_path), lambda c, _: None, lambda r: None, 2)
    # the other worker's chunk and those already queued may finish; the rest never start
    assert len(list(tmp_path.glob("done-*"))) <= 5
    assert not multiprocessing.active_children()


def test_the_workers_are_starting_when_before_runs_and_every_chunk_comes_back():
    live, results, ticks = [], [], []

    def before():
        live.append(len(multiprocessing.active_children()))

    run_pool(square, {}, [0, 1, 2, 3], "out", lambda c, _: ticks.append(c), results.append, 2,
             before)  # fmt: skip
    assert live == [2]  # both workers were started before the map was built
    assert sorted(r["value"] for r in results) == [0, 1, 4, 9]
    assert sorted(ticks) == [0, 1, 2, 3]
    assert not multiprocessing.active_children()


def test_an_error_in_before_stops_the_pool_and_leaves_no_worker():
    def before():
        raise SimgenError("no map")

    results = []
    with pytest.raises(SimgenError, match="no map"):
        run_pool(square, {}, [0, 1], "out", lambda c, _: None, results.append, 2, before)
    assert results == [] and not multiprocessing.active_children()
