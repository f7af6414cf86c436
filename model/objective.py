"""What every model returns, and the training objective L_denoise + L_pred (§4)."""

from __future__ import annotations

from typing import NamedTuple

import torch

from model.data import Batch


class Output(NamedTuple):
    """A model's answer for the out-of-sight agents, unit image coordinates.

    ``denoised`` (B, O, T_obs, 2): the projected denoised trajectory over the observed
    frames (MSE-D); ``full`` (B, O, L, 2): the decoder's trajectory over the whole window
    (its last ``T_pred`` frames are the prediction, MSE-P); ``positions`` (B, O, T_obs, 2) the
    denoised sensor track in unit world coordinates, or None where a model has none.
    """

    denoised: torch.Tensor
    full: torch.Tensor
    positions: torch.Tensor | None

    def future(self, t_obs: int) -> torch.Tensor:
        return self.full[:, :, t_obs:]


def masked_mse(
    pred: torch.Tensor, truth: torch.Tensor, ok: torch.Tensor, huber: float = 0.0
) -> torch.Tensor:
    """Mean over valid points and coordinates of ``(pred - truth)^2``; ``ok`` (..., T).
    ``huber`` > 0 (units): past that error a coordinate's loss grows linearly
    (``2 huber |e| - huber^2``, equal to ``e^2`` below it and with the same slope at it)."""
    w = ok.unsqueeze(-1).to(pred.dtype)
    e = (pred - truth) * w  # 0 where not valid (a NaN-free truth is filled with 0 there)
    if huber > 0:
        a = e.abs()
        sq = torch.where(a <= huber, e**2, 2 * huber * a - huber**2)
    else:
        sq = e**2
    return sq.sum() / (w.sum() * pred.shape[-1]).clamp(min=1)


def losses(
    out: Output, b: Batch, world: float = 0.0, huber: float = 0.0
) -> dict[str, torch.Tensor]:
    """``denoise``: L2 between the projected observed trajectory and the hidden visual
    truth (Eq. L_Denoise); ``pred``: L2 over the whole window (Eq. L_Pred, as the public
    code, all ``L`` frames); ``loss`` their sum, plus ``world`` times ``world`` (L2 between
    the denoised track and the exact clean track, unit coordinates) where the data has the
    exact track (sim: ``out_pos_ok``; a batch of real windows has none and gets no
    ``world`` term) and the model a denoised one: supervision only a simulator has.
    ``huber`` > 0 (units) makes ``denoise`` and ``pred`` robust past that error
    (:func:`masked_mse`); the metrics stay the paper's MSE."""
    To = b.t_obs
    ok = b.out_vis_ok & b.out_agent.unsqueeze(-1)
    d = masked_mse(out.denoised, b.out_vis[:, :, :To], ok[:, :, :To], huber)
    p = masked_mse(out.full, b.out_vis, ok, huber)
    parts = {"loss": d + p, "denoise": d, "pred": p}
    pok = b.out_pos_ok[:, :, :To] & b.out_agent.unsqueeze(-1)
    if world and out.positions is not None and bool(pok.any()):  # none on real data
        parts["world"] = masked_mse(out.positions, b.out_pos[:, :, :To], pok)
        parts["loss"] = parts["loss"] + world * parts["world"]
    return parts
