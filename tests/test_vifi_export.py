"""``python -m simgen.export --format ost-pkl`` of a ``--preset vifi`` dataset: ``nearst_gps``,
``interl_gps`` and ``imu`` are the dataset's stored ``gps_nearest_*``, ``gps_interp_*`` and
``imu_*`` columns, read here with plain pyarrow; without those columns, today's layout (the
``gps`` fix in both, zeros for the IMU).
"""

from __future__ import annotations

import pickle

import numpy as np
import pytest
from conftest import read_table, run_generate

from simgen.export import main as export_main

VIFI_FLAGS = ["--preset", "vifi", "--n", "2", "--scenes-per-sim", "2", "--frames", "40"]
VIFI_FLAGS += ["--warmup", "30", "--seed", "5", "--quiet"]
WINDOW = ["--t-obs", "15", "--t-pred", "15", "--stride", "5", "--agents", "0"]
# The public OST loader's IMU order (Vi-Fi's GRAV, LINEAR, Quaternion, MAG, GYRO, ACCEL),
# written out here rather than taken from simgen.
OST_IMU = [f"imu_{g}_{a}" for g in ("grav", "lin") for a in "xyz"]
OST_IMU += [f"imu_quat_{a}" for a in "wxyz"]
OST_IMU += [f"imu_{g}_{a}" for g in ("mag", "gyro", "acc") for a in "xyz"]


# The preset's phones (``gps`` is the nearest fix), and phones whose ``gps`` is the causal
# held fix, so that ``nearst_gps`` must come from the stored nearest column, not from ``gps``;
# with long outages, so that dropped fixes are held.
HELD = '{"by_type": {"pedestrian": [{"type": "white", "sigma": 1.0}, {"type": "dropout", '
HELD += '"fraction": 0.3, "burst": 2.0, "loss_good": 0.0, "loss_bad": 1.0}, {"type": '
HELD += '"lowrate", "hz": 1.0, "mode": "hold"}]}, "default": "clean", "imu": "phone"}'


@pytest.fixture(scope="module", params=["preset", "held"])
def vifi(request, tmp_path_factory):
    out = tmp_path_factory.mktemp("vifi") / "ds"
    noise = ["--noise", HELD] if request.param == "held" else []
    run_generate([*VIFI_FLAGS, *noise, "--out", out])
    return out


def export(ds, tmp_path, *extra):
    out = tmp_path / "vifi.pkl"
    args = [str(ds), "--format", "ost-pkl", "--out", str(out), *WINDOW, *extra]
    assert export_main(args) == 0
    with open(out, "rb") as f:
        return pickle.load(f)


def held(values: np.ndarray, ok: np.ndarray) -> np.ndarray:
    """(L, D) ``values`` with each invalid row replaced by the last valid one before it (the
    first valid one where none is before it; zeros with no valid row), written as a loop."""
    out = values.copy()
    good = np.flatnonzero(ok)
    if not len(good):
        return np.zeros_like(values)
    for k in range(len(values)):
        before = good[good <= k]
        out[k] = values[before[-1] if len(before) else good[0]]
    return out


def stored_tracks(ds):
    """{(scene, agent): {column: (T,) array over the scene's frames}} and each scene's
    {time: frame} and camera position at every frame, read with plain pyarrow."""
    tr = read_table(ds, "tracks").to_pydict()
    fr = read_table(ds, "frames").to_pydict()
    frames = {}
    for s, f, t, x, y in zip(
        *(fr[c] for c in ("scene_id", "frame", "time", "ego_x", "ego_y")), strict=True
    ):
        frames.setdefault(s, {})[round(t, 6)] = (f, x, y)
    agents: dict = {}
    cols = ["gps_nearest_x", "gps_nearest_y", "gps_nearest_valid", "gps_interp_x"]
    cols += ["gps_interp_y", "gps_interp_valid", "imu_valid", *OST_IMU]
    for k, (s, a, f) in enumerate(zip(tr["scene_id"], tr["agent_id"], tr["frame"], strict=True)):
        rows = agents.setdefault((s, a), {})
        for c in cols:
            rows.setdefault(c, {})[f] = tr[c][k]
    return agents, frames


def test_ost_pkl_of_a_vifi_dataset_holds_its_stored_fixes_and_imu(vifi, tmp_path):
    blob = export(vifi, tmp_path)
    agents, frames = stored_tracks(vifi)
    assert blob["video"]
    matched = 0
    differ = False
    for k, video in enumerate(blob["video"]):
        sid = int(video.removeprefix("scene"))
        rows = [frames[sid][round(t, 6)] for t in blob["timestamp"][k]]
        fidx = [r[0] for r in rows]
        origin = np.array(rows[0][1:])  # the camera's position at the window's first frame
        near, interp = blob["nearst_gps"][k].numpy(), blob["interl_gps"][k].numpy()
        imu = blob["imu"][k].numpy()
        assert imu.shape == (len(fidx), near.shape[1], 19)
        ids = []
        for n in range(near.shape[1]):
            found = []
            for (s, a), col in agents.items():
                if s != sid or any(f not in col["gps_nearest_x"] for f in fidx):
                    continue

                def get(c, col=col, fidx=fidx):
                    return np.array([col[c][f] for f in fidx], dtype=float)

                want = {}
                for v in ("nearest", "interp"):
                    xy = np.stack([get(f"gps_{v}_x"), get(f"gps_{v}_y")], -1) - origin
                    want[v] = held(xy, get(f"gps_{v}_valid").astype(bool))
                ok = get("imu_valid").astype(bool)
                want["imu"] = held(np.stack([get(c) for c in OST_IMU], -1), ok)
                if np.allclose(near[:, n], want["nearest"], atol=1e-3, rtol=0) and np.allclose(
                    imu[:, n], want["imu"], rtol=1e-6, atol=1e-5
                ):
                    found.append((a, want))
            assert len(found) == 1, (video, n, len(found))
            a, want = found[0]
            ids.append(a)
            np.testing.assert_allclose(interp[:, n], want["interp"], atol=1e-3, rtol=0)
            differ |= not np.allclose(want["nearest"], want["interp"])
            matched += 1
        assert ids == sorted(ids)  # agents in agent-id order
    assert matched and differ  # held and interpolated fixes are two different tracks


def test_ost_pkl_without_stored_variants_keeps_the_fix_in_both_and_zero_imu(tmp_path):
    ds = tmp_path / "clean"
    run_generate([*VIFI_FLAGS, "--noise", "clean", "--out", ds])
    blob = export(ds, tmp_path)
    tr = read_table(ds, "tracks")
    assert "gps_nearest_x" not in tr.column_names and "imu_acc_x" not in tr.column_names
    assert blob["video"]
    for near, interp, imu in zip(blob["nearst_gps"], blob["interl_gps"], blob["imu"], strict=True):
        assert np.array_equal(near.numpy(), interp.numpy())
        assert not imu.numpy().any()
