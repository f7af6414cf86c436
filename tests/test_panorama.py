"""The cylindrical panorama against projections worked out by hand (simgen.panorama's formula).

The camera sits at the origin, 1.2 m up, looking east (+x), level; north (+y) is its left.
W = 3760, H = 480, fu = fv = 3760 / (2 pi) = 598.42258602552... px/rad, cx = 1880, cy = 240.
"""

import math

import numpy as np
import pytest

from simgen import camera as cam
from simgen import panorama as pano
from simgen import rig
from simgen.backends.base import Building
from simgen.visibility import BuildingIndex

P = pano.Panorama()  # JRDB's 3760 x 480
F = 3760 / (2 * math.pi)
PED = np.array([0.3, 0.5, 1.72])  # length, width, height (m)


def extrinsic(yaw=0.0, x=0.0, y=0.0, h=1.2):
    return cam.extrinsics(np.array([[x, y, h, yaw, 0.0, 0.0]]))


def pixel(point, yaw=0.0):
    uv, rho = pano.project_points(P, extrinsic(yaw), np.asarray(point, float)[None, None])
    return uv[0, 0], rho[0, 0]


def test_the_numbers_of_the_formula():
    assert P.fu == pytest.approx(598.4225860255264, rel=1e-15)
    assert (P.cx, P.c_y, P.f_v) == (1880.0, 240.0, P.fu)


def test_straight_ahead_is_the_middle_column_and_the_horizon_row():
    uv, rho = pixel([10.0, 0.0, 1.2])
    np.testing.assert_allclose(uv, [1880.0, 240.0], atol=1e-9)
    assert rho == pytest.approx(10.0)


def test_a_ground_point_ahead_is_below_the_horizon_by_fv_h_over_range():
    uv, _ = pixel([10.0, 0.0, 0.0])
    assert uv[1] == pytest.approx(240.0 + 598.4225860255264 * 1.2 / 10.0, abs=1e-9)  # 311.8107


def test_left_and_right_are_a_quarter_turn_from_the_middle():
    np.testing.assert_allclose(pixel([0.0, 5.0, 1.2])[0], [940.0, 240.0], atol=1e-9)
    np.testing.assert_allclose(pixel([0.0, -5.0, 1.2])[0], [2820.0, 240.0], atol=1e-9)


def test_straight_behind_is_the_seam_at_column_zero():
    uv, rho = pixel([-10.0, 0.0, 1.2])
    assert uv[0] == pytest.approx(0.0, abs=1e-9) and 0.0 <= uv[0] < 3760.0
    assert rho == pytest.approx(10.0)
    # a little to the left of behind: just right of the seam's left edge; to the right: near W
    assert pixel([-10.0, 0.1, 1.2])[0][0] == pytest.approx(F * math.atan(0.01), abs=1e-9)
    assert pixel([-10.0, -0.1, 1.2])[0][0] == pytest.approx(3760.0 - F * math.atan(0.01), abs=1e-9)


def test_yaw_turns_the_panorama():
    # facing north, a point to the east is on the right: three quarters across
    np.testing.assert_allclose(
        pixel([5.0, 0.0, 1.2], yaw=math.pi / 2)[0], [2820.0, 240.0], atol=1e-9
    )


def test_no_pixel_on_the_vertical_axis():
    uv, rho = pixel([0.0, 0.0, 3.0])
    assert rho == 0.0 and np.isnan(uv).all()


def box_of(pos, heading=0.0, size=PED, yaw=0.0):
    c, b, rho = pano.project_box_rows(
        P, extrinsic(yaw), np.array([pos], float), np.array([heading]), size[None]
    )
    return c[0], b[0], rho[0]


def test_box_ahead_by_hand():
    # a pedestrian 10 m ahead, facing east: corners at x = 9.85 / 10.15, y = +-0.25
    c, b, _ = box_of([10.0, 0.0, 0.0])
    half = F * math.atan(0.25 / 9.85)  # the nearer corners are the widest
    r = math.hypot(9.85, 0.25)
    np.testing.assert_allclose(
        b, [1880 - half, 240 - F * 0.52 / r, 1880 + half, 240 + F * 1.2 / r], atol=1e-9
    )
    np.testing.assert_allclose(c, [1880.0, 240 + F * 1.2 / 10.0], atol=1e-9)


