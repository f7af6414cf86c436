"""Building a window index: every shard's usable windows, found shard by shard in this
process or in a pool of worker processes (one shard a task), then put in one table in
scene and start-frame order. What a shard holds depends on that shard alone, so the table
is the same whatever the number of workers.

``workers=None`` (the default of :class:`simgen.window_index.WindowIndex`) picks a pool
when it pays: a dataset of at least ``AUTO_MIN_SCENES`` scenes in two shards or more, two
cores or more free (:func:`simgen.cores.free_cores`), and not in a daemonic process (a
vector env's or a DataLoader's workers, which may not start processes); then one worker a
free core, at most one a shard and ``AUTO_MAX_WORKERS``. On Linux the workers are forked,
as a DataLoader's: a user's script that builds an index at its top level, without an
``if __name__ == "__main__":`` guard, works (spawned workers would run it again) and the
workers start without importing anything; elsewhere they are spawned.
"""

from __future__ import annotations

import dataclasses
import json
import multiprocessing
import sys
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from typing import Any

import numpy as np
import pyarrow as pa
from tqdm import tqdm

from simgen.cores import free_cores
from simgen.dataset.reader import Dataset
from simgen.dataset.schemas import RowGrid, table_columns
from simgen.errors import SimgenError
from simgen.windows import Choice, Classes, WindowConfig, choose, classify, usable_counts

INDEX_VERSION = 1
SPLITS = ("train", "valid", "test")
META = b"simgen.window_index"
AUTO_MIN_SCENES = 200  # below this a pool's start (about 0.5 s a worker) costs what it saves
AUTO_MAX_WORKERS = 16
_COLUMNS = ["scene_id", "frame", "agent_id", "visible", "in_front"]

Found = list[tuple[int, int, Choice]]  # (scene_id, t0, agents) of each usable window


def _per_scene(x: np.ndarray, off: np.ndarray) -> np.ndarray:
    """Sums of ``x`` (W, sum N) over each scene's agent columns ``off[j]:off[j + 1]``
    (cumulative sums, as scenes may have no agents): (W, n_scenes)."""
    cs = np.zeros((x.shape[0], x.shape[1] + 1), dtype=np.int64)
    np.cumsum(x, axis=1, out=cs[:, 1:])
    return cs[:, off[1:]] - cs[:, off[:-1]]


def shard_windows(
    ds: Dataset, rec: dict[str, Any], protocol: str, cfg: WindowConfig, seed: int
) -> Found:
    """The usable windows of one shard's scenes (manifest record ``rec``)."""
    tables = ds.shard_tables(
        rec,
        columns={"scenes": ["scene_id", "n_frames"], "frames": ["scene_id"], "tracks": _COLUMNS},
        as_dictionary=True,
    )
    tr = table_columns(tables["tracks"])
    order = np.lexsort((tr["frame"], tr["scene_id"]))
    tr = {c: v[order] for c, v in tr.items()}
    sid = tr["scene_id"]
    ids, lo = np.unique(sid, return_index=True)
    hi = np.append(lo[1:], len(sid))
    span = {int(s): (int(a), int(b)) for s, a, b in zip(ids, lo, hi, strict=True)}
    n_frames = {r["scene_id"]: r["n_frames"] for r in tables["scenes"].to_pylist()}
    out = []
    for T in sorted(set(n_frames.values())):
        # One (T, sum N) grid of all this shard's T-frame scenes: agents side by side.
        scenes = [s for s in sorted(n_frames) if n_frames[s] == T and s in span]
        if not scenes:
            continue
        rows = [np.arange(*span[s]) for s in scenes]
        grids = [RowGrid(tr["frame"][r], tr["agent_id"].codes[r], T) for r in rows]
        off = np.concatenate([[0], np.cumsum([g.shape[1] for g in grids])]).astype(np.int64)
        total = int(off[-1])
        flat = np.concatenate([g.t * total + o + g.i for g, o in zip(grids, off, strict=False)])
        picked = np.concatenate(rows)
        masks = {}
        for name in ("present", "visible", "in_front"):
            m = np.zeros(T * total, dtype=bool)
            m[flat] = True if name == "present" else tr[name][picked]
            masks[name] = m.reshape(T, total)
        cl = classify(masks["present"], masks["visible"], masks["in_front"], cfg)

        usable = usable_counts(
            protocol,
            cfg,
            _per_scene(cl.in_sight, off),
            _per_scene(cl.hidden, off),
            _per_scene(cl.seen, off),
        )
        for w, j in zip(*np.nonzero(usable), strict=True):
            sl = slice(int(off[j]), int(off[j + 1]))
            part = Classes(cl.starts, cl.in_sight[:, sl], cl.hidden[:, sl], cl.seen[:, sl])
            agent_id = tr["agent_id"].values[grids[j].keys]
            choice = choose(part, int(w), agent_id, protocol, cfg, seed, scenes[j])
            out.append((scenes[j], int(cl.starts[w]), choice))
    return out


