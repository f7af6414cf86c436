"""The paper's robustness sweep as configuration, (``python -m simgen.sweep`` runs it).

The OST paper (§ "Dataset-level noise prevalence and robustness evaluation") injects
controlled synthetic noise into the sensor streams at evaluation time and sweeps the noise
**mode** (``same``: every modality gets the same type and strength; ``cross``: modalities
get different types from a profile, reported as type ``cross_mixed``), the **type**
(``gaussian``, ``spike``, ``drift``, ``dropout``) and the **strength** (default 0, 0.01,
0.03, 0.05, 0.1). The paper does not define strength in physical units; here it is:

* ``gaussian``: white noise with ``sigma = strength * scale`` per axis;
* ``spike``: spikes at :data:`SPIKE_RATE` per second lasting :data:`SPIKE_DURATION` s whose
  magnitude makes the RMS error per axis ``strength * scale`` (``magnitude = strength *
  scale * sqrt(d / (rate * duration))``, d = 2 axes for positioning, 3 for an IMU sensor);
* ``drift``: a random walk whose std per axis reaches ``strength * scale`` after
  :data:`HORIZON` s (one 200-frame window at 10 Hz);
* ``dropout``: Gilbert-Elliott loss of ``strength`` of the fixes (a fraction, no scale) in
  bursts of :data:`DROPOUT_BURST` s on average.

So for the three additive types the strength is the injected RMS error per axis as a
fraction of ``scale``: :data:`SCALE` = 50 m for positioning (about the in-sight range, the
camera's ``far`` = 60 m, and the size of a Vi-Fi scene, standing in for the paper's
normalised coordinate range), so strength 0.1 adds 5 m; for the IMU the scales are
:data:`IMU_SCALES` (g for the accelerometer, 1 rad/s, and Earth's field ~50 µT).

Modalities: ``phone`` (positioning of pedestrian and bicycle types), ``gnss`` (positioning
of every other type) and ``imu`` (only where the dataset has IMU columns). The injected
models are appended to the dataset's own noise (the paper injects on top of real, already
noisy data), so strength 0 is the dataset's noise as is; their draws use the scene's noise
seed on new child streams, so the base noise stays the same realisation across settings.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from simgen.errors import SimgenError
from simgen.noise.config import NoiseConfig

SWEEP_MODES = ("same", "cross")
SWEEP_TYPES = ("gaussian", "spike", "drift", "dropout")
CROSS_LABEL = "cross_mixed"
DEFAULT_STRENGTHS = (0.0, 0.01, 0.03, 0.05, 0.1)
SCALE = 50.0  # m: positioning strength 1 means 50 m RMS per axis
HORIZON = 20.0  # s: drift reaches strength * scale here
SPIKE_RATE = 0.2  # spikes per second
SPIKE_DURATION = 0.5  # s
DROPOUT_BURST = 1.0  # s, mean outage
IMU_SCALES = {"accel": 9.81, "gyro": 1.0, "mag": 50.0}  # m/s², rad/s, µT
PHONE_TYPES = ("pedestrian", "bicycle")
MODALITIES = ("phone", "gnss", "imu")
# cross_mixed: phones wander and drop out, vehicle receivers jump with multipath, the IMU
# gets sensor white noise.
CROSS_MIXED: dict[str, tuple[str, ...]] = {
    "phone": ("drift", "dropout"),
    "gnss": ("spike",),
    "imu": ("gaussian",),
}


def injected_models(
    noise_type: str, strength: float, scale: float, dim: int = 2
) -> list[dict[str, Any]]:
    """The model specs that inject ``noise_type`` at ``strength`` (see the module docstring).

    ``scale`` is in the stream's unit (m, m/s², rad/s, µT); ``dim`` its number of axes.
    Strength 0 injects nothing.
    """
    if noise_type not in SWEEP_TYPES:
        raise SimgenError(
            f"unknown sweep type {noise_type!r}; use one of: {', '.join(SWEEP_TYPES)}"
        )
    if not np.isfinite(strength) or not 0 <= strength <= 1:
        raise SimgenError(f"sweep strength must be in [0, 1], got {strength}")
    if strength == 0:
        return []
    rms = strength * scale
    if noise_type == "gaussian":
        return [{"type": "white", "sigma": rms}]
    if noise_type == "spike":
        magnitude = rms * float(np.sqrt(dim / (SPIKE_RATE * SPIKE_DURATION)))
        return [
            {
                "type": "spike",
                "rate": SPIKE_RATE,
                "magnitude": magnitude,
                "duration": SPIKE_DURATION,
            }
        ]
    if noise_type == "drift":
        return [{"type": "drift", "sigma": rms / float(np.sqrt(HORIZON))}]
    return [
        {
            "type": "dropout",
            "fraction": strength,
            "burst": DROPOUT_BURST,
            "loss_good": 0.0,
            "loss_bad": 1.0,
        }
    ]


def modality_of(agent_type: str) -> str:
    """``phone`` for pedestrian and bicycle types, ``gnss`` for every other type."""
    return "phone" if agent_type in PHONE_TYPES else "gnss"


@dataclass(frozen=True)
class SweepSetting:
    """One point of the sweep: ``mode``, ``type`` (``cross_mixed`` in cross mode), ``strength``."""

    mode: str
    type: str
    strength: float
    scale: float = SCALE
    profile: dict[str, tuple[str, ...]] = field(default_factory=lambda: dict(CROSS_MIXED))

    def __post_init__(self) -> None:
        if self.mode not in SWEEP_MODES:
            raise SimgenError(
                f"unknown sweep mode {self.mode!r}; use one of: {', '.join(SWEEP_MODES)}"
            )
        if self.mode == "same" and self.type not in SWEEP_TYPES:
            raise SimgenError(
                f"unknown sweep type {self.type!r}; use one of: {', '.join(SWEEP_TYPES)}"
            )
        if self.mode == "cross" and self.type != CROSS_LABEL:
            raise SimgenError(f"sweep mode cross takes type {CROSS_LABEL}, got {self.type!r}")
        if not np.isfinite(self.strength) or not 0 <= self.strength <= 1:
            raise SimgenError(f"sweep strength must be in [0, 1], got {self.strength}")
        if not np.isfinite(self.scale) or self.scale <= 0:
            raise SimgenError(f"sweep scale must be a finite number > 0 m, got {self.scale}")
        check_profile(self.profile)

    @property
    def label(self) -> str:
        """Folder-safe name, e.g. ``same-gaussian-0.05``."""
        return f"{self.mode}-{self.type}-{self.strength:g}"

    def types_for(self, modality: str) -> tuple[str, ...]:
        """The noise types injected into ``modality`` (phone, gnss, imu)."""
        return (self.type,) if self.mode == "same" else tuple(self.profile.get(modality, ()))

    def positioning(self, modality: str) -> list[dict[str, Any]]:
        return [
            m
            for t in self.types_for(modality)
            for m in injected_models(t, self.strength, self.scale)
        ]

    def noise_config(self, base: NoiseConfig) -> NoiseConfig:
        """``base`` with this setting's noise appended to every device (and the IMU)."""
        r = base.resolved()
        types = sorted({*r["by_type"], *PHONE_TYPES})
        by_type = {
            t: r["by_type"].get(t, r["default"]) + self.positioning(modality_of(t)) for t in types
        }
        default = r["default"] + self.positioning("gnss")
        imu = r["imu"]
        if imu is not None:
            imu = dict(imu)
            for t in self.types_for("imu"):
                if t == "dropout":
                    imu["dropout"] = imu["dropout"] + injected_models(t, self.strength, 1.0)
                    continue
                for channel, unit in IMU_SCALES.items():
                    imu[channel] = imu[channel] + injected_models(t, self.strength, unit, 3)
        # a second device (lidar) is kept as it is: the sweep perturbs the GPS and the IMU
        return NoiseConfig(
            by_type=by_type, default=default, imu=imu, sweep=self.record(), lidar=base.lidar
        )

    def record(self) -> dict[str, Any]:
        """The setting as JSON (kept in the noise config's ``sweep`` key)."""
        return {
            "mode": self.mode,
            "type": self.type,
            "strength": self.strength,
            "scale": self.scale,
            "profile": {k: list(v) for k, v in sorted(self.profile.items())}
            if self.mode == "cross"
            else None,
        }


