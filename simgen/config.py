"""Generator configuration: plain frozen dataclasses with every default on one screen.

Units: metres, seconds, radians, pixels. ``GeneratorConfig.validate`` rejects impossible
values with one sentence naming the field and the fix.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from simgen.camera import INTRINSICS_PRESETS, Mount
from simgen.errors import SimgenError
from simgen.noise.config import NoiseConfig
from simgen.panorama import get_panorama
from simgen.rig import get_rig, rig_intrinsics_name
from simgen.windows import PROTOCOLS, WindowConfig

BACKENDS = ("sumo", "highway")
MAP_KINDS = ("grid", "spider", "rand")
HIGHWAY_MAPS = ("highway", "merge", "roundabout", "intersection")  # simgen.backends.highway_road
CAMERA_MODES = ("ego", "static")
EGO_KINDS = ("vehicle", "robot")
# Fields added after simgen 0.3 that a manifest records only when set away from their
# defaults, so that datasets of the earlier presets keep the same manifest config.
_NEW_FIELDS = {
    "camera": {
        "rig": "", "panorama": "", "jitter_height": 0.0, "jitter_pitch": 0.0,
        "jitter_roll": 0.0, "jitter_yaw": 0.0,
    },
    "traffic": {"ego_kind": "vehicle", "egos_per_sim": 1, "frames_per_step": 1},
    "windows": {"masked_targets": 1},
}  # fmt: skip


@dataclass(frozen=True)
class MapConfig:
    """A road network made at run time with SUMO's netgenerate."""

    kind: str = "grid"  # grid | spider | rand
    size: int = 4  # grid: junctions per side; spider: arms; rand: iterations/10
    spacing: float = 100.0  # m: grid block length, spider ring spacing, rand mean edge length
    lanes: int = 2  # lanes per direction
    lat0: float = 40.5215  # geo origin (degrees) of the world frame's (0, 0)
    lon0: float = -74.4580


@dataclass(frozen=True)
class TrafficConfig:
    """Vehicles and pedestrians inserted as Poisson processes."""

    vehicle_rate: float = 0.3  # vehicles inserted per second over the whole network
    pedestrian_rate: float = 0.05  # persons inserted per second (background; see focus_*)
    truck_share: float = 0.05  # fraction of vehicles that are trucks
    bus_share: float = 0.03
    bicycle_share: float = 0.05
    warmup: float = 200.0  # s simulated before the first recorded frame
    ego_speed: float = 5.6  # m/s speed cap of the camera car (20 km/h: a campus or shared street)
    # Traffic where the camera looks (simgen.backends.sumo_focus): persons kept walking within
    # camera.radius of it, starting on sidewalks focus_ahead_min..max m ahead of the ego (or
    # at the fixed camera's junction), and cars kept driving ahead of the ego on its route.
    focus_pedestrians: int = 20
    escorts: int = 2
    focus_ahead_min: float = 35.0  # m
    focus_ahead_max: float = 60.0  # m
    focus_side_share: float = 0.4  # of those persons start in the streets at the next junctions
    escort_bicycle_share: float = 1.0  # of the kerb-lane escorts are cyclists
    # vehicle: the ego camera rides a car on the roads; robot: a walking-speed robot (a SUMO
    # person) on sidewalks and crossings, at ego_speed, with focus persons all around it.
    ego_kind: str = "vehicle"
    # camera egos in one simulation (or fixed cameras at distinct junctions), each recording
    # its own scenes from the same traffic; focus_pedestrians are shared among them (each
    # keeps focus_pedestrians / egos_per_sim), escorts are per ego
    egos_per_sim: int = 1
    # frames per SUMO step: 1 simulates every frame; 2 steps SUMO at twice the frame
    # interval and interpolates the frame between (simgen.backends.substeps), about halving
    # the simulation's cost
    frames_per_step: int = 1


@dataclass(frozen=True)
class BuildingConfig:
    """Building footprints in the blocks between roads (occluders)."""

    enabled: bool = True
    setback: float = 2.5  # m between a building and the nearest lane edge
    lot: float = 24.0  # m, nominal lot size a block is cut into
    gap: float = 4.0  # m between neighbouring buildings
    min_height: float = 8.0  # m; taller than any camera, so occlusion is a 2D test
    max_height: float = 30.0


