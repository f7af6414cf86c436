"""``--noise``: text to a :class:`~simgen.noise.config.NoiseConfig`."""

from __future__ import annotations

import json

from simgen.errors import SimgenError
from simgen.noise.config import NoiseConfig
from simgen.noise.presets import DEFAULT_BY_TYPE
from simgen.noise.settings import parse_setting


def parse_noise_spec(text: str, base: NoiseConfig | None = None) -> NoiseConfig:
    """Parse ``--noise``: a preset for every type, ``KEY=PRESET,...``, JSON or a sweep setting.

    Keys are agent types, ``default``, ``imu`` (an IMU preset: phone, vehicle, clean) or
    ``lidar`` (a second device stored as the ``lidar_*`` columns, e.g. ``lidar=lidar``).
    A sweep setting ``sweep:MODE:TYPE:STRENGTH`` adds the sweep's noise to ``base`` (the
    default config if None). Examples: ``phone``; ``pedestrian=phone,vehicle=rtk,imu=phone``;
    ``{"by_type": {"pedestrian": [{"type": "white", "sigma": 2}]}, "default": "clean"}``;
    ``sweep:same:gaussian:0.05``.
    """
    text = text.strip()
    if text.startswith("sweep:"):
        return parse_setting(text).noise_config(base or NoiseConfig())
    if text.startswith("{"):
        try:
            d = json.loads(text)
        except json.JSONDecodeError as exc:
            raise SimgenError(f"--noise is not valid JSON ({exc.msg}); check the quoting") from None
        unknown = set(d) - {"by_type", "default", "imu", "sweep", "lidar"}
        if unknown:
            raise SimgenError(
                f"--noise JSON has unknown key(s) {sorted(unknown)}; use by_type, default, imu, lidar"
            )
        cfg = NoiseConfig(
            by_type=d.get("by_type", {}),
            default=d.get("default", "vehicle-gnss"),
            imu=d.get("imu"),
            sweep=d.get("sweep"),
            lidar=d.get("lidar"),
        )
    elif "=" in text:
        by_type, default, imu, lidar = dict(DEFAULT_BY_TYPE), "vehicle-gnss", None, None
        for item in text.split(","):
            key, _, value = (s.strip() for s in item.partition("="))
            if not key or not value:
                raise SimgenError(f"--noise item {item!r} is not KEY=PRESET")
            if key == "imu":
                imu = None if value == "none" else value
            elif key == "lidar":
                lidar = None if value == "none" else value
            elif key == "default":
                default = value
            else:
                by_type[key] = value
        cfg = NoiseConfig(by_type=by_type, default=default, imu=imu, lidar=lidar)
    else:
        cfg = NoiseConfig(by_type={}, default=text)
    cfg.resolved()  # validate now
    return cfg
