"""The roads of the highway-env backend: its four maps, their lanes in our world frame, and
the sidewalks, crossings and buildings laid beside them.

highway-env draws its roads with y pointing down the screen; our world frame has y north,
so every highway-env point ``(x, y)`` is ``(x, -y)`` here and every heading ``h`` is ``-h``
(traffic keeps to the right as on highway-env's screen). Sidewalks are the outermost lanes'
edges offset outward (pieces that fall on another road are dropped); crossings span the
approach arms of the intersection and the roundabout; buildings stand in lots beyond the
sidewalks. ``build_highway_map`` writes them to a map folder (``map.json``) as the SUMO
backend's ``build_map`` does, with a geo origin.
"""

from __future__ import annotations

import json
import shutil
import tempfile
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from simgen.backends.base import Building
from simgen.backends.sumo_map import proj_string
from simgen.errors import SimgenError

# map -> highway-env id, config overrides, ego target speed (m/s), approach lanes crossed
MAPS: dict[str, dict[str, Any]] = {
    "highway": {"id": "highway-fast-v0", "config": {"lanes_count": 3, "vehicles_count": 20},
                "ego_speed": 25.0, "crossings": ()},
    "merge": {"id": "merge-v0", "config": {}, "ego_speed": 8.0, "crossings": ()},
    "roundabout": {"id": "roundabout-v0", "config": {"neighbour_vehicles_connected_lanes": True},
                   "ego_speed": 6.0,
                   "crossings": (("ser", "ses"), ("eer", "ees"), ("ner", "nes"), ("wer", "wes"))},
    "intersection": {"id": "intersection-v0",
                     "config": {"initial_vehicle_count": 10, "neighbour_vehicles_connected_lanes": True},
                     "ego_speed": 4.5,
                     "crossings": (("o0", "ir0"), ("o1", "ir1"), ("o2", "ir2"), ("o3", "ir3"))},
}  # fmt: skip
EXTENSION = "~x"  # suffix of the nodes of the lanes added past each dead end
EXTENSION_LENGTH = 400.0  # m: the roads go on past the map's edge, straight
MAX_EXTENT = 2500.0  # m from the origin: geometry beyond is not laid (highway is 10 km long)
KERB = 0.5  # m between a lane's edge and its sidewalk
SIDEWALK_WIDTH = 2.0  # m
CROSSING_WIDTH = 3.0  # m
CROSSING_BACK = 3.0  # m before the end of an approach lane
MIN_PIECE = 6.0  # m: shorter sidewalk pieces (between two roads) are dropped
BUILDING_DEPTH = (10.0, 18.0)  # m, drawn per building


def flip(xy: np.ndarray) -> np.ndarray:
    """highway-env points (..., 2) -> world points (..., 2) (and back: it is its own inverse)."""
    out = np.array(xy, dtype=np.float64)
    out[..., 1] *= -1.0
    return out


def make_env(kind: str, fps: float):
    """The (not reset) highway-env environment of map ``kind``, simulating at ``fps`` Hz with
    one simulation step per policy step."""
    if kind not in MAPS:
        raise SimgenError(f"unknown highway map {kind!r}; use one of: {', '.join(MAPS)}")
    try:
        import gymnasium as gym
        import highway_env  # noqa: F401  (registers its ids)
    except ImportError as exc:
        raise SimgenError(
            f"the highway backend needs highway-env and gymnasium ({exc.name} is missing); "
            "install them with pip install -e ."
        ) from None
    freq = int(round(fps))
    if abs(freq - fps) > 1e-9:
        raise SimgenError(f"the highway backend needs a whole-number --fps, got {fps}")
    config = {"simulation_frequency": freq, "policy_frequency": freq, **MAPS[kind]["config"]}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        env = gym.make(MAPS[kind]["id"], config=config)
    return env.unwrapped


def extend_dead_ends(network) -> list[str]:
    """Add a straight lane of :data:`EXTENSION_LENGTH` past every lane that leads nowhere
    (no lane leaves its end node in about its direction), so that vehicles drive on instead
    of turning back along the road's other side; returns the dead-end nodes (the exits)."""
    from highway_env.road.lane import LineType, StraightLane

    exits = []
    for (_, b, _), lane in _lanes(network):
        h = lane.heading_at(lane.length)
        nxt = [ln for ls in network.graph.get(b, {}).values() for ln in ls]
        if b.endswith(EXTENSION) or any(np.cos(ln.heading_at(0) - h) > 0 for ln in nxt):
            continue
        end = lane.position(lane.length, 0)
        far = end + EXTENSION_LENGTH * np.array([np.cos(h), np.sin(h)])
        line = [LineType.NONE, LineType.NONE]
        ext = StraightLane(end, far, width=lane.width_at(0), line_types=line)
        network.add_lane(b, b + EXTENSION, ext)
        if b not in exits:
            exits.append(b)
    return exits


