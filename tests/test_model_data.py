"""model.data and model.real: items from simgen windows (normalisation inverted exactly,
the true homography reproduces the exact projections), batches, splits, and the Vi-Fi and
JRDB pickle layouts built by hand."""

from __future__ import annotations

import pickle

import numpy as np
import pytest
import torch
from test_model_support import T_OBS, T_PRED

from model.data import Collate, DataConfig, open_data, window_item
from model.errors import DataError
from model.layers import project
from model.real import RealWindows, read_jrdb, read_vifi
from simgen.window_index import WindowIndex
from simgen.windows import WindowConfig


def test_items_invert_to_the_windows_pixels_and_metres(index):
    w = index[0]
    item = window_item(w, frame="world")
    n = w.out_of_sight.n
    b = Collate(T_OBS)([item])
    px = b.pixels(b.out_vis)[0, :n].numpy()
    truth = np.swapaxes(w.out_of_sight.center2d, 0, 1)[:n]
    ok = b.out_vis_ok[0, :n].numpy()
    assert ok.any()
    np.testing.assert_allclose(px[ok], truth[ok], rtol=1e-5, atol=1e-3)
    metres = b.metres(b.out_pos)[0, :n].numpy()
    exact = np.swapaxes(w.out_of_sight.pos[..., :2], 0, 1)[:n]
    pok = b.out_pos_ok[0, :n].numpy()
    np.testing.assert_allclose(metres[pok], exact[pok], atol=1e-3)
    gok = b.out_gps_ok[0, :n].numpy()
    gps = b.metres(b.out_gps)[0, :n].numpy()
    np.testing.assert_allclose(gps[gok], np.swapaxes(w.out_of_sight.gps, 0, 1)[:n][gok], atol=1e-3)


def test_ego_frame_items_hold_each_frames_forward_and_left_offsets_from_the_camera(index):
    # a window whose camera heads away from the world x axis (in a grid town, along y)
    w = next(
        index[k] for k in range(len(index)) if np.abs(np.sin(index[k].ego_pose[:, 3])).max() > 0.5
    )
    assert np.ptp(w.ego_pose[:, 0]) + np.ptp(w.ego_pose[:, 1]) > 1.0  # the camera moves
    b = Collate(T_OBS)([window_item(w)])  # auto: ego for a moving camera
    n = w.out_of_sight.n
    got = b.metres(b.out_pos)[0, :n].numpy()  # (n, L, 2)
    pok = b.out_pos_ok[0, :n].numpy()
    checked = 0
    for j in range(n):
        for t in np.flatnonzero(pok[j])[::7]:
            x, y = w.out_of_sight.pos[t, j, :2]
            cx, cy, yaw = w.ego_pose[t, 0], w.ego_pose[t, 1], w.ego_pose[t, 3]
            dx, dy = x - cx, y - cy
            forward = dx * np.cos(yaw) + dy * np.sin(yaw)
            left = -dx * np.sin(yaw) + dy * np.cos(yaw)
            np.testing.assert_allclose(got[j, t], [forward, left], atol=1e-3)
            checked += 1
    assert checked > 3
    # a target the camera images lies ahead of it
    vis = (b.out_vis_ok[0, :n] & b.out_pos_ok[0, :n]).numpy()
    assert vis.any() and (got[vis][:, 0] > 0).all()
    gps = b.metres(b.out_gps)[0, :n].numpy()
    gok = b.out_gps_ok[0, :n].numpy() & pok
    err = np.linalg.norm(gps - got, axis=-1)[gok]
    world_err = np.linalg.norm(
        np.swapaxes(w.out_of_sight.gps - w.out_of_sight.pos[..., :2], 0, 1)[:n], axis=-1
    )[gok]
    np.testing.assert_allclose(err, world_err, atol=1e-3)  # a rigid motion per frame


