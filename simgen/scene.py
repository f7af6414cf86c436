"""The scene: one clip of ``T`` frames around one camera, with exact ground truth.

Field names, shapes and units are the project's data contract (see the README's "Scene"
table). Missing values: NaN for floats, False for flags, where the agent is not present.
"""

from __future__ import annotations

import json
from dataclasses import KW_ONLY, dataclass, field
from typing import Any

import numpy as np


@dataclass
class Scene:
    """One simulated clip. ``T`` frames, ``N`` agents; metres, radians, seconds, pixels."""

    scene_id: int
    seed: int
    backend: str
    map: str
    fps: float
    image_size: tuple[int, int]  # (W, H) pixels
    K: np.ndarray  # (3, 3)
    lat0: float  # geo origin of the world frame, degrees
    lon0: float
    noise: dict[str, Any]  # the noise configuration and seed that drew gps
    time: np.ndarray  # (T,) s, simulation time
    ego_pose: np.ndarray  # (T, 6) camera x, y, z, yaw, pitch, roll in the world frame
    extrinsic: np.ndarray  # (T, 3, 4) world -> camera [R|t]
    P: np.ndarray  # (T, 3, 4) K [R|t]
    agent_id: np.ndarray  # (N,) str
    agent_type: np.ndarray  # (N,) str: pedestrian, vehicle, truck, bus, bicycle
    size: np.ndarray  # (N, 3) length, width, height
    pos: np.ndarray  # (T, N, 3) exact footprint centre on the ground, world frame
    heading: np.ndarray  # (T, N) radians from +x, counter-clockwise
    present: np.ndarray  # (T, N) bool
    gps: np.ndarray  # (T, N, 2) noisy fix, world frame, metres
    gps_valid: np.ndarray  # (T, N) bool
    latlon: np.ndarray  # (T, N, 2) the noisy fix as WGS84 degrees (lat, lon)
    box2d: np.ndarray  # (T, N, 4) x1, y1, x2, y2 pixels of the projected 3D box
    center2d: np.ndarray  # (T, N, 2) u, v pixels of the projected reference point
    depth: np.ndarray  # (T, N) camera-frame depth of the reference point, metres
    in_front: np.ndarray  # (T, N) bool, depth > near plane
    in_fov: np.ndarray  # (T, N) bool, in front and center2d inside the image
    occlusion: np.ndarray  # (T, N) fraction of the box hidden, NaN outside the field of view
    visible: np.ndarray  # (T, N) bool, in-sight
    extras: dict[str, np.ndarray] = field(default_factory=dict)  # (T, N, ...) optional, e.g. IMU
    _: KW_ONLY
    # What counted as in-sight when ``visible`` was decided (simgen.config.CameraConfig).
    near: float  # m, closer points are not in front
    far: float  # m, farther agents are never in-sight
    max_occlusion: float  # an agent more hidden than this is not in-sight
    map_dir: str | None = None  # the map folder (network, buildings), when read from a dataset
    # Extra cameras (simgen.rig): per-frame columns (T, k) such as a rig camera's
    # ``rig1_P`` (T, 12), and their description (the scenes table's ``cameras`` JSON).
    frame_extras: dict[str, np.ndarray] = field(default_factory=dict)
    cameras: dict[str, Any] = field(default_factory=dict)

    @property
    def n_frames(self) -> int:
        return len(self.time)

    @property
    def n_agents(self) -> int:
        return len(self.agent_id)

    def noise_json(self) -> str:
        return json.dumps(self.noise, sort_keys=True)
