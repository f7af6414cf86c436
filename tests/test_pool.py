"""The process pool of ``--workers``: its workers start while the parent builds the map, and
a Ctrl-C or an error stops it."""

import multiprocessing
import os
import signal
import time
from concurrent.futures import wait
from pathlib import Path

import pytest

from simgen import cluster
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


def sigint_ignored(cfg: dict, chunk: int, out: str, progress) -> dict:
    return {"chunk": chunk, "ignored": signal.getsignal(signal.SIGINT) is signal.SIG_IGN}


def test_the_workers_ignore_ctrl_c_which_is_the_parents():
    results = []
    run_pool(sigint_ignored, {}, [0, 1], "out", lambda c, _: None, results.append, 2)
    assert [r["ignored"] for r in results] == [True, True]


def slow(cfg: dict, chunk: int, out: str, progress) -> dict:
    time.sleep(1.5)
    (Path(out) / f"done-{chunk}").touch()
    return {"chunk": chunk}


@pytest.fixture
def ctrl_c_raises():
    """SIGINT raising KeyboardInterrupt, as in a terminal (a background job ignores it)."""
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, previous)


def test_a_ctrl_c_while_waiting_is_raised_between_waits_and_stops_the_workers(
    tmp_path, monkeypatch, ctrl_c_raises
):
    """Raised inside ``wait()``, a KeyboardInterrupt can leave a future's lock held and the
    pool's manager thread blocked on it for ever (the run never ends): here SIGINT arrives
    inside the first wait, which must run to its end."""
    calls = []

    def wait_with_ctrl_c(fs, timeout=None, return_when=None):
        if not calls:
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.05)  # the signal's Python handler runs meanwhile
        calls.append("returned")
        return wait(fs, timeout, return_when)

    monkeypatch.setattr(cluster, "wait", wait_with_ctrl_c)
    t0 = time.monotonic()
    with pytest.raises(KeyboardInterrupt):
        run_pool(slow, {}, range(40), str(tmp_path), lambda c, _: None, lambda r: None, 2)
    assert calls == ["returned"]  # the interrupt came after the wait, and no wait followed
    assert time.monotonic() - t0 < 10
    assert not multiprocessing.active_children()  # the running chunks were ended, not waited for
    assert not list(tmp_path.glob("done-*"))
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


def test_a_run_that_ignores_ctrl_c_goes_on_through_one(monkeypatch):
    """A background job (nohup, ``&``) ignores SIGINT: so does its run."""

    def wait_with_ctrl_c(fs, timeout=None, return_when=None):
        os.kill(os.getpid(), signal.SIGINT)
        return wait(fs, timeout, return_when)

    monkeypatch.setattr(cluster, "wait", wait_with_ctrl_c)
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        results = []
        try:
            run_pool(square, {}, [0, 1, 2], "out", lambda c, _: None, results.append, 2)
        except KeyboardInterrupt:
            pytest.fail("the ignored Ctrl-C stopped the run")
        assert sorted(r["value"] for r in results) == [0, 1, 4]
        assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
    finally:
        signal.signal(signal.SIGINT, previous)
