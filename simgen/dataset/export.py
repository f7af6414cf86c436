"""A dataset's windows in the layouts the public OST code reads (``ost-pkl``, ``jrdb-pkl``).

* ``ost-pkl`` (Vi-Fi's ``vifi_data.pkl``): a dict of window lists, keys ``video`` (the scene,
  ``"scene<ID>"``), ``timestamp`` (the frames' times, s), ``bbx`` ``[L, N, 4]`` boxes
  ``[left, top, height, width]`` pixels (-1 where the agent is not in sight), ``imu``
  ``[L, N, 19]`` and ``nearst_gps`` / ``interl_gps`` ``[L, N, 2]``, fixes in metres about
  the camera's position at the window's first frame. Where the dataset stores the low-rate
  variants (``--preset vifi``, any ``lowrate`` noise), ``nearst_gps`` is the stored
  ``gps_nearest_{x,y}`` and ``interl_gps`` the stored ``gps_interp_{x,y}``; else both are
  the ``gps`` fix. Where it stores an IMU, ``imu`` is the 19 ``imu_*`` columns in the order
  the public OST loader concatenates them (GRAV, LINEAR, Quaternion, MAG, GYRO, ACCEL:
  :data:`simgen.noise.imu.OST_ORDER`); else zeros. A fix or IMU sample whose ``*_valid`` is
  False holds the last valid one (the first valid one before any; 0 with none).
* ``jrdb-pkl`` (JRDB's ``jrdb.pkl``): a tuple ``(boxes_2d, centres_3d)`` of window lists,
  ``[L, N, 4]`` boxes ``[left, top, width, height]`` pixels (-1 where not in sight) and
  ``[L, N, 3]`` the noisy centre (x, y) and the exact height, metres about the camera: the
  stored ``lidar_{x,y}`` where the dataset has a lidar draw (``--preset jrdb``), else the
  ``gps`` fix.
  Windows of a panorama (``simgen.panorama.panorama_view``, what ``python -m simgen.export``
  uses for datasets with one, as ``--preset jrdb`` makes) are in panorama pixels (3760 x
  480; a box across the seam has ``left + width > 3760``, as the panorama's columns say) and
  their centres in the robot's frame at each frame, as JRDB's lidar boxes are (``frame=
  "robot"``): x ahead, y to the left of the camera, z the agent's ground point below the
  camera (``-1.2`` m on flat ground for the 1.2 m rig).

The agents of a window are its in-sight and out-of-sight agents under the ``masked``
protocol that are present at every frame of it, in agent-id order; ``agents`` keeps windows with
at least that many and exports that many (the public loader uses only N = 3), 0 keeps all.
Arrays are float32 torch tensors (``ost-pkl``, as the public file) or numpy (``jrdb-pkl``).
"""

from __future__ import annotations

import os
import pickle
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import numpy as np

from simgen.dataset.files import atomic_write
from simgen.errors import SimgenError
from simgen.noise.imu import IMU_COLUMNS, OST_ORDER

FORMATS = ("ost-pkl", "jrdb-pkl")


def _hold(x: np.ndarray, ok: np.ndarray) -> np.ndarray:
    """``x`` (L, N, 2) with invalid fixes (``ok`` (L, N) False) replaced by the last valid
    one (the first valid one before it), as a nearest-held fix; no valid fix: 0."""
    L = len(x)
    t = np.arange(L)[:, None]
    fwd = np.maximum.accumulate(np.where(ok, t, -1), axis=0)
    bwd = np.minimum.accumulate(np.where(ok, t, L)[::-1], axis=0)[::-1]
    idx = np.clip(np.where(fwd >= 0, fwd, bwd), 0, L - 1)
    out = np.take_along_axis(x, idx[..., None], axis=0)
    return np.where(ok.any(axis=0)[None, :, None], out, 0.0)


def _stored(scene: Any, frames: np.ndarray, ids: np.ndarray) -> dict[str, np.ndarray]:
    """The scene's stored low-rate fixes, lidar centres and IMU (where it has those extra
    columns) of agents ``ids`` over ``frames``: ``nearest`` / ``interp`` / ``lidar`` (L, N, 2)
    m with ``*_valid`` (L, N), and ``imu`` (L, N, 19) in :data:`OST_ORDER` with ``imu_valid``."""
    ex = scene.extras
    col = {str(a): k for k, a in enumerate(scene.agent_id)}
    k = np.array([col[str(a)] for a in ids], dtype=np.intp)
    take = lambda name: ex[name][frames][:, k]  # noqa: E731
    out = {}
    for variant, col in (("nearest", "gps_nearest"), ("interp", "gps_interp"), ("lidar", "lidar")):
        if f"{col}_x" in ex:
            out[variant] = np.stack([take(f"{col}_x"), take(f"{col}_y")], -1)
            out[f"{variant}_valid"] = take(f"{col}_valid").astype(bool)
    if all(c in ex for c in IMU_COLUMNS):
        out["imu"] = np.stack([take(IMU_COLUMNS[i]) for i in OST_ORDER], -1)
        ok = np.isfinite(out["imu"]).all(-1)
        out["imu_valid"] = ok & take("imu_valid").astype(bool) if "imu_valid" in ex else ok
    return out


