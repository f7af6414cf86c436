"""Building a window index: every shard's usable windows, found shard by shard in this
process or in a pool of worker processes (one shard a task), then put in one table in
scene and start-frame order. What a shard holds depends on that shard alone, so the table
is the same whatever the number of workers.

Each shard's windows are kept as a *part* beside the index (:func:`part_folder`,
:func:`part_path`: named by the settings and by the shard's checksums), so a dataset that
grew, an index that differs only by its split, and a build that was interrupted read only
the shards that have no part yet.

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
import hashlib
import json
import multiprocessing
import re
import signal
import sys
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
from tqdm import tqdm

from simgen.cores import free_cores
from simgen.dataset.files import atomic_write
from simgen.dataset.reader import Dataset
from simgen.dataset.schemas import RowGrid, table_columns
from simgen.errors import SimgenError
from simgen.windows import Choice, Classes, WindowConfig, choose, classify, usable_counts

INDEX_VERSION = 1
SPLITS = ("train", "valid", "test")
META = b"simgen.window_index"
AUTO_MIN_SCENES = 200  # below this (about 1 s of work) a pool's start costs what it saves
AUTO_MAX_WORKERS = 16
_COLUMNS = ["scene_id", "frame", "agent_id", "visible", "in_front"]

PART_SCHEMA = pa.schema(
    [
        ("scene_id", pa.int64()),
        ("t0", pa.int32()),
        ("in_sight", pa.list_(pa.int32())),
        ("out_of_sight", pa.list_(pa.int32())),
        ("dropped_in_sight", pa.int32()),
        ("dropped_out_of_sight", pa.int32()),
    ]
)
# (scene_id, t0, agents) of each usable window
Found = list[tuple[int, int, Choice]]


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


def part_folder(folder: Path, protocol: str, cfg: WindowConfig, seed: int) -> Path:
    """Where the per-shard parts of indexes with these settings are kept, under ``folder``
    (the index's folder): ``parts/<protocol>-<hash of version, config and seed>``. The split
    is not in it: indexes that differ only by their split share the parts."""
    spec = {"version": INDEX_VERSION, "protocol": protocol, "seed": int(seed)}
    spec["config"] = dataclasses.asdict(cfg)
    h = hashlib.sha256(json.dumps(spec, sort_keys=True).encode()).hexdigest()[:16]
    return Path(folder) / "parts" / f"{protocol}-{h}"


def part_path(parts: Path, rec: dict[str, Any]) -> Path:
    """The part file of shard ``rec``: its chunk and a hash of its three files' checksums,
    so a rewritten shard gets a new part."""
    sums = "".join(rec["files"][t]["sha256"] for t in sorted(rec["files"]))
    return (
        parts / f"{int(rec['chunk']):06d}-{hashlib.sha256(sums.encode()).hexdigest()[:16]}.parquet"
    )


def part_table(found: Found) -> pa.Table:
    """One shard's windows as a table (the index's columns but the split)."""
    return pa.table(
        {
            "scene_id": pa.array([w[0] for w in found], pa.int64()),
            "t0": pa.array([w[1] for w in found], pa.int32()),
            "in_sight": pa.array([w[2].in_sight.tolist() for w in found], pa.list_(pa.int32())),
            "out_of_sight": pa.array(
                [w[2].out_of_sight.tolist() for w in found], pa.list_(pa.int32())
            ),
            "dropped_in_sight": pa.array([w[2].dropped_in_sight for w in found], pa.int32()),
            "dropped_out_of_sight": pa.array(
                [w[2].dropped_out_of_sight for w in found], pa.int32()
            ),
        },
        schema=PART_SCHEMA,
    )


def load_part(path: Path) -> pa.Table | None:
    """The part at ``path`` if it is there and readable with the parts' columns, else None."""
    if not path.is_file():
        return None
    try:
        table = pq.read_table(path)
    except (pa.ArrowInvalid, OSError):
        return None
    try:  # Parquet names a list's values "element", Arrow "item": the built parts' names
        return table.select(PART_SCHEMA.names).cast(PART_SCHEMA)
    except (KeyError, pa.ArrowInvalid, pa.ArrowNotImplementedError):
        return None


def shard_part(
    ds: Dataset, rec: dict[str, Any], protocol: str, cfg: WindowConfig, seed: int, parts: Path
) -> pa.Table:
    """Shard ``rec``'s windows, found and written to its part file (atomically)."""
    table = part_table(shard_windows(ds, rec, protocol, cfg, seed))
    try:
        parts.mkdir(parents=True, exist_ok=True)
        atomic_write(part_path(parts, rec), lambda tmp: pq.write_table(table, tmp))
    except OSError as exc:
        raise SimgenError(
            f"cannot write the window index to {parts.parent.parent} ({exc.strerror}); "
            "pass index_dir= (--index-dir) a writable folder"
        ) from None
    return table