@dataclass(frozen=True)
class CameraConfig:
    """The camera and what counts as in-sight."""

    mode: str = "ego"  # ego: on a moving vehicle | static: fixed, looking at a junction
    intrinsics: str = "zed-720p"
    mount: Mount = field(default_factory=Mount)
    static_height: float = 5.0  # m, static mode
    static_pitch: float = 0.18  # rad down, static mode
    static_offset: float = 22.0  # m from the junction centre, static mode
    near: float = 0.5  # m; closer points are not "in front"
    far: float = 60.0  # m; farther agents are never in-sight
    max_occlusion: float = 0.5  # an agent more hidden than this is not in-sight
    radius: float = 70.0  # m; agents this close to the camera at some frame join the scene
    rig: str = ""  # a camera rig (simgen.rig.RIG_PRESETS): camera 0 is the scene's camera
    panorama: str = ""  # a cylindrical panorama (simgen.panorama.PANORAMA_PRESETS) on the mount
    # Camera randomisation (ego mode): each clip's mount is drawn uniformly within these
    # half-ranges about ``mount`` (m, rad), so no model can learn one fixed camera mapping.
    jitter_height: float = 0.0
    jitter_pitch: float = 0.0
    jitter_roll: float = 0.0
    jitter_yaw: float = 0.0