def entry_lanes(network) -> list[tuple[str, str, int]]:
    """Lanes where traffic enters the map: no lane ends at their start node in about their
    direction."""
    out = []
    for (a, b, i), lane in _lanes(network):
        h = lane.heading_at(0)
        into = [
            ln for tos in network.graph.values() for to, ls in tos.items() if to == a for ln in ls
        ]
        if not b.endswith(EXTENSION) and not any(
            np.cos(ln.heading_at(ln.length) - h) > 0 for ln in into
        ):
            out.append((a, b, i))
    return out


def _lanes(network) -> list[tuple[tuple[str, str, int], Any]]:
    return [
        ((a, b, i), lane)
        for a, tos in network.graph.items()
        for b, ls in tos.items()
        for i, lane in enumerate(ls)
    ]


def lane_lines(network) -> list[tuple[np.ndarray, float, tuple[str, str, int]]]:
    """Every lane as (centre line (K, 2) world frame, width m, lane index), sampled every
    metre where it bends and cut at :data:`MAX_EXTENT`."""
    out = []
    for idx, lane in _lanes(network):
        n = 2 if type(lane).__name__ == "StraightLane" else max(2, int(np.ceil(lane.length)) + 1)
        s = np.linspace(0.0, lane.length, n)
        if n == 2 and lane.length > 50:
            s = np.arange(0.0, lane.length + 25.0, 25.0).clip(max=lane.length)
        pts = flip(np.array([lane.position(si, 0) for si in s]))
        keep = np.abs(pts).max(axis=1) <= MAX_EXTENT
        if keep.sum() >= 2:
            out.append((pts[keep], float(lane.width_at(0)), idx))
    return out


