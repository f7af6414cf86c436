"""Camera geometry against projections worked out by hand."""

import numpy as np
import pytest

from simgen import camera as cam

ZED = cam.INTRINSICS_PRESETS["zed-720p"]


def one_pose(x=0.0, y=0.0, z=1.6, yaw=0.0, pitch=0.0, roll=0.0):
    return np.array([[x, y, z, yaw, pitch, roll]])


def project_one(pose, point):
    P = cam.projection_matrices(ZED.K, cam.extrinsics(pose))
    uv, depth = cam.project(P, np.asarray(point, dtype=float)[None, None])
    return uv[0, 0], depth[0, 0]


def test_point_on_optical_axis_hits_principal_point():
    uv, depth = project_one(one_pose(), [10.0, 0.0, 1.6])
    np.testing.assert_allclose(uv, [ZED.cx, ZED.cy], atol=1e-9)
    assert depth == pytest.approx(10.0)


def test_hand_computed_point_left_and_below():
    # Camera at 1.6 m looking east. The point is 2 m to the left (north) on the ground, 10 m
    # ahead: camera frame x = -2 (right is south), y = +1.6 (down), z = 10.
    uv, depth = project_one(one_pose(), [10.0, 2.0, 0.0])
    assert uv[0] == pytest.approx(638.9 + 528.4 * (-2.0) / 10.0)  # 533.22
    assert uv[1] == pytest.approx(359.3 + 527.9 * 1.6 / 10.0)  # 443.764
    assert depth == pytest.approx(10.0)


def test_yaw_turns_the_optical_axis_counter_clockwise():
    uv, depth = project_one(one_pose(x=5.0, y=-3.0, yaw=np.pi / 2), [5.0, 7.0, 1.6])
    np.testing.assert_allclose(uv, [ZED.cx, ZED.cy], atol=1e-9)
    assert depth == pytest.approx(10.0)


def test_pitch_down_puts_the_ground_point_ahead_on_the_principal_point():
    pitch = 0.2
    d = 1.6 / np.tan(pitch)  # the ground point the optical axis meets
    uv, depth = project_one(one_pose(pitch=pitch), [d, 0.0, 0.0])
    np.testing.assert_allclose(uv, [ZED.cx, ZED.cy], atol=1e-9)
    assert depth == pytest.approx(np.hypot(d, 1.6))


def test_positive_roll_turns_image_content_counter_clockwise():
    # Rolled +90 degrees, a point straight above the optical axis shows up left of centre.
    uv, _ = project_one(one_pose(roll=np.pi / 2), [10.0, 0.0, 2.6])
    assert uv[0] == pytest.approx(ZED.cx - 528.4 * 1.0 / 10.0)
    assert uv[1] == pytest.approx(ZED.cy)


def test_point_behind_camera_has_no_pixel():
    uv, depth = project_one(one_pose(), [-5.0, 0.0, 1.6])
    assert depth == pytest.approx(-5.0)
    assert np.isnan(uv).all()


def test_extrinsics_are_rigid_and_P_is_K_times_Rt():
    rng = np.random.default_rng(0)
    pose = np.column_stack(
        [
            rng.normal(size=(20, 3)) * 50,
            rng.uniform(-np.pi, np.pi, 20),
            rng.uniform(-0.5, 0.5, 20),
            rng.uniform(-0.3, 0.3, 20),
        ]
    )
    ext = cam.extrinsics(pose)
    R = ext[:, :, :3]
    np.testing.assert_allclose(R, [hand_rotation(*p[3:]) for p in pose], atol=1e-12)
    np.testing.assert_allclose(
        R @ R.transpose(0, 2, 1), np.broadcast_to(np.eye(3), R.shape), atol=1e-12
    )
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-12)
    # The camera centre maps to the camera-frame origin.
    np.testing.assert_allclose(
        np.einsum("tij,tj->ti", R, pose[:, :3]) + ext[:, :, 3], 0.0, atol=1e-9
    )
    # P = K [R|t]: with fx, fy, cx, cy written out, row u = fx * row x + cx * row z, etc.
    fx, fy, cx, cy = 528.4, 527.9, 638.9, 359.3
    want = np.stack(
        [fx * ext[:, 0] + cx * ext[:, 2], fy * ext[:, 1] + cy * ext[:, 2], ext[:, 2]], 1
    )
    np.testing.assert_allclose(cam.projection_matrices(ZED.K, ext), want, atol=1e-9)


def test_box_corners_by_hand():
    c = cam.box_corners(np.array([1.0, 2.0, 0.0]), np.array(0.0), np.array([4.0, 2.0, 1.5]))
    assert c.shape == (8, 3)
    np.testing.assert_allclose(sorted(set(c[:, 0])), [-1.0, 3.0])
    np.testing.assert_allclose(sorted(set(c[:, 1])), [1.0, 3.0])
    np.testing.assert_allclose(sorted(set(c[:, 2])), [0.0, 1.5])
    turned = cam.box_corners(np.zeros(3), np.array(np.pi / 2), np.array([4.0, 2.0, 1.5]))
    np.testing.assert_allclose(np.abs(turned[:, 0]).max(), 1.0)
    np.testing.assert_allclose(np.abs(turned[:, 1]).max(), 2.0)