def check_profile(profile: dict[str, tuple[str, ...]]) -> None:
    """Reject unknown modalities or types in a cross profile."""
    for modality, types in profile.items():
        if modality not in MODALITIES:
            raise SimgenError(
                f"unknown sweep modality {modality!r}; use one of: {', '.join(MODALITIES)}"
            )
        for t in types:
            if t not in SWEEP_TYPES:
                raise SimgenError(
                    f"sweep profile {modality}: unknown type {t!r}; use one of: {', '.join(SWEEP_TYPES)}"
                )


def parse_profile(text: str) -> dict[str, tuple[str, ...]]:
    """``phone=drift+dropout,gnss=spike,imu=gaussian`` -> a cross profile."""
    profile: dict[str, tuple[str, ...]] = {}
    for item in text.split(","):
        key, _, value = (s.strip() for s in item.partition("="))
        if not key or not value:
            raise SimgenError(f"--profile item {item!r} is not MODALITY=TYPE[+TYPE]")
        profile[key] = tuple(v.strip() for v in value.split("+"))
    check_profile(profile)
    return profile


@dataclass(frozen=True)
class SweepConfig:
    """The whole sweep: every type x strength in ``same`` mode, every strength in ``cross``."""

    modes: tuple[str, ...] = SWEEP_MODES
    types: tuple[str, ...] = SWEEP_TYPES
    strengths: tuple[float, ...] = DEFAULT_STRENGTHS
    scale: float = SCALE
    profile: dict[str, tuple[str, ...]] = field(default_factory=lambda: dict(CROSS_MIXED))

    def settings(self) -> list[SweepSetting]:
        """All settings, ``same`` first, in type then strength order."""
        out = []
        for mode in self.modes:
            if mode not in SWEEP_MODES:
                raise SimgenError(
                    f"unknown sweep mode {mode!r}; use one of: {', '.join(SWEEP_MODES)}"
                )
            for t in self.types if mode == "same" else (CROSS_LABEL,):
                out += [
                    SweepSetting(mode, t, float(s), self.scale, self.profile)
                    for s in self.strengths
                ]
        return out


def parse_setting(text: str) -> SweepSetting:
    """``sweep:MODE:TYPE:STRENGTH[:scale=M]`` (cross mode: TYPE is cross_mixed or omitted)."""
    parts = text.split(":")
    if parts[0] == "sweep":
        parts = parts[1:]
    scale = SCALE
    if parts and parts[-1].startswith("scale="):
        scale = parse_number(parts.pop()[6:], "scale")
    if len(parts) == 2 and parts[0] == "cross":
        parts = ["cross", CROSS_LABEL, parts[1]]
    if len(parts) != 3:
        raise SimgenError(
            f"sweep setting {text!r} is not sweep:MODE:TYPE:STRENGTH (e.g. sweep:same:gaussian:0.05)"
        )
    return SweepSetting(parts[0], parts[1], parse_number(parts[2], "strength"), scale)


def parse_number(text: str, name: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise SimgenError(f"sweep {name} must be a number, got {text!r}") from None
