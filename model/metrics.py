"""The paper's metrics (§5 "Metrics" and "Standard VIO metrics"), with masks.

Every function takes trajectories ``(..., T, D)`` (any leading axes: windows, agents) and
an optional mask ``(..., T)`` bool of the points that count; points whose truth is not
finite are left out as well. Inputs are numpy arrays or torch tensors; results are floats.

* **MSE-T** (:func:`mse_t`), "the average pixel-distance error across time": the mean over
  valid points of the squared Euclidean distance ``||p_hat - p||^2``, in **px^2**.
  MSE-D is MSE-T on the out-of-sight agents' projected (denoised) observed frames, MSE-P on
  their predicted future frames, SUM = MSE-D + MSE-P (:func:`ost_scores`).
* ``units="ost"`` reproduces the public OST code's figures: it takes ``nn.MSELoss`` (a mean
  over *coordinates*, not points) on pixels divided by 2048 and multiplies by 2048, so its
  number is ``mean_coords(d^2) / 2048 = (px^2 MSE-T) / (D * 2048)``; the paper's tables
  (e.g. Vi-Fi SUM 23.09) are on that scale.
* ADE (mean ``||d||``), FDE (``||d||`` at each track's last valid frame, averaged over
  tracks), ATE-RMSE (``sqrt(mean ||d||^2)``), RPE_trans-RMSE (``delta``-step increments,
  both ends valid; NaN when ``T <= delta``), all in the inputs' units (pixels).
* :func:`world_error` the world-frame denoising error: mean ``||s_hat - s||`` in metres
  against the exact clean track (sim only).
"""

from __future__ import annotations

from typing import Any

import numpy as np

OST_SCALE = 2048.0  # the public OST code divides boxes by this and multiplies MSE by it
UNITS = ("px", "ost")


def _np(x: Any) -> np.ndarray:
    if hasattr(x, "detach"):
        x = x.detach().cpu().numpy()
    return np.asarray(x, dtype=np.float64)


def _valid(truth: np.ndarray, mask: Any | None) -> np.ndarray:
    """(..., T) bool: the mask (all True if None) and finite truth."""
    ok = np.isfinite(truth).all(axis=-1)
    if mask is not None:
        m = _np(mask).astype(bool)
        if m.shape != ok.shape:
            raise ValueError(f"mask shape {m.shape} does not match the points {ok.shape}")
        ok &= m
    return ok


def _sq(pred: Any, truth: Any, mask: Any | None) -> tuple[np.ndarray, np.ndarray, int]:
    p, t = _np(pred), _np(truth)
    if p.shape != t.shape:
        raise ValueError(f"prediction shape {p.shape} does not match the truth {t.shape}")
    ok = _valid(t, mask)
    d2 = np.sum((np.where(ok[..., None], p, 0.0) - np.where(ok[..., None], t, 0.0)) ** 2, -1)
    return d2, ok, p.shape[-1]


def mse_t(pred: Any, truth: Any, mask: Any | None = None, units: str = "px") -> float:
    """MSE-T: mean over valid points of ``||pred - truth||^2``.

    ``pred``, ``truth`` (..., T, D) pixels; ``mask`` (..., T) bool. ``units="px"`` gives px^2;
    ``units="ost"`` the public code's scale, ``px^2 / (D * 2048)``. NaN if no point is valid.
    """
    if units not in UNITS:
        raise ValueError(f"unknown units {units!r}; use one of: {', '.join(UNITS)}")
    d2, ok, D = _sq(pred, truth, mask)
    if not ok.any():
        return float("nan")
    value = float(d2[ok].mean())
    return value / (D * OST_SCALE) if units == "ost" else value


def ade(pred: Any, truth: Any, mask: Any | None = None) -> float:
    """Average displacement error: mean over valid points of ``||pred - truth||`` (pixels)."""
    d2, ok, _ = _sq(pred, truth, mask)
    return float(np.sqrt(d2[ok]).mean()) if ok.any() else float("nan")


def ate_rmse(pred: Any, truth: Any, mask: Any | None = None) -> float:
    """ATE-RMSE: ``sqrt(mean over valid points of ||pred - truth||^2)`` (pixels)."""
    d2, ok, _ = _sq(pred, truth, mask)
    return float(np.sqrt(d2[ok].mean())) if ok.any() else float("nan")


def fde(pred: Any, truth: Any, mask: Any | None = None) -> float:
    """Final displacement error: ``||pred - truth||`` at each track's last valid frame,
    averaged over the tracks that have one (pixels)."""
    d2, ok, _ = _sq(pred, truth, mask)
    T = ok.shape[-1]
    ok2, d22 = ok.reshape(-1, T), d2.reshape(-1, T)
    has = ok2.any(axis=1)
    if not has.any():
        return float("nan")
    last = T - 1 - np.argmax(ok2[:, ::-1], axis=1)
    return float(np.sqrt(d22[np.arange(len(last)), last][has]).mean())


def rpe_trans_rmse(pred: Any, truth: Any, mask: Any | None = None, delta: int = 1) -> float:
    """RPE_trans-RMSE: RMSE of ``(pred[t+delta] - pred[t]) - (truth[t+delta] - truth[t])``
    over the pairs whose two ends are valid (pixels); NaN when ``T <= delta``."""
    p, t = _np(pred), _np(truth)
    if p.shape != t.shape:
        raise ValueError(f"prediction shape {p.shape} does not match the truth {t.shape}")
    ok = _valid(t, mask)
    T = ok.shape[-1]
    if T <= delta:
        return float("nan")
    pair = ok[..., delta:] & ok[..., :-delta]
    if not pair.any():
        return float("nan")
    dp = p[..., delta:, :] - p[..., :-delta, :]
    dt = t[..., delta:, :] - t[..., :-delta, :]
    e2 = np.sum((dp - dt) ** 2, axis=-1)
    return float(np.sqrt(e2[pair].mean()))


def world_error(denoised: Any, exact: Any, mask: Any | None = None) -> float:
    """World-frame denoising error: mean ``||denoised - exact||`` over valid points, metres.

    ``denoised``, ``exact`` (..., T, 2) world x, y metres (the exact clean track, sim only).
    """
    return ade(denoised, exact, mask)


def ost_scores(
    denoised_px: Any,
    truth_obs_px: Any,
    pred_px: Any,
    truth_future_px: Any,
    mask_obs: Any | None = None,
    mask_future: Any | None = None,
    units: str = "px",
) -> dict[str, float]:
    """The paper's table row for out-of-sight agents.

    ``denoised_px`` / ``truth_obs_px`` (..., T_obs, 2): the projected denoised trajectory and
    the hidden visual truth over the observed frames (MSE-D); ``pred_px`` /
    ``truth_future_px`` (..., T_pred, 2) the predicted future and its truth (MSE-P, ADE, FDE,
    ATE-RMSE, RPE). MSE-D, MSE-P and SUM in ``units`` (px^2 or the public code's scale);
    the others in pixels.
    """
    d = mse_t(denoised_px, truth_obs_px, mask_obs, units)
    p = mse_t(pred_px, truth_future_px, mask_future, units)
    return {
        "SUM": d + p,
        "MSE-D": d,
        "MSE-P": p,
        "ADE": ade(pred_px, truth_future_px, mask_future),
        "FDE": fde(pred_px, truth_future_px, mask_future),
        "ATE-RMSE": ate_rmse(pred_px, truth_future_px, mask_future),
        "RPE-RMSE": rpe_trans_rmse(pred_px, truth_future_px, mask_future),
    }
