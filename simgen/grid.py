"""Moving values between a scene's dense ``(T, N, ...)`` grids and its present rows.

A scene's arrays are dense grids over frames and agents; the work on them (projection,
occlusion, the tables) runs over the rows where an agent is present. Rows are addressed
by their flat index ``t * N + i`` (what :func:`numpy.flatnonzero` gives on a ``(T, N)``
mask, in frame-major order). numpy's 2-D fancy indexing, ``a[t, i]``, costs several times
a 1-D ``take`` or a 1-D assignment, and it is the generator's hot path, hence these helpers.
"""

from __future__ import annotations

import numpy as np


def gather(a: np.ndarray, flat: np.ndarray) -> np.ndarray:
    """Rows ``flat`` of grid ``a`` (T, N, ...): returns (len(flat), ...)."""
    T, N = a.shape[:2]
    return a.reshape(T * N, *a.shape[2:]).take(flat, axis=0)


def scatter(
    flat: np.ndarray, shape: tuple[int, ...], values: np.ndarray, fill: float | bool = np.nan
) -> np.ndarray:
    """A grid of ``shape`` (T, N, ...) holding ``fill``, with rows ``flat`` set to ``values``.

    ``values`` is (len(flat), ...) matching the trailing shape (or broadcastable to it).
    """
    T, N = shape[:2]
    k = int(np.prod(shape[2:], dtype=np.int64))
    dtype = np.result_type(values, np.asarray(fill))
    out = np.full(T * N * k, fill, dtype=dtype)
    if k == 1:
        out[flat] = values.reshape(len(flat)) if np.ndim(values) else values
    else:
        v = np.broadcast_to(values, (len(flat), *shape[2:])).reshape(len(flat), k)
        base = flat * k
        for j in range(k):  # one 1-D assignment per trailing element
            out[base + j] = v[:, j]
    return out.reshape(shape)


def take_frames(a: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """``a[idx[t, i], i]`` for a grid ``a`` (T, N, ...) and frame indices ``idx`` (T, N):
    each agent's value at another frame of its own column (``take_along_axis`` on axis 0,
    as one flat take)."""
    T, N = a.shape[:2]
    flat = (idx * N + np.arange(N)).reshape(-1)
    return gather(a, flat).reshape(a.shape)
