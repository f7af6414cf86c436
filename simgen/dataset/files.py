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

# numpy dtypes of the Arrow types a shard's columns use
_NUMPY_OF = {
    pa.float64(): np.dtype(np.float64),
    pa.float32(): np.dtype(np.float32),
    pa.int64(): np.dtype(np.int64),
    pa.int32(): np.dtype(np.int32),
}


def arrow_array(values: Any, kind: pa.DataType) -> pa.Array:
    """A 1-D numpy array, or a list of Python values, as an Arrow array of type ``kind``:
    the values ``pa.array(values, type=kind)`` gives, made from the values' buffers.

    ``pa.array`` asks pandas whether its argument is a pandas object, which imports pandas
    (~0.1 s in every process that writes a shard) and costs a few microseconds a column.
    Numbers of ``kind``'s own dtype are wrapped as they are (a copy only where strided),
    booleans are packed into a bitmap, strings encoded as UTF-8; anything else (another
    dtype to cast, a value that is not a string) goes through ``pa.array``.
    """
    if isinstance(values, list):
        if pa.types.is_string(kind) and all(isinstance(v, str) for v in values):
            data = [v.encode() for v in values]
            offsets = np.zeros(len(data) + 1, dtype=np.int32)
            np.cumsum([len(d) for d in data], out=offsets[1:])
            buffers = [None, pa.py_buffer(offsets), pa.py_buffer(b"".join(data))]
            return pa.Array.from_buffers(kind, len(data), buffers)
        dtype = _NUMPY_OF.get(kind)
        exact = (int,) if dtype is not None and dtype.kind == "i" else (int, float)
        if dtype is None or not all(type(v) in exact for v in values):
            return pa.array(values, type=kind)
        values = np.array(values, dtype=dtype)  # an int out of range raises, as pa.array does
    values = np.asarray(values)
    if values.ndim != 1:
        return pa.array(values, type=kind)
    if pa.types.is_boolean(kind) and values.dtype == np.bool_:
        bits = np.packbits(values, bitorder="little")
        return pa.Array.from_buffers(kind, len(values), [None, pa.py_buffer(bits)])
    if _NUMPY_OF.get(kind) == values.dtype:
        data = np.ascontiguousarray(values)
        return pa.Array.from_buffers(kind, len(data), [None, pa.py_buffer(data)])
    return pa.array(values, type=kind)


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
        sid = _int64_values(chunk)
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


def _int64_values(chunk: pa.Array) -> np.ndarray:
    """An int64 Arrow array's values as a numpy view (``to_numpy`` imports pandas)."""
    if chunk.type != pa.int64() or chunk.null_count:
        return chunk.to_numpy()
    return np.frombuffer(chunk.buffers()[1], np.int64, len(chunk), 8 * chunk.offset)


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


SIM_DIR = ".tmp-sumo-"  # what every simulation folder's name starts with


def sim_dir_prefix(chunk: int) -> str:
    """The name prefix of chunk ``chunk``'s simulation folder in the dataset (SUMO's trips
    and log; removed when the simulation ends, and by ``clean_partial`` if its worker was
    killed)."""
    return f"{SIM_DIR}{chunk:05d}-"


def sim_dir_chunk(name: str) -> int | None:
    """The chunk whose simulation folder is named ``name`` (see :func:`sim_dir_prefix`), or
    None for another name."""
    m = _SIM_DIR.match(name)
    return int(m.group(1)) if m else None


_SIM_DIR = re.compile(rf"^{re.escape(SIM_DIR)}(\d{{5,}})-")


_CHUNK_OF = re.compile(r"^\.?(?:part|chunk)-(\d+)\.")


def chunk_of(name: str) -> int | None:
    """The chunk a dataset file belongs to, from its name (a shard ``part-00012.parquet``,
    a record ``chunk-00012.json`` or either's temporary name), or None for another file."""
    m = _CHUNK_OF.match(name)
    return int(m.group(1)) if m else None
