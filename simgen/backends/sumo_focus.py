"""Traffic where the camera looks: pedestrians on the sidewalks ahead, cars ahead of the ego.

Traffic drawn uniformly over a network puts most agents where no camera looks, and SUMO's
pedestrians cost most of a step wherever they walk. :class:`Focus` keeps the agents a scene
needs near the camera instead, the way a busy street has them, and removes its own agents
once they are far behind:

* **pedestrians**: it keeps ``pedestrians`` persons it inserted within ``reach`` metres of
  the focus point (the ego camera, or a fixed camera's junction). New ones start on the
  sidewalk of an edge the camera is about to see (for the ego: ``ahead`` metres along its
  route, on either side of the road; for a junction: any edge that ends or starts there),
  facing a random way, and walk to a random destination on the network's sidewalks and
  crossings (routed by SUMO, so they wait at lights and cross where crossings are);
* **escorts** (ego only): it keeps ``escorts`` cars driving ahead of the ego on its route,
  one per driving lane where there are several, capped near the ego's speed; the ego's
  car-following keeps it behind them. When the ego gets a new destination they get it too,
  so they share its way for a while (:data:`ESCORT_LIFE`) as traffic ahead on the same
  road does; in the kerb lane an escort is a cyclist as often as ``bicycle_share`` says.

With several cameras in one simulation (``traffic.egos_per_sim``) each has its own
:class:`Focus`; they share the id counter, and an agent one of them would remove while it is
near another camera is handed to that camera's focus instead.

Every insertion uses the simulation's own generator, so the same seed gives the same
traffic. Ids follow the trip file's pattern (``ped``/``car`` + digits) from
:data:`FIRST_ID` on, so the backend types them like any other agent.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import numpy as np

from simgen.backends.sumo_map import read_net

FIRST_ID = 10_000_000  # focus agents' numbers start here (trip-file ids stay below)
# Own agents more than BEHIND m behind the ego camera (which never looks back), or farther
# than its reach + GONE m from the focus point, are removed from the simulation.
BEHIND = 25.0
GONE = 20.0
ESCORT_LIFE = (30.0, 90.0)  # s an escort shares the ego's way at most (uniform)


@dataclass(frozen=True)
class Street:
    """The network facts the focus needs: normal edges' lengths, their reverse edges, the
    lanes cars drive on, the sidewalks, and each junction's edges."""

    length: dict[str, float]
    reverse: dict[str, str]
    drive_lanes: dict[str, list[int]]
    walkable: frozenset[str]
    near_junction: dict[str, list[str]]
    junction_xy: dict[str, tuple[float, float]]
    to_node: dict[str, str]
    heading: dict[str, float]  # rad, direction from the edge's start junction to its end

    @classmethod
    @lru_cache(maxsize=4)
    def of(cls, net_file: str) -> Street:
        net = read_net(str(net_file))
        edges = [e for e in net.getEdges(withInternal=False) if e.getFunction() == ""]
        by_nodes = {(e.getFromNode().getID(), e.getToNode().getID()): e.getID() for e in edges}
        near: dict[str, list[str]] = {}
        for e in sorted(edges, key=lambda e: e.getID()):
            for node in (e.getFromNode().getID(), e.getToNode().getID()):
                near.setdefault(node, []).append(e.getID())
        return cls(
            length={e.getID(): e.getLength() for e in edges},
            reverse={
                e.getID(): by_nodes[(e.getToNode().getID(), e.getFromNode().getID())]
                for e in edges
                if (e.getToNode().getID(), e.getFromNode().getID()) in by_nodes
            },
            drive_lanes={
                e.getID(): [ln.getIndex() for ln in e.getLanes() if ln.allows("passenger")]
                for e in edges
            },
            walkable=frozenset(
                e.getID() for e in edges if any(ln.allows("pedestrian") for ln in e.getLanes())
            ),
            near_junction=near,
            junction_xy={n.getID(): tuple(n.getCoord()[:2]) for n in net.getNodes()},
            to_node={e.getID(): e.getToNode().getID() for e in edges},
            heading={e.getID(): _heading(e) for e in edges},
        )

    def turns(self, route: list[str] | tuple[str, ...]) -> int:
        """How many times a route changes direction by more than 30 degrees."""
        h = np.array([self.heading[e] for e in route if e in self.heading])
        d = np.abs((np.diff(h) + np.pi) % (2 * np.pi) - np.pi)
        return int((d > np.radians(30)).sum())


def _heading(edge) -> float:
    (x0, y0), (x1, y1) = edge.getFromNode().getCoord()[:2], edge.getToNode().getCoord()[:2]
    return float(np.arctan2(y1 - y0, x1 - x0))


