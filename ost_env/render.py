"""Rendering: one window as a bird's-eye panel beside the image plane.

``render_mode="rgb_array"`` returns the picture; ``render_mode="human"`` shows it in a
pygame window (:class:`HumanViewer`), which needs a display: where none is found
(:func:`has_display`) the env refuses the mode at ``make`` with one sentence.

Drawn with matplotlib's Agg canvas (no display, no pyplot state) in simgen's preview
colours (:mod:`simgen.render.panels`): in-sight agents green, out-of-sight orange, the
camera blue. Left, the world around the camera (metres): exact tracks over the window,
noisy fixes over the observed frames as dots, the camera's path and heading. Right, the
image (pixels): in-sight boxes at the last observed frame and their centre tracks, the
out-of-sight agents' exact image tracks dashed, and the action's tracks (when one was
scored on this window) solid, observed part thick, predicted part thin.
"""

from __future__ import annotations

import os
import sys

import numpy as np

from simgen.render.panels import C_BG, C_CAM, C_IN, C_OUT
from simgen.window_cut import Window

SIZE = (960, 400)  # output width, height in pixels
DPI = 80
C_ACT = "#7b3294"  # the action


def render_window(w: Window, action_px: np.ndarray | None = None) -> np.ndarray:
    """(400, 960, 3) uint8 picture of window ``w``; ``action_px`` (B, L, 2) pixels or None."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.patches import Rectangle

    fig = Figure(figsize=(SIZE[0] / DPI, SIZE[1] / DPI), dpi=DPI, facecolor=C_BG)
    canvas = FigureCanvasAgg(fig)
    left = fig.add_axes((0.05, 0.1, 0.38, 0.8))
    right = fig.add_axes((0.5, 0.1, 0.47, 0.8))
    To = w.t_obs
    ins, outs = w.in_sight, w.out_of_sight
    W, H = w.image_size

    # bird's-eye view
    left.set_facecolor(C_BG)
    cam = w.ego_pose
    left.plot(cam[:, 0], cam[:, 1], color=C_CAM, lw=2)
    yaw = cam[To - 1, 3]
    left.arrow(cam[To - 1, 0], cam[To - 1, 1], 6 * np.cos(yaw), 6 * np.sin(yaw), color=C_CAM,
               width=0.6)  # fmt: skip
    for group, colour in ((ins, C_IN), (outs, C_OUT)):
        for b in np.flatnonzero(group.mask):
            left.plot(group.pos[:, b, 0], group.pos[:, b, 1], color=colour, lw=1.5)
            ok = group.gps_valid[:To, b]
            left.plot(group.gps[:To, b, 0][ok], group.gps[:To, b, 1][ok], ".", color=colour, ms=3)
    left.set_aspect("equal", adjustable="datalim")
    left.set_title(f"scene {w.scene_id}, frames {w.t0}-{w.t0 + len(w.time) - 1} (m)", fontsize=10)

    # image plane
    right.set_facecolor("white")
    right.set_xlim(0, W)
    right.set_ylim(H, 0)
    for b in np.flatnonzero(ins.mask):
        c = ins.center2d[:To, b]
        right.plot(c[:, 0], c[:, 1], color=C_IN, lw=1)
        x1, y1, x2, y2 = ins.box2d[To - 1, b]
        if ins.visible[To - 1, b] and np.isfinite([x1, y1, x2, y2]).all():
            right.add_patch(Rectangle((x1, y1), x2 - x1, y2 - y1, fill=False, color=C_IN))
    for b in np.flatnonzero(outs.mask):
        c = outs.center2d[:, b]
        right.plot(c[:, 0], c[:, 1], "--", color=C_OUT, lw=1.5)
        if action_px is not None:
            right.plot(action_px[b, :To, 0], action_px[b, :To, 1], color=C_ACT, lw=2.5)
            right.plot(action_px[b, To - 1 :, 0], action_px[b, To - 1 :, 1], color=C_ACT, lw=1)
    right.set_title("image (px): truth dashed, action solid", fontsize=10)
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[..., :3].copy()


def has_display() -> bool:
    """Whether a window can be shown: on Linux and the BSDs an X11 or Wayland display is
    named (``DISPLAY`` / ``WAYLAND_DISPLAY``) or SDL is told where to draw
    (``SDL_VIDEODRIVER``); macOS and Windows always have one."""
    if sys.platform.startswith(("darwin", "win")):
        return True
    return any(os.environ.get(k) for k in ("DISPLAY", "WAYLAND_DISPLAY", "SDL_VIDEODRIVER"))


def human_problem() -> str | None:
    """Why ``render_mode="human"`` cannot work here (one sentence), or None if it can."""
    if not has_display():
        return (
            "OST env: render_mode='human' needs a display and none is set (DISPLAY or "
            "WAYLAND_DISPLAY); use render_mode='rgb_array' and save or show the frames yourself"
        )
    try:
        import pygame  # noqa: F401  (highway-env's dependency)
    except ImportError:
        return "OST env: render_mode='human' needs pygame (pip install pygame)"
    return None


class HumanViewer:
    """A pygame window showing one picture at a time (opened at the first :meth:`show`)."""

    def __init__(self, fps: float):
        self.fps = fps
        self.screen = None
        self.clock = None

    def show(self, picture: np.ndarray) -> None:
        """Draw ``picture`` (H, W, 3) uint8 and wait out the frame at ``fps``."""
        import pygame

        if self.screen is None:
            pygame.display.init()
            pygame.display.set_caption("OST env")
            self.screen = pygame.display.set_mode(picture.shape[1::-1])
            self.clock = pygame.time.Clock()
        pygame.event.pump()  # keeps the window responsive
        self.screen.blit(pygame.surfarray.make_surface(picture.transpose(1, 0, 2)), (0, 0))
        pygame.display.flip()
        self.clock.tick(self.fps)

    def close(self) -> None:
        if self.screen is not None:
            import pygame

            pygame.display.quit()
            self.screen = None
