"""The shard writer's chunked tables give the bytes of one contiguous table.

``columns_table`` wraps each scene's arrays as one chunk of the shard's columns (no
shard-sized copy); these tests hold it to the writer it replaced: the same values, the same
row groups and the same file bytes as writing the concatenated columns.
"""

from __future__ import annotations

import hashlib

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from simgen.dataset.files import chunk_a_run, scene_runs, write_parquet
from simgen.dataset.schemas import Strings, columns_table


def _runs_by_concatenation(sid: np.ndarray) -> list[int] | None:
    """The run lengths of ``sid`` from the whole column (the writer's earlier rule)."""
    if len(sid) == 0:
        return None
    starts = np.flatnonzero(np.diff(sid)) + 1
    if len(np.unique(sid)) != len(starts) + 1:
        return None
    return np.diff(np.concatenate([[0], starts, [len(sid)]])).tolist()


def test_scene_runs_chunk_by_chunk_equal_the_whole_column():
    rng = np.random.default_rng(3)
    for _ in range(300):
        n = int(rng.integers(0, 6))
        chunks = [rng.integers(0, 4, size=int(rng.integers(0, 5))) for _ in range(n)]
        chunks = [np.sort(c) if rng.random() < 0.7 else c for c in chunks]
        whole = np.concatenate(chunks) if chunks else np.zeros(0, np.int64)
        table = pa.table(
            {
                "scene_id": pa.chunked_array([pa.array(c, pa.int64()) for c in chunks], pa.int64()),
                "frame": pa.chunked_array(
                    [pa.array(np.zeros(len(c), np.int32)) for c in chunks], pa.int32()
                ),
            }
        )
        assert scene_runs(table) == _runs_by_concatenation(whole), chunks


def _scene_part(rng: np.random.Generator, sid: int, rows: int) -> dict:
    names = np.array(["a", "bb", "ccc"], dtype=object)
    codes = rng.integers(0, 3, size=rows).astype(np.int32)
    x = rng.normal(size=rows)
    x[rng.random(rows) < 0.2] = np.nan
    return {
        "scene_id": np.full(rows, sid, dtype=np.int64),
        "frame": np.arange(rows, dtype=np.int32),
        "agent_id": Strings(list(names), codes),
        "agent_type": Strings(list(names[::-1]), codes),
        **{c: rng.normal(size=rows) for c in ("length", "width", "height", "x", "y", "z")},
        "heading": x,
        "gps_x": rng.normal(size=rows),
        "gps_y": rng.normal(size=rows),
        "gps_valid": rng.random(rows) < 0.5,
        **{c: rng.normal(size=rows) for c in ("lat", "lon", "u", "v", "x1", "y1", "x2", "y2")},
        "depth": rng.normal(size=rows),
        "in_fov": rng.random(rows) < 0.5,
        "occlusion": rng.random(rows).astype(np.float32),
        "visible": rng.random(rows) < 0.3,
        "in_front": rng.random(rows) < 0.6,
        "extra_flag": rng.random(rows) < 0.1,
    }


def _sha(path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_chunked_shard_table_writes_the_bytes_of_the_contiguous_one(tmp_path):
    rng = np.random.default_rng(7)
    # scenes of odd sizes, one without rows (it has no row group either way)
    parts = [_scene_part(rng, sid, rows) for sid, rows in ((4, 37), (5, 0), (9, 1500), (12, 3))]
    chunked = columns_table("tracks", parts)
    assert chunked.column("x").num_chunks == 3  # a chunk a scene with rows
    assert chunk_a_run(chunked)
    contiguous = chunked.combine_chunks()
    assert contiguous.schema == chunked.schema and contiguous.num_rows == 1540
    write_parquet(chunked, tmp_path / "a.parquet")
    write_parquet(contiguous, tmp_path / "b.parquet")
    assert _sha(tmp_path / "a.parquet") == _sha(tmp_path / "b.parquet")
    meta = pq.read_metadata(tmp_path / "a.parquet")
    assert [meta.row_group(g).num_rows for g in range(meta.num_row_groups)] == [37, 1500, 3]
    # the values of the concatenation, strings decoded
    back = pq.read_table(tmp_path / "a.parquet")
    want = np.concatenate([p["heading"] for p in parts])
    np.testing.assert_array_equal(back.column("heading").to_numpy(), want)
    ids = [v for p in parts for v in np.asarray(p["agent_id"].values)[p["agent_id"].codes]]
    assert back.column("agent_id").to_pylist() == ids


def test_a_scene_in_two_places_is_not_a_chunk_a_run():
    rng = np.random.default_rng(1)
    parts = [_scene_part(rng, sid, 5) for sid in (1, 2, 1)]
    table = columns_table("tracks", parts)
    assert scene_runs(table) is None and not chunk_a_run(table)