def test_the_true_homography_maps_exact_positions_onto_the_exact_projections(index):
    b = Collate(T_OBS)([window_item(index[k]) for k in range(min(4, len(index)))])
    p = project(b.H.unsqueeze(1).expand(-1, b.out_pos.shape[1], -1, -1, -1), b.out_pos, reach=1e6)
    ok = b.out_vis_ok & b.out_pos_ok & b.out_agent.unsqueeze(-1)
    err = (b.pixels(p) - b.pixels(b.out_vis)).norm(dim=-1)[ok]
    assert ok.sum() > 0
    assert float(err.max()) < 0.5  # pixels (ground height constant within the window)


def test_batches_pad_agents_and_move_to_a_device(index):
    items = [window_item(index[k]) for k in range(min(3, len(index)))]
    b = Collate(T_OBS)(items).to("cpu")
    A = max(it["in_agent"].shape[0] for it in items)
    assert b.in_gps.shape == (len(items), A, T_OBS + T_PRED, 2)
    assert int(b.in_agent.sum()) == sum(int(it["in_agent"].sum()) for it in items)
    assert b.in_gps.dtype == torch.float32 and b.in_agent.dtype == torch.bool


def test_sim_splits_share_no_scene_and_cover_the_index(sim, tmp_path):
    cfg = DataConfig(
        spec=f"sim:{sim}", t_obs=T_OBS, t_pred=T_PRED, stride=5, index_dir=str(tmp_path)
    )
    parts = {s: open_data(cfg, s) for s in ("train", "valid", "test")}
    scenes = {s: set(d.index.scene_ids().tolist()) for s, d in parts.items()}
    assert not (scenes["train"] & scenes["valid"]) and not (scenes["train"] & scenes["test"])
    full = WindowIndex(
        sim, "masked", WindowConfig(t_obs=T_OBS, t_pred=T_PRED, stride=5), index_dir=tmp_path
    )
    assert sum(len(d) for d in parts.values()) == len(full)


def test_masked_draws_repeat_training_windows_with_other_targets_and_leave_valid_alone(
    sim, tmp_path
):
    cfg = DataConfig(
        spec=f"sim:{sim}", t_obs=T_OBS, t_pred=T_PRED, stride=5, index_dir=str(tmp_path)
    )
    one, three = cfg, DataConfig(**{**cfg.__dict__, "masked_draws": 3})
    t1, t3 = open_data(one, "train"), open_data(three, "train")
    n = len(t1)
    assert len(t3) == 3 * n
    assert len(open_data(three, "valid")) == len(open_data(one, "valid"))
    # the first draw is index_seed's, item for item; the others hide other agents
    firsts = [t3[k] for k in range(n)]
    assert all(np.array_equal(a["out_vis"], t1[k]["out_vis"]) for k, a in enumerate(firsts))
    assert all(np.array_equal(t3[k]["key"], t3[n + k]["key"]) for k in range(n))
    hidden = {
        d: [tuple(np.round(t3[d * n + k]["out_vis"][0, 0], 6)) for k in range(n)] for d in range(3)
    }
    assert hidden[0] != hidden[1] and hidden[0] != hidden[2]
    with pytest.raises(DataError, match="masked_draws must be 1 or more"):
        open_data(DataConfig(**{**cfg.__dict__, "masked_draws": 0}), "train")


def test_too_short_scenes_and_missing_datasets_say_so(sim, tmp_path):
    with pytest.raises(DataError, match="scenes of 60 frames, fewer than"):
        open_data(DataConfig(spec=f"sim:{sim}", t_obs=50, t_pred=50), "train")
    with pytest.raises(DataError, match="no simgen dataset"):
        open_data(DataConfig(spec=f"sim:{tmp_path}"), "train")
    with pytest.raises(DataError, match="KIND:PATH"):
        open_data(DataConfig(spec="csv:x"), "train")


