"""Files of a dataset: checksums, the Parquet settings, atomic writes, shard names."""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq


def sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def write_parquet(table: pa.Table, path: Path) -> None:
    """Write ``table`` with the project's Parquet settings (not atomic: see :func:`atomic_write`).

    Dictionary encoding only for string columns (on floats it triples the time and grows the
    file); statistics only on the join keys, where readers use them to skip row groups.
    """
    strings = [f.name for f in table.schema if pa.types.is_string(f.type)]
    keys = [c for c in ("scene_id", "frame", "agent_id") if c in table.column_names]
    pq.write_table(
        table,
        path,
        compression="zstd",
        compression_level=1,
        row_group_size=1 << 20,
        use_dictionary=strings,
        write_statistics=keys,
    )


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
    text = json.dumps(data, indent=1, sort_keys=True) + "\n"
    atomic_write(path, lambda tmp: tmp.write_text(text))


def shard_name(chunk: int) -> str:
    return f"part-{chunk:05d}.parquet"
