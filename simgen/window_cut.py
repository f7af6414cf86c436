"""A :class:`Window`: one ``(scene, t0)`` slice of the OST task, padded to fixed sizes.

A window holds ``L = t_obs + t_pred`` frames starting at scene frame ``t0``; its agents are
split into in-sight and out-of-sight groups (:func:`simgen.windows.choose`), each padded to
a fixed number of slots (``max_in_sight``, ``max_out_of_sight``) with masks. Arrays are in
the scene's units (pixels, metres); :meth:`Window.normalised` gives the model's unit-free
arrays and :class:`Normalisation` converts back, so metrics can be taken in pixels.

:func:`cut_window` cuts one from an in-memory :class:`~simgen.scene.Scene` (the env's live
mode); :class:`~simgen.window_index.WindowIndex` cuts the same windows from a dataset's
cached rows, without building the scene.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from simgen.scene import Scene
from simgen.windows import Choice, WindowConfig, choose, classify_scene

# The per-frame x agent fields a window carries: name -> (fill where absent, trailing shape).
FIELDS: dict[str, tuple[object, tuple[int, ...]]] = {
    "present": (False, ()),
    "visible": (False, ()),
    "in_front": (False, ()),
    "gps_valid": (False, ()),
    "pos": (np.nan, (3,)),
    "gps": (np.nan, (2,)),
    "center2d": (np.nan, (2,)),
    "box2d": (np.nan, (4,)),
}


@dataclass(frozen=True)
class Normalisation:
    """How a window's arrays map to the model's unit-free ones, and back.

    Pixels: ``u / W``, ``v / H`` (boxes ``x1 / W, y1 / H, x2 / W, y2 / H``). World positions
    (GPS and exact): ``(x - origin_x) / scale``, ``(y - origin_y) / scale`` (``z / scale``),
    with the origin at the camera's position at the last observed frame (no future leaks in).
    """

    image_size: tuple[int, int]  # (W, H) pixels
    origin: tuple[float, float]  # world x, y metres
    scale: float  # metres per unit

    def _px(self, a: np.ndarray) -> np.ndarray:
        W, H = self.image_size
        return np.resize(np.array([W, H], dtype=np.float64), a.shape[-1])

    def unit_pixels(self, a: np.ndarray) -> np.ndarray:
        """Pixels (..., 2) u, v or (..., 4) boxes -> unit."""
        a = np.asarray(a, dtype=np.float64)
        return a / self._px(a)

    def pixels(self, a: np.ndarray) -> np.ndarray:
        """Unit (..., 2) or (..., 4) -> pixels (the inverse of :meth:`unit_pixels`)."""
        a = np.asarray(a, dtype=np.float64)
        return a * self._px(a)

    def _shift(self, a: np.ndarray) -> np.ndarray:
        return np.array([*self.origin, 0.0][: a.shape[-1]], dtype=np.float64)

    def unit_metres(self, a: np.ndarray) -> np.ndarray:
        """World metres (..., 2) x, y or (..., 3) x, y, z -> unit."""
        a = np.asarray(a, dtype=np.float64)
        return (a - self._shift(a)) / self.scale

    def metres(self, a: np.ndarray) -> np.ndarray:
        """Unit (..., 2) or (..., 3) -> world metres (the inverse of :meth:`unit_metres`)."""
        a = np.asarray(a, dtype=np.float64)
        return a * self.scale + self._shift(a)


@dataclass(frozen=True, eq=False)
class AgentTracks:
    """One group of a window's agents in ``A`` padded slots over its ``L`` frames.

    Floats are NaN and flags False where there is nothing: in padding slots, where the agent
    is absent, and for ``center2d``/``box2d`` where ``visual_valid`` is False (``box2d`` is
    also NaN where a box corner is behind the camera).
    """

    agent_id: np.ndarray  # (A,) str, "" in padding
    agent_type: np.ndarray  # (A,) str: pedestrian, vehicle, truck, bus, bicycle; "" in padding
    mask: np.ndarray  # (A,) bool, a real agent
    present: np.ndarray  # (L, A) bool
    visible: np.ndarray  # (L, A) bool, in-sight at that frame
    pos: np.ndarray  # (L, A, 3) exact world position, metres
    gps: np.ndarray  # (L, A, 2) noisy fix x, y, metres (read with gps_valid)
    gps_valid: np.ndarray  # (L, A) bool
    center2d: np.ndarray  # (L, A, 2) exact u, v pixels
    box2d: np.ndarray  # (L, A, 4) exact x1, y1, x2, y2 pixels
    visual_valid: np.ndarray  # (L, A) bool: present and in front of the camera
    n_dropped: int  # agents of this group beyond the slots, left out

    @property
    def n(self) -> int:
        """Real agents in the group."""
        return int(self.mask.sum())


@dataclass(frozen=True, eq=False)
class Window:
    """Frames ``t0 .. t0 + L - 1`` of one scene, ``L = t_obs + t_pred``; the task: from
    ``in_sight`` (visual and sensor tracks) and ``out_of_sight``'s sensor tracks over the
    first ``t_obs`` frames, recover ``out_of_sight.center2d`` (the hidden ground truth)."""

    scene_id: int
    t0: int  # first frame, in the scene's frames
    protocol: str  # "natural" or "masked"
    t_obs: int
    t_pred: int
    fps: float
    image_size: tuple[int, int]  # (W, H) pixels
    K: np.ndarray  # (3, 3) intrinsics
    P: np.ndarray  # (L, 3, 4) projection K [R|t] per frame
    time: np.ndarray  # (L,) s
    ego_pose: np.ndarray  # (L, 6) camera x, y, z, yaw, pitch, roll
    in_sight: AgentTracks
    out_of_sight: AgentTracks
    norm: Normalisation

    @property
    def frames(self) -> np.ndarray:
        """(L,) the window's frame numbers in its scene."""
        return self.t0 + np.arange(self.t_obs + self.t_pred)

    def normalised(self) -> dict[str, np.ndarray]:
        """The model's arrays in :attr:`norm`'s units (NaN kept), float32:
        ``{in,out}_{gps,pos}`` and ``{in,out}_{center2d,box2d}``."""
        out = {}
        for key, group in (("in", self.in_sight), ("out", self.out_of_sight)):
            out[f"{key}_gps"] = self.norm.unit_metres(group.gps)
            out[f"{key}_pos"] = self.norm.unit_metres(group.pos)
            out[f"{key}_center2d"] = self.norm.unit_pixels(group.center2d)
            out[f"{key}_box2d"] = self.norm.unit_pixels(group.box2d)
        return {k: v.astype(np.float32) for k, v in out.items()}


