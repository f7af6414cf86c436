"""Streaming windows for datasets larger than memory, and data-parallel ranks.

:class:`StreamWindows` is a :class:`torch.utils.data.IterableDataset` over one split of a
simgen window index. It reads the dataset one *unit* at a time (a shard; or one scene,
each scene having its own Parquet row group) through a :class:`~simgen.dataset.Dataset`
with a small byte-bounded cache, cuts each scene's windows once, and mixes them in a seeded
shuffle buffer of ``buffer`` windows. What it holds is bounded by the buffer, the cache and
one scene's columns, not by the dataset; over an :class:`~simgen.index_reader.IndexReader`
(what :func:`open_stream` opens) the window index adds only a count and two sums a scene
and the row groups being read, not every window's entry.

Each epoch (:meth:`StreamWindows.set_epoch`) the units are permuted by ``(seed, epoch)`` and
dealt to *consumers*: every DDP rank (``torch.distributed`` when initialised, else the
``RANK``/``WORLD_SIZE`` environment, else 0 of 1) times every DataLoader worker. A unit goes
to the consumer with the fewest windows so far (ties: the lowest id), so consumers differ by
at most one unit's windows. Every window of the split is yielded exactly once per epoch
across consumers, unless ``even``: then each consumer yields the same number of windows, the
smallest consumer's count, dropping the others' last windows out of the buffer (fewer than one
unit's windows per consumer; other ones each epoch). DDP needs ``even``: every rank must take
the same number of steps. Same seed, epoch, ranks and workers: the same windows in the same
order.

Example::

    ds = StreamWindows(IndexReader.open("data/sim").split("train"), StreamConfig(buffer=512))
    ds.set_epoch(0)
    loader = torch.utils.data.DataLoader(ds, batch_size=32, collate_fn=Collate(100))
"""

from __future__ import annotations

import copy
import os
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from model.data import SPLITS, DataConfig, parse_spec, sim_index, window_item
from model.errors import DataError
from simgen.dataset.reader import Dataset
from simgen.index_reader import IndexReader
from simgen.window_index import WindowIndex

UNITS = ("auto", "shard", "scene")
STREAM_MODES = ("auto", "on", "off")


def dist_info() -> tuple[int, int]:
    """(rank, world size): from ``torch.distributed`` when initialised, else the ``RANK`` and
    ``WORLD_SIZE`` environment variables (``torchrun`` sets them), else (0, 1)."""
    if torch.distributed.is_available() and torch.distributed.is_initialized():
        return torch.distributed.get_rank(), torch.distributed.get_world_size()
    return int(os.environ.get("RANK", 0)), int(os.environ.get("WORLD_SIZE", 1))


@dataclass(frozen=True)
class StreamConfig:
    """How a split is streamed. ``buffer`` windows mixed at once (0: no buffer, read order);
    ``cache_bytes`` of decoded scenes kept by the reader; ``unit`` dealt to consumers: shard,
    scene, or auto (shards when there are at least two a consumer, else scenes); ``even``
    (None: when the world size is above 1) cuts consumers to equal counts; ``shuffle``
    permutes units, scenes and windows (False: manifest order, for evaluation)."""

    buffer: int = 1024
    cache_bytes: int = 64 << 20
    unit: str = "auto"
    even: bool | None = None
    shuffle: bool = True
    seed: int = 0

    def validate(self) -> StreamConfig:
        if self.unit not in UNITS:
            raise DataError(f"unknown stream unit {self.unit!r}; use one of: {', '.join(UNITS)}")
        if self.buffer < 0 or self.cache_bytes < 0:
            raise DataError(
                f"the shuffle buffer ({self.buffer}) and cache ({self.cache_bytes} bytes) "
                "must be >= 0"
            )
        return self


