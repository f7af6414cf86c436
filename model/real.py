"""Real-data windows from the public OST pickles: Vi-Fi ``vifi_data.pkl`` and JRDB ``jrdb.pkl``.

Layouts (as the public OST code reads them):

* Vi-Fi: a dict with keys ``video``, ``timestamp``, ``bbx``, ``imu``, ``nearst_gps``,
  ``interl_gps``, each a list with one entry per window; arrays ``[L, N, D]``: boxes
  ``[left, top, height, width]`` pixels (-1 where missing), GPS in local metres (nearest-held
  and interpolated 1 Hz fixes), IMU 19 channels; ``video`` names the window's sequence.
* JRDB: a tuple ``(boxes_2d, centres_3d)`` of window lists ``[L, N, 4]`` (boxes ``[left,
  top, width, height]`` in the stitched 3760 x 480 panorama) and ``[L, N, 3]`` (lidar box
  centres, metres, robot frame; x, y are the sensor track).

Unlike the public loader, windows with any number ``N >= 2`` of agents are used, and every
agent with a visual track over at least ``min_truth`` of the window is a target once (the
paper's masked protocol: the others are in sight). The visual point is a box's bottom centre
(the ground contact, as simgen's ``center2d`` is the footprint's centre). Splits are by
sequence: Vi-Fi by ``video``; JRDB, which names none, by runs of windows that share frames
(consecutive windows overlapping in time), so no frame is in two splits.
"""

from __future__ import annotations

import pickle
from pathlib import Path
from typing import Any

import numpy as np
import torch

from model.errors import DataError

VIFI_KEYS = ("video", "timestamp", "bbx", "imu", "nearst_gps", "interl_gps")
IMAGE_SIZE = {"vifi": (2048, 2048), "jrdb": (3760, 480)}  # pixels per unit (W, H)
GPS_SCALE = 50.0  # metres per unit, as simgen's WindowConfig.gps_scale
SPLIT_FRACTIONS = {"train": 0.8, "valid": 0.1, "test": 0.1}


def _arr(x: Any) -> np.ndarray:
    if isinstance(x, torch.Tensor):
        x = x.detach().cpu().numpy()
    return np.asarray(x, dtype=np.float64)


def _load(path: Path) -> Any:
    if not path.is_file():
        raise DataError(f"no such pickle: {path}")
    try:
        with open(path, "rb") as f:
            return pickle.load(f)
    except (pickle.UnpicklingError, EOFError, AttributeError, ImportError, ValueError) as exc:
        raise DataError(f"{path} is not a readable pickle ({type(exc).__name__})") from None


def _check_windows(path: Path, name: str, wins: list[np.ndarray], dim: int) -> None:
    for k, a in enumerate(wins):
        if a.ndim != 3 or a.shape[2] < dim:
            raise DataError(
                f"{path}: window {k} of {name} has shape {a.shape}, expected [L, N, {dim}]"
            )


def read_vifi(path: Path) -> tuple[list[np.ndarray], list[np.ndarray], list[str]]:
    """(boxes [L, N, 4] pixels, gps [L, N, 2] metres, sequence names) of a Vi-Fi pickle."""
    data = _load(path)
    if not isinstance(data, dict) or not {"video", "bbx", "interl_gps"} <= set(data):
        raise DataError(
            f"{path} is not a Vi-Fi-layout pickle: expected a dict with keys {', '.join(VIFI_KEYS)}"
        )
    boxes = [_arr(a) for a in data["bbx"]]
    gps = [_arr(a)[..., :2] for a in data["interl_gps"]]
    video = [str(v) for v in data["video"]]
    if not len(boxes) == len(gps) == len(video):
        raise DataError(
            f"{path}: bbx, interl_gps and video hold {len(boxes)}, {len(gps)} and "
            f"{len(video)} windows; they must be equal"
        )
    _check_windows(path, "bbx", boxes, 4)
    _check_windows(path, "interl_gps", gps, 2)
    # [left, top, height, width] -> bottom centre; -1 (or any non-positive size) = missing.
    points = []
    for b in boxes:
        ok = (b[..., 2] > 0) & (b[..., 3] > 0) & np.isfinite(b).all(-1)
        p = np.stack([b[..., 0] + b[..., 3] / 2, b[..., 1] + b[..., 2]], axis=-1)
        points.append(np.where(ok[..., None], p, np.nan))
    return points, gps, video


def _shares_frames(a: np.ndarray, b: np.ndarray) -> bool:
    """Window ``b`` starts at a frame of window ``a`` (same agents)."""
    if a.shape[1:] != b.shape[1:]:
        return False
    first = np.nan_to_num(b[0], nan=-7e7)
    rows = np.nan_to_num(a, nan=-7e7)
    return bool(np.any(np.all(np.isclose(rows, first[None]), axis=(1, 2))))


