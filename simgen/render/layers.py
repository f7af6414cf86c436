"""The map layers a preview draws: lanes, sidewalks and buildings of a dataset's map."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from simgen.errors import SimgenError


@dataclass
class MapLayers:
    """Ground geometry, world frame metres: lists of (K, 2) polygons and polylines."""

    drive: list[np.ndarray]  # driving lanes and junction areas, filled
    walk: list[np.ndarray]  # sidewalks, crossings, walking areas, filled
    marks: list[np.ndarray]  # centre lines of normal driving lanes
    buildings: list[tuple[np.ndarray, float]]  # footprint (K, 2), height


def load_map(map_dir: Path) -> MapLayers:
    """Read ``net.net.xml`` (sumolib) and ``map.json`` (buildings) into drawable layers."""
    import json
    from xml.sax import SAXException

    import shapely
    import sumolib

    try:
        net = sumolib.net.readNet(
            str(map_dir / "net.net.xml"), withInternal=True, withPedestrianConnections=True
        )
        meta = json.loads((map_dir / "map.json").read_text())
    except (OSError, ValueError, SAXException) as exc:
        raise SimgenError(
            f"the map in {map_dir} cannot be read ({exc}); regenerate the dataset with --overwrite"
        ) from None
    drive, walk, marks = [], [], []  # lists of (K, 2) arrays
    for node in net.getNodes():
        if len(node.getShape()) >= 3:
            drive.append(np.asarray(node.getShape())[:, :2])
    for edge in net.getEdges(withInternal=True):
        fn = edge.getFunction()
        for lane in edge.getLanes():
            shape = np.asarray(lane.getShape())[:, :2]
            walk_only = lane.allows("pedestrian") and not lane.allows("passenger")
            if fn == "walkingarea" or len(shape) < 2:  # a walking area's shape is its outline
                walk.extend([shape] if len(shape) >= 3 else [])
                continue
            poly = shapely.LineString(shape).buffer(lane.getWidth() / 2, cap_style="flat")
            if poly.geom_type != "Polygon" or poly.is_empty:
                continue
            layer = walk if walk_only or fn == "crossing" else drive
            layer.append(np.asarray(poly.exterior.coords))
            if fn == "" and not walk_only:
                marks.append(shape)
    buildings = [
        (np.asarray(b["shape"], dtype=float), float(b["height"])) for b in meta.get("buildings", [])
    ]
    return MapLayers(drive, walk, marks, buildings)
