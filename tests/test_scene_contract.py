"""The scene contract on real simulated scenes: geometry, noise, visibility, walkability."""

import json
from pathlib import Path

import numpy as np
import pytest
from conftest import sumo_backend

from simgen import camera as cam
from simgen.chunk import run_chunk
from simgen.config import CameraConfig, GeneratorConfig, TrafficConfig
from simgen.dataset import Dataset, write_shard
from simgen.generate import make_map
from simgen.maps import open_map
from simgen.noise import NoiseConfig, draw_noise

# A device whose error is known without the noise code: pedestrians and bicycles clean
# (gps == pos exactly), every other type one constant offset per agent and axis.
BIAS_SIGMA = 4.0
KNOWN_NOISE = NoiseConfig(
    by_type={"pedestrian": "clean", "bicycle": "clean"},
    default=[{"type": "bias", "sigma": BIAS_SIGMA}],
)


def make_cfg(
    noise: NoiseConfig | None = None, frames_per_step: int = 1, **camera
) -> GeneratorConfig:
    extra = {} if noise is None else {"noise": noise}
    return GeneratorConfig(
        n=2,
        frames=50,
        scenes_per_sim=2,
        # Busier than the default so that every check sees many agents of each kind.
        traffic=TrafficConfig(
            vehicle_rate=0.4, pedestrian_rate=0.4, warmup=150.0, frames_per_step=frames_per_step
        ),
        camera=CameraConfig(**camera),
        **extra,
    ).validate()


def simulate(cfg: GeneratorConfig, root: Path):
    """(map dir, scenes as simulated, the same scenes written to ``root`` and read back)."""
    map_dir = make_map(cfg, root)
    info, buildings = open_map(map_dir)
    scenes = run_chunk(cfg, 0, map_dir, info, buildings)
    record = write_shard(root, 0, scenes)
    manifest = {
        "format": "ost-sim",
        "format_version": 1,
        "config": cfg.to_dict(),
        "map_dir": str(map_dir.relative_to(root)),
        "shards": [record],
        "complete": True,
    }
    (root / "manifest.json").write_text(json.dumps(manifest))
    return map_dir, scenes, list(Dataset(root))


@pytest.fixture(scope="module", params=["ego", "static", "ego-every-3"])
def generated(request, tmp_path_factory):
    """(config, map dir, scenes as simulated, the same scenes read back from disk); in
    ``ego-every-3`` SUMO steps once every 3 frames and the frames between are interpolated."""
    mode, _, every = request.param.partition("-every-")
    cfg = make_cfg(mode=mode, frames_per_step=int(every or 1))
    map_dir, scenes, read = simulate(cfg, tmp_path_factory.mktemp(f"contract-{request.param}"))
    return cfg, map_dir, scenes, read


@pytest.fixture(scope="module")
def known_noise(tmp_path_factory):
    """The ego scenes again, with :data:`KNOWN_NOISE`: (config, scenes read back)."""
    cfg = make_cfg(noise=KNOWN_NOISE, mode="ego")
    _, _, read = simulate(cfg, tmp_path_factory.mktemp("contract-known-noise"))
    return cfg, read


def test_scenes_have_agents_of_both_kinds_and_some_in_sight(generated):
    _, _, scenes, _ = generated
    types = set(np.concatenate([s.agent_type for s in scenes]).tolist())
    assert "pedestrian" in types and types & {"vehicle", "truck", "bus", "bicycle"}
    assert types <= {"pedestrian", "vehicle", "truck", "bus", "bicycle"}
    assert sum(int(s.visible.sum()) for s in scenes) > 0
    assert sum(int((s.present & ~s.visible).sum()) for s in scenes) > 0


