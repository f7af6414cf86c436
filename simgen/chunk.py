"""Produce one chunk: one simulation, warmed up once, cut into consecutive scenes.

A chunk's content depends only on the generator config, the run seed and the chunk index,
so a dataset is the same whatever the number of workers.

With ``traffic.egos_per_sim`` K above 1 the simulation carries K cameras (K egos, or K
fixed cameras at K distinct junctions) and records one clip for all of them at a time: the
chunk's scene ids are dealt out to the cameras in turn (:func:`camera_scenes`: scene
``start + j*K + k`` is camera ``k``'s ``j``-th), and each camera fills its own list in
order, a dropped clip's scene id going to that camera's next clip, with a clip budget of its
own. Recording stops once every camera has its scenes or has spent its budget.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from simgen import camera as cam
from simgen import seeds
from simgen.backends.base import Backend, FrameBatch
from simgen.backends.sumo import SumoBackend
from simgen.backends.sumo_map import read_net
from simgen.build import build_scene
from simgen.config import CameraConfig, GeneratorConfig
from simgen.dataset.files import sim_dir_prefix
from simgen.errors import SimgenError
from simgen.maps import MapInfo
from simgen.scene import Scene
from simgen.visibility import BuildingIndex
from simgen.windows import count_usable


def static_views(net_file: Path, cfg: GeneratorConfig) -> dict[str, list[np.ndarray]]:
    """Candidate fixed-camera poses (6,) by junction id: on each incoming road of each
    traffic-light junction, ``static_offset`` metres back from the junction, just past the
    right sidewalk, facing it."""
    net = read_net(str(net_file))
    c = cfg.camera
    views: dict[str, list[np.ndarray]] = {}
    for node in sorted(net.getNodes(), key=lambda n: n.getID()):
        if node.getType() != "traffic_light":
            continue
        jx, jy = node.getCoord()[:2]
        for edge in sorted(node.getIncoming(), key=lambda e: e.getID()):
            if edge.getFunction() != "":
                continue
            shape = np.asarray(edge.getShape())[:, :2]
            d = shape[-1] - shape[-2]
            d = d / (np.linalg.norm(d) + 1e-9)
            right = np.array([d[1], -d[0]])
            width = sum(lane.getWidth() for lane in edge.getLanes())
            # An edge's lanes lie to the right of its shape; the camera stands just past the sidewalk.
            p = np.array([jx, jy]) - c.static_offset * d + (width + 0.8) * right
            yaw = float(np.arctan2(jy - p[1], jx - p[0]))
            pose = np.array([p[0], p[1], c.static_height, yaw, c.static_pitch, 0.0])
            views.setdefault(node.getID(), []).append(pose)
    if not views:
        raise SimgenError(
            f"the network {net_file} has no traffic-light junction for a fixed camera to watch; "
            "use --camera ego or another --map"
        )
    return views


def chunk_junction(cfg: GeneratorConfig, chunk: int, junctions: list[str]) -> str:
    """The junction a fixed camera watches in chunk ``chunk`` (one per simulation, so that
    the focus traffic gathers there)."""
    return chunk_junctions(cfg, chunk, junctions, 1)[0]


def chunk_junctions(cfg: GeneratorConfig, chunk: int, junctions: list[str], k: int) -> list[str]:
    """The ``k`` distinct junctions ``k`` fixed cameras watch in chunk ``chunk``, the first
    one :func:`chunk_junction`'s; more cameras than junctions is refused."""
    if k > len(junctions):
        raise SimgenError(
            f"--egos-per-sim {k} with --camera static needs {k} traffic-light junctions and "
            f"the map has {len(junctions)}; lower --egos-per-sim or use a larger --map"
        )
    rng = np.random.default_rng([seeds.sim_seed(cfg.seed, chunk), 0x7C])
    left = sorted(junctions)
    picked = [left.pop(int(rng.integers(len(left))))]
    while len(picked) < k:
        picked.append(left.pop(int(rng.integers(len(left)))))
    return picked


