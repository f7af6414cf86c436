"""``python -m simgen.renoise``: draw new noise on an existing dataset without re-simulating.

The work is :func:`simgen.dataset.renoise.renoise`; what is copied and what redrawn is
described there.

Example::

    python -m simgen.renoise data/sim --out data/sim-rtk --noise rtk
    python -m simgen.renoise data/sim --out data/sim-s7 --seed 7
    python -m simgen.renoise data/sim --out data/sim-g05 --noise sweep:same:gaussian:0.05
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from simgen.dataset.renoise import renoise
from simgen.errors import ArgumentParser, cli_errors


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = ArgumentParser(
        prog="python -m simgen.renoise",
        description="Draw new positioning/IMU noise on an existing dataset (no re-simulation).",
    )
    p.add_argument("dataset", type=Path, help="source dataset folder (made by simgen.generate)")
    p.add_argument("--out", type=Path, required=True, help="new dataset folder")
    p.add_argument(
        "--noise",
        default=None,
        help="noise: a preset (phone, phone-urban, vehicle-gnss, rtk, lidar, clean), TYPE=PRESET,... "
        "(keys: agent types, default, imu), JSON, or sweep:MODE:TYPE:STRENGTH; "
        "default: the dataset's own",
    )
    p.add_argument(
        "--seed",
        type=int,
        default=None,
        help="noise run seed: scene k gets noise_seed(SEED, k) (default: keep each scene's seed)",
    )
    p.add_argument("--overwrite", action="store_true", help="replace a dataset already in --out")
    p.add_argument("--quiet", action="store_true", help="no summary line")
    return p.parse_args(argv)


@cli_errors(interrupted="the dataset in --out is incomplete; rerun with --overwrite")
def main(argv: list[str] | None = None) -> int:
    a = parse_args(argv)
    t0 = time.perf_counter()
    manifest = renoise(a.dataset, a.out, noise=a.noise, seed=a.seed, overwrite=a.overwrite)
    if not a.quiet:
        n = sum(len(r["scene_ids"]) for r in manifest["shards"])
        print(f"renoised {n} scenes into {a.out} in {time.perf_counter() - t0:.2f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