def test_box_of_a_car_ahead_by_hand():
    # A 4 x 2 x 1.5 m box 10..14 m ahead, centred on the axis; camera at 1.6 m, looking east.
    pos = np.array([[[12.0, 0.0, 0.0]]])
    center, box, depth = cam.project_boxes(
        cam.projection_matrices(ZED.K, cam.extrinsics(one_pose())),
        pos,
        np.zeros((1, 1)),
        np.array([[4.0, 2.0, 1.5]]),
    )
    x1, y1, x2, y2 = box[0, 0]
    # Widest and lowest at the near face (10 m), highest at the far face's roof... the roof is
    # below the camera, so the top edge is the far roof (14 m): v = cy + fy * 0.1 / 14.
    assert x1 == pytest.approx(ZED.cx - 528.4 * 1.0 / 10.0)
    assert x2 == pytest.approx(ZED.cx + 528.4 * 1.0 / 10.0)
    assert y1 == pytest.approx(ZED.cy + 527.9 * 0.1 / 14.0)
    assert y2 == pytest.approx(ZED.cy + 527.9 * 1.6 / 10.0)
    assert depth[0, 0] == pytest.approx(12.0)
    assert center[0, 0, 0] == pytest.approx(ZED.cx)


def test_box_is_nan_unless_every_corner_is_in_front():
    # Camera at the origin looking east. A 4 m car centred 1 m ahead straddles the camera
    # plane (corners at x = -1 and 3); one centred 5 m behind is wholly behind; one 12 m
    # ahead is whole. Rows are one frame apart so each has its own matrix.
    P = np.repeat(cam.projection_matrices(ZED.K, cam.extrinsics(one_pose())), 3, axis=0)
    pos = np.array([[1.0, 0.0, 0.0], [-5.0, 0.0, 0.0], [12.0, 0.0, 0.0]])
    center, box, depth = cam.project_box_rows(P, pos, np.zeros(3), np.array([[4.0, 2.0, 1.5]] * 3))
    np.testing.assert_allclose(depth, [1.0, -5.0, 12.0])
    assert np.isfinite(center[0]).all() and np.isnan(box[0]).all()
    assert np.isnan(center[1]).all() and np.isnan(box[1]).all()
    assert box[2, 0] == pytest.approx(ZED.cx - 528.4 * 1.0 / 10.0)
    # The whole car 10..14 m ahead: the same box as worked out in test_box_of_a_car_ahead.
    np.testing.assert_allclose(
        box[2],
        [
            ZED.cx - 528.4 * 1.0 / 10.0,
            ZED.cy + 527.9 * 0.1 / 14.0,
            ZED.cx + 528.4 * 1.0 / 10.0,
            ZED.cy + 527.9 * 1.6 / 10.0,
        ],
    )
    # The grid form (frames x agents) gives the same NaN pattern and numbers.
    c2, b2, d2 = cam.project_boxes(P, pos[:, None], np.zeros((3, 1)), np.array([[4.0, 2.0, 1.5]]))
    np.testing.assert_array_equal(np.isnan(b2[:, 0]).all(axis=1), [True, True, False])
    np.testing.assert_allclose(b2[2, 0], box[2])
    np.testing.assert_allclose(d2[:, 0], [1.0, -5.0, 12.0])


def test_mounted_pose_offsets_along_heading():
    mount = cam.Mount(height=1.5, forward=2.0, lateral=0.5, yaw=0.1, pitch=0.05)
    pose = cam.mounted_pose(np.array([[10.0, 20.0]]), np.array([np.pi / 2]), np.array([0.0]), mount)
    np.testing.assert_allclose(
        pose[0], [10.0 - 0.5, 22.0, 1.5, np.pi / 2 + 0.1, 0.05, 0.0], atol=1e-12
    )


def test_unknown_intrinsics_preset_is_a_clear_error():
    from simgen.errors import SimgenError

    with pytest.raises(SimgenError, match="zed-720p"):
        cam.get_intrinsics("gopro")


def hand_rotation(yaw: float, pitch: float, roll: float) -> np.ndarray:
    """Rows: the camera's right, down and forward axes in world coordinates, built from the
    definitions: forward from yaw and pitch, right horizontal, down = forward x right, then
    right and down turned by the roll about forward."""
    f = np.array([np.cos(pitch) * np.cos(yaw), np.cos(pitch) * np.sin(yaw), -np.sin(pitch)])
    r = np.array([np.sin(yaw), -np.cos(yaw), 0.0])
    d = np.cross(f, r)
    c, s = np.cos(roll), np.sin(roll)
    return np.stack([c * r + s * d, -s * r + c * d, f])


def test_rotations_are_proper_and_match_the_axes_built_by_hand():
    # Rows are the camera's right, down and forward axes; built here from the definitions:
    # forward from yaw and pitch, right horizontal, down = forward x right, then roll.
    rng = np.random.default_rng(3)
    yaw, pitch, roll = rng.uniform(-np.pi, np.pi, (3, 50))
    R = cam.rotation_world_to_camera(yaw, pitch, roll)
    for k in range(50):
        np.testing.assert_allclose(R[k], hand_rotation(yaw[k], pitch[k], roll[k]), atol=1e-12)
        np.testing.assert_allclose(R[k] @ R[k].T, np.eye(3), atol=1e-12)
        assert np.linalg.det(R[k]) == pytest.approx(1.0)