def walkways(network, crossing_lanes) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Sidewalk centre lines (each (K, 2)) and crossings (each (2, 2)), world frame."""
    import shapely

    lines = lane_lines(network)
    road = shapely.union_all(
        [shapely.LineString(p).buffer(w / 2, cap_style="flat") for p, w, _ in lines]
    )
    side = KERB + SIDEWALK_WIDTH / 2
    cands = []
    by_edge: dict[tuple[str, str], list[tuple[np.ndarray, float, int]]] = {}
    for p, w, (a, b, i) in lines:
        by_edge.setdefault((a, b), []).append((p, w, i))
    for edge in by_edge.values():
        edge.sort(key=lambda e: e[2])
        for (p, w, _), sign in ((edge[0], 1.0), (edge[-1], -1.0)):
            cands.append(_offset(p, sign * (w / 2 + side)))
    clear = road.buffer(side - 0.05)
    pieces = shapely.difference([shapely.LineString(c) for c in cands], clear)
    walk = shapely.line_merge(shapely.union_all(pieces))
    sidewalks = [
        np.asarray(g.coords)
        for g in getattr(walk, "geoms", [walk])
        if not g.is_empty and g.length >= MIN_PIECE
    ]
    crossings = []
    if sidewalks and crossing_lanes:
        walk = shapely.MultiLineString([shapely.LineString(s) for s in sidewalks])
        for a, b in crossing_lanes:
            lane = network.get_lane((a, b, 0))
            c = flip(lane.position(lane.length - CROSSING_BACK, 0))
            h = -lane.heading_at(lane.length - CROSSING_BACK)
            n = np.array([-np.sin(h), np.cos(h)])  # left of the lane
            ends = []
            for sign in (1.0, -1.0):
                ray = shapely.LineString([c, c + sign * 30.0 * n])
                hit = ray.intersection(walk)
                if hit.is_empty:
                    break
                pts = np.array([[q.x, q.y] for q in getattr(hit, "geoms", [hit])])
                ends.append(pts[np.argmin(np.linalg.norm(pts - c, axis=1))])
            if len(ends) == 2:
                crossings.append(np.array(ends))
    return sidewalks, crossings


def _offset(p: np.ndarray, d: float) -> np.ndarray:
    """Polyline ``p`` moved ``d`` metres to its left (right for d < 0)."""
    t = np.gradient(p, axis=0)
    t /= np.linalg.norm(t, axis=1, keepdims=True) + 1e-12
    return p + d * np.stack([-t[:, 1], t[:, 0]], axis=1)


def walk_area(sidewalks: list[np.ndarray], crossings: list[np.ndarray]):
    """The walkable area (a shapely geometry): sidewalks and crossings at their widths."""
    import shapely

    parts = [shapely.LineString(s).buffer(SIDEWALK_WIDTH / 2) for s in sidewalks]
    parts += [shapely.LineString(c).buffer(CROSSING_WIDTH / 2, cap_style="flat") for c in crossings]
    return shapely.union_all(parts)


def make_buildings(
    network,
    sidewalks: list[np.ndarray],
    seed: int,
    *,
    enabled: bool,
    setback: float,
    lot: float,
    gap: float,
    min_height: float,
    max_height: float,
) -> list[Building]:
    """Lots of ``lot`` m along the outer side of each sidewalk, ``setback`` m beyond it, with
    ``gap`` m between them, dropped where they would touch a road or sidewalk (see
    :class:`simgen.config.BuildingConfig`)."""
    if not enabled:
        return []
    import shapely

    rng = np.random.default_rng([seed, 0xB1D])
    lines = lane_lines(network)
    road = shapely.union_all([shapely.LineString(p).buffer(w / 2) for p, w, _ in lines])
    free_of = shapely.union_all(
        [
            road.buffer(setback),
            *(shapely.LineString(s).buffer(SIDEWALK_WIDTH / 2 + setback) for s in sidewalks),
        ]
    )
    out: list[Building] = []
    placed = []
    for s in sidewalks:
        line = shapely.LineString(s)
        for d0 in np.arange(0.0, line.length - lot, lot + gap):
            a = np.asarray(line.interpolate(d0).coords[0])
            b = np.asarray(line.interpolate(d0 + lot).coords[0])
            t = (b - a) / (np.linalg.norm(b - a) + 1e-12)
            n = np.array([-t[1], t[0]])
            depth = float(rng.uniform(*BUILDING_DEPTH))
            height = float(rng.uniform(min_height, max_height))
            for sign in (1.0, -1.0):  # the side away from the road is the one that fits
                near = SIDEWALK_WIDTH / 2 + setback + 0.1
                q = [a + sign * near * n, b + sign * near * n]
                poly = shapely.Polygon([*q, q[1] + sign * depth * n, q[0] + sign * depth * n])
                poly = shapely.Polygon(poly.exterior.coords) if poly.is_valid else poly.buffer(0)
                if poly.intersects(free_of) or any(poly.intersects(o) for o in placed):
                    continue
                placed.append(poly)
                coords = np.asarray(poly.exterior.coords)[:-1]
                out.append(Building(id=f"b{len(out)}", height=height, shape=coords))
    return out


def build_highway_map(
    out_dir: Path, seed: int, *, kind: str, lat0: float, lon0: float, buildings: dict[str, Any]
) -> Path:
    """Write map ``kind``'s folder (``map.json``: name, projection, buildings, sidewalks and
    crossings) into ``out_dir`` atomically and return it; kept if already there."""
    out_dir = Path(out_dir)
    if (out_dir / "map.json").exists():
        return out_dir
    env = make_env(kind, 10.0)
    env.reset(seed=seed)
    net = env.road.network
    extend_dead_ends(net)
    sidewalks, crossings = walkways(net, MAPS[kind]["crossings"])
    blds = make_buildings(net, sidewalks, seed, **buildings)
    meta = {
        "name": f"highway-{kind}",
        "proj": proj_string(lat0, lon0),
        "lat0": lat0,
        "lon0": lon0,
        "buildings": [
            {"id": b.id, "height": round(b.height, 3), "shape": np.round(b.shape, 3).tolist()}
            for b in blds
        ],
        "sidewalks": [np.round(s, 3).tolist() for s in sidewalks],
        "crossings": [np.round(c, 3).tolist() for c in crossings],
    }
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=".tmp-map-", dir=out_dir.parent))
    try:
        (tmp / "map.json").write_text(json.dumps(meta))
        if out_dir.exists():
            shutil.rmtree(out_dir)
        tmp.rename(out_dir)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    return out_dir
