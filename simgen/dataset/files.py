"""Files of a dataset: checksums, the Parquet settings, atomic writes, shard names."""

from __future__ import annotations

import hashlib
import json
import os
import re
import uuid
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq


def sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def scene_runs(table: pa.Table) -> list[int] | None:
    """Row counts of the runs of equal ``scene_id`` in a per-frame table (frames, tracks),
    or None for a table without frames (scenes) or whose scenes are not contiguous.

    Read chunk by chunk (a shard's table has one chunk a scene): no shard-sized array."""
    if "frame" not in table.column_names or "scene_id" not in table.column_names:
        return None
    values: list[int] = []  # each run's scene id
    counts: list[int] = []  # and its rows
    for chunk in table.column("scene_id").chunks:
        sid = chunk.to_numpy()
        if len(sid) == 0:
            continue
        starts = np.flatnonzero(np.diff(sid)) + 1
        edges = np.concatenate([[0], starts, [len(sid)]])
        first = 0
        if values and values[-1] == sid[0]:  # the run goes on from the chunk before
            counts[-1] += int(edges[1])
            first = 1
        values += sid[edges[first:-1]].tolist()
        counts += np.diff(edges[first:]).tolist()
    if not values or len(set(values)) != len(values):
        return None  # no rows, or a scene's rows in two places
    return counts


def chunk_a_run(table: pa.Table) -> bool:
    """Whether each of :func:`scene_runs`' row groups is one chunk of every column, so that
    writing ``table`` gives the bytes that writing it as one contiguous chunk gives."""
    runs = scene_runs(table)
    lengths = [len(c) for c in table.column(0).chunks] if table.num_columns else []
    return (
        runs is not None
        and runs == lengths
        and all([len(c) for c in col.chunks] == lengths for col in table.columns)
    )


def write_parquet(table: pa.Table, path: Path) -> None:
    """Write ``table`` with the project's Parquet settings (not atomic: see :func:`atomic_write`).

    A per-frame table (frames, tracks) gets one row group per scene, so that a reader can
    decode one scene without the rest of the shard (the ``scene_id`` statistics say which
    group holds which scene). Dictionary encoding only for string columns (on floats it
    triples the time and grows the file); statistics only on the join keys, where readers
    use them to skip row groups.
    """
    strings = [f.name for f in table.schema if pa.types.is_string(f.type)]
    keys = [c for c in ("scene_id", "frame", "agent_id") if c in table.column_names]
    options = dict(
        compression="zstd",
        compression_level=1,
        use_dictionary=strings,
        write_statistics=keys,
    )
    runs = scene_runs(table)
    if runs is None:
        pq.write_table(table, path, row_group_size=1 << 20, **options)
        return
    with pq.ParquetWriter(path, table.schema, **options) as writer:
        offset = 0
        for n in runs:
            writer.write_table(table.slice(offset, n), row_group_size=n)
            offset += n


def temporary_name(final: Path) -> Path:
    """Where ``final`` is written before it is renamed: a hidden ``.NAME.tmp`` beside it."""
    final = Path(final)
    return final.with_name(f".{final.name}.tmp")


def atomic_write(final: Path, write: Callable[[Path], None]) -> None:
    """Call ``write(tmp)`` and rename ``tmp`` to ``final``: ``final`` is complete or absent."""
    final = Path(final)
    tmp = temporary_name(final)
    try:
        write(tmp)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    os.replace(tmp, final)


def write_json_atomic(path: Path, data: dict[str, Any]) -> None:
    """Write ``data`` as JSON to ``path`` atomically. The temporary name is this process's
    own (``.NAME.PID-RANDOM.tmp``), so that several processes (``--chunks`` calls, Ray
    tasks) may replace the same file at once: each rename installs one complete file."""
    path = Path(path)
    text = json.dumps(data, indent=1, sort_keys=True) + "\n"
    tmp = path.with_name(f".{path.name}.{os.getpid()}-{uuid.uuid4().hex[:8]}.tmp")
    try:
        tmp.write_text(text)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    os.replace(tmp, path)


def shard_name(chunk: int) -> str:
    return f"part-{chunk:05d}.parquet"


_CHUNK_OF = re.compile(r"^\.?(?:part|chunk)-(\d+)\.")


def chunk_of(name: str) -> int | None:
    """The chunk a dataset file belongs to, from its name (a shard ``part-00012.parquet``,
    a record ``chunk-00012.json`` or either's temporary name), or None for another file."""
    m = _CHUNK_OF.match(name)
    return int(m.group(1)) if m else None