def test_box_across_the_seam_starts_before_w_and_ends_past_it():
    c, b, _ = box_of([-10.0, 0.0, 0.0])
    half = F * math.atan(0.25 / 9.85)
    r = math.hypot(9.85, 0.25)
    assert c[0] == pytest.approx(0.0, abs=1e-9)
    np.testing.assert_allclose(
        b, [3760 - half, 240 - F * 0.52 / r, 3760 + half, 240 + F * 1.2 / r], atol=1e-9
    )
    assert b[2] - b[0] == pytest.approx(2 * half)  # the true width, not W minus it


def test_box_around_the_camera_has_no_box():
    _, b, _ = box_of([0.0, 0.0, 0.0], size=np.array([4.0, 2.0, 1.5]))  # a car over the camera
    assert np.isnan(b).all()


# -- visibility ---------------------------------------------------------------------
def label(positions, buildings=None, far=30.0):
    pos = np.array(positions, float)[None]  # one frame
    T, N = 1, len(positions)
    flat = np.arange(N)
    rows = rig.Rows(flat, np.zeros(N, int), (T, N), pos[0], np.zeros(N), np.repeat(PED[None], N, 0))
    return rig.label_panorama(P, extrinsic(), rows, (0.5, far, 0.5), buildings)


def test_visibility_all_around_occlusion_and_range():
    out = label(
        [
            [5.0, 0.0, 0.0],  # 0: ahead, visible
            [10.0, 0.0, 0.0],  # 1: right behind 0 from the camera: hidden by it
            [-5.0, 0.0, 0.0],  # 2: behind the robot, on the seam: visible
            [-10.0, 0.0, 0.0],  # 3: behind 2, across the seam: hidden by it
            [0.0, -40.0, 0.0],  # 4: beyond far: in the field of view, not visible
            [0.3, 0.0, 0.0],  # 5: closer than the near plane: not in the field of view
        ]
    )
    np.testing.assert_array_equal(out["pano_visible"][0], [1, 0, 1, 0, 0, 0])
    np.testing.assert_array_equal(out["pano_in_fov"][0], [1, 1, 1, 1, 1, 0])
    np.testing.assert_allclose(out["pano_occlusion"][0, :4], [0, 1, 0, 1])
    assert np.isnan(out["pano_occlusion"][0, 4:]).all()  # not candidates
    np.testing.assert_allclose(out["pano_range"][0], [5, 10, 5, 10, 40, 0.3])


def test_a_box_past_the_seam_hides_what_is_behind_its_wrapped_part():
    # 0 stands 3 m away just right of behind: its box runs from 3697.6 past W to 3802.4,
    # i.e. it covers columns 0 .. 42.4 too; 1, 20 m away just left of behind, spans columns
    # 7.4 .. 22.5 (no wrap) and is hidden only by that wrapped part
    out = label([[-3.0, -0.05, 0.0], [-20.0, 0.5, 0.0]])
    assert out["pano_x1"][0, 0] == pytest.approx(
        3760 - F * math.atan(0.05 / 3) - F * math.atan(0.25 / 2.85), abs=0.5
    )
    assert out["pano_x2"][0, 0] > 3800 and 0 < out["pano_x1"][0, 1] < out["pano_x2"][0, 1] < 3760
    np.testing.assert_allclose(out["pano_occlusion"][0], [0.0, 1.0])
    np.testing.assert_array_equal(out["pano_visible"][0], [True, False])


def test_wrapped_columns_stay_below_w():
    # numpy's mod of a tiny negative column rounds up to W itself; the seam column is 0
    u = pano._wrap(np.array([-1e-13, -2e-13, 3760.0, 0.0, 3760.5]), 3760)
    assert (u >= 0).all() and (u < 3760).all()
    np.testing.assert_allclose(u, [0.0, 0.0, 0.0, 0.0, 0.5], atol=1e-9)


def test_buildings_hide_agents_all_around():
    wall = Building("b", 10.0, np.array([[-2.0, 4.0], [2.0, 4.0], [2.0, 6.0], [-2.0, 6.0]]))
    out = label([[0.0, 10.0, 0.0], [0.0, -10.0, 0.0]], BuildingIndex([wall]))
    np.testing.assert_allclose(out["pano_occlusion"][0], [1.0, 0.0])
    np.testing.assert_array_equal(out["pano_visible"][0], [False, True])
