"""Camera rigs: several pinhole cameras on one mount, and the labels of a scene's extra views.

A rig is a list of pinhole cameras that share the mount's centre and differ in their yaw
about the mount's vertical axis (JRDB's ring of five 752 x 480 cameras, 72 degrees apart).
Camera 0 is the scene's own camera: its ``K``, ``extrinsic``, ``P`` and labels are the
contract columns (``u``, ``v``, ``x1`` .. ``visible``). Camera ``k >= 1`` has the same
labels as extra columns with the prefix ``rig{k}_`` (tracks: ``rig{k}_u``, ``rig{k}_v``,
``rig{k}_x1`` .. ``rig{k}_y2``, ``rig{k}_depth``, ``rig{k}_in_fov``, ``rig{k}_occlusion``,
``rig{k}_visible``; frames: ``rig{k}_extrinsic``, ``rig{k}_P``, 12 floats row-major), made
by the same pinhole functions as camera 0, so ``rig{k}_P @ [x, y, z, 1]`` gives
``(u w, v w, w)`` exactly as ``P`` does. Its pose is the scene's ``ego_pose`` with ``yaw``
increased by the camera's yaw offset (counter-clockwise, radians).

A panorama (:mod:`simgen.panorama`) adds the ``pano_*`` columns. The scenes table's extra
column ``cameras`` (JSON text) describes both: each rig camera's ``K``, image size and yaw
offset, and the panorama's formula numbers.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from simgen import camera as cam
from simgen import grid
from simgen import panorama as pano_mod
from simgen.errors import SimgenError
from simgen.visibility import BuildingIndex, occlusion


@dataclass(frozen=True)
class RigCamera:
    """One camera of a rig: intrinsics and its yaw offset from camera 0 (radians, CCW)."""

    intrinsics: cam.Intrinsics
    yaw: float = 0.0


# JRDB-like ring: five 752 x 480 cameras 72 degrees apart (the OST paper: "each individual
# camera covers only a 72-degree field of view"); intrinsics: camera.INTRINSICS_PRESETS.
JRDB_CAMERA = cam.INTRINSICS_PRESETS["jrdb-752"]
RIG_PRESETS: dict[str, tuple[RigCamera, ...]] = {
    "jrdb": tuple(RigCamera(JRDB_CAMERA, float(np.radians(72.0 * k))) for k in (0, 1, 2, -2, -1)),
}


def get_rig(name: str) -> tuple[RigCamera, ...]:
    try:
        return RIG_PRESETS[name]
    except KeyError:
        known = ", ".join(sorted(RIG_PRESETS))
        raise SimgenError(f"unknown camera rig {name!r}; use one of: {known}") from None


def rig_intrinsics_name(name: str) -> str:
    """The intrinsics preset name of rig ``name``'s camera 0."""
    first = get_rig(name)[0].intrinsics
    return next(k for k, v in cam.INTRINSICS_PRESETS.items() if v == first)


def camera_pose(pose: np.ndarray, camera: RigCamera) -> np.ndarray:
    """Poses (T, 6) of a rig camera from camera 0's poses (T, 6)."""
    out = np.array(pose, dtype=np.float64, copy=True)
    out[:, 3] += camera.yaw
    return out


@dataclass
class Rows:
    """The present rows of a scene being built: flat grid index, frame, agent column, state."""

    flat: np.ndarray  # (R,) index into the (T, N) grid
    t: np.ndarray  # (R,) frame
    shape: tuple[int, int]  # (T, N)
    pos: np.ndarray  # (R, 3)
    heading: np.ndarray  # (R,)
    size: np.ndarray  # (R, 3)


def _grids(rows: Rows, prefix: str, center, box, depth, fov) -> dict:
    T, N = rows.shape
    out = {f"{prefix}u": center[:, 0], f"{prefix}v": center[:, 1]}
    out.update({f"{prefix}{k}": box[:, j] for j, k in enumerate(("x1", "y1", "x2", "y2"))})
    g = {k: grid.scatter(rows.flat, (T, N), v) for k, v in out.items()}
    g["box2d"] = grid.scatter(rows.flat, (T, N, 4), box)
    g["depth"] = grid.scatter(rows.flat, (T, N), depth)
    g["fov"] = grid.scatter(rows.flat, (T, N), fov, fill=False)
    return g


