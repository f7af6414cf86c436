"""Scene assembly: which agents join a scene, and their footprint-centre states."""

import numpy as np

from simgen.backends.base import AgentInfo, FrameBatch
from simgen.build import stack_frames
from simgen.geo import _fast_proj, to_latlon

INFOS = {
    "car1": AgentInfo("car1", "vehicle", 4.0, 1.8, 1.5, offset=2.0),
    "ped7": AgentInfo("ped7", "pedestrian", 0.3, 0.5, 1.7, offset=0.15),
    "bus3": AgentInfo("bus3", "bus", 12.0, 2.5, 3.2, offset=6.0),
    "ped9": AgentInfo("ped9", "pedestrian", 0.3, 0.5, 1.7, offset=0.15),
}


def _batch(rows):
    """rows: (frame, id, x, y, heading) with the simulator's reported point."""
    ids = sorted({r[1] for r in rows})
    code = {a: k for k, a in enumerate(ids)}
    T = max(r[0] for r in rows) + 1
    return FrameBatch(
        time=np.arange(T) * 0.1,
        frame=np.array([r[0] for r in rows]),
        agent=np.array([code[r[1]] for r in rows]),
        ids=ids,
        xy=np.array([[r[2], r[3]] for r in rows], dtype=float),
        heading=np.array([r[4] for r in rows], dtype=float),
        ego=np.zeros((T, 4)),
    )


def test_agents_join_by_footprint_centre_within_radius():
    # Camera at the origin, radius 10 m.
    rows = [
        # car1 reports its front bumper at 11.5 m heading +x: its centre (9.5 m) is inside.
        (0, "car1", 11.5, 0.0, 0.0),
        (1, "car1", 12.5, 0.0, 0.0),
        # bus3 reports 10.5 m but heads towards the camera: its centre is at 16.5 m, outside.
        (0, "bus3", 10.5, 0.0, np.pi),
        (1, "bus3", 10.0, 0.0, np.pi),
        # ped7 is far at frames 0-1 and comes within the radius only at frame 2.
        (0, "ped7", 0.0, 30.0, -np.pi / 2),
        (1, "ped7", 0.0, 20.0, -np.pi / 2),
        (2, "ped7", 0.0, 9.0, -np.pi / 2),
        # ped9 stays at 10.2 m (centre 10.35 m): never inside.
        (0, "ped9", 0.0, -10.2, -np.pi / 2),
        (2, "ped9", 0.0, -10.2, -np.pi / 2),
    ]
    batch = _batch(rows)
    ids, types, size, pos, heading, present = stack_frames(
        batch, INFOS.__getitem__, np.zeros((3, 2)), radius=10.0
    )
    assert ids.tolist() == ["car1", "ped7"]
    assert types.tolist() == ["vehicle", "pedestrian"]
    np.testing.assert_array_equal(size, [[4.0, 1.8, 1.5], [0.3, 0.5, 1.7]])
    np.testing.assert_array_equal(present, [[True, True], [True, True], [False, True]])
    # Centre = reported point - offset * (cos h, sin h); z = 0 on the ground.
    np.testing.assert_allclose(pos[0, 0], [9.5, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(pos[1, 0], [10.5, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(pos[:, 1], [[0, 30.15, 0], [0, 20.15, 0], [0, 9.15, 0]], atol=1e-12)
    assert np.isnan(pos[2, 0]).all() and np.isnan(heading[2, 0])
    np.testing.assert_allclose(heading[:, 1], -np.pi / 2)


def test_camera_path_decides_membership():
    # The same agent is inside for a camera that drives past it, outside for one that stays.
    rows = [(0, "ped9", 50.0, 0.0, 0.0), (1, "ped9", 50.0, 0.0, 0.0)]
    batch = _batch(rows)
    staying = np.zeros((2, 2))
    passing = np.array([[0.0, 0.0], [45.0, 0.0]])
    assert len(stack_frames(batch, INFOS.__getitem__, staying, 10.0)[0]) == 0
    assert stack_frames(batch, INFOS.__getitem__, passing, 10.0)[0].tolist() == ["ped9"]


def test_fast_latlon_agrees_with_the_exact_projection_over_a_map():
    # The map projection as netconvert writes it; +approx must not move a point by more
    # than a micrometre anywhere within 5 km of the origin (1e-11 degrees ~ 1 micrometre).
    from pyproj import Transformer

    proj = "+proj=tmerc +lat_0=40.5215 +lon_0=-74.458 +k=1 +x_0=0 +y_0=0 +ellps=WGS84 +units=m"
    assert _fast_proj(proj).endswith("+approx")
    xy = np.random.default_rng(0).uniform(-5000, 5000, size=(2000, 2))
    exact = Transformer.from_crs(proj, "EPSG:4326", always_xy=True)
    lon, lat = exact.transform(xy[:, 0], xy[:, 1])
    np.testing.assert_allclose(to_latlon(xy, proj), np.stack([lat, lon], 1), rtol=0, atol=1e-11)
    # The origin maps to lat_0, lon_0.
    np.testing.assert_allclose(to_latlon(np.zeros((1, 2)), proj), [[40.5215, -74.458]], atol=1e-12)