def _assert_reproduced(got, want, depth, near):
    """< 1e-6 px where every point involved is beyond the near plane; closer to the camera
    plane pixel coordinates grow like 1/depth (1e7 px at 5 mm) and any two ways of summing
    P @ X differ in their last bits, so there the agreement asked is float precision."""
    err = np.abs(got - want).max(axis=1)
    beyond = depth > near
    assert beyond.mean() > 0.9  # the absolute check covers nearly every row
    np.testing.assert_array_less(err[beyond], 1e-6)
    scale = np.abs(want[~beyond]).max(axis=1, initial=1.0)
    np.testing.assert_array_less(err[~beyond], 1e-6 + 1e-9 * scale)


def test_reprojection_with_stored_P_reproduces_pixels(generated):
    _, _, _, read = generated
    near = GeneratorConfig().camera.near
    checked_points = checked_boxes = 0
    for s in read:
        m = s.present & (s.depth > 0)
        t, i = np.nonzero(m)
        hom = np.einsum("mij,mj->mi", s.P[t], np.column_stack([s.pos[t, i], np.ones(len(t))]))
        uv = hom[:, :2] / hom[:, 2:3]
        _assert_reproduced(uv, s.center2d[t, i], hom[:, 2], near)
        np.testing.assert_allclose(hom[:, 2], s.depth[t, i], atol=1e-9)
        checked_points += len(t)
        # The box: min/max of the projected 3D box corners, from the stored size and heading.
        ok = np.isfinite(s.box2d[t, i]).all(axis=1)
        t, i = t[ok], i[ok]
        corners = cam.box_corners(s.pos[t, i], s.heading[t, i], s.size[i])  # (M, 8, 3)
        h = np.einsum("mij,mkj->mki", s.P[t][:, :, :3], corners) + s.P[t][:, None, :, 3]
        cu, cv = h[..., 0] / h[..., 2], h[..., 1] / h[..., 2]
        box = np.column_stack([cu.min(1), cv.min(1), cu.max(1), cv.max(1)]).reshape(-1, 4)
        _assert_reproduced(box, s.box2d[t, i], h[..., 2].min(axis=1), near)
        checked_boxes += len(t)
    assert checked_points > 100 and checked_boxes > 100


def hand_extrinsic(pose: np.ndarray) -> np.ndarray:
    """World -> camera [R|t] (T, 3, 4) from the pose, built from the axes' definitions: the
    rows of R are the camera's right, down and forward axes in world coordinates (forward
    from yaw and pitch, right horizontal, down = forward x right, both turned by the roll
    about forward), and t = -R @ C puts the camera centre C at the origin."""
    out = np.empty((len(pose), 3, 4))
    for k, (x, y, z, yaw, pitch, roll) in enumerate(pose):
        f = np.array([np.cos(pitch) * np.cos(yaw), np.cos(pitch) * np.sin(yaw), -np.sin(pitch)])
        r = np.array([np.sin(yaw), -np.cos(yaw), 0.0])
        d = np.cross(f, r)
        c, s = np.cos(roll), np.sin(roll)
        R = np.stack([c * r + s * d, -s * r + c * d, f])
        out[k, :, :3] = R
        out[k, :, 3] = -R @ np.array([x, y, z])
    return out


def test_stored_P_is_K_times_extrinsic_from_the_pose(generated):
    _, _, _, read = generated
    for s in read:
        np.testing.assert_allclose(s.extrinsic, hand_extrinsic(s.ego_pose), atol=1e-9)
        fx, fy, cx, cy = s.K[0, 0], s.K[1, 1], s.K[0, 2], s.K[1, 2]
        np.testing.assert_array_equal(s.K, [[fx, 0, cx], [0, fy, cy], [0, 0, 1]])
        # P = K [R|t] row by row: u-row = fx * x-row + cx * z-row, v-row likewise.
        E = s.extrinsic
        want = np.stack([fx * E[:, 0] + cx * E[:, 2], fy * E[:, 1] + cy * E[:, 2], E[:, 2]], 1)
        np.testing.assert_allclose(s.P, want, atol=1e-9)


def type_stream(name: str) -> int:
    """An agent type's generator stream as simgen.noise.draw documents it: the first 8
    bytes of its name (zero-padded) as a little-endian integer."""
    return int.from_bytes(name.encode()[:8].ljust(8, b"\0"), "little")


