"""The window index built in parallel (simgen.index_build) and its CLI (python -m simgen.index):
the same table for any number of workers, when a pool is used, and the errors."""

from __future__ import annotations

import json
import multiprocessing
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from simgen import cores, index_build
from simgen.dataset import Dataset
from simgen.errors import SimgenError
from simgen.index import main as index_main
from simgen.window_index import SplitConfig, WindowIndex
from simgen.windows import WindowConfig

CFG = WindowConfig(t_obs=8, t_pred=8, stride=2, min_visible=0.5)


def _shard_of(ds: Dataset) -> dict[int, int]:
    return {sid: k for k, rec in enumerate(ds.shards) for sid in rec["scene_ids"]}


@pytest.mark.parametrize("protocol", ["natural", "masked"])
def test_two_workers_build_the_one_process_table(tiny_dataset, tmp_path, protocol):
    serial = WindowIndex(tiny_dataset, protocol, CFG, seed=3, index_dir=tmp_path / "a", workers=1)
    ds = Dataset(tiny_dataset)
    pooled = WindowIndex(ds, protocol, CFG, seed=3, index_dir=tmp_path / "b", workers=2)
    assert serial.built and pooled.built
    shards = {_shard_of(ds)[int(s)] for s in serial.scene_ids()}
    assert len(shards) == 2, "the test needs windows in both shards"
    assert pooled.table.equals(serial.table, check_metadata=True)
    assert len(pooled) == len(serial) > 0
    # The files the workers checked against the manifest count as checked here too.
    files = {f["path"] for rec in ds.shards for f in rec["files"].values()}
    assert ds._checked == files
    w, v = pooled[len(pooled) - 1], serial[len(serial) - 1]
    np.testing.assert_array_equal(w.out_of_sight.center2d, v.out_of_sight.center2d)


def test_auto_uses_a_pool_only_where_it_pays(tiny_dataset, monkeypatch):
    ds = Dataset(tiny_dataset)  # 4 scenes in 2 shards: too small for a pool
    assert index_build.auto_workers(ds) == 1
    monkeypatch.setattr(index_build, "AUTO_MIN_SCENES", 4)
    monkeypatch.setattr(index_build, "free_cores", lambda: 8)
    assert index_build.auto_workers(ds) == 2  # one a shard at most
    monkeypatch.setattr(index_build, "free_cores", lambda: 1)
    assert index_build.auto_workers(ds) == 1
    monkeypatch.setattr(index_build, "free_cores", lambda: 8)
    monkeypatch.setattr(multiprocessing.current_process(), "daemon", True)  # a pool's worker
    assert index_build.auto_workers(ds) == 1


def test_free_cores_counts_this_process_as_using_one(monkeypatch):
    monkeypatch.setattr(cores, "usable_cores", lambda: 8)
    for demand, free in [(1.0, 8), (0.2, 8), (3.4, 6), (8.0, 1), (20.0, 1)]:
        monkeypatch.setattr(cores, "cpu_demand", lambda d=demand: d)
        assert cores.free_cores() == free, demand


def test_a_corrupt_shard_is_named_by_the_workers(tiny_dataset, tmp_path):
    root = tmp_path / "ds"
    shutil.copytree(tiny_dataset, root)
    rec = json.loads((root / "manifest.json").read_text())["shards"][1]["files"]["tracks"]
    path = root / rec["path"]
    path.write_bytes(path.read_bytes()[:-100])
    with pytest.raises(SimgenError, match="does not match its checksum.*--resume"):
        WindowIndex(root, "natural", CFG, index_dir=tmp_path / "ix", workers=2)
    # No index; the good shard's part is kept for the next build.
    assert not list((tmp_path / "ix").glob("*.parquet"))
    assert len(list((tmp_path / "ix" / "parts").rglob("*.parquet"))) <= 1
    with pytest.raises(SimgenError, match="workers must be at least 1"):
        WindowIndex(tiny_dataset, "natural", CFG, index_dir=tmp_path / "ix", workers=0)


