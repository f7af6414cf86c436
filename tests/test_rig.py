"""The JRDB-like camera rig against projections worked out by hand, and against the panorama.

The mount sits at the origin, 1.2 m up, heading east (+x), level. Camera k of the ring
looks 72 k degrees counter-clockwise of the heading (0, 72, 144, -144, -72); each is a
752 x 480 pinhole with fx = fy = 485, cx = 376, cy = 240.
"""

import math

import numpy as np
import pytest

from simgen import camera as cam
from simgen import panorama as pano
from simgen import rig

RING = rig.get_rig("jrdb")
POSE = np.array([[0.0, 0.0, 1.2, 0.0, 0.0, 0.0]])
PED = np.array([0.3, 0.5, 1.72])
T36 = 485.0 * math.tan(math.radians(36.0))  # 352.37 px: a point 36 degrees off an axis


def at(azimuth_deg, dist=10.0, z=1.2):
    a = math.radians(azimuth_deg)
    return [dist * math.cos(a), dist * math.sin(a), z]


def label(points):
    pos = np.array(points, float)
    N = len(pos)
    rows = rig.Rows(
        np.arange(N), np.zeros(N, int), (1, N), pos, np.zeros(N), np.repeat(PED[None], N, 0)
    )
    ext = cam.extrinsics(POSE)
    tracks, frames, desc = rig.label_views(
        RING, pano.Panorama(), POSE, ext, rows, (0.5, 30.0, 0.5), None
    )
    # camera 0 is the scene's own camera, labelled as the contract columns
    c0, _, d0 = cam.project_box_rows(
        cam.projection_matrices(RING[0].intrinsics.K, ext).repeat(N, 0),
        pos,
        np.zeros(N),
        np.repeat(PED[None], N, 0),
    )
    return tracks, frames, desc, c0, d0


def test_the_ring():
    assert [round(math.degrees(c.yaw)) for c in RING] == [0, 72, 144, -144, -72]
    assert all(c.intrinsics == cam.INTRINSICS_PRESETS["jrdb-752"] for c in RING)


def test_a_point_on_a_cameras_axis_hits_its_principal_point():
    tracks, *_ = label([at(72.0)])
    assert tracks["rig1_u"][0, 0] == pytest.approx(376.0, abs=1e-9)
    assert tracks["rig1_v"][0, 0] == pytest.approx(240.0, abs=1e-9)
    assert tracks["rig1_depth"][0, 0] == pytest.approx(10.0)
    assert tracks["rig1_visible"][0, 0] and not tracks["rig4_in_fov"][0, 0]


def test_neighbours_overlap_half_way_between_them():
    tracks, _, _, c0, d0 = label([at(36.0)])
    assert c0[0, 0] == pytest.approx(376.0 - T36)  # left of camera 0's centre
    assert tracks["rig1_u"][0, 0] == pytest.approx(376.0 + T36)  # right of camera 1's
    assert d0[0] == pytest.approx(10.0 * math.cos(math.radians(36.0)))
    assert tracks["rig1_depth"][0, 0] == pytest.approx(d0[0])
    assert tracks["rig1_in_fov"][0, 0]


def test_a_point_straight_behind_is_seen_by_the_two_rear_cameras():
    tracks, *_ = label([at(180.0)])
    assert tracks["rig2_u"][0, 0] == pytest.approx(376.0 - T36)  # 36 degrees left of 144
    assert tracks["rig3_u"][0, 0] == pytest.approx(376.0 + T36)  # 36 degrees right of -144
    assert tracks["rig2_visible"][0, 0] and tracks["rig3_visible"][0, 0]
    assert not tracks["rig1_in_fov"][0, 0] and not tracks["rig4_in_fov"][0, 0]
    assert tracks["pano_u"][0, 0] == pytest.approx(0.0, abs=1e-9)  # the panorama's seam


def test_rig_matrices_by_hand():
    _, frames, desc, *_ = label([at(0.0)])
    y = math.radians(72.0)
    # rows: right (sin y, -cos y, 0), down (0, 0, -1), forward (cos y, sin y, 0); t = -R c
    R = np.array([[math.sin(y), -math.cos(y), 0], [0, 0, -1], [math.cos(y), math.sin(y), 0]])
    Rt = np.hstack([R, -R @ np.array([[0.0], [0.0], [1.2]])])
    np.testing.assert_allclose(frames["rig1_extrinsic"][0], Rt.ravel(), atol=1e-12)
    K = np.array([[485.0, 0, 376.0], [0, 485.0, 240.0], [0, 0, 1]])
    np.testing.assert_allclose(frames["rig1_P"][0], (K @ Rt).ravel(), atol=1e-9)
    assert desc["rig"][1]["K"] == K.ravel().tolist() and desc["rig"][1]["yaw"] == pytest.approx(y)
    assert desc["panorama"]["width"] == 3760 and desc["panorama"]["fu"] == pytest.approx(
        3760 / (2 * math.pi)
    )


def test_rig_and_panorama_agree_on_every_azimuth():
    # where a rig camera sees a point, its column gives the azimuth, hence the panorama column
    az = np.arange(-179.0, 180.0, 7.0)
    tracks, _, _, c0, _ = label([at(a, 8.0, 0.9) for a in az])
    W, F = 3760, 3760 / (2 * math.pi)
    seen = np.zeros(len(az), dtype=bool)
    for k, camera in enumerate(RING):
        u = c0[:, 0] if k == 0 else tracks[f"rig{k}_u"][0]
        fov = (u >= 0) & (u < 752) if k == 0 else tracks[f"rig{k}_in_fov"][0]
        phi = camera.yaw + np.arctan2(376.0 - u, 485.0)
        expect = np.mod(W / 2 - F * phi, W)
        np.testing.assert_allclose(
            np.where(fov, expect, 0), np.where(fov, tracks["pano_u"][0], 0), atol=1e-6
        )
        seen |= fov
    assert np.all(seen)  # the ring leaves no gap


def test_each_rig_camera_decides_occlusion_in_its_own_image():
    # on camera 1's axis, a person 5 m away hides one 10 m away behind them
    tracks, *_ = label([at(72.0, 5.0, 0.0), at(72.0, 10.0, 0.0)])
    np.testing.assert_allclose(tracks["rig1_occlusion"][0], [0.0, 1.0])
    np.testing.assert_array_equal(tracks["rig1_visible"][0], [True, False])
    assert np.isnan(tracks["rig3_occlusion"][0]).all()  # not in camera 3's view
