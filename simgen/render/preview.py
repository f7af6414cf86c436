"""Drawing one scene of a dataset: the bird's-eye view beside the camera image.

Left, bird's-eye view (world frame, metres): roads, sidewalks and buildings of the scene's map,
the camera's path and field-of-view wedge (to depth ``far``) at frame ``F``, agents at ``F``
as oriented boxes (in-sight / out-of-sight), exact tracks (solid) and GPS (dotted). Right,
the camera image at ``F`` (pixels, origin top-left, v down): road outlines and building
silhouettes for context, visible agents' ``box2d`` (solid, labelled), hidden agents' exact
projections (dashed) and the visible agents' visual tracks.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from simgen.config import CameraConfig
from simgen.dataset.files import atomic_write
from simgen.dataset.reader import Dataset
from simgen.errors import SimgenError
from simgen.render.layers import MapLayers, load_map
from simgen.render.panels import (
    DPI,
    FIG_SIZE,
    agent_status,
    draw_birdseye,
    draw_image,
    legend_handles,
)
from simgen.scene import Scene


def check_png_path(out: Path) -> None:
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


def render(scene: Scene, f: int, layers: MapLayers, camera: CameraConfig, out: Path) -> None:
    """Draw ``scene`` at frame ``f`` and write the PNG to ``out`` atomically; ``camera`` is
    the dataset's camera config (its mode and the radius that selected the scene's agents)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    near, far, radius = scene.near, scene.far, camera.radius
    fig = Figure(figsize=FIG_SIZE, dpi=DPI)
    FigureCanvasAgg(fig)  # Agg, with no display and no pyplot state
    left = fig.add_axes((0.045, 0.08, 0.39, 0.82))
    right = fig.add_axes((0.49, 0.30, 0.50, 0.60))
    draw_birdseye(left, scene, f, layers, near, far, radius)
    draw_image(right, scene, f, layers, near, far)
    status = agent_status(scene, f)
    cam = f", {camera.mode} camera"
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
    try:
        atomic_write(out, lambda tmp: fig.savefig(tmp, format="png", dpi=DPI))
    except OSError as exc:
        raise SimgenError(
            f"cannot write --out {out} ({exc.strerror}); choose a writable path"
        ) from None


def default_frame(visible: np.ndarray) -> int:
    """The frame with the most agents in sight (T, N) -> index; the middle one among ties
    (the middle frame of the scene when nobody is in sight)."""
    counts = visible.sum(axis=1)
    best = np.flatnonzero(counts == counts.max())
    return int(best[np.abs(best - len(counts) // 2).argmin()])


def preview(dataset: Path, scene_index: int, out: Path, frame: int | None = None) -> Path:
    """Draw scene ``scene_index`` of ``dataset`` at ``frame`` (default: :func:`default_frame`)
    into ``out``."""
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
    check_png_path(out)
    scene = ds[scene_index]
    T = scene.n_frames
    f = default_frame(scene.visible) if frame is None else frame
    if not 0 <= f < T:
        raise SimgenError(
            f"--frame {f} is out of range: scene {scene.scene_id} has {T} frames, pass 0 to {T - 1}"
        )
    render(scene, f, load_map(ds.map_dir), ds.config.camera, out)
    return out