class StreamWindows(torch.utils.data.IterableDataset):
    """The windows of ``index`` (a :class:`WindowIndex`, an :class:`IndexReader`, or one
    split of either) as a stream of items (:func:`model.data.window_item`, positions in
    sensor frame ``frame``, truth frames ``truth``); see the module docstring.
    ``rank``/``world_size`` override :func:`dist_info` (e.g. 0 of 1 for a validation set
    read whole on one rank). After a pass in this process, ``peak_held`` is the most windows
    held at once (buffer plus the one being placed), ``peak_buffer_bytes`` their largest
    size in bytes and ``peak_cache_bytes`` the reader cache's largest size."""

    def __init__(
        self,
        index: WindowIndex | IndexReader,
        cfg: StreamConfig | None = None,
        frame: str = "auto",
        rank: int | None = None,
        world_size: int | None = None,
        truth: str = "auto",
    ):
        self.cfg = (cfg or StreamConfig()).validate()
        self.frame, self.truth, self.epoch = frame, truth, 0
        self.t_obs, self.t_pred = index.config.t_obs, index.config.t_pred
        self.index = copy.copy(index)  # its own reader, with a small cache
        self.index.dataset = Dataset(
            index.dataset.root, verify=index.dataset.verify, cache_bytes=self.cfg.cache_bytes
        )
        self.index._last = None
        self._rank, self._world = rank, world_size
        self.scene_windows = index.scene_counts()
        # shard chunk -> its scenes with windows here, in id order
        self.shards: dict[int, list[int]] = {}
        for rec in index.dataset.shards:
            mine = sorted(int(s) for s in rec["scene_ids"] if int(s) in self.scene_windows)
            if mine:
                self.shards[int(rec["chunk"])] = mine
        self.peak_held, self.peak_cache_bytes, self.peak_buffer_bytes = 0, 0, 0

    def __len__(self) -> int:
        """Windows of the split (what one epoch yields across consumers without ``even``)."""
        return sum(self.scene_windows.values())

    def set_epoch(self, epoch: int) -> None:
        """Use epoch ``epoch``'s permutation on the next pass (call before each epoch)."""
        self.epoch = int(epoch)

    def ranks(self) -> tuple[int, int]:
        """(rank, world size) this dataset reads for."""
        rank, world = dist_info()
        rank = rank if self._rank is None else self._rank
        world = world if self._world is None else self._world
        if not 0 <= rank < world:
            raise DataError(f"rank {rank} is not in a world of {world} processes")
        return rank, world

    def unit_kind(self, consumers: int) -> str:
        """The unit dealt to ``consumers``: ``cfg.unit``, or for auto shards when there are
        at least two a consumer, else scenes."""
        if self.cfg.unit != "auto":
            return self.cfg.unit
        return "shard" if len(self.shards) >= 2 * consumers else "scene"

    def units(self, consumers: int) -> list[tuple[int, list[int]]]:
        """(unit id, its scene ids) in manifest order: shard chunks, or scene ids."""
        if self.unit_kind(consumers) == "shard":
            return list(self.shards.items())
        return [(s, [s]) for scenes in self.shards.values() for s in scenes]

    def _rng(self, *key: int) -> np.random.Generator:
        return np.random.default_rng([self.cfg.seed, self.epoch, *key])

    def plan(self, workers: int = 1) -> list[list[tuple[int, list[int]]]]:
        """Each consumer's units (``rank * workers + worker``) for this epoch, in read order,
        with scenes in read order (a function of seed, epoch, world size and ``workers``)."""
        _, world = self.ranks()
        consumers = world * max(1, workers)
        units = self.units(consumers)
        order = self._rng(0).permutation(len(units)) if self.cfg.shuffle else range(len(units))
        out: list[list[tuple[int, list[int]]]] = [[] for _ in range(consumers)]
        load = np.zeros(consumers, dtype=np.int64)
        for k in order:
            uid, scenes = units[k]
            c = int(np.argmin(load))  # the first of the least loaded
            if self.cfg.shuffle and len(scenes) > 1:
                scenes = [scenes[j] for j in self._rng(1, uid).permutation(len(scenes))]
            out[c].append((uid, scenes))
            load[c] += sum(self.scene_windows[s] for s in scenes)
        return out

    def counts(self, workers: int = 1, plan: list | None = None) -> list[int]:
        """Windows each consumer yields this epoch (``even`` applied; ``plan`` if known)."""
        _, world = self.ranks()
        plan = self.plan(workers) if plan is None else plan
        n = [sum(self.scene_windows[s] for _, sc in p for s in sc) for p in plan]
        even = self.cfg.even if self.cfg.even is not None else world > 1
        return [min(n)] * len(n) if even else n

    def rank_shards(self, workers: int = 1) -> dict[int, list[int]]:
        """Rank -> the shard chunks its consumers read this epoch (sorted)."""
        plan = self.plan(workers)
        _, world = self.ranks()
        W = max(1, workers)
        where = {s: c for c, scenes in self.shards.items() for s in scenes}
        return {
            r: sorted({where[s] for p in plan[r * W : (r + 1) * W] for _, sc in p for s in sc})
            for r in range(world)
        }

    def _windows(self, scenes: list[int], rng: np.random.Generator | None) -> Iterator[Any]:
        """The items of ``scenes``, read one scene at a time (windows permuted by ``rng``)."""
        for sid in scenes:
            sw = self.index.scene_windows(sid)
            order = rng.permutation(len(sw)) if rng is not None else range(len(sw))
            for j in order:
                yield window_item(sw[int(j)], self.frame, self.truth)
            self.peak_cache_bytes = max(self.peak_cache_bytes, self.index.dataset.cached_bytes)

    def __iter__(self) -> Iterator[dict[str, np.ndarray]]:
        info = torch.utils.data.get_worker_info()
        worker, workers = (info.id, info.num_workers) if info is not None else (0, 1)
        rank, _ = self.ranks()
        c = rank * workers + worker
        plan = self.plan(workers)
        quota, units = self.counts(workers, plan)[c], plan[c]
        rng = self._rng(2, rank, worker) if self.cfg.shuffle else None
        stream = self._windows([s for _, sc in units for s in sc], rng)
        buf: list[dict[str, np.ndarray]] = []
        done, held = 0, 0  # windows yielded; bytes of the buffer's items
        for item in stream:
            size = _nbytes(item)
            self.peak_held = max(self.peak_held, len(buf) + 1)
            self.peak_buffer_bytes = max(self.peak_buffer_bytes, held + size)
            if rng is not None and len(buf) < self.cfg.buffer:  # filling the buffer
                buf.append(item)
                held += size
                continue
            if buf:  # swap in the new window, out a random one
                j = int(rng.integers(len(buf)))  # type: ignore[union-attr]
                buf[j], item = item, buf[j]
                held += size - _nbytes(item)
            if done >= quota:
                return
            done += 1
            yield item
        if rng is not None:
            for j in rng.permutation(len(buf)):
                if done >= quota:
                    return
                done += 1
                yield buf[int(j)]


