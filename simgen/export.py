"""``python -m simgen.export``: a dataset's windows as the public OST code's pickles.

    python -m simgen.export data/sim --format ost-pkl --out vifi_like.pkl
    python -m simgen.export data/sim --format jrdb-pkl --out jrdb_like.pkl --agents 0
    python -m simgen.export data/jrdb --format jrdb-pkl --out jrdb_sim.pkl   # panorama pixels

Layouts and choices: :mod:`simgen.dataset.export`.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from simgen.dataset import Dataset
from simgen.dataset.export import FORMATS, export
from simgen.errors import ArgumentParser, SimgenError, cli_errors
from simgen.index import add_window_args
from simgen.panorama import panorama_view
from simgen.scene import Scene
from simgen.window_cut import scene_windows
from simgen.window_index import WindowIndex
from simgen.windows import WindowConfig


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = ArgumentParser(
        prog="python -m simgen.export",
        description="Write a dataset's windows in the Vi-Fi (ost-pkl) or JRDB (jrdb-pkl) "
        "pickle layout that the public OST code reads.",
    )
    p.add_argument("dataset", type=Path, help="dataset folder made by simgen.generate")
    p.add_argument("--format", required=True, choices=FORMATS, help="ost-pkl or jrdb-pkl")
    p.add_argument("--out", type=Path, required=True, help="pickle file to write")
    add_window_args(p)
    p.add_argument(
        "--agents", type=int, default=3,
        help="agents per window: windows with fewer are left out (3, as the public loader); 0 keeps all",
    )  # fmt: skip
    p.add_argument(
        "--view", choices=("auto", "camera", "panorama"), default="auto",
        help="whose pixels: the scene's camera, or its panorama (datasets of --preset jrdb); "
        "auto (default): the panorama for jrdb-pkl where the dataset has one, else the camera",
    )  # fmt: skip
    return p.parse_args(argv)


@cli_errors
def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    cfg = WindowConfig(t_obs=args.t_obs, t_pred=args.t_pred, stride=args.stride).validate()
    ds = Dataset(args.dataset)
    memo: dict[int, Scene] = {}

    def scene_of(sid: int) -> Scene:  # windows come scene by scene: keep the last one
        if sid not in memo:
            memo.clear()
            memo[sid] = ds.scene(sid)
        return memo[sid]

    has_pano = bool(ds.config.camera.panorama)
    view = args.view
    if view == "auto":
        view = "panorama" if has_pano and args.format == "jrdb-pkl" else "camera"
    if view == "panorama":
        if not has_pano:
            raise SimgenError(
                f"{args.dataset} has no panorama; generate it with --preset jrdb, or pass --view camera"
            )

        # Windows cut from each scene seen through its panorama (in-sight = in the panorama),
        # with the masked protocol's draws of the window index (same seed and config).
        def pano_windows():
            for sc in ds:
                memo.clear()
                memo[sc.scene_id] = sc  # its stored lidar / low-rate columns, for export
                yield from scene_windows(panorama_view(sc), "masked", cfg, args.seed)

        windows = pano_windows()
        n = export(windows, args.format, args.out, args.agents, "robot", scene_of)
        print(f"wrote {n} windows to {args.out} ({args.format}, panorama pixels)")
        return 0
    index = WindowIndex(args.dataset, "masked", cfg, seed=args.seed, index_dir=args.index_dir)
    if len(index) == 0:
        raise SimgenError(
            f"{args.dataset} has no masked window of {cfg.t_obs} + {cfg.t_pred} frames; "
            "pass shorter --t-obs/--t-pred"
        )
    windows = (index[k] for k in range(len(index)))
    n = export(windows, args.format, args.out, args.agents, "world", scene_of)
    print(f"wrote {n} windows to {args.out} ({args.format})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