class Focus:
    """Inserts and retires the agents that keep the camera's view busy (see the module doc).

    Args:
        ls: the running libsumo module; rng: the simulation's generator.
        street: the network (:meth:`Street.of`); destinations, car_destinations: edges
            persons may walk to and released escorts may drive to.
        pedestrians: persons kept within ``reach`` m of the focus point; escorts: cars kept
            ahead of the ego; ahead: (min, max) metres ahead of the ego where persons and
            escorts start; escort_speed: the escorts' speed cap, m/s; side_share: the share
            of new persons that start in the streets at the ego's next junction;
            bicycle_share: the share of kerb-lane escorts that are cyclists.
        ego: the ego's vehicle id, or None for a fixed camera looking at ``junction``.
        walker: the ego is a walking robot (a person) whose panorama sees all around: the
            persons count wherever they are within ``reach`` and start on its sidewalk
            ``ahead`` metres before or behind it, on the sidewalk across, or (``side_share``)
            at the nearest junction; it has no escorts.
        numbers: the counter of new agents' numbers, shared by the foci of one simulation
            (several cameras, ``traffic.egos_per_sim``) so that their ids never collide;
            its own from :data:`FIRST_ID` + 1 if None.
        hand_over: with several cameras, ``hand_over(agent, domain, xy)`` gives an own
            agent this focus would remove (``domain``: ``ls.person`` or ``ls.vehicle``; ``xy``
            (2,) m where it is) to the focus of another camera within ``reach`` of it, and
            says whether one took it: it stays in the simulation instead of vanishing in
            that camera's view. None for one camera.
        alive: ``{"person": f, "vehicle": f}``, ``f(fresh)`` the ID set, read once a step.
    """

    def __init__(
        self,
        ls,
        rng: np.random.Generator,
        street: Street,
        destinations: list[str],
        car_destinations: list[str],
        *,
        pedestrians: int,
        escorts: int,
        reach: float,
        ahead: tuple[float, float],
        escort_speed: float,
        side_share: float = 0.0,
        bicycle_share: float = 0.0,
        ego: str | None = None,
        junction: str | None = None,
        walker: bool = False,
        numbers: Iterator[int] | None = None,
        hand_over: Callable[[str, Any, np.ndarray], bool] | None = None,
        alive: dict[str, Callable[..., set[str]]] | None = None,
    ):
        self.ls, self.rng, self.street = ls, rng, street
        self.destinations, self.car_destinations = destinations, car_destinations
        self.n_peds, self.n_escorts, self.reach = pedestrians, escorts, reach
        self.ahead, self.escort_speed, self.side_share = ahead, escort_speed, side_share
        self.bicycle_share = bicycle_share
        self.ego, self.junction, self.walker = ego, junction, walker
        self._nodes = sorted(street.junction_xy)
        self._node_xy = np.array([street.junction_xy[n] for n in self._nodes]).reshape(-1, 2)
        self.persons: list[str] = []  # own persons alive
        self.cars: list[str] = []  # own cars alive
        self._escorting: set[str] = set()  # the cars that follow the ego's route
        self._escort_until: dict[str, float] = {}  # simulation time an escort leaves at
        self._numbers = itertools.count(FIRST_ID + 1) if numbers is None else numbers
        self.hand_over = hand_over
        # by domain: its ID set (``alive``'s, or read at each call) and raw position getter
        raw = getattr(ls, "_libsumo", None)
        self._domains: dict[int, tuple[Callable[..., set[str]], Callable]] = {}
        for name in ("person", "vehicle"):
            domain = getattr(ls, name)
            ids = getattr(raw, f"{name}_getIDList", None) or domain.getIDList
            live = (alive or {}).get(name) or (lambda fresh=False, ids=ids: set(ids()))
            position = getattr(raw, f"{name}_getPosition", None) or domain.getPosition
            self._domains[id(domain)] = (live, position)
        self._stepped_at: float | None = None  # the simulation time of the last step()

    # -- where the camera is -----------------------------------------------------------
    def _anchor(self) -> tuple[np.ndarray, np.ndarray | None] | None:
        """The focus point (2,) m and, for the ego, its heading unit vector; None if the
        ego is not on the road right now."""
        if self.ego is None:
            return np.asarray(self.street.junction_xy[self.junction]), None
        if self.walker:
            try:
                return np.asarray(self.ls.person.getPosition(self.ego)), None
            except self.ls.TraCIException:
                return None
        try:
            x, y = self.ls.vehicle.getPosition(self.ego)
            angle = np.radians(90.0 - self.ls.vehicle.getAngle(self.ego))
        except self.ls.TraCIException:
            return None
        return np.array([x, y]), np.array([np.cos(angle), np.sin(angle)])

    def _route_ahead(self, distance: float) -> tuple[str, float, int] | None:
        """(edge, position on it, route index) ``distance`` m ahead of the ego on its route."""
        v = self.ls.vehicle
        road = v.getRoadID(self.ego)
        if road.startswith(":") or road not in self.street.length:
            return None  # on a junction: try again at the next check
        route, k = v.getRoute(self.ego), v.getRouteIndex(self.ego)
        pos = v.getLanePosition(self.ego) + distance
        while k < len(route):
            length = self.street.length.get(route[k], 0.0)
            if pos < length - 1.0:
                return route[k], pos, k
            pos -= length
            k += 1
        return None

    def _ids(self, prefix: str) -> str:
        return f"{prefix}{next(self._numbers)}"

    # -- the control step ----------------------------------------------------------------
    def step(self) -> None:
        """Retire own agents that left or fell far behind, then insert up to the targets."""
        now = self.ls.simulation.getTime()
        fresh, self._stepped_at = now == self._stepped_at, now  # a second call this step
        anchor = self._anchor()
        if anchor is None:
            return
        point, heading = anchor
        pending = set(self.ls.simulation.getPendingVehicles())
        for c in [c for c in self.cars if c in pending]:  # no room where it was to start
            self.ls.vehicle.remove(c)
        self.cars = [c for c in self.cars if c not in pending]
        self.persons, n_persons = self._keep(self.persons, self.ls.person, point, heading, fresh)
        self.cars = self._keep(self.cars, self.ls.vehicle, point, heading, fresh)[0]
        self._escorting &= set(self.cars)
        for c in sorted(self._escorting):  # after a while an escort goes its own way
            if now >= self._escort_until[c]:
                self._escorting.discard(c)
                self._release(c)
        for _ in range(self.n_peds - n_persons):
            self._add_person()
        if self.ego is not None:
            for _ in range(self.n_escorts - len(self._escorting)):
                self._add_escort()

    def _keep(
        self, ids: list[str], domain, point, heading, fresh: bool = False
    ) -> tuple[list[str], int]:
        """Own agents still alive (``fresh``: by the ID set read anew), and how many of
        them count towards the target.

        An agent counts while it is within ``reach`` of the focus point and (for the ego)
        not behind it. One that stops counting keeps going its own way (an escort leaves the
        ego's route); one far behind or far away is removed from the simulation (see
        :data:`BEHIND`), since no camera of this run sees it again."""
        live, position = self._domains[id(domain)]
        alive = live(fresh)
        mine = [a for a in ids if a in alive]
        if not mine:
            return [], 0
        # Every own agent's position at once (they do not change within a step), in plain
        # floats: a focus owns tens of agents, for which numpy's per-call cost exceeds the
        # arithmetic (the same IEEE operations; np.hypot is libm's, as before).
        xy = [position(a) for a in mine]
        px, py = float(point[0]), float(point[1])
        dx, dy = [x - px for x, _ in xy], [y - py for _, y in xy]
        dist = np.hypot(dx, dy).tolist()
        if heading is None:
            along = [np.inf] * len(mine)
        else:
            hx, hy = float(heading[0]), float(heading[1])
            along = [a * hx + b * hy for a, b in zip(dx, dy, strict=True)]
        far, near = self.reach + GONE, self.reach
        gone = [a < -BEHIND or d > far for a, d in zip(along, dist, strict=True)]
        counts = [d <= near and a >= 0.0 for a, d in zip(along, dist, strict=True)]
        owned, counted = [], 0
        cars = domain is self.ls.vehicle
        for i, a in enumerate(mine):
            if gone[i]:
                if self.hand_over is None or not self.hand_over(a, domain, xy[i]):
                    domain.remove(a)
                elif a in self._escorting:  # another camera's now: it leaves this ego's way
                    self._escorting.discard(a)
                    self._release(a)
                continue
            owned.append(a)
            if counts[i]:
                counted += 1
            elif cars and a in self._escorting:
                self._escorting.discard(a)
                self._release(a)
        return owned, counted

    def _release(self, car: str) -> None:
        """An escort that fell out of the view leaves the ego's way for a random one."""
        dest = self.car_destinations[int(self.rng.integers(len(self.car_destinations)))]
        try:
            self.ls.vehicle.changeTarget(car, dest)
        except self.ls.TraCIException:
            pass

    def _start_point(self) -> tuple[str, float] | None:
        """An edge with a sidewalk and a position on it where a new person starts: for a
        fixed camera, any edge at its junction; for the ego, the sidewalk on either side of
        its route ahead or, with probability ``side_share``, a street at the junction it
        drives to next (where buildings hide people until the ego turns or they come out)."""
        s = self.street
        if self.ego is None:
            return self._somewhere_at(self.junction)
        if self.walker:
            return self._near_walker()
        spot = self._route_ahead(float(self.rng.uniform(*self.ahead)))
        if spot is None:
            return None
        edge, pos, k = spot
        if self.rng.random() < self.side_share:
            # the junction ahead, or the one after it (still in front, behind buildings)
            route = self.ls.vehicle.getRoute(self.ego)
            if self.rng.random() < 0.5 and k + 1 < len(route) and route[k + 1] in s.to_node:
                edge = route[k + 1]
            return self._somewhere_at(s.to_node[edge])
        if self.rng.random() < 0.5 and edge in s.reverse:  # the sidewalk across the road
            edge, pos = s.reverse[edge], s.length[edge] - pos
        return edge, pos

    def _near_walker(self) -> tuple[str, float] | None:
        """A start on the robot's sidewalk (either way along it, or across the road), or at
        the junction nearest to it."""
        p = self.ls.person
        road, s = p.getRoadID(self.ego), self.street
        if road not in s.length or self.rng.random() < self.side_share:
            xy = np.asarray(p.getPosition(self.ego))
            near = int(np.argmin(((self._node_xy - xy) ** 2).sum(axis=1)))
            return self._somewhere_at(self._nodes[near])
        pos = p.getLanePosition(self.ego) + self.rng.choice([-1.0, 1.0]) * self.rng.uniform(
            *self.ahead
        )
        pos = float(np.clip(pos, 0.5, max(0.5, s.length[road] - 0.5)))
        if self.rng.random() < 0.5 and road in s.reverse:
            road, pos = s.reverse[road], max(0.5, s.length[road] - pos)
        return road, pos

    def _somewhere_at(self, junction: str) -> tuple[str, float]:
        edges = self.street.near_junction[junction]
        edge = edges[int(self.rng.integers(len(edges)))]
        return edge, float(self.rng.uniform(0.1, 0.9)) * self.street.length[edge]

    def _add_person(self) -> None:
        start = self._start_point()
        if start is None or start[0] not in self.street.walkable:
            return
        edge, pos = start
        dest = self._destination()
        ls = self.ls
        try:
            stages = ls.simulation.findIntermodalRoute(edge, dest, pType="ped", departPos=pos)
        except ls.TraCIException:
            return
        if not stages or not any(st.edges for st in stages):
            return
        pid = self._ids("ped")
        ls.person.add(pid, edge, pos, typeID="ped")
        for st in stages:
            ls.person.appendStage(pid, st)
        self.persons.append(pid)

    def _destination(self) -> str:
        """Where a new person walks: for the ego, half the time the way it drives (an edge
        further along its route, so that it stays in view longer), else anywhere."""
        if self.ego is not None and not self.walker and self.rng.random() < 0.5:
            route = self.ls.vehicle.getRoute(self.ego)
            k = self.ls.vehicle.getRouteIndex(self.ego)
            ahead = [e for e in route[k + 1 : k + 4] if e in self.street.walkable]
            if ahead:
                return ahead[-1]
        return self.destinations[int(self.rng.integers(len(self.destinations)))]

    def _add_escort(self) -> None:
        spot = self._route_ahead(float(self.rng.uniform(*self.ahead)))
        if spot is None or spot[2] != self.ls.vehicle.getRouteIndex(self.ego):
            return  # escorts start on the ego's own edge, not past a junction it may wait at
        edge, pos, k = spot
        lanes = self.street.drive_lanes.get(edge, [])
        if not lanes:
            return
        taken = {self.ls.vehicle.getLaneIndex(c) for c in sorted(self._escorting)}
        free = [ln for ln in lanes if ln not in taken]
        if not free:
            return  # one escort a lane: a second in the same lane would hide behind the first
        lane = free[int(self.rng.integers(len(free)))]
        ls = self.ls
        # In the kerb lane, a cyclist as often as a car: it is slower than the ego, which
        # then follows it, and hides less of the street than a car right ahead.
        kind = "bicycle" if lane == min(lanes) and self.rng.random() < self.bicycle_share else "car"
        vid = self._ids(kind)
        route = ls.vehicle.getRoute(self.ego)[k:]
        ls.route.add(f"r{vid}", list(route))
        ls.vehicle.add(
            vid,
            f"r{vid}",
            typeID=kind,
            departLane=str(lane),
            departPos=f"{pos:.2f}",
            departSpeed="max",
        )
        # A little faster than the ego, so that it keeps its distance instead of being caught up.
        if kind == "car":
            ls.vehicle.setMaxSpeed(vid, self.escort_speed * float(self.rng.uniform(1.0, 1.15)))
        self.cars.append(vid)
        self._escorting.add(vid)
        life = float(self.rng.uniform(*ESCORT_LIFE))
        self._escort_until[vid] = self.ls.simulation.getTime() + life

    def retarget(self, target: str) -> None:
        """The ego has a new destination: its escorts take it too."""
        alive = set(self.ls.vehicle.getIDList())
        for c in sorted(self._escorting):
            if c in alive:
                try:
                    self.ls.vehicle.changeTarget(c, target)
                except self.ls.TraCIException:
                    pass
