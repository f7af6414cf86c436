"""Occlusion and the in-sight decision.

``occlusion`` is the fraction of an agent's image box hidden by nearer agents' boxes or by
buildings, estimated on a 3 x 3 grid of sample points inside the box:

* a sample is hidden by another agent when it lies inside that agent's image box and that
  agent's reference point is nearer the camera;
* a sample is hidden by a building when the ray from the camera to the sample, taken at the
  agent's depth, crosses a building footprint. Buildings are taller than any camera
  (checked by the config), so the test is in the ground plane.

An agent is **visible** (in-sight) where it is in front of the camera, its reference point
projects inside the image, its depth is at most ``far`` and its occlusion is at most
``max_occlusion``. ``occlusion`` is NaN where the agent is not in the field of view.
"""

from __future__ import annotations

import numpy as np

from simgen.backends.base import Building

GRID = np.array([1 / 6, 1 / 2, 5 / 6])


class BuildingIndex:
    """A spatial index over building footprints for ray tests."""

    def __init__(self, buildings: list[Building]):
        import shapely

        self._shapely = shapely
        self.polygons = [shapely.Polygon(b.shape) for b in buildings]
        self.tree = shapely.STRtree(self.polygons) if self.polygons else None

    def blocked(self, start: np.ndarray, end: np.ndarray) -> np.ndarray:
        """For segments (M, 2) -> (M, 2), True where the segment crosses a footprint."""
        out = np.zeros(len(start), dtype=bool)
        if self.tree is None or len(start) == 0:
            return out
        lines = self._shapely.linestrings(np.stack([start, end], axis=1))
        hit, _ = self.tree.query(lines, predicate="intersects")
        out[hit] = True
        return out


def occlusion(
    box2d: np.ndarray,
    depth: np.ndarray,
    candidates: np.ndarray,
    occluders: np.ndarray,
    K: np.ndarray,
    extrinsic: np.ndarray,
    buildings: BuildingIndex | None,
) -> np.ndarray:
    """Occlusion fraction (T, N) in [0, 1] for ``candidates`` (T, N) bool, NaN elsewhere.

    Args:
        box2d: (T, N, 4) image boxes; depth: (T, N) reference-point depth, metres.
        occluders: (T, N) bool, agents whose boxes can hide others (in front of the camera).
        K: (3, 3); extrinsic: (T, 3, 4) world-to-camera.
    """
    T, N = depth.shape
    occ = np.full((T, N), np.nan)
    if not candidates.any():
        return occ
    gx, gy = np.meshgrid(GRID, GRID, indexing="xy")
    fx, fy = gx.ravel(), gy.ravel()  # 9 samples, row by row
    ti, ai = np.nonzero(candidates)
    b = box2d[ti, ai]
    su = b[:, 0:1] + fx[None] * (b[:, 2:3] - b[:, 0:1])  # (M, 9)
    sv = b[:, 1:2] + fy[None] * (b[:, 3:4] - b[:, 1:2])
    hidden = np.zeros(su.shape, dtype=bool)

    # Nearer agents' boxes, padded per frame to the most occluders in any frame.
    occ_t, occ_a = np.nonzero(occluders)
    if len(occ_t):
        counts = np.bincount(occ_t, minlength=T)
        width = counts.max()
        slot = np.arange(len(occ_t)) - np.repeat(np.cumsum(counts) - counts, counts)
        obox = np.full((T, width, 4), np.nan)
        odepth = np.full((T, width), np.inf)
        oid = np.full((T, width), -1)
        obox[occ_t, slot] = box2d[occ_t, occ_a]
        odepth[occ_t, slot] = depth[occ_t, occ_a]
        oid[occ_t, slot] = occ_a
        ob, od, oi = obox[ti], odepth[ti], oid[ti]  # (M, W, ...)
        nearer = (od < depth[ti, ai][:, None]) & (oi != ai[:, None])  # (M, W)
        with np.errstate(invalid="ignore"):
            inside = (
                (su[:, :, None] >= ob[:, None, :, 0])
                & (su[:, :, None] <= ob[:, None, :, 2])
                & (sv[:, :, None] >= ob[:, None, :, 1])
                & (sv[:, :, None] <= ob[:, None, :, 3])
            )
        hidden |= (inside & nearer[:, None, :]).any(axis=2)

    if buildings is not None and buildings.tree is not None:
        # One ray per sample column, at the box's middle row and the agent's depth.
        cols = su[:, [0, 1, 2]]
        mid_v = sv[:, 4:5].repeat(3, axis=1)
        d = depth[ti, ai][:, None]
        Kinv = np.linalg.inv(K)
        rays_cam = (
            np.stack([cols, mid_v, np.ones_like(cols)], axis=-1) @ Kinv.T * d[..., None]
        )  # (M,3,3)
        R = extrinsic[ti, :, :3]
        t = extrinsic[ti, :, 3]
        centre = -np.einsum("mji,mj->mi", R, t)  # camera centre, world
        world = np.einsum("mji,mkj->mki", R, rays_cam) + centre[:, None, :]
        start = np.repeat(centre[:, None, :2], 3, axis=1).reshape(-1, 2)
        blocked = buildings.blocked(start, world[..., :2].reshape(-1, 2)).reshape(-1, 3)
        hidden |= np.tile(blocked, (1, 3))  # columns repeat along rows in the 3x3 grid

    occ[ti, ai] = hidden.mean(axis=1)
    return occ
