"""Pinhole camera: intrinsics, mount, per-frame extrinsics, projection and field of view.

Frames and conventions
----------------------
* World: SUMO's frame, x east, y north, z up, metres.
* Camera: OpenCV's, x right, y down, z forward (optical axis), metres.
* Image: pixels, origin at the top-left corner, u to the right, v down.
* Camera pose angles: ``yaw`` is the optical axis' heading in radians from +x,
  counter-clockwise; ``pitch`` is positive when the camera looks down; ``roll`` is positive
  when the camera turns clockwise about its optical axis (the image content turns
  counter-clockwise).

``P = K @ [R | t]`` maps homogeneous world points to ``(u*w, v*w, w)`` where ``w`` is the
camera-frame depth (``K``'s last row is ``[0, 0, 1]``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from simgen.errors import SimgenError


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics in pixels for an image of ``width`` x ``height`` pixels."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    @property
    def K(self) -> np.ndarray:
        """(3, 3) float64 intrinsic matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def image_size(self) -> tuple[int, int]:
        """(W, H) in pixels."""
        return (self.width, self.height)


INTRINSICS_PRESETS: dict[str, Intrinsics] = {
    # Vi-Fi's ZED camera at 1280x720 (left lens).
    "zed-720p": Intrinsics(fx=528.4, fy=527.9, cx=638.9, cy=359.3, width=1280, height=720),
    # Vi-Fi's ZED camera at HD720 with the figures the dataset gives (fx 528.365, fy 527.925,
    # cx 638.925, cy 359.28); zed-720p above is the same rounded (kept: it is the default's).
    "zed-hd720": Intrinsics(fx=528.365, fy=527.925, cx=638.925, cy=359.28, width=1280, height=720),
    # One camera of a JRDB-like ring of five 752x480 cameras 72 degrees apart: fx = fy = 485 px
    # gives 2 atan(376 / 485) = 75.6 degrees across (neighbours overlap by 3.6 degrees). Our
    # choice, not JRDB's calibration, which is not available offline.
    "jrdb-752": Intrinsics(fx=485.0, fy=485.0, cx=376.0, cy=240.0, width=752, height=480),
    # A generic 1920x1080 camera with about 85 degrees of horizontal field of view.
    "generic-1080p": Intrinsics(fx=1050.0, fy=1050.0, cx=960.0, cy=540.0, width=1920, height=1080),
}


def get_intrinsics(name: str) -> Intrinsics:
    try:
        return INTRINSICS_PRESETS[name]
    except KeyError:
        known = ", ".join(sorted(INTRINSICS_PRESETS))
        raise SimgenError(
            f"unknown camera intrinsics preset {name!r}; use one of: {known}"
        ) from None


def rotation_world_to_camera(yaw: np.ndarray, pitch: np.ndarray, roll: np.ndarray) -> np.ndarray:
    """World-to-camera rotations for camera angles of shape (T,); returns (T, 3, 3).

    Rows of each matrix are the camera's x (right), y (down) and z (forward) axes written in
    world coordinates.
    """
    yaw, pitch, roll = np.broadcast_arrays(*(np.asarray(a, np.float64) for a in (yaw, pitch, roll)))
    cy, sy, cp, sp = np.cos(yaw), np.sin(yaw), np.cos(pitch), np.sin(pitch)
    cr, sr = np.cos(roll), np.sin(roll)
    # forward = (cp cy, cp sy, -sp), right = (sy, -cy, 0), down = forward x right
    # = (-sp cy, -sp sy, -cp); roll turns right and down about forward.
    R = np.empty(yaw.shape + (3, 3))
    R[..., 0, 0] = cr * sy - sr * sp * cy
    R[..., 0, 1] = -cr * cy - sr * sp * sy
    R[..., 0, 2] = -sr * cp
    R[..., 1, 0] = -sr * sy - cr * sp * cy
    R[..., 1, 1] = sr * cy - cr * sp * sy
    R[..., 1, 2] = -cr * cp
    R[..., 2, 0] = cp * cy
    R[..., 2, 1] = cp * sy
    R[..., 2, 2] = -sp
    return R


def extrinsics(pose: np.ndarray) -> np.ndarray:
    """World-to-camera ``[R | t]`` for camera poses (T, 6) = x, y, z, yaw, pitch, roll.

    Returns (T, 3, 4) float64.
    """
    pose = np.asarray(pose, dtype=np.float64)
    out = np.empty((len(pose), 3, 4))
    R = out[:, :, :3]
    R[...] = rotation_world_to_camera(pose[:, 3], pose[:, 4], pose[:, 5])
    x, y, z = pose[:, 0], pose[:, 1], pose[:, 2]
    for i in range(3):  # t = -R @ centre
        out[:, i, 3] = -(R[:, i, 0] * x + R[:, i, 1] * y + R[:, i, 2] * z)
    return out


