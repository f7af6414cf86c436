"""Road networks and buildings for the SUMO backend, made at run time.

``build_map`` runs netgenerate (grid, spider or random network with sidewalks, crossings,
walking areas and traffic lights), gives the network a geo reference with netconvert
(transverse Mercator at the configured origin, so every position has a lat/lon), then cuts
the blocks between roads into building lots. Files written to ``MAP_DIR``:

* ``net.net.xml``      - the SUMO network,
* ``buildings.poly.xml`` - the buildings as SUMO polygons (netedit and sumo-gui show them),
* ``map.json``         - buildings (id, height, footprint) and the projection string.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import tempfile
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np

from simgen.backends.base import Building
from simgen.errors import SimgenError


def sumo_home() -> Path:
    """SUMO's home folder from the eclipse-sumo package; sets ``SUMO_HOME`` and ``PROJ_DATA``."""
    try:
        import sumo
    except ImportError:
        raise SimgenError(
            "SUMO is not installed; run `make install` (pip install eclipse-sumo)"
        ) from None
    home = Path(sumo.SUMO_HOME)
    os.environ["SUMO_HOME"] = str(home)
    proj = home / "data" / "proj"
    if proj.is_dir():
        os.environ.setdefault("PROJ_DATA", str(proj))
    return home


def map_name(kind: str, size: int, spacing: float, lanes: int, **_: object) -> str:
    """A short name for a network, e.g. ``grid4x100l2`` (other map options are ignored)."""
    return f"{kind}{size}x{spacing:g}l{lanes}"


def proj_string(lat0: float, lon0: float) -> str:
    """Transverse Mercator centred on the geo origin (degrees) of the world frame's (0, 0)."""
    return (
        f"+proj=tmerc +lat_0={lat0} +lon_0={lon0} +k=1 +x_0=0 +y_0=0 +ellps=WGS84 +units=m +no_defs"
    )


def _run(cmd: list[str], what: str) -> None:
    try:
        out = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    except (OSError, subprocess.TimeoutExpired) as exc:
        raise SimgenError(
            f"{what} could not run ({exc}); reinstall SUMO with `make install`"
        ) from None
    if out.returncode != 0:
        last = (out.stderr.strip().splitlines() or ["no message"])[-1]
        raise SimgenError(f"{what} failed: {last}; check the map options (--map, size, spacing)")


def _netgenerate_args(kind: str, size: int, spacing: float, lanes: int, seed: int) -> list[str]:
    common = [
        "--default.lanenumber",
        str(lanes),
        "--sidewalks.guess",
        "true",
        "--crossings.guess",
        "true",
        "--walkingareas",
        "true",
        "--tls.guess",
        "true",
        "--tls.cycle.time",
        "50",  # s; SUMO's 90 s default leaves an ego waiting at red for whole scenes
        "--no-turnarounds",
        "true",
        "--seed",
        str(seed),
        "--junctions.corner-detail",
        "5",
    ]
    if kind == "grid":
        args = ["--grid", "--grid.number", str(size), "--grid.length", str(spacing)]
    elif kind == "spider":
        args = [
            "--spider",
            "--spider.arm-number",
            str(max(size, 3)),
            "--spider.circle-number",
            "3",
            "--spider.space-radius",
            str(spacing),
            "--spider.omit-center",
            "true",
        ]
    elif kind == "rand":
        args = [
            "--rand",
            "--rand.iterations",
            str(10 * size),
            "--rand.bidi-probability",
            "1",
            "--rand.min-distance",
            str(0.6 * spacing),
            "--rand.max-distance",
            str(1.4 * spacing),
            "--rand.min-angle",
            "60",
            "--rand.grid",
        ]
    else:
        raise SimgenError(f"unknown map {kind!r}; use grid, spider or rand")
    return args + common


def build_map(
    out_dir: Path,
    seed: int,
    *,
    kind: str,
    size: int,
    spacing: float,
    lanes: int,
    lat0: float,
    lon0: float,
    buildings: dict[str, Any],
) -> Path:
    """Make the network and buildings into ``out_dir`` (atomically) and return it.

    ``kind`` (grid | spider | rand), ``size``, ``spacing`` (m), ``lanes`` shape the network
    (see :class:`simgen.config.MapConfig`), ``lat0``/``lon0`` (degrees) its geo origin;
    ``buildings`` holds :func:`make_buildings`' keyword arguments.
    """
    out_dir = Path(out_dir)
    if (out_dir / "map.json").exists():
        return out_dir
    home = sumo_home()
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=".tmp-map-", dir=out_dir.parent))
    try:
        raw = tmp / "raw.net.xml"
        net = tmp / "net.net.xml"
        _run(
            [
                str(home / "bin" / "netgenerate"),
                *_netgenerate_args(kind, size, spacing, lanes, seed),
                "-o",
                str(raw),
            ],
            "netgenerate",
        )
        _run(
            [
                str(home / "bin" / "netconvert"),
                "-s",
                str(raw),
                "--proj",
                proj_string(lat0, lon0),
                "--offset.disable-normalization",
                "true",
                "-o",
                str(net),
            ],
            "netconvert",
        )
        raw.unlink()
        blds = make_buildings(net, seed, **buildings)
        write_polygons(tmp / "buildings.poly.xml", blds)
        meta = {
            "name": map_name(kind, size, spacing, lanes),
            "proj": proj_string(lat0, lon0),
            "lat0": lat0,
            "lon0": lon0,
            "buildings": [
                {"id": b.id, "height": round(b.height, 3), "shape": np.round(b.shape, 3).tolist()}
                for b in blds
            ],
        }
        (tmp / "map.json").write_text(json.dumps(meta))
        if out_dir.exists():
            shutil.rmtree(out_dir)
        tmp.rename(out_dir)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    return out_dir