def read_jrdb(path: Path) -> tuple[list[np.ndarray], list[np.ndarray], list[str]]:
    """(boxes' bottom centres [L, N, 2] pixels, centres [L, N, 2] metres, sequence names)."""
    data = _load(path)
    if not (isinstance(data, tuple | list) and len(data) == 2):
        raise DataError(
            f"{path} is not a JRDB-layout pickle: expected a tuple (boxes_2d, centres_3d) "
            "of window lists"
        )
    boxes, centres = ([_arr(a) for a in part] for part in data)
    if len(boxes) != len(centres):
        raise DataError(
            f"{path}: boxes_2d holds {len(boxes)} windows and centres_3d {len(centres)}"
        )
    _check_windows(path, "boxes_2d", boxes, 4)
    _check_windows(path, "centres_3d", centres, 3)
    points, seq, s = [], [], 0
    for k, b in enumerate(boxes):
        ok = (b[..., 2] > 0) & (b[..., 3] > 0) & np.isfinite(b).all(-1)
        p = np.stack([b[..., 0] + b[..., 2] / 2, b[..., 1] + b[..., 3]], axis=-1)
        points.append(np.where(ok[..., None], p, np.nan))
        if k and not _shares_frames(boxes[k - 1], b):
            s += 1
        seq.append(f"run{s}")
    return points, [c[..., :2] for c in centres], seq


def split_sequences(names: list[str], seed: int = 0) -> dict[str, str]:
    """Sequence name -> split, dealt by a seeded permutation (0.8/0.1/0.1, at least one
    sequence in each split)."""
    uniq = sorted(set(names))
    n = len(uniq)
    if n < 3:
        raise DataError(
            f"the windows come from {n} sequence(s); a train/valid/test split by sequence "
            "needs at least 3"
        )
    order = np.random.default_rng(seed).permutation(n)
    n_test = max(1, round(SPLIT_FRACTIONS["test"] * n))
    n_valid = max(1, round(SPLIT_FRACTIONS["valid"] * n))
    out = {}
    for rank, j in enumerate(order):
        out[uniq[j]] = "test" if rank < n_test else "valid" if rank < n_test + n_valid else "train"
    return out


class RealWindows(torch.utils.data.Dataset):
    """Items (see :mod:`model.data`) from a Vi-Fi or JRDB pickle: one per (window, target)."""

    def __init__(
        self,
        path: str | Path,
        kind: str,
        split: str,
        t_obs: int = 100,
        t_pred: int = 100,
        seed: int = 0,
        min_truth: float = 0.5,
    ):
        path = Path(path)
        points, gps, seq = (read_vifi if kind == "vifi" else read_jrdb)(path)
        L = t_obs + t_pred
        short = [k for k, p in enumerate(points) if p.shape[0] < L]
        if short:
            raise DataError(
                f"{path}: window {short[0]} has {points[short[0]].shape[0]} frames, fewer than "
                f"--t-obs + --t-pred = {t_obs} + {t_pred}"
            )
        which = split_sequences(seq, seed)
        self.kind, self.t_obs, self.t_pred = kind, t_obs, t_pred
        self.px = np.array(IMAGE_SIZE[kind], dtype=np.float32)
        self.windows: list[tuple[np.ndarray, np.ndarray, int]] = []
        self.items: list[tuple[int, int]] = []
        for k, (p, g) in enumerate(zip(points, gps, strict=True)):
            if split not in ("all", which[seq[k]]) or p.shape[1] < 2:
                continue
            p, g = p[:L], g[:L]
            self.windows.append((p, g, k))
            vis_ok = np.isfinite(p).all(-1).mean(axis=0) >= min_truth
            gps_ok = np.isfinite(g[:t_obs]).all(-1).any(axis=0)
            for a in np.flatnonzero(vis_ok & gps_ok):
                self.items.append((len(self.windows) - 1, int(a)))

    def __len__(self) -> int:
        return len(self.items)

    def __getitem__(self, i: int) -> dict[str, np.ndarray]:
        w, a = self.items[i]
        p, g, k = self.windows[w]
        L, N = p.shape[:2]
        if self.kind == "vifi":
            obs = g[: self.t_obs][np.isfinite(g[: self.t_obs]).all(-1)]
            origin = obs.mean(axis=0) if len(obs) else np.zeros(2)
        else:
            origin = np.zeros(2)  # the robot (camera) frame, as simgen's camera origin
        vis, gu = p / self.px, (g - origin) / GPS_SCALE
        others = [j for j in range(N) if j != a]

        def group(cols: list[int]) -> dict[str, np.ndarray]:
            v, s = vis[:, cols].swapaxes(0, 1), gu[:, cols].swapaxes(0, 1)
            v_ok, s_ok = np.isfinite(v).all(-1), np.isfinite(s).all(-1)
            return {
                "vis": np.where(v_ok[..., None], v, 0).astype(np.float32),
                "vis_ok": v_ok,
                "gps": np.where(s_ok[..., None], s, 0).astype(np.float32),
                "gps_ok": s_ok,
            }

        ins, outs = group(others), group([a])
        item = {f"in_{k2}": v for k2, v in ins.items()}
        item.update({f"out_{k2}": v for k2, v in outs.items()})
        item["out_pos"] = np.zeros((1, L, 2), np.float32)
        item["out_pos_ok"] = np.zeros((1, L), bool)
        item["in_agent"] = np.ones(len(others), bool)
        item["out_agent"] = np.ones(1, bool)
        item["H"] = np.full((L, 3, 3), np.nan, np.float32)
        item["px"] = self.px.copy()
        item["origin"] = origin.astype(np.float64)
        item["m_scale"] = np.array(GPS_SCALE, np.float32)
        item["key"] = np.array([k, a], np.int64)
        return item
