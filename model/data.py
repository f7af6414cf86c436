"""Windows as torch data: one item per (window, out-of-sight set), batches as a dataclass.

An *item* is a dict of numpy arrays in the model's unit-free coordinates (simgen's
:class:`~simgen.window_cut.Normalisation`: pixels / image size, world metres about the
camera / ``gps_scale``), with the numbers that invert them, so metrics are taken in pixels
and metres. ``A`` in-sight and ``O`` out-of-sight slots, ``L = t_obs + t_pred`` frames:

=================  ==============  ===========================================================
key                shape           meaning
=================  ==============  ===========================================================
``in_gps``         (A, L, 2)       in-sight noisy positions, unit (0 where not ``in_gps_ok``)
``in_vis``         (A, L, 2)       in-sight visual track (image point), unit; ``in_vis_ok``
``out_gps``        (O, L, 2)       out-of-sight noisy positions (the model reads ``:t_obs``)
``out_vis``        (O, L, 2)       their hidden visual truth; ``out_vis_ok`` (see ``TRUTHS``)
``out_pos``        (O, L, 2)       their exact world track (sim; ``out_pos_ok`` False on real)
``in_agent``       (A,)            a real agent in the slot (``out_agent`` (O,) likewise)
``H``              (L, 3, 3)       true ground-plane homography unit -> unit (sim; NaN on real)
``px``             (2,)            pixels per unit (W, H); ``origin`` (2,) m; ``m_scale`` () m
=================  ==============  ===========================================================

:func:`collate` pads items to the batch's largest ``A`` and ``O`` and stacks them into a
:class:`Batch`. :func:`open_data` opens ``sim:PATH`` (a simgen dataset through its window
index), ``vifi:PATH`` or ``jrdb:PATH`` (pickles, :mod:`model.real`).
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np
import torch

from model.errors import DataError
from simgen.camera import in_image
from simgen.dataset.reader import Dataset
from simgen.index_reader import IndexReader
from simgen.window_cut import Window
from simgen.window_index import SplitConfig, WindowIndex
from simgen.windows import WindowConfig

SPLITS = ("train", "valid", "test", "all")
FLOAT_KEYS = ("in_gps", "in_vis", "out_gps", "out_vis", "out_pos")
OK_KEYS = ("in_gps_ok", "in_vis_ok", "out_gps_ok", "out_vis_ok", "out_pos_ok")


def _fill(a: np.ndarray, ok: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``a`` (..., D) with 0 where not ``ok`` (...,) or not finite (float32), and the mask."""
    ok = ok & np.isfinite(a).all(axis=-1)
    return np.where(ok[..., None], a, 0.0).astype(np.float32), ok


FRAMES = ("auto", "ego", "world")
# Which frames of a sim target's visual track count as its ground truth (``out_vis_ok``):
# ``image``: where its point lies in the image, as a real dataset annotates a box only where
# the person is in view (Vi-Fi's -1 boxes); ``front``: wherever it is in front of the camera,
# including ground points thousands of pixels off the image (an agent beside the camera);
# ``auto``: ``image`` for the masked protocol, whose targets are agents in view, and
# ``front`` for the natural one, whose targets are out of view by definition.
TRUTHS = ("auto", "image", "front")


def resolve_truth(truth: str, protocol: str) -> str:
    """``truth`` (one of :data:`TRUTHS`) for a window of ``protocol``: image or front."""
    if truth not in TRUTHS:
        raise DataError(f"unknown truth {truth!r}; use one of: {', '.join(TRUTHS)}")
    if truth == "auto":
        return "image" if protocol == "masked" else "front"
    return truth


@dataclass(frozen=True)
class SensorFrame:
    """Where a window's positions are expressed: ``s = R[t] @ (p - o[t]) / scale`` for world
    points ``p`` (metres) at frame ``t`` (units). ``ego``: each frame's ego frame (x forward
    along the camera's yaw, y to its left), as JRDB's robot-frame centres, so a camera on the
    ego maps positions to pixels the same way at every frame; ``world``: the world axes about
    the window's normalisation origin (a fixed camera's frame, as Vi-Fi's local metres)."""

    R: np.ndarray  # (L, 2, 2)
    o: np.ndarray  # (L, 2) metres
    scale: float  # metres per unit
    mode: str

    @classmethod
    def of(cls, w: Window, mode: str = "auto") -> SensorFrame:
        """``auto``: ``ego`` for a camera that moves over the window, else ``world``. The ego
        pose is the recorded camera pose (exact)."""
        pose = w.ego_pose[:, [0, 1, 3]].astype(np.float64)
        if mode == "auto":
            mode = "ego" if np.ptp(pose[:, :2], axis=0).max() > 1e-9 else "world"
        L = len(pose)
        if mode == "world":
            yaw = np.zeros(L)
            o = np.repeat(np.asarray(w.norm.origin, dtype=np.float64)[None], L, axis=0)
        else:
            yaw, o = pose[:, 2], pose[:, :2]
        c, s = np.cos(yaw), np.sin(yaw)
        R = np.stack([np.stack([c, s], -1), np.stack([-s, c], -1)], -2)
        return cls(R, o, float(w.norm.scale), mode)

    def apply(self, p: np.ndarray) -> np.ndarray:
        """World points (L, S, 2) metres -> (L, S, 2) units."""
        return np.einsum("tij,tsj->tsi", self.R, p - self.o[:, None]) / self.scale

    def to_world(self) -> np.ndarray:
        """(L, 3, 3) maps of frame points (x, y, 1) units to world (x, y, 1) metres."""
        D = np.zeros((len(self.R), 3, 3))
        D[:, :2, :2] = self.scale * np.transpose(self.R, (0, 2, 1))
        D[:, :2, 2] = self.o
        D[:, 2, 2] = 1.0
        return D