def road_lanes(net_file: Path) -> list[tuple[np.ndarray, float, bool]]:
    """Every lane (normal and internal) as (shape (K, 2), width, pedestrian-only)."""
    import sumolib

    net = read_net(str(net_file))
    lanes = []
    for edge in net.getEdges(withInternal=True):
        for lane in edge.getLanes():
            walk_only = lane.allows("pedestrian") and not lane.allows("passenger")
            lanes.append((np.asarray(lane.getShape())[:, :2], lane.getWidth(), walk_only))
    del sumolib
    return lanes


@lru_cache(maxsize=4)
def read_net(path: str):
    import sumolib

    if not Path(path).is_file():
        raise SimgenError(
            f"the SUMO network {path} is missing; rerun the generator to rebuild the map"
        )
    try:
        return sumolib.net.readNet(path, withInternal=True, withPedestrianConnections=True)
    except Exception as exc:  # sumolib raises whatever its XML parser raises
        raise SimgenError(
            f"the SUMO network {path} cannot be read ({type(exc).__name__}); "
            "delete its map folder and rerun the generator to rebuild it"
        ) from None


def make_buildings(
    net_file: Path,
    seed: int,
    *,
    enabled: bool,
    setback: float,
    lot: float,
    gap: float,
    min_height: float,
    max_height: float,
) -> list[Building]:
    """Cut the free space between roads into lots and extrude them into buildings.

    Lots of ``lot`` metres with ``gap`` metres between them, ``setback`` metres from the
    nearest lane edge, ``min_height``..``max_height`` metres tall (see
    :class:`simgen.config.BuildingConfig`).
    """
    if not enabled:
        return []
    import shapely

    net = read_net(str(net_file))
    pieces = []
    for edge in net.getEdges(withInternal=False):
        for lane in edge.getLanes():
            line = shapely.LineString(np.asarray(lane.getShape())[:, :2])
            pieces.append(line.buffer(lane.getWidth() / 2 + setback, cap_style="flat"))
    for node in net.getNodes():
        shape = node.getShape()
        if len(shape) >= 3:
            pieces.append(shapely.Polygon(np.asarray(shape)[:, :2]).buffer(setback))
    roads = shapely.union_all(pieces)
    (x0, y0), (x1, y1) = net.getBBoxXY()
    margin = lot + setback
    area = shapely.box(x0 - margin, y0 - margin, x1 + margin, y1 + margin)
    area = area.intersection(roads.buffer(2 * lot))  # no buildings far from any road
    free = area.difference(roads)
    step = lot + gap
    xs = np.arange(x0 - margin, x1 + margin, step)
    ys = np.arange(y0 - margin, y1 + margin, step)
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    cells = shapely.box(gx.ravel(), gy.ravel(), gx.ravel() + lot, gy.ravel() + lot)
    lots = shapely.intersection(cells, free)
    rng = np.random.default_rng([seed, 0xB1D])
    out: list[Building] = []
    for geom in lots:
        for poly in getattr(geom, "geoms", [geom]):
            if poly.geom_type != "Polygon" or poly.area < 0.25 * lot**2:
                continue
            poly = poly.simplify(0.5)
            coords = np.asarray(poly.exterior.coords)[:-1]
            height = float(rng.uniform(min_height, max_height))
            out.append(Building(id=f"b{len(out)}", height=height, shape=coords))
    return out


def write_polygons(path: Path, buildings: list[Building]) -> None:
    lines = ["<additional>"]
    for b in buildings:
        shape = " ".join(f"{x:.2f},{y:.2f}" for x, y in b.shape)
        lines.append(
            f'    <poly id="{b.id}" type="building" color="180,170,160" fill="1" layer="-1" '
            f'shape="{shape}"><param key="height" value="{b.height:.2f}"/></poly>'
        )
    lines.append("</additional>")
    Path(path).write_text("\n".join(lines) + "\n")
