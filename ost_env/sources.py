"""Where an environment's windows come from: a stored dataset (replay) or a live simulation.

Both give an episode as a list of :class:`simgen.Window` of one clip, in start-frame
order (each step of the env moves to the next one). :func:`make_source` picks one from the
config: ``dataset`` set -> :class:`ReplaySource`, else
:class:`ost_env.live.LiveSource` (imported only then, so replay never loads libsumo).
"""

from __future__ import annotations

import os
import threading
import weakref
from collections.abc import Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import Protocol

import numpy as np

from ost_env.ahead import AheadProcess, can_start
from ost_env.config import ConfigError, EnvConfig
from ost_env.observe import Encoder, Slots, copy_rng
from ost_env.spaces import type_codes
from simgen.cores import cpu_demand, usable_cores
from simgen.dataset.reader import Dataset
from simgen.errors import SimgenError
from simgen.window_cut import Window
from simgen.window_index import FLOAT_FIELDS, SceneWindows, WindowIndex

# An episode reads its scene once (each is served once per pass), so the reader's cache
# needs to hold a few scenes only (the current one and the next, read ahead).
CACHE_BYTES = 16 << 20
# read_ahead="auto" starts the worker process after this many episodes: a short-lived env
# (a test, a checker) never starts one.
AUTO_EPISODES = 4

_SOURCES: weakref.WeakSet[ReplaySource] = weakref.WeakSet()  # for the fork hook below


class Source(Protocol):
    """What the env asks of a source."""

    def restart(self, rng: np.random.Generator) -> None:
        """Start afresh from ``rng`` (a seeded reset): live sources restart their simulation."""

    def episode(self, rng: np.random.Generator) -> Sequence[Window]:
        """The next episode's windows (at least one), drawing any choice from ``rng``."""

    def close(self) -> None: ...


class LazyEpisode(Sequence):
    """A replay episode: the index's windows of scene ``scene_id`` in start order, gathered
    from the scene's rows (read at the first access); pickles as the scene id."""

    def __init__(self, source: ReplaySource, scene_id: int):
        self.source, self.scene_id = source, int(scene_id)
        self.ks = source.index.scene_range(scene_id)
        self._windows: SceneWindows | None = None  # for Window objects only (rendering)
        self._slots: Slots | None = None
        self._encoder: Encoder | None = None  # made with the slots, handed out once
        self._prepared = False  # the source asked for the encoder

    def __getstate__(self) -> dict:
        return {**self.__dict__, "_windows": None, "_slots": None, "_encoder": None}

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update({"_prepared": False, **state})

    def encoder(
        self, cfg: EnvConfig, rng: np.random.Generator | None = None, shown: int | None = None
    ) -> Encoder:
        """A new :class:`ost_env.observe.Encoder` of the episode's windows under ``cfg``
        (the first time, if ``cfg`` is the source's, the one read ahead). ``rng`` (the env's
        ``np_random``, before the episode's first draw) and ``shown`` (the most windows an
        episode shows, None: all) let the read-ahead of the next scene foresee its draws."""
        if not self._prepared:
            self._prepared = True
            self._slots, self._encoder = self.source.prepared(self.scene_id, rng, shown)
        encoder, self._encoder = self._encoder, None
        if encoder is None or cfg != self.source.cfg:
            encoder = Encoder(self.slots(), cfg)
        return encoder

    def __len__(self) -> int:
        return len(self.ks)

    def __getitem__(self, j: int) -> Window:  # type: ignore[override]
        if self._windows is None:
            self._windows = self.source.scene_windows(self.scene_id)
        return self._windows[j]

    def slots(self) -> Slots:
        """The episode's windows stacked (:class:`ost_env.observe.Slots`), gathered from the
        scene's rows for all windows at once (the values :class:`Window` holds)."""
        if self._slots is None:
            self._slots = scene_slots(
                self.source.scene_windows(self.scene_id), self.source.cfg.length
            )
        return self._slots


def scene_slots(sw: SceneWindows, length: int, count: int | None = None) -> Slots:
    """The windows of ``sw`` (all, or the first ``count``) stacked
    (:class:`ost_env.observe.Slots`), ``length`` frames each."""
    t0, cols, used, fl, bl = sw.gather(range(len(sw) if count is None else min(count, len(sw))))
    fr, meta = sw.frames, sw.frames.meta
    f = np.searchsorted(fr.frame, t0)[:, None] + np.arange(length)
    return Slots(
        present=bl[..., 0],
        visible=bl[..., 1],
        gps_valid=bl[..., 3],
        visual_valid=bl[..., 0] & bl[..., 2],
        **{name: fl[..., a:b] for name, (a, b) in FLOAT_FIELDS.items()},
        mask=used,
        type_code=np.where(used, type_codes(fr.labels[1])[cols], 0).astype(np.int8),
        P=fr.P[f],
        ego_pose=fr.ego[f],
        scene_id=np.full(len(t0), sw.scene_id),
        t0=t0,
        image_size=(int(meta["width"]), int(meta["height"])),
        fps=float(meta["fps"]),
    )


