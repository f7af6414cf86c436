"""Occlusion against set-ups whose answer is known by construction."""

import numpy as np
import pytest

from simgen import camera as cam
from simgen.backends.base import Building
from simgen.visibility import BuildingIndex, occlusion

ZED = cam.INTRINSICS_PRESETS["zed-720p"]
SIZE = np.array([[0.5, 0.5, 1.7]])  # a pedestrian-sized box


def setup(positions, sizes=None):
    pose = np.array([[0.0, 0.0, 1.6, 0.0, 0.0, 0.0]])  # looking east
    ext = cam.extrinsics(pose)
    P = cam.projection_matrices(ZED.K, ext)
    pos = np.asarray(positions, dtype=float)[None]
    size = SIZE.repeat(pos.shape[1], 0) if sizes is None else np.asarray(sizes, dtype=float)
    _, box, depth = cam.project_boxes(P, pos, np.zeros(pos.shape[:2]), size)
    every = np.ones(depth.shape, dtype=bool)
    return box, depth, every, ext


def test_agent_straight_behind_a_bigger_nearer_one_is_fully_hidden():
    box, depth, every, ext = setup(
        [[10.0, 0.0, 0.0], [20.0, 0.0, 0.0]], sizes=[[1.0, 2.0, 2.0], [0.5, 0.5, 1.7]]
    )
    occ = occlusion(box, depth, every, every, ZED.K, ext, None)
    assert occ[0, 0] == 0.0
    assert occ[0, 1] == 1.0


def test_side_by_side_agents_do_not_hide_each_other():
    box, depth, every, ext = setup([[10.0, -3.0, 0.0], [10.0, 3.0, 0.0]])
    np.testing.assert_array_equal(occlusion(box, depth, every, every, ZED.K, ext, None), 0.0)


def test_partial_overlap_counts_sample_columns():
    # The far agent is shifted so that only its right-most third of samples... computed:
    # the near box covers u in [cx - fx*0.25/9.75, cx + fx*0.25/9.75] (near face at 9.75 m).
    box, depth, every, ext = setup([[10.0, 0.0, 0.0], [20.0, -0.62, 0.0]])
    occ = occlusion(box, depth, every, every, ZED.K, ext, None)
    far_box = box[0, 1]
    near_box = box[0, 0]
    cols = far_box[0] + np.array([1, 3, 5]) / 6 * (far_box[2] - far_box[0])
    expected_cols = ((cols >= near_box[0]) & (cols <= near_box[2])).sum()
    rows = far_box[1] + np.array([1, 3, 5]) / 6 * (far_box[3] - far_box[1])
    expected_rows = ((rows >= near_box[1]) & (rows <= near_box[3])).sum()
    assert 0 < expected_cols < 3  # the set-up really is partial
    assert occ[0, 1] == pytest.approx(expected_cols * expected_rows / 9)


def test_building_between_camera_and_agent_hides_it():
    wall = Building("w", 20.0, np.array([[5.0, -5.0], [6.0, -5.0], [6.0, 5.0], [5.0, 5.0]]))
    box, depth, every, ext = setup([[10.0, 0.0, 0.0], [4.0, 2.0, 0.0]])
    occ = occlusion(box, depth, every, every, ZED.K, ext, BuildingIndex([wall]))
    assert occ[0, 0] == 1.0  # behind the wall
    assert occ[0, 1] == 0.0  # in front of it


def test_building_covering_part_of_the_view_hides_part_of_the_box():
    # A wall whose edge sits on the line of sight to the agent's centre column: the south
    # column(s) are blocked, the north ones are not.
    wall = Building("w", 20.0, np.array([[5.0, -5.0], [6.0, -5.0], [6.0, 0.0], [5.0, 0.0]]))
    box, depth, every, ext = setup([[10.0, 0.03, 0.0]])
    occ = occlusion(box, depth, every, every, ZED.K, ext, BuildingIndex([wall]))
    assert occ[0, 0] == pytest.approx(1 / 3)


def test_not_candidates_get_nan():
    box, depth, every, ext = setup([[10.0, 0.0, 0.0]])
    occ = occlusion(box, depth, np.zeros_like(every), every, ZED.K, ext, None)
    assert np.isnan(occ).all()


def test_fans_of_rays_agree_with_one_segment_at_a_time():
    # 40 square footprints scattered over 200 m; fans of 3 rays from random starts, some
    # long enough to reach several buildings, some short enough to reach none.
    rng = np.random.default_rng(11)
    corners = np.array([[0, 0], [6, 0], [6, 6], [0, 6]], dtype=float)
    walls = [Building(f"b{k}", 10.0, corners + rng.uniform(0, 200, 2)) for k in range(40)]
    index = BuildingIndex(walls)
    start = rng.uniform(0, 200, (300, 2))
    ends = start + rng.uniform(-40, 40, (3, 300, 2)) * rng.uniform(0, 1, (1, 300, 1))
    got = index.blocked_fans(start, ends)
    want = np.stack([index.blocked(start, ends[j]) for j in range(3)])
    np.testing.assert_array_equal(got, want)
    assert 0 < want.mean() < 0.5  # the set-up has both outcomes
    assert BuildingIndex([]).blocked_fans(start, ends).shape == (3, 300)
    assert not BuildingIndex([]).blocked_fans(start, ends).any()