def test_cli_builds_then_reuses_each_protocol(tiny_dataset, tmp_path, capsys):
    flags = [str(tiny_dataset), "--t-obs", "8", "--t-pred", "8", "--stride", "2"]
    flags += ["--index-dir", str(tmp_path), "--workers", "2", "--quiet"]
    assert index_main(flags) == 0
    out = capsys.readouterr().out.splitlines()
    assert [line.split(":")[0] for line in out] == ["natural", "masked"]
    assert all("built in" in line for line in out)
    assert index_main(flags) == 0
    again = capsys.readouterr().out.splitlines()
    assert all("already built" in line for line in again)
    # The file is the one WindowIndex finds for the same settings (default min_visible).
    index = WindowIndex(tiny_dataset, "natural", WindowConfig(8, 8, 2), index_dir=tmp_path)
    assert not index.built and str(index.path) in again[0]
    assert f"natural: {len(index)} windows" in again[0]


def test_cli_refuses_bad_input_in_one_sentence(tmp_path, capsys):
    assert index_main([str(tmp_path / "none")]) == 2
    assert "no manifest.json" in capsys.readouterr().err
    assert index_main([str(tmp_path), "--workers", "0"]) == 2
    assert "--workers must be at least 1" in capsys.readouterr().err


def test_a_script_without_a_main_guard_builds_with_workers(tiny_dataset, tmp_path):
    """A notebook-style script calling WindowIndex at its top level: the workers must not run
    the script again (as spawned ones would, and fail before the pool starts)."""
    script = tmp_path / "top_level.py"
    script.write_text(
        "from simgen.window_index import WindowIndex\n"
        "from simgen.windows import WindowConfig\n"
        f"ix = WindowIndex({str(tiny_dataset)!r}, 'natural', WindowConfig(8, 8, 2), "
        f"index_dir={str(tmp_path / 'ix')!r}, workers=2)\n"
        "print('windows', len(ix))\n"
    )
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    proc = subprocess.run(
        [sys.executable, str(script)], capture_output=True, text=True, env=env, timeout=120
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.count("windows ") == 1


def _counting(monkeypatch) -> list[int]:
    """Record the chunk of every shard whose windows are found (in this process)."""
    calls: list[int] = []
    real = index_build.shard_windows

    def counted(ds, rec, *args):
        calls.append(rec["chunk"])
        return real(ds, rec, *args)

    monkeypatch.setattr(index_build, "shard_windows", counted)
    return calls


def test_a_grown_dataset_reads_only_its_new_shards(tiny_dataset, tmp_path, monkeypatch):
    root = tmp_path / "ds"
    shutil.copytree(tiny_dataset, root)
    full = (root / "manifest.json").read_text()
    manifest = json.loads(full)
    first, second = (rec["chunk"] for rec in manifest["shards"])
    manifest["shards"] = manifest["shards"][:1]  # the dataset before its second chunk
    (root / "manifest.json").write_text(json.dumps(manifest))
    calls = _counting(monkeypatch)
    half = WindowIndex(root, "natural", CFG, index_dir=tmp_path / "ix", workers=1)
    assert calls == [first] and half.built
    (root / "manifest.json").write_text(full)  # the second chunk lands
    grown = WindowIndex(root, "natural", CFG, index_dir=tmp_path / "ix", workers=1)
    assert calls == [first, second] and grown.built and grown.path != half.path
    fresh = WindowIndex(tiny_dataset, "natural", CFG, index_dir=tmp_path / "fresh", workers=1)
    assert grown.table.equals(fresh.table, check_metadata=True)
    del calls[:]
    # Another split seed: a new index from the same parts, with the split of a fresh build.
    other = WindowIndex(
        root, "natural", CFG, index_dir=tmp_path / "ix", split=SplitConfig(seed=9), workers=1
    )
    assert other.built and calls == []
    again = WindowIndex(
        tiny_dataset, "natural", CFG, index_dir=tmp_path / "f2", split=SplitConfig(seed=9)
    )
    assert other.table.equals(again.table, check_metadata=True)
    want = SplitConfig(seed=9).assign(other.table["scene_id"].to_numpy())
    assert other.table["split"].to_pylist() == [index_build.SPLITS[k] for k in want]


def test_an_interrupted_build_resumes_and_a_bad_part_is_redone(tiny_dataset, tmp_path, monkeypatch):
    calls = _counting(monkeypatch)
    real = index_build.shard_windows

    def dies_on_the_second(ds, rec, *args):
        if len(calls) == 1:
            calls.append(rec["chunk"])
            raise KeyboardInterrupt
        return real(ds, rec, *args)

    monkeypatch.setattr(index_build, "shard_windows", dies_on_the_second)
    with pytest.raises(KeyboardInterrupt):
        WindowIndex(tiny_dataset, "masked", CFG, index_dir=tmp_path, workers=1)
    parts = list((tmp_path / "parts").rglob("*.parquet"))
    assert len(parts) == 1 and not list(tmp_path.glob("*.parquet"))  # no index yet
    monkeypatch.setattr(index_build, "shard_windows", real)
    calls.clear()
    calls_after = _counting(monkeypatch)
    index = WindowIndex(tiny_dataset, "masked", CFG, index_dir=tmp_path, workers=1)
    assert len(calls_after) == 1 and index.built  # only the shard not finished
    fresh = WindowIndex(tiny_dataset, "masked", CFG, index_dir=tmp_path / "f", workers=1)
    assert index.table.equals(fresh.table, check_metadata=True)
    del calls_after[:]
    # A part that cannot be read (or has other columns) is found again, not trusted.
    parts[0].write_bytes(b"not parquet")
    rebuilt = WindowIndex(tiny_dataset, "masked", CFG, index_dir=tmp_path, rebuild=True)
    assert len(calls_after) == 1 and rebuilt.table.equals(fresh.table, check_metadata=True)
    assert not [p for p in tmp_path.rglob("*") if ".tmp" in p.name]


def test_a_rewritten_shard_gets_a_new_part_and_its_old_one_is_deleted(tiny_dataset, tmp_path):
    """A shard whose content changed (here: no agent visible any more in one of its tracks
    files, checksum updated) is read again, whatever its chunk number, and its stale part
    deleted."""
    import pyarrow as pa
    import pyarrow.compute as pc
    import pyarrow.parquet as pq

    from simgen.dataset import sha256

    root = tmp_path / "ds"
    shutil.copytree(tiny_dataset, root)
    before = WindowIndex(root, "natural", CFG, index_dir=tmp_path / "ix", workers=1)
    (folder,) = (tmp_path / "ix" / "parts").iterdir()
    old_parts = sorted(p.name for p in folder.glob("*.parquet"))
    (folder / "notes.parquet").write_text("not a part")  # not a part's name: left alone
    manifest = json.loads((root / "manifest.json").read_text())
    rec = manifest["shards"][1]
    path = root / rec["files"]["tracks"]["path"]
    tracks = pq.read_table(path)
    k = tracks.schema.get_field_index("visible")
    hidden = pa.array(pc.fill_null(pc.and_(tracks["visible"], False), False))
    pq.write_table(tracks.set_column(k, "visible", hidden), path)
    rec["files"]["tracks"]["sha256"] = sha256(path)
    (root / "manifest.json").write_text(json.dumps(manifest))
    after = WindowIndex(root, "natural", CFG, index_dir=tmp_path / "ix", workers=1)
    fresh = WindowIndex(root, "natural", CFG, index_dir=tmp_path / "fresh", workers=1)
    assert after.table.equals(fresh.table, check_metadata=True)
    gone = set(rec["scene_ids"])
    assert gone & set(before.scene_ids().tolist()) and not gone & set(after.scene_ids().tolist())
    # the rewritten shard's old part is deleted; the others' stay
    new_parts = sorted(p.name for p in folder.glob("*.parquet") if p.name != "notes.parquet")
    assert len(new_parts) == len(old_parts) == len(manifest["shards"])
    (stale,) = set(old_parts) - set(new_parts)
    assert stale.startswith(f"{int(rec['chunk']):06d}-")
    assert (folder / "notes.parquet").is_file()


@pytest.fixture(scope="module")
def ten_shards(tmp_path_factory) -> Path:
    """10 scenes, one a simulation: 10 shards (a pool has work left when Ctrl-C comes)."""
    from conftest import run_generate

    out = tmp_path_factory.mktemp("ten") / "ds"
    run_generate(["--n", 10, "--frames", 40, "--scenes-per-sim", 1, "--warmup", 30, "--seed", 2,
                  "--quiet", "--out", out])  # fmt: skip
    return out


def test_ctrl_c_cancels_the_shards_not_started_and_keeps_the_rest(
    ten_shards, tmp_path, monkeypatch
):
    """Ctrl-C during a pooled build: the shards being read finish (their parts are kept), the
    others are not started, and the rerun reads only what is missing.

    The SIGINT comes from the worker that reads the first shard, once it has read it, so it
    reaches the parent while its pool runs, whatever the machine's speed."""
    import signal
    import time

    real = index_build.shard_windows
    first = Dataset(ten_shards).shards[0]["chunk"]

    def slow(ds, rec, *args):  # runs in the forked workers
        if rec["chunk"] != first:
            time.sleep(3.0)
            return real(ds, rec, *args)
        found = real(ds, rec, *args)
        # A terminal's Ctrl-C reaches the workers too: they ignore it and finish their shard
        os.kill(os.getpid(), signal.SIGINT)
        os.kill(os.getppid(), signal.SIGINT)  # and the building process cancels the rest
        return found

    monkeypatch.setattr(index_build, "shard_windows", slow)
    # Python's Ctrl-C handler, also where pytest was started with SIGINT ignored (a shell
    # starts a background job so, and Python then installs none)
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        with pytest.raises(KeyboardInterrupt):
            WindowIndex(ten_shards, "natural", CFG, index_dir=tmp_path, workers=2)
    finally:
        signal.signal(signal.SIGINT, previous)
    kept = list((tmp_path / "parts").rglob("*.parquet"))
    # At most the first shard, the 2 being read and the 3 a pool queues ahead (fewer on a
    # machine slow to start the pool); 10 without the cancel.
    assert len(kept) <= 6 and not list(tmp_path.glob("*.parquet"))
    assert any(p.name.startswith(f"{int(first):06d}-") for p in kept)  # the read shard's part
    monkeypatch.setattr(index_build, "shard_windows", real)
    calls = _counting(monkeypatch)
    index = WindowIndex(ten_shards, "natural", CFG, index_dir=tmp_path, workers=1)
    assert len(calls) == 10 - len(kept)
    fresh = WindowIndex(ten_shards, "natural", CFG, index_dir=tmp_path / "f", workers=1)
    assert index.table.equals(fresh.table, check_metadata=True) and len(index) > 0


def test_cli_says_an_interrupted_build_is_kept(tiny_dataset, tmp_path, monkeypatch, capsys):
    real = index_build.shard_windows
    seen: list[int] = []

    def interrupted(ds, rec, *args):
        seen.append(rec["chunk"])
        if len(seen) == 2:
            raise KeyboardInterrupt
        return real(ds, rec, *args)

    monkeypatch.setattr(index_build, "shard_windows", interrupted)
    flags = [str(tiny_dataset), "--protocol", "natural", "--index-dir", str(tmp_path)]
    assert index_main([*flags, "--workers", "1", "--quiet"]) == 130
    assert "interrupted: the shards indexed so far are kept; rerun" in capsys.readouterr().err
    assert len(list((tmp_path / "parts").rglob("*.parquet"))) == 1
