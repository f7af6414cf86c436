"""Agent-agent occlusion of crowded frames against the documented rule written as a loop.

``simgen.visibility.occlusion`` (pinhole) and ``simgen.panorama.occlusion`` (columns modulo
W, across the seam) test only the (candidate, occluder) pairs that can share a sample; here
every pair of every frame is tested sample by sample, so a pair the pruning wrongly drops
shows up as a smaller occlusion.
"""

from __future__ import annotations

import numpy as np
import pytest

from simgen.panorama import Panorama
from simgen.panorama import occlusion as pano_occlusion
from simgen.visibility import occlusion

SAMPLES = (1 / 6, 1 / 2, 5 / 6)


def crowd(seed: int, width: float, T: int = 6, N: int = 40):
    """Boxes (T, N, 4) of many agents, often overlapping, some of them wide; depths; masks."""
    rng = np.random.default_rng(seed)
    x1 = rng.uniform(0, width, (T, N))
    w = rng.choice([2.0, 20.0, 80.0, 300.0], (T, N)) * rng.uniform(0.5, 1.5, (T, N))
    y1 = rng.uniform(0, 300, (T, N))
    h = rng.uniform(10, 200, (T, N))
    box = np.stack([x1, y1, x1 + w, y1 + h], -1)
    depth = rng.uniform(1, 30, (T, N))
    depth[:, :3] = depth[:, 3:6]  # equal depths: neither hides the other
    cand = rng.random((T, N)) < 0.8
    occl = rng.random((T, N)) < 0.8
    return box, depth, cand, occl


def by_loop(box, depth, cand, occl, wrap: float | None):
    T, N = depth.shape
    out = np.full((T, N), np.nan)
    for t in range(T):
        for a in range(N):
            if not cand[t, a]:
                continue
            x1, y1, x2, y2 = box[t, a]
            hidden = 0
            for fv in SAMPLES:
                for fu in SAMPLES:
                    u, v = x1 + fu * (x2 - x1), y1 + fv * (y2 - y1)
                    for b in range(N):
                        if b == a or not occl[t, b] or not depth[t, b] < depth[t, a]:
                            continue
                        o1, p1, o2, p2 = box[t, b]
                        if wrap is None:
                            in_u = o1 <= u <= o2
                        else:
                            in_u = np.mod(u - o1, wrap) <= o2 - o1
                        if in_u and p1 <= v <= p2:
                            hidden += 1
                            break
            out[t, a] = hidden / 9
    return out


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_pinhole_occlusion_of_a_crowd_is_the_rule_by_loop(seed):
    box, depth, cand, occl = crowd(seed, 1280.0)
    T = len(depth)
    ext = np.tile(np.hstack([np.eye(3), np.zeros((3, 1))]), (T, 1, 1))
    got = occlusion(box, depth, cand, occl, np.eye(3), ext, None)
    want = by_loop(box, depth, cand, occl, None)
    assert np.nanmax(want) > 0.5 and (np.nan_to_num(want) > 0).mean() > 0.2
    np.testing.assert_array_equal(got, want)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_panorama_occlusion_of_a_crowd_is_the_rule_by_loop_across_the_seam(seed):
    pano = Panorama(3760, 480)
    box, depth, cand, occl = crowd(seed, pano.width)
    # boxes are stored with 0 <= x1 < W, so some cross the seam (x2 > W)
    assert (box[..., 2] > pano.width).any()
    T = len(depth)
    ext = np.tile(np.hstack([np.eye(3), np.zeros((3, 1))]), (T, 1, 1))
    got = pano_occlusion(pano, box, depth, cand, occl, ext, None)
    want = by_loop(box, depth, cand, occl, float(pano.width))
    assert np.nanmax(want) > 0.5
    np.testing.assert_array_equal(got, want)