class ReplaySource:
    """Episodes over the scenes of one split of a dataset, through its window index.

    An episode is one scene; its windows are the index's usable windows of that scene in
    start-frame order (starts ``stride`` frames apart; a start with no usable window is
    skipped). Scenes come shard by shard: the shards in a random order, each one's scenes in
    a random order (all drawn from the env's ``np_random``), so that a shard is decoded once
    per pass instead of once per episode (a shuffle buffer of one shard, as WebDataset's).
    Pickling keeps the order and the position; the dataset is reopened on unpickling.

    Read-ahead (``read_ahead``): once an episode has its scene, the next scene of the queue
    is read, stacked and encoded while the agent steps through this one, by a background
    thread (``thread``) or a worker process (``process``, :mod:`ost_env.ahead`: the thread
    until it is up); the next shard's checksums are checked ahead the same way. Nothing
    there draws from ``rng``, so episodes are the same with or without it. In this process
    the dataset is only touched under a lock.
    """

    def __init__(self, cfg: EnvConfig, worker: bool = True):
        self.cfg = cfg
        self.worker = worker  # False: never a worker process (the worker's own source)
        self._open()
        self.queue = np.zeros(0, dtype=np.int64)  # scene positions still to serve

    def __getstate__(self) -> dict:
        return {"cfg": self.cfg, "queue": self.queue}

    def __setstate__(self, state: dict) -> None:
        self.cfg, self.worker = state["cfg"], True
        self._open()
        self.queue = state["queue"]

    def _fresh_threads(self) -> None:
        """No read-ahead running (at opening, and in a forked child, where the thread and the
        worker process are the parent's)."""
        self._lock = threading.Lock()
        self._pool: ThreadPoolExecutor | None = None
        self._ahead: tuple[int, Future] | None = None  # (scene id, its prepared arrays)
        self._checking: set[int] = set()  # shards whose checksums are checked ahead
        self._process: AheadProcess | None = None
        self._served = 0  # episodes prepared (read_ahead="auto" starts the worker after a few)
        self._auto: bool | None = None  # read_ahead="auto": a worker process (once decided)

    def scene_windows(self, scene_id: int) -> SceneWindows:
        with self._lock:
            return self.index.scene_windows(scene_id)

    def arrays(
        self, scene_id: int, state: dict | None = None, shown: int | None = None
    ) -> tuple[Slots | None, Encoder]:
        """Scene ``scene_id``'s stacked slots and their encoder, computed here: for its
        first ``shown`` windows only if given (the slots are then None: not all of them);
        with ``state``, the encoder's draws foreseen from that bit-generator state
        (:meth:`ost_env.observe.Encoder.foresee`)."""
        sw = self.scene_windows(scene_id)
        slots = scene_slots(sw, self.cfg.length, shown)
        encoder = Encoder(slots, self.cfg)
        if state is not None:
            encoder.foresee(state)
        return (slots if len(encoder) == len(sw) else None), encoder

    def _use_process(self) -> AheadProcess | None:
        """The worker process, started when ``read_ahead`` asks for it (``process``; ``auto``:
        after :data:`AUTO_EPISODES` episodes, if a core is free then, :func:`core_free`) and
        used once it is up (None: the thread)."""
        mode = self.cfg.read_ahead
        wanted = mode == "process"
        if mode == "auto" and self._served > AUTO_EPISODES and self._auto is None:
            self._auto = core_free()  # decided once, for this source's life
        wanted |= bool(self._auto)
        if self._process is None and self.worker and wanted and can_start():
            self._process = AheadProcess(self.cfg)
        process = self._process
        return process if process is not None and process.ready else None

    def _next_state(
        self, rng: np.random.Generator | None, encoder: Encoder, shown: int | None
    ) -> dict | None:
        """The bit-generator state ``rng`` will be in at the next episode's first draw if
        this episode (``encoder``'s) shows ``shown`` windows (all if None) and nothing else
        draws from it; None without ``rng``."""
        if rng is None:
            return None
        peek = copy_rng(rng)
        n = encoder.draws_made(len(encoder) if shown is None else min(shown, len(encoder)))
        peek.normal(size=n)  # the draws' count, as the encoder makes them
        return peek.bit_generator.state

    def prepared(
        self, scene_id: int, rng: np.random.Generator | None = None, shown: int | None = None
    ) -> tuple[Slots | None, Encoder]:
        """Scene ``scene_id``'s stacked slots (None if made in the worker process or for its
        first ``shown`` windows only) and its encoder (of those windows; read ahead if it was
        the next in the queue), and the read-ahead of the scene after it started, its draws
        foreseen from ``rng`` (see :meth:`LazyEpisode.encoder`)."""
        ahead, self._ahead = self._ahead, None
        self._served += 1
        got = self._process.take(scene_id) if self._process is not None else None
        out = (None, got) if got is not None else None
        if out is None and ahead is not None and ahead[0] == scene_id:
            out = ahead[1].result()
        elif ahead is not None:
            ahead[1].cancel()
        if out is None:
            out = self.arrays(scene_id, None, shown)
        if len(self.queue) and self.cfg.read_ahead != "off":
            nxt = int(self.scene_ids[int(self.queue[0])])
            state = self._next_state(rng, out[1], shown)
            process = self._use_process()
            if process is None or not process.ask(nxt, state, shown):
                if self._pool is None:  # one thread reads scenes, the other checks shards
                    self._pool = ThreadPoolExecutor(2, thread_name_prefix="ost-replay-ahead")
                self._ahead = (nxt, self._pool.submit(self.arrays, nxt, state, shown))
            if self.cfg.verify_checksums:  # the next shard's checksums, long before its turn
                later = self._shard[self.queue]
                new = np.flatnonzero(later != later[0])
                if len(new) and int(later[new[0]]) not in self._checking:
                    self._checking.add(int(later[new[0]]))
                    sid = int(self.scene_ids[int(self.queue[new[0]])])
                    if process is not None:
                        process.check(sid)
                    else:
                        self._pool.submit(self.dataset.check_files, sid)  # failure: read again
        return out

    def _open(self) -> None:
        cfg = self.cfg
        root = Path(cfg.dataset).expanduser()
        try:
            self.dataset = Dataset(root, verify=cfg.verify_checksums, cache_bytes=CACHE_BYTES)
            frames = int(self.dataset.manifest["config"]["frames"])
            if frames < cfg.length:
                raise ConfigError(
                    f"OST env config: the scenes of {root} are {frames} frames long, shorter "
                    f"than one window (t_obs + t_pred = {cfg.length}); lower t_obs/t_pred or "
                    "generate longer scenes (--frames)"
                )
            index = WindowIndex(
                self.dataset,
                cfg.protocol,
                cfg.window_config(),
                seed=cfg.window_seed,
                index_dir=cfg.index_dir,
            )
            self.index = index.split(cfg.split)
            self.scene_ids = self.index.scene_ids()
        except ConfigError:
            raise
        except SimgenError as exc:
            raise ConfigError(f"OST env replay of {root}: {exc}") from None
        except (OSError, ValueError, KeyError) as exc:
            raise ConfigError(
                f"OST env replay of {root}: the dataset is corrupt or unreadable ({exc}); "
                "generate it again"
            ) from None
        if not len(self.scene_ids):
            raise ConfigError(
                f"OST env config: {root} has no usable window in its {cfg.split} split under "
                f"the {cfg.protocol} protocol with t_obs={cfg.t_obs}, t_pred={cfg.t_pred}; "
                "use another split or protocol, or generate more scenes"
            )
        chunk = {s: r["chunk"] for r in self.dataset.shards for s in r["scene_ids"]}
        self._shard = np.array([chunk[int(s)] for s in self.scene_ids], dtype=np.int64)
        self._fresh_threads()
        _SOURCES.add(self)

    def restart(self, rng: np.random.Generator) -> None:
        """A new pass over the scenes, in an order drawn from ``rng``."""
        self.queue = np.zeros(0, dtype=np.int64)

    def episode(self, rng: np.random.Generator) -> Sequence[Window]:
        if not len(self.queue):
            parts = [np.flatnonzero(self._shard == c) for c in np.unique(self._shard)]
            self.queue = np.concatenate(
                [rng.permutation(parts[k]) for k in rng.permutation(len(parts))]
            )
        j, self.queue = int(self.queue[0]), self.queue[1:]
        return LazyEpisode(self, int(self.scene_ids[j]))

    def close(self) -> None:
        """Stop the read-ahead (waiting for a read in progress) and its worker process."""
        pool, self._pool, self._ahead = self._pool, None, None
        if pool is not None:
            pool.shutdown(wait=True, cancel_futures=True)
        process, self._process = self._process, None
        if process is not None:
            process.close()


def core_free() -> bool:
    """Whether a core is free for the read-ahead's worker process: :func:`cpu_demand` below
    the usable cores less a half, and two cores or more."""
    cores = usable_cores()
    return cores >= 2 and cpu_demand() < cores - 0.5


def _after_fork() -> None:
    for source in list(_SOURCES):
        if getattr(source, "_process", None) is not None:
            source._process.forget()
        source._fresh_threads()


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_after_fork)


def make_source(cfg: EnvConfig) -> Source:
    """The source ``cfg`` asks for."""
    if cfg.live:
        from ost_env.live import LiveSource

        return LiveSource(cfg)
    return ReplaySource(cfg)
