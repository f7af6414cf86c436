"""``--chunks START:END``: calls that split one dataset, one of them running while the other
does, give the dataset of a single call; a call touches only its own chunks' files; bad
ranges and a call with another config are refused in one line."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
from conftest import popen_generate, run_generate
from test_cli import fails, snapshot

from simgen.dataset import Dataset
from simgen.dataset.compare import compare_datasets

# 6 scenes in 3 simulations of 2.
FLAGS = ["--n", "6", "--scenes-per-sim", "2", "--frames", "60", "--warmup", "30", "--seed", "5"]


@pytest.fixture(scope="module")
def one_call(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("chunks") / "one"
    run_generate([*FLAGS, "--out", out, "--quiet"])
    return out


@pytest.fixture(scope="module")
def two_calls(tmp_path_factory) -> tuple[Path, list[str]]:
    """The same dataset made by two calls at once into one fresh folder: 1:3 and 0:1."""
    out = tmp_path_factory.mktemp("chunks") / "two"
    first = popen_generate([*FLAGS, "--out", out, "--chunks", "1:3", "--quiet"])
    try:
        second = run_generate([*FLAGS, "--out", out, "--chunks", ":1", "--quiet"])
    finally:
        stdout, stderr = first.communicate(timeout=120)
    assert first.returncode == 0, stderr
    return out, [stdout, second.stdout]


def test_two_concurrent_calls_give_the_dataset_of_one_call(one_call, two_calls):
    out, stdouts = two_calls
    same, lines = compare_datasets(one_call, out)
    assert same, "\n".join(lines)
    m = json.loads((out / "manifest.json").read_text())
    assert (
        m["complete"]
        and m["usable"] == json.loads((one_call / "manifest.json").read_text())["usable"]
    )
    assert [sc.scene_id for sc in Dataset(out)] == list(range(6))
    # Each call's summary counts its own scenes; the last line says how far the dataset is.
    scenes = sorted(int(s.split("scenes    ")[1].split()[0]) for s in stdouts)
    assert scenes == [2, 4]
    assert all(s.strip().splitlines()[-1].startswith("chunks    ") for s in stdouts)
    assert any("(complete)" in s for s in stdouts)


def test_a_call_deletes_only_its_own_chunks_files(two_calls, tmp_path):
    ds = tmp_path / "ds"
    shutil.copytree(two_calls[0], ds)
    mine = ds / "tracks" / ".part-00000.parquet.tmp"  # what a killed call of chunk 0 left
    theirs = ds / "tracks" / ".part-00002.parquet.tmp"  # another call writing chunk 2 now
    sim = ds / ".tmp-sumo-x"  # no chunk's: left alone
    my_sim = ds / ".tmp-sumo-00000-k1ll3d"  # the simulation folder of a killed chunk 0
    their_sim = ds / ".tmp-sumo-00002-runs"  # another call simulating chunk 2 now
    for f in (mine, theirs):
        f.write_bytes(b"half")
    for d in (sim, my_sim, their_sim):
        (d / "log").mkdir(parents=True)
    (ds / "tracks" / "part-00000.parquet").write_bytes(b"torn")  # chunk 0 is to be made again
    before = {c: (ds / "tracks" / f"part-{c:05d}.parquet").stat().st_ino for c in (1, 2)}
    run_generate([*FLAGS, "--out", ds, "--chunks", "0:1", "--quiet"])
    assert not mine.exists() and theirs.exists() and sim.is_dir()
    assert not my_sim.exists() and their_sim.is_dir()
    assert {c: (ds / "tracks" / f"part-{c:05d}.parquet").stat().st_ino for c in (1, 2)} == before
    theirs.unlink()
    for d in (sim, their_sim):
        shutil.rmtree(d)
    same, lines = compare_datasets(two_calls[0], ds)
    assert same, "\n".join(lines)


def test_a_call_of_finished_chunks_is_a_no_op(two_calls, tmp_path):
    ds = tmp_path / "ds"
    shutil.copytree(two_calls[0], ds)
    before = snapshot(ds / "tracks")
    run_generate([*FLAGS, "--out", ds, "--chunks", "1:2", "--quiet"])
    assert snapshot(ds / "tracks") == before


@pytest.mark.parametrize(
    ("chunks", "message"),
    [
        (
            "2",
            r"--chunks '2' is not START:END (simulation indices from 0, END exclusive); e.g. --chunks 0:5",
        ),
        ("a:b", r"--chunks 'a:b' is not START:END"),
        ("-1:2", r"--chunks '-1:2' is not START:END"),
        (
            "0:4",
            r"--chunks 0:4 is out of range: this run has 3 simulations (--n / --scenes-per-sim), so use START:END within 0:3",
        ),
        ("3:", r"--chunks 3: is out of range"),
        ("2:2", r"--chunks 2:2 is empty; END must be greater than START"),
        ("2:1", r"--chunks 2:1 is empty"),
    ],
)
def test_bad_chunks_are_refused_by_name(capsys, tmp_path, chunks, message):
    line = fails(capsys, [*FLAGS, "--out", tmp_path / "ds", f"--chunks={chunks}"])
    assert line.startswith(f"error: {message}"), line
    assert not (tmp_path / "ds").exists()


def test_a_call_with_another_config_is_refused(capsys, two_calls, tmp_path):
    ds = tmp_path / "ds"
    shutil.copytree(two_calls[0], ds)
    before = snapshot(ds)
    argv = [*FLAGS, "--out", ds, "--chunks", "0:1"]
    argv[argv.index("--frames") + 1] = "50"
    line = fails(capsys, argv)
    assert "was made with a different config; rerun with its flags" in line
    line = fails(capsys, [*FLAGS, "--out", ds, "--chunks", "0:1", "--overwrite"])
    assert "--overwrite with --chunks would delete the other calls' chunks" in line
    assert snapshot(ds) == before
