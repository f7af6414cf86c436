"""``--ray``: chunks as Ray tasks on a local Ray give the ``--workers 2`` dataset; a task whose
worker dies is retried, one that raises is not; ``--resume`` after an interrupted Ray run
keeps its finished shards; without Ray, ``--ray`` says how to install it."""

from __future__ import annotations

import importlib.util
import json
import os
import signal
import sys
import time
from pathlib import Path

import pytest
from conftest import kill_after_first_shard, leftover_tmp, popen_generate

from simgen.dataset import Dataset
from simgen.dataset.compare import compare_datasets
from simgen.dataset.manifest import record_path
from simgen.errors import SimgenError
from simgen.generate import config_from_args, generate, main, parse_args, produce_chunk

HAVE_RAY = importlib.util.find_spec("ray") is not None
needs_ray = pytest.mark.skipif(
    not HAVE_RAY, reason='ray is not installed (pip install -e ".[ray]"; CI installs it)'
)
# 6 scenes in 3 simulations of 2: a chunk takes a second or two.
FLAGS = ["--n", "6", "--scenes-per-sim", "2", "--frames", "60", "--warmup", "30", "--seed", "5"]


def config():
    return config_from_args(parse_args(FLAGS))


@pytest.fixture(scope="module")
def local_ray():
    """One local Ray for the module (2 CPUs), shut down at the end."""
    import ray

    # The tasks below are this module's functions: Ray's workers get them by value.
    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, logging_level="ERROR")
    yield ray
    ray.shutdown()


