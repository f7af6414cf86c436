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
    # Worked out by hand (fx cancels; u below is (u - cx) / fx). The near agent's box spans
    # u in +-0.25 / 9.75 = +-0.02564 (its near face). The far agent, 0.62 m to the right,
    # spans u from 0.37 / 20.25 = 0.01827 to 0.87 / 19.75 = 0.04405; its sample columns at
    # 1/6, 3/6, 5/6 of the box sit at u = 0.02257, 0.03116, 0.03975: only the first lies
    # within the near box. Rows: the far box's v range (roof 0.1 m above the camera at
    # 19.75 m to the ground at 19.75 m) lies inside the near one's, so all 3 rows are
    # covered. Occlusion = 1 column x 3 rows / 9.
    box, depth, every, ext = setup([[10.0, 0.0, 0.0], [20.0, -0.62, 0.0]])
    occ = occlusion(box, depth, every, every, ZED.K, ext, None)
    assert occ[0, 0] == 0.0
    assert occ[0, 1] == pytest.approx(1 / 3)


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
    # Independent truth for segments that start and end outside every footprint (where an
    # agent and a camera stand): blocked exactly when the segment crosses a footprint.
    import shapely

    union = shapely.union_all([shapely.Polygon(w.shape) for w in walls])
    for j in range(3):
        seg = shapely.linestrings(np.stack([start, ends[j]], axis=1))
        outside = ~shapely.intersects(union, shapely.points(start))
        outside &= ~shapely.intersects(union, shapely.points(ends[j]))
        crosses = shapely.intersects(union, seg)
        np.testing.assert_array_equal(got[j][outside], crosses[outside])
        assert 0 < crosses[outside].sum() < outside.sum()
    assert 0 < want.mean() < 0.5  # the set-up has both outcomes
    assert BuildingIndex([]).blocked_fans(start, ends).shape == (3, 300)
    assert not BuildingIndex([]).blocked_fans(start, ends).any()