def homography_unit(
    P: np.ndarray, norm: Any, z0: float = 0.0, frame: SensorFrame | None = None
) -> np.ndarray:
    """(L, 3, 3) the ground-plane map unit frame points (x, y, 1) -> unit image (u, v, 1) up
    to scale, from ``P`` (L, 3, 4) pixels, a window's normalisation and its sensor ``frame``
    (default: the world axes about ``norm.origin``); ground height ``z0`` metres. Each matrix
    is scaled to unit Frobenius norm."""
    W, Hh = norm.image_size
    s, (ox, oy) = norm.scale, norm.origin
    G = P[:, :, [0, 1, 3]].astype(np.float64).copy()
    G[:, :, 2] += z0 * P[:, :, 2]
    if frame is None:
        D = np.array([[s, 0.0, ox], [0.0, s, oy], [0.0, 0.0, 1.0]])
    else:
        D = frame.to_world()
    S = np.diag([1.0 / W, 1.0 / Hh, 1.0])
    H = S @ G @ D
    return H / np.linalg.norm(H, axis=(1, 2), keepdims=True)


def window_item(w: Window, frame: str = "auto", truth: str = "auto") -> dict[str, np.ndarray]:
    """One simgen :class:`Window` as an item (see the module table), positions in the
    :class:`SensorFrame` ``frame``, the targets' visual truth on the frames ``truth`` picks
    (:data:`TRUTHS`)."""
    u = w.normalised()
    ins, outs = w.in_sight, w.out_of_sight
    sf = SensorFrame.of(w, frame)
    if sf.mode == "ego":
        u["in_gps"], u["out_gps"] = sf.apply(ins.gps), sf.apply(outs.gps)
        u["out_pos"] = sf.apply(outs.pos[..., :2])
    item: dict[str, np.ndarray] = {}
    # (L, A, ...) -> (A, L, ...)
    item["in_gps"], item["in_gps_ok"] = _fill(u["in_gps"], ins.gps_valid & ins.present)
    item["in_vis"], item["in_vis_ok"] = _fill(u["in_center2d"], ins.visible & ins.visual_valid)
    item["out_gps"], item["out_gps_ok"] = _fill(u["out_gps"], outs.gps_valid & outs.present)
    truth_ok = outs.visual_valid
    if resolve_truth(truth, w.protocol) == "image":
        truth_ok = truth_ok & in_image(outs.center2d, *w.image_size)
    item["out_vis"], item["out_vis_ok"] = _fill(u["out_center2d"], truth_ok)
    item["out_pos"], item["out_pos_ok"] = _fill(u["out_pos"][..., :2], outs.present)
    for k in (*FLOAT_KEYS, *OK_KEYS):
        item[k] = np.ascontiguousarray(np.swapaxes(item[k], 0, 1))
    item["in_agent"], item["out_agent"] = ins.mask.copy(), outs.mask.copy()
    z = np.concatenate([ins.pos[..., 2][ins.present], outs.pos[..., 2][outs.present]])
    z0 = float(np.median(z)) if len(z) else 0.0
    item["H"] = homography_unit(w.P, w.norm, z0, sf).astype(np.float32)
    item["px"] = np.array(w.norm.image_size, dtype=np.float32)
    item["origin"] = np.array(w.norm.origin if sf.mode == "world" else (0.0, 0.0))
    item["m_scale"] = np.array(w.norm.scale, dtype=np.float32)
    item["key"] = np.array([w.scene_id, w.t0], dtype=np.int64)
    # Keep the real agents' slots only (collate pads to the batch's largest again).
    for side, n in (("in_", max(1, ins.n)), ("out_", max(1, outs.n))):
        for k in item:
            if k.startswith(side):
                item[k] = item[k][:n]
    return item


