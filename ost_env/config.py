"""The environment's configuration: one frozen dataclass, every default on one screen.

``gymnasium.make(id, config={...})`` and ``env.reset(options={"config": {...}})`` merge a
dict of overrides into the defaults with :func:`merge`, which rejects unknown keys and
impossible values by name, in one sentence (:class:`ConfigError`). Units: frames at the
scene's frame rate (10 Hz), seconds, metres, pixels.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from simgen.errors import SimgenError
from simgen.windows import WindowConfig

PROTOCOLS = ("masked", "natural")
PRESETS = ("urban", "vifi", "sparse", "dense")  # simgen scenario presets (live source)
EGO_PRESETS = ("urban", "sparse", "dense")  # the presets with an ego car camera
SENSOR_FRAMES = ("auto", "ego", "window", "world")
BACKENDS = ("sumo", "highway")  # live simulator: libsumo | highway-env
MAPS = {  # the maps of each live backend (simgen's --map)
    "sumo": ("grid", "spider", "rand"),
    "highway": ("highway", "merge", "roundabout", "intersection"),
}
SPLITS = ("train", "valid", "test")
READ_AHEAD = ("auto", "thread", "process", "off")


class ConfigError(SimgenError, ValueError):
    """A bad environment option; the message names it and says what is allowed."""


@dataclass(frozen=True)
class EnvConfig:
    """Every option of ``OST-Urban-v0`` and its variants (see the README's "The environment")."""

    # -- where windows come from --------------------------------------------------------
    dataset: str | None = None  # None: live (own libsumo simulation); a folder: replay it
    split: str = "train"  # replay: train | valid | test (simgen's split by scene)
    index_dir: str | None = None  # replay: where the window index goes (default DATASET/windows)
    verify_checksums: bool = True  # replay: check a shard's SHA-256 when first read (~4 ms/MB)
    read_ahead: str = "auto"  # replay: next scene prepared by: auto | thread | process | off
    backend: str = "sumo"  # live: sumo (own libsumo simulation) | highway (highway-env)
    preset: str = "urban"  # live: simgen scenario (urban: ego camera; vifi: fixed camera)
    map: str = "grid"  # live: built once into cache_dir; MAPS[backend] (sumo: grid | spider | rand)
    noise: str | None = None  # live: simgen --noise text (None: the generator's default)
    episode_frames: int = 300  # live: frames of one clip = one episode (30 s at 10 Hz)
    warmup: float = 20.0  # live: s simulated before the first clip of a simulation
    clips_per_sim: int = 20  # live: clips before the simulation restarts with a new seed
    cache_dir: str | None = None  # live: map cache (default ~/.cache/ost-sim)
    # -- the task ------------------------------------------------------------------------
    protocol: str = "masked"  # masked (the paper's) | natural (out of sight = not visible)
    t_obs: int = 20  # observed frames of a window
    t_pred: int = 20  # predicted frames after them
    stride: int = 10  # frames the window moves per step
    max_in_sight: int = 8  # in-sight slots (more agents are left out)
    max_out_of_sight: int = 4  # out-of-sight slots (the targets)
    masked_targets: int = 1  # masked protocol: targets per window (1 to max_out_of_sight)
    window_seed: int = 0  # seed of the masked protocol's target draws (replay)
    # -- observation ---------------------------------------------------------------------
    sensor_frame: str = "auto"  # ego | window | world; auto: ego (moving camera), world (fixed)
    gps_scale: float = 50.0  # metres per observation unit
    odometry_noise: float = 0.02  # m/sqrt(s) random walk of the ego's own pose (and 0.1x rad)
    expose_camera: bool = False  # add the true camera matrices and pose (an oracle's inputs)
    flat_obs: bool = False  # every observation key as a 1-D vector (SB3's preferred shape)
    # -- action and reward ---------------------------------------------------------------
    action_reach: float = 2.0  # action +-1 = reach half-images from the image centre
    action_keyframes: int = 0  # K > 0: K points per slot, linearly interpolated over the window
    reward_scale: float = 1.0e4  # px^2 per unit of reward: reward = -(MSE-D + MSE-P) / this

    @property
    def length(self) -> int:
        """Frames of one window, ``t_obs + t_pred``."""
        return self.t_obs + self.t_pred

    @property
    def live(self) -> bool:
        return self.dataset is None

    def cache_path(self) -> Path:
        return (
            Path(self.cache_dir).expanduser() if self.cache_dir else Path.home() / ".cache/ost-sim"
        )

    def validate(self) -> EnvConfig:
        """Raise :class:`ConfigError` naming the first impossible value; return self."""

        def need(ok: bool, msg: str) -> None:
            if not ok:
                raise ConfigError(f"OST env config: {msg}")

        def one_of(name: str, allowed: tuple[str, ...]) -> None:
            value = getattr(self, name)
            need(value in allowed, f"{name} is {value!r}; use one of: {', '.join(allowed)}")

        one_of("protocol", PROTOCOLS)
        one_of("split", SPLITS)
        one_of("preset", PRESETS)
        one_of("backend", BACKENDS)
        maps = MAPS[self.backend]
        need(
            self.map in maps,
            f"map is {self.map!r}, not a map of the {self.backend} backend; use one of: "
            f"{', '.join(maps)}",
        )
        need(
            self.backend != "highway" or self.preset in EGO_PRESETS,
            f"the highway backend has an ego car camera only, and preset {self.preset!r} has "
            f"none; use one of: {', '.join(EGO_PRESETS)}",
        )
        one_of("sensor_frame", SENSOR_FRAMES)
        one_of("read_ahead", READ_AHEAD)
        for name in ("t_obs", "stride", "max_in_sight", "max_out_of_sight", "clips_per_sim"):
            value = getattr(self, name)
            need(
                isinstance(value, int) and value >= 1,
                f"{name} must be an integer >= 1, got {value!r}",
            )
        need(
            isinstance(self.t_pred, int) and self.t_pred >= 0,
            f"t_pred must be an integer >= 0, got {self.t_pred!r}",
        )
        need(
            isinstance(self.masked_targets, int)
            and 1 <= self.masked_targets <= self.max_out_of_sight,
            f"masked_targets must be an integer from 1 to max_out_of_sight "
            f"({self.max_out_of_sight}), got {self.masked_targets!r}",
        )
        need(self.max_in_sight >= 2, "max_in_sight must be >= 2 (the task needs two pairs)")
        need(
            isinstance(self.episode_frames, int) and self.episode_frames >= self.length,
            f"episode_frames ({self.episode_frames}) must be an integer of at least one window, "
            f"t_obs + t_pred = {self.length} frames",
        )
        need(self.length <= 2000, f"t_obs + t_pred must be at most 2000 frames, got {self.length}")
        need(self.warmup >= 0, f"warmup must be >= 0 s, got {self.warmup}")
        need(self.gps_scale > 0, f"gps_scale must be > 0 metres, got {self.gps_scale}")
        need(self.odometry_noise >= 0, f"odometry_noise must be >= 0, got {self.odometry_noise}")
        need(self.action_reach > 0, f"action_reach must be > 0, got {self.action_reach}")
        need(
            isinstance(self.action_keyframes, int) and 0 <= self.action_keyframes <= self.length,
            f"action_keyframes must be an integer in [0, t_obs + t_pred = {self.length}], "
            f"got {self.action_keyframes!r}",
        )
        need(self.reward_scale > 0, f"reward_scale must be > 0 px^2, got {self.reward_scale}")
        return self

    def window_config(self) -> WindowConfig:
        """simgen's window settings for this config (how windows are cut and chosen)."""
        return WindowConfig(
            t_obs=self.t_obs,
            t_pred=self.t_pred,
            stride=self.stride,
            max_in_sight=self.max_in_sight,
            max_out_of_sight=self.max_out_of_sight,
            gps_scale=self.gps_scale,
            masked_targets=self.masked_targets,
        ).validate()

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def default_config() -> EnvConfig:
    """The defaults of every option (``OST-Urban-v0`` as registered)."""
    return EnvConfig()


_TYPES = {f.name: f.type for f in dataclasses.fields(EnvConfig)}


def merge(base: EnvConfig, overrides: dict[str, Any] | EnvConfig | None) -> EnvConfig:
    """``base`` with ``overrides`` applied and validated; unknown keys are rejected by name."""
    if overrides is None:
        return base.validate()
    if isinstance(overrides, EnvConfig):
        return overrides.validate()
    if not isinstance(overrides, dict):
        raise ConfigError(
            f"OST env config must be a dict of options, got {type(overrides).__name__}"
        )
    unknown = sorted(set(overrides) - set(_TYPES))
    if unknown:
        raise ConfigError(
            f"OST env config: unknown option(s) {', '.join(map(repr, unknown))}; "
            f"known: {', '.join(_TYPES)}"
        )
    changes = {}
    for key, value in overrides.items():
        old = getattr(base, key)
        if isinstance(value, Path):
            value = str(value)
        if isinstance(old, float) and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        kind = _TYPES[key]
        ok = (
            (value is None and "None" in kind)
            or (kind.startswith("str") and isinstance(value, str))
            or (kind == "int" and isinstance(value, int) and not isinstance(value, bool))
            or (kind == "float" and isinstance(value, float))
            or (kind == "bool" and isinstance(value, bool))
        )
        if not ok:
            raise ConfigError(f"OST env config: {key} must be of type {kind}, got {value!r}")
        changes[key] = value
    return dataclasses.replace(base, **changes).validate()
