"""Writing one shard: a chunk's scenes as three Parquet files, all or none."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from simgen.dataset.files import chunk_a_run, sha256, shard_name, temporary_name, write_parquet
from simgen.dataset.schemas import TABLES, columns_table, scene_columns
from simgen.scene import Scene


def write_shard(root: Path, chunk: int, scenes: list[Scene]) -> dict[str, Any]:
    """Write one chunk's three files (temporary names, then rename); return its manifest record."""
    parts: dict[str, list[dict[str, Any]]] = {name: [] for name in TABLES}
    for sc in scenes:
        for name, columns in scene_columns(sc).items():
            parts[name].append(columns)
    record: dict[str, Any] = {
        "chunk": chunk,
        "scene_ids": [sc.scene_id for sc in scenes],
        "files": {},
    }
    # All three files are written under temporary names first and renamed only once all
    # are complete, so a failure never leaves a half-written (or a lone) shard behind.
    tmps: dict[str, Path] = {}
    try:
        for name in TABLES:
            folder = Path(root) / name
            folder.mkdir(parents=True, exist_ok=True)
            tmps[name] = tmp = temporary_name(folder / shard_name(chunk))
            table = columns_table(name, parts[name])  # a chunk a scene
            if not chunk_a_run(table):  # the scenes table (one row group), or no frames
                table = table.combine_chunks()
            write_parquet(table, tmp)
            record["files"][name] = {
                "path": f"{name}/{shard_name(chunk)}",
                "rows": table.num_rows,
                "sha256": sha256(tmp),
            }
    except BaseException:
        for tmp in tmps.values():
            tmp.unlink(missing_ok=True)
        raise
    for name, tmp in tmps.items():
        os.replace(tmp, Path(root) / name / shard_name(chunk))
    return record
