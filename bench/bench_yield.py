"""Usable windows per second, by scenario preset: what a user of the generator gets.

For each preset, runs ``python -m simgen.generate --preset P --n N --workers W`` in a fresh
folder, times it (wall clock, start-up and map included), and counts the scenes that hold
a usable window and the usable windows under both protocols (:mod:`simgen.windows`,
default 100 + 100 frames). Counts are taken from the tracks table with pyarrow and
:func:`simgen.windows.classify`, not from the generator's own report, so a dataset made by
an older simgen (``--ref COMMIT``, run from a temporary git worktree) is counted the same
way. Prints one table::

    python bench/bench_yield.py                          # urban 400, vifi 100, sparse/dense 100
    python bench/bench_yield.py --presets urban --n 1000
    python bench/bench_yield.py --ref 3991936            # the same, also for an older commit
    python bench/bench_yield.py --presets urban --min-usable natural
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from simgen.windows import PROTOCOLS, WindowConfig, classify  # noqa: E402

DEFAULT_N = {"urban": 400, "vifi": 100, "sparse": 100, "dense": 100}


def generate(tree: Path, out: Path, preset: str, n: int, workers: int, extra: list[str]) -> float:
    env = {**os.environ, "PYTHONPATH": str(tree), "PYTHONHASHSEED": "0"}
    cmd = [sys.executable, "-m", "simgen.generate", "--preset", preset, "--n", str(n)]
    cmd += ["--workers", str(workers), "--out", str(out), "--quiet", *extra]
    t0 = time.perf_counter()
    subprocess.run(cmd, cwd=tree, env=env, check=True, stdout=subprocess.DEVNULL)
    return time.perf_counter() - t0


def count_usable(root: Path, cfg: WindowConfig) -> dict[str, float]:
    """Scenes, agents a scene, and usable scenes/windows by protocol, from the tracks table."""
    cols = ["scene_id", "frame", "agent_id", "visible", "in_front"]
    t = pq.read_table(root / "tracks", columns=cols)
    scenes = pq.read_table(root / "scenes", columns=["scene_id", "n_frames"])
    n_frames = dict(zip(*(scenes[c].to_pylist() for c in ("scene_id", "n_frames")), strict=True))
    sid = t["scene_id"].to_numpy()
    frame = t["frame"].to_numpy()
    agent = t["agent_id"].to_numpy(zero_copy_only=False)
    vis, front = (
        t["visible"].to_numpy(zero_copy_only=False),
        t["in_front"].to_numpy(zero_copy_only=False),
    )
    order = np.argsort(sid, kind="stable")
    bounds = np.searchsorted(sid[order], sorted(n_frames) + [np.inf])
    out = {"scenes": len(n_frames), "agents": 0.0}
    for p in PROTOCOLS:
        out[f"{p}_scenes"] = out[f"{p}_windows"] = 0
    for k, s in enumerate(sorted(n_frames)):
        rows = order[bounds[k] : bounds[k + 1]]
        ids, col = np.unique(agent[rows], return_inverse=True)
        T, N = n_frames[s], len(ids)
        grids = []
        for values in (np.ones(len(rows), bool), vis[rows], front[rows]):
            g = np.zeros((T, N), bool)
            g[frame[rows], col] = values
            grids.append(g)
        c = classify(*grids, cfg)
        out["agents"] += N
        for p in PROTOCOLS:
            u = int(c.usable(p, cfg).sum())
            out[f"{p}_scenes"] += u > 0
            out[f"{p}_windows"] += u
    out["agents"] /= max(out["scenes"], 1)
    return out


def row(label: str, preset: str, r: dict[str, float], elapsed: float) -> str:
    n = r["scenes"]
    return (
        f"| {label} | {preset} | {n} | {r['agents']:.1f} | {r['natural_scenes'] / n:.0%} | "
        f"{r['masked_scenes'] / n:.0%} | {n / elapsed:.1f} | {r['natural_windows'] / elapsed:.1f} | "
        f"{r['masked_windows'] / elapsed:.1f} |"
    )


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--presets", default="urban,vifi,sparse,dense", help="comma list")
    p.add_argument("--n", type=int, default=None, help="scenes per preset (default: per preset)")
    p.add_argument("--workers", type=int, default=2, help="generator processes (default 2)")
    p.add_argument(
        "--ref", default=None, help="also run this git commit's simgen, for a before/after"
    )
    p.add_argument("--min-usable", default=None, help="pass --min-usable to this tree's generator")
    p.add_argument(
        "--frames", type=int, default=None, help="pass --frames (default: the generator's)"
    )
    p.add_argument(
        "--set",
        action="append",
        default=[],
        help="pass --set GROUP.FIELD=VALUE to this tree's generator (repeatable), for ablations",
    )
    p.add_argument("--label", default="this tree", help="the table's label for this tree's rows")
    a = p.parse_args()
    cfg = WindowConfig()
    trees: list[tuple[str, Path]] = [(a.label, ROOT)]
    tmp = tempfile.TemporaryDirectory()
    if a.ref:
        ref = Path(tmp.name) / "ref"
        subprocess.run(
            ["git", "worktree", "add", "--detach", str(ref), a.ref],
            cwd=ROOT,
            check=True,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        trees.insert(0, (a.ref, ref))
    print(
        f"windows: {cfg.t_obs} observed + {cfg.t_pred} predicted frames, stride {cfg.stride}; "
        f"--workers {a.workers}; wall clock including start-up"
    )
    print(
        "| simgen | preset | scenes | agents a scene | natural usable | masked usable | "
        "scenes/s | natural windows/s | masked windows/s |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    try:
        for preset in a.presets.split(","):
            n = a.n or DEFAULT_N.get(preset, 100)
            for label, tree in trees:
                out = Path(tmp.name) / f"{len(trees) and trees.index((label, tree))}-{preset}"
                extra = ["--min-usable", a.min_usable] if a.min_usable and tree == ROOT else []
                extra += ["--frames", str(a.frames)] if a.frames else []
                if tree == ROOT:
                    extra += [arg for s in a.set for arg in ("--set", s)]
                elapsed = generate(tree, out, preset, n, a.workers, extra)
                print(row(label, preset, count_usable(out, cfg), elapsed), flush=True)
    finally:
        if a.ref:
            subprocess.run(
                ["git", "worktree", "remove", "--force", str(Path(tmp.name) / "ref")],
                cwd=ROOT,
                check=False,
            )
        tmp.cleanup()
    return 0


if __name__ == "__main__":
    sys.exit(main())
