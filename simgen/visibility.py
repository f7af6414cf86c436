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

from functools import lru_cache

import numpy as np

from simgen.backends.base import Building

GRID = np.array([1 / 6, 1 / 2, 5 / 6])


class BuildingIndex:
    """A spatial index over building footprints for ray tests."""

    def __init__(self, buildings: list[Building]):
        import shapely

        self._shapely = shapely
        self.polygons = [shapely.Polygon(b.shape) for b in buildings]
        self._prepared = np.array(self.polygons, dtype=object)
        shapely.prepare(self._prepared)
        self.tree = shapely.STRtree(self.polygons) if self.polygons else None
        self._bounds = shapely.bounds(self._prepared).T if self.polygons else np.zeros((4, 0))

    def blocked(self, start: np.ndarray, end: np.ndarray) -> np.ndarray:
        """For segments (M, 2) -> (M, 2), True where the segment crosses a footprint."""
        out = np.zeros(len(start), dtype=bool)
        if self.tree is None or len(start) == 0:
            return out
        lines = self._shapely.linestrings(np.stack([start, end], axis=1))
        # Candidate pairs by bounding box, then the exact test against prepared footprints
        # (GEOS prepares a query geometry anew on every call, a footprint only once).
        line, poly = self.tree.query(lines)
        hit = self._shapely.intersects(self._prepared[poly], lines[line])
        out[line[hit]] = True
        return out

    def blocked_fans(self, start: np.ndarray, ends: np.ndarray) -> np.ndarray:
        """Rays that share a start: ``start`` (M, 2), ``ends`` (k, M, 2) -> (k, M) bool,
        True where the segment from ``start[m]`` to ``ends[j, m]`` crosses a footprint.

        Most fans (the k rays of one start) are nowhere near a building. A numpy test of each
        fan's bounding box against the footprints' boxes finds the few that may be, and only
        their rays become geometries for :meth:`blocked` (GEOS objects cost ~0.3 us each).
        """
        k, M = ends.shape[:2]
        out = np.zeros((k, M), dtype=bool)
        if self.tree is None or M == 0:
            return out
        xs = np.concatenate([start[None, :, 0], ends[:, :, 0]])
        ys = np.concatenate([start[None, :, 1], ends[:, :, 1]])
        x0, x1, y0, y1 = xs.min(axis=0), xs.max(axis=0), ys.min(axis=0), ys.max(axis=0)
        b = self._bounds  # (4, B): xmin, ymin, xmax, ymax
        near = (b[0] <= x1.max()) & (b[2] >= x0.min()) & (b[1] <= y1.max()) & (b[3] >= y0.min())
        nb = b[:, near, None]  # the footprints near any fan, (4, B', 1)
        maybe = ((x0 <= nb[2]) & (x1 >= nb[0]) & (y0 <= nb[3]) & (y1 >= nb[1])).any(axis=0)
        fans = np.flatnonzero(maybe)
        if len(fans):
            s = np.broadcast_to(start[fans], (k, len(fans), 2)).reshape(-1, 2)
            e = ends[:, fans].reshape(-1, 2)
            out[:, fans] = self.blocked(s, e).reshape(k, len(fans))
        return out


