"""Windows: the OST task cut from scenes, and which agents are in sight or out of sight.

A window is ``t_obs + t_pred`` consecutive frames of one scene starting at frame ``t0``.
In a window each agent is *in-sight* (visual and sensor track given), *out-of-sight*
(sensor track only; its visual track is the ground truth to recover) or neither (left out).
Two protocols decide which is which:

* ``natural``: out-of-sight means really not seen. In-sight agents are present at every
  observed frame and visible in at least ``min_visible`` of them; out-of-sight agents are
  present at every frame of the window, visible in none of the observed frames, and in front
  of the camera (so that their exact projection exists) in at least ``min_truth`` of the
  window's frames. A window is usable with ``min_in_sight`` in-sight and ``min_out_of_sight``
  out-of-sight agents.
* ``masked`` (the OST paper's): out-of-sight agents are drawn at random among the agents
  *seen over the window* (present at every frame of it and visible in at least
  ``min_visible`` of them), so their ground truth lies in the image; the other agents that
  meet the in-sight rule are in sight. A window is usable with ``min_in_sight +
  min_out_of_sight`` agents seen over the window.

:func:`classify` applies these rules to a scene's ``(T, N)`` masks for every start at once
(cumulative sums over time, no loop over windows); the generator's end-of-run report and the
window index both count with it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from simgen.errors import SimgenError

PROTOCOLS = ("natural", "masked")


@dataclass(frozen=True)
class WindowConfig:
    """How windows are cut and what makes one usable. Frames, fractions in [0, 1]."""

    t_obs: int = 100  # observed frames (10 s at 10 Hz)
    t_pred: int = 100  # predicted frames after them
    stride: int = 10  # frames between window starts in a scene
    min_in_sight: int = 2  # in-sight agents a usable window needs (their pairs teach the camera)
    min_out_of_sight: int = 1  # out-of-sight agents (the targets)
    min_visible: float = 0.8  # fraction of the span an agent must be visible to count as seen
    min_truth: float = 0.5  # natural: fraction of the window a target must be in front

    @property
    def length(self) -> int:
        return self.t_obs + self.t_pred

    def validate(self) -> WindowConfig:
        def need(ok: bool, msg: str) -> None:
            if not ok:
                raise SimgenError(msg)

        need(self.t_obs >= 1, f"window t_obs must be at least 1 frame, got {self.t_obs}")
        need(self.t_pred >= 0, f"window t_pred must be >= 0 frames, got {self.t_pred}")
        need(self.stride >= 1, f"window stride must be at least 1 frame, got {self.stride}")
        need(self.min_in_sight >= 1, f"min_in_sight must be at least 1, got {self.min_in_sight}")
        need(
            self.min_out_of_sight >= 1,
            f"min_out_of_sight must be at least 1, got {self.min_out_of_sight}",
        )
        for name in ("min_visible", "min_truth"):
            value = getattr(self, name)
            need(0 <= value <= 1, f"window {name} must be in [0, 1], got {value}")
        return self

    def starts(self, n_frames: int) -> np.ndarray:
        """Window start frames of a scene of ``n_frames`` frames (empty if it is too short)."""
        return np.arange(0, n_frames - self.length + 1, self.stride, dtype=np.int64)


@dataclass
class Classes:
    """Every window of one scene, classified: ``starts`` (W,) frames; masks (W, N) bool.

    ``in_sight`` meets the in-sight rule over the observed frames, ``hidden`` the natural
    out-of-sight rule, ``seen`` is seen over the whole window (the masked protocol's pool).
    """

    starts: np.ndarray
    in_sight: np.ndarray
    hidden: np.ndarray
    seen: np.ndarray

    def usable(self, protocol: str, cfg: WindowConfig) -> np.ndarray:
        """(W,) bool: which windows hold the task under ``protocol``."""
        if protocol == "natural":
            return (self.in_sight.sum(axis=1) >= cfg.min_in_sight) & (
                self.hidden.sum(axis=1) >= cfg.min_out_of_sight
            )
        if protocol == "masked":
            return self.seen.sum(axis=1) >= cfg.min_in_sight + cfg.min_out_of_sight
        raise SimgenError(f"unknown protocol {protocol!r}; use one of: {', '.join(PROTOCOLS)}")


def _window_sums(x: np.ndarray, starts: np.ndarray, length: int) -> np.ndarray:
    """Sums of ``x`` (T, N) over frames ``[t0, t0 + length)`` for each start: (W, N)."""
    cs = np.zeros((x.shape[0] + 1, x.shape[1]), dtype=np.int64)
    np.cumsum(x, axis=0, out=cs[1:])
    return cs[starts + length] - cs[starts]


def classify(
    present: np.ndarray, visible: np.ndarray, in_front: np.ndarray, cfg: WindowConfig
) -> Classes:
    """Classify the agents of every window of one scene (masks (T, N) bool)."""
    starts = cfg.starts(present.shape[0])
    L, To = cfg.length, cfg.t_obs
    # Fractions become counts, with a margin so that 0.8 * 100 frames means 80 frames.
    need_obs = np.ceil(cfg.min_visible * To - 1e-9)
    need_win = np.ceil(cfg.min_visible * L - 1e-9)
    need_truth = np.ceil(cfg.min_truth * L - 1e-9)
    pres_obs = _window_sums(present, starts, To) == To
    pres_win = _window_sums(present, starts, L) == L
    vis_obs = _window_sums(visible, starts, To)
    vis_win = _window_sums(visible, starts, L)
    front_win = _window_sums(in_front, starts, L)
    return Classes(
        starts=starts,
        in_sight=pres_obs & (vis_obs >= need_obs),
        hidden=pres_win & (vis_obs == 0) & (front_win >= need_truth),
        seen=pres_win & (vis_win >= need_win),
    )