@dataclass(frozen=True)
class GeneratorConfig:
    """Everything that decides a dataset's content (with the seed)."""

    n: int = 1000  # scenes
    seed: int = 0
    backend: str = "sumo"
    # frames per scene: 40 s, room for 21 windows of 100 + 100 frames at a 1 s stride (an
    # ego camera's 20 s windows are usable far more often when a clip has several starts)
    frames: int = 400
    fps: float = 10.0
    scenes_per_sim: int = 100  # scenes cut from one simulation (start-up paid once)
    map: MapConfig = field(default_factory=MapConfig)
    traffic: TrafficConfig = field(default_factory=TrafficConfig)
    buildings: BuildingConfig = field(default_factory=BuildingConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    noise: NoiseConfig = field(default_factory=NoiseConfig)
    # What counts as a usable window (the OST task); reported after a run, and with
    # min_usable ("natural" or "masked") scenes without one are not written: the simulation
    # records clips until the chunk has its scenes or has tried max_tries times as many.
    windows: WindowConfig = field(default_factory=WindowConfig)
    min_usable: str | None = None
    max_tries: float = 4.0

    @property
    def dt(self) -> float:
        return 1.0 / self.fps

    @property
    def n_chunks(self) -> int:
        return -(-self.n // self.scenes_per_sim)

    def sim_duration(self, n_scenes: int) -> float:
        """Seconds of traffic one simulation draws for ``n_scenes`` scenes: the warm-up, the
        frames of every clip it may record (:attr:`clip_budget`) and a 10 s margin."""
        return self.traffic.warmup + self.clip_budget(n_scenes) * self.frames * self.dt + 10.0

    def clip_budget(self, n_scenes: int) -> int:
        """Clips a simulation may record for ``n_scenes`` scenes: a clip without its camera
        (the ego left the network) or, with ``min_usable``, without a usable window is
        dropped and another recorded."""
        return int(np.ceil(n_scenes * (self.max_tries if self.min_usable else 1.25)))

    def chunk_scenes(self, chunk: int) -> range:
        start = chunk * self.scenes_per_sim
        return range(start, min(self.n, start + self.scenes_per_sim))

    def validate(self) -> GeneratorConfig:
        def need(ok: bool, msg: str) -> None:
            if not ok:
                raise SimgenError(msg)

        need(self.n >= 1, f"--n must be at least 1 scene, got {self.n}")
        need(
            self.backend in BACKENDS,
            f"unknown backend {self.backend!r}; use one of: {', '.join(BACKENDS)}",
        )
        need(self.frames >= 2, f"--frames must be at least 2, got {self.frames}")
        need(self.fps > 0 and self.fps <= 100, f"--fps must be in (0, 100] Hz, got {self.fps}")
        need(
            self.scenes_per_sim >= 1,
            f"scenes_per_sim must be at least 1, got {self.scenes_per_sim}",
        )
        need(
            self.min_usable in (None, *PROTOCOLS),
            f"unknown --min-usable {self.min_usable!r}; use natural, masked or none",
        )
        need(self.max_tries >= 1, f"max_tries must be at least 1, got {self.max_tries}")
        self.windows.validate()
        need(
            self.min_usable is None or self.frames >= self.windows.length,
            f"--min-usable needs scenes of at least one window ({self.windows.length} frames), "
            f"got --frames {self.frames}",
        )
        m = self.map
        kinds = HIGHWAY_MAPS if self.backend == "highway" else MAP_KINDS
        need(m.kind in kinds, f"unknown map {m.kind!r}; use one of: {', '.join(kinds)}")
        need(2 <= m.size <= 20, f"map size must be in [2, 20], got {m.size}")
        need(30 <= m.spacing <= 1000, f"map spacing must be in [30, 1000] m, got {m.spacing}")
        need(1 <= m.lanes <= 4, f"map lanes must be in [1, 4], got {m.lanes}")
        t = self.traffic
        need(
            t.vehicle_rate >= 0 and t.pedestrian_rate >= 0, "traffic rates must be >= 0 per second"
        )
        need(
            1 <= t.egos_per_sim <= 16,
            f"--egos-per-sim must be in [1, 16], got {t.egos_per_sim}",
        )
        need(
            t.egos_per_sim == 1 or self.backend == "sumo",
            f"--egos-per-sim {t.egos_per_sim} needs --backend sumo (a highway-env episode has "
            "one ego); leave --egos-per-sim at 1 with --backend highway",
        )
        shares = t.truck_share + t.bus_share + t.bicycle_share
        need(
            min(t.truck_share, t.bus_share, t.bicycle_share) >= 0 and shares <= 1,
            "traffic shares must be >= 0 and add up to at most 1",
        )
        need(t.warmup >= 0, f"traffic warmup must be >= 0 s, got {t.warmup}")
        need(
            1 <= t.frames_per_step <= 5,
            f"--frames-per-step must be in [1, 5], got {t.frames_per_step}",
        )
        need(
            t.frames_per_step == 1 or self.backend == "sumo",
            f"--frames-per-step {t.frames_per_step} needs --backend sumo (highway-env steps "
            "at its own frequency); leave it at 1 with --backend highway",
        )
        c = self.camera
        need(c.mode in CAMERA_MODES, f"unknown camera mode {c.mode!r}; use ego or static")
        need(
            self.backend != "highway" or (c.mode == "ego" and t.ego_kind == "vehicle"),
            "the highway backend has an ego car camera only; use --camera ego",
        )
        need(
            self.backend != "highway" or float(self.fps).is_integer(),
            f"the highway backend needs a whole-number --fps (highway-env's simulation "
            f"frequency), got {self.fps}",
        )
        need(
            c.intrinsics in INTRINSICS_PRESETS,
            f"unknown intrinsics {c.intrinsics!r}; use one of: {', '.join(INTRINSICS_PRESETS)}",
        )
        need(
            0 < c.near < c.far,
            f"camera near/far must satisfy 0 < near < far, got {c.near}, {c.far}",
        )
        jit = (c.jitter_height, c.jitter_pitch, c.jitter_roll, c.jitter_yaw)
        need(
            min(jit) >= 0 and c.jitter_height < c.mount.height and max(jit[1:]) < 0.5,
            "camera jitter_* must be >= 0, jitter_height below the mount height and the "
            f"angles below 0.5 rad, got {jit}",
        )
        need(
            0 <= c.max_occlusion <= 1,
            f"camera max_occlusion must be in [0, 1], got {c.max_occlusion}",
        )
        need(c.radius > 0, "camera radius must be > 0 m")
        need(
            t.ego_kind in EGO_KINDS,
            f"unknown traffic.ego_kind {t.ego_kind!r}; use one of: {', '.join(EGO_KINDS)}",
        )
        need(
            t.ego_kind == "vehicle" or t.escorts == 0,
            "a robot ego walks on sidewalks and has no escorts; set traffic.escorts=0",
        )
        need(t.ego_speed > 0, f"traffic.ego_speed must be > 0 m/s, got {t.ego_speed}")
        if c.rig:
            rig = get_rig(c.rig)
            need(
                rig[0].intrinsics == INTRINSICS_PRESETS[c.intrinsics],
                f"camera rig {c.rig!r} starts with its own camera 0; set camera.intrinsics to "
                f"the one of its cameras ({rig_intrinsics_name(c.rig)})",
            )
        if c.panorama:
            get_panorama(c.panorama).validate()
        b = self.buildings
        top = max(c.mount.height, c.static_height)
        need(
            not b.enabled or b.min_height > top,
            f"building min_height ({b.min_height} m) must exceed the camera height ({top} m)",
        )
        need(b.min_height <= b.max_height, "building min_height must be <= max_height")
        self.noise.resolved()
        return self

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["noise"] = self.noise.resolved()
        for group, defaults in _NEW_FIELDS.items():
            for name, default in defaults.items():
                if d[group][name] == default:
                    del d[group][name]
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> GeneratorConfig:
        d = dict(d)
        cam = dict(d.pop("camera"))
        cam["mount"] = Mount(**cam["mount"])
        return cls(
            map=MapConfig(**d.pop("map")),
            traffic=TrafficConfig(**d.pop("traffic")),
            buildings=BuildingConfig(**d.pop("buildings")),
            camera=CameraConfig(**cam),
            noise=NoiseConfig.from_resolved(d.pop("noise")),
            windows=WindowConfig(**d.pop("windows", {})),
            **d,
        )


def replace(cfg: Any, **changes: Any) -> Any:
    """``dataclasses.replace`` that names the bad key instead of a TypeError."""
    names = {f.name for f in dataclasses.fields(cfg)}
    unknown = set(changes) - names
    if unknown:
        raise SimgenError(
            f"unknown option(s) {', '.join(sorted(unknown))} for {type(cfg).__name__}; "
            f"known: {', '.join(sorted(names))}"
        )
    return dataclasses.replace(cfg, **changes)


# The JRDB-like rig on the robot: centred on its footprint, level, 1.2 m up. The JRDB paper
# gives the rig's height, but it is not available offline; 1.2 m is our assumption (the
# camera head near the top of a robot about as tall as a child, below adults' heads), and
# bench/bench_presets.py --real jrdb:PATH prints the height a real pickle implies.
JRDB_MOUNT = Mount(height=1.2, forward=0.0, lateral=0.0, yaw=0.0, pitch=0.0, roll=0.0)
AGENT_TYPES = ("pedestrian", "bicycle", "vehicle", "bus", "truck")

# Scenario presets: named overrides of the defaults (``--preset``).
SCENARIO_PRESETS: dict[str, dict[str, Any]] = {
    # An ego car in a grid town with cars, trucks, buses, cyclists and pedestrians.
    "urban": {},
    # Vi-Fi-like (Liu et al., 2022): a fixed ZED camera (HD720 with the dataset's intrinsics)
    # at a busy crossing, 10 Hz, mostly pedestrians carrying phones: 1 Hz fixes stored
    # nearest-held (gps, gps_nearest_*) and interpolated (gps_interp_*), and the 19-channel IMU.
    # Its windows are usable wherever they start, so its clips are one window long.
    "vifi": {
        "frames": 200,
        "camera": {"mode": "static", "intrinsics": "zed-hd720"},
        "traffic": {"pedestrian_rate": 0.1, "vehicle_rate": 0.3, "focus_pedestrians": 25},
        "noise": {"imu": "phone"},
    },
    # JRDB-like (Martin-Martin et al., TPAMI 2021): a walking-speed robot (a SUMO person at
    # 1 m/s) on the sidewalks and crossings of a campus-like grid of 60 m blocks among dense
    # pedestrians, with a ring of five 752 x 480 cameras (camera 0 looks ahead: the contract
    # columns) and a 3760 x 480 cylindrical panorama at 1.2 m (our assumption; see
    # JRDB_MOUNT), 15 Hz; phones' GPS (pedestrians, as the urban default) in ``gps`` and
    # lidar-like box centres (the ``lidar`` device, JRDB's 3D centres) in ``lidar_*``.
    "jrdb": {
        "frames": 300,
        "fps": 15.0,
        "map": {"spacing": 60.0, "lanes": 1},
        "camera": {
            "mode": "ego",
            "intrinsics": "jrdb-752",
            "rig": "jrdb",
            "panorama": "jrdb",
            "mount": JRDB_MOUNT,
            "far": 30.0,
            "radius": 40.0,
        },
        "traffic": {
            "ego_kind": "robot",
            "ego_speed": 1.0,
            "escorts": 0,
            "focus_pedestrians": 30,
            "pedestrian_rate": 0.1,
            "vehicle_rate": 0.05,
            "focus_ahead_min": 5.0,
            "focus_ahead_max": 30.0,
        },
        "noise": {"lidar": "lidar"},
    },
    # Sparse suburb: fewer agents, longer blocks.
    "sparse": {"map": {"spacing": 150.0}, "traffic": {"vehicle_rate": 0.2, "pedestrian_rate": 0.2}},
    # Dense downtown: short blocks, heavy traffic.
    "dense": {"map": {"spacing": 80.0}, "traffic": {"vehicle_rate": 0.8, "pedestrian_rate": 1.0}},
}


def apply_preset(cfg: GeneratorConfig, name: str) -> GeneratorConfig:
    if name not in SCENARIO_PRESETS:
        raise SimgenError(f"unknown preset {name!r}; use one of: {', '.join(SCENARIO_PRESETS)}")
    for group, changes in SCENARIO_PRESETS[name].items():
        if isinstance(changes, dict):
            cfg = replace(cfg, **{group: replace(getattr(cfg, group), **changes)})
        else:  # a top-level field, e.g. frames
            cfg = replace(cfg, **{group: changes})
    return cfg
