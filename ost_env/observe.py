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
        return _rotate(self.R[:n, None], p - self.o[:n, None]) / self.scale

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
    R = np.empty((len(yaw), 2, 2))
    R[:, 0, 0], R[:, 0, 1], R[:, 1, 0], R[:, 1, 1] = c, s, -s, c
    return R


def _rotate(R: np.ndarray, d: np.ndarray) -> np.ndarray:
    """``R @ d`` over the last axes, ``R`` (..., 2, 2) and ``d`` (..., 2) broadcast (written
    out: a tenth of ``einsum``'s time on these small arrays, and the same sums)."""
    out = np.empty(np.broadcast_shapes(R.shape[:-1], d.shape))
    x, y = d[..., 0], d[..., 1]
    out[..., 0] = R[..., 0, 0] * x + R[..., 0, 1] * y
    out[..., 1] = R[..., 1, 0] * x + R[..., 1, 1] * y
    return out


def _zero_nan(a: np.ndarray) -> np.ndarray:
    """``a`` with NaN as 0 (``np.nan_to_num`` for arrays that hold no infinity, faster)."""
    return np.where(np.isnan(a), 0.0, a)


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
    One pass over the window's arrays: every sensor-frame point (both groups' fixes, the
    targets' exact positions, the camera) goes through one transform.
    """
    To = cfg.t_obs
    W, H = w.image_size
    ego = w.ego_pose
    ground = ego[:, [0, 1, 3]].astype(np.float64, copy=False)
    moving = bool((ground.max(axis=0) - ground.min(axis=0)).max() > 1e-9)
    noisy = odometry(ground, 1.0 / w.fps, cfg.odometry_noise, rng) if moving else ground
    frame = sensor_frame(resolve_frame(cfg, moving), noisy, w.norm.origin, cfg.gps_scale)
    ins, outs = w.in_sight, w.out_of_sight
    A, B = len(ins.mask), len(outs.mask)
    px2, px4 = np.array([W, H], float), np.array([W, H, W, H], float)
    # sensor-frame points: in-sight fixes, out-of-sight fixes, targets' exact xy, the camera
    pts = np.concatenate([ins.gps, outs.gps, outs.pos[..., :2], ego[:, None, :2]], axis=1)
    sensor = frame.apply(_zero_nan(pts))

    obs: dict[str, np.ndarray] = {}
    vis = ins.visible[:To] & ins.mask[None] & np.isfinite(ins.center2d[:To]).all(-1)
    box_ok = vis & np.isfinite(ins.box2d[:To]).all(-1)
    obs["in_center"] = np.where(vis[..., None], ins.center2d[:To] / px2, 0.0)
    obs["in_box"] = np.where(box_ok[..., None], ins.box2d[:To] / px4, 0.0)
    obs["in_visible"] = vis
    for key, group, sl in (("in", ins, slice(0, A)), ("out", outs, slice(A, A + B))):
        valid = group.gps_valid[:To] & group.present[:To] & group.mask[None]
        valid &= np.isfinite(group.gps[:To]).all(-1)
        obs[f"{key}_gps"] = np.where(valid[..., None], sensor[:To, sl], 0.0)
        obs[f"{key}_gps_valid"] = valid
        obs[f"{key}_mask"] = group.mask
        obs[f"{key}_type"] = type_codes(group.agent_type)
    rel = _rotate(_rot(noisy[:1, 2]), noisy[:To, :2] - noisy[0, :2])
    obs["ego_motion"] = np.concatenate(
        [rel / cfg.gps_scale, _wrap(noisy[:To, 2:] - noisy[0, 2])], axis=1
    )
    camera = frame.camera(w.P, w.image_size)
    camera_pose = np.concatenate(
        [
            sensor[:, -1],
            ego[:, 2:3] / cfg.gps_scale,
            _wrap(ego[:, 3:4] - frame.yaw[:, None]),
            ego[:, 4:6],
        ],
        axis=1,
    )
    if cfg.expose_camera:
        obs["camera"] = camera
        obs["camera_pose"] = camera_pose
    out = {}
    for key, (shape, lo, hi, dtype) in shapes(cfg).items():
        a = obs[key]
        if a.dtype.kind == "f":
            a = a.clip(lo, hi)  # masks (bool) and type codes lie within their bounds
        a = a.astype(dtype)
        out[key] = a.reshape(-1) if cfg.flat_obs else a.reshape(shape)

    valid = (outs.visual_valid & outs.mask[None] & np.isfinite(outs.center2d).all(-1)).T
    exact = sensor[:, A + B : A + 2 * B]
    truth = {
        "scene_id": int(w.scene_id),
        "t0": int(w.t0),
        "image_size": (int(W), int(H)),
        "truth_center2d": np.where(valid[..., None], np.swapaxes(outs.center2d, 0, 1), 0.0),
        "truth_valid": valid,
        "truth_pos": _zero_nan(np.swapaxes(outs.pos, 0, 1)),
        "truth_sensor": np.where(outs.present.T[..., None], np.swapaxes(exact, 0, 1), 0.0),
        "truth_P": w.P.copy(),
        "truth_camera": camera,
        "truth_camera_pose": camera_pose,
        "truth_ego_pose": ego.copy(),
    }
    return out, truth
