"""Re-projection of a whole dataset: stored positions through stored ``P`` against stored pixels.

Reads every shard with plain pyarrow (no project code), computes ``P @ [x, y, z, 1]`` for
every track row and prints the worst pixel error where the point lies beyond the near plane
and the worst error relative to the pixel coordinate's size elsewhere (coordinates grow
like 1/depth near the camera plane)::

    python bench/bench_reprojection.py data/sim [--near 0.5]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq


def shard_errors(tracks: Path, frames: Path, near: float) -> tuple[float, float, int]:
    t = pq.read_table(tracks, columns=["scene_id", "frame", "x", "y", "z", "u", "v", "depth"])
    f = pq.read_table(frames, columns=["scene_id", "frame", "P"])
    P = np.stack(f["P"].to_numpy(zero_copy_only=False)).reshape(-1, 3, 4)
    key = {
        k: i
        for i, k in enumerate(zip(f["scene_id"].to_pylist(), f["frame"].to_pylist(), strict=True))
    }
    rows = zip(t["scene_id"].to_pylist(), t["frame"].to_pylist(), strict=True)
    idx = np.fromiter((key[k] for k in rows), np.int64, t.num_rows)
    X = np.stack([t[c].to_numpy() for c in ("x", "y", "z")] + [np.ones(t.num_rows)], axis=1)
    h = np.einsum("mij,mj->mi", P[idx], X)
    u, v = t["u"].to_numpy(), t["v"].to_numpy()
    ok = np.isfinite(u)
    err = np.hypot(h[:, 0] / h[:, 2] - u, h[:, 1] / h[:, 2] - v)[ok]
    far = t["depth"].to_numpy()[ok] > near
    rel = err / np.maximum(np.hypot(u, v)[ok], 1.0)
    return float(err[far].max(initial=0.0)), float(rel.max(initial=0.0)), int(ok.sum())


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("dataset", type=Path, nargs="?", default=Path("data/sim"))
    p.add_argument("--near", type=float, default=0.5, help="near plane, m (default 0.5)")
    a = p.parse_args()
    worst_px = worst_rel = 0.0
    n = 0
    for tracks in sorted((a.dataset / "tracks").glob("part-*.parquet")):
        px, rel, k = shard_errors(tracks, a.dataset / "frames" / tracks.name, a.near)
        worst_px, worst_rel, n = max(worst_px, px), max(worst_rel, rel), n + k
    print(
        f"{n} projected rows: worst {worst_px:.2e} px beyond the near plane, worst {worst_rel:.2e} relative"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
