"""python -m simgen.export: a dataset's windows in the public pickle layouts, read back by
model.real's loaders and compared with the windows themselves."""

from __future__ import annotations

import pickle

import numpy as np
import torch
from test_model_support import T_OBS, T_PRED, run_module

from model.real import read_jrdb, read_vifi
from simgen.window_index import WindowIndex
from simgen.windows import WindowConfig


def export(sim, tmp_path, fmt, agents):
    out = tmp_path / f"{fmt}.pkl"
    proc = run_module(
        "simgen.export", sim, "--format", fmt, "--out", out, "--t-obs", T_OBS,
        "--t-pred", T_PRED, "--stride", 5, "--agents", agents, "--index-dir", tmp_path / "ix",
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    return out


def test_ost_pkl_holds_every_masked_window_in_the_vifi_layout(sim, tmp_path):
    out = export(sim, tmp_path, "ost-pkl", 0)
    data = pickle.load(open(out, "rb"))
    assert set(data) == {"video", "timestamp", "bbx", "imu", "nearst_gps", "interl_gps"}
    index = WindowIndex(
        sim, "masked", WindowConfig(t_obs=T_OBS, t_pred=T_PRED, stride=5), index_dir=tmp_path / "ix"
    )
    assert len(data["bbx"]) == len(index)
    w = index[0]
    # The exported agents: those present at every frame, in agent-id order.
    agents = [
        (g, c, g.agent_id[c])
        for g in (w.in_sight, w.out_of_sight)
        for c in range(g.n)
        if g.present[:, c].all()
    ]
    agents.sort(key=lambda a: str(a[2]))
    n = len(agents)
    assert isinstance(data["bbx"][0], torch.Tensor)
    assert tuple(data["bbx"][0].shape) == (T_OBS + T_PRED, n, 4)
    assert tuple(data["imu"][0].shape) == (T_OBS + T_PRED, n, 19)
    assert data["video"][0] == f"scene{w.scene_id}"
    # Box [left, top, height, width] of the first agent by id, where it is in sight.
    grp, col, _ = agents[0]
    seen = grp.visible[:, col] & grp.visual_valid[:, col]
    t = int(np.flatnonzero(seen & grp.gps_valid[:, col])[0])
    x1, y1, x2, y2 = grp.box2d[t, col]
    np.testing.assert_allclose(data["bbx"][0][t, 0].numpy(), [x1, y1, y2 - y1, x2 - x1], rtol=1e-5)
    unseen = np.flatnonzero(~seen)
    if len(unseen):
        assert (data["bbx"][0][unseen[0], 0] == -1).all()
    gx, gy = grp.gps[t, col] - w.ego_pose[0, :2]
    np.testing.assert_allclose(data["interl_gps"][0][t, 0].numpy(), [gx, gy], atol=1e-3)
    points, gps, video = read_vifi(out)  # model.real reads it
    assert len(points) == len(index) and video[0] == data["video"][0]


def test_jrdb_pkl_keeps_windows_with_enough_agents(sim, tmp_path):
    out = export(sim, tmp_path, "jrdb-pkl", 3)
    boxes, centres = pickle.load(open(out, "rb"))
    assert len(boxes) == len(centres) >= 1
    assert all(b.shape == (T_OBS + T_PRED, 3, 4) for b in boxes)
    assert all(c.shape == (T_OBS + T_PRED, 3, 3) for c in centres)
    points, _, seq = read_jrdb(out)
    assert len(points) == len(boxes)


def test_export_errors_are_one_sentence(sim, tmp_path):
    proc = run_module("simgen.export", sim, "--format", "ost-pkl", "--out", tmp_path / "x.pkl",
                      "--agents", 99, "--t-obs", T_OBS, "--t-pred", T_PRED, "--index-dir", tmp_path)  # fmt: skip
    assert (
        proc.returncode == 2 and proc.stderr.startswith("error: ") and "--agents 0" in proc.stderr
    )
