"""Shared helpers of the model tests (no tests here): a small generated sim dataset, kept
once per session, and hand-made batches."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
T_OBS, T_PRED = 20, 20
# 4 scenes of 60 frames: room for windows of 20 + 20 frames.
SIM_FLAGS = ["--n", "4", "--frames", "60", "--t-obs", "20", "--t-pred", "20",
             "--scenes-per-sim", "2", "--warmup", "60", "--seed", "5", "--quiet"]  # fmt: skip


def env() -> dict[str, str]:
    return dict(os.environ, PYTHONPATH=str(ROOT))


def sim_dataset(base: Path) -> Path:
    """The session's small dataset under ``base`` (made on first use; read-only)."""
    out = base / "model-sim"
    if not (out / "manifest.json").is_file():
        subprocess.run(
            [sys.executable, "-m", "simgen.generate", *SIM_FLAGS, "--out", str(out)],
            cwd=ROOT, env=env(), check=True, capture_output=True, timeout=300,
        )  # fmt: skip
    return out


def masked_index(sim: Path, index_dir: Path):
    """The masked window index of :func:`sim_dataset`'s dataset, windows every 5 frames."""
    from simgen.window_index import SplitConfig, WindowIndex
    from simgen.windows import WindowConfig

    cfg = WindowConfig(t_obs=T_OBS, t_pred=T_PRED, stride=5)
    return WindowIndex(sim, "masked", cfg, split=SplitConfig(), index_dir=index_dir)


def run_module(module: str, *args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", module, *map(str, args)],
        cwd=ROOT, env=env(), capture_output=True, text=True, timeout=timeout,
    )  # fmt: skip


def hand_batch(B=2, A=3, O=2, t_obs=6, t_pred=4, seed=0, H=None, noise=0.0):
    """A Batch whose visual tracks are the exact projection of the positions through ``H``
    (3, 3) (default an affine camera), GPS = positions + ``noise`` Gaussian; agent masks with
    one padding slot on each side of window 1; every frame valid."""
    from model.data import Batch

    g = np.random.default_rng(seed)
    L = t_obs + t_pred
    if H is None:
        H = np.array([[0.4, 0.1, 0.5], [-0.05, 0.3, 0.6], [0.0, 0.0, 1.0]])
    Hn = H / np.linalg.norm(H)

    def tracks(n):
        start = g.uniform(-0.5, 0.5, (B, n, 1, 2))
        vel = g.uniform(-0.02, 0.02, (B, n, 1, 2))
        pos = start + vel * np.arange(L)[None, None, :, None]
        q = np.concatenate([pos, np.ones((B, n, L, 1))], -1) @ H.T
        vis = q[..., :2] / q[..., 2:]
        return pos, vis, pos + noise * g.standard_normal(pos.shape)

    ip, iv, ig = tracks(A)
    op, ov, og = tracks(O)
    in_agent = np.ones((B, A), bool)
    out_agent = np.ones((B, O), bool)
    in_agent[1, -1] = out_agent[1, -1] = False
    t = lambda a: torch.tensor(a, dtype=torch.float32)  # noqa: E731
    ones = lambda n: torch.ones((B, n, L), dtype=torch.bool)  # noqa: E731
    return Batch(
        in_gps=t(ig), in_gps_ok=ones(A), in_vis=t(iv), in_vis_ok=ones(A),
        out_gps=t(og), out_gps_ok=ones(O), out_vis=t(ov), out_vis_ok=ones(O),
        out_pos=t(op), out_pos_ok=ones(O),
        in_agent=torch.tensor(in_agent), out_agent=torch.tensor(out_agent),
        H=t(np.broadcast_to(Hn, (B, L, 3, 3)).copy()),
        px=t(np.tile([640.0, 480.0], (B, 1))),
        origin=torch.zeros((B, 2), dtype=torch.float64),
        m_scale=t(np.full(B, 50.0)),
        key=torch.zeros((B, 2), dtype=torch.int64),
        t_obs=t_obs,
    )  # fmt: skip