def test_gps_minus_pos_is_zero_for_clean_and_the_bias_for_a_bias_device(known_noise):
    """Truth that needs no noise code: clean devices give gps == pos exactly; a lone ``bias``
    model gives each agent one offset for the whole scene, the first normal(0, sigma) draws
    of the model's stream: child 0 of default_rng([scene noise seed, type stream])."""
    _, read = known_noise
    clean_rows = biased_agents = 0
    for s in read:
        m = s.present
        assert s.gps_valid[m].all()  # no dropout in either device
        err = s.gps - s.pos[..., :2]
        for name in sorted(set(s.agent_type.tolist())):
            cols = np.flatnonzero(s.agent_type == name)
            e, here = err[:, cols], m[:, cols]
            if name in ("pedestrian", "bicycle"):
                np.testing.assert_array_equal(s.gps[:, cols][here], s.pos[:, cols, :2][here])
                clean_rows += int(here.sum())
                continue
            rng = np.random.default_rng([s.noise["seed"], type_stream(name)]).spawn(1)[0]
            bias = rng.normal(0.0, BIAS_SIGMA, size=(1, len(cols), 2))
            want = np.broadcast_to(bias, e.shape)
            np.testing.assert_allclose(e[here], want[here], rtol=0, atol=1e-9)
            biased_agents += len(cols)
        assert np.isnan(s.gps[~m]).all()
    assert clean_rows > 100 and biased_agents >= 3


def test_gps_minus_pos_is_the_recorded_error_under_the_default_presets(generated):
    """With the default presets (phones at 1 Hz, vehicle receivers at the frame rate),
    gps - pos equals the drawn error ``NoiseDraw.error`` at every fix epoch (every present
    frame for full-rate devices) and between fixes holds the nearest fix."""
    _, _, _, read = generated
    fixes = 0
    for s in read:
        noise = NoiseConfig.from_resolved({k: v for k, v in s.noise.items() if k != "seed"})
        d = draw_noise(
            s.pos[..., :2], s.agent_type, 1.0 / s.fps, noise, s.noise["seed"],
            present=s.present, heading=s.heading, time=s.time,
        )  # fmt: skip
        fix = s.extras["gps_fix"]
        np.testing.assert_array_equal(fix, d.extras["gps_fix"])
        full = s.present & np.isin(s.agent_type, ["pedestrian", "bicycle"], invert=True)[None]
        assert (fix[full]).all() and not (fix & ~s.present).any()
        np.testing.assert_allclose((s.gps - s.pos[..., :2])[fix], d.error[fix], rtol=0, atol=1e-9)
        fixes += int(fix.sum())
        # A phone between fixes reports one of its fixes (nearest-held), never a new value.
        for k in np.flatnonzero(np.isin(s.agent_type, ["pedestrian", "bicycle"])):
            held = s.gps[s.present[:, k], k]
            at_fix = s.gps[fix[:, k], k]
            assert (held[:, None] == at_fix[None]).all(axis=2).any(axis=1).all()
        assert np.abs(s.gps[s.present] - s.pos[s.present, :2]).max() > 0  # not clean
    assert fixes > 100


def test_visible_implies_in_front_in_image_near_and_unoccluded(generated):
    cfg, _, scenes, _ = generated
    c = cfg.camera
    for s in scenes:
        W, H = s.image_size
        v = s.visible
        assert (s.depth[v] > c.near).all() and (s.depth[v] <= c.far).all()
        u, vv = s.center2d[v, 0], s.center2d[v, 1]
        assert ((u >= 0) & (u < W) & (vv >= 0) & (vv < H)).all()
        assert (s.occlusion[v] <= c.max_occlusion).all()
        assert not (v & ~s.present).any()
        np.testing.assert_array_equal(s.in_front, s.present & (s.depth > c.near))
        # ... and the converse: every agent meeting all four conditions is in sight.
        with np.errstate(invalid="ignore"):
            u, vv = s.center2d[..., 0], s.center2d[..., 1]
            inside = (u >= 0) & (u < W) & (vv >= 0) & (vv < H)
            want = s.present & (s.depth > c.near) & inside & (s.depth <= c.far)
            want &= s.occlusion <= c.max_occlusion
        np.testing.assert_array_equal(v, want)
    assert sum(int(s.visible.sum()) for s in scenes) > 0


