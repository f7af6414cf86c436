"""The dataset on disk: what is read back equals what was simulated; bad shards are named."""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from conftest import leftover_tmp

from simgen.chunk import run_chunk
from simgen.dataset import TABLES, Dataset, read_manifest, sha256, write_shard
from simgen.errors import SimgenError
from simgen.maps import open_map
from simgen.scene import Scene

CONTRACT = {
    "scenes": [
        "scene_id",
        "seed",
        "backend",
        "map",
        "fps",
        "n_frames",
        "width",
        "height",
        "K",
        "lat0",
        "lon0",
        "noise",
    ],
    "frames": [
        "scene_id",
        "frame",
        "time",
        "ego_x",
        "ego_y",
        "ego_z",
        "ego_yaw",
        "ego_pitch",
        "ego_roll",
        "extrinsic",
        "P",
    ],
    "tracks": [
        "scene_id",
        "frame",
        "agent_id",
        "agent_type",
        "length",
        "width",
        "height",
        "x",
        "y",
        "z",
        "heading",
        "gps_x",
        "gps_y",
        "gps_valid",
        "lat",
        "lon",
        "u",
        "v",
        "x1",
        "y1",
        "x2",
        "y2",
        "depth",
        "in_fov",
        "occlusion",
        "visible",
    ],
}
META = ("scene_id", "seed", "backend", "map", "fps", "image_size", "lat0", "lon0")
THRESHOLDS = ("near", "far", "max_occlusion")  # the camera config's, carried by the scene
PER_FRAME = ("time", "ego_pose", "extrinsic", "P", "K")
PER_AGENT = ("agent_id", "agent_type", "size")
FLOAT32 = ("occlusion",)  # stored as float32 on disk


@pytest.fixture(scope="module")
def simulated(tiny_dataset) -> dict[int, Scene]:
    """The tiny dataset's scenes made again in this process, straight from run_chunk."""
    ds = Dataset(tiny_dataset)
    cfg = ds.config
    (map_dir,) = (tiny_dataset / "maps").iterdir()
    info, buildings = open_map(map_dir)
    scenes = {}
    for chunk in range(cfg.n_chunks):
        for sc in run_chunk(cfg, chunk, map_dir, info, buildings):
            scenes[sc.scene_id] = sc
    return scenes


def corrupt_copy(
    src: Path, dst: Path, table: str = "tracks", chunk: int = 1, keep: float = 0.5
) -> Path:
    """A copy of ``src`` with one shard truncated to ``keep`` of its bytes; returns that shard."""
    shutil.copytree(src, dst)
    shard = dst / table / f"part-{chunk:05d}.parquet"
    data = shard.read_bytes()
    shard.write_bytes(data[: int(len(data) * keep)])
    return shard


def _eq(a, b, what: str) -> None:
    a, b = np.asarray(a), np.asarray(b)
    assert a.shape == b.shape, f"{what}: shape {a.shape} != {b.shape}"
    if a.dtype.kind in "fc" or b.dtype.kind in "fc":
        np.testing.assert_array_equal(
            a.astype(np.float64), b.astype(np.float64), err_msg=what
        )  # NaN == NaN
    else:
        np.testing.assert_array_equal(
            a.astype(str) if a.dtype.kind in "OUS" else a,
            b.astype(str) if b.dtype.kind in "OUS" else b,
            err_msg=what,
        )


def assert_scene_equal(orig: Scene, back: Scene) -> None:
    """Field-by-field equality of a simulated scene and its read-back (agents matched by id)."""
    for f in META:
        assert getattr(back, f) == getattr(orig, f), f
    assert json.dumps(back.noise, sort_keys=True) == orig.noise_json()
    for f in PER_FRAME:
        _eq(getattr(orig, f), getattr(back, f), f)
    # Rows exist only where an agent is present: an agent never present has no rows.
    seen = orig.present.any(axis=0)
    ids = orig.agent_id[seen].astype(str)
    col = {a: k for k, a in enumerate(back.agent_id.astype(str))}
    assert sorted(col) == sorted(ids), "agent ids"
    j = np.flatnonzero(seen)
    k = np.array([col[a] for a in ids], dtype=np.int64)
    for f in PER_AGENT:
        _eq(getattr(orig, f)[j], getattr(back, f)[k], f)
    for f in THRESHOLDS:
        assert getattr(back, f) == getattr(orig, f), f
    skip = set(META) | set(PER_FRAME) | set(PER_AGENT) | set(THRESHOLDS)
    skip |= {"noise", "extras", "map_dir", "frame_extras", "cameras"}
    assert back.cameras == orig.cameras, "cameras"
    assert list(back.frame_extras) == list(orig.frame_extras), "frame extras"
    for name, arr in orig.frame_extras.items():
        _eq(arr, back.frame_extras[name], name)
    for field in dataclasses.fields(Scene):
        if field.name in skip:
            continue
        a, b = getattr(orig, field.name)[:, j], getattr(back, field.name)[:, k]
        present = orig.present[:, j]
        if field.name in FLOAT32:
            a = a.astype(np.float32)
        if a.dtype.kind == "f":  # where absent, the reader fills NaN
            a = np.where(present.reshape(present.shape + (1,) * (a.ndim - 2)), a, np.nan)
        else:  # and False for flags
            a = np.where(present.reshape(present.shape + (1,) * (a.ndim - 2)), a, False)
        _eq(a, b, field.name)
    for name, arr in orig.extras.items():
        assert name in back.extras, f"extra {name} not read back"
        _eq(
            np.asarray(arr)[:, j][orig.present[:, j]],
            back.extras[name][:, k][back.present[:, k]],
            name,
        )