class SimWindows(torch.utils.data.Dataset):
    """A simgen window index (or one split of it) as a torch dataset of items."""

    def __init__(
        self, index: WindowIndex, cache: bool = True, frame: str = "auto", truth: str = "auto"
    ):
        self.index, self.frame, self.truth = index, frame, truth
        self.t_obs, self.t_pred = index.config.t_obs, index.config.t_pred
        self._cache: dict[int, dict[str, np.ndarray]] | None = {} if cache else None

    def __len__(self) -> int:
        return len(self.index)

    def __getitem__(self, k: int) -> dict[str, np.ndarray]:
        if self._cache is None:
            return window_item(self.index[k], self.frame, self.truth)
        if k not in self._cache:  # items are small once trimmed to their agents
            self._cache[k] = window_item(self.index[k], self.frame, self.truth)
        return self._cache[k]


@dataclass
class Batch:
    """Items stacked: ``B`` windows, ``A``/``O`` slots, ``L`` frames; unit-free floats
    (see :mod:`model.data`), masks bool. ``t_obs`` frames are observed."""

    in_gps: torch.Tensor  # (B, A, L, 2)
    in_gps_ok: torch.Tensor  # (B, A, L)
    in_vis: torch.Tensor  # (B, A, L, 2)
    in_vis_ok: torch.Tensor  # (B, A, L)
    out_gps: torch.Tensor  # (B, O, L, 2)
    out_gps_ok: torch.Tensor  # (B, O, L)
    out_vis: torch.Tensor  # (B, O, L, 2)
    out_vis_ok: torch.Tensor  # (B, O, L)
    out_pos: torch.Tensor  # (B, O, L, 2)
    out_pos_ok: torch.Tensor  # (B, O, L)
    in_agent: torch.Tensor  # (B, A) bool
    out_agent: torch.Tensor  # (B, O) bool
    H: torch.Tensor  # (B, L, 3, 3)
    px: torch.Tensor  # (B, 2) pixels per unit
    origin: torch.Tensor  # (B, 2) float64 metres
    m_scale: torch.Tensor  # (B,) metres per unit
    key: torch.Tensor  # (B, 2) scene/sequence id, start frame
    t_obs: int

    def to(self, device: torch.device | str) -> Batch:
        """The batch with every tensor on ``device``."""
        return Batch(
            **{
                f.name: (
                    v.to(device) if isinstance(v := getattr(self, f.name), torch.Tensor) else v
                )
                for f in fields(self)
            }
        )

    @property
    def size(self) -> int:
        return int(self.in_gps.shape[0])

    def in_pairs(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The in-sight (sensor, visual) pairs over the observed frames, (B, A, T_obs, 2)
        each, and where both are valid for a real agent (B, A, T_obs)."""
        To = self.t_obs
        ok = self.in_gps_ok[:, :, :To] & self.in_vis_ok[:, :, :To] & self.in_agent.unsqueeze(-1)
        return self.in_gps[:, :, :To], self.in_vis[:, :, :To], ok

    def pixels(self, unit: torch.Tensor) -> torch.Tensor:
        """Unit image points (B, O, T, 2) -> pixels."""
        return unit * self.px[:, None, None, :]

    def metres(self, unit: torch.Tensor) -> torch.Tensor:
        """Unit world points (B, O, T, 2) -> world metres."""
        o = self.origin[:, None, None, :].to(torch.float64)
        return unit.to(torch.float64) * self.m_scale[:, None, None, None].double() + o


def _pad(a: np.ndarray, n: int, axis: int = 0) -> np.ndarray:
    if a.shape[axis] == n:
        return a
    width = [(0, 0)] * a.ndim
    width[axis] = (0, n - a.shape[axis])
    return np.pad(a, width)


def collate(items: list[dict[str, np.ndarray]], t_obs: int) -> Batch:
    """Stack items into a :class:`Batch`, padding agent slots to the batch's largest."""
    A = max(1, max(it["in_agent"].shape[0] for it in items))
    O = max(1, max(it["out_agent"].shape[0] for it in items))
    out: dict[str, Any] = {}
    for k in items[0]:
        n = A if k.startswith("in_") else O if k.startswith("out_") else None
        arrs = [_pad(it[k], n) if n is not None else it[k] for it in items]
        out[k] = torch.from_numpy(np.stack(arrs))
    return Batch(**out, t_obs=int(t_obs))


class Collate:
    """A picklable ``collate_fn`` for a fixed ``t_obs`` (DataLoader workers)."""

    def __init__(self, t_obs: int):
        self.t_obs = t_obs

    def __call__(self, items: list[dict[str, np.ndarray]]) -> Batch:
        return collate(items, self.t_obs)


@dataclass(frozen=True)
class DataConfig:
    """Where windows come from and how they are cut. Frames; ``protocol`` for sim."""

    spec: str = "sim:data/sim"  # sim:PATH, vifi:PATH or jrdb:PATH
    protocol: str = "masked"  # sim: masked (the paper's) or natural
    t_obs: int = 100
    t_pred: int = 100
    stride: int = 10  # sim: frames between window starts
    index_seed: int = 0  # sim: the masked draws
    split_seed: int = 0
    index_dir: str | None = None  # sim: where the window index is stored (default DATASET/windows)
    frame: str = "auto"  # sim positions: ego (robot frame, as JRDB), world, or auto (ego if moving)
    truth: str = "auto"  # sim: the targets' truth frames, image or front (TRUTHS); auto by protocol
    # sim, masked, train split: each window this many times, its target drawn with index seeds
    # index_seed .. index_seed + masked_draws - 1 (the paper draws the out-of-sight agent at
    # random in training); valid and test keep the draw of index_seed
    masked_draws: int = 1


def parse_spec(spec: str) -> tuple[str, Path]:
    """``kind:PATH`` -> (kind, path); kind is sim, vifi or jrdb."""
    kind, sep, path = spec.partition(":")
    if not sep or kind not in ("sim", "vifi", "jrdb") or not path:
        raise DataError(f"--data {spec!r} is not KIND:PATH with KIND sim, vifi or jrdb")
    return kind, Path(path)


def sim_index(
    cfg: DataConfig, draw: int = 0, progress: bool = False, reader: bool = False
) -> WindowIndex | IndexReader:
    """The window index of sim dataset ``cfg.spec`` (every split; masked draw ``draw``),
    built if missing: held whole (a :class:`WindowIndex`), or with ``reader`` per scene and
    read a row group at a time (an :class:`IndexReader`, for streaming)."""
    kind, path = parse_spec(cfg.spec)
    if kind != "sim":
        raise DataError(f"{cfg.spec} is a {kind} pickle, not a sim dataset with a window index")
    if cfg.frame not in FRAMES:
        raise DataError(f"unknown sensor frame {cfg.frame!r}; use one of: {', '.join(FRAMES)}")
    resolve_truth(cfg.truth, cfg.protocol)
    if not (path / "manifest.json").is_file():
        raise DataError(f"no simgen dataset at {path} (no manifest.json)")
    wc = WindowConfig(t_obs=cfg.t_obs, t_pred=cfg.t_pred, stride=cfg.stride)
    ds = Dataset(path)
    frames = ds.config.frames
    if frames < wc.length:
        raise DataError(
            f"{path} has scenes of {frames} frames, fewer than --t-obs + --t-pred = "
            f"{cfg.t_obs} + {cfg.t_pred}; pass shorter windows or generate longer scenes"
        )
    opener = IndexReader.open if reader else WindowIndex
    index = opener(
        ds,
        protocol=cfg.protocol,
        config=wc,
        seed=cfg.index_seed + draw,
        split=SplitConfig(seed=cfg.split_seed),
        index_dir=cfg.index_dir,
        progress=progress,
    )
    if len(index) == 0:
        raise DataError(
            f"{path} has no usable {cfg.protocol} window of {cfg.t_obs} + {cfg.t_pred} "
            "frames; generate longer scenes or pass a shorter --t-obs/--t-pred"
        )
    return index


def open_data(cfg: DataConfig, split: str, progress: bool = False) -> torch.utils.data.Dataset:
    """The items of one split (train, valid or test; ``all`` for every window, e.g. of a
    test set generated on its own) of ``cfg.spec``; every window is in one split only (sim:
    by scene; Vi-Fi: by video; JRDB: by sequence). ``progress``: a bar while a sim
    dataset's window index is built."""
    if split not in SPLITS:
        raise DataError(f"unknown split {split!r}; use one of: {', '.join(SPLITS)}")
    kind, path = parse_spec(cfg.spec)
    if cfg.frame not in FRAMES:
        raise DataError(f"unknown sensor frame {cfg.frame!r}; use one of: {', '.join(FRAMES)}")
    resolve_truth(cfg.truth, cfg.protocol)
    if kind == "sim":
        if cfg.masked_draws < 1:
            raise DataError(f"masked_draws must be 1 or more, got {cfg.masked_draws}")
        draws = cfg.masked_draws if (split == "train" and cfg.protocol == "masked") else 1
        parts = []
        for j in range(draws):
            index = sim_index(cfg, draw=j, progress=progress)
            parts.append(
                SimWindows(
                    index if split == "all" else index.split(split),
                    frame=cfg.frame,
                    truth=cfg.truth,
                )
            )
        return parts[0] if draws == 1 else torch.utils.data.ConcatDataset(parts)
    from model.real import RealWindows

    return RealWindows(path, kind, split, cfg.t_obs, cfg.t_pred, seed=cfg.split_seed)
