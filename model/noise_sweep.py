"""Controlled sensor noise injected at evaluation time: the paper's robustness sweep (§5,
"Dataset-level noise prevalence and robustness evaluation", Table ``tab:noise-agg``).

**Modalities.** The models read two sensor streams of a :class:`~model.data.Batch`, and
these are the sweep's two modalities: ``in_gps`` / ``in_gps_ok``, the in-sight agents' GPS
(paired with their visual tracks, they tell the model where the camera is), and
``out_gps`` / ``out_gps_ok``, the out-of-sight agents' GPS (the tracks to denoise and
continue). The visual tracks and the exact positions are truth and stay untouched.

**Strength** is in the paper's units: the public OST code divides GPS metres by 100, so a
strength ``s`` is ``s * 100`` metres (0.01 = 1 m, 0.1 = 10 m), converted to each window's
unit coordinates through its ``m_scale`` (metres per unit). Strength 0 gives the batch back
unchanged.

**Types** (``sigma = s * 100 m``, drawn independently per agent and axis):

* ``gaussian``: white noise, standard deviation ``sigma`` on every fix.
* ``spike``: a fraction ``SPIKE_FRACTION`` (5 %) of the fixes, drawn independently, are
  offset by Gaussian noise of standard deviation ``SPIKE_SIGMA`` (5) times ``sigma``;
  the others are left as they are.
* ``drift``: a random walk over the observed frames, ``t_obs`` steps of standard deviation
  ``sigma / sqrt(t_obs)``, so its standard deviation grows as ``sigma * sqrt((t+1)/t_obs)``
  and reaches ``sigma`` at the last observed frame.
* ``dropout``: each fix is marked invalid (``*_ok`` False, value 0 as :mod:`model.data`
  stores missing fixes) with probability ``min(1, DROPOUT_PER_STRENGTH * s)`` = ``s``
  (strength 0.1 drops 10 % of the fixes).

Only the observed frames (``:t_obs``) are perturbed: no model reads a sensor stream past
them, and the later frames are left as they are. Only valid fixes of real agents
(``*_ok`` and the agent mask) are perturbed; invalid fixes and padding keep their values.

**Modes.** ``same``: both modalities get the same type and strength. ``cross``: the fixed
profile ``cross_mixed`` (:data:`CROSS_MIXED`) gives the in-sight GPS white ``gaussian``
noise and the out-of-sight GPS ``drift``, at the same strength.

Noise is drawn on the CPU from a seeded :class:`torch.Generator` (the same draws on any
device), every tensor at its full shape before masking, so a seed and a batch sequence give
one result; the sweep starts every combination from the same seed, so the strengths of one
type share their draws.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable, Iterator

import torch

from model.data import Batch
from model.errors import DataError

PAPER_GPS_M = 100.0  # metres per unit of noise strength (the public OST code's GPS / 100)
SPIKE_FRACTION = 0.05  # share of fixes a spike hits
SPIKE_SIGMA = 5.0  # a spike's standard deviation, in units of sigma
DROPOUT_PER_STRENGTH = 1.0  # dropout probability per unit of strength (0.1 -> 10 %)

TYPES = ("gaussian", "spike", "drift", "dropout")
MODES = ("same", "cross")
MODALITIES = ("in_gps", "out_gps")
CROSS_MIXED = {"in_gps": "gaussian", "out_gps": "drift"}
STRENGTHS = (0.0, 0.01, 0.03, 0.05, 0.1)


def profile(mode: str, kind: str) -> dict[str, str]:
    """The noise type of each modality: ``same`` gives both ``kind``; ``cross`` (whose only
    type is ``cross_mixed``) gives :data:`CROSS_MIXED`."""
    if mode == "same":
        if kind not in TYPES:
            raise DataError(f"unknown noise type {kind!r}; use one of: {', '.join(TYPES)}")
        return dict.fromkeys(MODALITIES, kind)
    if mode == "cross":
        if kind != "cross_mixed":
            raise DataError(f"noise mode cross has the type cross_mixed only, not {kind!r}")
        return dict(CROSS_MIXED)
    raise DataError(f"unknown noise mode {mode!r}; use one of: {', '.join(MODES)}")


def _one(
    x: torch.Tensor,
    ok: torch.Tensor,
    agent: torch.Tensor,
    sigma: torch.Tensor,
    kind: str,
    strength: float,
    t_obs: int,
    g: torch.Generator,
) -> tuple[torch.Tensor, torch.Tensor]:
    """One modality: ``x`` (B, N, L, 2), ``ok`` (B, N, L), ``agent`` (B, N), ``sigma`` (B,)
    units -> the noisy (x, ok), new tensors."""
    B, N, L, D = x.shape
    To = min(t_obs, L)
    hit = torch.zeros_like(ok)
    hit[:, :, :To] = ok[:, :, :To] & agent.to(torch.bool).unsqueeze(-1)
    s = sigma.to(torch.float64)[:, None, None, None]
    if kind == "dropout":
        p = min(1.0, DROPOUT_PER_STRENGTH * strength)
        drop = (torch.rand((B, N, L), generator=g, dtype=torch.float64) < p).to(ok.device)
        drop &= hit
        return torch.where(drop.unsqueeze(-1), torch.zeros_like(x), x), ok & ~drop
    z = torch.randn((B, N, L, D), generator=g, dtype=torch.float64)
    if kind == "gaussian":
        d = s * z
    elif kind == "spike":
        spike = torch.rand((B, N, L), generator=g, dtype=torch.float64) < SPIKE_FRACTION
        d = torch.where(spike.unsqueeze(-1), SPIKE_SIGMA * s * z, torch.zeros_like(z))
    elif kind == "drift":
        d = torch.zeros_like(z)
        d[:, :, :To] = (s / math.sqrt(To) * z[:, :, :To]).cumsum(dim=2)
    else:
        raise DataError(f"unknown noise type {kind!r}; use one of: {', '.join(TYPES)}")
    d = d.to(device=x.device, dtype=x.dtype)
    return torch.where(hit.unsqueeze(-1), x + d, x), ok.clone()


def inject(
    batch: Batch,
    mode: str,
    kind: str,
    strength: float,
    g: torch.Generator,
) -> Batch:
    """A new :class:`Batch`: ``batch`` with noise of ``kind`` (``cross_mixed`` for mode
    ``cross``) and ``strength`` (paper units, 100 m each) on its GPS streams (see the module
    docstring); ``batch`` is never changed. Strength 0 returns its tensors as they are."""
    types = profile(mode, kind)
    if not (math.isfinite(strength) and strength >= 0):
        raise DataError(f"noise strength {strength!r} is not a number >= 0")
    if strength == 0:
        return dataclasses.replace(batch)
    sigma = strength * PAPER_GPS_M / batch.m_scale.detach().cpu().to(torch.float64)
    new = {}
    for m in MODALITIES:
        side = m.split("_")[0]
        new[m], new[f"{m}_ok"] = _one(
            getattr(batch, m), getattr(batch, f"{m}_ok"), getattr(batch, f"{side}_agent"),
            sigma, types[m], strength, batch.t_obs, g,
        )  # fmt: skip
    return dataclasses.replace(batch, **new)


def noisy(
    batches: Iterable[Batch], mode: str, kind: str, strength: float, seed: int
) -> Iterator[Batch]:
    """``batches`` with :func:`inject` noise, one generator seeded with ``seed`` for all."""
    g = torch.Generator().manual_seed(seed)
    for b in batches:
        yield inject(b, mode, kind, strength, g)


def combinations(
    modes: Iterable[str], types: Iterable[str], strengths: Iterable[float]
) -> list[tuple[str, str, float]]:
    """The sweep's (mode, type, strength) runs: ``same`` x each type x each strength, then
    ``cross`` x ``cross_mixed`` x each strength (the modes and types asked for)."""
    types, strengths = list(types), list(strengths)
    runs = []
    for mode in modes:
        for kind in types if mode == "same" else ["cross_mixed"]:
            runs += [(mode, kind, s) for s in strengths]
    return runs


def _items(flag: str, raw: str | None, allowed: tuple[str, ...]) -> list[str]:
    if raw is None:
        return list(allowed)
    items = [x.strip() for x in raw.split(",") if x.strip()]
    bad = [x for x in items if x not in allowed]
    if bad or not items:
        raise DataError(f"{flag} {raw!r} is not a comma-separated list of: {', '.join(allowed)}")
    return list(dict.fromkeys(items))


def parse_flags(
    modes: str | None, types: str | None, strengths: str | None
) -> list[tuple[str, str, float]]:
    """The ``--noise-modes``, ``--noise-types`` and ``--noise-strengths`` strings (None: all
    of them, strengths :data:`STRENGTHS`) -> :func:`combinations`; bad values are a
    :class:`DataError` in one sentence."""
    mode_list = _items("--noise-modes", modes, MODES)
    type_list = _items("--noise-types", types, TYPES)
    if types is not None and "same" not in mode_list:
        raise DataError("--noise-types narrows the same mode; add same to --noise-modes")
    if strengths is None:
        values = list(STRENGTHS)
    else:
        try:
            values = [float(x) for x in strengths.split(",") if x.strip()]
        except ValueError:
            values = []
        if not values or not all(math.isfinite(v) and v >= 0 for v in values):
            raise DataError(
                f"--noise-strengths {strengths!r} is not a comma-separated list of numbers >= 0"
            )
    return combinations(mode_list, type_list, list(dict.fromkeys(values)))
