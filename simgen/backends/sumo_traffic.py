"""The traffic of a SUMO simulation: agent types and sizes, and the trip file.

Vehicles and persons depart as Poisson processes over the whole network, from and to random
edges that allow their class (drawn from the chunk's generator, so the same seed gives the
same trips); SUMO routes each trip when it departs.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from simgen.backends.sumo_map import read_net

# vType id -> (agent type, SUMO vClass, length, width, height, max speed m/s)
VTYPES = {
    "car": ("vehicle", "passenger", 4.6, 1.8, 1.5, 16.0),
    "truck": ("truck", "truck", 8.0, 2.4, 3.4, 13.0),
    "bus": ("bus", "bus", 12.0, 2.5, 3.2, 12.0),
    "bicycle": ("bicycle", "bicycle", 1.7, 0.6, 1.7, 5.5),
}
PED = ("pedestrian", 0.3, 0.5, 1.72)  # type, length, width, height (m)
EGO_SIZE = (4.6, 1.8, 1.5)  # m, the camera car: length, width, height
EGO_MAX_SPEED = 13.9  # m/s (50 km/h)
LANE_CHANGE_S = 2.0  # s a lane change takes

# How SUMO moves the traffic (besides the network, trips, step length, seed and log).
TRAFFIC_OPTIONS = (
    "--no-step-log",
    "true",
    "--no-warnings",
    "true",
    "--ignore-route-errors",
    "true",
    "--time-to-teleport",
    "90",
    "--pedestrian.striping.jamtime",
    "60",
    "--collision.action",
    "warn",
    "--collision.check-junctions",
    "false",
    # Lane changes take LANE_CHANGE_S instead of one step: no 3 m sideways jumps
    # of an agent, or of the camera, between two frames.
    "--lanechange.duration",
    f"{LANE_CHANGE_S}",
    # Persons in junction walking areas follow paths drawn with 20 points (not 4),
    # in stripes 1 m wide (not 0.64): with the defaults they switch paths and stripes
    # by up to 3 m in one step; with these, 20x fewer steps exceed 3 m/s.
    "--pedestrian.striping.walkingarea-detail",
    "20",
    "--pedestrian.striping.stripe-width",
    "1.0",
)


def _vtypes_xml() -> str:
    rows = []
    for vid, (_, vclass, length, width, height, vmax) in VTYPES.items():
        rows.append(
            f'<vType id="{vid}" vClass="{vclass}" length="{length}" width="{width}" '
            f'height="{height}" maxSpeed="{vmax}" speedDev="0.1"/>'
        )
    rows.append(
        f'<vType id="ped" vClass="pedestrian" length="{PED[1]}" width="{PED[2]}" height="{PED[3]}"/>'
    )
    length, width, height = EGO_SIZE
    rows.append(
        f'<vType id="egotype" vClass="passenger" length="{length}" width="{width}" '
        f'height="{height}" maxSpeed="{EGO_MAX_SPEED}"/>'
    )
    return "\n".join(rows)


def class_edges(net_file: Path) -> dict[str, list[str]]:
    """Normal edges usable by each class, sorted by id (for reproducible draws); parsed
    once per network file and process."""
    path = Path(net_file).resolve()
    key = (str(path), path.stat().st_mtime_ns if path.exists() else 0)
    if key not in _EDGE_CACHE:
        _EDGE_CACHE.clear()
        _EDGE_CACHE[key] = _parse_class_edges(path)
    return {cls: list(edges) for cls, edges in _EDGE_CACHE[key].items()}


_EDGE_CACHE: dict[tuple[str, int], dict[str, list[str]]] = {}


def _parse_class_edges(net_file: Path) -> dict[str, list[str]]:
    net = read_net(str(net_file))
    out: dict[str, list[str]] = {
        c: [] for c in ("passenger", "truck", "bus", "bicycle", "pedestrian")
    }
    for edge in sorted(net.getEdges(withInternal=False), key=lambda e: e.getID()):
        if edge.getFunction() != "":
            continue
        for cls in out:
            if any(lane.allows(cls) for lane in edge.getLanes()):
                out[cls].append(edge.getID())
    return out


def write_trips(
    path: Path,
    net_file: Path,
    duration: float,
    rng: np.random.Generator,
    *,
    vehicle_rate: float,
    pedestrian_rate: float,
    shares: dict[str, float],
) -> None:
    """Poisson vehicle and person departures over ``duration`` seconds into a route file.

    ``vehicle_rate`` and ``pedestrian_rate`` are departures per second over the network;
    ``shares`` maps ``truck``, ``bus``, ``bicycle`` to their fraction of the vehicles (cars
    are the rest).
    """
    edges = class_edges(net_file)
    rows = ["<routes>", _vtypes_xml()]
    shares = {k: float(shares.get(k, 0.0)) for k in ("truck", "bus", "bicycle")}
    shares["car"] = 1.0 - sum(shares.values())
    kinds = list(shares)
    probs = np.array([shares[k] for k in kinds])
    events = []
    for who, rate in (("veh", vehicle_rate), ("ped", pedestrian_rate)):
        if rate <= 0:
            continue
        n = rng.poisson(rate * duration)
        for t in np.sort(rng.uniform(0.0, duration, n)):
            events.append((float(t), who))
    events.sort()
    for k, (t, who) in enumerate(events):
        if who == "veh":
            kind = kinds[int(rng.choice(len(kinds), p=probs))]
            pool = edges[VTYPES[kind][1]]
            if len(pool) < 2:
                continue
            a, b = rng.choice(len(pool), 2, replace=False)
            rows.append(
                f'<trip id="{kind}{k}" type="{kind}" depart="{t:.2f}" from="{pool[a]}" to="{pool[b]}" '
                'departLane="best" departSpeed="max"/>'
            )
        else:
            pool = edges["pedestrian"]
            if len(pool) < 2:
                continue
            a, b = rng.choice(len(pool), 2, replace=False)
            rows.append(
                f'<person id="ped{k}" type="ped" depart="{t:.2f}"><walk from="{pool[a]}" to="{pool[b]}"/></person>'
            )
    rows.append("</routes>")
    Path(path).write_text("\n".join(rows) + "\n")
