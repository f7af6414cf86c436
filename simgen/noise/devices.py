"""A positioning device: composable noise models summed, masked and resampled.

A **device** (:class:`GpsNoise`) is a list of models (:mod:`simgen.noise.models`): the
additive ones' errors add up to ``e`` (T, N, 2) metres, the dropout ones decide
``gps_valid``, and an optional ``lowrate`` model brings fixes taken at ``hz`` to the frame
rate (:func:`resample_fixes`). Presets (:mod:`simgen.noise.presets`) name realistic devices.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any

import numpy as np

from simgen import grid
from simgen.errors import SimgenError
from simgen.noise.fixes import LowRate
from simgen.noise.models import NoiseContext, NoiseModel
from simgen.noise.presets import PRESETS
from simgen.noise.registry import model_from_spec


def resample_fixes(
    fix: np.ndarray, valid: np.ndarray, present: np.ndarray, time: np.ndarray, dt: float, hz: float
) -> dict[str, Any]:
    """Bring fixes taken at ``hz`` to the frame rate (see :class:`~simgen.noise.models.LowRate`).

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

    def draw(
        self, ctx: NoiseContext, rng: np.random.Generator | np.random.SeedSequence
    ) -> DeviceDraw:
        """Draw the device's reports for the tracks in ``ctx``; model ``i`` uses child ``i``
        of ``rng``'s seed sequence (``rng`` may be that sequence itself: the generators
        are the ones ``rng.spawn`` gives, made only for the models that draw)."""
        T, N = ctx.shape
        error = np.zeros((T, N, 2))
        valid = ctx.present.copy()
        seq = rng if isinstance(rng, np.random.SeedSequence) else rng.bit_generator.seed_seq
        for model, child in zip(self.models, seq.spawn(len(self.models)), strict=True):
            if model.kind == "additive":
                gen = np.random.Generator(np.random.PCG64(child))
                error += model.error(ctx, gen)  # type: ignore[attr-defined]
            elif model.kind == "validity":
                gen = np.random.Generator(np.random.PCG64(child))
                valid &= model.valid(T, N, ctx.dt, gen)  # type: ignore[attr-defined]
        fix = ctx.pos_xy + error
        lr = self.low_rate
        if lr is None:
            return DeviceDraw(fix, valid, error, ctx.present.copy(), (fix, valid), (fix, valid))
        r = resample_fixes(fix, valid, ctx.present, ctx.time, ctx.dt, lr.hz)
        gps, gv = r[lr.mode]
        return DeviceDraw(gps, gv, error, r["epoch"], r["nearest"], r["interp"])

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
