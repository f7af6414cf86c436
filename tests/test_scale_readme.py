"""The README's "Reading at scale" examples run on a small dataset at data/sim and show what
their comments say, checked with plain pyarrow: the DuckDB join of tracks and frames, and the
``ray.data`` block (fenced ``python3`` so that test_readme's runner, which needs no Ray,
leaves it to this file; skipped where Ray is not installed)."""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow.compute as pc
import pyarrow.parquet as pq
import pytest
from test_readme import ROOT, blocks, run_block, section


def block_with(lang: str, text: str) -> str:
    """The one README block of ``lang`` in "The dataset" that contains ``text``."""
    found = [b for b in blocks(lang) if text in b]
    assert len(found) == 1, f"{len(found)} {lang} blocks contain {text!r}"
    assert found[0] in section("The dataset") and "### Reading at scale" in section("The dataset")
    return found[0]


def at_data_sim(tmp_path: Path, dataset: Path) -> Path:
    (tmp_path / "data").mkdir()
    (tmp_path / "data" / "sim").symlink_to(dataset, target_is_directory=True)
    return tmp_path


def visible_rows(root: Path):
    tracks = pq.read_table(root / "tracks")
    return tracks.filter(pc.equal(tracks["visible"], True)), tracks


def test_duckdb_join_of_tracks_and_frames(tiny_dataset, tmp_path, monkeypatch):
    monkeypatch.chdir(at_data_sim(tmp_path, tiny_dataset))
    (shown,) = run_block(block_with("python", "join 'data/sim/frames"), "README duckdb join")
    seen, _ = visible_rows(tiny_dataset)
    frames = pq.read_table(tiny_dataset / "frames")
    ego = {
        (s, f): (x, y)
        for s, f, x, y in zip(*(frames[c].to_pylist() for c in ("scene_id", "frame", "ego_x",
                                                               "ego_y")), strict=True)
    }  # fmt: skip
    want: dict[str, list[float]] = {}
    cols = [seen[c].to_pylist() for c in ("agent_type", "scene_id", "frame", "x", "y")]
    for t, s, f, x, y in zip(*cols, strict=True):
        ex, ey = ego[(s, f)]
        want.setdefault(t, []).append(float(np.hypot(x - ex, y - ey)))
    assert [row[0] for row in shown] == sorted(want)
    for t, rows, range_m in shown:
        assert rows == len(want[t])
        assert range_m == pytest.approx(np.mean(want[t]), rel=1e-9)
        assert 0 < range_m <= 60  # in sight means within the camera's 60 m


RUNNER = """
import json, sys
sys.path.insert(0, {tests!r})
from test_readme import run_block
import ray
shown = run_block(sys.stdin.read(), "README ray.data block")
print(json.dumps({{"shown": [repr(v) if k == 0 else v for k, v in enumerate(shown)],
                  "after": ray.is_initialized()}}))
"""


@pytest.mark.slow
@pytest.mark.skipif(
    importlib.util.find_spec("ray") is None, reason="needs ray: pip install -e '.[ray]'"
)
def test_ray_data_block_reads_the_tables(tiny_dataset, tmp_path):
    code = block_with("python3", "ray.data.read_parquet")
    cwd = at_data_sim(tmp_path, tiny_dataset)
    env = dict(os.environ, PYTHONPATH=str(ROOT), OMP_NUM_THREADS="1", RAY_USAGE_STATS_ENABLED="0")
    proc = subprocess.run(
        [sys.executable, "-c", RUNNER.format(tests=str(ROOT / "tests"))],
        input=code, cwd=cwd, env=env, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["after"] is False  # the block shut Ray down
    _, n_seen, by_type, _ = out["shown"]  # ray.init, count, take_all, ray.shutdown
    seen, tracks = visible_rows(tiny_dataset)
    assert n_seen == seen.num_rows
    got = {r["agent_type"]: r["mean(visible)"] for r in by_type}
    types = tracks["agent_type"].to_pylist()
    vis = tracks["visible"].to_numpy(zero_copy_only=False)
    want = {t: float(np.mean(vis[np.array(types) == t])) for t in set(types)}
    assert got.keys() == want.keys()
    for t in want:
        assert got[t] == pytest.approx(want[t], abs=1e-12)
