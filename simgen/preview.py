"""``python -m simgen.preview``: draw one scene of a dataset as a PNG, for a quick look.

What the panels show is in :mod:`simgen.render.preview`. Example::

    python -m simgen.preview data/sim --scene 0 --out scene.png [--frame 100]
    python -m simgen.preview --noise-figure --out docs/noise.png [DATASET]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from simgen.errors import ArgumentParser, SimgenError, cli_errors
from simgen.render.noise_figure import plot_noise_types
from simgen.render.preview import check_png_path, preview


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = ArgumentParser(
        prog="python -m simgen.preview",
        description="Draw one scene of a dataset (bird's-eye view and camera image) as a PNG.",
    )
    p.add_argument("dataset", nargs="?", type=Path, help="dataset folder made by simgen.generate")
    p.add_argument(
        "--scene", type=int, default=0, help="scene index in the dataset, 0-based (default 0)"
    )
    p.add_argument(
        "--frame",
        type=int,
        default=None,
        help="frame shown, 0-based (default: the one with the most agents in sight)",
    )
    p.add_argument("--out", type=Path, required=True, help="PNG file to write, about 1800 x 800 px")
    p.add_argument(
        "--noise-figure",
        action="store_true",
        help="instead, draw the noise-model figure (DATASET optional) to --out",
    )
    return p.parse_args(argv)


@cli_errors
def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    if args.noise_figure:
        check_png_path(args.out)
        plot_noise_types(args.out, seed=0, dataset=args.dataset)
    else:
        if args.dataset is None:
            raise SimgenError(
                "no DATASET given; pass a dataset folder, "
                "e.g. `python -m simgen.preview data/sim --out scene.png`"
            )
        preview(args.dataset, args.scene, args.out, args.frame)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
