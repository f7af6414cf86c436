"""Several egos in one simulation (``--egos-per-sim K``, issue 14).

Independent truths: two cameras' scenes from one simulation hold the same agents at the
same exact positions at the same time stamps; the other camera car, seen as an agent,
carries the other scene's camera (its pose from the camera mount's definition); the scene
ids are dealt out to the cameras in turn; the dataset is the same byte for byte whatever
the number of workers. The projection checks of ``test_scene_contract`` run on these
scenes too. Small runs on a 3 x 3 grid of 80 m blocks, so that the two cameras share
traffic.
"""

from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np
import pytest
from conftest import assert_same_dataset, run_generate
from test_scene_contract import (
    simulate,
    test_reprojection_with_stored_P_reproduces_pixels,  # noqa: F401  (runs on `generated`)
    test_stored_P_is_K_times_extrinsic_from_the_pose,  # noqa: F401
)

from simgen import camera as cam
from simgen.backends.sumo_ego import hand_over
from simgen.backends.sumo_traffic import EGO_SIZE
from simgen.chunk import camera_scenes, chunk_junctions, make_backend, static_views
from simgen.config import (
    CameraConfig,
    GeneratorConfig,
    MapConfig,
    TrafficConfig,
    apply_preset,
    replace,
)
from simgen.errors import SimgenError
from simgen.generate import make_map

K = 2
SMALL_MAP = MapConfig(size=3, spacing=80.0)


def make_cfg(mode: str = "ego", k: int = K, n: int = 4) -> GeneratorConfig:
    return GeneratorConfig(
        n=n,
        frames=60,
        scenes_per_sim=4,
        map=SMALL_MAP,
        traffic=TrafficConfig(warmup=60.0, egos_per_sim=k),
        camera=CameraConfig(mode=mode),
    ).validate()


@pytest.fixture(scope="module", params=["ego", "static"])
def generated(request, tmp_path_factory):
    """(config, map dir, scenes as simulated, the same scenes read back) for K = 2."""
    cfg = make_cfg(request.param)
    map_dir, scenes, read = simulate(cfg, tmp_path_factory.mktemp(f"egos-{request.param}"))
    return cfg, map_dir, scenes, read


def test_scene_ids_are_dealt_out_to_the_cameras_in_turn():
    cfg = make_cfg(n=11)
    assert camera_scenes(cfg, 0) == [[0, 2], [1, 3]]
    cfg = GeneratorConfig(n=11, scenes_per_sim=7, traffic=TrafficConfig(egos_per_sim=3))
    assert camera_scenes(cfg, 1) == [[7, 10], [8], [9]]


def test_every_scene_is_made_once_and_two_cameras_share_each_clip(generated):
    cfg, _, scenes, read = generated
    assert [s.scene_id for s in scenes] == list(range(cfg.n))
    assert [s.scene_id for s in read] == list(range(cfg.n))
    dt = cfg.dt
    for j in range(0, cfg.n, K):  # scenes j and j + 1: the same clip, camera 0 and camera 1
        np.testing.assert_array_equal(scenes[j].time, scenes[j + 1].time)
    for k in range(K):  # each camera's clips follow one another
        a, b = scenes[k], scenes[k + K]
        assert b.time[0] == pytest.approx(a.time[-1] + dt)


def test_the_cameras_ride_different_vehicles_or_watch_different_junctions(generated):
    cfg, _, scenes, _ = generated
    a, b = scenes[0], scenes[1]
    apart = np.linalg.norm(a.ego_pose[:, :2] - b.ego_pose[:, :2], axis=1)
    assert apart.min() > 5.0  # the two cameras are never at one place
    if cfg.camera.mode == "static":
        assert np.ptp(a.ego_pose, axis=0).max() == 0 and np.ptp(b.ego_pose, axis=0).max() == 0