# -- Vi-Fi and JRDB layouts ------------------------------------------------------------
def vifi_file(path, n_seq=4, per_seq=2, L=12, N=3):
    """A dict of window lists in the Vi-Fi layout (torch tensors, as the public pickle)."""
    g = np.random.default_rng(0)
    data = {k: [] for k in ("video", "timestamp", "bbx", "imu", "nearst_gps", "interl_gps")}
    for s in range(n_seq):
        for _ in range(per_seq):
            box = np.stack(
                [g.uniform(0, 1000, (L, N)), g.uniform(0, 500, (L, N)),
                 np.full((L, N), 100.0), np.full((L, N), 40.0)], -1,
            )  # fmt: skip  # left, top, height, width
            gps = g.normal(0, 5, (L, N, 2))
            data["video"].append(f"seq{s}")
            data["timestamp"].append(list(range(L)))
            data["bbx"].append(torch.tensor(box))
            data["imu"].append(torch.zeros(L, N, 19))
            data["nearst_gps"].append(torch.tensor(gps))
            data["interl_gps"].append(torch.tensor(gps))
    data["bbx"][0][2, 1] = -1.0  # agent 1 missing at frame 2
    with open(path, "wb") as f:
        pickle.dump(data, f)
    return data


def test_vifi_boxes_become_bottom_centres_and_missing_ones_nan(tmp_path):
    data = vifi_file(tmp_path / "vifi.pkl")
    points, gps, video = read_vifi(tmp_path / "vifi.pkl")
    left, top, h, w = data["bbx"][0][5, 0].tolist()
    np.testing.assert_allclose(points[0][5, 0], [left + w / 2, top + h])  # bottom centre
    assert np.isnan(points[0][2, 1]).all()
    assert video[:3] == ["seq0", "seq0", "seq1"]
    np.testing.assert_allclose(gps[3], data["interl_gps"][3].numpy())


def test_vifi_items_are_normalised_as_documented_and_split_by_video(tmp_path):
    data = vifi_file(tmp_path / "vifi.pkl", n_seq=10)
    parts = {
        s: RealWindows(tmp_path / "vifi.pkl", "vifi", s, t_obs=6, t_pred=6)
        for s in ("train", "valid", "test")
    }
    videos = {s: {data["video"][k] for _, _, k in p.windows} for s, p in parts.items()}
    assert videos["train"] and videos["valid"] and videos["test"]
    assert not (videos["train"] & videos["valid"]) and not (videos["valid"] & videos["test"])
    assert not (videos["train"] & videos["test"])
    assert sum(len(p.windows) for p in parts.values()) == len(data["video"])
    it = parts["train"][0]
    _, a = parts["train"].items[0]
    k = parts["train"].windows[0][2]
    left, top, h, w = data["bbx"][k][0, a].tolist()
    np.testing.assert_allclose(it["out_vis"][0, 0] * 2048, [left + w / 2, top + h], rtol=1e-5)
    g = data["interl_gps"][k].numpy()
    origin = g[:6].reshape(-1, 2).mean(0)  # mean of all observed fixes
    np.testing.assert_allclose(it["out_gps"][0, 3] * 50 + origin, g[3, a], atol=1e-4)
    assert it["in_agent"].sum() == 2  # N = 3: the other two are in sight


def test_jrdb_runs_of_overlapping_windows_are_one_sequence(tmp_path):
    g = np.random.default_rng(2)
    frames = g.uniform(10, 400, (40, 2, 4))  # one recording: 40 frames, 2 agents
    frames[..., 2:] = [50.0, 120.0]  # width, height
    boxes = [frames[0:12], frames[6:18], frames[20:32]]  # windows 0 and 1 overlap
    centres = [g.normal(0, 3, (12, 2, 3)) for _ in boxes]
    with open(tmp_path / "jrdb.pkl", "wb") as f:
        pickle.dump((boxes, centres), f)
    points, gps, seq = read_jrdb(tmp_path / "jrdb.pkl")
    assert seq == ["run0", "run0", "run1"]
    x, y, w, h = boxes[2][4, 1]
    np.testing.assert_allclose(points[2][4, 1], [x + w / 2, y + h])


