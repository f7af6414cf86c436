"""The score of an action against a window's exact ground truth (the paper's MSE-D, MSE-P).

``pred`` and ``truth`` are (B, L, 2) pixels, ``valid`` (B, L) marks the scored entries (a
real out-of-sight agent, present and in front of the camera at that frame). Frames
``< t_obs`` are the denoising part, the rest the prediction:

* ``mse_d`` / ``mse_p``: mean over the scored entries of ``|pred - truth|^2`` (px^2), the
  paper's MSE per timestamp; 0 where a part has no scored entry (``n_d`` / ``n_p`` count);
* ``ade``: mean ``|pred - truth|`` (px) over the scored predicted entries; ``fde``: the
  same at each agent's last scored predicted frame, averaged over agents (0 if none);
* ``reward = -(mse_d + mse_p) / reward_scale`` (``reward_scale`` px^2, 10^4 by default:
  100 px RMS in each part costs 2).
"""

from __future__ import annotations

import numpy as np


def score(
    pred: np.ndarray, truth: np.ndarray, valid: np.ndarray, t_obs: int, reward_scale: float
) -> dict[str, float | int]:
    """The reward and its parts (see the module docstring)."""
    # numpy's reductions called directly (the same sums as .sum()/.mean(), without their
    # Python wrappers: this runs every step)
    total = np.add.reduce
    d = np.subtract(pred, truth, dtype=np.float64)
    d2 = d[..., 0] * d[..., 0] + d[..., 1] * d[..., 1]
    d2 = np.where(valid, d2, 0.0)
    fut = valid[:, t_obs:]
    n_d, n_p = int(np.count_nonzero(valid[:, :t_obs])), int(np.count_nonzero(fut))
    mse_d = float(total(d2[:, :t_obs], axis=None) / n_d) if n_d else 0.0
    mse_p = float(total(d2[:, t_obs:], axis=None) / n_p) if n_p else 0.0
    dist = np.sqrt(d2[:, t_obs:])
    ade = float(total(dist, axis=None) / n_p) if n_p else 0.0
    fde = 0.0
    if n_p:
        last = np.where(fut, np.arange(fut.shape[1]), -1).max(axis=1)  # -1: none scored
        agents = np.flatnonzero(last >= 0)
        fde = float(total(dist[agents, last[agents]]) / len(agents))
    return {
        "reward": -(mse_d + mse_p) / reward_scale,
        "mse_d": mse_d,
        "mse_p": mse_p,
        "ade": ade,
        "fde": fde,
        "n_d": n_d,
        "n_p": n_p,
    }
