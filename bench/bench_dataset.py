"""Random access figures: scenes/s in order and shuffled, windows/s shuffled, index build.

    python bench/bench_dataset.py [DATASET] [--t-obs 100 --t-pred 100 --stride 10]
    python bench/bench_dataset.py data/sim --index-workers 1 2 4

Prints: ``Dataset[i]`` scenes/s in order and in shuffled order (each from a fresh
``Dataset``, so shard decoding is included, then again with the shards cached), the
``WindowIndex`` build time with each of ``--index-workers`` processes (default 1 and 2;
built into a temporary folder, the dataset is not written to; the tables are checked equal),
the resident memory an open index holds a window,
windows/s in shuffled order (cold and cached), and the peak resident memory.
"""

from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from simgen.dataset import Dataset  # noqa: E402
from simgen.index_reader import IndexReader  # noqa: E402
from simgen.window_index import WindowIndex  # noqa: E402
from simgen.windows import WindowConfig  # noqa: E402


def rate(n: int, seconds: float) -> str:
    return f"{n / seconds:8.0f} /s ({seconds / n * 1e3:6.2f} ms each)"


_HELD = """
import gc, os, sys
from simgen import WindowIndex, WindowConfig
from simgen.dataset import Dataset
def rss():
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
root, protocol, tmp, t_obs, t_pred, stride = sys.argv[1:]
cfg = WindowConfig(t_obs=int(t_obs), t_pred=int(t_pred), stride=int(stride))
ds = Dataset(root)
WindowIndex(ds, protocol, cfg, index_dir=tmp)
gc.collect()
before = rss()
copies = [WindowIndex(ds, protocol, cfg, index_dir=tmp) for _ in range(10)]
gc.collect()
print((rss() - before) / sum(len(c) for c in copies))
"""


def index_bytes(root: Path, protocol: str, cfg: WindowConfig, tmp: str) -> float:
    """Resident bytes an open WindowIndex holds a window: 10 copies of the stored index
    opened in a fresh process (so no memory freed earlier is reused), Linux only."""
    argv = [str(root), protocol, tmp, str(cfg.t_obs), str(cfg.t_pred), str(cfg.stride)]
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    out = subprocess.run(
        [sys.executable, "-c", _HELD, *argv], capture_output=True, text=True, env=env, check=True
    )
    return float(out.stdout.split()[-1])


def scenes_per_s(root: Path, order: np.ndarray, cache: int) -> tuple[float, float]:
    ds = Dataset(root, cache_bytes=cache)
    t = time.perf_counter()
    for k in order:
        ds[int(k)]
    cold = time.perf_counter() - t
    t = time.perf_counter()
    for k in order:
        ds[int(k)]
    return cold, time.perf_counter() - t


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dataset", nargs="?", default="data/sim")
    ap.add_argument("--t-obs", type=int, default=100)
    ap.add_argument("--t-pred", type=int, default=100)
    ap.add_argument("--stride", type=int, default=10)
    ap.add_argument("--protocol", default="natural")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--cache-gib", type=float, default=1.0, help="Dataset cache_bytes in GiB (default 1)"
    )
    ap.add_argument(
        "--windows", type=int, default=3000, help="windows read per timed pass (default 3000)"
    )
    ap.add_argument(
        "--index-workers", type=int, nargs="+", default=[1, 2], help="index builds' processes"
    )
    args = ap.parse_args(argv)
    cache = int(args.cache_gib * (1 << 30))
    root = Path(args.dataset)
    n = len(Dataset(root))
    rng = np.random.default_rng(args.seed)
    print(f"dataset {root}: {n} scenes")
    for name, order in (("in order", np.arange(n)), ("shuffled", rng.permutation(n))):
        cold, warm = scenes_per_s(root, order, cache)
        print(f"Dataset[i] {name:8s}  cold {rate(n, cold)}   cached {rate(n, warm)}")
    cfg = WindowConfig(t_obs=args.t_obs, t_pred=args.t_pred, stride=args.stride)
    with tempfile.TemporaryDirectory() as tmp:
        tables = []
        for w in args.index_workers:
            t = time.perf_counter()
            index = WindowIndex(root, args.protocol, cfg, index_dir=tmp, rebuild=True, workers=w)
            dt = time.perf_counter() - t
            print(
                f"WindowIndex build ({args.protocol}, t_obs {cfg.t_obs}, t_pred {cfg.t_pred}, "
                f"stride {cfg.stride}), {w} worker(s): {dt:.2f} s ({dt / n * 1e3:.2f} ms a "
                f"scene), {len(index)} windows, {index.counts()}"
            )
            tables.append(index.table)
        assert all(t.equals(tables[0], check_metadata=True) for t in tables), "tables differ"
        t = time.perf_counter()
        WindowIndex(root, args.protocol, cfg, index_dir=tmp)
        print(f"WindowIndex load (stored file): {time.perf_counter() - t:.3f} s")
        held = index_bytes(root, args.protocol, cfg, tmp)
        print(f"WindowIndex in memory: {held:.0f} B a window (resident, 10 copies, fresh process)")
        whole = WindowIndex(root, args.protocol, cfg, index_dir=tmp)
        reader = IndexReader.open(root, args.protocol, cfg, index_dir=tmp)
        scenes = len(reader.scene_ids())
        print(f"arrays held: WindowIndex {whole.nbytes} B ({whole.nbytes / max(len(whole), 1):.1f} "
              f"B a window), IndexReader {reader.nbytes} B ({reader.nbytes / max(scenes, 1):.1f} "
              f"B a scene)")  # fmt: skip
        for sid in reader.scene_ids().tolist():
            reader.scene_windows(sid)
        print(f"IndexReader reading every scene in order: at most {reader.peak_rows} index rows "
              f"at once, {reader.nbytes} B held at the end")  # fmt: skip
        index = WindowIndex(Dataset(root, cache_bytes=cache), args.protocol, cfg, index_dir=tmp)
        m = min(args.windows, len(index))
        # Fully shuffled: any window after any other. Scene-grouped: scenes in a random
        # order, each one's windows together (what a streaming loader or the env does).
        scene_of = np.array([index.entry(k)[0] for k in range(len(index))])
        grouped = np.concatenate(
            [
                rng.permutation(np.flatnonzero(scene_of == s))
                for s in rng.permutation(np.unique(scene_of))
            ]
        )
        for name, order in (
            ("fully shuffled", rng.permutation(len(index))),
            ("scene-grouped", grouped),
        ):
            t = time.perf_counter()
            for k in order[:m]:
                index[int(k)]
            first = time.perf_counter() - t
            t = time.perf_counter()
            for k in order[:m]:
                index[int(k)]
            again = time.perf_counter() - t
            print(f"windows {name:15s} first pass {rate(m, first)}   again {rate(m, again)}")
        print(f"cache {index.dataset.cached_bytes / 2**30:.2f} GiB of {args.cache_gib:g} GiB")
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"peak RSS {peak:.0f} MiB")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
