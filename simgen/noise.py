"""Positioning noise: devices made of composable models, applied to exact tracks.

A noise model never touches the exact track. A **device** (:class:`GpsNoise`) is a list of
models (:mod:`simgen.noise_models`): the additive ones' errors add up to ``e`` (T, N, 2)
metres, the dropout ones decide ``gps_valid``, and an optional ``lowrate`` model brings
fixes taken at ``hz`` to the frame rate. What ``gps - pos`` means:

* without ``lowrate``: exactly the drawn error ``e`` at every present frame (to float
  rounding of ``(pos + e) - pos``);
* with ``lowrate``: at fix epochs (extra column ``gps_fix``) exactly ``e``; between them the
  error of the held or interpolated fix, i.e. ``e`` at the fix epoch(s) plus the agent's
  motion since the held fix (hold, nearest) or the interpolation error (interp).

Where a dropout hides the fix, ``gps_valid`` is false and ``gps`` still holds the drawn
value (mask with ``gps_valid``). A whole scene's setup is a :class:`NoiseConfig`: one device
per agent type, a fallback device, an optional IMU (:mod:`simgen.imu`) and, for the
robustness sweep (:mod:`simgen.sweep`), a label of the setting. Its ``resolved()`` form is
JSON that the manifest config and the ``scenes.noise`` column record (with the seed).

Seeding: each agent type draws from ``default_rng([seed, stream(type)])`` and each model of
the device from its own child stream, so adding agents of one type or appending a model
never changes the other draws. Units: metres, seconds.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from simgen import grid
from simgen.errors import SimgenError
from simgen.noise_models import (  # noqa: F401  (re-exported)
    NOISE_TYPES,
    GaussMarkov,
    LowRate,
    NoiseContext,
    NoiseModel,
    WhiteGaussian,
    model_from_spec,
)
from simgen.noise_presets import DEFAULT_BY_TYPE, PRESETS  # noqa: F401  (re-exported)


# -- low-rate fixes --------------------------------------------------------------------
def resample_fixes(
    fix: np.ndarray, valid: np.ndarray, present: np.ndarray, time: np.ndarray, dt: float, hz: float
) -> dict[str, Any]:
    """Bring fixes taken at ``hz`` to the frame rate (see :class:`~simgen.noise_models.LowRate`).

    Args:
        fix: (T, N, 2) metres, the fix a receiver would report at every frame (pos + error).
        valid: (T, N) bool, fix available; present: (T, N) bool; time: (T,) s; dt: frame s.

    Returns:
        ``epoch`` (T, N) bool fix epochs, and for each of ``hold``, ``nearest``, ``interp`` a
        pair ``(xy (T, N, 2), valid (T, N))``.
    """
    T, N = present.shape
    rel = time - time[0] if T else time  # epochs count from the scene's first frame
    k = np.floor(rel * hz + 1e-6)
    k_prev = np.floor(np.concatenate([[-dt], rel[:-1]]) * hz + 1e-6) if T else k
    epoch = (k > k_prev)[:, None] & present
    lonely = present.any(axis=0) & ~epoch.any(axis=0)
    epoch[present.argmax(axis=0)[lonely], np.flatnonzero(lonely)] = True
    tt = np.arange(T)[:, None]
    prev = np.maximum.accumulate(np.where(epoch, tt, -1), axis=0)
    nxt = np.minimum.accumulate(np.where(epoch, tt, T)[::-1], axis=0)[::-1]
    p = np.where(prev >= 0, prev, nxt).clip(0, max(T - 1, 0))
    n = np.where(nxt < T, nxt, prev).clip(0, max(T - 1, 0))
    tp, tn, tc = time[p], time[n], time[:, None]
    near = np.where(tc - tp <= tn - tc + 1e-9, p, n)  # a tie takes the earlier fix

    at = grid.take_frames

    span = tn - tp
    w = np.where(span > 0, (tc - tp) / np.where(span > 0, span, 1.0), 0.0)
    fp, fn = at(fix, p), at(fix, n)
    vp, vn = at(valid, p), at(valid, n)
    return {
        "epoch": epoch,
        "hold": (fp, vp & present),
        "nearest": (at(fix, near), at(valid, near) & present),
        "interp": (fp + w[..., None] * (fn - fp), vp & vn & present),
    }


@dataclass
class DeviceDraw:
    """One device's draw for (T, N) agents: metres, world frame.

    ``gps`` (T, N, 2) and ``valid`` (T, N) are what the device reports at the frame rate;
    ``error`` (T, N, 2) is the additive error drawn at every frame; ``epoch`` (T, N) marks
    fix epochs (all present frames without low-rate sampling); ``nearest`` and ``interp``
    are the two Vi-Fi low-rate variants ``(xy, valid)`` (equal to ``gps`` at full rate).
    """

    gps: np.ndarray
    valid: np.ndarray
    error: np.ndarray
    epoch: np.ndarray
    nearest: tuple[np.ndarray, np.ndarray]
    interp: tuple[np.ndarray, np.ndarray]


@dataclass(frozen=True)
class GpsNoise:
    """The positioning error of one device: the sum of its additive models' errors, masked by
    its dropout models and resampled by its (at most one) ``lowrate`` model."""

    models: tuple[NoiseModel, ...] = ()

    def __post_init__(self) -> None:
        if sum(m.kind == "sampling" for m in self.models) > 1:
            raise SimgenError("a noise device may hold at most one lowrate model")

    @property
    def low_rate(self) -> LowRate | None:
        return next((m for m in self.models if isinstance(m, LowRate)), None)

    def draw(self, ctx: NoiseContext, rng: np.random.Generator) -> DeviceDraw:
        """Draw the device's reports for the tracks in ``ctx``; model ``i`` uses child ``i``
        of ``rng``'s seed sequence."""
        T, N = ctx.shape
        error = np.zeros((T, N, 2))
        valid = ctx.present.copy()
        for model, gen in zip(self.models, rng.spawn(len(self.models)), strict=True):
            if model.kind == "additive":
                error += model.error(ctx, gen)  # type: ignore[attr-defined]
            elif model.kind == "validity":
                valid &= model.valid(T, N, ctx.dt, gen)  # type: ignore[attr-defined]
        fix = ctx.pos_xy + error
        lr = self.low_rate
        if lr is None:
            return DeviceDraw(fix, valid, error, ctx.present.copy(), (fix, valid), (fix, valid))
        r = resample_fixes(fix, valid, ctx.present, ctx.time, ctx.dt, lr.hz)
        gps, gv = r[lr.mode]
        return DeviceDraw(gps, gv, error, r["epoch"], r["nearest"], r["interp"])

    def apply(
        self,
        pos_xy: np.ndarray,
        dt: float,
        rng: np.random.Generator,
        present: np.ndarray | None = None,
        time: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Noisy fixes for exact positions ``pos_xy`` (T, N, 2) at frame spacing ``dt`` s.

        Returns ``gps`` (T, N, 2) metres and ``gps_valid`` (T, N) bool.
        """
        present = np.isfinite(pos_xy).all(axis=2) if present is None else present
        time = np.arange(len(pos_xy)) * dt if time is None else time
        d = self.draw(NoiseContext(pos_xy, present, time, dt), rng)
        return d.gps, d.valid

    def spec(self) -> list[dict[str, Any]]:
        return [m.spec() for m in self.models]

    @classmethod
    def from_spec(cls, spec: list[dict[str, Any]]) -> GpsNoise:
        if not isinstance(spec, list):
            raise SimgenError(f"a device's noise spec must be a list of models, got {spec!r}")
        return cls(tuple(model_from_spec(s) for s in spec))


_DEVICES: dict[str, GpsNoise] = {}


def device(spec: str | list[dict[str, Any]]) -> GpsNoise:
    """The device of a preset name or an explicit model list (validated, cached)."""
    key = spec if isinstance(spec, str) else json.dumps(spec, sort_keys=True)
    if key not in _DEVICES:
        if isinstance(spec, str):
            if spec not in PRESETS:
                known = ", ".join(sorted(PRESETS))
                raise SimgenError(f"unknown noise preset {spec!r}; use one of: {known}")
            spec = PRESETS[spec]
        _DEVICES[key] = GpsNoise.from_spec(spec)
    return _DEVICES[key]


def resolve_device(spec: str | list[dict[str, Any]]) -> list[dict[str, Any]]:
    """A preset name or an explicit model list -> an explicit model list (validated)."""
    return device(spec).spec()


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


def is_noise_column(name: str) -> bool:
    """True for the extra track columns that the noise draws (low-rate variants, IMU)."""
    return name in dict(LOW_RATE_COLUMNS) or name.startswith("imu_")


@dataclass(frozen=True)
class NoiseConfig:
    """Noise for a whole scene: one device spec per agent type, a fallback, an optional IMU.

    ``by_type`` maps agent type -> preset name or model list; ``default`` is the device of
    any other type; ``imu`` is None (no IMU columns), an IMU preset name or an IMU spec
    (:func:`simgen.imu.resolve_imu`); ``sweep`` labels a robustness-sweep setting.
    """

    by_type: dict[str, Any] = field(default_factory=lambda: dict(DEFAULT_BY_TYPE))
    default: Any = "vehicle-gnss"
    imu: Any = None
    sweep: dict[str, Any] | None = None

    def resolved(self) -> dict[str, Any]:
        """The fully expanded, JSON-ready configuration."""
        from simgen.imu import resolve_imu

        return {
            "by_type": {k: resolve_device(v) for k, v in sorted(self.by_type.items())},
            "default": resolve_device(self.default),
            "imu": None if self.imu is None else resolve_imu(self.imu),
            "sweep": self.sweep,
        }

    def device_for(self, agent_type: str) -> GpsNoise:
        return device(self.by_type.get(agent_type, self.default))

    @property
    def has_low_rate(self) -> bool:
        devices = [*self.by_type.values(), self.default]
        return any(device(d).low_rate is not None for d in devices)

    def extra_columns(self) -> list[tuple[str, str]]:
        """(name, dtype) of the extra track columns this config draws, in column order."""
        from simgen.imu import IMU_COLUMNS

        cols = list(LOW_RATE_COLUMNS) if self.has_low_rate else []
        if self.imu is not None:
            cols += [(c, "float64") for c in IMU_COLUMNS] + [("imu_valid", "bool")]
        return cols

    def to_json(self) -> str:
        return json.dumps(self.resolved(), sort_keys=True)

    @classmethod
    def from_resolved(cls, d: dict[str, Any]) -> NoiseConfig:
        """Inverse of :meth:`resolved` (also reads the scenes table's ``noise`` JSON)."""
        return cls(
            by_type=dict(d["by_type"]), default=d["default"], imu=d.get("imu"), sweep=d.get("sweep")
        )


def parse_noise_spec(text: str, base: NoiseConfig | None = None) -> NoiseConfig:
    """Parse ``--noise``: a preset for every type, ``KEY=PRESET,...``, JSON or a sweep setting.

    Keys are agent types, ``default`` or ``imu`` (an IMU preset: phone, vehicle, clean).
    A sweep setting ``sweep:MODE:TYPE:STRENGTH`` adds the sweep's noise to ``base`` (the
    default config if None). Examples: ``phone``; ``pedestrian=phone,vehicle=rtk,imu=phone``;
    ``{"by_type": {"pedestrian": [{"type": "white", "sigma": 2}]}, "default": "clean"}``;
    ``sweep:same:gaussian:0.05``.
    """
    text = text.strip()
    if text.startswith("sweep:"):
        from simgen.sweep import parse_setting

        return parse_setting(text).noise_config(base or NoiseConfig())
    if text.startswith("{"):
        try:
            d = json.loads(text)
        except json.JSONDecodeError as exc:
            raise SimgenError(f"--noise is not valid JSON ({exc.msg}); check the quoting") from None
        unknown = set(d) - {"by_type", "default", "imu", "sweep"}
        if unknown:
            raise SimgenError(
                f"--noise JSON has unknown key(s) {sorted(unknown)}; use by_type, default, imu"
            )
        cfg = NoiseConfig(
            by_type=d.get("by_type", {}),
            default=d.get("default", "vehicle-gnss"),
            imu=d.get("imu"),
            sweep=d.get("sweep"),
        )
    elif "=" in text:
        by_type, default, imu = dict(DEFAULT_BY_TYPE), "vehicle-gnss", None
        for item in text.split(","):
            key, _, value = (s.strip() for s in item.partition("="))
            if not key or not value:
                raise SimgenError(f"--noise item {item!r} is not KEY=PRESET")
            if key == "imu":
                imu = None if value == "none" else value
            elif key == "default":
                default = value
            else:
                by_type[key] = value
        cfg = NoiseConfig(by_type=by_type, default=default, imu=imu)
    else:
        cfg = NoiseConfig(by_type={}, default=text)
    cfg.resolved()  # validate now
    return cfg


# -- drawing a scene's noise ------------------------------------------------------------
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
        rng = np.random.default_rng([seed, type_stream(name)])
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
        from simgen.imu import IMU_COLUMNS, IMU_STREAM, ImuConfig, synth_imu

        if heading is None:
            raise SimgenError("the IMU needs headings: pass heading= to draw_noise")
        imu_cfg = ImuConfig.from_spec(config.imu)
        rng = np.random.default_rng([seed, IMU_STREAM])
        imu, imu_valid = synth_imu(pos_xy, heading, present, dt, imu_cfg, rng)
        for k, c in enumerate(IMU_COLUMNS):
            extras[c] = imu[..., k]
        extras["imu_valid"] = imu_valid
    gps[~present] = np.nan
    for name, k in cols:
        if k != "bool":
            extras[name][~present] = np.nan
    return NoiseDraw(gps, valid & present, error, extras)


def draw_scene_noise(
    pos_xy: np.ndarray,
    agent_type: np.ndarray,
    dt: float,
    config: NoiseConfig,
    seed: int,
) -> tuple[np.ndarray, np.ndarray]:
    """Noisy fixes ``gps`` (T, N, 2) metres and ``gps_valid`` (T, N) for every agent of a
    scene; see :func:`draw_noise` (which also gives the IMU and low-rate extras)."""
    d = draw_noise(pos_xy, agent_type, dt, config, seed)
    return d.gps, d.gps_valid
