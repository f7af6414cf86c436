"""The streaming loader (model/stream.py) and data-parallel training: every window of a split
once per epoch across 2 ranks x 2 workers, shards disjoint between consumers, equal counts
for DDP, a seed's order, a bounded buffer and cache, splits kept apart, and ``torchrun`` with
two processes training from disjoint shards into a checkpoint that model.evaluate loads."""

from __future__ import annotations

import collections
import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch
from conftest import ROOT, run_generate

from model.data import Collate, DataConfig, window_item
from model.errors import DataError
from model.stream import StreamConfig, StreamWindows, open_stream, want_stream
from simgen import WindowConfig, WindowIndex
from simgen.dataset.reader import Dataset
from simgen.window_index import SplitConfig

WC = WindowConfig(t_obs=10, t_pred=10, stride=5)
# 12 scenes, one a simulation: 12 shards of one scene; ~5 windows a scene of 40 frames.
FLAGS = ["--n", 12, "--frames", 40, "--scenes-per-sim", 1, "--warmup", 30, "--seed", 4, "--quiet"]
SMALL = ["--t-obs", 10, "--t-pred", 10, "--stride", 5, "--d-model", 16, "--layers", 1,
         "--batch-size", 4, "--quiet"]  # fmt: skip


@pytest.fixture(scope="module")
def shards12(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("stream") / "ds"
    run_generate([*FLAGS, "--out", out])
    return out


@pytest.fixture(scope="module")
def index(shards12) -> WindowIndex:
    return WindowIndex(shards12, protocol="masked", config=WC, index_dir=shards12.parent / "ix")


def truth(index: WindowIndex) -> collections.Counter:
    """(scene_id, t0) of every window of ``index``, from its entries (not the stream)."""
    return collections.Counter(index.entry(k)[:2] for k in range(len(index)))


def keys(items) -> list[tuple[int, int]]:
    return [tuple(int(v) for v in it["key"]) for it in items]


def consume(ds: StreamWindows, worker: int, workers: int, monkeypatch) -> list:
    """The items ``ds`` yields as DataLoader worker ``worker`` of ``workers`` (in process)."""
    info = SimpleNamespace(id=worker, num_workers=workers)
    monkeypatch.setattr(torch.utils.data, "get_worker_info", lambda: info)
    return list(ds)


def shard_of(root: Path) -> dict[int, int]:
    manifest = json.loads((root / "manifest.json").read_text())
    return {s: r["chunk"] for r in manifest["shards"] for s in r["scene_ids"]}


@pytest.mark.parametrize("unit", ["shard", "scene"])
def test_every_window_once_across_two_ranks_and_two_workers(index, unit, monkeypatch):
    train = index.split("train")
    where = shard_of(index.dataset.root)
    seen, per_consumer = collections.Counter(), []
    for rank in range(2):
        ds = StreamWindows(train, StreamConfig(buffer=6, unit=unit, even=False), rank=rank,
                           world_size=2)  # fmt: skip
        ds.set_epoch(3)
        for w in range(2):
            got = keys(consume(ds, w, 2, monkeypatch))
            seen.update(got)
            per_consumer.append(got)
    assert seen == truth(train)  # each exactly once
    assert all(per_consumer)  # nobody idle (9 train scenes, 4 consumers)
    sets = [{s for s, _ in got} for got in per_consumer]
    if unit == "shard":
        sets = [{where[s] for s in got} for got in sets]
    for a in range(4):
        for b in range(a + 1, 4):
            assert not sets[a] & sets[b]


def test_items_are_the_index_windows(index, monkeypatch):
    """The streamed items equal model.data's items of the same windows (all fields)."""
    ds = StreamWindows(index, StreamConfig(buffer=4, seed=1), rank=0, world_size=1)
    items = consume(ds, 0, 1, monkeypatch)
    at = {index.entry(k)[:2]: k for k in range(len(index))}
    for it in items[:: max(1, len(items) // 6)]:
        want = window_item(index[at[tuple(int(v) for v in it["key"])]])
        assert want.keys() == it.keys()
        for k in want:
            np.testing.assert_array_equal(it[k], want[k], err_msg=k)


def test_real_dataloader_workers_split_the_rank(index):
    """Two real worker processes of one rank of two: their windows are the rank's, once."""
    train = index.split("train")
    ds = StreamWindows(train, StreamConfig(buffer=5, unit="shard", even=False), rank=1,
                       world_size=2)  # fmt: skip
    plan = ds.plan(workers=2)
    want = collections.Counter(
        (s, t0) for p in plan[2:4] for _, sc in p for s in sc
        for t0 in (train.entry(k)[1] for k in train.scene_range(s))
    )  # fmt: skip
    dl = torch.utils.data.DataLoader(ds, batch_size=3, num_workers=2, collate_fn=Collate(10))
    got = collections.Counter(tuple(k) for b in dl for k in b.key.tolist())
    assert got == want and sum(got.values()) > 0


def test_even_gives_every_consumer_the_same_count(index, monkeypatch):
    train = index.split("train")
    got, largest = [], max(len(train.scene_range(s)) for s in train.scene_ids())
    for rank in range(2):
        ds = StreamWindows(train, StreamConfig(buffer=6, unit="shard"), rank=rank, world_size=2)
        assert ds.cfg.even is None  # even by default in a world of 2
        got += [keys(consume(ds, w, 2, monkeypatch)) for w in range(2)]
    n = [len(g) for g in got]
    assert len(set(n)) == 1 and n[0] > 0
    flat = [k for g in got for k in g]
    assert len(set(flat)) == len(flat) and set(flat) <= set(truth(train))
    assert len(train) - len(flat) < 4 * largest  # under one unit's windows a consumer


def test_same_seed_same_order_other_epoch_other_order(index, monkeypatch):
    cfg = StreamConfig(buffer=8, seed=5)
    a = StreamWindows(index, cfg, rank=0, world_size=1)
    b = StreamWindows(index, cfg, rank=0, world_size=1)
    first = keys(consume(a, 0, 1, monkeypatch))
    assert keys(consume(b, 0, 1, monkeypatch)) == first
    a.set_epoch(1)
    other = keys(consume(a, 0, 1, monkeypatch))
    assert other != first and sorted(other) == sorted(first)
    c = StreamWindows(index, StreamConfig(buffer=8, seed=6), rank=0, world_size=1)
    assert keys(consume(c, 0, 1, monkeypatch)) != first
    plain = StreamWindows(index, StreamConfig(shuffle=False), rank=0, world_size=1)
    assert keys(consume(plain, 0, 1, monkeypatch)) == sorted(first)  # manifest order


@pytest.mark.parametrize("buffer", [0, 3, 10])
def test_the_buffer_bounds_the_windows_held(index, buffer, monkeypatch):
    """Windows read minus windows yielded (what the iterator holds) never exceeds the
    buffer plus the one being placed; the reader's cache stays within its bytes plus one
    scene."""
    ds = StreamWindows(index, StreamConfig(buffer=buffer, cache_bytes=1 << 18), rank=0,
                       world_size=1)  # fmt: skip
    read = [0]
    cut = ds._windows

    def counted(scenes, rng):
        for item in cut(scenes, rng):
            read[0] += 1
            yield item

    monkeypatch.setattr(ds, "_windows", counted)
    held, n = [], 0
    for _ in ds:  # worker 0 of 1 (no DataLoader)
        n += 1
        held.append(read[0] - n)
    assert n == len(index) and max(held) <= buffer  # read - yielded, after each yield
    assert ds.peak_held <= buffer + 1
    if buffer:
        assert max(held) == buffer  # the buffer fills (it is used)
    reader = Dataset(index.dataset.root)
    one_scene = max(reader.scene_rows(int(s)).nbytes for s in index.scene_ids())
    assert ds.peak_cache_bytes <= (1 << 18) + one_scene


def test_splits_stay_apart(shards12, index, monkeypatch):
    split_of = SplitConfig().assign(np.array(sorted(index.scene_ids())))
    split_of = dict(zip(sorted(int(s) for s in index.scene_ids()), split_of, strict=True))
    cfg = DataConfig(spec=f"sim:{shards12}", t_obs=10, t_pred=10, stride=5,
                     index_dir=str(shards12.parent / "ix"))  # fmt: skip
    seen = {}
    for k, name in enumerate(("train", "valid", "test")):
        got = keys(consume(open_stream(cfg, name, rank=0, world_size=1), 0, 1, monkeypatch))
        assert {split_of[s] for s, _ in got} <= {k}
        seen[name] = set(got)
    assert not seen["train"] & seen["valid"] and not seen["train"] & seen["test"]
    assert len(seen["train"]) + len(seen["valid"]) + len(seen["test"]) == len(index)


def test_bad_settings_are_one_sentence(shards12, tmp_path, monkeypatch):
    with pytest.raises(DataError, match="unknown stream unit 'rows'"):
        StreamConfig(unit="rows").validate()
    with pytest.raises(DataError, match="sim datasets only"):
        open_stream(DataConfig(spec="jrdb:x.pkl"), "train")
    cfg = DataConfig(spec=f"sim:{shards12}", t_obs=10, t_pred=10, stride=5,
                     index_dir=str(shards12.parent / "ix"))  # fmt: skip
    with pytest.raises(DataError, match="unknown --stream 'yes'"):
        want_stream("yes", cfg, None, 1)
    ds = open_stream(cfg, "train", rank=0, world_size=1)
    monkeypatch.setattr("model.stream.available_bytes", lambda: 10**12)
    assert not want_stream("auto", cfg, ds, 1) and want_stream("auto", cfg, ds, 2)
    monkeypatch.setattr("model.stream.available_bytes", lambda: 1000)
    assert want_stream("auto", cfg, ds, 1)
    assert not want_stream("auto", DataConfig(spec="jrdb:x.pkl"), None, 1)


def run(*args, timeout: float = 240) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(ROOT), OMP_NUM_THREADS="1")
    return subprocess.run([*map(str, args)], cwd=ROOT, env=env, capture_output=True, text=True,
                          timeout=timeout)  # fmt: skip


@pytest.mark.slow  # two torch processes and an evaluation: ~10 s idle, 25 s loaded
def test_torchrun_two_ranks_train_on_disjoint_shards(shards12, index, tmp_path):
    torchrun = shutil.which("torchrun", path=str(Path(sys.executable).parent)) or "torchrun"
    out, ix = tmp_path / "ddp", tmp_path / "ix"  # no index yet: rank 0 builds it
    proc = run(
        sys.executable, torchrun, "--standalone", "--nproc_per_node", 2,
        "-m", "model.train", "--data", f"sim:{shards12}", "--out", out, "--index-dir", ix,
        "--epochs", 1, *SMALL,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    logs = [json.loads((out / "stream" / f"rank-{r}.json").read_text()) for r in range(2)]
    assert [g["world_size"] for g in logs] == [2, 2] and all(g["stream"] for g in logs)
    assert [g["index_built"] for g in logs] == [True, False]  # rank 1 waited and read it
    a, b = (set(g["shards"]) for g in logs)
    where = shard_of(shards12)
    train = index.split("train")
    assert not a & b and a | b == {where[int(s)] for s in train.scene_ids()}
    assert logs[0]["windows"] == logs[1]["windows"] > 0  # the same steps on both ranks
    assert sorted(os.listdir(out)) == ["best.pt", "last.pt", "log.csv", "stream"]
    ev = run(sys.executable, "-m", "model.evaluate", "--ckpt", out / "best.pt", "--data",
             f"sim:{shards12}", "--split", "all", "--out", tmp_path / "ev")  # fmt: skip
    assert ev.returncode == 0, ev.stderr[-2000:]
    rows = json.loads((tmp_path / "ev" / "eval.json").read_text())["rows"]
    assert rows[0]["windows"] == len(index) and np.isfinite(rows[0]["SUM"])


@pytest.mark.slow  # two torch processes: ~10 s idle
def test_torchrun_ranks_all_stop_with_rank_0s_error_when_its_index_build_fails(shards12, tmp_path):
    """Rank 0 builds the missing index and meets a corrupt shard: it says so in one sentence,
    and rank 1, waiting for the index, stops with the same sentence (not at a barrier until
    torchrun ends it)."""
    root = tmp_path / "ds"
    shutil.copytree(shards12, root, ignore=shutil.ignore_patterns("windows", "ix"))
    rec = json.loads((root / "manifest.json").read_text())["shards"][3]["files"]["tracks"]
    path = root / rec["path"]
    path.write_bytes(path.read_bytes()[:-100])
    torchrun = shutil.which("torchrun", path=str(Path(sys.executable).parent)) or "torchrun"
    proc = run(
        sys.executable, torchrun, "--standalone", "--nproc_per_node", 2,
        "-m", "model.train", "--data", f"sim:{root}", "--out", tmp_path / "ddp",
        "--index-dir", tmp_path / "ix", "--epochs", 1, *SMALL, timeout=120,
    )  # fmt: skip
    assert proc.returncode != 0
    # the two ranks write at once, so their lines may interleave: count the sentences
    err = proc.stderr
    own = re.findall(r"error: shard (\S+) does not match its checksum", err)
    told = re.findall(r"error: rank 0 could not open the data: shard (\S+) does not match", err)
    assert own == told == [str(path)], err[-3000:]
    assert not (tmp_path / "ddp" / "last.pt").exists()


def test_stream_training_is_seeded_and_refuses_real_pickles(shards12, tmp_path, capsys):
    from model.train import main

    ix = shards12.parent / "ix"
    args = ["--data", f"sim:{shards12}", "--index-dir", ix, "--epochs", 2, "--stream", "on",
            "--buffer", 7, *SMALL]  # fmt: skip
    for run in ("a", "b"):
        assert main([*map(str, args), "--out", str(tmp_path / run)]) == 0
    a, b = (torch.load(tmp_path / r / "last.pt", weights_only=False) for r in ("a", "b"))
    assert a["step"] == b["step"] == 2 * -(-44 // 4)  # 44 train windows, batch 4, 2 epochs
    for k in a["state_dict"]:
        assert torch.equal(a["state_dict"][k], b["state_dict"][k]), k
    bad = ["--data", "jrdb:x.pkl", "--stream", "on", "--out", str(tmp_path / "c")]
    capsys.readouterr()
    assert main(bad) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--stream reads sim datasets only" in err
    assert main([*bad[:3], "maybe", *bad[4:]]) == 2
    assert "unknown --stream 'maybe'" in capsys.readouterr().err
