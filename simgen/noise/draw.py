"""Drawing a scene's noise: every agent type's device, the low-rate variants and the IMU.

Seeding: each agent type draws from ``default_rng([seed, stream(type)])`` and each model of
the device from its own child stream, so adding agents of one type or appending a model
never changes the other draws; the IMU draws from ``[seed, IMU_STREAM]`` and a second
device (``NoiseConfig.lidar``) from ``[seed, LIDAR_STREAM, stream(type)]``. Units: metres, seconds.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from simgen.errors import SimgenError
from simgen.noise.config import NoiseConfig
from simgen.noise.devices import device
from simgen.noise.imu import IMU_COLUMNS, IMU_STREAM, ImuConfig, synth_imu
from simgen.noise.models import NoiseContext

LIDAR_STREAM = 0x4C49444152  # the lidar device's streams: [seed, LIDAR_STREAM, type stream]


@dataclass
class NoiseDraw:
    """A scene's noise: ``gps`` (T, N, 2) m, ``gps_valid`` (T, N), ``error`` (T, N, 2) the
    additive error drawn at every frame, and ``extras`` {column: (T, N)} in the order of
    :meth:`NoiseConfig.extra_columns` (NaN / False where the agent is absent)."""

    gps: np.ndarray
    gps_valid: np.ndarray
    error: np.ndarray
    extras: dict[str, np.ndarray]


def _columns(idx: np.ndarray) -> np.ndarray | slice:
    """``idx`` as a slice where it is a contiguous run (agents sorted by id are grouped by
    type, and slicing copies nothing), else the index array itself."""
    if len(idx) and idx[-1] - idx[0] + 1 == len(idx):
        return slice(int(idx[0]), int(idx[-1]) + 1)
    return idx


def type_stream(name: str) -> int:
    """The generator stream of agent type ``name`` (its first 8 bytes as an integer)."""
    return int.from_bytes(name.encode()[:8].ljust(8, b"\0"), "little")


def draw_noise(
    pos_xy: np.ndarray,
    agent_type: np.ndarray,
    dt: float,
    config: NoiseConfig,
    seed: int,
    *,
    present: np.ndarray | None = None,
    heading: np.ndarray | None = None,
    time: np.ndarray | None = None,
    buildings: Any = None,
) -> NoiseDraw:
    """Draw every device's (and the IMU's) noise for one scene.

    Args:
        pos_xy: (T, N, 2) exact positions, metres (NaN where absent); agent_type: (N,) str;
        dt: frame spacing, s; seed: the scene's noise seed; present: (T, N) bool (default:
        where ``pos_xy`` is finite); heading: (T, N) rad, needed for the IMU; time: (T,) s
        simulation time (default ``arange(T) * dt``): low-rate epochs count from
        ``time[0]`` and interpolation weights use it;
        buildings: a BuildingIndex for the NLOS model, or None.
    """
    T, N, _ = pos_xy.shape
    present = np.isfinite(pos_xy).all(axis=2) if present is None else np.asarray(present, bool)
    time = np.arange(T) * dt if time is None else np.asarray(time, dtype=np.float64)
    cols = config.extra_columns()
    gps = np.full((T, N, 2), np.nan)
    valid = np.zeros((T, N), dtype=bool)
    error = np.zeros((T, N, 2))
    extras = {
        name: np.zeros((T, N), bool) if k == "bool" else np.full((T, N), np.nan) for name, k in cols
    }
    low = config.has_low_rate
    for name in sorted(set(np.asarray(agent_type).tolist())):
        idx = _columns(np.flatnonzero(agent_type == name))
        rng = np.random.SeedSequence([seed, type_stream(name)])  # default_rng([...])'s seeds
        ctx = NoiseContext(pos_xy[:, idx], present[:, idx], time, dt, buildings)
        d = config.device_for(name).draw(ctx, rng)
        gps[:, idx], valid[:, idx], error[:, idx] = d.gps, d.valid, d.error
        if low:
            extras["gps_fix"][:, idx] = d.epoch
            for variant, (xy, v) in (("nearest", d.nearest), ("interp", d.interp)):
                extras[f"gps_{variant}_x"][:, idx] = xy[..., 0]
                extras[f"gps_{variant}_y"][:, idx] = xy[..., 1]
                extras[f"gps_{variant}_valid"][:, idx] = v
    if config.imu is not None:
        if heading is None:
            raise SimgenError("the IMU needs headings: pass heading= to draw_noise")
        imu_cfg = ImuConfig.from_spec(config.imu)
        rng = np.random.default_rng([seed, IMU_STREAM])
        imu, imu_valid = synth_imu(pos_xy, heading, present, dt, imu_cfg, rng)
        for k, c in enumerate(IMU_COLUMNS):
            extras[c] = imu[..., k]
        extras["imu_valid"] = imu_valid
    if config.lidar is not None:  # a second device for every agent, on its own streams
        dev = device(config.lidar)
        for name in sorted(set(np.asarray(agent_type).tolist())):
            idx = _columns(np.flatnonzero(agent_type == name))
            rng = np.random.SeedSequence([seed, LIDAR_STREAM, type_stream(name)])
            ctx = NoiseContext(pos_xy[:, idx], present[:, idx], time, dt, buildings)
            d = dev.draw(ctx, rng)
            extras["lidar_x"][:, idx], extras["lidar_y"][:, idx] = d.gps[..., 0], d.gps[..., 1]
            extras["lidar_valid"][:, idx] = d.valid & present[:, idx]
    absent = ~present
    np.copyto(gps, np.nan, where=absent[..., None])  # what gps[absent] = nan does, faster
    for name, k in cols:
        if k != "bool":
            np.putmask(extras[name], absent, np.nan)
    return NoiseDraw(gps, valid & present, error, extras)