def test_same_agent_same_exact_position_at_the_same_time_in_both_cameras(generated):
    _, _, scenes, _ = generated
    shared = 0
    for j in range(0, len(scenes), K):
        a, b = scenes[j], scenes[j + 1]
        col_b = {aid: i for i, aid in enumerate(b.agent_id)}
        for i, aid in enumerate(a.agent_id):
            if aid not in col_b:
                continue
            both = a.present[:, i] & b.present[:, col_b[aid]]
            np.testing.assert_array_equal(a.pos[both, i], b.pos[both, col_b[aid]])
            np.testing.assert_array_equal(a.heading[both, i], b.heading[both, col_b[aid]])
            assert a.agent_type[i] == b.agent_type[col_b[aid]]
            shared += int(both.sum())
    assert shared > 500  # agent-frames seen by both cameras


def test_the_other_camera_car_is_a_vehicle_that_carries_the_other_camera(generated):
    cfg, _, scenes, _ = generated
    if cfg.camera.mode == "static":
        assert not any(str(a).startswith("ego") for s in scenes for a in s.agent_id)
        return
    checked = 0
    for j in range(0, len(scenes), K):
        for mine, other, other_id in ((j, j + 1, "ego1"), (j + 1, j, "ego")):
            s = scenes[mine]
            ids = list(s.agent_id)
            assert ("ego" if mine % K == 0 else "ego1") not in ids  # not in its own scene
            if other_id not in ids:
                continue
            i = ids.index(other_id)
            assert s.agent_type[i] == "vehicle"
            f = s.present[:, i]
            pose = cam.mounted_pose(
                s.pos[f, i, :2], s.heading[f, i], s.pos[f, i, 2], cfg.camera.mount
            )
            np.testing.assert_allclose(pose, scenes[other].ego_pose[f], atol=1e-9)
            checked += int(f.sum())
    assert checked > 0


def test_static_cameras_watch_distinct_junctions_and_too_many_are_refused(tmp_path):
    cfg = make_cfg("static", k=3)
    views = static_views(make_map(cfg, tmp_path) / "net.net.xml", cfg)
    picked = chunk_junctions(cfg, 0, list(views), 3)
    assert len(set(picked)) == 3 and set(picked) <= set(views)
    assert chunk_junctions(cfg, 0, list(views), 1) == picked[:1]  # K = 1's junction first
    with pytest.raises(SimgenError, match="--egos-per-sim"):
        chunk_junctions(cfg, 0, list(views), len(views) + 1)


def test_highway_backend_refuses_several_egos():
    with pytest.raises(SimgenError, match="--backend sumo"):
        GeneratorConfig(
            backend="highway", map=MapConfig(kind="highway"), traffic=TrafficConfig(egos_per_sim=2)
        ).validate()


FLAGS = [
    "--n", "8", "--frames", "40", "--scenes-per-sim", "4", "--warmup", "40", "--seed", "5",
    "--egos-per-sim", "2", "--map-size", "3", "--quiet",
]  # fmt: skip


@pytest.mark.slow
def test_same_seed_same_dataset_with_one_or_two_workers(tmp_path):
    one, two = tmp_path / "one", tmp_path / "two"
    run_generate([*FLAGS, "--workers", "1", "--out", one], timeout=300)
    run_generate([*FLAGS, "--workers", "2", "--out", two], timeout=300)
    assert_same_dataset(one, two)
    config = json.loads((one / "manifest.json").read_text())["config"]
    assert config["traffic"]["egos_per_sim"] == 2