def _window_arrays(
    w: Any, agents: int, frame: str = "world", scene: Any = None
) -> dict[str, np.ndarray] | None:
    """(L, N, ...) arrays of one window's agents, or None with fewer than ``agents``;
    ``frame`` world: fixes about the camera's first position; robot: in the camera's frame
    at each frame (x ahead, y left). ``scene``: the window's scene, whose stored low-rate
    fixes and IMU give ``nearest``, ``interp`` and ``imu`` where it has them."""
    groups = [(w.in_sight, w.in_sight.n), (w.out_of_sight, w.out_of_sight.n)]
    ids = np.concatenate([g.agent_id[:n] for g, n in groups])
    whole = np.concatenate([g.present[:, :n].all(axis=0) for g, n in groups])
    order = np.argsort(ids.astype(str), kind="stable")
    order = order[whole[order]]  # agents present at every frame (no gaps in the arrays)
    if agents and len(order) < agents:
        return None
    if agents:
        order = order[:agents]

    def cat(name: str) -> np.ndarray:
        return np.concatenate([getattr(g, name)[:, :n] for g, n in groups], axis=1)[:, order]

    seen = cat("visible") & cat("visual_valid")
    box = cat("box2d")
    seen &= np.isfinite(box).all(-1)
    x1, y1, x2, y2 = (box[..., k] for k in range(4))
    if frame == "robot":
        ego = w.ego_pose[:, None]  # (L, 1, 6)
        c, s = np.cos(ego[..., 3]), np.sin(ego[..., 3])

        def local(xy: np.ndarray, ok: np.ndarray) -> np.ndarray:
            d = _hold(xy, ok) - ego[..., :2]
            return np.stack([c * d[..., 0] + s * d[..., 1], c * d[..., 1] - s * d[..., 0]], -1)

        z = cat("pos")[..., 2:] - ego[..., 2:3]
    else:
        origin = np.array([*w.ego_pose[0, :2], 0.0])
        local = lambda xy, ok: _hold(xy - origin[:2], ok)  # noqa: E731
        z = cat("pos")[..., 2:] - origin[2]
    gps = local(cat("gps"), cat("gps_valid"))
    fill = lambda a: np.where(seen[..., None], a, -1.0).astype(np.float32)  # noqa: E731
    out = {
        "ltrb_hw": fill(np.stack([x1, y1, y2 - y1, x2 - x1], -1)),
        "ltwh": fill(np.stack([x1, y1, x2 - x1, y2 - y1], -1)),
        "gps": gps.astype(np.float32),
        "centre": np.concatenate([gps, z], -1).astype(np.float32),
    }
    if scene is not None:
        st = _stored(scene, w.frames, ids[order])
        for variant in ("nearest", "interp", "lidar"):
            if variant in st:
                out[variant] = local(st[variant], st[f"{variant}_valid"]).astype(np.float32)
        if "imu" in st:
            out["imu"] = _hold(st["imu"], st["imu_valid"]).astype(np.float32)
        if "lidar" in out:  # JRDB's 3D centres are lidar boxes: the stored lidar_* draw
            out["centre"] = np.concatenate([out["lidar"], z.astype(np.float32)], -1)
    return out


def export(
    windows: Iterable[Any],
    fmt: str,
    out: str | os.PathLike,
    agents: int = 3,
    frame: str = "world",
    scene_of: Callable[[int], Any] | None = None,
) -> int:
    """Write ``windows`` (:class:`~simgen.window_cut.Window`, masked protocol) to ``out`` in
    layout ``fmt``, positions in ``frame`` (world or robot, see :func:`_window_arrays`);
    ``scene_of(scene_id)`` gives a window's :class:`~simgen.scene.Scene`, whose stored
    low-rate fixes and IMU ``ost-pkl`` writes and whose lidar centres ``jrdb-pkl`` writes
    (None: the ``gps`` fix, and zeros for the IMU). Returns the
    number written. (The window index is the caller's, so that this package does not
    import it: :mod:`simgen.export` builds it.)"""
    if fmt not in FORMATS:
        raise SimgenError(f"unknown export format {fmt!r}; use one of: {', '.join(FORMATS)}")
    if agents < 0:
        raise SimgenError(f"--agents must be >= 0, got {agents}")
    rows = []
    for w in windows:
        scene = scene_of(w.scene_id) if scene_of is not None else None
        arrs = _window_arrays(w, agents, frame, scene)
        if arrs is not None:
            rows.append((w, arrs))
    if not rows:
        raise SimgenError(
            f"no window has {agents} or more agents present at every frame; pass --agents 0, "
            "shorter windows or a larger dataset"
        )
    if fmt == "ost-pkl":
        try:
            import torch  # the public pickle holds torch tensors; only this format needs torch
        except ImportError:
            raise SimgenError(
                "--format ost-pkl writes torch tensors, as the public file does, and torch is "
                "not installed; run `make install` (or pip install torch==2.13.0), or use --format jrdb-pkl"
            ) from None

        t = torch.from_numpy
        zeros = lambda a: torch.zeros((*a["gps"].shape[:2], 19))  # noqa: E731
        blob: Any = {
            "video": [f"scene{w.scene_id}" for w, _ in rows],
            "timestamp": [w.time.tolist() for w, _ in rows],
            "bbx": [t(a["ltrb_hw"]) for _, a in rows],
            "imu": [t(a["imu"]) if "imu" in a else zeros(a) for _, a in rows],
            "nearst_gps": [t(a.get("nearest", a["gps"]).copy()) for _, a in rows],
            "interl_gps": [t(a.get("interp", a["gps"]).copy()) for _, a in rows],
        }
    else:
        blob = ([a["ltwh"] for _, a in rows], [a["centre"] for _, a in rows])
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(out, lambda tmp: _dump(blob, tmp))
    return len(rows)


def _dump(blob: Any, path: Path) -> None:
    with open(path, "wb") as f:
        pickle.dump(blob, f, protocol=pickle.HIGHEST_PROTOCOL)