def _nbytes(item: dict[str, np.ndarray]) -> int:
    return sum(a.nbytes for a in item.values())


def open_stream(
    cfg: DataConfig,
    split: str,
    stream: StreamConfig | None = None,
    progress: bool = False,
    **kw: Any,
) -> StreamWindows:
    """The windows of ``split`` of a sim dataset ``cfg.spec`` as a :class:`StreamWindows`
    (``kw``: its ``rank``/``world_size``), over an :class:`IndexReader` of its window index
    (built first if missing, with a bar if ``progress``). Real pickles (vifi, jrdb) load
    whole: not here."""
    kind, _ = parse_spec(cfg.spec)
    if kind != "sim":
        raise DataError(
            f"--stream reads sim datasets only; {cfg.spec} is a {kind} pickle, read whole "
            "(pass --stream off)"
        )
    if split not in SPLITS:
        raise DataError(f"unknown split {split!r}; use one of: {', '.join(SPLITS)}")
    index = sim_index(cfg, progress=progress, reader=True)
    index = index if split == "all" else index.split(split)
    return StreamWindows(index, stream, frame=cfg.frame, truth=cfg.truth, **kw)


def available_bytes() -> int:
    """Memory the system can still give (``MemAvailable`` on Linux, else all of it)."""
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    except OSError:
        pass
    return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")


def in_memory_bytes(index: WindowIndex | IndexReader, world_size: int = 1) -> int:
    """Estimated bytes one rank's in-memory loader holds for ``index`` (its windows' items,
    a ``1/world_size`` share, plus the reader's cache of their scenes' columns, at most
    1 GiB): items of ``A`` in-sight and ``O`` out-of-sight agents over ``L`` frames take
    about ``L * (18 A + 27 O) + 40 L`` bytes; a track row's window columns about 220
    (measured: 166 MiB estimated, 158 MiB held for bench_loader's 128 scenes)."""
    L = index.config.length
    stats = index.scene_stats()
    total = 18 * stats["in_sight"].sum() + 27 * stats["out_of_sight"].sum() + 40 * len(index)
    items = int(L * total)
    mine = set(stats["scene_id"].tolist())
    track_rows = sum(
        rec["files"]["tracks"]["rows"] * len(mine & set(rec["scene_ids"])) / len(rec["scene_ids"])
        for rec in index.dataset.shards
        if rec["scene_ids"]
    )
    return items // max(1, world_size) + min(int(track_rows * 220), 1 << 30)


def want_stream(mode: str, cfg: DataConfig, ds: Any, world_size: int, budget: float = 0.5) -> bool:
    """Whether ``model.train --stream MODE`` streams: ``on``/``off`` as said; ``auto`` for a
    sim dataset when training data parallel (shards split across ranks) or when the
    in-memory estimate (:func:`in_memory_bytes`) exceeds ``budget`` of the available memory
    shared by this machine's ranks (``LOCAL_WORLD_SIZE``)."""
    if mode not in STREAM_MODES:
        raise DataError(f"unknown --stream {mode!r}; use one of: {', '.join(STREAM_MODES)}")
    kind, _ = parse_spec(cfg.spec)
    if mode != "auto":
        if mode == "on" and kind != "sim":
            open_stream(cfg, "train")  # raises the one-sentence refusal
        return mode == "on"
    if kind != "sim" or cfg.masked_draws > 1:  # several draws are not streamed
        return False
    if world_size > 1:
        return True
    local = int(os.environ.get("LOCAL_WORLD_SIZE", 1))
    return in_memory_bytes(ds.index, world_size) > budget * available_bytes() / max(1, local)