def _finish(g: dict, prefix: str, range_name: str, occ: np.ndarray, cand, lim) -> dict:
    max_occ = lim[2]
    with np.errstate(invalid="ignore"):
        visible = cand & (occ <= max_occ)
    out = {k: v for k, v in g.items() if k.startswith(prefix)}
    out[f"{prefix}{range_name}"] = g["depth"]
    out[f"{prefix}in_fov"] = g["fov"]
    out[f"{prefix}occlusion"] = occ.astype(np.float32)
    out[f"{prefix}visible"] = visible
    return out


def label_rig_camera(
    k: int,
    camera: RigCamera,
    pose: np.ndarray,
    rows: Rows,
    lim: tuple[float, float, float],
    buildings: BuildingIndex | None,
) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """Camera ``k``'s track columns ((T, N) grids) and frame columns ((T, 12)); ``lim`` is
    (near, far, max_occlusion)."""
    intr = camera.intrinsics
    ext = cam.extrinsics(camera_pose(pose, camera))
    P = cam.projection_matrices(intr.K, ext)
    c2, b, d = cam.project_box_rows(P.take(rows.t, axis=0), rows.pos, rows.heading, rows.size)
    W, H = intr.width, intr.height
    near, far, _ = lim
    with np.errstate(invalid="ignore"):
        front = d > near
        fov = front & cam.in_image(c2, W, H)
        box_ok = front & np.isfinite(b).all(axis=1)
        overlap = box_ok & (b[:, 2] > 0) & (b[:, 0] < W) & (b[:, 3] > 0) & (b[:, 1] < H)
    prefix = f"rig{k}_"
    g = _grids(rows, prefix, c2, b, d, fov)
    T, N = rows.shape
    cand = grid.scatter(rows.flat, (T, N), fov & box_ok & (d <= far), fill=False)
    overlaps = grid.scatter(rows.flat, (T, N), overlap, fill=False)
    occ = occlusion(g["box2d"], g["depth"], cand, overlaps, intr.K, ext, buildings)
    frames = {f"{prefix}extrinsic": ext.reshape(T, 12), f"{prefix}P": P.reshape(T, 12)}
    return _finish(g, prefix, "depth", occ, cand, lim), frames


def label_panorama(
    pano: pano_mod.Panorama,
    extrinsic: np.ndarray,
    rows: Rows,
    lim: tuple[float, float, float],
    buildings: BuildingIndex | None,
) -> dict[str, np.ndarray]:
    """The ``pano_*`` track columns ((T, N) grids) of a scene with camera-0 extrinsics (T, 3, 4)."""
    c2, b, rho = pano_mod.project_box_rows(
        pano, extrinsic.take(rows.t, axis=0), rows.pos, rows.heading, rows.size
    )
    near, far, _ = lim
    with np.errstate(invalid="ignore"):
        front = rho > near
        fov = front & (c2[:, 1] >= 0) & (c2[:, 1] < pano.height)
        box_ok = front & np.isfinite(b).all(axis=1)
        overlap = box_ok & (b[:, 3] > 0) & (b[:, 1] < pano.height)
    g = _grids(rows, "pano_", c2, b, rho, fov)
    T, N = rows.shape
    cand = grid.scatter(rows.flat, (T, N), fov & box_ok & (rho <= far), fill=False)
    overlaps = grid.scatter(rows.flat, (T, N), overlap, fill=False)
    occ = pano_mod.occlusion(pano, g["box2d"], g["depth"], cand, overlaps, extrinsic, buildings)
    return _finish(g, "pano_", "range", occ, cand, lim)


def label_views(
    rig: tuple[RigCamera, ...],
    pano: pano_mod.Panorama | None,
    pose: np.ndarray,
    extrinsic: np.ndarray,
    rows: Rows,
    lim: tuple[float, float, float],
    buildings: BuildingIndex | None,
) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray], dict[str, Any]]:
    """Track extras, frame extras and the ``cameras`` description of a scene's extra views:
    rig cameras 1.. and the panorama (camera 0 is the scene's own, labelled by the caller)."""
    tracks: dict[str, np.ndarray] = {}
    frames: dict[str, np.ndarray] = {}
    desc: dict[str, Any] = {}
    if rig:
        desc["rig"] = [
            {
                "K": c.intrinsics.K.ravel().tolist(),
                "width": c.intrinsics.width,
                "height": c.intrinsics.height,
                "yaw": c.yaw,
            }
            for c in rig
        ]
        for k, camera in enumerate(rig[1:], start=1):
            t, f = label_rig_camera(k, camera, pose, rows, lim, buildings)
            tracks.update(t)
            frames.update(f)
    if pano is not None:
        desc["panorama"] = pano.describe()
        tracks.update(label_panorama(pano, extrinsic, rows, lim, buildings))
    return tracks, frames, desc
