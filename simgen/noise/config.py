"""A whole scene's noise setup: one device per agent type, a fallback, an optional IMU and an
optional second device for every agent (``lidar``, stored as the ``lidar_*`` columns).

What ``gps - pos`` means:

* without ``lowrate``: exactly the drawn error ``e`` at every present frame (to float
  rounding of ``(pos + e) - pos``);
* with ``lowrate``: at fix epochs (extra column ``gps_fix``) exactly ``e``; between them the
  error of the held or interpolated fix, i.e. ``e`` at the fix epoch(s) plus the agent's
  motion since the held fix (hold, nearest) or the interpolation error (interp).

Where a dropout hides the fix, ``gps_valid`` is false and ``gps`` still holds the drawn
value (mask with ``gps_valid``). A :class:`NoiseConfig`'s ``resolved()`` form is JSON that
the manifest config and the ``scenes.noise`` column record (with the seed).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import Any

from simgen.noise.devices import GpsNoise, device, resolve_device
from simgen.noise.imu import IMU_COLUMNS, resolve_imu
from simgen.noise.presets import DEFAULT_BY_TYPE

# Extra track columns drawn by the noise (renoise replaces exactly these).
LOW_RATE_COLUMNS: tuple[tuple[str, str], ...] = (
    ("gps_fix", "bool"),
    ("gps_nearest_x", "float64"),
    ("gps_nearest_y", "float64"),
    ("gps_nearest_valid", "bool"),
    ("gps_interp_x", "float64"),
    ("gps_interp_y", "float64"),
    ("gps_interp_valid", "bool"),
)


# A second positioning device's draw (``NoiseConfig.lidar``): JRDB-like lidar box centres
# beside the phones' GPS, x, y metres in the world frame as ``gps_x``, ``gps_y``.
LIDAR_COLUMNS: tuple[tuple[str, str], ...] = (
    ("lidar_x", "float64"),
    ("lidar_y", "float64"),
    ("lidar_valid", "bool"),
)


def is_noise_column(name: str) -> bool:
    """True for the extra track columns that the noise draws (low-rate variants, IMU, lidar)."""
    return name in dict(LOW_RATE_COLUMNS) or name in dict(LIDAR_COLUMNS) or name.startswith("imu_")


@dataclass(frozen=True)
class NoiseConfig:
    """Noise for a whole scene: one device spec per agent type, a fallback, an optional IMU.

    ``by_type`` maps agent type -> preset name or model list; ``default`` is the device of
    any other type; ``imu`` is None (no IMU columns), an IMU preset name or an IMU spec
    (:func:`simgen.noise.imu.resolve_imu`); ``sweep`` labels a robustness-sweep setting;
    ``lidar`` is None or a second device (preset name or model list) drawn for every agent
    and stored beside ``gps`` as the ``lidar_x``, ``lidar_y``, ``lidar_valid`` columns, so
    that ``lidar - pos`` is exactly its error as ``gps - pos`` is the GPS's (its own
    generator streams: the GPS and IMU draws are the same with it or without it).
    """

    by_type: dict[str, Any] = field(default_factory=lambda: dict(DEFAULT_BY_TYPE))
    default: Any = "vehicle-gnss"
    imu: Any = None
    sweep: dict[str, Any] | None = None
    lidar: Any = None

    def resolved(self) -> dict[str, Any]:
        """The fully expanded, JSON-ready configuration (``lidar`` only where set, so that
        configurations without one read as they did before it existed)."""
        out = {
            "by_type": {k: resolve_device(v) for k, v in sorted(self.by_type.items())},
            "default": resolve_device(self.default),
            "imu": None if self.imu is None else resolve_imu(self.imu),
            "sweep": self.sweep,
        }
        if self.lidar is not None:
            out["lidar"] = resolve_device(self.lidar)
        return out

    def device_for(self, agent_type: str) -> GpsNoise:
        return device(self.by_type.get(agent_type, self.default))

    @property
    def has_low_rate(self) -> bool:
        devices = [*self.by_type.values(), self.default]
        return any(device(d).low_rate is not None for d in devices)

    def extra_columns(self) -> list[tuple[str, str]]:
        """(name, dtype) of the extra track columns this config draws, in column order."""
        cols = list(LOW_RATE_COLUMNS) if self.has_low_rate else []
        if self.imu is not None:
            cols += [(c, "float64") for c in IMU_COLUMNS] + [("imu_valid", "bool")]
        if self.lidar is not None:
            cols += list(LIDAR_COLUMNS)
        return cols

    def to_json(self) -> str:
        return json.dumps(self.resolved(), sort_keys=True)

    @classmethod
    def from_resolved(cls, d: dict[str, Any]) -> NoiseConfig:
        """Inverse of :meth:`resolved` (also reads the scenes table's ``noise`` JSON)."""
        return cls(
            by_type=dict(d["by_type"]),
            default=d["default"],
            imu=d.get("imu"),
            sweep=d.get("sweep"),
            lidar=d.get("lidar"),
        )
