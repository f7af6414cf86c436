"""The highway-env backend: highway-env's vehicle traffic (IDM and MOBIL) with pedestrians.

Each recorded clip is one highway-env episode: ``reset(seed=)`` with a seed drawn from the
backend's generator, on map highway, merge, roundabout or intersection
(:data:`~simgen.backends.highway_road.MAPS`), simulated at the frame rate (one simulation
step per policy step). The ego is highway-env's controlled vehicle, replaced by an IDM
vehicle that keeps its lane at the map's ego speed and follows the route highway-env planned
for it. Traffic enters at the map's entry lanes as a Poisson process and leaves at its exits
(the roads go on straight past the map's edge, :func:`extend_dead_ends`) or when it is far
from the ego. Walkers (:mod:`~simgen.backends.highway_walkers`) use the sidewalks and crossings
of :func:`~simgen.backends.highway_road.walkways`; one on a crossing is a highway-env obstacle,
so vehicles brake for it. Positions are footprint centres (``offset`` 0), in the world frame
of :func:`~simgen.backends.highway_road.flip`. highway-env is imported only by :meth:`start`.
"""

from __future__ import annotations

import numpy as np

from simgen.backends.base import AgentInfo, FrameBatch
from simgen.backends.highway_road import (
    EXTENSION,
    MAPS,
    entry_lanes,
    extend_dead_ends,
    flip,
    make_env,
    walkways,
)
from simgen.backends.highway_walkers import SocialForce, Walkers, Walkways
from simgen.backends.sumo_traffic import PED, VTYPES
from simgen.errors import SimgenError

CAR_HEIGHT = VTYPES["car"][4]  # m: highway-env's vehicles have no height; SUMO's car's
TRUCK_HEIGHT = VTYPES["truck"][4]  # m, for a vehicle longer than TRUCK_LENGTH
TRUCK_LENGTH = 7.0  # m
SPAWN_REACH = 250.0  # m: an entry lane farther than this from the ego gets no traffic
DROP_BEYOND = 300.0  # m from the ego: vehicles farther away are removed
SPAWN_GAP = 15.0  # m: no vehicle enters closer than this to another
EXIT_AFTER = 150.0  # m driven past a map's exit before a vehicle leaves (the camera sees 60 m)
EGO = "ego"


