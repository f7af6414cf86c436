"""A :class:`simgen.Window` -> the observation dict and the exact ground truth for ``info``.

The sensor frame (``sensor_frame``) decides where the noisy fixes are expressed, from the
ego's *noisy* pose (its odometry: a random walk of ``odometry_noise`` m/sqrt(s) in x and y
and a tenth of it in rad/sqrt(s) in yaw, starting at zero at the window's first frame; a
camera that does not move gets none):

* ``ego``: each frame's fixes in that frame's ego frame (x forward along the camera's yaw,
  y to its left), as JRDB's robot-frame centres; the camera mapping is then constant over
  the window (up to the odometry noise);
* ``window``: relative to the ego pose at the window's first frame;
* ``world``: the world frame, shifted to the camera's position at the last observed frame.

All are divided by ``gps_scale``. ``camera`` (with ``expose_camera``, and always in
``info``) is the exact map from that frame's coordinates to normalised pixels, so applying
it to the exact positions in the same frame gives back the exact ``center2d`` / (W, H).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ost_env.config import EnvConfig
from ost_env.spaces import shapes, type_codes
from simgen.window_cut import Window


@dataclass(frozen=True)
class SensorFrame:
    """Per-frame 2-D transforms ``s = R[t] @ (p - o[t]) / scale`` (p world metres, s units)."""

    R: np.ndarray  # (L, 2, 2)
    o: np.ndarray  # (L, 2) metres
    yaw: np.ndarray  # (L,) the frame's x axis, radians from world +x
    scale: float

    def apply(self, p: np.ndarray) -> np.ndarray:
        """World points (n, S, 2) metres at the window's first n frames -> (n, S, 2) units."""
        n = len(p)
        return np.einsum("tij,tsj->tsi", self.R[:n], p - self.o[:n, None]) / self.scale

    def camera(self, P: np.ndarray, image_size: tuple[int, int]) -> np.ndarray:
        """(L, 3, 4) maps of sensor points (x, y, z, 1) units to (u/W, v/H, 1) * w, scaled so
        that ``w`` is the depth in units."""
        L = len(P)
        S = np.zeros((L, 4, 4))
        S[:, :2, :2] = self.scale * np.transpose(self.R, (0, 2, 1))
        S[:, :2, 3] = self.o
        S[:, 2, 2] = self.scale
        S[:, 3, 3] = 1.0
        W, H = image_size
        C = np.diag([1.0 / W, 1.0 / H, 1.0]) @ P @ S
        return C / np.linalg.norm(C[:, 2, :3], axis=1)[:, None, None]