def test_read_back_equals_simulated(tiny_dataset, simulated):
    ds = Dataset(tiny_dataset)
    assert len(ds) == 4 and ds.scene_ids == [0, 1, 2, 3] and ds.complete
    assert sorted(simulated) == ds.scene_ids
    for k, back in enumerate(ds):
        assert back.scene_id == ds.scene_ids[k]
        assert_scene_equal(simulated[back.scene_id], back)
        assert Path(back.map_dir) == ds.map_dir and (ds.map_dir / "net.net.xml").is_file()
    assert sum(int(sc.present.sum()) for sc in simulated.values()) == ds.table("tracks").num_rows


def test_write_shard_reads_back(tmp_path, simulated):
    scenes = [simulated[2], simulated[3]]
    rec = write_shard(tmp_path, 7, scenes)
    assert rec["chunk"] == 7 and rec["scene_ids"] == [2, 3]
    for name in TABLES:
        f = rec["files"][name]
        path = tmp_path / f["path"]
        assert path.name == "part-00007.parquet"
        assert sha256(path) == f["sha256"]
        assert pq.read_metadata(path).num_rows == f["rows"]
    assert not leftover_tmp(tmp_path)


def test_write_shard_failure_leaves_no_shard(tmp_path, simulated, monkeypatch):
    import simgen.dataset.writer as writer

    real = writer.write_parquet
    calls = []

    def flaky(table, where):
        calls.append(where)
        if len(calls) == 3:  # the tracks file: write half of it, then fail (a full disk)
            Path(where).write_bytes(b"PAR1 half")
            raise OSError(28, "No space left on device")
        return real(table, where)

    monkeypatch.setattr(writer, "write_parquet", flaky)
    with pytest.raises(OSError):
        write_shard(tmp_path, 0, [simulated[0]])
    assert not [p for p in tmp_path.rglob("*") if p.is_file()], "a partial shard was left behind"


def test_tables_are_plain_parquet_with_contract_columns(tiny_dataset):
    m = read_manifest(tiny_dataset)
    for name, cols in CONTRACT.items():
        table = pq.read_table(tiny_dataset / name)  # any Parquet reader, no project code
        assert table.column_names[: len(cols)] == cols, name
        assert table.num_rows == sum(r["files"][name]["rows"] for r in m["shards"])
    tracks = pq.read_table(tiny_dataset / "tracks")
    assert tracks.num_rows > 0


def test_manifest(tiny_dataset):
    m = read_manifest(tiny_dataset)
    assert m["format"] == "ost-sim" and m["complete"] is True
    assert m["n_scenes"] == 4 and m["n_chunks"] == 2 and m["seed"] == 3
    assert m["config"]["frames"] == 30 and m["config"]["scenes_per_sim"] == 2
    assert {"simgen", "numpy", "pyarrow"} <= set(m["versions"])
    assert [r["chunk"] for r in m["shards"]] == [0, 1]
    assert [r["scene_ids"] for r in m["shards"]] == [[0, 1], [2, 3]]
    for rec in m["shards"]:
        assert set(rec["files"]) == set(TABLES)
        for f in rec["files"].values():
            assert sha256(tiny_dataset / f["path"]) == f["sha256"]
    assert not leftover_tmp(tiny_dataset)


@pytest.mark.parametrize("verify", [True, False])
def test_truncated_shard_is_named(tiny_dataset, tmp_path, verify):
    shard = corrupt_copy(tiny_dataset, tmp_path / "ds")
    ds = Dataset(tmp_path / "ds", verify=verify)
    ds[0]  # chunk 0 is intact
    with pytest.raises(SimgenError) as exc:
        ds[2]
    msg = str(exc.value)
    assert str(shard) in msg and "--resume" in msg and "\n" not in msg
    with pytest.raises(SimgenError, match="part-00001"):
        ds.table("tracks")


def test_truncated_shard_first_read(tiny_dataset, tmp_path):
    shard = corrupt_copy(tiny_dataset, tmp_path / "ds", chunk=0, keep=0.9)
    with pytest.raises(SimgenError, match="checksum") as exc:
        Dataset(tmp_path / "ds")[0]
    assert str(shard) in str(exc.value)


def test_missing_shard_is_named(tiny_dataset, tmp_path):
    shutil.copytree(tiny_dataset, tmp_path / "ds")
    (tmp_path / "ds" / "frames" / "part-00000.parquet").unlink()
    with pytest.raises(SimgenError, match=r"frames/part-00000\.parquet is missing.*--resume"):
        Dataset(tmp_path / "ds")[0]


def test_not_a_dataset(tmp_path):
    with pytest.raises(SimgenError, match="not an OST-Sim dataset"):
        Dataset(tmp_path)
    (tmp_path / "manifest.json").write_text("{not json")
    with pytest.raises(SimgenError, match="corrupt"):
        Dataset(tmp_path)
    (tmp_path / "manifest.json").write_text(json.dumps({"format": "other"}))
    with pytest.raises(SimgenError, match="not an OST-Sim manifest"):
        Dataset(tmp_path)
    (tmp_path / "manifest.json").write_text(
        json.dumps({"format": "ost-sim", "format_version": 999})
    )
    with pytest.raises(SimgenError, match="format version 999"):
        Dataset(tmp_path)


def test_index_and_scene_lookup(tiny_dataset):
    ds = Dataset(tiny_dataset)
    assert ds[-1].scene_id == 3
    with pytest.raises(IndexError):
        ds[4]
    with pytest.raises(SimgenError, match="scene 99 is not in"):
        ds.scene(99)
    with pytest.raises(SimgenError, match="unknown table"):
        ds.table("nope")
    assert ds.config.n == 4 and ds.config.frames == 30
