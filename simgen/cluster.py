"""Running a dataset's chunks (all, or the ``--chunks`` range): in this process, in a local
process pool (``--workers``), or as tasks on a Ray cluster (``--ray``).

Every runner calls ``task(cfg_dict, chunk, out, progress)`` (``simgen.generate.produce_chunk``)
once per chunk; the task simulates the chunk and writes its shard and record itself, so
the driver only counts scenes and reassembles the manifest as chunks finish. A chunk's
content depends only on the config and its index, so every runner gives the same dataset.

Ray is optional (``pip install -e ".[ray]"``). ``--ray auto`` connects to the cluster that
``ray start`` runs on this machine (or that ``RAY_ADDRESS`` names) and otherwise starts a
local one with every core; ``--ray ADDRESS`` connects to that cluster. A task whose worker
process dies is run again (``max_retries``), a task that raises is not: a
:class:`SimgenError` is the user's to fix. On a cluster, ``--out`` must be a folder every
node sees at the same path, and every node must have the same simgen installed.
"""

from __future__ import annotations

import importlib.util
import itertools
import logging
import os
import signal
import socket
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from contextlib import contextmanager
from multiprocessing import active_children, get_context
from multiprocessing.process import BaseProcess
from queue import Empty
from typing import Any

from simgen.errors import SimgenError

Task = Callable[[dict[str, Any], int, str, Any], dict[str, Any]]
Tick = Callable[[int, int | None], None]  # (chunk, scenes made so far in it, or None: one more)
Finish = Callable[[dict[str, Any]], None]

RAY_INSTALL = (
    '--ray needs Ray, which is not installed; pip install "ost-sim[ray]" '
    '(from a checkout: pip install -e ".[ray]")'
)
MAX_RETRIES = 3  # runs of a chunk whose worker process died, beyond the first


def run_serial(
    task: Task, cfg_dict: dict, todo: Sequence[int], out: str, tick: Tick, finish: Finish
):
    """Run the chunks one after another in this process."""
    for c in todo:
        finish(task(cfg_dict, c, out, lambda chunk: tick(chunk, None)))


_queue: Any = None  # in a pool worker: the queue its scenes are reported to


def _pool_init(queue: Any, preload: str | None = None) -> None:
    """A pool worker's start: keep the progress queue, ignore SIGINT, import the task's
    module. A Ctrl-C is the parent's, which stops the workers itself (:func:`_stop`); they
    were spawned with SIGINT ignored already, so that one while they start prints nothing
    (unless the pool was started outside the main thread)."""
    global _queue
    _queue = queue
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if preload:
        importlib.import_module(preload)


def _started() -> None:
    """Nothing: submitted to make the pool start its workers."""


def _pool_task(task: Task, cfg_dict: dict, chunk: int, out: str) -> dict[str, Any]:
    return task(cfg_dict, chunk, out, _queue)