def test_bad_pickles_say_what_is_wrong(tmp_path):
    with pytest.raises(DataError, match="no such pickle"):
        RealWindows(tmp_path / "none.pkl", "vifi", "train")
    (tmp_path / "junk.pkl").write_bytes(b"not a pickle")
    with pytest.raises(DataError, match="not a readable pickle"):
        read_vifi(tmp_path / "junk.pkl")
    vifi_file(tmp_path / "vifi.pkl")
    with pytest.raises(DataError, match="not a JRDB-layout pickle"):
        read_jrdb(tmp_path / "vifi.pkl")
    with open(tmp_path / "tuple.pkl", "wb") as f:
        pickle.dump(([np.zeros((5, 2, 4))], [np.zeros((5, 2, 3))]), f)
    with pytest.raises(DataError, match="not a Vi-Fi-layout pickle"):
        read_vifi(tmp_path / "tuple.pkl")
    with pytest.raises(DataError, match="fewer than --t-obs"):
        RealWindows(tmp_path / "vifi.pkl", "vifi", "train", t_obs=10, t_pred=10)
    with open(tmp_path / "flat.pkl", "wb") as f:
        pickle.dump(([np.zeros((5, 4))], [np.zeros((5, 3))]), f)
    with pytest.raises(DataError, match=r"expected \[L, N, 4\]"):
        read_jrdb(tmp_path / "flat.pkl")


def _with_target_points(w, points):
    """``w`` with its first target's visual track set to ``points`` (frame -> (u, v) px) at
    those frames, each present and in front of the camera."""
    import dataclasses

    outs = w.out_of_sight
    c2, vv = outs.center2d.copy(), outs.visual_valid.copy()
    for t, uv in points.items():
        c2[t, 0], vv[t, 0] = uv, True
    outs = dataclasses.replace(outs, center2d=c2, visual_valid=vv)
    return dataclasses.replace(w, out_of_sight=outs)


def test_masked_targets_are_scored_where_their_point_lies_in_the_image(index):
    """Truth ``image`` (the masked default) keeps a target's frames whose point is inside the
    W x H image, as a real annotation; ``front`` keeps every frame in front of the camera."""
    w = index[0]
    W, H = w.image_size
    points = {
        0: (W / 2, H / 2),  # inside
        1: (W + 500.0, H / 2),  # beside the camera: right of the image
        2: (-10.0, 5.0),  # just left of it
        3: (W - 0.5, H - 0.5),  # the last pixel, inside
        4: (100.0, H + 3000.0),  # below it
    }
    w = _with_target_points(w, points)
    got = {
        truth: window_item(w, truth=truth)["out_vis_ok"][0, :5].tolist()
        for truth in ("auto", "image", "front")
    }
    assert got["image"] == [True, False, False, True, False]
    assert got["auto"] == got["image"]  # a masked window
    assert got["front"] == [True] * 5
    import dataclasses

    natural = dataclasses.replace(w, protocol="natural")  # targets out of view by definition
    assert window_item(natural)["out_vis_ok"][0, :5].tolist() == [True] * 5
    with pytest.raises(DataError, match="unknown truth 'box'"):
        window_item(w, truth="box")


def test_a_checkpoint_from_before_the_truth_setting_scores_every_frame_in_front(tmp_path):
    from model import checkpoint
    from model.baselines import build_model
    from model.config import model_config

    model = build_model(model_config("cv", t_obs=T_OBS, t_pred=T_PRED))
    checkpoint.save(tmp_path / "a.pt", model, DataConfig(), epoch=1)
    blob = checkpoint.read(tmp_path / "a.pt")
    assert checkpoint.data_config(blob).truth == "auto"
    del blob["data_config"]["truth"]
    assert checkpoint.data_config(blob).truth == "front"
    assert checkpoint.data_config(blob, truth="image").truth == "image"
