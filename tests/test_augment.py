"""model.augment: turning a window's positions keeps every pixel (the true homography, turned
back, still maps the exact positions onto the simulator's projections), a quarter turn by
hand, and model.train --rotate trains reproducibly."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from test_model_support import T_OBS, T_PRED

from model import checkpoint
from model.augment import random_rotation, rotate_batch
from model.data import Collate, window_item
from model.layers import project
from model.train import main as train_main


def pixel_error(b) -> torch.Tensor:
    """Pixels between the true homography's image of each exact position and the
    simulator's projection, where both exist."""
    H = b.H.unsqueeze(1).expand(-1, b.out_pos.shape[1], -1, -1, -1)
    p = project(H, b.out_pos, reach=1e6)
    ok = b.out_vis_ok & b.out_pos_ok & b.out_agent.unsqueeze(-1)
    assert ok.sum() > 0
    return (b.pixels(p) - b.pixels(b.out_vis)).norm(dim=-1)[ok]


@pytest.mark.parametrize("frame", ["world", "ego"])
def test_turned_positions_still_map_onto_the_simulators_pixels(index, frame):
    b = Collate(T_OBS)([window_item(index[k], frame) for k in range(min(4, len(index)))])
    assert float(pixel_error(b).max()) < 0.5
    theta = torch.tensor([0.3, -2.0, math.pi, 5.0][: b.size], dtype=torch.float64)
    r = rotate_batch(b, theta)
    assert float(pixel_error(r).max()) < 0.5
    # the positions did move, by their distance from the origin, and kept their lengths
    ok = b.out_pos_ok & b.out_agent.unsqueeze(-1)
    assert float((r.out_pos - b.out_pos).norm(dim=-1)[ok].max()) > 0.1
    assert torch.allclose(r.in_gps.norm(dim=-1), b.in_gps.norm(dim=-1), atol=1e-5)
    # the images, the masks and the homographies' scale stay as they were
    assert torch.equal(r.out_vis, b.out_vis) and torch.equal(r.in_vis, b.in_vis)
    assert torch.equal(r.out_vis_ok, b.out_vis_ok) and torch.equal(r.in_gps_ok, b.in_gps_ok)
    assert torch.allclose(r.H.norm(dim=(-2, -1)), b.H.norm(dim=(-2, -1)), atol=1e-5)
    # a turned homography with unturned positions no longer fits
    wrong = rotate_batch(b, theta)
    wrong.out_pos = b.out_pos
    assert float(pixel_error(wrong).median()) > 5.0


def test_a_quarter_turn_by_hand():
    b = Collate(2)([window_item_like()])
    r = rotate_batch(b, torch.tensor([math.pi / 2], dtype=torch.float64))
    # (1, 0) -> (0, 1) and (0, 2) -> (-2, 0), counter-clockwise
    assert torch.allclose(r.in_gps[0, 0, 0], torch.tensor([0.0, 1.0]), atol=1e-6)
    assert torch.allclose(r.out_gps[0, 0, 0], torch.tensor([-2.0, 0.0]), atol=1e-6)
    # H = [[1, 0, 0], [0, 1, 0], [0, 0, 1]] sent (x, y) to (x, y): turned, it reads the new
    # (0, 1) back as (1, 0), i.e. H' = [[0, 1, 0], [-1, 0, 0], [0, 0, 1]]
    want = torch.tensor([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    assert torch.allclose(r.H[0, 0], want, atol=1e-6)


def window_item_like() -> dict[str, np.ndarray]:
    """A one-agent, three-frame item: in-sight fix (1, 0), out-of-sight fix (0, 2)."""
    L = 3
    f = np.float32
    item = {
        "in_gps": np.tile(np.array([1.0, 0.0], f), (1, L, 1)),
        "in_gps_ok": np.ones((1, L), bool),
        "in_vis": np.zeros((1, L, 2), f),
        "in_vis_ok": np.ones((1, L), bool),
        "out_gps": np.tile(np.array([0.0, 2.0], f), (1, L, 1)),
        "out_gps_ok": np.ones((1, L), bool),
        "out_vis": np.zeros((1, L, 2), f),
        "out_vis_ok": np.ones((1, L), bool),
        "out_pos": np.tile(np.array([0.0, 2.0], f), (1, L, 1)),
        "out_pos_ok": np.ones((1, L), bool),
        "in_agent": np.ones(1, bool),
        "out_agent": np.ones(1, bool),
        "H": np.tile(np.eye(3, dtype=f), (L, 1, 1)),
        "px": np.array([100.0, 100.0], f),
        "origin": np.zeros(2),
        "m_scale": np.array(1.0, f),
        "key": np.array([0, 0], np.int64),
    }
    return item


def test_random_turns_follow_the_seed(index):
    b = Collate(T_OBS)([window_item(index[k], "world") for k in range(min(3, len(index)))])
    one = random_rotation(b, torch.Generator().manual_seed(5))
    two = random_rotation(b, torch.Generator().manual_seed(5))
    other = random_rotation(b, torch.Generator().manual_seed(6))
    assert torch.equal(one.in_gps, two.in_gps) and not torch.equal(one.in_gps, other.in_gps)


def test_train_with_rotate_is_reproducible_and_differs_from_without(sim, tmp_path):
    def run(name: str, *extra: str) -> dict:
        out = tmp_path / name
        args = ["--data", f"sim:{sim}", "--model", "ost", "--out", str(out), "--epochs", "1",
                "--t-obs", str(T_OBS), "--t-pred", str(T_PRED), "--stride", "5",
                "--frame", "world", "--quiet", "--device", "cpu", "--max-steps", "3", *extra]  # fmt: skip
        assert train_main(args) == 0
        return checkpoint.read(out / "last.pt")

    a, b, plain = run("a", "--rotate"), run("b", "--rotate"), run("plain")
    assert a["rotate"] is True and plain["rotate"] is False  # the checkpoint says how
    sa, sb, sp = a["state_dict"], b["state_dict"], plain["state_dict"]
    assert all(torch.equal(sa[k], sb[k]) for k in sa)
    assert any(not torch.equal(sa[k], sp[k]) for k in sa)
    # bench_model reuses a run only when it was trained with the --rotate asked for
    from bench.bench_model import reusable

    cfg = {"t_obs": T_OBS, "t_pred": T_PRED, "epochs": 1}
    assert reusable(tmp_path / "a", "ost", cfg, rotate=True)
    assert not reusable(tmp_path / "a", "ost", cfg, rotate=False)
    assert reusable(tmp_path / "plain", "ost", cfg) and not reusable(
        tmp_path / "plain", "ost", cfg, rotate=True
    )


def test_a_resumed_run_keeps_its_rotate(sim, tmp_path):
    out = tmp_path / "run"
    base = ["--data", f"sim:{sim}", "--model", "gru", "--out", str(out), "--t-obs", str(T_OBS),
            "--t-pred", str(T_PRED), "--stride", "5", "--quiet", "--device", "cpu"]  # fmt: skip
    assert train_main([*base, "--epochs", "1", "--max-steps", "2", "--rotate"]) == 0
    assert train_main([*base, "--epochs", "2", "--resume"]) == 0  # no --rotate this time
    blob = checkpoint.read(out / "last.pt")
    assert blob["epoch"] == 2 and blob["rotate"] is True
