"""The replay read-ahead in a worker process: the next scene's slots and encoder built there.

A replay episode's scene is read (Parquet decoding), gathered into windows, stacked
(:class:`ost_env.observe.Slots`) and encoded (:class:`ost_env.observe.Encoder`) before the
agent's first step. Done in a background thread, most of that work still holds the GIL
(many numpy operations on small arrays) and so takes turns with the agent's steps; a worker
process does it beside them. The worker (``python -m ost_env.replay_worker FD``) opens
its own :class:`ost_env.sources.ReplaySource` of the same config (the dataset, its window
index) and answers one request at a time over a socket pair
(:class:`multiprocessing.connection.Connection`, pickles): ``("scene", scene_id, state,
shown)`` -> the encoder of the scene's first ``shown`` windows, its draws foreseen from
bit-generator ``state``, computed by the same code as in the env's own process, so the
observations are byte-identical; ``("check", scene_id, None, None)`` checks that scene's shard's
checksums in a thread of the worker, ahead of its turn. It draws nothing from the env's
``np_random``.

A plain subprocess rather than :mod:`multiprocessing`: it imports no user ``__main__`` (a
script without a main guard would run again under ``spawn`` or ``forkserver``), forks
nothing from the env's threads, and may be started from a daemonic process (the workers of
``gymnasium.vector.AsyncVectorEnv`` and SB3's ``SubprocVecEnv``). It starts in the
background (a fresh interpreter imports numpy, pyarrow and simgen: about a second) and is
used once it says it is up; until then the read-ahead thread does the work. If the worker
fails, the env's process computes the scene itself (and raises what it raises); a worker
whose env's process is gone reads the end of its socket and exits.

The default ``read_ahead="auto"`` starts it after a few episodes (a short-lived env, a test
or a checker, starts none) and uses the thread until it is up. It answers with the encoder
alone (~1.3 MB a scene of `make demo`, the slots' 1.6 MB not kept), whose next episode's draws
are already foreseen (:meth:`ost_env.observe.Encoder.foresee`), so the env's process is
left with the steps themselves.
"""

from __future__ import annotations

import os
import pickle
import socket
import subprocess
import sys
import threading
import weakref
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from multiprocessing.connection import Connection
from typing import Any

from ost_env.config import EnvConfig

STOP_WAIT = 0.2  # s to wait for the worker to end at close before killing it (it writes nothing)


def can_start() -> bool:
    """Whether this process may start a worker process (a file system to run Python from)."""
    return bool(sys.executable) and hasattr(socket, "socketpair")


def serve(conn: Connection, open_source: Callable[[EnvConfig], Any]) -> None:
    """The worker's loop (see the module docstring): first the config, whose source
    ``open_source`` opens, then requests; ends at ``None`` or at the socket's end (the env
    closed, or its process gone)."""
    try:
        cfg = conn.recv()
        source = open_source(cfg)
    except Exception:
        conn.send("failed")
        return
    conn.send("ready")
    checks = ThreadPoolExecutor(1, thread_name_prefix="ost-replay-check")
    try:
        while True:
            try:
                msg = conn.recv()
            except (EOFError, OSError):
                return
            if msg is None:
                return
            kind, scene_id, state, shown = msg
            if kind == "check":
                checks.submit(source.dataset.check_files, scene_id)  # a failure: read again
                continue
            try:  # the encoder alone: it keeps none of the slots' big arrays
                reply: tuple = ("ok", scene_id, source.arrays(scene_id, state, shown)[1])
            except Exception:  # the env's process computes it itself and raises there
                reply = ("failed", scene_id, None)
            try:
                conn.send(reply)
            except (OSError, ValueError):  # the env's end is closed
                return
    finally:
        checks.shutdown(wait=False, cancel_futures=True)


def _stop(proc: subprocess.Popen, conn: Connection) -> None:
    """Close the socket (the worker, in a receive or sending an answer not taken, sees its
    end and exits) and wait for it, killing it after :data:`STOP_WAIT` s."""
    conn.close()
    try:
        proc.wait(STOP_WAIT)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


class AheadProcess:
    """A worker process that builds the replay scenes the env asks for ahead (see above).

    :meth:`ask` requests a scene (at most one in flight), :meth:`take` returns its
    encoder (waiting for it) or None (not the scene asked for, not up yet, or
    failed). Started in a background thread; :attr:`ready` tells when it is up. Used from
    one thread (the env's)."""

    def __init__(self, cfg: EnvConfig):
        self.cfg = cfg
        self.ready = False
        self.failed = False
        self.asked: int | None = None
        self.served = 0  # scenes taken from the worker
        self._conn: Any = None
        self._proc: Any = None
        self._finalizer: Any = None
        self._closed = False
        self._starter = threading.Thread(target=self._start, name="ost-replay-start", daemon=True)
        self._starter.start()

    def _start(self) -> None:
        try:
            mine, theirs = socket.socketpair()
            env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in sys.path if p)}
            proc = subprocess.Popen(
                [sys.executable, "-m", "ost_env.replay_worker", str(theirs.fileno())],
                pass_fds=(theirs.fileno(),),
                stdin=subprocess.DEVNULL,
                env=env,
            )
            theirs.close()
            conn = Connection(mine.detach())
            self._finalizer = weakref.finalize(self, _stop, proc, conn)
            conn.send(self.cfg)
            up = conn.recv() == "ready" and not self._closed
        except (OSError, EOFError, ValueError, TypeError, pickle.PickleError):
            up = False  # (TypeError: the socket closed under recv() by close())
        if not up:  # no worker: the thread read-ahead goes on
            self.failed = True
            if self._finalizer is not None:
                self._finalizer()
            return
        self._conn, self._proc = conn, proc
        self.ready = True

    def ask(self, scene_id: int, state: dict | None = None, shown: int | None = None) -> bool:
        """Request scene ``scene_id`` (its first ``shown`` windows if given), its draws
        foreseen from bit-generator state ``state`` (and drop an answer not taken); False if
        not possible."""
        if not self.ready or self.failed:
            return False
        try:
            if self.asked is not None:
                self._conn.recv()  # the previous answer, not wanted any more
            self._conn.send(("scene", int(scene_id), state, shown))
        except (OSError, EOFError, ValueError):
            self.failed, self.asked = True, None
            return False
        self.asked = int(scene_id)
        return True

    def check(self, scene_id: int) -> None:
        """Have the worker check scene ``scene_id``'s shard's checksums ahead."""
        if self.ready and not self.failed:
            try:
                self._conn.send(("check", int(scene_id), None, None))
            except (OSError, ValueError):
                self.failed = True

    def take(self, scene_id: int) -> Any:
        """The :class:`ost_env.observe.Encoder` of scene ``scene_id`` if it was the one
        asked for, else None."""
        if self.asked is None or self.failed:
            return None
        asked, self.asked = self.asked, None
        try:
            status, got, arrays = self._conn.recv()
        except (OSError, EOFError, ValueError):
            self.failed = True
            return None
        if status != "ok" or got != asked or asked != int(scene_id):
            return None
        self.served += 1
        return arrays

    def forget(self) -> None:
        """In a forked child: leave the parent's worker alone (no stop at exit)."""
        if self._finalizer is not None:
            self._finalizer.detach()
        self.ready, self.failed = False, True

    def close(self) -> None:
        """End the worker (waiting up to :data:`STOP_WAIT` s, then killing it), also while it
        is starting."""
        self._closed = True
        if self._finalizer is None:  # not started yet: let the start finish first
            self._starter.join()
        if self._finalizer is not None:
            self._finalizer()
        self._starter.join()
        self.ready, self.failed = False, True