@contextmanager
def _sigint(handler: Any) -> Iterator[None]:
    """SIGINT handled by ``handler`` (a function, or ``signal.SIG_IGN``) within; left as it is
    outside the main thread (which alone receives signals) and where SIGINT is ignored
    already (a background job)."""
    main = threading.current_thread() is threading.main_thread()
    if not main or signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
        yield
        return
    previous = signal.signal(signal.SIGINT, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def _stop(pool: ProcessPoolExecutor, workers: Sequence[BaseProcess]) -> None:
    """Cancel the chunks not started and end the running ones (their shards, unfinished,
    are not in the manifest, so ``--resume`` runs them again). The pool's manager thread
    reaps the ended workers (a second ``join`` here would race it for their exit status). A
    second Ctrl-C meanwhile is ignored."""
    with _sigint(signal.SIG_IGN):
        for proc in workers:
            proc.terminate()
        pool.shutdown(wait=True, cancel_futures=True)


def run_pool(
    task: Task,
    cfg_dict: dict,
    todo: Sequence[int],
    out: str,
    tick: Tick,
    finish: Finish,
    workers: int,
    before: Callable[[], None] | None = None,
) -> None:
    """Run the chunks in ``workers`` spawned processes; ``before()`` runs in this process
    once the workers are starting (they import the task's module meanwhile: the run's map
    is built while they do). Progress comes back through a
    ``multiprocessing`` queue handed to each worker at its start, whose ``put`` does not
    wait (a manager's queue, which could travel with each call, makes every ``put`` a round
    trip to the manager process: one measurement on the loaded 2-core machine, 19.5 s
    against 14.2 s for a 20-scene chunk).

    A Ctrl-C or a chunk's error stops the run: the chunks not started are cancelled, the
    running ones are ended, and the records handed to ``finish`` so far stand. The workers
    ignore SIGINT. While the chunks run, a Ctrl-C is only noted, and raised as
    :class:`KeyboardInterrupt` between two waits: raised inside ``wait()`` it can leave a
    future's lock held, on which the pool's manager thread then blocks for ever."""
    ctx = get_context("spawn")
    queue = ctx.Queue()
    n = min(workers, len(todo))
    others = set(active_children())
    pool = ProcessPoolExecutor(
        max_workers=n, mp_context=ctx, initializer=_pool_init, initargs=(queue, task.__module__)
    )
    interrupted: list[int] = []
    try:
        with _sigint(signal.SIG_IGN):  # a worker inherits it (each submit may start one)
            for _ in range(n):  # each submit starts a worker while none is idle
                pool.submit(_started)
        if before is not None:
            before()
        with _sigint(signal.SIG_IGN):
            pending = {pool.submit(_pool_task, task, cfg_dict, c, out) for c in todo}
        with _sigint(lambda signum, frame: interrupted.append(signum)):
            while pending and not interrupted:
                finished, pending = wait(pending, timeout=0.2, return_when=FIRST_COMPLETED)
                _drain(queue, tick)
                for fut in finished:
                    finish(fut.result())
        if interrupted:
            raise KeyboardInterrupt
    except BaseException:
        _stop(pool, [p for p in active_children() if p not in others])
        raise
    pool.shutdown(wait=True)
    _drain(queue, tick)  # a worker's last puts may come after its result; it has exited now
    queue.close()


def _drain(queue: Any, tick: Tick) -> None:
    """Hand each chunk index waiting in the progress ``queue`` to ``tick``."""
    while True:
        try:
            tick(queue.get_nowait(), None)
        except Empty:
            return


def parse_chunks(text: str | None, n_chunks: int) -> range | None:
    """``--chunks START:END`` as the range of chunk indices (END exclusive; either may be
    left out, as in a Python slice), checked against the run's ``n_chunks``."""
    if text is None:
        return None
    start, colon, end = text.partition(":")
    try:
        lo = int(start) if start.strip() else 0
        hi = int(end) if end.strip() else n_chunks
    except ValueError:
        lo = hi = -1
    if not colon or lo < 0 or hi < 0:
        raise SimgenError(
            f"--chunks {text!r} is not START:END (simulation indices from 0, END exclusive); "
            "e.g. --chunks 0:5"
        )
    if hi > n_chunks or lo >= n_chunks:
        raise SimgenError(
            f"--chunks {text} is out of range: this run has {n_chunks} simulations "
            f"(--n / --scenes-per-sim), so use START:END within 0:{n_chunks}"
        )
    if hi <= lo:
        raise SimgenError(f"--chunks {text} is empty; END must be greater than START")
    return range(lo, hi)


# -- Ray ----------------------------------------------------------------------------------
def ray_available() -> bool:
    try:
        return importlib.util.find_spec("ray") is not None
    except ValueError:  # sys.modules["ray"] is None: treated as absent
        return False


def start_ray(address: str) -> tuple[bool, float, str]:
    """Connect to (or start) Ray for ``--ray ADDRESS``; returns whether this call made the
    connection (and so must shut it down), the seconds it took, and what it did in words.
    An already initialised Ray (``ray.init`` called by the caller) is used as it is."""
    if not ray_available():
        raise SimgenError(RAY_INSTALL)
    import ray

    if ray.is_initialized():
        return False, 0.0, "used the Ray this process had started"
    if address == "auto":
        found = _running_cluster()
        address = "local" if found is None else found
    check_address(address)
    quiet = dict(log_to_driver=False, logging_level=logging.ERROR, configure_logging=True)
    t0 = time.perf_counter()
    what = f"connected to the Ray cluster at {address}"
    try:
        if address == "local":
            # Its workers run at this process's priority, as --workers' do (Ray's
            # default is nice 15, which loses to any other work on a shared machine).
            os.environ.setdefault("RAY_worker_niceness", str(os.nice(0)))
            ray.init(address="local", include_dashboard=False, **quiet)
            what = "started a local Ray"
        else:
            ray.init(address=address, **quiet)
    except (ConnectionError, ValueError, RuntimeError) as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise SimgenError(
            f"cannot reach the Ray cluster at --ray {address} ({first}); start it with "
            "`ray start --head` or pass --ray auto for a local one"
        ) from None
    cpus = int(ray.cluster_resources().get("CPU", 0))
    return True, time.perf_counter() - t0, f"{what} ({cpus} CPUs)"


def _running_cluster() -> str | None:
    """The address ``--ray auto`` connects to: ``RAY_ADDRESS``, else the cluster that
    ``ray start`` last started on this machine if it answers, else None (start a local one).
    Unlike ``ray.init(address="auto")`` it does not join a Ray that another program started
    for itself (``ray.init()`` in a script), which would end with that program."""
    found = os.environ.get("RAY_ADDRESS") or None
    if found is None:
        try:
            from ray._private.utils import read_ray_address

            found = read_ray_address()
        except Exception:  # a Ray whose private layout moved: start a local one
            return None
        if found is not None:
            try:
                check_address(found, timeout=2.0)
            except SimgenError:  # a stale record of a stopped cluster
                return None
    return found


def check_address(address: str, timeout: float = 5.0) -> None:
    """Refuse a ``--ray`` that is neither ``auto`` nor a ``HOST:PORT``, or a ``HOST:PORT`` (or ``ray://HOST:PORT``) that takes no connection, at once:
    ``ray.init`` would retry an unreachable address for minutes."""
    if address in ("auto", "local"):
        return
    host, _, port = address.split("://")[-1].rpartition(":")
    if not host or not port.isdigit():
        raise SimgenError(
            f"--ray {address} is not auto or HOST:PORT (e.g. --ray 10.0.0.5:6379, the head node's)"
        )
    try:
        socket.create_connection((host, int(port)), timeout=timeout).close()
    except OSError as exc:
        raise SimgenError(
            f"cannot reach the Ray cluster at --ray {address} ({exc.strerror or exc}); start it "
            "with `ray start --head` or pass --ray auto for a local one"
        ) from None


def _progress_actor():
    import ray

    @ray.remote(num_cpus=0)
    class Progress:
        """Scenes made so far, by chunk, as tasks report them (read by the driver)."""

        def __init__(self) -> None:
            self.seen: dict[int, int] = {}

        def tick(self, chunk: int, made: int) -> None:
            self.seen[chunk] = max(self.seen.get(chunk, 0), made)

        def drain(self) -> dict[int, int]:
            out, self.seen = self.seen, {}
            return out

    return Progress.remote()


def _ray_task(task: Task, cfg_dict: dict, chunk: int, out: str, progress: Any) -> dict[str, Any]:
    """One chunk in a Ray worker; each scene made is sent to the progress actor (a retried
    chunk counts from zero again, and the driver keeps the highest count)."""
    made = itertools.count(1)
    return task(cfg_dict, chunk, out, lambda c: progress.tick.remote(c, next(made)))


def run_ray(
    task: Task, cfg_dict: dict, todo: Sequence[int], out: str, tick: Tick, finish: Finish
) -> None:
    """Run each chunk as a Ray task (one CPU each) on the Ray that :func:`start_ray` set
    up; records are handed to ``finish`` as tasks end, in any order."""
    import ray
    from ray.exceptions import RayError, RayTaskError

    remote = ray.remote(num_cpus=1, max_retries=MAX_RETRIES, retry_exceptions=False)(_ray_task)
    progress = _progress_actor()
    chunk_of = {remote.remote(task, cfg_dict, c, out, progress): c for c in todo}
    pending = list(chunk_of)
    try:
        while pending:
            done, pending = ray.wait(pending, num_returns=1, timeout=0.2)
            for chunk, made in ray.get(progress.drain.remote()).items():
                tick(chunk, made)
            for ref in done:
                try:
                    record = ray.get(ref)
                except RayTaskError as exc:
                    if isinstance(exc.cause, SimgenError):
                        raise SimgenError(str(exc.cause)) from None
                    raise exc.as_instanceof_cause() from None
                except RayError as exc:  # the worker died on every try, or the node went away
                    raise SimgenError(
                        f"Ray lost chunk {chunk_of[ref]} on each of its {MAX_RETRIES + 1} tries "
                        f"({type(exc).__name__}); finished chunks are kept, rerun with --resume"
                    ) from None
                finish(record)
    finally:
        for ref in pending:  # after an error or Ctrl-C: the rest are not wanted
            ray.cancel(ref, force=True)
        ray.kill(progress)
