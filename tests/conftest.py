"""Shared fixtures: a tiny generated dataset and helpers to run and compare generator runs;
the model tests' small dataset (``sim``) and its masked window index (``index``).

``tiny_dataset`` is made once per session; treat it as read-only (copy it with
``shutil.copytree`` before changing anything in it).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
import pytest

ROOT = Path(__file__).resolve().parents[1]


def sumo_backend(
    net_file: Path, dt: float, duration: float, seed: int, ego: bool = True, every: int = 1
):
    """A (not started) SUMO backend with the default traffic of :class:`TrafficConfig`,
    stepped once every ``every`` frames of ``dt`` s."""
    from simgen.backends.sumo import SumoBackend
    from simgen.config import TrafficConfig

    t = TrafficConfig()
    return SumoBackend(
        net_file,
        dt,
        duration,
        seed,
        vehicle_rate=t.vehicle_rate,
        pedestrian_rate=t.pedestrian_rate,
        shares={"truck": t.truck_share, "bus": t.bus_share, "bicycle": t.bicycle_share},
        ego=ego,
        every=every,
    )


@pytest.fixture(scope="module")
def grid(tmp_path_factory) -> Path:
    """The default grid map (net and buildings), built once per test module."""
    from dataclasses import asdict

    from simgen.backends.sumo_map import build_map, map_name
    from simgen.config import BuildingConfig, MapConfig

    cfg = MapConfig()
    d = tmp_path_factory.mktemp("map") / map_name(**asdict(cfg))
    return build_map(d, 0, **asdict(cfg), buildings=asdict(BuildingConfig()))


# The flags of ``tiny_dataset`` (add ``--out``); 4 scenes in 2 chunks.
TINY_FLAGS = [
    "--n",
    "4",
    "--frames",
    "30",
    "--scenes-per-sim",
    "2",
    "--warmup",
    "60",
    "--seed",
    "3",
    "--quiet",
]

SORT_KEYS = {
    "scenes": ["scene_id"],
    "frames": ["scene_id", "frame"],
    "tracks": ["scene_id", "frame", "agent_id"],
}


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    return env


def run_generate(
    args: list[str], timeout: float = 120, check: bool = True
) -> subprocess.CompletedProcess:
    """Run ``python -m simgen.generate ARGS`` in a subprocess and return its result."""
    proc = subprocess.run(
        [sys.executable, "-m", "simgen.generate", *map(str, args)],
        cwd=ROOT,
        env=_env(),
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    if check and proc.returncode != 0:
        raise AssertionError(f"generate {args} exited {proc.returncode}:\n{proc.stderr}")
    return proc


def _ctrl_c_default() -> None:
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def popen_generate(args: list[str], module: str = "simgen.generate") -> subprocess.Popen:
    """Start ``python -m MODULE ARGS`` in its own session (kill it with os.killpg),
    taking Ctrl-C (SIGINT) as from a terminal even when the tests run as a background job,
    which ignores it (and so would the child)."""
    return subprocess.Popen(
        [sys.executable, "-m", module, *map(str, args)],
        cwd=ROOT,
        env=_env(),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
        preexec_fn=_ctrl_c_default,
    )


def kill_after_first_shard(
    proc: subprocess.Popen, out: Path, timeout: float, sig: int = signal.SIGKILL
) -> list[int]:
    """Watch ``out``'s manifest while ``proc`` (from :func:`popen_generate`) runs, and send
    its session ``sig`` (SIGKILL; SIGINT is a terminal's Ctrl-C) as soon as the manifest lists
    a shard but is not complete; the chunks listed then ([] if the run ended or ``timeout``
    seconds passed first). Waits for ``proc``; its stderr is then ``proc.stderr_text``."""
    listed, deadline = [], time.monotonic() + timeout
    try:
        while proc.poll() is None and time.monotonic() < deadline:
            try:
                m = json.loads((Path(out) / "manifest.json").read_text())
            except (FileNotFoundError, json.JSONDecodeError):
                m = {"shards": [], "complete": False}
            if m["shards"] and not m["complete"]:
                os.killpg(proc.pid, sig)
                listed = [r["chunk"] for r in m["shards"]]
                break
            time.sleep(0.005)
    finally:
        if proc.poll() is None and not listed:
            os.killpg(proc.pid, signal.SIGKILL)
        proc.stderr_text = proc.communicate(timeout=60)[1]
    return listed


def read_table(root: Path, name: str) -> pa.Table:
    """One whole table of a dataset, read with plain pyarrow and sorted by its key."""
    table = pq.read_table(Path(root) / name)
    return table.sort_by([(k, "ascending") for k in SORT_KEYS[name]])


def _nan_free(table: pa.Table) -> dict[str, pa.Array]:
    """``table``'s columns with each float column split into (is-NaN flag, value with NaN as
    0), so that ``Array.equals`` (for which NaN != NaN) compares NaN-aware."""
    out: dict[str, pa.Array] = {}
    for name, col in zip(table.column_names, table.columns, strict=True):
        col = col.combine_chunks()
        if pa.types.is_fixed_size_list(col.type) or pa.types.is_list(col.type):
            out[f"{name}.lengths"] = pc.list_value_length(col)
            col = pc.list_flatten(col)
        if pa.types.is_floating(col.type):
            nan = pc.is_nan(col)
            out[f"{name}.isnan"] = nan
            col = pc.if_else(nan, pa.scalar(0, col.type), col)
        out[name] = col
    return out


def manifest_checksums(root: Path) -> dict[int, dict[str, str]]:
    manifest = json.loads((Path(root) / "manifest.json").read_text())
    return {r["chunk"]: {t: f["sha256"] for t, f in r["files"].items()} for r in manifest["shards"]}


def assert_same_dataset(a: Path, b: Path) -> None:
    """Two datasets hold the same arrays (all three tables) and the same shards."""
    ma = json.loads((Path(a) / "manifest.json").read_text())
    mb = json.loads((Path(b) / "manifest.json").read_text())
    assert ma["complete"] and mb["complete"]
    assert ma["config"] == mb["config"]
    for name in SORT_KEYS:
        ta, tb = read_table(a, name), read_table(b, name)
        assert ta.schema.equals(tb.schema), name
        assert ta.num_rows == tb.num_rows, name
        ca, cb = _nan_free(ta), _nan_free(tb)
        for col in ca:
            assert ca[col].equals(cb[col]), f"{name}.{col} differs between {a} and {b}"
    assert manifest_checksums(a) == manifest_checksums(b)
    assert [r["scene_ids"] for r in ma["shards"]] == [r["scene_ids"] for r in mb["shards"]]


def leftover_tmp(root: Path) -> list[Path]:
    """Temporary files or folders anywhere in a dataset folder."""
    return [p for p in Path(root).rglob("*") if ".tmp" in p.name]


@pytest.fixture(scope="session")
def tiny_run(tmp_path_factory) -> tuple[Path, subprocess.CompletedProcess]:
    out = tmp_path_factory.mktemp("tiny") / "ds"
    proc = run_generate([*TINY_FLAGS, "--out", out])
    return out, proc


@pytest.fixture(scope="session")
def tiny_dataset(tiny_run) -> Path:
    """A 4-scene dataset (2 chunks of 2 scenes, 30 frames); read-only, copy it to change it."""
    return tiny_run[0]


@pytest.fixture(scope="module")
def sim(tmp_path_factory) -> Path:
    """The model tests' small dataset (``test_model_support.sim_dataset``); read-only."""
    from test_model_support import sim_dataset

    return sim_dataset(tmp_path_factory.getbasetemp())


@pytest.fixture(scope="module")
def index(sim, tmp_path_factory):
    """``sim``'s masked window index (``test_model_support.masked_index``)."""
    from test_model_support import masked_index

    return masked_index(sim, tmp_path_factory.mktemp("ix"))
