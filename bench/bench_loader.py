"""The model loader's memory as the dataset grows: streamed (model/stream.py) beside in memory.

    python bench/bench_loader.py [--scenes 32] [--factor 4] [--frames 200] [--buffer 256]

Generates (or reuses, under ``--root``) two datasets of ``--scenes`` and ``--factor`` times
as many scenes (each generated, not copied), builds their window index, then in a fresh
subprocess per dataset and loader iterates ``--epochs`` epochs of train windows through a
``DataLoader`` (batch 32, no workers) and prints the peak resident memory (``ru_maxrss``),
the resident memory before the first batch (imports, index), the bytes of the window
index's arrays and windows/s per epoch. The streamed loader's peak should stay flat as the
dataset grows, and its index holds per scene only a count and sums (simgen.index_reader),
plus the row groups being read; the in-memory one keeps every item, every window's index
entry and the scenes' columns (its reader's cache, up to 1 GiB).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def rss_mib() -> float:
    """This process's resident memory now (MiB; Linux ``/proc/self/status``)."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def child(args: argparse.Namespace) -> int:
    """One loader over one dataset: print a JSON line of its figures."""
    import torch

    from model.data import Collate, DataConfig, open_data
    from model.stream import StreamConfig, StreamWindows, open_stream

    torch.set_num_threads(1)
    cfg = DataConfig(spec=f"sim:{args.child}", t_obs=args.t_obs, t_pred=args.t_pred,
                     stride=args.stride)  # fmt: skip
    if args.loader == "stream":  # as model.train --stream on: the index read per scene
        sc = StreamConfig(buffer=args.buffer, cache_bytes=args.cache_mib << 20, seed=0)
        ds = open_stream(cfg, "train", sc, rank=0, world_size=1)
    else:
        ds = open_data(cfg, "train")
    before = rss_mib()
    rates, n = [], 0
    for epoch in range(args.epochs):
        if isinstance(ds, StreamWindows):
            ds.set_epoch(epoch)
        g = torch.Generator().manual_seed(epoch)
        dl = torch.utils.data.DataLoader(
            ds, batch_size=32, shuffle=args.loader == "memory", generator=g,
            collate_fn=Collate(args.t_obs),
        )  # fmt: skip
        t, n = time.perf_counter(), 0
        for b in dl:
            n += b.size
        rates.append(n / (time.perf_counter() - t))
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # KiB on Linux
    held = {"index": ds.index.nbytes}  # the window index's arrays (stream: after the pass)
    if args.loader == "stream":
        held.update(buffer=ds.peak_buffer_bytes, cache=ds.peak_cache_bytes,
                    index_rows=ds.index.peak_rows)  # fmt: skip
    print(json.dumps({"windows": n, "rates": rates, "before": before, "peak": peak, **held}))
    return 0


