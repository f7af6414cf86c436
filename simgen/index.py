"""``python -m simgen.index``: build a dataset's window index ahead of training, in parallel.

    python -m simgen.index data/sim                              # natural and masked, defaults
    python -m simgen.index data/sim --protocol masked --t-obs 30 --t-pred 30 --workers 16

The index is what :class:`simgen.window_index.WindowIndex` (and so ``model.train`` and the
environment's replay source) would build on first use, with the same settings; an index
already built for them is reused, not rebuilt (``--rebuild`` forces it). Each protocol's
file and its windows and scenes per split are printed.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from simgen.dataset import Dataset
from simgen.errors import ArgumentParser, SimgenError, cli_errors
from simgen.window_index import SplitConfig, WindowIndex
from simgen.windows import PROTOCOLS, WindowConfig


def add_window_args(p: argparse.ArgumentParser) -> None:
    """The flags of a window index's settings (``simgen.index``, ``simgen.export``)."""
    p.add_argument("--t-obs", type=int, default=100, help="observed frames (100)")
    p.add_argument("--t-pred", type=int, default=100, help="predicted frames (100)")
    p.add_argument("--stride", type=int, default=10, help="frames between window starts (10)")
    p.add_argument("--seed", type=int, default=0, help="seed of the masked protocol's draws (0)")
    p.add_argument("--index-dir", type=Path, default=None, help="where to keep the window index")


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = ArgumentParser(
        prog="python -m simgen.index",
        description="Build a dataset's window index (every usable window, split by scene) "
        "with several processes, before training or replaying.",
    )
    p.add_argument("dataset", type=Path, help="dataset folder made by simgen.generate")
    p.add_argument(
        "--protocol", nargs="+", choices=PROTOCOLS, default=list(PROTOCOLS),
        help="protocols to index (default: natural masked)",
    )  # fmt: skip
    add_window_args(p)
    p.add_argument("--split-seed", type=int, default=0, help="seed of the scene split (0)")
    p.add_argument(
        "--workers", type=int, default=None,
        help="processes reading the shards (default: one a free core, when it pays)",
    )  # fmt: skip
    p.add_argument("--rebuild", action="store_true", help="build even if an index exists")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p.parse_args(argv)


@cli_errors(interrupted="the shards indexed so far are kept; rerun to finish")
def main(argv: list[str] | None = None) -> int:
    a = parse_args(argv)
    if a.workers is not None and a.workers < 1:
        raise SimgenError(f"--workers must be at least 1, got {a.workers}")
    cfg = WindowConfig(t_obs=a.t_obs, t_pred=a.t_pred, stride=a.stride).validate()
    ds = Dataset(a.dataset)
    build_each(a, cfg, ds)
    return 0


def build_each(a: argparse.Namespace, cfg: WindowConfig, ds: Dataset) -> None:
    """Build (or find) the index of each protocol asked for and print what it holds."""
    for protocol in dict.fromkeys(a.protocol):
        t0 = time.perf_counter()
        index = WindowIndex(
            ds,
            protocol,
            cfg,
            seed=a.seed,
            split=SplitConfig(seed=a.split_seed),
            index_dir=a.index_dir,
            rebuild=a.rebuild,
            workers=a.workers,
            progress=not a.quiet,
        )
        c = index.counts()
        how = f"built in {time.perf_counter() - t0:.1f} s" if index.built else "already built"
        per = ", ".join(f"{s} {c['windows'][s]} ({c['scenes'][s]} scenes)" for s in c["windows"])
        print(f"{protocol}: {len(index)} windows: {per}; {how}: {index.path}")


if __name__ == "__main__":
    sys.exit(main())
