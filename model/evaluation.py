"""Run a model over a loader and score it with the paper's metrics (:mod:`model.metrics`).

Metrics are taken over the whole set at once (not averaged per batch), in pixels (and
metres for the world-frame error), after inverting each window's normalisation.

MSE-P is taken on the predicted future frames (the forecast alone). The paper's Eq. for the
decoder's output and the public code's reported ``loss_pred`` cover the whole window
``t_s:t_p`` instead (observed frames too); that figure is ``MSE-P_win`` (and ``SUM_win`` =
MSE-D + MSE-P_win), beside the paper's numbers.

``SUM_near`` (and ``MSE-D_near``, ``MSE-P_near``) score only the targets whose truth stays
within one image size of the image centre at every frame it is valid (``near_share`` of
them): a simulated agent beside the camera, whose box is in view, has its ground reference
point thousands of pixels off the image, and such targets carry much of every model's SUM;
the real sets' annotated boxes lie inside the image. Masked targets are scored where they
lie in the image by default (``model.data.TRUTHS``), and there ``SUM_near`` is the SUM.
"""

from __future__ import annotations

import time
from collections.abc import Iterable
from typing import Any

import numpy as np
import torch
from torch import nn

from model import metrics
from model.data import Batch
from model.objective import losses


def _tracks(x: torch.Tensor, agent: torch.Tensor) -> np.ndarray:
    """(B, O, ...) -> (n real agents, ...) float64 numpy."""
    return x[agent].detach().cpu().double().numpy()


@torch.no_grad()
def evaluate(
    model: nn.Module,
    batches: Iterable[Batch],
    device: torch.device | str = "cpu",
    units: str = "px",
) -> dict[str, Any]:
    """Scores of ``model`` on every out-of-sight agent of ``batches``: SUM, MSE-D, MSE-P,
    MSE-P_win and SUM_win (``units``; ``_win``: MSE-P over the whole window, as the public
    code), ADE, FDE, ATE-RMSE, RPE-RMSE (pixels), ``world_m`` (metres, where the data
    has the exact track and the model a denoised one), ``loss`` (the training objective,
    unit coordinates), ``windows``, ``agents`` and ``seconds``."""
    model.eval()
    parts: dict[str, list[np.ndarray]] = {
        k: [] for k in ("d", "dt", "dm", "f", "ft", "fm", "w", "wt", "wm")
    }
    world: list[np.ndarray] = []
    px: list[np.ndarray] = []  # each target's pixels per unit (its image size), (n, 2)
    loss_sum, n_windows, t0 = 0.0, 0, time.perf_counter()
    for b in batches:
        b = b.to(device)
        out = model(b)
        loss_sum += float(losses(out, b)["loss"]) * b.size
        n_windows += b.size
        To, agent = b.t_obs, b.out_agent
        ok = b.out_vis_ok
        truth = b.pixels(b.out_vis)
        parts["d"].append(_tracks(b.pixels(out.denoised), agent))
        parts["dt"].append(_tracks(truth[:, :, :To], agent))
        parts["dm"].append(_tracks(ok[:, :, :To], agent).astype(bool))
        parts["f"].append(_tracks(b.pixels(out.future(To)), agent))
        parts["ft"].append(_tracks(truth[:, :, To:], agent))
        parts["fm"].append(_tracks(ok[:, :, To:], agent).astype(bool))
        parts["w"].append(_tracks(b.pixels(out.full), agent))
        parts["wt"].append(_tracks(truth, agent))
        parts["wm"].append(_tracks(ok, agent).astype(bool))
        px.append(b.px[:, None].expand(-1, agent.shape[1], -1)[agent].cpu().double().numpy())
        if out.positions is not None and bool(b.out_pos_ok.any()):
            pm = b.out_pos_ok[:, :, :To] & agent.unsqueeze(-1)
            err = (b.metres(out.positions) - b.metres(b.out_pos[:, :, :To])).norm(dim=-1)
            world.append(err[pm].cpu().numpy())
    cat = {k: np.concatenate(v) if v else np.zeros((0, 1, 2)) for k, v in parts.items()}
    scores = metrics.ost_scores(
        cat["d"], cat["dt"], cat["f"], cat["ft"], cat["dm"], cat["fm"], units=units
    )
    # Near: every valid truth point within one image size of the centre (units in [-0.5, 1.5]).
    unit = cat["wt"] / (np.concatenate(px) if px else np.ones((0, 2)))[:, None, :]
    near = ~(((unit < -0.5) | (unit > 1.5)).any(-1) & cat["wm"]).any(-1)
    for k in ("SUM", "MSE-D", "MSE-P"):
        scores[f"{k}_near"] = float("nan")
    if near.any():
        part = metrics.ost_scores(
            *(cat[k][near] for k in ("d", "dt", "f", "ft", "dm", "fm")), units=units
        )
        scores.update({f"{k}_near": part[k] for k in ("SUM", "MSE-D", "MSE-P")})
    scores["near_share"] = float(near.mean()) if len(near) else float("nan")
    scores["MSE-P_win"] = metrics.mse_t(cat["w"], cat["wt"], cat["wm"], units)
    scores["SUM_win"] = scores["MSE-D"] + scores["MSE-P_win"]
    w = np.concatenate(world) if world else np.zeros(0)
    scores["world_m"] = float(w.mean()) if len(w) else float("nan")
    scores["loss"] = loss_sum / max(n_windows, 1)
    scores["windows"] = n_windows
    scores["agents"] = int(len(cat["d"]))
    scores["seconds"] = time.perf_counter() - t0
    return scores