def dataset(root: Path, n: int, args: argparse.Namespace) -> Path:
    """A generated dataset of ``n`` scenes under ``root`` (reused when complete)."""
    out = root / f"n{n}-f{args.frames}"
    manifest = out / "manifest.json"
    if not (manifest.is_file() and json.loads(manifest.read_text()).get("complete")):
        cmd = [sys.executable, "-m", "simgen.generate", "--n", str(n), "--frames",
               str(args.frames), "--scenes-per-sim", "8", "--warmup", "60", "--seed", "0",
               "--workers", "1", "--quiet", "--overwrite", "--out", str(out)]  # fmt: skip
        t = time.perf_counter()
        subprocess.run(cmd, cwd=ROOT, check=True, capture_output=True)
        print(f"generated {out} ({n} scenes) in {time.perf_counter() - t:.1f} s", flush=True)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--root", default="data/bench-loader", help="where the datasets are kept")
    ap.add_argument("--scenes", type=int, default=32, help="scenes of the 1x dataset")
    ap.add_argument("--factor", type=int, default=4, help="size of the larger dataset, times 1x")
    ap.add_argument("--frames", type=int, default=200, help="frames per scene")
    ap.add_argument("--t-obs", type=int, default=20, help="observed frames of a window")
    ap.add_argument("--t-pred", type=int, default=20, help="predicted frames of a window")
    ap.add_argument("--stride", type=int, default=10, help="frames between window starts")
    ap.add_argument("--buffer", type=int, default=256, help="stream: shuffle buffer, windows")
    ap.add_argument("--cache-mib", type=int, default=16, help="stream: reader cache, MiB")
    ap.add_argument("--epochs", type=int, default=2, help="epochs per loader")
    ap.add_argument(
        "--arrow-pool", default=None,
        help="ARROW_DEFAULT_MEMORY_POOL of the loaders: system, jemalloc or mimalloc "
        "(default pyarrow's; system returns freed memory, so RSS shows what is held)",
    )  # fmt: skip
    ap.add_argument("--child", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--loader", default="stream", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child is not None:
        return child(args)
    from model.data import DataConfig, open_data

    sizes = [args.scenes, args.scenes * args.factor]
    import pyarrow as pa

    pool = args.arrow_pool or pa.default_memory_pool().backend_name
    print(f"train windows of {args.t_obs} + {args.t_pred} frames (masked), batch 32, "
          f"{args.epochs} epochs; stream: buffer {args.buffer}, cache {args.cache_mib} MiB; "
          f"arrow pool {pool}")  # fmt: skip
    rows = []
    for n in sizes:
        path = dataset(ROOT / args.root, n, args)
        cfg = DataConfig(spec=f"sim:{path}", t_obs=args.t_obs, t_pred=args.t_pred,
                         stride=args.stride)  # fmt: skip
        n_train = len(open_data(cfg, "train"))  # builds the index once, outside the timing
        for loader in ("stream", "memory"):
            cmd = [sys.executable, __file__, "--child", str(path), "--loader", loader,
                   *(f"--{k.replace('_', '-')}={v}" for k, v in vars(args).items()
                     if k not in ("child", "loader", "root", "scenes", "factor", "arrow_pool"))]  # fmt: skip
            env = dict(os.environ, OMP_NUM_THREADS="1")
            if args.arrow_pool:
                env["ARROW_DEFAULT_MEMORY_POOL"] = args.arrow_pool
            proc = subprocess.run(cmd, cwd=ROOT, env=env, check=True, capture_output=True,
                                  text=True)  # fmt: skip
            r = json.loads(proc.stdout.strip().splitlines()[-1])
            rows.append((n, loader, n_train, r))
    print(f"{'scenes':>6} {'loader':>7} {'windows':>8} {'RSS before':>11} {'peak RSS':>9} "
          f"{'growth':>7} {'index':>9}  windows/s per epoch")  # fmt: skip
    for n, loader, n_train, r in rows:
        rates = ", ".join(f"{x:.0f}" for x in r["rates"])
        held = ""
        if loader == "stream":
            held = (f"  (held: buffer {r['buffer'] / 2**20:.1f} MiB, cache "
                    f"{r['cache'] / 2**20:.1f} MiB; index rows at once {r['index_rows']})")  # fmt: skip
        print(f"{n:>6} {loader:>7} {n_train:>8} {r['before']:>8.0f} MiB {r['peak']:>5.0f} MiB "
              f"{r['peak'] - r['before']:>4.0f} MiB {r['index'] / 1024:>6.0f} kB  {rates}{held}")  # fmt: skip
    for loader in ("stream", "memory"):
        a, b = (r for n, ld, _, r in rows if ld == loader)
        growth = (b["peak"] - b["before"]) / max(a["peak"] - a["before"], 1e-9)
        print(f"{loader}: peak RSS {a['peak']:.0f} -> {b['peak']:.0f} MiB from {sizes[0]} to "
              f"{sizes[1]} scenes; above the set-up {growth:.2f}x")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
