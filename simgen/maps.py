"""A dataset's map folder as simgen reads it: ``map.json`` (name, projection, buildings).

The SUMO backend writes the folder (:func:`simgen.backends.sumo_map.build_map`); everything
else reads it through here. The folder's path is in the manifest (``map_dir``).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from simgen.backends.base import Building
from simgen.errors import SimgenError
from simgen.visibility import BuildingIndex


@dataclass(frozen=True)
class MapInfo:
    """A map's name, its projection (a PROJ string) and the geo origin of (0, 0), degrees."""

    name: str
    proj: str
    lat0: float
    lon0: float


def _meta(map_dir: Path) -> dict[str, Any]:
    path = Path(map_dir) / "map.json"
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise SimgenError(
            f"the map folder {map_dir} is missing or incomplete (no map.json); regenerate the dataset"
        ) from None
    except (json.JSONDecodeError, UnicodeDecodeError):
        raise SimgenError(f"{path} is corrupt; delete {map_dir} and rerun the generator") from None


def load_map_info(map_dir: Path) -> MapInfo:
    meta = _meta(map_dir)
    return MapInfo(meta["name"], meta["proj"], meta["lat0"], meta["lon0"])


def open_map(map_dir: Path) -> tuple[MapInfo, BuildingIndex]:
    """A map folder's info and building index, as the scene builder needs them."""
    return load_map_info(map_dir), BuildingIndex(load_buildings(map_dir))


def load_buildings(map_dir: Path) -> list[Building]:
    """The map's building footprints (world frame, metres)."""
    return [
        Building(b["id"], float(b["height"]), np.asarray(b["shape"], dtype=np.float64))
        for b in _meta(map_dir)["buildings"]
    ]
