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
    d = np.asarray(pred, np.float64) - np.asarray(truth, np.float64)
    d2 = d[..., 0] * d[..., 0] + d[..., 1] * d[..., 1]  # np.sum's sum, without its overhead
    d2 = np.where(valid, d2, 0.0)
    obs, fut = valid[:, :t_obs], valid[:, t_obs:]
    n_d, n_p = int(obs.sum()), int(fut.sum())
    mse_d = float(d2[:, :t_obs].sum() / n_d) if n_d else 0.0
    mse_p = float(d2[:, t_obs:].sum() / n_p) if n_p else 0.0
    dist = np.sqrt(d2[:, t_obs:])
    ade = float(dist.sum() / n_p) if n_p else 0.0
    has = fut.any(axis=1)
    if has.any():
        last = fut.shape[1] - 1 - np.argmax(fut[:, ::-1], axis=1)
        fde = float(dist[np.flatnonzero(has), last[has]].mean())
    else:
        fde = 0.0
    return {
        "reward": -(mse_d + mse_p) / reward_scale,
        "mse_d": mse_d,
        "mse_p": mse_p,
        "ade": ade,
        "fde": fde,
        "n_d": n_d,
        "n_p": n_p,
    }
