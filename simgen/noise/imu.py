"""Synthetic IMU from the exact kinematics, in Vi-Fi's 19-channel layout, with bias and noise.

Channels (extra track columns, in this order, :data:`IMU_COLUMNS`):

==========  =====  ======  =============================================================
group       count  unit    meaning (body frame: x forward along ``heading``, y left, z up)
==========  =====  ======  =============================================================
``acc``     3      m/s²    accelerometer: specific force, ``lin + grav`` (+9.81 z at rest)
``grav``    3      m/s²    gravity as the fused orientation sees it, ``R_est^T (0, 0, g)``
``lin``     3      m/s²    linear acceleration, ``acc - grav``
``quat``    4      -       orientation body -> world (ENU) as a unit quaternion (w, x, y, z)
``mag``     3      µT      magnetometer, Earth's field in the body frame
``gyro``    3      rad/s   gyroscope (the planar motion turns about z only)
==========  =====  ======  =============================================================

This is the order of Vi-Fi's ``IMU19`` (ACCEL, GRAV, LINEAR, Quaternion, MAG, GYRO); the
public OST loader concatenates GRAV, LINEAR, Quaternion, MAG, GYRO, ACCEL instead, which
``imu[..., OST_ORDER]`` gives. Android's virtual sensors behave the same way: gravity and
linear acceleration come from the fused orientation, so ``|grav| = 9.81`` always.

Kinematics at frame ``k`` (``dt`` apart; ``v[k] = (p[k+1] - p[k]) / dt``): the acceleration
is ``(v[k] - v[k-1]) / dt`` and the yaw rate is the heading increment since the previous
frame over ``dt`` (a delta-angle gyro), both 0 where a neighbour frame is missing. So
:func:`integrate_imu` reproduces the exact track from the noise-free channels.

Noise per channel group is a list of additive models (:mod:`simgen.noise.models`) in the
channel's unit; ``orientation`` errors are small rotation angles (rad) of the fused
quaternion; ``dropout`` models set ``imu_valid``. Presets below name their sources.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from simgen.errors import SimgenError
from simgen.noise.fixes import Dropout
from simgen.noise.models import AdditiveModel, Nlos, NoiseModel
from simgen.noise.registry import model_from_spec

GRAVITY = 9.81  # m/s²
# Earth's field at Vi-Fi's site (New Brunswick NJ, 40.52 N 74.46 W), WMM2020 rounded:
# total 50.9 µT, inclination 66.8 deg, declination -12.6 deg; as (east, north, up) µT.
MAG_FIELD_ENU = (-4.4, 19.6, -46.8)
IMU_STREAM = 0x494D55  # the IMU's generator stream: [seed, IMU_STREAM]

IMU_GROUPS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("acc", ("x", "y", "z")),
    ("grav", ("x", "y", "z")),
    ("lin", ("x", "y", "z")),
    ("quat", ("w", "x", "y", "z")),
    ("mag", ("x", "y", "z")),
    ("gyro", ("x", "y", "z")),
)
IMU_COLUMNS: tuple[str, ...] = tuple(f"imu_{g}_{a}" for g, axes in IMU_GROUPS for a in axes)
_START = {g: IMU_COLUMNS.index(f"imu_{g}_{axes[0]}") for g, axes in IMU_GROUPS}
OST_ORDER: tuple[int, ...] = tuple(
    IMU_COLUMNS.index(f"imu_{g}_{a}")
    for g in ("grav", "lin", "quat", "mag", "gyro", "acc")
    for a in dict(IMU_GROUPS)[g]
)
CHANNELS = ("accel", "gyro", "mag", "orientation")

IMU_PRESETS: dict[str, dict[str, Any]] = {
    # Smartphone MEMS IMU at 10 Hz (datasheets of ST LSM6DSO / Bosch BMI260 and AKM
    # AK09918, plus Android's calibration): accelerometer 0.02 m/s² noise, 0.05 m/s²
    # residual offset, slow bias wander; gyroscope 0.002 rad/s noise, 0.005 rad/s
    # residual bias; magnetometer 0.5 µT noise, 2 µT residual hard iron; fused heading
    # off by a few degrees, wandering over a minute.
    "phone": {
        "accel": [
            {"type": "white", "sigma": 0.02},
            {"type": "bias", "sigma": 0.05},
            {"type": "gauss_markov", "sigma": 0.01, "tau": 300.0},
        ],
        "gyro": [
            {"type": "white", "sigma": 0.002},
            {"type": "bias", "sigma": 0.005},
            {"type": "gauss_markov", "sigma": 0.001, "tau": 300.0},
        ],
        "mag": [{"type": "white", "sigma": 0.5}, {"type": "bias", "sigma": 2.0}],
        "orientation": [
            {"type": "white", "sigma": 0.002},
            {"type": "gauss_markov", "sigma": 0.03, "tau": 60.0},
        ],
        "dropout": [],
    },
    # Automotive MEMS IMU (ST ASM330LHH / Bosch SMI230 class), fused with wheel odometry.
    "vehicle": {
        "accel": [{"type": "white", "sigma": 0.005}, {"type": "bias", "sigma": 0.02}],
        "gyro": [{"type": "white", "sigma": 0.0005}, {"type": "bias", "sigma": 0.001}],
        "mag": [{"type": "white", "sigma": 0.3}, {"type": "bias", "sigma": 1.0}],
        "orientation": [{"type": "gauss_markov", "sigma": 0.01, "tau": 60.0}],
        "dropout": [],
    },
    "clean": {"accel": [], "gyro": [], "mag": [], "orientation": [], "dropout": []},
}


@dataclass(frozen=True)
class ImuConfig:
    """The IMU's noise: additive models per channel group, dropout models, Earth's field."""

    accel: tuple[NoiseModel, ...] = ()  # m/s², on the accelerometer (3 axes)
    gyro: tuple[NoiseModel, ...] = ()  # rad/s
    mag: tuple[NoiseModel, ...] = ()  # µT
    orientation: tuple[NoiseModel, ...] = ()  # rad, small rotation of the fused orientation
    dropout: tuple[NoiseModel, ...] = ()
    field: tuple[float, float, float] = MAG_FIELD_ENU  # µT, east, north, up

    def spec(self) -> dict[str, Any]:
        """JSON-ready dict, the inverse of :meth:`from_spec`."""
        d: dict[str, Any] = {c: [m.spec() for m in getattr(self, c)] for c in CHANNELS}
        d["dropout"] = [m.spec() for m in self.dropout]
        d["field"] = list(self.field)
        return d

    @classmethod
    def from_spec(cls, spec: str | dict[str, Any]) -> ImuConfig:
        """Build from an IMU preset name or a dict of model lists (missing groups: none)."""
        if isinstance(spec, str):
            if spec not in IMU_PRESETS:
                raise SimgenError(
                    f"unknown IMU preset {spec!r}; use one of: {', '.join(sorted(IMU_PRESETS))}"
                )
            spec = IMU_PRESETS[spec]
        if not isinstance(spec, dict):
            raise SimgenError(f"an IMU spec must be a preset name or a dict, got {spec!r}")
        unknown = set(spec) - {*CHANNELS, "dropout", "field"}
        if unknown:
            raise SimgenError(
                f"IMU spec has unknown key(s) {sorted(unknown)}; use {', '.join(CHANNELS)}, "
                "dropout, field"
            )
        groups: dict[str, tuple[NoiseModel, ...]] = {}
        for key in (*CHANNELS, "dropout"):
            items = spec.get(key, [])
            if not isinstance(items, list):
                raise SimgenError(f"IMU {key}: expected a list of noise models, got {items!r}")
            models = tuple(model_from_spec(s) for s in items)
            for m in models:
                ok = (
                    isinstance(m, Dropout)
                    if key == "dropout"
                    else (isinstance(m, AdditiveModel) and not isinstance(m, Nlos))
                )
                if not ok:
                    raise SimgenError(f"IMU {key}: noise type {m.type!r} cannot be used here")
            groups[key] = models
        field = spec.get("field", MAG_FIELD_ENU)
        if len(field) != 3 or not np.all(np.isfinite(np.asarray(field, dtype=float))):
            raise SimgenError(
                f"IMU field must be 3 finite numbers (east, north, up µT), got {field!r}"
            )
        return cls(**groups, field=tuple(float(f) for f in field))  # type: ignore[arg-type]


def resolve_imu(spec: str | dict[str, Any]) -> dict[str, Any]:
    """An IMU preset name or spec dict -> the explicit, validated spec dict."""
    return ImuConfig.from_spec(spec).spec()


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2 * np.pi) - np.pi


def kinematics(pos_xy: np.ndarray, heading: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """World acceleration (T, N, 2) m/s² and yaw rate (T, N) rad/s from exact tracks.

    ``pos_xy`` (T, N, 2) metres and ``heading`` (T, N) rad, NaN where absent. See the
    module docstring for the finite differences; 0 where a neighbour frame is missing.
    """
    T, N, _ = pos_xy.shape
    acc = np.zeros((T, N, 2))
    rate = np.zeros((T, N))
    if T >= 2:
        v = (pos_xy[1:] - pos_xy[:-1]) / dt
        acc[1:-1] = (v[1:] - v[:-1]) / dt
        rate[1:] = _wrap(heading[1:] - heading[:-1]) / dt
    return np.nan_to_num(acc, nan=0.0), np.nan_to_num(rate, nan=0.0)


def _quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def _draw(
    models: tuple[NoiseModel, ...], shape: tuple[int, int], dt: float, rng: np.random.Generator
) -> np.ndarray:
    out = np.zeros((*shape, 3))
    for m, g in zip(models, rng.spawn(len(models)), strict=True):
        out += m.sample(shape[0], shape[1], dt, g, dim=3)  # type: ignore[attr-defined]
    return out


def synth_imu(
    pos_xy: np.ndarray,
    heading: np.ndarray,
    present: np.ndarray,
    dt: float,
    cfg: ImuConfig,
    rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray]:
    """The 19 IMU channels (T, N, 19) in :data:`IMU_COLUMNS` order and ``imu_valid`` (T, N).

    Args:
        pos_xy: (T, N, 2) exact positions, m; heading: (T, N) rad; present: (T, N) bool;
        dt: frame spacing, s; cfg: the noise; rng: the IMU's generator (one child stream per
        channel group). NaN where the agent is absent.
    """
    T, N = present.shape
    acc_w, rate = kinematics(pos_xy, heading, dt)
    h = np.where(present, heading, 0.0)
    c, s = np.cos(h), np.sin(h)
    lin = np.stack(
        [
            c * acc_w[..., 0] + s * acc_w[..., 1],
            -s * acc_w[..., 0] + c * acc_w[..., 1],
            np.zeros((T, N)),
        ],
        axis=-1,
    )
    gens = rng.spawn(5)
    acc = lin + np.array([0.0, 0.0, GRAVITY]) + _draw(cfg.accel, (T, N), dt, gens[0])
    gyro = np.stack([np.zeros((T, N)), np.zeros((T, N)), rate], axis=-1)
    gyro = gyro + _draw(cfg.gyro, (T, N), dt, gens[1])
    fe, fn, fu = cfg.field
    mag = np.stack([c * fe + s * fn, -s * fe + c * fn, np.full((T, N), fu)], axis=-1)
    mag = mag + _draw(cfg.mag, (T, N), dt, gens[2])
    q = np.stack([np.cos(h / 2), np.zeros((T, N)), np.zeros((T, N)), np.sin(h / 2)], axis=-1)
    if cfg.orientation:
        d = _draw(cfg.orientation, (T, N), dt, gens[3])
        angle = np.linalg.norm(d, axis=-1, keepdims=True)
        axis = d / np.where(angle > 0, angle, 1.0)
        q = _quat_mul(q, np.concatenate([np.cos(angle / 2), np.sin(angle / 2) * axis], axis=-1))
        q /= np.linalg.norm(q, axis=-1, keepdims=True)
    qw, qx, qy, qz = np.moveaxis(q, -1, 0)
    grav = GRAVITY * np.stack(
        [2 * (qx * qz - qw * qy), 2 * (qy * qz + qw * qx), 1 - 2 * (qx * qx + qy * qy)], axis=-1
    )
    out = np.concatenate([acc, grav, acc - grav, q, mag, gyro], axis=-1)
    valid = present.copy()
    for m, g in zip(cfg.dropout, gens[4].spawn(len(cfg.dropout)), strict=True):
        valid &= m.valid(T, N, dt, g)  # type: ignore[attr-defined]
    out[~present] = np.nan
    return out, valid


def integrate_imu(
    imu: np.ndarray, dt: float, pos0: np.ndarray, vel0: np.ndarray, heading0: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Dead-reckon planar tracks from the IMU's linear acceleration and yaw rate.

    Args:
        imu: (T, N, 19) channels of agents present at every frame; dt: s; pos0: (N, 2) m
        position at frame 0; vel0: (N, 2) m/s the mean velocity over the first frame
        interval; heading0: (N,) rad.

    Returns:
        positions (T, N, 2) m and headings (T, N) rad: ``h[k] = h[k-1] + gyro_z[k] dt``,
        ``v[k] = v[k-1] + R(h[k]) lin[k] dt``, ``p[k+1] = p[k] + v[k] dt``.
    """
    rate = imu[..., _START["gyro"] + 2].copy()
    rate[0] = 0.0
    h = heading0[None] + np.cumsum(rate * dt, axis=0)
    lx, ly = imu[..., _START["lin"]], imu[..., _START["lin"] + 1]
    c, s = np.cos(h), np.sin(h)
    acc = np.stack([c * lx - s * ly, s * lx + c * ly], axis=-1)
    acc[0] = 0.0
    v = vel0[None] + np.cumsum(acc * dt, axis=0)
    p = np.concatenate([pos0[None], pos0[None] + np.cumsum(v[:-1] * dt, axis=0)], axis=0)
    return p, h
