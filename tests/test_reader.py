"""Fast random access: decoded shards in a byte-bounded LRU, batches, any order, same scenes."""

from __future__ import annotations

import dataclasses
import json
import shutil

import numpy as np
import pyarrow.compute as pc
import pyarrow.parquet as pq
import pytest
from test_dataset import assert_scene_equal

from simgen.dataset import Dataset, sha256, write_shard
from simgen.dataset.schemas import scene_from_rows
from simgen.errors import SimgenError


def assert_same(a, b) -> None:
    """Two read-back scenes are identical, field by field, dtypes included."""
    for f in dataclasses.fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray):
            assert x.dtype == y.dtype and x.shape == y.shape, f.name
            assert np.array_equal(x, y, equal_nan=x.dtype.kind == "f"), f.name
        elif f.name == "extras":
            assert list(x) == list(y)
            for c in x:
                assert np.array_equal(x[c], y[c], equal_nan=x[c].dtype.kind == "f"), c
        else:
            assert x == y, f.name


def test_any_order_and_batches_give_the_same_scenes(tiny_dataset):
    ref = {sc.scene_id: sc for sc in Dataset(tiny_dataset)}
    ds = Dataset(tiny_dataset, cache_bytes=1)
    for sid in (3, 0, 2, 1, 3, 0):
        assert_same(ds.scene(sid), ref[sid])
    batch = Dataset(tiny_dataset).scenes([2, 0, 3, 2])
    assert [sc.scene_id for sc in batch] == [2, 0, 3, 2]
    for sc in batch:
        assert_same(sc, ref[sc.scene_id])
    with pytest.raises(SimgenError, match="scene 9 is not in"):
        ds.scenes([0, 9])


def test_scenes_are_the_rows_filtered_by_hand(tiny_dataset):
    """The cached path equals the rows picked out of each table with pyarrow alone."""
    ds = Dataset(tiny_dataset)
    tables = {name: pq.read_table(tiny_dataset / name) for name in ("scenes", "frames", "tracks")}
    for sid in ds.scene_ids:
        pick = {n: t.filter(pc.equal(t["scene_id"], sid)) for n, t in tables.items()}
        by_hand = scene_from_rows(
            pick["scenes"].to_pylist()[0],
            pick["frames"],
            pick["tracks"],
            near=0.5,
            far=60.0,
            max_occlusion=0.5,
            map_dir=str(ds.map_dir),
        )
        assert_same(ds.scene(sid), by_hand)
        assert_scene_equal(by_hand, ds.scene(sid))


def test_cache_is_bounded_by_bytes(tiny_dataset):
    ds = Dataset(tiny_dataset)
    ds[0], ds[2]
    both = ds.cached_bytes
    # Each scene has its own row groups, so scenes (not shards) are read and cached alone.
    assert list(ds._scene_cache) == [(0, None), (2, None)] and not ds._cache and both > 0
    one = Dataset(tiny_dataset, cache_bytes=both // 2 + 1)
    one[0], one[2]
    assert list(one._scene_cache) == [(2, None)] and one.cached_bytes < both  # older dropped
    one[1]
    assert list(one._scene_cache) == [(1, None)]  # least recently used goes first
    scene = one[1]
    for name in ("time", "P", "pos", "ego_pose"):  # a scene owns its arrays, not the cache's
        getattr(scene, name)[:] = -1.0
        assert (getattr(one[1], name) != -1.0).any(), name


def test_open_shard_files_are_bounded(tiny_dataset, monkeypatch):
    import simgen.dataset.reader as reader

    monkeypatch.setattr(reader, "OPEN_SHARDS", 1)
    ds = Dataset(tiny_dataset, cache_bytes=0)  # 2 shards: scenes 0, 1 and 2, 3
    a = ds[0]
    assert sorted(ds._metas) == [0] and len(ds._groups) == 2  # frames and tracks of shard 0
    ds[2]
    assert sorted(ds._metas) == [1] and all("00001" in p for p in ds._groups)  # shard 0 closed
    assert_scene_equal(a, ds[0])  # and reopened when read again
    assert sorted(ds._metas) == [0]


def test_least_recently_used_shard_goes_first(tmp_path):
    from test_windows import hand_scene, write_dataset

    root = tmp_path / "ds"
    write_dataset(root, [hand_scene(0)])
    manifest = json.loads((root / "manifest.json").read_text())
    manifest["shards"] += [write_shard(root, c, [hand_scene(c)]) for c in (1, 2)]
    (root / "manifest.json").write_text(json.dumps(manifest))
    probe = Dataset(root)
    probe.scene(0)
    two = Dataset(root, cache_bytes=2 * probe.cached_bytes)
    for sid in (0, 1, 0, 2):
        two.scene(sid)
    assert [k for k, _ in two._scene_cache] == [0, 2]  # 1 was the least recently used
    two.scene(1)
    assert [k for k, _ in two._scene_cache] == [2, 1]
    assert two.cached_bytes <= two.cache_bytes


def test_the_checksum_is_checked_after_a_shard_is_dropped_and_read_again(tiny_dataset, tmp_path):
    root = tmp_path / "ds"
    shutil.copytree(tiny_dataset, root)
    ds = Dataset(root, cache_bytes=1)
    ds[0], ds[2]  # chunk 0 is now out of the cache, its files checked once
    shard = root / "tracks" / "part-00000.parquet"
    shard.write_bytes(shard.read_bytes()[:100])  # truncated after its first read
    with pytest.raises(SimgenError, match="cannot be read.*--resume"):
        ds[0]
    with pytest.raises(SimgenError, match="checksum"):
        Dataset(root)[0]


def test_rows_out_of_scene_order_read_the_same(tiny_dataset, tmp_path):
    """A shard written by another tool, rows shuffled: the reader sorts them once."""
    root = tmp_path / "ds"
    shutil.copytree(tiny_dataset, root)
    manifest = json.loads((root / "manifest.json").read_text())
    for table in ("frames", "tracks"):
        rec = manifest["shards"][0]["files"][table]
        path = root / rec["path"]
        t = pq.read_table(path)
        pq.write_table(t.take(np.random.default_rng(0).permutation(t.num_rows)), path)
        rec["sha256"] = sha256(path)
    (root / "manifest.json").write_text(json.dumps(manifest))
    ref = Dataset(tiny_dataset)
    for sid in (0, 1):
        want = dataclasses.replace(ref.scene(sid), map_dir=str(root / manifest["map_dir"]))
        assert_same(Dataset(root).scene(sid), want)
