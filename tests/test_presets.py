"""The sim-to-real presets: ``--preset jrdb`` (walking robot, rig, panorama) and ``vifi``.

Stored columns are read with plain pyarrow and re-projected here, with the formulas the
README documents, independently of simgen's projection code.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from conftest import read_table, run_generate

from simgen.config import GeneratorConfig, apply_preset
from simgen.generate import main

JRDB_FLAGS = ["--preset", "jrdb", "--n", "2", "--scenes-per-sim", "2", "--frames", "45"]
JRDB_FLAGS += ["--warmup", "30", "--seed", "3"]


@pytest.fixture(scope="module")
def jrdb(tmp_path_factory):
    out = tmp_path_factory.mktemp("jrdb") / "ds"
    run_generate([*JRDB_FLAGS, "--out", out])
    return out


def corners(t: dict) -> np.ndarray:
    """(R, 8, 3) box corners of every row, from the stored x, y, z, heading and size."""
    c, s = np.cos(t["heading"]), np.sin(t["heading"])
    out = []
    for z in (0.0, 1.0):
        for a, b in ((1, 1), (1, -1), (-1, -1), (-1, 1)):
            dl, dw = a * t["length"] / 2, b * t["width"] / 2
            out.append(
                np.stack(
                    [t["x"] + dl * c - dw * s, t["y"] + dl * s + dw * c, t["z"] + z * t["height"]],
                    -1,
                )
            )
    return np.stack(out, axis=1)


def tracks_with_frames(root):
    tr = read_table(root, "tracks").to_pydict()
    fr = read_table(root, "frames").to_pydict()
    key = {(s, f): k for k, (s, f) in enumerate(zip(fr["scene_id"], fr["frame"], strict=True))}
    rows = np.array([key[(s, f)] for s, f in zip(tr["scene_id"], tr["frame"], strict=True)])
    t = {c: np.array(v, dtype=float) for c, v in tr.items() if c not in ("agent_id", "agent_type")}
    return t, {c: np.array(v, dtype=float)[rows] for c, v in fr.items()}


def test_jrdb_scenes_have_the_rig_panorama_and_frame_rate(jrdb):
    scenes = read_table(jrdb, "scenes").to_pylist()
    assert {(s["fps"], s["width"], s["height"]) for s in scenes} == {(15.0, 752, 480)}
    cams = json.loads(scenes[0]["cameras"])
    assert [c["width"] for c in cams["rig"]] == [752] * 5
    assert cams["panorama"] == {
        "width": 3760, "height": 480, "fu": 3760 / (2 * math.pi), "fv": 3760 / (2 * math.pi),
        "cx": 1880.0, "cy": 240.0,
    }  # fmt: skip
    manifest = json.loads((jrdb / "manifest.json").read_text())
    assert manifest["config"]["traffic"]["ego_kind"] == "robot"
    # the robot walks: about 1 m/s, the camera 1.2 m up and level
    _, fr = tracks_with_frames(jrdb)
    f = read_table(jrdb, "frames").to_pydict()
    x, y, sid = (np.array(f[c]) for c in ("ego_x", "ego_y", "scene_id"))
    same = np.diff(sid) == 0
    speed = np.hypot(np.diff(x), np.diff(y))[same] * 15.0
    assert 0.5 < np.median(speed) <= 1.05 and speed.max() < 2.0
    assert set(f["ego_z"]) == {1.2} and set(f["ego_pitch"]) == {0.0}


def test_panorama_pixels_from_stored_columns(jrdb):
    t, fr = tracks_with_frames(jrdb)
    cams = json.loads(
        pq.read_table(next((jrdb / "scenes").glob("*.parquet"))).column("cameras")[0].as_py()
    )
    W, H, fu, fv, cx, cy = (
        cams["panorama"][k] for k in ("width", "height", "fu", "fv", "cx", "cy")
    )
    E = fr["extrinsic"].reshape(-1, 3, 4)

    def pano(p):  # p (R, k, 3) -> u, v, rho (R, k)
        q = np.einsum("rij,rkj->rki", E[:, :, :3], p) + E[:, None, :, 3]
        rho = np.hypot(q[..., 0], q[..., 2])
        u = np.mod(cx - fu * np.arctan2(-q[..., 0], q[..., 2]), W)
        return np.where(u >= W, u - W, u), cy + fv * q[..., 1] / rho, rho

    u, v, rho = pano(np.stack([t["x"], t["y"], t["z"]], -1)[:, None])
    np.testing.assert_allclose(t["pano_u"], u[:, 0], atol=1e-6)
    np.testing.assert_allclose(t["pano_v"], v[:, 0], atol=1e-6)
    np.testing.assert_allclose(t["pano_range"], rho[:, 0], rtol=1e-12)
    cu, cv, _ = pano(corners(t))
    # corners' columns unwrapped about the reference point's, then x1 moved into [0, W)
    d = np.mod(cu - t["pano_u"][:, None] + W / 2, W) - W / 2
    x1 = t["pano_u"] + d.min(1)
    x1 = np.where(x1 < 0, x1 + W, x1)
    ok = np.isfinite(t["pano_x1"])
    assert ok.mean() > 0.9
    np.testing.assert_allclose(t["pano_x1"][ok], x1[ok], atol=1e-6)
    np.testing.assert_allclose(
        (t["pano_x2"] - t["pano_x1"])[ok], (d.max(1) - d.min(1))[ok], atol=1e-6
    )
    np.testing.assert_allclose(t["pano_y1"][ok], cv.min(1)[ok], atol=1e-6)
    np.testing.assert_allclose(t["pano_y2"][ok], cv.max(1)[ok], atol=1e-6)
    assert (t["pano_x1"][ok] >= 0).all() and (t["pano_x1"][ok] < W).all()
    vis = t["pano_visible"].astype(bool)
    assert vis.any() and (t["pano_in_fov"].astype(bool) | ~vis).all()
    assert (rho[vis, 0] <= 30.0).all() and ((v[vis, 0] >= 0) & (v[vis, 0] < H)).all()
    # the panorama sees all around: more agents than the front camera
    assert vis.sum() > 2 * t["visible"].sum()


def test_rig_pixels_from_stored_matrices(jrdb):
    t, fr = tracks_with_frames(jrdb)
    X = np.stack([t["x"], t["y"], t["z"], np.ones_like(t["x"])], -1)
    for k in range(1, 5):
        P = fr[f"rig{k}_P"].reshape(-1, 3, 4)
        w = np.einsum("rij,rj->ri", P, X)
        front = w[:, 2] > 0.5
        np.testing.assert_allclose(t[f"rig{k}_u"][front], (w[front, 0] / w[front, 2]), atol=1e-6)
        np.testing.assert_allclose(t[f"rig{k}_v"][front], (w[front, 1] / w[front, 2]), atol=1e-6)
        np.testing.assert_allclose(t[f"rig{k}_depth"], w[:, 2], atol=1e-9)
        E = fr[f"rig{k}_extrinsic"].reshape(-1, 3, 4)
        np.testing.assert_allclose(
            np.einsum("ij,rjk->rik", [[485, 0, 376], [0, 485, 240], [0, 0, 1]], E), P, atol=1e-9
        )


def test_reader_round_trips_the_extra_cameras(jrdb):
    from simgen.dataset import Dataset

    sc = Dataset(jrdb)[0]
    assert sc.cameras["panorama"]["width"] == 3760 and len(sc.cameras["rig"]) == 5
    assert sc.frame_extras["rig2_P"].shape == (45, 12)
    assert sc.extras["pano_visible"].dtype == bool and sc.extras["pano_u"].shape == sc.visible.shape


def test_preset_configs():
    j = apply_preset(GeneratorConfig(), "jrdb").validate()
    assert (j.fps, j.frames, j.camera.mount.height, j.traffic.ego_kind) == (15.0, 300, 1.2, "robot")
    assert j.noise.by_type["pedestrian"] == "phone" and j.noise.lidar == "lidar"
    v = apply_preset(GeneratorConfig(), "vifi").validate()
    assert v.camera.intrinsics == "zed-hd720" and v.noise.imu == "phone" and v.fps == 10.0
    from simgen.camera import INTRINSICS_PRESETS

    z = INTRINSICS_PRESETS["zed-hd720"]
    assert (z.fx, z.fy, z.cx, z.cy, z.width, z.height) == (
        528.365,
        527.925,
        638.925,
        359.28,
        1280,
        720,
    )
    # the default's manifest config names none of the new fields
    d = GeneratorConfig().to_dict()
    assert (
        "rig" not in d["camera"]
        and "panorama" not in d["camera"]
        and "ego_kind" not in d["traffic"]
    )


@pytest.mark.parametrize(
    "flag, message",
    [
        ("traffic.ego_kind=boat", "unknown traffic.ego_kind 'boat'"),
        ("camera.rig=ring9", "unknown camera rig 'ring9'"),
        ("camera.panorama=fisheye", "unknown panorama 'fisheye'"),
        ("camera.mount.heigth=1.5", "unknown option(s) heigth for Mount"),
        ("camera.far.x=1", "camera.far has no fields to set"),
        ("camera.mount=1.5", "as camera.mount.FIELD=VALUE"),
        ("camera.mount.height=high", "camera.mount.height is of type float"),
    ],
)
def test_bad_camera_settings_are_one_sentence(flag, message, capsys, tmp_path):
    assert main(["--n", "1", "--out", str(tmp_path / "x"), "--set", flag]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err and len(err.strip().splitlines()) == 1


def test_the_jrdb_mount_height_is_set_with_set(tmp_path):
    out = tmp_path / "ds"
    flags = ["--preset", "jrdb", "--n", "1", "--frames", "30", "--warmup", "30", "--seed", "4"]
    run_generate([*flags, "--set", "camera.mount.height=1.5", "--out", out])
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["config"]["camera"]["mount"]["height"] == 1.5
    t, fr = tracks_with_frames(out)
    # flat ground: every camera (rig and panorama share the mount) is 1.5 m over the agents'
    # ground points, which the panorama puts fv * 1.5 / range below its centre row
    np.testing.assert_allclose(fr["ego_z"] - t["z"], 1.5, atol=1e-9)
    pano = json.loads(read_table(out, "scenes").to_pylist()[0]["cameras"])["panorama"]
    ok = np.isfinite(t["pano_v"])
    assert ok.sum() > 100
    want = pano["cy"] + pano["fv"] * 1.5 / t["pano_range"][ok]
    np.testing.assert_allclose(t["pano_v"][ok], want, atol=1e-6)


def test_a_robot_has_no_escorts(capsys, tmp_path):
    args = ["--n", "1", "--out", str(tmp_path / "x"), "--set", "traffic.ego_kind=robot"]
    assert main(args) == 2
    assert "set traffic.escorts=0" in capsys.readouterr().err


def test_jrdb_pkl_of_a_jrdb_dataset_is_in_panorama_pixels_and_the_robot_frame(jrdb, tmp_path):
    import pickle

    from simgen.export import main as export_main

    out = tmp_path / "jrdb.pkl"
    args = [str(jrdb), "--format", "jrdb-pkl", "--out", str(out), "--t-obs", "10"]
    assert export_main([*args, "--t-pred", "10", "--stride", "5", "--agents", "0"]) == 0
    boxes, centres = pickle.load(open(out, "rb"))
    assert boxes and all(b.shape[0] == 20 and b.shape[2] == 4 for b in boxes)
    t, fr = tracks_with_frames(jrdb)
    # every exported box is a stored panorama box [left, top, width, height]
    stored = np.stack(
        [t["pano_x1"], t["pano_y1"], t["pano_x2"] - t["pano_x1"], t["pano_y2"] - t["pano_y1"]], -1
    ).astype(np.float32)
    seen = np.concatenate([b.reshape(-1, 4) for b in boxes])
    seen = seen[seen[:, 2] > 0]
    assert len(seen) and (seen[:, 0] + seen[:, 2] > 752).any()  # wider than the front camera
    keys = {tuple(r) for r in np.round(stored[np.isfinite(stored).all(1)], 2)}
    assert all(tuple(r) in keys for r in np.round(seen, 2))
    # every centre is a stored lidar centre in the robot's frame at its frame: x ahead, y left
    dx, dy = t["lidar_x"] - fr["ego_x"], t["lidar_y"] - fr["ego_y"]
    c, s = np.cos(fr["ego_yaw"]), np.sin(fr["ego_yaw"])
    robot = np.stack([c * dx + s * dy, -s * dx + c * dy], -1).astype(np.float32)
    keys = {tuple(r) for r in np.round(robot, 2)}
    got = np.concatenate([x.reshape(-1, 3) for x in centres])
    assert all(tuple(r) in keys for r in np.round(got[:, :2], 2))
    np.testing.assert_allclose(got[:, 2], -1.2, atol=1e-6)  # ground below the 1.2 m rig


def test_view_panorama_needs_a_panorama(tiny_dataset, tmp_path, capsys):
    from simgen.export import main as export_main

    args = [str(tiny_dataset), "--format", "jrdb-pkl", "--out", str(tmp_path / "x.pkl")]
    assert export_main([*args, "--view", "panorama"]) == 2
    err = capsys.readouterr().err
    assert "has no panorama" in err and len(err.strip().splitlines()) == 1


def test_bench_presets_statistics_by_hand(tmp_path):
    import pickle
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from bench.bench_presets import read_layout, window_stats

    # one JRDB-layout window, 30 frames, 2 agents: agent 0 walks 1.5 m/s straight out from
    # the robot from 10 m (its box bottom where a 1.2 m camera puts the ground), agent 1
    # stands at 4 m, out of sight
    F, L = 3760 / (2 * math.pi), 30
    r = 10.0 + 1.5 * np.arange(L) / 15.0
    boxes = np.full((L, 2, 4), -1.0, np.float32)
    bottom = 240 + F * 1.2 / r
    boxes[:, 0] = np.stack(
        [np.full(L, 1870.0), bottom - 50, np.full(L, 20.0), np.full(L, 50.0)], -1
    )
    centres = np.zeros((L, 2, 3), np.float32)
    centres[:, 0, 0], centres[:, 1, 0] = r, 4.0
    path = tmp_path / "j.pkl"
    pickle.dump(([boxes], [centres]), open(path, "wb"))
    row = window_stats("jrdb", *read_layout("jrdb", path))
    assert row["agents/window"] == "2.0" and row["in sight"] == "50%"
    assert row["speed m/s"] == "0.75"  # the median of the two agents' 1.5 and 0 m/s
    assert row["implied camera height m"] == "1.20"
    assert row["box h px by range 0-5/5-10/10-20/20-30/30+ m"] == "-/-/50/-/-"


def test_jrdb_same_seed_same_dataset_whatever_the_workers(jrdb, tmp_path):
    from conftest import assert_same_dataset

    other = tmp_path / "again"
    run_generate([*JRDB_FLAGS, "--out", other, "--workers", "2", "--scenes-per-sim", "1"])
    one = tmp_path / "one"
    run_generate([*JRDB_FLAGS, "--out", one, "--scenes-per-sim", "1"])
    assert_same_dataset(one, other)
