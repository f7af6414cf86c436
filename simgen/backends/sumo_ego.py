"""The camera car: a SUMO vehicle that drives for as long as the simulation lasts.

It starts on a random edge (drawn from the simulation's generator) and gets a new random
destination whenever it nears the end of its route; if it ever leaves the simulation (SUMO
teleports or removes a jammed vehicle) it is inserted again elsewhere. With several egos in
one simulation (``traffic.egos_per_sim``) each is one :class:`CarEgo` with its own id; their
first start edges are distinct, so no two cameras begin on the same street.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import replace
from typing import Any

import numpy as np

from simgen.backends.base import FrameBatch
from simgen.backends.sumo_focus import Street

EGO_TARGET_TRIES = 6  # random destinations compared when the ego needs a new one


def ego_ids(n: int) -> list[str]:
    """The ids of ``n`` egos: ``ego`` (the only one when ``n`` is 1), then ``ego1``, ..."""
    return ["ego"] + [f"ego{k}" for k in range(1, n)]


def camera_points(
    ids: list[str], alive: Callable[[], tuple[str, ...]], position: Callable[[str], tuple]
) -> Callable[[], np.ndarray]:
    """A function of now: the points (n, 2) m of the egos ``ids``, NaN for one not in the
    simulation (``alive``: the ids of their domain now; ``position``: its position getter)."""
    gone = (np.nan, np.nan)

    def points() -> np.ndarray:
        now = set(alive())
        xy = [position(e) if e in now else gone for e in ids]
        return np.array(xy, dtype=np.float64).reshape(-1, 2)

    return points


def once_a_step(read: Callable[[], Any], now: Callable[[], float]) -> Callable[..., Any]:
    """``read()`` at most once a simulation step (``now()``: the simulation time, s), or
    again when called with ``fresh=True``. For what the foci of one step share: the
    cameras' points (no focus moves, adds or removes a camera) and the ID sets of the
    persons and vehicles (a focus adds and removes only its own agents, and hands over
    only live ones, so another focus's work never changes whether one of its agents lives)."""
    cache: list = [None, None]  # the time of the reading, its value

    def cached(fresh: bool = False) -> Any:
        t = now()
        if fresh or cache[1] is None or cache[0] != t:
            cache[0], cache[1] = t, read()
        return cache[1]

    return cached


def hand_over(
    k: int, points: Callable[[], np.ndarray], foci: list, reach: float, persons: Any
) -> Callable[[str, Any, np.ndarray], bool]:
    """Camera ``k``'s hand-over (see :class:`~simgen.backends.sumo_focus.Focus`): an agent
    goes to the focus (of ``foci``, one per camera) of the nearest other camera within
    ``reach`` m of it, if any; ``points()`` gives the cameras' points (K, 2) m, NaN for a
    missing one; ``persons`` is libsumo's person domain (any other is vehicles)."""
    limit = reach * reach

    def take(agent: str, domain: Any, at: np.ndarray) -> bool:
        # The nearest other camera, the first of equals, in plain floats (a handful of
        # cameras: numpy's call overhead would cost more than the arithmetic); a missing
        # camera's NaN distance never wins, as if it were infinite.
        ax, ay = float(at[0]), float(at[1])
        best, j = np.inf, -1
        for m, (px, py) in enumerate(points().tolist()):
            dx, dy = px - ax, py - ay
            d = dx * dx + dy * dy
            if m != k and d < best:
                best, j = d, m
        if j < 0 or not best <= limit:
            return False
        (foci[j].persons if domain is persons else foci[j].cars).append(agent)
        return True

    return take


def ego_view(whole: FrameBatch, code: int | None, back: float, drop: list[int]) -> FrameBatch:
    """One ego's batch from a batch of every agent: the ego's rows (agent code ``code``,
    None if it never appeared) give ``ego`` (T, 4), its footprint centre ``back`` m behind
    the reported point and its heading, and are left out of the rows with those of the
    agent codes in ``drop``."""
    frame, agent, xy, heading = whole.frame, whole.agent, whole.xy, whole.heading
    ego = whole.ego.copy()
    if code is None:
        return replace(whole, ego=ego)
    mine = np.flatnonzero(agent == code)  # the ego's rows: at most one a frame
    if len(mine):
        f, h, at = frame.take(mine), heading.take(mine), xy.take(mine, axis=0)
        ego[f, 0] = at[:, 0] - back * np.cos(h)
        ego[f, 1] = at[:, 1] - back * np.sin(h)
        ego[f, 2] = 0.0
        ego[f, 3] = h
    if drop:
        keep = ~np.isin(agent, drop)
    else:
        keep = np.ones(len(agent), dtype=bool)
        keep[mine] = False
    if not keep.all():
        frame, agent, xy, heading = frame[keep], agent[keep], xy[keep], heading[keep]
    return replace(whole, frame=frame, agent=agent, xy=xy, heading=heading, ego=ego)


class CarEgo:
    """Keeps vehicle ``vid`` (of type ``egotype``) driving at up to ``speed`` m/s.

    Args:
        ls: the running libsumo module; rng: the simulation's generator.
        edges: sorted ids of the normal edges a passenger car may drive on.
        street: the network (for the routes' turns).
        vid: the vehicle id; speed: its speed cap, m/s.
        route_ids: the shared counter of route ids (``egoroute<n>``), unique in the run.
        avoid: start edges not to draw for the first insertion (the other egos' starts).
    """

    def __init__(
        self,
        ls,
        rng: np.random.Generator,
        edges: list[str],
        street: Street,
        vid: str,
        speed: float,
        route_ids: Iterator[int],
        avoid: set[str] | frozenset[str] = frozenset(),
    ):
        self.ls, self.rng, self.edges, self.street = ls, rng, edges, street
        self.vid, self.speed, self.route_ids = vid, speed, route_ids
        self.avoid = frozenset(avoid)
        self.start_edge: str | None = None
        self.route_len = 0
        # called with the last edge of each new route (the ego's escorts take it too)
        self.on_new_route: Callable[[str], None] | None = None

    def add(self) -> None:
        """Insert the car on a random edge with a random destination."""
        ls = self.ls
        start = self.edges[int(self.rng.integers(len(self.edges)))]
        if self.start_edge is None and len(self.avoid) < len(self.edges):
            while start in self.avoid:  # the first start: not where another ego starts
                start = self.edges[int(self.rng.integers(len(self.edges)))]
        if self.start_edge is None:
            self.start_edge = start
        rid = f"egoroute{next(self.route_ids)}"
        ls.route.add(rid, [start])
        ls.vehicle.add(self.vid, rid, typeID="egotype", departLane="best", departSpeed="max")
        ls.vehicle.setMaxSpeed(self.vid, self.speed)
        self.new_target()

    def new_target(self) -> None:
        """A new destination, chosen among a few random ones as the route with the fewest
        turns per edge (then the longest): the car drives down streets the way a car
        crossing town does, instead of turning at every block, which would sweep its
        camera off everyone it was watching."""
        ls, vid = self.ls, self.vid
        best: tuple[float, int] | None = None
        best_target = None
        for _ in range(EGO_TARGET_TRIES):
            target = self.edges[int(self.rng.integers(len(self.edges)))]
            try:
                ls.vehicle.changeTarget(vid, target)
            except ls.TraCIException:
                continue
            route = ls.vehicle.getRoute(vid)
            if len(route) < 3:
                continue
            score = (self.street.turns(route) / len(route), -len(route))
            if best is None or score < best:
                best, best_target = score, target
        if best_target is not None:
            ls.vehicle.changeTarget(vid, best_target)
        route = ls.vehicle.getRoute(vid)
        self.route_len = len(route)
        if self.on_new_route is not None:
            self.on_new_route(route[-1])

    def keep_driving(self, vids: tuple[str, ...], route_index: Callable[[str], int]) -> None:
        """Re-insert the car if it is gone (``vids``: the vehicles in the simulation now);
        give it a new destination as it nears the end of its route."""
        if self.vid not in vids:
            if self.vid not in self.ls.simulation.getPendingVehicles():
                self.add()
            return
        if route_index(self.vid) >= self.route_len - 2:
            self.new_target()
