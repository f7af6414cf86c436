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
class FrameBatch:
    """``T`` consecutive frames of agent states, flattened to ``M`` rows.

    Row ``m`` is agent ``ids[agent[m]]`` at frame ``frame[m]``. ``xy`` (M, 2) metres are the
    points the simulator reports (see :attr:`AgentInfo.offset`), world frame; ``heading``
    (M,) radians from +x, counter-clockwise. ``ego`` (T, 4) is the camera-carrying vehicle's
    footprint centre and heading (x, y, z, heading), NaN where there is none.
    """

    time: np.ndarray
    frame: np.ndarray
    agent: np.ndarray
    ids: list[str]
    xy: np.ndarray
    heading: np.ndarray
    ego: np.ndarray

    @property
    def n_frames(self) -> int:
        return len(self.time)


@dataclass(frozen=True)
class Building:
    """A building footprint (K, 2) metres, world frame, extruded to ``height`` metres."""

    id: str
    height: float
    shape: np.ndarray


class Backend(Protocol):
    """One running simulation that steps at the frame rate.

    A backend with several cameras in one simulation (SUMO's, ``traffic.egos_per_sim``)
    also has ``record_egos(n_frames) -> list[FrameBatch]``, one batch per camera from the
    same steps; its ``record`` is the first camera's batch.
    """

    def start(self) -> None: ...

    def step(self) -> None: ...

    def record(self, n_frames: int) -> FrameBatch:
        """Step ``n_frames`` times and return every agent's state after each step."""

    def agent_info(self, agent_id: str) -> AgentInfo: ...

    def close(self) -> None: ...