class HighwayBackend:
    """highway-env traffic on one map, with walkers and an ego, stepped at the frame rate.

    Args:
        kind: highway, merge, roundabout or intersection.
        dt: step length in seconds (one frame); 1/dt must be a whole number of Hz.
        seed: the generator of every episode's seed and of the walkers.
        vehicle_rate: vehicles entering per second at each entry lane near the ego.
        pedestrians: walkers kept near the ego.
        escorts: vehicles placed ahead of the ego at each episode's start, on its lane and
            the next, driving at its speed along its route (as SUMO's escorts: agents the
            camera keeps in sight).
        ego_speed: the ego's target speed in m/s (None: the map's, ``MAPS[kind]``).
    """

    def __init__(
        self,
        kind: str,
        dt: float,
        seed: int,
        *,
        vehicle_rate: float,
        pedestrians: int,
        escorts: int = 0,
        ego_speed: float | None = None,
    ):
        if kind not in MAPS:
            raise SimgenError(f"unknown highway map {kind!r}; use one of: {', '.join(MAPS)}")
        self.kind, self.dt, self.seed = kind, float(dt), int(seed)
        self.vehicle_rate = float(vehicle_rate)
        self.pedestrians = int(pedestrians)
        self.escorts = int(escorts)
        self.ego_speed = MAPS[kind]["ego_speed"] if ego_speed is None else float(ego_speed)
        self.rng = np.random.default_rng([self.seed, 0x4817])
        self.env = None
        self.ego = None
        self.walkers: Walkers | None = None
        self._count = 0
        self._obstacles: dict[str, object] = {}
        self._infos: dict[str, AgentInfo] = {}
        self._codes: dict[str, int] = {}
        self._id_list: list[str] = []
        self._time = 0.0

    # -- lifecycle ---------------------------------------------------------------------
    def start(self) -> None:
        self.env = make_env(self.kind, 1.0 / self.dt)
        self.new_episode()
        net = self.env.road.network
        ways = Walkways(*walkways(net, MAPS[self.kind]["crossings"]))
        self.walkers = Walkers(
            ways, np.random.default_rng([self.seed, 0xFED]), self.pedestrians, SocialForce()
        )
        self.walkers.populate(self.ego_xy())

    def close(self) -> None:
        if self.env is not None:
            self.env.close()
            self.env = None

    def __enter__(self) -> HighwayBackend:
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def new_episode(self) -> None:
        """``reset(seed=)`` highway-env with the next seed, extend its roads past their exits
        and make the ego an IDM vehicle that keeps its lane."""
        from highway_env.vehicle.behavior import IDMVehicle

        env = self.env
        _restore_idm_defaults()
        env.reset(seed=int(self.rng.integers(2**31)))
        net = env.road.network
        self.exits = extend_dead_ends(net)
        self.entries = entry_lanes(net)
        old = env.vehicle
        ego = IDMVehicle.create_from(old)
        ego.enable_lane_change = False
        ego.target_speed = self.ego_speed
        env.road.vehicles[env.road.vehicles.index(old)] = ego
        env.controlled_vehicles[0] = ego
        self.ego = ego
        self._add_escorts()
        self._vehicle_cls = _class(env.config["other_vehicles_type"])
        self._obstacles.clear()
        env.road.objects = [o for o in env.road.objects if not getattr(o, "ost_walker", False)]
        if self.walkers is not None:
            self.walkers.populate(self.ego_xy())

    def _add_escorts(self) -> None:
        """``escorts`` IDM vehicles 18-35 m ahead of the ego (each next one 20 m farther, or
        10, 20 or 30 m more where another vehicle is too close, :func:`_apart`), on its lane
        and the lanes beside it in turn, at its speed, keeping their lanes on its route."""
        from highway_env.vehicle.behavior import IDMVehicle

        road, ego = self.env.road, self.ego
        a, b, i = ego.lane_index
        n = len(road.network.graph[a][b])
        lanes = [j for j in (i, i + 1, i - 1) if 0 <= j < n]
        s0 = ego.lane.local_coordinates(ego.position)[0]
        for k in range(self.escorts):
            j = lanes[k % len(lanes)]
            s = s0 + self.rng.uniform(18.0, 35.0) + 20.0 * (k // len(lanes))
            for _ in range(4):  # the first free spot 10 m apart, on the ego's road only
                v = IDMVehicle.make_on_lane(road, (a, b, j), longitudinal=s, speed=ego.speed)
                free = all(_apart(v, o) for o in road.vehicles)
                if free or s > road.network.get_lane((a, b, j)).length:
                    break
                s += 10.0
            if not free or s > road.network.get_lane((a, b, j)).length:
                continue  # its route is known to go on only from the ego's road
            v.target_speed = self.ego_speed
            v.enable_lane_change = False
            rest = [r[:2] for r in ego.route or []]
            after = rest[rest.index((a, b)) + 1 :] if (a, b) in rest else []
            v.route = [(a, b, j)] + [(f, t, None) for f, t in after]
            road.vehicles.append(v)

    def warm_up(self, seconds: float) -> None:
        """Nothing: each clip is a fresh highway-env episode whose traffic is already flowing
        at reset (highway-env places it), so SUMO's warm-up has no counterpart here."""

    def ego_xy(self) -> np.ndarray:
        return flip(self.ego.position)

    # -- stepping ----------------------------------------------------------------------
    def step(self) -> None:
        """One frame: highway-env's road acts and moves, traffic enters and leaves, walkers
        walk, and those on crossings are obstacles where they now stand."""
        road = self.env.road
        road.act()
        road.step(self.dt)
        self._time += self.dt
        self._traffic()
        boxes = self.vehicle_boxes()
        self.walkers.step(self.dt, self.ego_xy(), boxes)
        self._sync_obstacles()

    def vehicle_boxes(self) -> np.ndarray:
        """Every vehicle's footprint (V, 6): x, y, heading, length, width, speed (world frame)."""
        vs = self.env.road.vehicles
        out = np.empty((len(vs), 6))
        for k, v in enumerate(vs):
            x, y = v.position
            out[k] = (x, -y, -v.heading, v.LENGTH, v.WIDTH, v.speed)
        return out

    def _traffic(self) -> None:
        """Vehicles that are crashed, well past an exit or far from the ego leave; new ones enter
        at entry lanes near the ego (Poisson, ``vehicle_rate`` a second per lane)."""
        road, ego = self.env.road, self.ego
        ex = ego.position

        def leaves(v) -> bool:
            if v is ego:
                return False
            if v.crashed:
                return True
            if v.lane_index[1].endswith(EXTENSION):  # out of the map: gone out of sight
                return v.lane.local_coordinates(v.position)[0] > EXIT_AFTER
            return float(np.linalg.norm(v.position - ex)) > DROP_BEYOND

        if any(leaves(v) for v in road.vehicles):
            road.vehicles = [v for v in road.vehicles if not leaves(v)]
        p = self.vehicle_rate * self.dt
        for idx in self.entries:
            if self.rng.random() >= p:
                continue
            lane = road.network.get_lane(idx)
            start = lane.position(0, 0)
            if np.linalg.norm(start - ex) > SPAWN_REACH:
                continue
            if any(np.linalg.norm(v.position - start) < SPAWN_GAP for v in road.vehicles):
                continue
            limit = lane.speed_limit or 20.0
            v = self._vehicle_cls.make_on_lane(
                road, idx, longitudinal=0.0, speed=limit * self.rng.uniform(0.6, 0.9)
            )
            if self.exits:
                v.plan_route_to(self.exits[int(self.rng.integers(len(self.exits)))])
            v.randomize_behavior()
            road.vehicles.append(v)

    def _sync_obstacles(self) -> None:
        """An obstacle (highway-env ``Obstacle``) at each walker on a crossing, none else."""
        w = self.walkers
        on = {w.ids[i]: i for i in np.flatnonzero(w.crossing)}
        road = self.env.road
        gone = [k for k in self._obstacles if k not in on]
        if gone:
            drop = {id(self._obstacles.pop(k)) for k in gone}
            road.objects = [o for o in road.objects if id(o) not in drop]
        for pid, i in on.items():
            ob = self._obstacles.get(pid)
            if ob is None:
                ob = _walker_obstacle(road, flip(w.pos[i]))
                self._obstacles[pid] = ob
                road.objects.append(ob)
            ob.position = flip(w.pos[i])

    # -- reading -----------------------------------------------------------------------
    def _id_of(self, v) -> str:
        vid = getattr(v, "ost_id", None)
        if vid is None:
            vid = f"veh{self._count}"
            self._count += 1
            v.ost_id = vid
            tall = v.LENGTH > TRUCK_LENGTH
            self._infos[vid] = AgentInfo(vid, "truck" if tall else "vehicle", float(v.LENGTH),
                                         float(v.WIDTH), TRUCK_HEIGHT if tall else CAR_HEIGHT, 0.0)  # fmt: skip
        return vid

    def agent_info(self, agent_id: str) -> AgentInfo:
        """Type and size: vehicles as highway-env sizes them (heights added), walkers as
        SUMO's persons (:data:`~simgen.backends.sumo_traffic.PED`)."""
        info = self._infos.get(agent_id)
        if info is None:
            if not agent_id.startswith("ped"):
                raise SimgenError(f"the highway backend never reported agent {agent_id!r}")
            typ, length, width, height = PED
            info = AgentInfo(agent_id, typ, length, width, height, 0.0)
            self._infos[agent_id] = info
        return info

    def _code(self, a: str) -> int:
        c = self._codes.get(a)
        if c is None:
            c = self._codes[a] = len(self._id_list)
            self._id_list.append(a)
        return c

    def record(self, n_frames: int) -> FrameBatch:
        """A new episode, stepped ``n_frames`` times, every agent read after each step."""
        if self.env is None:
            raise SimgenError("the highway backend was not started; call start() first")
        self.new_episode()
        frames, codes, xs, hs, times = [], [], [], [], []
        ego = np.full((n_frames, 4), np.nan)
        for f in range(n_frames):
            self.step()
            e = self.ego
            ego[f] = (e.position[0], -e.position[1], 0.0, -e.heading)
            vs = [v for v in self.env.road.vehicles if v is not e]
            w = self.walkers
            ids = [self._id_of(v) for v in vs] + w.ids
            codes.append(np.fromiter(map(self._code, ids), np.int64, len(ids)))
            xy = np.empty((len(ids), 2))
            head = np.empty(len(ids))
            for k, v in enumerate(vs):
                xy[k] = v.position
                head[k] = v.heading
            xy[: len(vs), 1] *= -1.0
            head[: len(vs)] *= -1.0
            xy[len(vs) :] = w.pos
            head[len(vs) :] = w.heading
            xs.append(xy)
            hs.append(head)
            frames.append(np.full(len(ids), f))
            times.append(self._time)
        return FrameBatch(
            time=np.asarray(times),
            frame=np.concatenate(frames),
            agent=np.concatenate(codes),
            ids=self._id_list,
            xy=np.concatenate(xs),
            heading=np.concatenate(hs),
            ego=ego,
        )


def _apart(v, o) -> bool:
    """Vehicles ``v`` and ``o`` are :data:`SPAWN_GAP` / 2 m apart along ``v``'s lane, or
    beside each other in other lanes (3 m or more sideways, 5.5 m or more apart)."""
    s, lat = v.lane.local_coordinates(o.position)
    s -= v.lane.local_coordinates(v.position)[0]
    if abs(lat) < 3.0:
        return abs(s) >= SPAWN_GAP / 2
    return float(np.linalg.norm(o.position - v.position)) >= 5.5


_IDM_FIELDS = ("DISTANCE_WANTED", "COMFORT_ACC_MAX", "COMFORT_ACC_MIN")
_idm_defaults: dict[str, float] = {}


def _restore_idm_defaults() -> None:
    """intersection-v0's reset sets IDM parameters on highway-env's IDMVehicle class for the
    whole process; put back the values seen first, so that an episode does not depend on
    which maps ran before it in the same process."""
    from highway_env.vehicle.behavior import IDMVehicle

    if not _idm_defaults:
        _idm_defaults.update({k: getattr(IDMVehicle, k) for k in _IDM_FIELDS})
    for k, v in _idm_defaults.items():
        setattr(IDMVehicle, k, v)


def _class(path: str):
    from highway_env import utils

    return utils.class_from_path(path)


def _walker_obstacle(road, position: np.ndarray):
    """A highway-env obstacle the size of a walker with a margin (1 m square)."""
    from highway_env.vehicle.objects import Obstacle

    ob = Obstacle(road, position)
    ob.LENGTH = ob.WIDTH = 1.0
    ob.diagonal = float(np.sqrt(2.0))
    ob.ost_walker = True
    return ob


__all__ = ["EGO", "HighwayBackend"]