def _worker_init(root: str, verify: bool) -> None:
    global _worker_ds
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's: it cancels the rest
    _worker_ds = Dataset(root, verify=verify, cache_bytes=0)


def _worker_task(
    k: int, protocol: str, cfg: WindowConfig, seed: int, parts: Path
) -> tuple[pa.Table, set[str]]:
    assert _worker_ds is not None
    table = shard_part(_worker_ds, _worker_ds.shards[k], protocol, cfg, seed, parts)
    return table, set(_worker_ds._checked)


def find_parts(
    ds: Dataset,
    protocol: str,
    cfg: WindowConfig,
    seed: int,
    parts: Path,
    workers: int,
    progress: bool,
) -> list[pa.Table]:
    """Every shard's part, in shard order: read where a part of this shard's content is kept
    in ``parts``, else found (shard after shard, or in a pool of ``workers`` processes, each
    reading with its own :class:`Dataset`) and kept. So an interrupted build resumes, and a
    dataset that grew has only its new shards read. Once every shard has its part, parts of
    shards rewritten since or gone from the dataset are deleted (:func:`prune_parts`).
    Files the workers checked against their checksums count as checked in ``ds`` too."""
    out: dict[int, pa.Table] = {}
    for k, rec in enumerate(ds.shards):
        table = load_part(part_path(parts, rec))
        if table is not None:
            out[k] = table
    todo = [k for k in range(len(ds.shards)) if k not in out]
    bar = tqdm(total=len(todo), unit="shard", desc="window index", disable=not progress)
    with bar:
        if workers <= 1 or len(todo) <= 1:
            for k in todo:
                out[k] = shard_part(ds, ds.shards[k], protocol, cfg, seed, parts)
                bar.update()
        else:
            _pooled(ds, todo, out, (protocol, cfg, seed, parts), workers, bar.update)
    prune_parts(parts, {part_path(parts, rec).name for rec in ds.shards})
    return [out[k] for k in range(len(ds.shards))]


PART_NAME = re.compile(r"\d{6}-[0-9a-f]{16}\.parquet")


def prune_parts(parts: Path, keep: set[str]) -> int:
    """Delete the parts in ``parts`` not named in ``keep`` (shards rewritten since, or no
    longer in the dataset); other files are left alone. Returns how many were deleted."""
    gone = 0
    for path in parts.glob("*.parquet") if parts.is_dir() else ():
        if PART_NAME.fullmatch(path.name) and path.name not in keep:
            path.unlink(missing_ok=True)
            gone += 1
    return gone


def _pooled(ds: Dataset, todo: list[int], out: dict, task: tuple, workers: int, tick) -> None:
    """Shards ``todo`` read in a pool of ``workers`` processes into ``out``."""
    ctx = multiprocessing.get_context("fork" if sys.platform == "linux" else "spawn")
    init = (str(ds.root), ds.verify)
    pool = ProcessPoolExecutor(
        min(workers, len(todo)), ctx, initializer=_worker_init, initargs=init
    )
    try:
        jobs = {k: pool.submit(_worker_task, k, *task) for k in todo}
        for k, job in jobs.items():
            out[k], checked = job.result()
            ds._checked |= checked
            tick()
    except BrokenProcessPool:
        raise SimgenError(
            "a worker process building the window index died (out of memory?); "
            "pass workers=1 (--workers 1) or free memory and retry"
        ) from None
    finally:  # on an error or Ctrl-C: the shards started finish (their parts are kept)
        pool.shutdown(wait=True, cancel_futures=True)


def build_table(
    ds: Dataset,
    protocol: str,
    cfg: WindowConfig,
    seed: int,
    split: Any,
    key: str,
    folder: Path,
    workers: int = 1,
    progress: bool = False,
) -> pa.Table:
    """The index table of ``ds``: one row per usable window, ordered by scene and start
    frame, with its split (``split``, a :class:`simgen.window_index.SplitConfig`) and the
    build's settings and ``key`` in the schema metadata; the shards' parts are kept in
    :func:`part_folder` of ``folder``."""
    parts = find_parts(
        ds, protocol, cfg, seed, part_folder(folder, protocol, cfg, seed), workers, progress
    )
    table = pa.concat_tables(parts)
    table = table.take(pc.sort_indices(table, [("scene_id", "ascending"), ("t0", "ascending")]))
    sids = table["scene_id"].to_numpy()
    splits = pa.array([SPLITS[k] for k in split.assign(sids)], pa.string())
    table = table.add_column(2, "split", splits).combine_chunks()
    meta = {
        "key": key,
        "version": INDEX_VERSION,
        "protocol": protocol,
        "config": dataclasses.asdict(cfg),
        "seed": int(seed),
        "split": dataclasses.asdict(split),
    }
    return table.replace_schema_metadata({META: json.dumps(meta, sort_keys=True)})