def auto_workers(ds: Dataset) -> int:
    """The workers ``workers=None`` gives for ``ds`` (see the module's docstring)."""
    if len(ds.shards) < 2 or len(ds.scene_ids) < AUTO_MIN_SCENES:
        return 1
    if multiprocessing.current_process().daemon:
        return 1
    free = free_cores()
    return 1 if free < 2 else min(free, len(ds.shards), AUTO_MAX_WORKERS)


_worker_ds: Dataset | None = None  # in a pool worker: its own Dataset of the same root


def _worker_init(root: str, verify: bool) -> None:
    global _worker_ds
    _worker_ds = Dataset(root, verify=verify, cache_bytes=0)


def _worker_task(k: int, protocol: str, cfg: WindowConfig, seed: int) -> tuple[Found, set[str]]:
    assert _worker_ds is not None
    found = shard_windows(_worker_ds, _worker_ds.shards[k], protocol, cfg, seed)
    return found, set(_worker_ds._checked)


def find_windows(
    ds: Dataset, protocol: str, cfg: WindowConfig, seed: int, workers: int, progress: bool
) -> Found:
    """Every shard's windows, shard after shard (``workers`` 1) or in a pool of ``workers``
    processes, each reading the shards with its own :class:`Dataset`. Files the
    workers checked against their checksums count as checked in ``ds`` too."""
    bar = tqdm(total=len(ds.shards), unit="shard", desc="window index", disable=not progress)
    found: Found = []
    with bar:
        if workers <= 1 or len(ds.shards) <= 1:
            for rec in ds.shards:
                found += shard_windows(ds, rec, protocol, cfg, seed)
                bar.update()
            return found
        ctx = multiprocessing.get_context("fork" if sys.platform == "linux" else "spawn")
        n = min(workers, len(ds.shards))
        init = (str(ds.root), ds.verify)
        try:
            with ProcessPoolExecutor(n, ctx, initializer=_worker_init, initargs=init) as pool:
                jobs = [
                    pool.submit(_worker_task, k, protocol, cfg, seed) for k in range(len(ds.shards))
                ]
                for job in jobs:  # in shard order
                    part, checked = job.result()
                    found += part
                    ds._checked |= checked
                    bar.update()
        except BrokenProcessPool:
            raise SimgenError(
                "a worker process building the window index died (out of memory?); "
                "pass workers=1 (--workers 1) or free memory and retry"
            ) from None
    return found


def build_table(
    ds: Dataset,
    protocol: str,
    cfg: WindowConfig,
    seed: int,
    split: Any,
    key: str,
    workers: int = 1,
    progress: bool = False,
) -> pa.Table:
    """The index table of ``ds``: one row per usable window, ordered by scene and start
    frame, with its split (``split``, a :class:`simgen.window_index.SplitConfig`) and the
    build's settings and ``key`` in the schema metadata."""
    found = find_windows(ds, protocol, cfg, seed, workers, progress)
    found.sort(key=lambda w: (w[0], w[1]))
    sids = np.array([w[0] for w in found], dtype=np.int64)
    meta = {
        "key": key,
        "version": INDEX_VERSION,
        "protocol": protocol,
        "config": dataclasses.asdict(cfg),
        "seed": int(seed),
        "split": dataclasses.asdict(split),
    }
    table = pa.table(
        {
            "scene_id": pa.array(sids, pa.int64()),
            "t0": pa.array([w[1] for w in found], pa.int32()),
            "split": pa.array([SPLITS[k] for k in split.assign(sids)], pa.string()),
            "in_sight": pa.array([w[2].in_sight.tolist() for w in found], pa.list_(pa.int32())),
            "out_of_sight": pa.array(
                [w[2].out_of_sight.tolist() for w in found], pa.list_(pa.int32())
            ),
            "dropped_in_sight": pa.array([w[2].dropped_in_sight for w in found], pa.int32()),
            "dropped_out_of_sight": pa.array(
                [w[2].dropped_out_of_sight for w in found], pa.int32()
            ),
        }
    )
    return table.replace_schema_metadata({META: json.dumps(meta, sort_keys=True)})