def nearer_pairs(
    flat: np.ndarray,
    sv: np.ndarray,
    box2d: np.ndarray,
    depth: np.ndarray,
    occluders: np.ndarray,
    su: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The (candidate, occluder) pairs that may hide a sample: same frame, another agent,
    nearer, and a box whose rows reach the candidate's sample rows ``sv`` (3, M) (and,
    given ``su`` (3, M), whose columns reach its sample columns: not across a seam).

    ``flat``: (M,) the candidates' indices into the (T, N) grids; returns candidate index
    (P,), the occluder boxes (4, P) and depths (P,). Every pair left out hides no sample,
    so the exact per-sample tests over these pairs decide what testing all pairs does.
    """
    T, N = depth.shape
    ti = flat // N
    occ_flat = np.flatnonzero(occluders)  # sorted: frame by frame
    occ_t = occ_flat // N
    counts = np.bincount(occ_t, minlength=T)
    first = np.cumsum(counts) - counts  # each frame's first occluder
    obox = box2d.reshape(-1, 4).take(occ_flat, axis=0).T  # (4, O)
    odepth = depth.reshape(-1).take(occ_flat)
    # Each frame's occluders in a row of W slots (NaN past its last: never nearer), so a
    # candidate meets its frame's occluders as one row taken, (M, W), not pair by pair.
    W = int(counts.max(initial=0))
    cell = occ_t * W + (np.arange(len(occ_flat)) - first[occ_t])
    slots = np.full((5, T * W), np.nan)  # depth, top row, bottom row, left, right column
    slots[0, cell], slots[1, cell], slots[2, cell] = odepth, obox[1], obox[3]
    if su is not None:
        slots[3, cell], slots[4, cell] = obox[0], obox[2]
    slots = slots.reshape(5, T, W)
    d = depth.reshape(-1).take(flat)
    with np.errstate(invalid="ignore"):
        # Nearer, strictly: that leaves out the candidate itself (the one occluder of its
        # frame with its agent, at its very depth), so no test of the agents is needed.
        keep = slots[0].take(ti, axis=0) < d[:, None]
        # rows: some sample row (sv[0] <= sv[1] <= sv[2]) lies within the occluder's rows
        keep &= slots[1].take(ti, axis=0) <= sv[2][:, None]
        keep &= slots[2].take(ti, axis=0) >= sv[0][:, None]
        if su is not None:  # columns: the same
            keep &= slots[3].take(ti, axis=0) <= su[2][:, None]
            keep &= slots[4].take(ti, axis=0) >= su[0][:, None]
    m, j = np.nonzero(keep)  # candidate by candidate, occluders in order: as pairs were
    o = first[ti[m]] + j
    return m, obox[:, o], odepth[o]


def mark_hidden(hidden: np.ndarray, in_u: np.ndarray, in_v: np.ndarray, m: np.ndarray) -> None:
    """``hidden`` (3, 3, M) |= samples inside an occluder's box: ``in_u`` / ``in_v`` (3, P)
    the pairs' sample columns / rows inside it, ``m`` (P,) the pairs' candidates."""
    r, c, k = np.nonzero(in_v[:, None] & in_u[None])
    hidden[r, c, m[k]] = True


@lru_cache(maxsize=4)
def _cached_inverse(K: tuple[float, ...]) -> np.ndarray:
    return np.linalg.inv(np.array(K).reshape(3, 3))


def _inverse(K: np.ndarray) -> np.ndarray:
    """K^-1, computed once per distinct intrinsic matrix."""
    return _cached_inverse(tuple(K.ravel().tolist()))


def box_samples(
    box2d: np.ndarray, dist: np.ndarray, flat: np.ndarray, N: int
) -> tuple[np.ndarray, ...]:
    """The candidates ``flat`` (M,) (indices into (T, N) grids): their frames and agents
    (M,) each, their distances ``dist`` (M,), and their boxes' 3 x 3 sample grid as columns
    and rows (3, M) each, candidates on the last axis."""
    ti, ai = np.divmod(flat, N)
    b = box2d.reshape(-1, 4).take(flat, axis=0).T  # (4, M)
    d = dist.reshape(-1).take(flat)
    su = b[0] + GRID[:, None] * (b[2] - b[0])  # (3, M) sample columns
    sv = b[1] + GRID[:, None] * (b[3] - b[1])  # (3, M) sample rows
    return ti, ai, d, su, sv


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
    # Work arrays keep the M candidates on the last axis: numpy combines and reduces
    # leading axes element-wise, but a short trailing axis row by row.
    T, N = depth.shape
    occ = np.full((T, N), np.nan)
    flat = np.flatnonzero(candidates)
    M = len(flat)
    if M == 0:
        return occ
    ti, ai, d, su, sv = box_samples(box2d, depth, flat, N)
    hidden = np.zeros((3, 3, M), dtype=bool)  # sample row, sample column, candidate

    # Nearer agents' boxes: the pairs that may hide a sample, then each sample's test.
    m, ob, _ = nearer_pairs(flat, sv, box2d, depth, occluders, su)
    s_u, s_v = su[:, m], sv[:, m]
    in_u = (s_u >= ob[0]) & (s_u <= ob[2])  # (3, P)
    in_v = (s_v >= ob[1]) & (s_v <= ob[3])
    mark_hidden(hidden, in_u, in_v, m)

    if buildings is not None and buildings.tree is not None:
        # One ray per sample column, at the box's middle row and the agent's depth: the
        # camera-frame point d * K^-1 (u, v, 1), taken to the world by R^T and the centre.
        Ki = _inverse(K)
        mid = sv[1]
        cam_pt = [d * (Ki[j, 0] * su + Ki[j, 1] * mid + Ki[j, 2]) for j in range(3)]  # 3 x (3, M)
        R = extrinsic[:, :, :3]
        centre = -np.einsum("tji,tj->ti", R, extrinsic[:, :, 3])  # (T, 3) camera centres
        Rm = R.reshape(T, 9).T[:, ti]  # (9, M): R[j, i] at row 3 * j + i
        cx, cy = centre[ti, 0], centre[ti, 1]
        end_x = Rm[0] * cam_pt[0] + Rm[3] * cam_pt[1] + Rm[6] * cam_pt[2] + cx
        end_y = Rm[1] * cam_pt[0] + Rm[4] * cam_pt[1] + Rm[7] * cam_pt[2] + cy
        blocked = buildings.blocked_fans(
            np.stack([cx, cy], axis=-1), np.stack([end_x, end_y], axis=-1)
        )  # (3, M)
        hidden |= blocked[None]  # a blocked column hides that column in every row

    occ.reshape(-1)[flat] = hidden.reshape(9, M).sum(axis=0) / 9.0
    return occ