def slot_columns(choice: Choice, cfg: WindowConfig) -> tuple[np.ndarray, np.ndarray]:
    """(agent columns, their slots) of a choice: in-sight agents fill slots ``0..a-1``,
    out-of-sight ones ``max_in_sight..max_in_sight+b-1`` of the joint slot axis."""
    cols = np.concatenate([choice.in_sight, choice.out_of_sight]).astype(np.int64)
    slots = np.concatenate(
        [np.arange(len(choice.in_sight)), cfg.max_in_sight + np.arange(len(choice.out_of_sight))]
    )
    return cols, slots


def assemble(
    *,
    scene_id: int,
    t0: int,
    protocol: str,
    cfg: WindowConfig,
    fps: float,
    image_size: tuple[int, int],
    K: np.ndarray,
    P: np.ndarray,
    time: np.ndarray,
    ego_pose: np.ndarray,
    grids: dict[str, np.ndarray],
    agent_id: np.ndarray,
    agent_type: np.ndarray,
    choice: Choice,
) -> Window:
    """A :class:`Window` from joint-slot grids (``FIELDS``, each (L, S, ...) with ``S =
    max_in_sight + max_out_of_sight`` and the layout of :func:`slot_columns`) and (S,)
    agent ids/types ("" in empty slots), ``center2d``/``box2d`` already NaN where not
    ``present & in_front``. Takes ownership of the arrays."""
    visual = grids["present"] & grids["in_front"]
    A = cfg.max_in_sight
    parts = []
    for sl, n_dropped, n in (
        (slice(0, A), choice.dropped_in_sight, len(choice.in_sight)),
        (slice(A, None), choice.dropped_out_of_sight, len(choice.out_of_sight)),
    ):
        mask = np.zeros(len(agent_id[sl]), dtype=bool)
        mask[:n] = True
        fields = {name: grids[name][:, sl] for name in FIELDS if name != "in_front"}
        parts.append(
            AgentTracks(
                agent_id=agent_id[sl],
                agent_type=agent_type[sl],
                mask=mask,
                visual_valid=visual[:, sl],
                n_dropped=int(n_dropped),
                **fields,
            )
        )
    last = cfg.t_obs - 1
    norm = Normalisation(
        (int(image_size[0]), int(image_size[1])),
        (float(ego_pose[last, 0]), float(ego_pose[last, 1])),
        float(cfg.gps_scale),
    )
    return Window(
        scene_id=int(scene_id),
        t0=int(t0),
        protocol=protocol,
        t_obs=cfg.t_obs,
        t_pred=cfg.t_pred,
        fps=float(fps),
        image_size=norm.image_size,
        K=K,
        P=P,
        time=time,
        ego_pose=ego_pose,
        in_sight=parts[0],
        out_of_sight=parts[1],
        norm=norm,
    )