def camera_scenes(cfg: GeneratorConfig, chunk: int) -> list[list[int]]:
    """The scene ids of chunk ``chunk`` by camera: camera ``k`` of K (``egos_per_sim``)
    makes scenes ``start + k``, ``start + k + K``, ... in that order."""
    ids = list(cfg.chunk_scenes(chunk))
    K = cfg.traffic.egos_per_sim
    return [ids[k::K] for k in range(K)]


def make_backend(
    cfg: GeneratorConfig,
    chunk: int,
    net_file: Path,
    work_dir: Path | None = None,
    junction: str | list[str] | None = None,
) -> Backend:
    """The (not yet started) simulation of chunk ``chunk``: its traffic, seed and duration;
    ``junction`` is the one a fixed camera watches (the focus traffic gathers there), or
    the list of those the ``egos_per_sim`` fixed cameras watch. ``cfg.backend`` picks the
    simulator; highway-env is imported only for ``highway``."""
    t = cfg.traffic
    if cfg.backend == "highway":
        from simgen.backends.highway import HighwayBackend

        return HighwayBackend(
            cfg.map.kind,
            cfg.dt,
            seeds.sim_seed(cfg.seed, chunk),
            vehicle_rate=t.vehicle_rate / 2,
            pedestrians=t.focus_pedestrians,
            escorts=t.escorts,
        )
    ego = cfg.camera.mode == "ego"
    focus = None
    if t.focus_pedestrians > 0 or (ego and t.escorts > 0):
        focus = {
            "pedestrians": t.focus_pedestrians,
            "escorts": t.escorts if ego else 0,
            "reach": cfg.camera.radius,
            "ahead": (t.focus_ahead_min, t.focus_ahead_max),
            "escort_speed": t.ego_speed,
            "side_share": t.focus_side_share,
            "bicycle_share": t.escort_bicycle_share,
        }
        if not ego:
            focus["junction"] = junction
    return SumoBackend(
        net_file,
        cfg.dt,
        cfg.sim_duration(max(len(ids) for ids in camera_scenes(cfg, chunk))),
        seeds.sim_seed(cfg.seed, chunk),
        vehicle_rate=t.vehicle_rate,
        pedestrian_rate=t.pedestrian_rate,
        shares={"truck": t.truck_share, "bus": t.bus_share, "bicycle": t.bicycle_share},
        ego=ego,
        ego_speed=t.ego_speed,
        ego_kind=t.ego_kind,
        focus=focus,
        work_dir=work_dir,
        work_prefix=sim_dir_prefix(chunk),
        egos=t.egos_per_sim,
        every=t.frames_per_step,
    )


def drawn_mount(c: CameraConfig, rng: np.random.Generator) -> cam.Mount:
    """The clip's mount: ``c.mount``, or with ``c.jitter_*`` set, each of height, pitch, roll
    and yaw drawn uniformly within its half-range about it (nothing is drawn otherwise)."""
    jit = np.array([c.jitter_height, c.jitter_pitch, c.jitter_roll, c.jitter_yaw])
    if not jit.any():
        return c.mount
    d = rng.uniform(-1.0, 1.0, 4) * jit
    m = c.mount
    return replace(
        m, height=m.height + d[0], pitch=m.pitch + d[1], roll=m.roll + d[2], yaw=m.yaw + d[3]
    )


def clip_pose(
    batch: FrameBatch, cfg: GeneratorConfig, views: list[np.ndarray], rng: np.random.Generator
) -> np.ndarray | None:
    """The camera poses (T, 6) of a recorded clip: mounted on the ego (None if the ego is
    missing at some frame, where the camera would jump), or a fixed view drawn from
    ``views`` with ``rng``."""
    if cfg.camera.mode == "ego":
        e = batch.ego
        if not np.isfinite(e).all():
            return None
        return cam.mounted_pose(e[:, :2], e[:, 3], e[:, 2], drawn_mount(cfg.camera, rng))
    return np.repeat(views[int(rng.integers(len(views)))][None], batch.n_frames, axis=0)


