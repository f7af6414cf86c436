"""Turn a run of simulator frames into a :class:`~simgen.scene.Scene`.

Steps: pick the scene's agents (those within ``camera.radius`` of the camera at some
frame), stack their exact states into ``(T, N)`` arrays, compute the camera matrices,
project points and boxes, decide visibility, and draw the positioning noise.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from simgen import camera as cam
from simgen import grid, rig
from simgen.backends.base import AgentInfo, FrameBatch
from simgen.config import GeneratorConfig
from simgen.geo import to_latlon
from simgen.maps import MapInfo
from simgen.noise.draw import draw_noise
from simgen.panorama import get_panorama
from simgen.scene import Scene
from simgen.visibility import BuildingIndex, occlusion


def stack_frames(
    batch: FrameBatch, info_of: Callable[[str], AgentInfo], cam_xy: np.ndarray, radius: float
):
    """Exact states of the agents that come within ``radius`` metres of the camera.

    Returns ids (N,), types (N,), size (N, 3), pos (T, N, 3) footprint centres,
    heading (T, N), present (T, N), with agents sorted by id.
    """
    T = batch.n_frames
    codes = np.flatnonzero(np.bincount(batch.agent, minlength=len(batch.ids)))
    offsets = np.zeros(len(batch.ids))
    offsets[codes] = [info_of(batch.ids[c]).offset for c in codes]
    # A reported point farther than radius + offset cannot have its footprint centre within
    # radius: keep only the rows of agents that pass this cheap test at some frame.
    reach = radius + offsets.max(initial=0.0)
    cx, cy = cam_xy[:, 0], cam_xy[:, 1]
    dx = batch.xy[:, 0] - cx.take(batch.frame)
    dy = batch.xy[:, 1] - cy.take(batch.frame)
    maybe = np.zeros(len(batch.ids), dtype=bool)
    maybe[batch.agent[dx * dx + dy * dy <= reach * reach]] = True
    rows = np.flatnonzero(maybe.take(batch.agent))
    agent, frame, heading = batch.agent.take(rows), batch.frame.take(rows), batch.heading.take(rows)
    back = offsets.take(agent)
    x = batch.xy[:, 0].take(rows) - back * np.cos(heading)
    y = batch.xy[:, 1].take(rows) - back * np.sin(heading)
    dx, dy = x - cx.take(frame), y - cy.take(frame)
    near = np.zeros(len(batch.ids), dtype=bool)
    near[agent[dx * dx + dy * dy <= radius * radius]] = True
    near_codes = np.flatnonzero(near)
    ids = np.array([batch.ids[c] for c in near_codes], dtype=object)
    order = np.argsort(ids, kind="stable")
    near_codes, ids = near_codes[order], ids[order]
    N = len(near_codes)
    col = np.full(len(batch.ids), -1)
    col[near_codes] = np.arange(N)
    cols = col.take(agent)
    keep = cols >= 0
    flat = frame[keep] * N + cols[keep]
    info = [info_of(i) for i in ids]
    pos = np.full(T * N * 3, np.nan)  # (T, N, 3) filled through its flat view
    base = flat * 3
    pos[base], pos[base + 1], pos[base + 2] = x[keep], y[keep], 0.0
    pos = pos.reshape(T, N, 3)
    head = grid.scatter(flat, (T, N), heading[keep])
    present = grid.scatter(flat, (T, N), True, fill=False)
    types = np.array([a.type for a in info], dtype=object)
    size = np.array([[a.length, a.width, a.height] for a in info], dtype=np.float64).reshape(N, 3)
    return ids, types, size, pos, head, present


def _column_rows(a: np.ndarray, flat: np.ndarray) -> np.ndarray:
    """Rows ``flat`` of grid ``a`` (T, N, k) as (len(flat), k) laid out column by column:
    the values of :func:`grid.gather`, with each column contiguous (the projection
    combines whole columns, which runs faster on contiguous ones)."""
    return np.stack([a[..., j].reshape(-1).take(flat) for j in range(a.shape[-1])]).T


def build_scene(
    scene_id: int,
    seed: int,
    batch: FrameBatch,
    info_of: Callable[[str], AgentInfo],
    cam_pose: np.ndarray,
    cfg: GeneratorConfig,
    map_info: MapInfo,
    buildings: BuildingIndex | None,
    noise_seed: int,
    noise_desc: dict | None = None,
) -> Scene:
    """Assemble one scene from a batch of ``T`` frames and the camera poses (T, 6).

    ``noise_desc`` is ``cfg.noise.resolved()`` when the caller has it already (it is the
    same for every scene of a run; the scene's ``noise`` shares its nested dicts).
    """
    c = cfg.camera
    intr = cam.get_intrinsics(c.intrinsics)
    K = intr.K
    ids, types, size, pos, heading, present = stack_frames(
        batch, info_of, cam_pose[:, :2], c.radius
    )
    T, N = present.shape
    extrinsic = cam.extrinsics(cam_pose)
    P = cam.projection_matrices(K, extrinsic)
    W, H = intr.width, intr.height
    # Projection and the masks run over the present rows, then go back to (T, N) grids.
    flat = np.flatnonzero(present)
    t, i = np.divmod(flat, N)
    c2, b, d = cam.project_box_rows(
        P, _column_rows(pos, flat), heading.reshape(-1).take(flat), size.T.take(i, axis=1).T, t
    )
    x1, y1, x2, y2 = b.T
    with np.errstate(invalid="ignore"):
        front = d > c.near
        fov = front & cam.in_image(c2, W, H)
        box_ok = front & np.isfinite(x1) & np.isfinite(y1) & np.isfinite(x2) & np.isfinite(y2)
        overlap = box_ok & (x2 > 0) & (x1 < W) & (y2 > 0) & (y1 < H)
    center2d = grid.scatter(flat, (T, N, 2), c2)
    box2d = grid.scatter(flat, (T, N, 4), b)
    depth = grid.scatter(flat, (T, N), d)
    in_front = grid.scatter(flat, (T, N), front, fill=False)
    in_fov = grid.scatter(flat, (T, N), fov, fill=False)
    overlaps = grid.scatter(flat, (T, N), overlap, fill=False)
    candidates = grid.scatter(flat, (T, N), fov & box_ok & (d <= c.far), fill=False)
    occ = occlusion(box2d, depth, candidates, overlaps, K, extrinsic, buildings)
    with np.errstate(invalid="ignore"):
        visible = candidates & (occ <= c.max_occlusion)
    view_tracks, view_frames, cameras = {}, {}, {}
    if c.rig or c.panorama:  # extra cameras on the mount (simgen.rig, simgen.panorama)
        rows = rig.Rows(
            flat,
            t,
            (T, N),
            grid.gather(pos, flat),
            heading.reshape(-1).take(flat),
            size.take(i, axis=0),
        )
        view_tracks, view_frames, cameras = rig.label_views(
            rig.get_rig(c.rig) if c.rig else (),
            get_panorama(c.panorama) if c.panorama else None,
            cam_pose,
            extrinsic,
            rows,
            (c.near, c.far, c.max_occlusion),
            buildings,
        )

    # Positioning noise, low-rate variants and IMU (simgen.noise owns this block).
    drawn = draw_noise(
        pos[..., :2],
        types,
        cfg.dt,
        cfg.noise,
        noise_seed,
        present=present,
        heading=heading,
        time=batch.time,
        buildings=buildings,
    )
    gps, gps_valid = drawn.gps, drawn.gps_valid
    latlon = to_latlon(gps, map_info.proj)
    desc = cfg.noise.resolved() if noise_desc is None else noise_desc
    noise = {"seed": int(noise_seed), **desc}
    return Scene(
        scene_id=int(scene_id),
        seed=int(seed),
        backend=cfg.backend,
        map=map_info.name,
        fps=cfg.fps,
        image_size=(W, H),
        K=K,
        lat0=map_info.lat0,
        lon0=map_info.lon0,
        noise=noise,
        time=batch.time,
        ego_pose=cam_pose,
        extrinsic=extrinsic,
        P=P,
        agent_id=ids,
        agent_type=types,
        size=size,
        pos=pos,
        heading=heading,
        present=present,
        gps=gps,
        gps_valid=gps_valid,
        latlon=latlon,
        box2d=box2d,
        center2d=center2d,
        depth=depth,
        in_front=in_front,
        in_fov=in_fov,
        occlusion=occ,
        visible=visible,
        # noise-drawn extra track columns (simgen.noise), then the extra cameras' labels
        extras={**drawn.extras, **view_tracks},
        near=c.near,
        far=c.far,
        max_occlusion=c.max_occlusion,
        frame_extras=view_frames,
        cameras=cameras,
    )