def test_backend_gives_each_ego_its_own_start_view_and_share_of_the_crowd(tmp_path):
    cfg = replace(make_cfg(k=3), traffic=replace(make_cfg(k=3).traffic, focus_pedestrians=7))
    backend = make_backend(cfg, 0, make_map(cfg, tmp_path) / "net.net.xml", tmp_path)
    backend.start()
    try:
        assert [f.n_peds for f in backend.foci] == [3, 2, 2]  # 7 persons shared by 3 cameras
        assert [f.n_escorts for f in backend.foci] == [2, 2, 2]  # escorts are per ego
        starts = [c.start_edge for c in backend.cars]
        assert len(set(starts)) == 3
        backend.warm_up(20.0)
        batches = backend.record_egos(5)
        ls = backend.libsumo
        for eid, batch in zip(["ego", "ego1", "ego2"], batches, strict=True):
            x, y = ls.vehicle.getPosition(eid)  # SUMO's front bumper, last frame
            h = np.radians(90.0 - ls.vehicle.getAngle(eid))
            back = EGO_SIZE[0] / 2
            np.testing.assert_allclose(
                batch.ego[-1], [x - back * np.cos(h), y - back * np.sin(h), 0.0, h], atol=1e-9
            )
            rows = {(f, batch.ids[a]) for f, a in zip(batch.frame, batch.agent, strict=True)}
            assert (4, eid) not in rows  # its own car is not an agent of its batch
            assert all((4, e) in rows for e in {"ego", "ego1", "ego2"} - {eid})
            assert backend.agent_info(eid).type == "vehicle"
        np.testing.assert_array_equal(batches[0].time, batches[2].time)
    finally:
        backend.close()


def test_egos_start_on_distinct_edges(tmp_path):
    cfg = make_cfg(k=12)  # 12 egos on the 3 x 3 grid's 24 edges: a random draw would repeat
    backend = make_backend(cfg, 0, make_map(cfg, tmp_path) / "net.net.xml", tmp_path)
    backend.start()
    try:
        starts = [c.start_edge for c in backend.cars]
        assert len(starts) == 12 and len(set(starts)) == 12
        backend.warm_up(1.0)
        ls = backend.libsumo
        on = set(ls.vehicle.getIDList()) | set(ls.simulation.getPendingVehicles())
        assert on >= {"ego", "ego11"}
    finally:
        backend.close()


def test_walking_robots_are_left_out_of_each_others_batches(tmp_path):
    base = apply_preset(GeneratorConfig(), "jrdb")
    cfg = replace(base, map=SMALL_MAP, traffic=replace(base.traffic, egos_per_sim=2)).validate()
    backend = make_backend(cfg, 0, make_map(cfg, tmp_path) / "net.net.xml", tmp_path)
    backend.start()
    try:
        assert len(backend.robots) == 2 and backend.robots[0].start_edge is not None
        assert backend.robots[0].start_edge != backend.robots[1].start_edge
        backend.warm_up(10.0)
        batches = backend.record_egos(3)
        for eid, batch in zip(["ego", "ego1"], batches, strict=True):
            assert np.isfinite(batch.ego).all()
            x, y = backend.libsumo.person.getPosition(eid)
            assert np.hypot(batch.ego[-1, 0] - x, batch.ego[-1, 1] - y) < 0.5  # its own robot
            # no robot among the agents: the scene contract has no robot type
            assert not {batch.ids[a] for a in batch.agent} & {"ego", "ego1"}
    finally:
        backend.close()


def test_an_agent_leaving_one_camera_goes_to_the_nearest_other_camera_within_reach():
    foci = [SimpleNamespace(persons=[], cars=[]) for _ in range(4)]
    # camera 0 hands over; camera 2 is missing (NaN); cameras 1 and 3 at 50 and 60 m
    points = np.array([[0.0, 0.0], [50.0, 0.0], [np.nan, np.nan], [0.0, 60.0]])
    persons, vehicles = object(), object()
    take = hand_over(0, lambda: points, foci, 70.0, persons)
    assert take("ped1", persons, np.array([0.0, 0.0]))  # at camera 0 itself: 1 is nearest
    assert take("car1", vehicles, np.array([0.0, 55.0]))  # 5 m from camera 3
    assert not take("ped2", persons, np.array([200.0, 0.0]))  # 150 m from every camera
    assert [f.persons for f in foci] == [[], ["ped1"], [], []]
    assert [f.cars for f in foci] == [[], [], [], ["car1"]]