def slot_labels(values: np.ndarray, cols: np.ndarray, slots: np.ndarray, S: int) -> np.ndarray:
    """(S,) str: ``values[cols]`` at ``slots``, "" elsewhere."""
    out = np.full(S, "", dtype=object)
    out[slots] = values[cols]
    return out


def cut_window(scene: Scene, t0: int, choice: Choice, protocol: str, cfg: WindowConfig) -> Window:
    """The window of ``scene`` at frame ``t0`` with the agents of ``choice``."""
    L, S = cfg.length, cfg.max_in_sight + cfg.max_out_of_sight
    cols, slots = slot_columns(choice, cfg)
    frames = slice(t0, t0 + L)
    source = {
        "present": scene.present,
        "visible": scene.visible,
        "in_front": scene.in_front,
        "gps_valid": scene.gps_valid,
        "pos": scene.pos,
        "gps": scene.gps,
        "center2d": scene.center2d,
        "box2d": scene.box2d,
    }
    present = np.zeros((L, S), dtype=bool)
    present[:, slots] = scene.present[frames][:, cols]
    grids = {}
    for name, (fill, shape) in FIELDS.items():
        g = np.full((L, S, *shape), fill, dtype=source[name].dtype)
        g[:, slots] = source[name][frames][:, cols]
        g[~present] = fill  # as a dataset holds nothing where an agent is absent
        grids[name] = g
    for name in ("center2d", "box2d"):
        grids[name][~grids["in_front"]] = np.nan
    return assemble(
        scene_id=scene.scene_id,
        t0=t0,
        protocol=protocol,
        cfg=cfg,
        fps=scene.fps,
        image_size=scene.image_size,
        K=scene.K.copy(),
        P=scene.P[frames].copy(),
        time=scene.time[frames].copy(),
        ego_pose=scene.ego_pose[frames].copy(),
        grids=grids,
        agent_id=slot_labels(scene.agent_id.astype(str).astype(object), cols, slots, S),
        agent_type=slot_labels(scene.agent_type.astype(str).astype(object), cols, slots, S),
        choice=choice,
    )


def scene_windows(
    scene: Scene, protocol: str, cfg: WindowConfig | None = None, seed: int = 0
) -> list[Window]:
    """Every usable window of an in-memory scene, as a :class:`WindowIndex` with the same
    protocol, config and seed cuts them from a dataset holding the scene."""
    cfg = (cfg or WindowConfig()).validate()
    classes = classify_scene(scene, cfg)
    return [
        cut_window(
            scene,
            int(classes.starts[w]),
            choose(classes, w, scene.agent_id, protocol, cfg, seed, scene.scene_id),
            protocol,
            cfg,
        )
        for w in np.flatnonzero(classes.usable(protocol, cfg))
    ]