def projection_matrices(K: np.ndarray, extrinsic: np.ndarray) -> np.ndarray:
    """``P = K @ [R | t]`` for every frame: (3, 3) and (T, 3, 4) -> (T, 3, 4)."""
    return np.einsum("ij,tjk->tik", K, extrinsic)


def _project_raw(P: np.ndarray, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``P @ [x, y, z, 1]`` per leading index: P (M, 3, 4), pts (M, k, 3) -> u (M, k),
    v (M, k), depth (M, k); u, v garbage where depth <= 0."""
    x, y, z = pts[..., 0], pts[..., 1], pts[..., 2]
    uw, vw, depth = (
        P[:, i, 0, None] * x + P[:, i, 1, None] * y + P[:, i, 2, None] * z + P[:, i, 3, None]
        for i in range(3)
    )
    safe = np.where(depth > 0, depth, 1.0)
    return uw / safe, vw / safe, depth


def project(P: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Project world points with per-frame matrices.

    Args:
        P: (T, 3, 4) projection matrices.
        points: (T, ..., 3) world points in metres; frame ``t`` uses ``P[t]``.

    Returns:
        ``uv`` (T, ..., 2) pixels and ``depth`` (T, ...) metres. Where the depth is not
        positive the point is at or behind the camera and ``uv`` is NaN.
    """
    T = P.shape[0]
    u, v, depth = _project_raw(P, points.reshape(T, -1, 3))
    uv = np.stack([u, v], axis=-1)
    uv[depth <= 0] = np.nan
    return uv.reshape(*points.shape[:-1], 2), depth.reshape(points.shape[:-1])


# Signs of the half-length and half-width offsets of a box's 4 ground corners, in order.
_GROUND_SIGNS = np.array([[1, 1], [1, -1], [-1, -1], [-1, 1]], dtype=np.float64)


def box_corners(pos: np.ndarray, heading: np.ndarray, size: np.ndarray) -> np.ndarray:
    """The 8 corners of agents' 3D boxes.

    Args:
        pos: (..., 3) reference point (centre of the footprint, on the ground), metres.
        heading: (...) radians from +x, counter-clockwise.
        size: (..., 3) length, width, height in metres (broadcast against ``pos``).

    Returns:
        (..., 8, 3) corners: the 4 ground corners then the 4 roof corners.
    """
    c, s = np.cos(heading)[..., None], np.sin(heading)[..., None]
    half_l = 0.5 * size[..., 0:1]
    half_w = 0.5 * size[..., 1:2]
    dl = _GROUND_SIGNS[:, 0] * half_l  # (..., 4)
    dw = _GROUND_SIGNS[:, 1] * half_w
    x = pos[..., 0:1] + dl * c - dw * s
    y = pos[..., 1:2] + dl * s + dw * c
    z0 = np.broadcast_to(pos[..., 2:3], x.shape)
    z1 = z0 + size[..., 2:3]
    ground = np.stack([x, y, z0], axis=-1)
    roof = np.stack([x, y, z1], axis=-1)
    return np.concatenate([ground, roof], axis=-2)


# Corner k of a box is ref + a*l/2*f + b*w/2*s + c*h*up with (a, b, c) in this table (the
# order of box_corners: 4 ground corners, then the 4 roof corners).
_CORNER_SIGNS = np.array(
    [[1.0, a, b, c] for c in (0.0, 1.0) for a, b in _GROUND_SIGNS], dtype=np.float64
)


def project_box_rows(
    P: np.ndarray,
    pos: np.ndarray,
    heading: np.ndarray,
    size: np.ndarray,
    frames: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Project one agent state per row, each with its own matrix.

    Args:
        P: (M, 3, 4), or (T, 3, 4) with ``frames`` (M,) the frame of each row (no (M, 3, 4)
            copy of the matrices is made); pos: (M, 3); heading: (M,); size: (M, 3).

    Returns:
        ``center2d`` (M, 2) (NaN where the depth is not positive), ``box2d`` (M, 4) as
        x1, y1, x2, y2 (NaN unless all 8 corners are in front of the camera) and ``depth``
        (M,) of the reference point.
    """
    # P is linear in the point, so a corner's homogeneous image is the reference point's
    # plus signed multiples of the images of the half-length, half-width and height axes.
    # Arrays are laid out rows-last, (..., M): numpy reduces a short trailing axis row by
    # row but leading axes element-wise, and contiguous rows are the fastest to combine.
    M = len(pos)
    Q = np.ascontiguousarray(P.transpose(2, 1, 0))  # (4, 3, M): column, image coordinate, row
    if frames is not None:  # the frames' matrices, (4, 3, T), then each row's
        Q = Q.take(frames, axis=2)
    x, y, z = pos.T
    c, s = np.cos(heading), np.sin(heading)
    axes = np.empty((4, 3, M))
    axes[0] = Q[0] * x + Q[1] * y + Q[2] * z + Q[3]  # the reference point
    axes[1] = (0.5 * size[:, 0]) * (c * Q[0] + s * Q[1])  # half-length, along the heading
    axes[2] = (0.5 * size[:, 1]) * (c * Q[1] - s * Q[0])  # half-width, to the left
    axes[3] = size[:, 2] * Q[2]  # height
    # corners[k] = sum_j _CORNER_SIGNS[k, j] * axes[j], summed in j order as a matrix product
    # does, written out (BLAS threads for an 8 x 4 product cost more than they save): with
    # signs +-1 a product is exact, so a + (-1) b is a - b, and the ground corners' 0 * axes[3]
    # is kept as it is, so even a signed zero comes out as the product's.
    a0, a1, a2, a3 = axes
    plus, minus = a0 + a1, a0 - a1
    ground = (plus + a2, plus - a2, minus - a2, minus + a2)  # the order of _GROUND_SIGNS
    zero = a3 * 0.0
    corners = [g + zero for g in ground] + [g + a3 for g in ground]  # 8 x (3, M)
    depth = axes[0, 2].copy()
    ahead = depth > 0
    center2d = (axes[0, :2] / np.where(ahead, depth, 1.0)).T
    center2d[~ahead] = np.nan
    # The box is the corners' image extent, reduced corner by corner in the corners' order
    # (what a min / max over an (8, M) stack does, without the stack). A row with a corner
    # at or behind the camera gets NaN, so its quotients are never used.
    wmin = corners[0][2].copy()
    for c in corners[1:]:
        np.minimum(wmin, c[2], out=wmin)
    front = wmin > 0
    with np.errstate(divide="ignore", invalid="ignore"):
        umin, vmin = corners[0][0] / corners[0][2], corners[0][1] / corners[0][2]
        umax, vmax = umin.copy(), vmin.copy()
        u, v = np.empty(M), np.empty(M)  # each corner's quotients
        for c in corners[1:]:
            np.divide(c[0], c[2], out=u)
            np.minimum(umin, u, out=umin)
            np.maximum(umax, u, out=umax)
            np.divide(c[1], c[2], out=v)
            np.minimum(vmin, v, out=vmin)
            np.maximum(vmax, v, out=vmax)
    box = np.stack([umin, vmin, umax, vmax], axis=-1)
    box[~front] = np.nan
    return center2d, box, depth


def project_boxes(
    P: np.ndarray, pos: np.ndarray, heading: np.ndarray, size: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Project agents' reference points and 3D boxes.

    Args:
        P: (T, 3, 4); pos: (T, N, 3); heading: (T, N); size: (N, 3) or (T, N, 3).

    Returns:
        ``center2d`` (T, N, 2), ``box2d`` (T, N, 4) as x1, y1, x2, y2 (NaN unless all 8
        corners are in front of the camera) and ``depth`` (T, N) of the reference point.
    """
    T, N = heading.shape
    size = np.broadcast_to(size, pos.shape).reshape(T * N, 3)
    center2d, box, depth = project_box_rows(
        np.repeat(P, N, axis=0), pos.reshape(T * N, 3), heading.reshape(T * N), size
    )
    return center2d.reshape(T, N, 2), box.reshape(T, N, 4), depth.reshape(T, N)


def in_image(uv: np.ndarray, width: int, height: int) -> np.ndarray:
    """True where a pixel position lies inside the image, ``0 <= u < W`` and ``0 <= v < H``."""
    u, v = uv[..., 0], uv[..., 1]
    with np.errstate(invalid="ignore"):
        return (u >= 0) & (u < width) & (v >= 0) & (v < height)


@dataclass(frozen=True)
class Mount:
    """Where the camera sits on the ego vehicle, relative to its footprint centre.

    ``height`` metres above the ground, ``forward`` / ``lateral`` metres along / to the left
    of the vehicle's heading, ``yaw`` radians relative to the heading (counter-clockwise),
    ``pitch`` radians (positive looks down), ``roll`` radians.
    SUMO reports a vehicle's front-bumper centre; the backend converts it to the footprint
    centre before the mount is applied.
    """

    height: float = 1.6
    forward: float = 1.5
    lateral: float = 0.0
    yaw: float = 0.0
    pitch: float = 0.05
    roll: float = 0.0


def mounted_pose(
    xy: np.ndarray, heading: np.ndarray, ground_z: np.ndarray, mount: Mount
) -> np.ndarray:
    """Camera poses (T, 6) for a vehicle at footprint centres ``xy`` (T, 2) with ``heading`` (T,)."""
    c, s = np.cos(heading), np.sin(heading)
    x = xy[:, 0] + mount.forward * c - mount.lateral * s
    y = xy[:, 1] + mount.forward * s + mount.lateral * c
    z = ground_z + mount.height
    T = len(heading)
    return np.stack(
        [x, y, z, heading + mount.yaw, np.full(T, mount.pitch), np.full(T, mount.roll)], axis=1
    )
