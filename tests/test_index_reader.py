"""The window index read a row group at a time (simgen/index_reader.py): the same scenes,
counts and windows as the index held whole, a scene split across two row groups read whole,
no more than the groups of the scene being read held at once (also through a stream), and
an index that is missing or corrupt built first."""

from __future__ import annotations

import collections
from types import SimpleNamespace

import numpy as np
import pyarrow.parquet as pq
import pytest
import torch
from conftest import run_generate

from model.stream import StreamConfig, StreamWindows, in_memory_bytes
from simgen import WindowConfig, WindowIndex
from simgen.index_reader import IndexReader
from simgen.window_index import SPLITS

WC = WindowConfig(t_obs=10, t_pred=10, stride=5)
FLAGS = ["--n", 8, "--frames", 40, "--scenes-per-sim", 2, "--warmup", 30, "--seed", 6, "--quiet"]
GROUP = 7  # rows a row group in these tests: most scenes (~5 windows) span two groups


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    out = tmp_path_factory.mktemp("reader") / "ds"
    run_generate([*FLAGS, "--out", out])
    return out


@pytest.fixture
def small_groups(monkeypatch):
    monkeypatch.setattr("simgen.window_index.ROW_GROUP", GROUP)


def open_both(root, folder, protocol="natural"):
    reader = IndexReader.open(root, protocol, WC, index_dir=folder)
    return WindowIndex(root, protocol, WC, index_dir=folder), reader


def test_same_scenes_counts_and_windows_as_the_whole_index(root, tmp_path, small_groups):
    whole, reader = open_both(root, tmp_path)
    assert reader.built and not whole.built  # the reader built it, the index reused it
    assert pq.ParquetFile(reader.path).metadata.num_row_groups == -(-len(whole) // GROUP)
    assert len(reader) == len(whole) > 3 * GROUP
    split_of = {}
    for name in SPLITS:
        a, b = whole.split(name), reader.split(name)
        assert len(a) == len(b) and a.scene_ids().tolist() == b.scene_ids().tolist()
        sa, sb = a.scene_stats(), b.scene_stats()
        assert all(sa[k].tolist() == sb[k].tolist() for k in sa)
        assert b.scene_counts() == {int(s): len(a.scene_range(int(s))) for s in a.scene_ids()}
        split_of.update(dict.fromkeys(b.scene_ids().tolist(), name))
        for sid in b.scene_ids().tolist():
            wa, wb = a.scene_windows(sid), b.scene_windows(sid)
            assert len(wa) == len(wb) > 0
            for j in range(len(wa)):
                x, y = wa[j], wb[j]
                assert (x.scene_id, x.t0) == (y.scene_id, y.t0) == (sid, x.t0)
                for key, arr in x.normalised().items():
                    np.testing.assert_array_equal(arr, y.normalised()[key], err_msg=key)
                np.testing.assert_array_equal(x.P, y.P)
    assert len(split_of) == len(whole.scene_ids())  # every scene in one split


def test_a_scene_across_two_row_groups_is_read_whole(root, tmp_path, small_groups):
    whole, reader = open_both(root, tmp_path)
    lo, hi = reader._group_lo, reader._group_hi
    split = [int(s) for s in whole.scene_ids() if ((lo <= s) & (hi >= s)).sum() == 2]
    assert split, "no scene spans two row groups: the test would prove nothing"
    for sid in split:
        assert len(reader.scene_windows(sid)) == len(whole.scene_range(sid))
        assert reader.scene_counts()[sid] == len(whole.scene_range(sid))


def test_holds_only_the_groups_of_the_scene_read(root, tmp_path, small_groups, monkeypatch):
    whole, reader = open_both(root, tmp_path)
    train = reader.split("train")
    ds = StreamWindows(train, StreamConfig(buffer=4, unit="scene"), rank=0, world_size=1)
    ds.set_epoch(1)
    monkeypatch.setattr(
        torch.utils.data, "get_worker_info", lambda: SimpleNamespace(id=0, num_workers=1)
    )
    got = collections.Counter(tuple(int(v) for v in it["key"]) for it in ds)
    t = whole.split("train")
    assert got == collections.Counter(t.entry(k)[:2] for k in range(len(t)))
    assert 0 < ds.index.peak_rows <= 2 * GROUP < len(whole)  # two groups at most, not all
    # what the reader keeps per scene does not grow with the windows
    scenes = len(reader.scene_ids())
    assert reader.nbytes <= 30 * scenes + 16 * len(reader._group_lo) < whole.nbytes / 4
    assert ds.index.nbytes <= reader.nbytes + whole.nbytes * 2 * GROUP / len(whole)


def test_training_streams_from_the_reader(root, tmp_path):
    from model.data import DataConfig
    from model.train import open_splits

    cfg = DataConfig(spec=f"sim:{root}", t_obs=10, t_pred=10, stride=5, index_dir=str(tmp_path))
    args = SimpleNamespace(stream="on", buffer=8, seed=0, data=cfg.spec)
    train, valid = open_splits(args, cfg, world=1)
    assert isinstance(train.index, IndexReader) and isinstance(valid.index, IndexReader)
    whole = WindowIndex(root, "masked", WC, index_dir=tmp_path)
    assert len(train) == len(whole.split("train")) and len(valid) == len(whole.split("valid"))
    args.stream = "off"
    train, _ = open_splits(args, cfg, world=1)
    assert isinstance(train.index, WindowIndex)


def test_memory_estimate_same_from_the_reader(root, tmp_path):
    whole, reader = open_both(root, tmp_path, "masked")
    for name in ("train", "test"):
        assert in_memory_bytes(reader.split(name), 2) == in_memory_bytes(whole.split(name), 2)
    # worked by hand from the entries: L * (18 A + 27 O + 40) a window, A, O at least 1
    t = whole.split("train")
    L = WC.length
    items = 0
    for k in range(len(t)):
        choice = t.entry(k)[2]
        items += L * (18 * max(len(choice.in_sight), 1) + 27 * max(len(choice.out_of_sight), 1))
        items += 40 * L
    mine = set(t.scene_ids().tolist())
    rows = sum(
        r["files"]["tracks"]["rows"] * len(mine & set(r["scene_ids"])) / len(r["scene_ids"])
        for r in whole.dataset.shards
    )
    assert in_memory_bytes(reader.split("train"), 1) == items + int(rows * 220)


def test_a_missing_or_corrupt_index_is_built_first(root, tmp_path):
    reader = IndexReader.open(root, "natural", WC, index_dir=tmp_path)
    assert reader.built and reader.path.is_file()
    again = IndexReader.open(root, "natural", WC, index_dir=tmp_path)
    assert not again.built and len(again) == len(reader)
    reader.path.write_bytes(b"not parquet")
    rebuilt = IndexReader.open(root, "natural", WC, index_dir=tmp_path)
    assert rebuilt.built and len(rebuilt) == len(reader)
