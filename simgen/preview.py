"""``python -m simgen.preview``: draw one scene of a dataset as a PNG, for a quick look.

Left, bird's-eye view (world frame, metres): roads, sidewalks and buildings of the scene's map,
the camera's path and field-of-view wedge (to depth ``camera.far``) at frame ``F``, agents at
``F`` as oriented boxes (in-sight / out-of-sight), exact tracks (solid) and GPS (dotted).
Right, the camera image at ``F`` (pixels, origin top-left, v down): road outlines and building
silhouettes for context, visible agents' ``box2d`` (solid, labelled), hidden agents' exact
projections (dashed) and the visible agents' visual tracks. Example::

    python -m simgen.preview data/sim --scene 0 --out scene.png [--frame 100]
    python -m simgen.preview --noise-figure --out docs/noise.png [DATASET]
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path
from typing import Any

import numpy as np

from simgen.errors import SimgenError, cli_errors
from simgen.preview_draw import (
    DPI,
    FIG_SIZE,
    agent_status,
    draw_birdseye,
    draw_image,
    legend_handles,
)
from simgen.preview_map import MapLayers, find_map_dir, load_map
from simgen.scene import Scene


def render(scene: Scene, f: int, layers: MapLayers, cam_cfg: dict[str, Any], out: Path) -> None:
    """Draw ``scene`` at frame ``f`` and write the PNG to ``out`` atomically."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    far, near = float(cam_cfg.get("far", 60.0)), float(cam_cfg.get("near", 0.5))
    radius = float(cam_cfg.get("radius", 70.0))
    fig = Figure(figsize=FIG_SIZE, dpi=DPI)
    FigureCanvasAgg(fig)  # Agg, with no display and no pyplot state
    left = fig.add_axes((0.045, 0.08, 0.39, 0.82))
    right = fig.add_axes((0.49, 0.30, 0.50, 0.60))
    draw_birdseye(left, scene, f, layers, near, far, radius)
    draw_image(right, scene, f, layers, near, far)
    status = agent_status(scene, f)
    cam = f", {cam_cfg['mode']} camera" if "mode" in cam_cfg else ""
    fig.suptitle(
        f"scene {scene.scene_id}  |  map {scene.map}  |  backend {scene.backend}{cam}  |  "
        f"frame {f}/{scene.n_frames - 1} (t = {scene.time[f]:.1f} s)  |  "
        f"{int((status == 0).sum())} in sight, {int((status == 1).sum())} out of sight",
        fontsize=13,
        y=0.975,
    )
    fig.legend(
        handles=legend_handles(),
        loc="lower left",
        bbox_to_anchor=(0.49, 0.01),
        ncol=3,
        fontsize=9,
        frameon=False,
        handlelength=2.4,
        columnspacing=1.6,
    )
    tmp = out.with_name(f".{out.name}.{os.getpid()}.tmp")
    try:
        fig.savefig(tmp, format="png", dpi=DPI)
        os.replace(tmp, out)
    except OSError as exc:
        raise SimgenError(
            f"cannot write --out {out} ({exc.strerror}); choose a writable path"
        ) from None
    finally:
        tmp.unlink(missing_ok=True)


# -- command line ------------------------------------------------------------------------
def check_out(out: Path) -> None:
    """Fail early, before any drawing, if ``out`` cannot become a PNG file."""
    if out.is_dir():
        raise SimgenError(f"--out {out} is a folder; pass a file path such as {out / 'scene.png'}")
    if out.suffix.lower() != ".png":
        raise SimgenError(f"--out {out} must end in .png; pass e.g. --out scene.png")
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        writable = os.access(out.parent, os.W_OK)
    except OSError:
        writable = False
    if not writable:
        raise SimgenError(f"cannot write to the folder of --out {out}; choose a writable path")


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(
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


def noise_figure(out: Path, dataset: Path | None) -> None:
    try:
        from simgen.noise_figure import plot_noise_types
    except ModuleNotFoundError as exc:
        if exc.name != "simgen.noise_figure":
            raise
        raise SimgenError(
            "simgen.noise_figure is missing from this install, so --noise-figure "
            "cannot run; update simgen"
        ) from None
    plot_noise_types(out, seed=0, dataset=None if dataset is None else str(dataset))


def default_frame(visible: np.ndarray) -> int:
    """The frame with the most agents in sight (T, N) -> index; the middle one among ties
    (the middle frame of the scene when nobody is in sight)."""
    counts = visible.sum(axis=1)
    best = np.flatnonzero(counts == counts.max())
    return int(best[np.abs(best - len(counts) // 2).argmin()])


def preview(dataset: Path, scene_index: int, out: Path, frame: int | None = None) -> Path:
    """Draw scene ``scene_index`` of ``dataset`` at ``frame`` (default: :func:`default_frame`)
    into ``out``."""
    from simgen.dataset import Dataset

    if not dataset.is_dir():
        raise SimgenError(
            f"dataset folder {dataset} does not exist; "
            "pass a folder made by `python -m simgen.generate`"
        )
    ds = Dataset(dataset)
    if not 0 <= scene_index < len(ds):
        raise SimgenError(
            f"--scene {scene_index} is out of range: {dataset} has {len(ds)} scenes, "
            f"pass 0 to {len(ds) - 1}"
        )
    check_out(out)
    scene = ds[scene_index]
    T = scene.n_frames
    f = default_frame(scene.visible) if frame is None else frame
    if not 0 <= f < T:
        raise SimgenError(
            f"--frame {f} is out of range: scene {scene.scene_id} has {T} frames, pass 0 to {T - 1}"
        )
    cfg = ds.manifest.get("config", {})
    seed = ds.manifest.get("seed", cfg.get("seed"))
    layers = load_map(find_map_dir(dataset, scene.map, seed))
    cam_cfg = cfg.get("camera", {})
    render(scene, f, layers, cam_cfg, out)
    return out


@cli_errors
def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    if args.noise_figure:
        check_out(args.out)
        noise_figure(args.out, args.dataset)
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