def run_chunk(
    cfg: GeneratorConfig,
    chunk: int,
    map_dir: Path,
    map_info: MapInfo,
    buildings: BuildingIndex | None,
    on_scene: Callable[[], None] | None = None,
    work_dir: Path | None = None,
    skipped: Counter | None = None,
) -> list[Scene]:
    """Simulate chunk ``chunk`` and return its scenes by scene id; ``on_scene`` is called
    after each.

    Clips are recorded one after another, for all the simulation's cameras at once (see
    the module doc); one whose ego camera is missing at some frame, or (with
    ``cfg.min_usable``) that holds no usable window, is dropped and counted in ``skipped``
    by reason, and that camera's next clip takes its scene id. After ``cfg.clip_budget``
    clips of its own a camera stops with what it has (counted too).
    ``work_dir`` holds the simulation's temporary files (see :class:`SumoBackend`).
    """
    skipped = Counter() if skipped is None else skipped
    T = cfg.frames
    K = cfg.traffic.egos_per_sim
    net_file = Path(map_dir) / "net.net.xml"
    ego = cfg.camera.mode == "ego"
    views: list[list[np.ndarray]] = [[] for _ in range(K)]
    junctions: list[str] | None = None
    if not ego:
        by_junction = static_views(net_file, cfg)
        junctions = chunk_junctions(cfg, chunk, list(by_junction), K)
        views = [by_junction[j] for j in junctions]
    backend = make_backend(
        cfg, chunk, net_file, work_dir, junctions[0] if K == 1 and junctions else junctions
    )
    todo = camera_scenes(cfg, chunk)
    budget = [cfg.clip_budget(len(ids)) for ids in todo]
    scenes: list[Scene] = []
    noise_desc = cfg.noise.resolved()
    backend.start()
    try:
        backend.warm_up(cfg.traffic.warmup)
        while any(ids and left for ids, left in zip(todo, budget, strict=True)):
            batches = backend.record_egos(T) if K > 1 else [backend.record(T)]
            for k, batch in enumerate(batches):
                if not todo[k] or not budget[k]:
                    continue
                budget[k] -= 1
                scene = _clip_scene(
                    cfg,
                    todo[k][0],
                    batch,
                    backend,
                    views[k],
                    map_info,
                    buildings,
                    noise_desc,
                    skipped,
                )
                if scene is None:
                    continue
                todo[k].pop(0)
                scenes.append(scene)
                if on_scene is not None:
                    on_scene()
        skipped["not made (clip budget spent)"] += sum(len(ids) for ids in todo)
    finally:
        backend.close()
    return sorted(scenes, key=lambda sc: sc.scene_id)


def _clip_scene(
    cfg: GeneratorConfig,
    sid: int,
    batch: FrameBatch,
    backend: Backend,
    views: list[np.ndarray],
    map_info: MapInfo,
    buildings: BuildingIndex | None,
    noise_desc: dict[str, Any],
    skipped: Counter,
) -> Scene | None:
    """Scene ``sid`` from one camera's clip, or None (counted in ``skipped``) if the clip
    is dropped: no camera at some frame, or with ``cfg.min_usable`` no usable window."""
    sseed = seeds.scene_seed(cfg.seed, sid)
    pose = clip_pose(batch, cfg, views, np.random.default_rng(sseed))
    if pose is None:
        skipped["no camera"] += 1
        return None
    scene = build_scene(
        sid,
        sseed,
        batch,
        backend.agent_info,
        pose,
        cfg,
        map_info,
        buildings,
        seeds.noise_seed(cfg.seed, sid),
        noise_desc,
    )
    if cfg.min_usable and not count_usable(scene, cfg.min_usable, cfg.windows):
        skipped["no usable window"] += 1
        return None
    return scene
