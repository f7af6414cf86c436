"""When a device has a fix: bursty dropout, and fixes taken at a lower rate than the frames."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from simgen import grid
from simgen.errors import SimgenError
from simgen.noise.models import NoiseModel


@dataclass(frozen=True)
class Dropout(NoiseModel):
    """Bursty loss of fix: a two-state Gilbert-Elliott chain, one step a frame.

    The chain spends a stationary fraction ``fraction`` of the time in the bad state, with
    mean sojourn ``burst`` seconds there (leave-bad probability ``min(1, dt / burst)`` a
    frame); a fix is lost with probability ``loss_bad`` in the bad state and ``loss_good``
    in the good one. With the defaults (1, 0) the lost fraction is ``fraction`` and the
    mean run of lost frames is ``burst / dt``. The first frame is drawn from the
    stationary law. ``gps_valid`` is false where the fix is lost; the stored ``gps`` there
    still holds the drawn error (consumers mask with ``gps_valid``).
    """

    type: ClassVar[str] = "dropout"
    kind: ClassVar[str] = "validity"
    fraction: float = 0.02
    burst: float = 2.0
    loss_good: float = 0.0
    loss_bad: float = 1.0

    def __post_init__(self) -> None:
        self._check_probability("fraction", "loss_good", "loss_bad")
        self._check_positive("burst")

    def transition(self, dt: float) -> tuple[float, float]:
        """Per-frame probabilities (good -> bad, bad -> good)."""
        p_bg = min(1.0, dt / self.burst)
        if self.fraction >= 1:
            return 1.0, 0.0
        p_gb = self.fraction * p_bg / (1.0 - self.fraction)
        if p_gb > 1:
            raise SimgenError(
                f"noise dropout: fraction {self.fraction} is too high for burst {self.burst} s "
                f"at dt {dt} s; raise burst or lower fraction"
            )
        return p_gb, p_bg

    def valid(
        self, n_frames: int, n_agents: int, dt: float, rng: np.random.Generator
    ) -> np.ndarray:
        """Draw the fix mask (n_frames, n_agents) bool: True where the device has a fix."""
        p_gb, p_bg = self.transition(dt)
        u = rng.random((n_frames, n_agents))
        # Frame k maps the previous state to the next: to bad from good iff u < p_gb, stay
        # bad iff u >= p_bg. That map is constant, identity or a swap, so the state is the
        # last constant map's value flipped by the number of swaps since (no frame loop).
        to_bad, stay_bad = u < p_gb, u >= p_bg
        const = to_bad == stay_bad
        const[:1] = True
        value = stay_bad.copy()
        value[:1] = u[:1] < self.fraction  # the first frame: the stationary law
        swaps = np.cumsum(to_bad & ~stay_bad, axis=0)
        k = np.arange(n_frames)[:, None]
        last = np.maximum.accumulate(np.where(const, k, 0), axis=0)
        flips = (swaps - grid.take_frames(swaps, last)) % 2 == 1
        bad = grid.take_frames(value, last) ^ flips
        if (self.loss_good, self.loss_bad) == (0.0, 1.0):
            return ~bad  # a fix is lost exactly in the bad state: no loss draw needed
        loss = rng.random((n_frames, n_agents))
        lost = loss < np.where(bad, self.loss_bad, self.loss_good)
        return ~lost


LOW_RATE_MODES = ("hold", "nearest", "interp")


@dataclass(frozen=True)
class LowRate(NoiseModel):
    """Fixes at ``hz`` brought to the frame rate by ``mode``: hold, nearest or interp.

    Fix epochs are the scene's first frame and the first frame at or after each further
    multiple of ``1 / hz`` s (where the agent is present; an agent present for less than one
    period gets one fix at its first frame). A fix is the exact position plus the drawn error at its epoch.
    ``hold`` repeats the last fix (causal, zero-order hold); ``nearest`` takes the fix
    nearest in time (Vi-Fi's ``nearst_gps``); ``interp`` interpolates linearly in time
    between the fixes before and after (Vi-Fi's ``interl_gps``; non-causal), holding the
    nearest fix outside them. Both Vi-Fi variants are stored in the scene's extras.
    """

    type: ClassVar[str] = "lowrate"
    kind: ClassVar[str] = "sampling"
    hz: float = 1.0
    mode: str = "nearest"

    def __post_init__(self) -> None:
        self._check_positive("hz")
        if self.mode not in LOW_RATE_MODES:
            raise SimgenError(
                f"noise lowrate: mode must be one of {', '.join(LOW_RATE_MODES)}, got {self.mode!r}"
            )
