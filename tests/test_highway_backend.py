"""The highway-env backend: the scene contract on its scenes (re-projection, visibility,
read-back, determinism across workers, geo), its pedestrians (on sidewalks and crossings,
clear of vehicles), its buildings, and the social-force model by hand."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
from conftest import (
    assert_same_dataset,
    kill_after_first_shard,
    leftover_tmp,
    popen_generate,
    run_generate,
)
from test_dataset import assert_scene_equal
from test_scene_contract import _assert_reproduced, hand_extrinsic, simulate

from simgen import camera as cam
from simgen.chunk import run_chunk
from simgen.config import GeneratorConfig, MapConfig, TrafficConfig
from simgen.maps import open_map

pytest.importorskip("highway_env")

# A walker's body is a disc of radius PED_RADIUS; vehicles' footprints may come no closer to
# its centre than PED_RADIUS - OVERLAP_TOL (they never touch it in practice: ~1 m is seen).
OVERLAP_TOL = 0.05  # m
ON_WALK_TOL = 0.01  # m: walkers stay inside the sidewalk / crossing bands to float precision


def make_cfg(kind: str = "intersection", n: int = 2, frames: int = 60) -> GeneratorConfig:
    return GeneratorConfig(
        n=n,
        frames=frames,
        scenes_per_sim=2,
        backend="highway",
        map=MapConfig(kind=kind),
        traffic=TrafficConfig(focus_pedestrians=25),
    ).validate()


@pytest.fixture(scope="module", params=["intersection", "highway"])
def generated(request, tmp_path_factory):
    """(config, map dir, scenes as simulated, the same scenes read back from disk)."""
    cfg = make_cfg(request.param)
    root = tmp_path_factory.mktemp(f"highway-{request.param}")
    map_dir, scenes, read = simulate(cfg, root)
    return cfg, map_dir, scenes, read


def test_scenes_have_walkers_and_vehicles_some_in_sight(generated):
    _, _, scenes, _ = generated
    types = set(np.concatenate([s.agent_type for s in scenes]).tolist())
    assert {"pedestrian", "vehicle"} <= types <= {"pedestrian", "vehicle", "truck"}
    assert all(s.backend == "highway" for s in scenes)
    assert sum(int(s.visible.sum()) for s in scenes) > 0
    assert sum(int((s.present & ~s.visible).sum()) for s in scenes) > 0
    for s in scenes:  # SUMO-like sizes: persons as SUMO's, cars with a height
        ped = s.agent_type == "pedestrian"
        np.testing.assert_array_equal(s.size[ped], [[0.3, 0.5, 1.72]] * int(ped.sum()))
        assert (s.size[~ped, 2] >= 1.5).all()


def test_reprojection_with_stored_P_reproduces_pixels(generated):
    _, _, _, read = generated
    near = GeneratorConfig().camera.near
    points = boxes = 0
    for s in read:
        t, i = np.nonzero(s.present & (s.depth > 0))
        hom = np.einsum("mij,mj->mi", s.P[t], np.column_stack([s.pos[t, i], np.ones(len(t))]))
        _assert_reproduced(hom[:, :2] / hom[:, 2:3], s.center2d[t, i], hom[:, 2], near)
        ok = np.isfinite(s.box2d[t, i]).all(axis=1)
        t, i = t[ok], i[ok]
        corners = cam.box_corners(s.pos[t, i], s.heading[t, i], s.size[i])
        h = np.einsum("mij,mkj->mki", s.P[t][:, :, :3], corners) + s.P[t][:, None, :, 3]
        cu, cv = h[..., 0] / h[..., 2], h[..., 1] / h[..., 2]
        box = np.column_stack([cu.min(1), cv.min(1), cu.max(1), cv.max(1)])
        _assert_reproduced(box, s.box2d[t, i], h[..., 2].min(axis=1), near)
        points, boxes = points + len(hom), boxes + len(t)
        np.testing.assert_allclose(s.extrinsic, hand_extrinsic(s.ego_pose), atol=1e-9)
    assert points > 100 and boxes > 100


def test_visible_is_in_front_in_image_near_and_unoccluded(generated):
    cfg, _, scenes, _ = generated
    c = cfg.camera
    for s in scenes:
        W, H = s.image_size
        with np.errstate(invalid="ignore"):
            u, v = s.center2d[..., 0], s.center2d[..., 1]
            inside = (u >= 0) & (u < W) & (v >= 0) & (v < H)
            want = s.present & (s.depth > c.near) & inside & (s.depth <= c.far)
            want &= s.occlusion <= c.max_occlusion
        np.testing.assert_array_equal(s.visible, want)


def test_read_back_equals_simulated(generated):
    _, _, scenes, read = generated
    assert len(read) == len(scenes)
    for a, b in zip(scenes, read, strict=True):
        assert_scene_equal(a, b)


def test_same_seed_same_scene(generated):
    cfg, map_dir, scenes, _ = generated
    info, buildings = open_map(map_dir)
    again = run_chunk(cfg, 0, map_dir, info, buildings)
    for a, b in zip(scenes, again, strict=True):
        np.testing.assert_array_equal(a.agent_id, b.agent_id)
        np.testing.assert_array_equal(a.pos, b.pos)
        np.testing.assert_array_equal(a.ego_pose, b.ego_pose)
        np.testing.assert_array_equal(a.gps, b.gps)


def test_latlon_is_the_geo_origins_transverse_mercator(generated):
    from pyproj import Transformer

    cfg, _, _, read = generated
    m = cfg.map
    proj = f"+proj=tmerc +lat_0={m.lat0} +lon_0={m.lon0} +k=1 +x_0=0 +y_0=0 +ellps=WGS84"
    tr = Transformer.from_crs(proj, "EPSG:4326", always_xy=True)
    s = read[0]
    ok = s.present & s.gps_valid
    lon, lat = tr.transform(s.gps[ok][:, 0], s.gps[ok][:, 1])
    np.testing.assert_allclose(s.latlon[ok], np.column_stack([lat, lon]), atol=1e-8)


def _walk_area(map_dir: Path):
    from simgen.backends.highway_road import walk_area

    meta = json.loads((Path(map_dir) / "map.json").read_text())
    return walk_area(
        [np.array(x) for x in meta["sidewalks"]], [np.array(x) for x in meta["crossings"]]
    )


def test_pedestrians_stay_on_sidewalks_and_crossings(generated):
    import shapely

    _, map_dir, scenes, _ = generated
    area = _walk_area(map_dir).buffer(ON_WALK_TOL)
    pts = np.concatenate(
        [
            s.pos[s.present[:, k], k, :2]
            for s in scenes
            for k in np.flatnonzero(s.agent_type == "pedestrian")
        ]
    )
    assert len(pts) > 500
    off = ~shapely.contains_xy(area, pts[:, 0], pts[:, 1])
    assert off.sum() == 0, f"{off.sum()} of {len(pts)} walker positions off the walkways"


def test_buildings_stand_off_roads_and_walkways(generated):
    import shapely

    _, map_dir, _, _ = generated
    info, index = open_map(map_dir)
    assert info.name.startswith("highway-") and len(index.polygons) > 10
    assert not shapely.intersects(shapely.union_all(index.polygons), _walk_area(map_dir))


def _walker_vehicle_gaps(kind: str, clips: int, frames: int) -> tuple[np.ndarray, int]:
    """Over ``clips`` clips of the backend itself (every agent, not only the scene's): each
    walker's distance to the nearest vehicle footprint at each frame, and walkers that were
    on a crossing."""
    from simgen.backends.highway import HighwayBackend
    from simgen.backends.highway_walkers import box_offsets

    b = HighwayBackend(kind, 0.1, 5, vehicle_rate=0.15, pedestrians=30)
    b.start()
    gaps, crossed = [], set()
    try:
        for _ in range(clips):
            b.new_episode()
            for _ in range(frames):
                b.step()
                w = b.walkers
                rel, inside = box_offsets(w.pos, b.vehicle_boxes())
                d = np.where(inside, -1.0, np.linalg.norm(rel, axis=2))
                gaps.append(d.min(axis=1, initial=np.inf))
                crossed |= {w.ids[i] for i in np.flatnonzero(w.crossing)}
    finally:
        b.close()
    return np.concatenate(gaps), len(crossed)


@pytest.mark.parametrize("kind", ["intersection", "roundabout"])
def test_walkers_cross_and_never_overlap_a_vehicle(kind):
    from simgen.backends.highway_walkers import SocialForce

    gaps, crossed = _walker_vehicle_gaps(kind, clips=2, frames=250)
    assert crossed >= 3  # walkers did use the crossings, among the traffic
    assert gaps.min() >= SocialForce().radius - OVERLAP_TOL, gaps.min()


def test_workers_1_and_2_write_the_same_dataset(tmp_path):
    flags = ["--backend", "highway", "--map", "roundabout", "--n", "4", "--frames", "30",
             "--scenes-per-sim", "2", "--seed", "4", "--quiet"]  # fmt: skip
    run_generate([*flags, "--out", tmp_path / "w1", "--workers", "1"], timeout=300)
    run_generate([*flags, "--out", tmp_path / "w2", "--workers", "2"], timeout=300)
    assert_same_dataset(tmp_path / "w1", tmp_path / "w2")
    manifest = json.loads((tmp_path / "w1" / "manifest.json").read_text())
    assert manifest["config"]["backend"] == "highway"
    assert manifest["map_dir"].startswith("maps/highway-roundabout")


def test_missing_highway_env_is_one_sentence(monkeypatch, capsys):
    import importlib.util

    from simgen import generate

    real = importlib.util.find_spec
    monkeypatch.setattr(
        importlib.util,
        "find_spec",
        lambda name, *a: None if name == "highway_env" else real(name, *a),
    )
    assert (
        generate.main(["--backend", "highway", "--n", "1", "--quiet", "--out", "/nonexistent/x"])
        == 2
    )
    err = capsys.readouterr().err.strip()
    assert re.fullmatch(
        r"error: --backend highway needs highway-env, which is not installed; .*", err
    ), err
    assert len(err.splitlines()) == 1


# -- the social-force model by hand ---------------------------------------------------------
def test_two_walkers_head_on_push_each_other_apart():
    from simgen.backends.highway_walkers import SocialForce, social_force

    p = SocialForce()
    pos = np.array([[0.0, 0.0], [1.0, 0.0]])
    vel = np.array([[1.0, 0.0], [-1.0, 0.0]])
    acc = social_force(pos, vel, vel.copy(), np.zeros((0, 6)), p)
    # at their desired velocities, only the repulsion acts: A exp((2r - d)/B) each way
    want = p.a_ped * np.exp((2 * p.radius - 1.0) / p.b_ped)
    np.testing.assert_allclose(acc, [[-want, 0.0], [want, 0.0]], rtol=1e-12)


def test_a_vehicle_pushes_a_walker_away_from_its_side():
    from simgen.backends.highway_walkers import SocialForce, box_offsets, social_force

    p = SocialForce()
    car = np.array([[0.0, 0.0, np.pi / 2, 5.0, 2.0, 0.0]])  # heading north: 2 m wide in x
    walker = np.array([[2.0, 0.5]])  # 1 m east of its right side
    rel, inside = box_offsets(walker, car)
    np.testing.assert_allclose(rel[0, 0], [1.0, 0.0], atol=1e-12)
    assert not inside.any()
    acc = social_force(walker, np.zeros((1, 2)), np.zeros((1, 2)), car, p)
    np.testing.assert_allclose(
        acc[0], [p.a_veh * np.exp((p.radius - 1.0) / p.b_veh), 0.0], atol=1e-12
    )


def test_walkers_wait_for_a_vehicle_heading_for_the_crossing():
    from simgen.backends.highway_walkers import SocialForce, Walkers, Walkways

    p = SocialForce()
    w = Walkers(
        Walkways([np.array([[-10.0, 6.0], [10.0, 6.0]])], []), np.random.default_rng(0), 0, p
    )
    c0, c1 = np.array([0.0, 6.0]), np.array([0.0, -6.0])  # crossing a road along x
    assert w.safe_to_cross(c0, c1, np.zeros((0, 6)))
    coming = np.array([[-30.0, 2.0, 0.0, 5.0, 2.0, 10.0]])  # 30 m away at 10 m/s: 3 s
    assert not w.safe_to_cross(c0, c1, coming)
    going = coming * [[1, 1, 0, 1, 1, 1]] + [[0, 0, np.pi, 0, 0, 0]]  # the same, driving away
    assert w.safe_to_cross(c0, c1, going)
    far = coming * [[10, 1, 1, 1, 1, 1]]  # 300 m away: 30 s
    assert w.safe_to_cross(c0, c1, far)
    on_it = np.array([[1.0, 2.0, 0.0, 5.0, 2.0, 0.0]])  # stopped across the crossing
    assert not w.safe_to_cross(c0, c1, on_it)


def test_a_walker_pushed_by_a_vehicle_stays_inside_its_sidewalk():
    from simgen.backends.highway_walkers import SocialForce, Walkers, Walkways

    p = SocialForce()
    w = Walkers(
        Walkways([np.array([[0.0, 0.0], [200.0, 0.0]])], []), np.random.default_rng(1), 1, p
    )
    w.populate(np.array([100.0, 0.0]))
    assert len(w.ids) == 1
    ys = []
    for _ in range(40):  # a car 0.6 m from the walker's side, pushing it off the sidewalk
        x, y = w.pos[0]
        car = np.array([[x, y - 1.6, 0.0, 5.0, 2.0, 0.0]])
        w.step(0.1, w.pos[0].copy(), car)
        ys.append(w.pos[0, 1])
    lim = p.sidewalk_half - p.radius
    assert max(ys) > 0.9 * lim  # pushed to the edge ...
    assert max(np.abs(ys)) <= lim + 1e-12  # ... and no farther


@pytest.mark.slow
def test_bench_highway_part_prints_scenes_per_second_and_their_ratio():
    import subprocess
    import sys

    proc = subprocess.run(
        [sys.executable, "bench/bench_generate.py", "--parts", "highway", "--highway-maps",
         "merge", "--highway-n", "2", "--highway-frames", "30", "--repeats", "1"],
        cwd=Path(__file__).parents[1], capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    raw, gen, ratio = map(
        float, re.search(r"^  merge\s+([\d.]+)\s+([\d.]+)\s+([\d.]+)$", proc.stdout, re.M).groups()
    )
    assert raw > 0 and gen > 0
    # one simulation of 2 scenes: the ratio is the two sides' times, so their rates' ratio
    assert ratio == pytest.approx(raw / gen, rel=0.02, abs=0.01)


def test_an_episode_does_not_depend_on_the_maps_run_before_it_in_the_process():
    from simgen.backends.highway import HighwayBackend

    def clip(kind: str) -> np.ndarray:
        b = HighwayBackend(kind, 0.1, 3, vehicle_rate=0.15, pedestrians=5)
        b.start()
        try:
            return b.record(40).xy
        finally:
            b.close()

    first = clip("highway")
    clip("intersection")  # its reset changes highway-env's IDM class parameters
    np.testing.assert_array_equal(clip("highway"), first)


@pytest.mark.slow
def test_sigkill_then_resume_equals_uninterrupted(tmp_path):
    flags = ["--backend", "highway", "--map", "merge", "--n", "6", "--frames", "30",
             "--scenes-per-sim", "1", "--seed", "2", "--quiet"]  # fmt: skip
    run_generate([*flags, "--out", tmp_path / "ref"], timeout=300)
    out = tmp_path / "ds"
    proc = popen_generate([*flags, "--out", out])
    killed = bool(kill_after_first_shard(proc, out, 120))
    assert killed, "the run ended before it could be killed; raise --n"
    assert not json.loads((out / "manifest.json").read_text())["complete"]
    run_generate([*flags, "--out", out, "--resume"], timeout=300)
    assert_same_dataset(tmp_path / "ref", out)
    assert not leftover_tmp(out)


def test_escorts_start_ahead_of_the_ego_on_its_road_at_its_speed():
    from simgen.backends.highway import HighwayBackend

    b = HighwayBackend("merge", 0.1, 1, vehicle_rate=0.0, pedestrians=0, escorts=2)
    b.start()
    try:
        b.new_episode()
        e = b.ego
        esc = [v for v in b.env.road.vehicles if v.target_speed == b.ego_speed and v is not e]
        assert len(esc) == 2
        for v in esc:
            assert (
                v.lane_index[:2] == e.lane_index[:2] and abs(v.lane_index[2] - e.lane_index[2]) <= 1
            )
            assert 18.0 <= v.position[0] - e.position[0] <= 65.0 and not v.enable_lane_change
        xs = b.record(100).ego[:, 0]
        assert xs[-1] - xs[0] > 0.9 * 9.9 * b.ego_speed  # the ego keeps its speed behind them
    finally:
        b.close()
