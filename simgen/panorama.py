"""A cylindrical 360-degree panorama camera (JRDB's stitched 3760 x 480 image).

The panorama shares the scene's camera: its centre is the camera centre and its frame is the
camera frame of the stored ``extrinsic`` (OpenCV's: x right, y down, z forward; for a rig,
the front camera's). For a world point ``p`` (metres), with ``E`` the frame's extrinsic (3, 4):

    (x, y, z) = E @ [p, 1]                   camera-frame coordinates
    rho  = sqrt(x^2 + z^2)                   horizontal range (``pano_range``), metres
    phi  = atan2(-x, z)                      azimuth, radians: 0 ahead, + to the left
    u    = (cx - fu * phi) mod W             pixels, wrapped into [0, W)
    v    = cy + fv * y / rho                 pixels

with ``fu = W / (2 pi)`` pixels per radian and ``cx = W / 2``, so the column straight ahead
is ``u = W / 2``, the left side ``W / 4``, the right side ``3 W / 4``, and straight behind
(``phi = +-pi``) the **seam** at ``u = 0`` (= ``W``). ``v = cy`` is the camera's horizon
(the image's middle row by default) and ``fv`` is the cylinder's radius in pixels
(``fv = fu``, square pixels on the cylinder, by default: 43.7 degrees of vertical field for
480 rows of a 3760-pixel panorama). The projection is undefined on the vertical axis
(``rho = 0``), where ``u, v`` are NaN.

Boxes: the 8 corners of an agent's 3D box are projected; a corner's column is taken on the
side of the seam of the agent's reference point (its azimuth unwrapped about the
reference point's), so ``x2 - x1`` is always the box's true width in pixels. The stored box
is normalised so that ``0 <= x1 < W``: **where a box crosses the seam, ``x2 > W``** and its
part past ``W`` wraps onto the left edge (columns ``[0, x2 - W]``). ``y1, y2`` are the
corners' extremes. Boxes are NaN unless every corner has ``rho > 0`` and the corners span
less than half a turn (the camera is outside the box). Under a cylindrical projection a
box's straight edges are curves; like the pinhole's, the stored box bounds the 8 corners
(for a wide object seen close, the middle of an edge bulges up to ``fv * h * (1 / rho_min -
1 / rho_corner)`` pixels past them; for a pedestrian at 2 m, under 3 px).

Visibility, as for the pinhole with ``rho`` in place of the depth: ``pano_in_fov`` where
``rho > near`` and ``0 <= v < H`` (every column is in the image); ``pano_visible`` where in
the field of view, the box is finite, ``rho <= far`` and ``pano_occlusion <= max_occlusion``
(:func:`occlusion`: the 3 x 3 box samples hidden by nearer agents' boxes, across the seam
too, or by buildings on the horizontal ray from the centre).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from simgen import camera as cam
from simgen.errors import SimgenError
from simgen.scene import Scene
from simgen.visibility import BuildingIndex, box_samples, mark_hidden, nearer_pairs


@dataclass(frozen=True)
class Panorama:
    """A cylindrical panorama of ``width`` x ``height`` pixels; ``fv`` and ``cy`` in pixels
    (None: ``fv = width / 2 pi``, ``cy = height / 2``)."""

    width: int = 3760
    height: int = 480
    fv: float | None = None
    cy: float | None = None

    @property
    def fu(self) -> float:
        """Pixels per radian of azimuth."""
        return self.width / (2.0 * np.pi)

    @property
    def cx(self) -> float:
        return self.width / 2.0

    @property
    def f_v(self) -> float:
        return self.fu if self.fv is None else float(self.fv)

    @property
    def c_y(self) -> float:
        return self.height / 2.0 if self.cy is None else float(self.cy)

    def validate(self) -> Panorama:
        if self.width < 2 or self.height < 2:
            raise SimgenError(
                f"a panorama needs at least 2 x 2 pixels, got {self.width} x {self.height}"
            )
        if self.f_v <= 0:
            raise SimgenError(f"panorama fv must be > 0 pixels, got {self.fv}")
        return self

    def describe(self) -> dict[str, float]:
        """The numbers of the formula (the scenes table's ``cameras`` JSON keeps them)."""
        return {
            "width": self.width,
            "height": self.height,
            "fu": self.fu,
            "fv": self.f_v,
            "cx": self.cx,
            "cy": self.c_y,
        }


PANORAMA_PRESETS: dict[str, Panorama] = {"jrdb": Panorama(3760, 480)}


def get_panorama(name: str) -> Panorama:
    try:
        return PANORAMA_PRESETS[name]
    except KeyError:
        known = ", ".join(sorted(PANORAMA_PRESETS))
        raise SimgenError(f"unknown panorama {name!r}; use one of: {known}") from None


def _camera_frame(E: np.ndarray, pts: np.ndarray) -> tuple[np.ndarray, ...]:
    """Camera-frame x, y, z of points (M, k, 3) with per-row extrinsics E (M, 3, 4)."""
    x, y, z = pts[..., 0], pts[..., 1], pts[..., 2]
    return tuple(
        E[:, i, 0, None] * x + E[:, i, 1, None] * y + E[:, i, 2, None] * z + E[:, i, 3, None]
        for i in range(3)
    )


def _wrap(u: np.ndarray, W: int) -> np.ndarray:
    u = np.mod(u, W)
    return np.where(u >= W, u - W, u)  # mod can round up to W itself


def project_points(
    pano: Panorama, E: np.ndarray, points: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Panorama pixels of points: E (M, 3, 4), points (M, k, 3) -> uv (M, k, 2), rho (M, k)."""
    x, y, z = _camera_frame(E, points)
    rho = np.hypot(x, z)
    with np.errstate(invalid="ignore", divide="ignore"):
        u = _wrap(pano.cx - pano.fu * np.arctan2(-x, z), pano.width)
        v = pano.c_y + pano.f_v * y / rho
    uv = np.stack([u, v], axis=-1)
    uv[rho <= 0] = np.nan
    return uv, rho


def _points_rows_last(pos: np.ndarray, heading: np.ndarray, size: np.ndarray) -> np.ndarray:
    """(3, 9, M) x, y, z of each row's reference point and its 8 box corners in the order of
    :func:`simgen.camera.box_corners` (the same arithmetic, so the same values), rows last."""
    M = len(pos)
    c, s = np.cos(heading), np.sin(heading)
    signs = cam._GROUND_SIGNS  # (4, 2)
    dl = signs[:, 0, None] * (0.5 * size[:, 0])  # (4, M)
    dw = signs[:, 1, None] * (0.5 * size[:, 1])
    out = np.empty((3, 9, M))
    out[:, 0] = pos.T
    out[0, 1:5] = pos[:, 0] + dl * c - dw * s
    out[1, 1:5] = pos[:, 1] + dl * s + dw * c
    out[0, 5:], out[1, 5:] = out[0, 1:5], out[1, 1:5]
    out[2, 1:5] = pos[:, 2]
    out[2, 5:] = pos[:, 2] + size[:, 2]
    return out


def project_box_rows(
    pano: Panorama, E: np.ndarray, pos: np.ndarray, heading: np.ndarray, size: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One agent state per row: E (M, 3, 4), pos (M, 3), heading (M,), size (M, 3) ->
    ``center2d`` (M, 2), ``box2d`` (M, 4) x1, y1, x2, y2 (the seam rule above) and ``rho`` (M,)."""
    # Rows last, (9, M): numpy reduces a short trailing axis row by row, leading ones at once.
    P = _points_rows_last(pos, heading, size)  # (3, 9, M): coordinate, point, row
    Q = np.ascontiguousarray(E.transpose(1, 2, 0))  # (3, 4, M)
    x, y, z = (Q[i, 0] * P[0] + Q[i, 1] * P[1] + Q[i, 2] * P[2] + Q[i, 3] for i in range(3))
    rho = np.hypot(x, z)
    phi = np.arctan2(-x, z)
    ok = (rho > 0).all(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        u0 = _wrap(pano.cx - pano.fu * phi[0], pano.width)
        v = pano.c_y + pano.f_v * y / rho
        d = np.mod(phi[1:] - phi[:1] + np.pi, 2 * np.pi) - np.pi  # (8, M) about the ref
        uc = u0 - pano.fu * d
        x1, x2 = uc.min(axis=0), uc.max(axis=0)
        ok &= (d.max(axis=0) - d.min(axis=0)) < np.pi
        shift = np.where(x1 < 0, pano.width, 0.0)
    center = np.stack([u0, v[0]], axis=-1)
    center[rho[0] <= 0] = np.nan
    box = np.stack([x1 + shift, v[1:].min(axis=0), x2 + shift, v[1:].max(axis=0)], axis=-1)
    box[~ok] = np.nan
    return center, box, rho[0].copy()


def occlusion(
    pano: Panorama,
    box2d: np.ndarray,
    rho: np.ndarray,
    candidates: np.ndarray,
    occluders: np.ndarray,
    extrinsic: np.ndarray,
    buildings: BuildingIndex | None,
) -> np.ndarray:
    """Occlusion fraction (T, N) in [0, 1] for ``candidates`` (T, N) bool, NaN elsewhere,
    as :func:`simgen.visibility.occlusion` with columns compared across the seam.

    Args:
        box2d: (T, N, 4) panorama boxes (x2 may exceed W); rho: (T, N) ranges, metres;
        occluders: (T, N) bool, agents whose boxes can hide others; extrinsic: (T, 3, 4).
    """
    T, N = rho.shape
    W = pano.width
    occ = np.full((T, N), np.nan)
    flat = np.flatnonzero(candidates)
    M = len(flat)
    if M == 0:
        return occ
    ti, ai, d, su, sv = box_samples(box2d, rho, flat, N)  # su: unwrapped columns
    hidden = np.zeros((3, 3, M), dtype=bool)
    m, ob, _ = nearer_pairs(flat, sv, box2d, rho, occluders)
    with np.errstate(invalid="ignore"):
        # Columns, first for the box: its left sample's offset from the occluder's left
        # edge, modulo W, within the occluder's width, or its samples wrapping round to it
        # (1 px looser than the samples' test, so no pair that shares a sample is dropped).
        lo = np.mod(su[0, m] - ob[0], W)
        keep = (lo <= ob[2] - ob[0] + 1.0) | (lo + (su[2, m] - su[0, m]) >= W - 1.0)
        m, ob = m[keep], ob[:, keep]
        # a sample column is inside a box that may cross the seam: its offset from the
        # box's left edge, taken modulo W, is at most the box's width
        s_u, s_v = su[:, m], sv[:, m]
        in_u = np.mod(s_u - ob[0], W) <= (ob[2] - ob[0])  # (3, P)
        in_v = (s_v >= ob[1]) & (s_v <= ob[3])
    mark_hidden(hidden, in_u, in_v, m)
    if buildings is not None and buildings.tree is not None:
        # One horizontal ray per sample column, to the agent's range at that azimuth.
        phi = (pano.cx - su) / pano.fu  # (3, M)
        xc, zc = -d * np.sin(phi), d * np.cos(phi)
        yc = (sv[1] - pano.c_y) * d / pano.f_v
        R = extrinsic[:, :, :3]
        centre = -np.einsum("tji,tj->ti", R, extrinsic[:, :, 3])
        Rm = R.reshape(T, 9).T[:, ti]
        cx, cy = centre[ti, 0], centre[ti, 1]
        end_x = Rm[0] * xc + Rm[3] * yc + Rm[6] * zc + cx
        end_y = Rm[1] * xc + Rm[4] * yc + Rm[7] * zc + cy
        blocked = buildings.blocked_fans(
            np.stack([cx, cy], axis=-1), np.stack([end_x, end_y], axis=-1)
        )
        hidden |= blocked[None]
    occ.reshape(-1)[flat] = hidden.reshape(9, M).sum(axis=0) / 9.0
    return occ


def panorama_view(scene: Scene) -> Scene:
    """The scene seen through its panorama: ``center2d``, ``box2d``, ``depth`` (the range),
    ``in_front``, ``in_fov``, ``occlusion`` and ``visible`` from the ``pano_*`` columns, and
    ``image_size`` the panorama's, so that windows cut from it (``simgen.window_cut``) are in
    panorama pixels. ``K`` and ``P`` are NaN: no 3 x 4 matrix maps points to a cylinder."""
    ex = scene.extras
    if "pano_u" not in ex or "panorama" not in scene.cameras:
        raise SimgenError(
            f"scene {scene.scene_id} has no panorama columns; generate it with --preset jrdb "
            "(or --set camera.panorama=jrdb)"
        )
    d = scene.cameras["panorama"]
    rho = ex["pano_range"]
    with np.errstate(invalid="ignore"):
        in_front = scene.present & (rho > scene.near)
    return dataclasses.replace(
        scene,
        image_size=(int(d["width"]), int(d["height"])),
        K=np.full((3, 3), np.nan),
        P=np.full_like(scene.P, np.nan),
        center2d=np.stack([ex["pano_u"], ex["pano_v"]], axis=-1),
        box2d=np.stack([ex[f"pano_{k}"] for k in ("x1", "y1", "x2", "y2")], axis=-1),
        depth=rho,
        in_front=in_front,
        in_fov=ex["pano_in_fov"],
        occlusion=ex["pano_occlusion"].astype(np.float64),
        visible=ex["pano_visible"],
    )