@pytest.fixture(scope="module")
def workers2(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("ray-ref") / "w2"
    generate(config(), out, workers=2, progress=False)
    return out


def assert_identical(a: Path, b: Path) -> None:
    same, lines = compare_datasets(a, b)
    assert same, "\n".join(lines)


class DieOnce:
    """A task whose worker process dies (``os._exit``) right after the first scene of
    ``chunk``, the first time only (``marker`` remembers it), before its shard is written."""

    def __init__(self, marker: Path, chunk: int) -> None:
        self.marker, self.chunk = str(marker), chunk

    def __call__(self, cfg_dict, chunk, out, progress):
        def on_scene(c):
            progress(c)
            if chunk == self.chunk and not os.path.exists(self.marker):
                open(self.marker, "w").close()
                os._exit(1)

        return produce_chunk(cfg_dict, chunk, out, on_scene)


class Refuse:
    """A task that raises a SimgenError in ``chunk`` (after ``wait_for`` chunks' records
    exist), counting its tries as files in ``tries``."""

    def __init__(self, tries: Path, chunk: int, wait_for: tuple[int, ...] = ()) -> None:
        self.tries, self.chunk, self.wait_for = str(tries), chunk, wait_for

    def __call__(self, cfg_dict, chunk, out, progress):
        if chunk != self.chunk:
            return produce_chunk(cfg_dict, chunk, out, progress)
        deadline = time.monotonic() + 60
        while not all(record_path(Path(out), c).is_file() for c in self.wait_for):
            if time.monotonic() > deadline:
                break
            time.sleep(0.05)
        os.makedirs(self.tries, exist_ok=True)
        open(os.path.join(self.tries, f"{os.getpid()}-{time.monotonic_ns()}"), "w").close()
        raise SimgenError("the simulator stopped; rerun with --resume")


@needs_ray
def test_ray_gives_the_workers_2_dataset_and_reports_progress(
    local_ray, workers2, tmp_path, capsys
):
    out = tmp_path / "ray"
    manifest = generate(config(), out, ray="auto", progress=True)
    assert manifest["complete"] and len(manifest["shards"]) == 3
    assert_identical(workers2, out)
    assert [sc.scene_id for sc in Dataset(out)] == list(range(6))
    err = capsys.readouterr().err
    assert "simulating" in err and "6/6" in err
    assert local_ray.is_initialized()  # a Ray the caller started is left running


@needs_ray
def test_progress_from_tasks_reaches_the_driver(local_ray, workers2, tmp_path):
    from simgen.cluster import run_ray
    from simgen.dataset.resume import prepare_out
    from simgen.generate import make_map, map_dir_of

    cfg, out = config(), tmp_path / "ds"
    prepare_out(out, cfg, map_dir_of(cfg), resume=False, overwrite=False)
    make_map(cfg, out)
    ticks, records = [], []
    run_ray(
        produce_chunk,
        cfg.to_dict(),
        [0, 1, 2],
        str(out),
        lambda c, made: ticks.append((c, made)),
        records.append,
    )
    assert sorted(r["chunk"] for r in records) == [0, 1, 2]
    # Counts per chunk, sent by the tasks as they make scenes (not the records at the end).
    assert {c for c, _ in ticks} == {0, 1, 2}
    assert all(1 <= made <= 2 for _, made in ticks)


@needs_ray
def test_a_task_killed_mid_chunk_is_retried_and_the_dataset_is_identical(
    local_ray, workers2, tmp_path
):
    out, marker = tmp_path / "ds", tmp_path / "died"
    manifest = generate(config(), out, ray="auto", progress=False, task=DieOnce(marker, 1))
    assert marker.exists()  # the worker did die, after chunk 1's first scene
    assert manifest["complete"]
    assert_identical(workers2, out)


@needs_ray
def test_a_task_that_raises_is_not_retried(local_ray, tmp_path):
    out, tries = tmp_path / "ds", tmp_path / "tries"
    with pytest.raises(SimgenError, match="^the simulator stopped; rerun with --resume$"):
        generate(config(), out, ray="auto", progress=False, task=Refuse(tries, 0))
    assert len(os.listdir(tries)) == 1


@needs_ray
def test_resume_after_an_interrupted_ray_run_keeps_finished_shards(local_ray, workers2, tmp_path):
    out = tmp_path / "ds"
    with pytest.raises(SimgenError):  # chunk 2 stops the run once 0 and 1 are written
        generate(config(), out, ray="auto", progress=False, task=Refuse(tmp_path / "t", 2, (0, 1)))
    kept = {
        c: (out / "tracks" / f"part-{c:05d}.parquet").stat().st_ino
        for c in (0, 1)
        if record_path(out, c).is_file()
    }
    assert sorted(kept) == [0, 1]
    assert not Dataset(out).complete
    generate(config(), out, ray="auto", progress=False, resume=True)
    assert_identical(workers2, out)
    assert {c: (out / "tracks" / f"part-{c:05d}.parquet").stat().st_ino for c in kept} == kept


@needs_ray
@pytest.mark.slow
def test_ctrl_c_stops_a_ray_run_and_resume_finishes_the_same(tmp_path):
    """A Ctrl-C in the terminal of ``--ray auto`` (a local Ray the run started): exit 130
    with one sentence, the running tasks ended and their files gone, and ``--resume``
    gives the uninterrupted dataset."""
    flags = [*FLAGS[:1], "12", *FLAGS[2:]]  # 6 chunks, so most are still to run
    out, ref = tmp_path / "ds", tmp_path / "ref"
    proc = popen_generate([*flags, "--ray", "auto", "--quiet", "--out", out])
    assert kill_after_first_shard(proc, out, 180, signal.SIGINT), "the run ended first"
    assert proc.returncode == 130, proc.stderr_text
    assert proc.stderr_text.strip() == "interrupted: completed shards are kept; rerun with --resume"
    assert not json.loads((out / "manifest.json").read_text())["complete"]
    assert not leftover_tmp(out)
    cfg = config_from_args(parse_args(flags))
    generate(cfg, out, workers=2, progress=False, resume=True)
    generate(cfg, ref, workers=2, progress=False)
    assert_identical(ref, out)


def test_ray_missing_says_how_to_install_it(capsys, monkeypatch, tmp_path):
    monkeypatch.setitem(sys.modules, "ray", None)  # what `import ray` sees without Ray
    rc = main([*FLAGS, "--out", str(tmp_path / "ds"), "--ray", "auto", "--quiet"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1, err
    assert err[0] == (
        'error: --ray needs Ray, which is not installed; pip install "ost-sim[ray]" '
        '(from a checkout: pip install -e ".[ray]")'
    )
    assert not (tmp_path / "ds").exists()


def test_ray_and_workers_together_are_refused(capsys, tmp_path):
    rc = main([*FLAGS, "--out", str(tmp_path / "ds"), "--ray", "auto", "--workers", "2"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "--ray and --workers contradict" in err[0], err
    assert not (tmp_path / "ds").exists()


@needs_ray
@pytest.mark.parametrize(
    ("address", "message"),
    [
        ("127.0.0.1:1", "cannot reach the Ray cluster at --ray 127.0.0.1:1 ("),
        ("somewhere", "--ray somewhere is not auto or HOST:PORT (e.g. --ray 10.0.0.5:6379"),
    ],
)
def test_a_bad_ray_address_is_refused_at_once(capsys, tmp_path, address, message):
    rc = main([*FLAGS, "--out", str(tmp_path / "ds"), "--ray", address, "--quiet"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and err[0].startswith(f"error: {message}"), err
    assert not (tmp_path / "ds").exists()