def test_latlon_matches_sumo_geo_conversion(generated):
    _, map_dir, _, read = generated
    s = read[0]
    m = s.present & s.gps_valid
    pts = s.gps[m][:5]
    backend = sumo_backend(map_dir / "net.net.xml", 0.1, 10.0, 1, ego=False)
    backend.start()
    try:
        lonlat = np.array([backend.lonlat(float(x), float(y)) for x, y in pts])
    finally:
        backend.close()
    np.testing.assert_allclose(s.latlon[m][:5], lonlat[:, ::-1], atol=1e-8)


def test_pedestrians_lie_on_walkable_lanes(generated):
    import shapely
    import sumolib

    _, map_dir, scenes, _ = generated
    net = sumolib.net.readNet(
        str(map_dir / "net.net.xml"), withInternal=True, withPedestrianConnections=True
    )
    walk = []
    for edge in net.getEdges(withInternal=True):
        for lane in edge.getLanes():
            if lane.allows("pedestrian"):
                shape = np.asarray(lane.getShape())[:, :2]
                if edge.getFunction() == "walkingarea" and len(shape) >= 3:
                    walk.append(shapely.Polygon(shape).buffer(0))
                walk.append(shapely.LineString(shape).buffer(lane.getWidth() / 2))
    # We store a person's centre; SUMO's striping model lets one that squeezes past another
    # stand up to half its width (0.25 m) past the lane edge: 0.3 m half-length + 0.25 m.
    area = shapely.union_all(walk).buffer(0.55)
    pts = np.concatenate(
        [
            s.pos[s.present[:, k], k, :2]
            for s in scenes
            for k in np.flatnonzero(s.agent_type == "pedestrian")
        ]
    )
    assert len(pts) > 100
    inside = shapely.contains_xy(area, pts[:, 0], pts[:, 1])
    assert inside.mean() == 1.0, (
        f"{(~inside).sum()} of {len(pts)} pedestrian positions off walkable lanes"
    )


def test_static_camera_does_not_move_and_ego_camera_does(generated):
    cfg, _, scenes, _ = generated
    travelled = 0.0
    for s in scenes:
        spread = np.ptp(s.ego_pose[:, :2], axis=0).max()
        if cfg.camera.mode == "static":
            assert spread == 0.0
            assert (s.ego_pose[:, 2] == cfg.camera.static_height).all()
        else:
            np.testing.assert_array_equal(s.ego_pose[:, 2], cfg.camera.mount.height)
            travelled += float(np.linalg.norm(np.diff(s.ego_pose[:, :2], axis=0), axis=1).sum())
    if cfg.camera.mode == "ego":
        # A car may wait at a light for a scene, not for the whole simulation (2 x 5 s): a
        # camera that never moves fails (the old check let a constant heading excuse it).
        assert travelled > 1.0


def test_same_seed_same_scene(generated):
    cfg, map_dir, scenes, _ = generated
    info, buildings = open_map(map_dir)
    again = run_chunk(cfg, 0, map_dir, info, buildings)
    for a, b in zip(scenes, again, strict=True):
        np.testing.assert_array_equal(a.agent_id, b.agent_id)
        np.testing.assert_array_equal(a.pos, b.pos)
        np.testing.assert_array_equal(a.gps, b.gps)
        np.testing.assert_array_equal(a.visible, b.visible)


def test_data_files_exist(generated):
    _, map_dir, _, _ = generated
    assert (Path(map_dir) / "buildings.poly.xml").read_text().count("<poly ") > 10