def _rot(yaw: np.ndarray) -> np.ndarray:
    """(L,) -> (L, 2, 2) rotations by ``-yaw`` (world -> a frame whose x axis is at ``yaw``)."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.stack([np.stack([c, s], -1), np.stack([-s, c], -1)], -2)


def resolve_frame(cfg: EnvConfig, moving: bool) -> str:
    if cfg.sensor_frame != "auto":
        return cfg.sensor_frame
    return "ego" if moving else "world"


def sensor_frame(
    mode: str, pose: np.ndarray, origin: tuple[float, float], scale: float
) -> SensorFrame:
    """The transforms of ``mode`` for ground poses (L, 3) = x, y, yaw."""
    L = len(pose)
    if mode == "world":
        yaw = np.zeros(L)
        o = np.repeat(np.asarray(origin, dtype=np.float64)[None], L, axis=0)
    elif mode == "window":
        yaw = np.full(L, pose[0, 2])
        o = np.repeat(pose[:1, :2], L, axis=0)
    else:  # ego
        yaw, o = pose[:, 2].copy(), pose[:, :2].copy()
    return SensorFrame(_rot(yaw), o, yaw, float(scale))


def odometry(pose: np.ndarray, dt: float, sigma: float, rng: np.random.Generator) -> np.ndarray:
    """Noisy ground poses (L, 3): ``pose`` plus a random walk that is zero at frame 0."""
    steps = rng.normal(size=(len(pose), 3)) * sigma * np.sqrt(dt)
    steps[:, 2] *= 0.1
    steps[0] = 0.0
    return pose + np.cumsum(steps, axis=0)


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2 * np.pi) - np.pi


def encode(
    w: Window, cfg: EnvConfig, rng: np.random.Generator
) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """The observation of window ``w`` and its exact ground truth (``info``'s ``truth_*``).

    Draws the odometry noise from ``rng`` (only when the camera moves over the window).
    """
    To = cfg.t_obs
    W, H = w.image_size
    ground = w.ego_pose[:, [0, 1, 3]].astype(np.float64)
    moving = bool(np.ptp(ground, axis=0).max() > 1e-9)
    noisy = odometry(ground, 1.0 / w.fps, cfg.odometry_noise, rng) if moving else ground
    frame = sensor_frame(resolve_frame(cfg, moving), noisy, w.norm.origin, cfg.gps_scale)
    ins, outs = w.in_sight, w.out_of_sight
    px2, px4 = np.array([W, H], float), np.array([W, H, W, H], float)

    obs: dict[str, np.ndarray] = {}
    vis = ins.visible[:To] & ins.mask[None] & np.isfinite(ins.center2d[:To]).all(-1)
    box_ok = vis & np.isfinite(ins.box2d[:To]).all(-1)
    obs["in_center"] = np.where(vis[..., None], ins.center2d[:To] / px2, 0.0)
    obs["in_box"] = np.where(box_ok[..., None], ins.box2d[:To] / px4, 0.0)
    obs["in_visible"] = vis
    for key, group in (("in", ins), ("out", outs)):
        valid = group.gps_valid[:To] & group.present[:To] & group.mask[None]
        valid &= np.isfinite(group.gps[:To]).all(-1)
        s = frame.apply(np.nan_to_num(group.gps[:To]))
        obs[f"{key}_gps"] = np.where(valid[..., None], s[:To], 0.0)
        obs[f"{key}_gps_valid"] = valid
        obs[f"{key}_mask"] = group.mask
        obs[f"{key}_type"] = type_codes(group.agent_type)
    rel = np.einsum("ij,tj->ti", _rot(noisy[:1, 2])[0], noisy[:To, :2] - noisy[0, :2])
    obs["ego_motion"] = np.concatenate(
        [rel / cfg.gps_scale, _wrap(noisy[:To, 2:] - noisy[0, 2])], axis=1
    )
    camera = frame.camera(w.P, w.image_size)
    cam_xy = frame.apply(w.ego_pose[:, None, :2])[:, 0]
    camera_pose = np.concatenate(
        [
            cam_xy,
            w.ego_pose[:, 2:3] / cfg.gps_scale,
            _wrap(w.ego_pose[:, 3:4] - frame.yaw[:, None]),
            w.ego_pose[:, 4:6],
        ],
        axis=1,
    )
    if cfg.expose_camera:
        obs["camera"] = camera
        obs["camera_pose"] = camera_pose
    out = {}
    for key, (shape, lo, hi, dtype) in shapes(cfg).items():
        a = np.clip(np.asarray(obs[key], dtype=np.float64), lo, hi).astype(dtype)
        out[key] = a.reshape(-1) if cfg.flat_obs else a.reshape(shape)

    valid = (outs.visual_valid & outs.mask[None] & np.isfinite(outs.center2d).all(-1)).T
    exact = frame.apply(np.nan_to_num(outs.pos[..., :2]))
    truth = {
        "scene_id": int(w.scene_id),
        "t0": int(w.t0),
        "image_size": (int(W), int(H)),
        "truth_center2d": np.where(valid[..., None], np.swapaxes(outs.center2d, 0, 1), 0.0),
        "truth_valid": valid,
        "truth_pos": np.nan_to_num(np.swapaxes(outs.pos, 0, 1)),
        "truth_sensor": np.where(outs.present.T[..., None], np.swapaxes(exact, 0, 1), 0.0),
        "truth_P": w.P.copy(),
        "truth_camera": camera,
        "truth_camera_pose": camera_pose,
        "truth_ego_pose": w.ego_pose.copy(),
    }
    return out, truth
