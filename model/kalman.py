"""A batched constant-velocity Kalman filter with Rauch-Tung-Striebel smoothing (the
"Kalman filter" of the paper's Kalman + Transformer baseline); checked against filterpy.

State ``[x, y, vx, vy]`` per track, one step per frame; process noise ``q`` is a white
acceleration (``Q = q [[1/3, 1/2], [1/2, 1]]`` per axis), measurement noise ``R = r I``.
Frames whose fix is invalid are predicted only.
"""

from __future__ import annotations

import numpy as np

F = np.array([[1.0, 0, 1, 0], [0, 1, 0, 1], [0, 0, 1, 0], [0, 0, 0, 1]])
H = np.array([[1.0, 0, 0, 0], [0, 1, 0, 0]])


def process_noise(q: float) -> np.ndarray:
    """(4, 4) Q of a white acceleration of intensity ``q`` over one frame."""
    Q = np.zeros((4, 4))
    for i in (0, 1):
        Q[np.ix_([i, i + 2], [i, i + 2])] = q * np.array([[1 / 3, 1 / 2], [1 / 2, 1.0]])
    return Q


def initial_state(z: np.ndarray, ok: np.ndarray, r: float) -> tuple[np.ndarray, np.ndarray]:
    """(N, 4) state at the first valid fix (zero velocity) and (N, 4, 4) its covariance."""
    first = np.argmax(ok, axis=1)
    x0 = np.zeros((len(z), 4))
    x0[:, :2] = z[np.arange(len(z)), first]
    P0 = np.tile(np.diag([r, r, 1.0, 1.0]), (len(z), 1, 1))
    return x0, P0


def smooth(z: np.ndarray, ok: np.ndarray, q: float = 1e-4, r: float = 1e-3) -> np.ndarray:
    """RTS-smoothed positions (N, T, 2) of fixes ``z`` (N, T, 2) valid where ``ok`` (N, T).

    The filter starts at frame 0 from the first valid fix; tracks with no valid fix come
    back as they are.
    """
    z = np.asarray(z, dtype=np.float64)
    ok = np.asarray(ok, dtype=bool) & np.isfinite(z).all(-1)
    N, T, _ = z.shape
    Q, R = process_noise(q), r * np.eye(2)
    x, P = initial_state(np.nan_to_num(z), ok, r)
    xs, Ps = np.zeros((N, T, 4)), np.zeros((N, T, 4, 4))
    xp, Pp = np.zeros((N, T, 4)), np.zeros((N, T, 4, 4))
    for t in range(T):
        if t:  # predict
            x = x @ F.T
            P = F @ P @ F.T + Q
        xp[:, t], Pp[:, t] = x, P
        S = H @ P @ H.T + R  # update where the fix is valid
        K = P @ H.T @ np.linalg.inv(S)
        y = np.nan_to_num(z[:, t]) - x @ H.T
        m = ok[:, t]
        x = np.where(m[:, None], x + np.einsum("nij,nj->ni", K, y), x)
        P = np.where(m[:, None, None], (np.eye(4) - K @ H) @ P, P)
        xs[:, t], Ps[:, t] = x, P
    out = xs.copy()
    for t in range(T - 2, -1, -1):
        C = Ps[:, t] @ F.T @ np.linalg.inv(Pp[:, t + 1])
        out[:, t] = xs[:, t] + np.einsum("nij,nj->ni", C, out[:, t + 1] - xp[:, t + 1])
        Ps[:, t] = Ps[:, t] + C @ (Ps[:, t + 1] - Pp[:, t + 1]) @ np.swapaxes(C, 1, 2)
    res = out[..., :2]
    return np.where(ok.any(1)[:, None, None], res, z)
