"""The backend interface and the per-frame state every backend reports."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np


@dataclass(frozen=True)
class AgentInfo:
    """What does not change over an agent's life.

    ``offset`` is the distance in metres from the point the simulator reports back to the
    centre of the footprint, along the heading (SUMO reports the front bumper: length / 2).
    """

    id: str
    type: str
    length: float
    width: float
    height: float
    offset: float


@dataclass
class FrameState:
    """Every agent present at one simulation step.

    ``codes`` (n,) int indexes the backend's ``agents`` table (one :class:`AgentInfo` per
    agent ever seen); ``xy`` (n, 2) metres are the points the simulator reports, world
    frame; ``heading`` (n,) radians from +x, counter-clockwise. ``ego`` is the
    camera-carrying vehicle's footprint centre and heading (x, y, z, heading), or None when
    there is none (static camera) or it is momentarily absent.
    """

    time: float
    codes: np.ndarray
    xy: np.ndarray
    heading: np.ndarray
    ego: tuple[float, float, float, float] | None


@dataclass(frozen=True)
class Building:
    """A building footprint (K, 2) metres, world frame, extruded to ``height`` metres."""

    id: str
    height: float
    shape: np.ndarray


class Backend(Protocol):
    """One running simulation that steps at the frame rate."""

    agents: list[AgentInfo]

    def start(self) -> None: ...

    def step(self) -> None: ...

    def read_state(self) -> FrameState: ...

    def close(self) -> None: ...
