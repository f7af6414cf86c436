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
* ``masked`` (the OST paper's): ``masked_targets`` out-of-sight agents (1 by default, as in
  the paper) are drawn at random among the agents *seen over the window* (present at every
  frame of it and visible in at least ``min_visible`` of them), so their ground truth lies
  in the image; the other agents that meet the in-sight rule are in sight. A window is
  usable with ``min_in_sight + masked_targets`` agents seen over the window.

:func:`classify` applies these rules to a scene's ``(T, N)`` masks for every start at once
(cumulative sums over time, no loop over windows); the generator's end-of-run report and the
window index both count with it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from simgen.errors import SimgenError
from simgen.scene import Scene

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
    max_in_sight: int = 16  # a Window's in-sight slots (more are dropped, counted)
    max_out_of_sight: int = 8  # its out-of-sight slots
    gps_scale: float = 50.0  # metres per normalised unit (Window.normalised)
    masked_targets: int = 1  # masked: targets drawn per window (min_out_of_sight..max_out_of_sight)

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
        need(
            self.max_in_sight >= self.min_in_sight,
            f"max_in_sight ({self.max_in_sight}) must be at least min_in_sight ({self.min_in_sight})",
        )
        need(
            self.max_out_of_sight >= self.min_out_of_sight,
            f"max_out_of_sight ({self.max_out_of_sight}) must be at least "
            f"min_out_of_sight ({self.min_out_of_sight})",
        )
        need(
            isinstance(self.masked_targets, int)
            and self.min_out_of_sight <= self.masked_targets <= self.max_out_of_sight,
            f"masked_targets must be an integer from min_out_of_sight ({self.min_out_of_sight}) "
            f"to max_out_of_sight ({self.max_out_of_sight}), got {self.masked_targets!r}",
        )
        need(self.gps_scale > 0, f"window gps_scale must be > 0 metres, got {self.gps_scale}")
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
        return usable_counts(
            protocol, cfg, self.in_sight.sum(axis=1), self.hidden.sum(axis=1), self.seen.sum(axis=1)
        )


def usable_counts(
    protocol: str,
    cfg: WindowConfig,
    n_in_sight: np.ndarray,
    n_hidden: np.ndarray,
    n_seen: np.ndarray,
) -> np.ndarray:
    """The usable-window rule on per-window agent counts (any shape, int): bool, same shape."""
    if protocol == "natural":
        return (n_in_sight >= cfg.min_in_sight) & (n_hidden >= cfg.min_out_of_sight)
    if protocol == "masked":
        return n_seen >= cfg.min_in_sight + cfg.masked_targets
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


def classify_scene(scene: Scene, cfg: WindowConfig) -> Classes:
    """:func:`classify` on a scene's ``present``, ``visible`` and ``in_front`` masks."""
    return classify(scene.present, scene.visible, scene.in_front, cfg)


def count_usable(scene: Scene, protocol: str, cfg: WindowConfig) -> int:
    """Usable windows of an in-memory scene under ``protocol`` (what the index holds of it)."""
    return int(classify_scene(scene, cfg).usable(protocol, cfg).sum())


# -- which agents a window holds ------------------------------------------------------
@dataclass(frozen=True)
class Choice:
    """One window's agents: agent columns of the scene, each group in agent-id order."""

    in_sight: np.ndarray  # (a,) int64, a <= max_in_sight
    out_of_sight: np.ndarray  # (b,) int64, b <= max_out_of_sight
    dropped_in_sight: int  # agents that met the rule beyond max_in_sight
    dropped_out_of_sight: int


def masked_rng(seed: int, scene_id: int, t0: int) -> np.random.Generator:
    """The generator that draws the masked protocol's targets of one window."""
    return np.random.default_rng([int(seed), int(scene_id), int(t0)])


def choose(
    classes: Classes,
    w: int,
    agent_id: np.ndarray,
    protocol: str,
    cfg: WindowConfig,
    seed: int,
    scene_id: int,
) -> Choice:
    """The agents of window ``w`` of ``classes`` (a usable one) under ``protocol``.

    natural: out-of-sight = the ``hidden`` agents, in-sight = the other ``in_sight`` ones.
    masked: ``cfg.masked_targets`` agents drawn without replacement among the ``seen``
    ones (in agent-id order) by :func:`masked_rng`; in-sight = the other ``in_sight`` ones.
    Candidates are taken in agent-id order, so the choice does not depend on the order of
    the scene's agent columns; beyond the maxima the last ones in that order are dropped.
    """
    ids = np.asarray(agent_id).astype(str)

    def by_id(cols: np.ndarray) -> np.ndarray:
        return cols[np.argsort(ids[cols], kind="stable")]

    if protocol == "natural":
        out = by_id(np.flatnonzero(classes.hidden[w]))
    elif protocol == "masked":
        pool = by_id(np.flatnonzero(classes.seen[w]))
        rng = masked_rng(seed, scene_id, classes.starts[w])
        out = by_id(pool[rng.choice(len(pool), size=cfg.masked_targets, replace=False)])
    else:
        raise SimgenError(f"unknown protocol {protocol!r}; use one of: {', '.join(PROTOCOLS)}")
    cand = classes.in_sight[w].copy()
    cand[out] = False
    ins = by_id(np.flatnonzero(cand))
    return Choice(
        ins[: cfg.max_in_sight],
        out[: cfg.max_out_of_sight],
        max(0, len(ins) - cfg.max_in_sight),
        max(0, len(out) - cfg.max_out_of_sight),
    )
