"""Baselines of the paper's §5 on the same inputs as OST, and :func:`build_model`.

* ``seq`` (vanilla RNN, LSTM, GRU, Transformer): the out-of-sight agent's noisy observed
  track and, per frame, the in-sight pairs' set encoding, through one sequence-to-sequence
  model to the window's visual trajectory (its observed part is the denoised output);
  ``two_stage``: a first model denoises into the image over the observed frames (trained
  by L_denoise), a second one predicts the window from that.
* ``kalman-seq`` (Kalman filter + Transformer): the track smoothed by a constant-velocity
  Kalman/RTS smoother (:mod:`model.kalman`), then the vanilla model.
* ``cv`` (no learning): the Kalman-smoothed track projected through the in-sight pairs'
  least-squares homography of each frame, then constant velocity in the image (the mean
  velocity of the last 10 observed frames).

The oracle-camera upper bound is ``ost`` with ``camera="oracle"`` (:mod:`model.ost`).
"""

from __future__ import annotations

import torch
from torch import nn

from model import kalman
from model.config import ModelConfig
from model.data import Batch
from model.layers import PairEncoder, Seq2Seq, dlt_homography, fill_gaps, project
from model.objective import Output
from model.ost import OSTModel


def _inputs(b: Batch) -> tuple[torch.Tensor, torch.Tensor]:
    """The out-of-sight tracks (B, O, T_obs, 2), gap-filled, and their validity."""
    To = b.t_obs
    ok = b.out_gps_ok[:, :, :To]
    return fill_gaps(b.out_gps[:, :, :To], ok), ok


def _kalman(s: torch.Tensor, ok: torch.Tensor, cfg: ModelConfig) -> torch.Tensor:
    B, O, T, _ = s.shape
    z = s.detach().cpu().numpy().reshape(B * O, T, 2)
    m = ok.detach().cpu().numpy().reshape(B * O, T)
    sm = kalman.smooth(z, m, cfg.kalman_q, cfg.kalman_r).reshape(B, O, T, 2)
    return torch.as_tensor(sm, dtype=s.dtype, device=s.device)


class SeqBaseline(nn.Module):
    """Vanilla (or two-stage, or Kalman-smoothed) sequence model; ``forward(batch)``."""

    trainable = True

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.cfg = cfg
        To, L, d = cfg.t_obs, cfg.length, cfg.d_model
        args = (d, cfg.layers, cfg.heads, cfg.dropout)
        self.pairs = PairEncoder(d)
        if cfg.two_stage:
            self.stage1 = Seq2Seq(cfg.seq, 3 + d, 2, To, To, *args)
            self.stage2 = Seq2Seq(cfg.seq, 2 + d, 2, To, L, *args)
        else:
            self.net = Seq2Seq(cfg.seq, 3 + d, 2, To, L, *args)

    def forward(self, b: Batch) -> Output:
        s, ok = _inputs(b)
        if self.cfg.arch == "kalman-seq":
            s = _kalman(s, ok, self.cfg)
        B, O, To, _ = s.shape
        ctx = self.pairs(*b.in_pairs()).unsqueeze(1).expand(B, O, To, -1)
        x = torch.cat([s, ok.unsqueeze(-1).to(s.dtype), ctx], -1).flatten(0, 1)
        if self.cfg.two_stage:
            v = self.stage1(x)
            full = self.stage2(torch.cat([v, ctx.flatten(0, 1)], -1)).unflatten(0, (B, O))
            denoised = v.unflatten(0, (B, O))
        else:
            full = self.net(x).unflatten(0, (B, O))
            denoised = full[:, :, :To]
        return Output(denoised=denoised, full=full, positions=s if self.cfg.arch != "seq" else None)


class ConstantVelocity(nn.Module):
    """Kalman smoothing, the pairs' least-squares homography per frame, constant velocity."""

    trainable = False

    def __init__(self, cfg: ModelConfig, last: int = 10):
        super().__init__()
        self.cfg, self.last = cfg, last
        self.register_buffer("_device", torch.zeros(0), persistent=False)

    def forward(self, b: Batch) -> Output:
        s, ok = _inputs(b)
        s = _kalman(s, ok, self.cfg)
        B, O, To, _ = s.shape
        H = dlt_homography(*b.in_pairs(), self.cfg.dlt_window, self.cfg.dlt_normalise)
        v = project(H.unsqueeze(1).expand(B, O, To, 3, 3), s, reach=self.cfg.vpp_reach)
        k = min(self.last, To - 1)
        vel = (v[:, :, -1] - v[:, :, -1 - k]) / max(k, 1) if k else torch.zeros_like(v[:, :, -1])
        steps = torch.arange(1, self.cfg.t_pred + 1, device=v.device, dtype=v.dtype)
        future = v[:, :, -1:] + steps[None, None, :, None] * vel.unsqueeze(2)
        return Output(denoised=v, full=torch.cat([v, future], 2), positions=s)


def build_model(cfg: ModelConfig) -> nn.Module:
    """The model ``cfg`` describes (``forward(batch) -> Output``, ``trainable``)."""
    if cfg.arch == "ost":
        return OSTModel(cfg)
    if cfg.arch in ("seq", "kalman-seq"):
        return SeqBaseline(cfg)
    if cfg.arch == "cv":
        return ConstantVelocity(cfg)
    raise ValueError(f"unknown architecture {cfg.arch!r}")
