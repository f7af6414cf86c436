"""The SUMO backend: one libsumo simulation in this process, stepped at the frame rate
(or once every ``every`` frames, the frames between interpolated: :mod:`.substeps`).

Traffic is a trip file drawn from the chunk's generator (Poisson departures, random
origin and destination edges that allow the agent's class); SUMO routes each trip when it
departs. The ego vehicle gets a new random destination whenever it nears the end of its
route, so it drives for as long as the chunk lasts. Positions are converted from SUMO's
front-bumper (or a person's nose) to the centre of the footprint.

Several egos may share one simulation (``egos``, the generator's ``traffic.egos_per_sim``):
each has its own id (:func:`ego_ids`), start, route and focus traffic, the simulation steps
once per frame and the getters read every agent once per frame for all of them, and
:meth:`SumoBackend.record_egos` returns one batch per ego. In ego ``k``'s batch the other
camera cars are ordinary ``vehicle`` agents (:data:`EGO_SIZE`); other camera robots are left
out (the scene contract has no robot type).
"""

from __future__ import annotations

import gc
import itertools
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from simgen.backends import sumo_ego
from simgen.backends.base import AgentInfo, FrameBatch
from simgen.backends.substeps import fill_frames, steps_for
from simgen.backends.sumo_ego import CarEgo, camera_points, ego_ids, ego_view, hand_over
from simgen.backends.sumo_focus import FIRST_ID, Focus, Street
from simgen.backends.sumo_getters import fast_getters
from simgen.backends.sumo_map import sumo_home
from simgen.backends.sumo_robot import ROBOT_OFFSET, RobotEgo
from simgen.backends.sumo_traffic import (
    EGO_MAX_SPEED,
    EGO_SIZE,
    PED,
    TRAFFIC_OPTIONS,
    VTYPES,
    class_edges,
    write_trips,
)
from simgen.errors import SimgenError

EGO = "ego"

EGO_CHECK_EVERY = 5  # frames between checks of the ego's route (0.5 s at 10 fps)
EGO_OFFSET = EGO_SIZE[0] / 2  # m, front bumper -> footprint centre
FOCUS_EVERY = 10  # frames between the focus's checks (1 s at 10 fps)

_active: str | None = None  # the label of the simulation running in this process


class SimulationRunning(SimgenError):
    """A libsumo simulation is already running in this process (libsumo allows one)."""


def running_simulation() -> str | None:
    """The label of the libsumo simulation running in this process, or None if there is none."""
    return _active


class SumoBackend:
    """A libsumo simulation of one map, with optional ego vehicle.

    Args:
        net_file: the SUMO network.
        dt: the frame interval in seconds.
        duration: seconds of traffic to draw (warm-up included).
        seed: SUMO's seed and the trip generator's.
        vehicle_rate, pedestrian_rate, shares: the background traffic (see :func:`write_trips`).
        ego: add an ego that moves for the whole run.
        ego_speed: the ego's speed cap, m/s.
        ego_kind: ``vehicle`` (a car on the roads) or ``robot`` (a walking-speed person
            on sidewalks and crossings, :mod:`~simgen.backends.sumo_robot`).
        focus: keyword arguments of :class:`~simgen.backends.sumo_focus.Focus` (pedestrians,
            shared among the cameras; escorts, reach, ahead, escort_speed; for a fixed camera also ``junction``: one
            junction id, or a list of them for several fixed cameras, each with its own
            focus traffic), or None for background traffic only.
        every: frames per SUMO step (step length ``every * dt``; :mod:`.substeps`).
        egos: the cameras: egos in the simulation (with ``ego``), each with its own focus
            traffic, or fixed cameras (one batch each from :meth:`record_egos`).
        work_dir: where the trip file and SUMO's log go (a folder named ``work_prefix``
            and a random suffix, removed on close; in the system temp folder if None).
    """

    def __init__(
        self,
        net_file: Path,
        dt: float,
        duration: float,
        seed: int,
        *,
        vehicle_rate: float,
        pedestrian_rate: float,
        shares: dict[str, float],
        ego: bool = True,
        ego_speed: float = EGO_MAX_SPEED,
        ego_kind: str = "vehicle",
        focus: dict[str, Any] | None = None,
        work_dir: Path | None = None,
        work_prefix: str = ".tmp-sumo-",
        egos: int = 1,
        every: int = 1,
    ):
        self.net_file = Path(net_file)
        self.work_dir = work_dir
        self.work_prefix = work_prefix
        self.traffic = {
            "vehicle_rate": vehicle_rate,
            "pedestrian_rate": pedestrian_rate,
            "shares": dict(shares),
        }
        self.dt = dt
        self.every = int(every)
        self.duration = duration
        self.seed = int(seed)
        self.with_ego = ego
        self.ego_speed = ego_speed
        self.ego_kind = ego_kind
        self.ids = ego_ids(egos) if ego else []
        self.n_cameras = egos
        self.robots: list[RobotEgo] = []
        self.cars: list[CarEgo] = []
        self.focus_args = focus
        self.foci: list[Focus] = []
        self.rng = np.random.default_rng([self.seed, 0x5E0])
        self._tmp: tempfile.TemporaryDirectory | None = None
        self._codes: dict[str, int] = {}
        self._id_list: list[str] = []
        self._infos: dict[str, AgentInfo] = {}
        self._ego_edges: list[str] = class_edges(self.net_file)["passenger"]
        self._street = Street.of(str(self.net_file))
        self._steps = 0
        self.libsumo = None

    # -- lifecycle ---------------------------------------------------------------------
    def start(self) -> None:
        global _active
        if _active is not None:
            raise SimulationRunning(
                f"a libsumo simulation ({_active}) is already running in this process; close it "
                "first, or run simulations in separate processes (--workers)"
            )
        sumo_home()
        import libsumo

        self._tmp = tempfile.TemporaryDirectory(prefix=self.work_prefix, dir=self.work_dir)
        trips = Path(self._tmp.name) / "trips.rou.xml"
        write_trips(trips, self.net_file, self.duration, self.rng, **self.traffic)
        args = [
            "sumo",
            "-n",
            str(self.net_file),
            "-r",
            str(trips),
            "--step-length",
            f"{self.dt * self.every}",
            "--seed",
            str(self.seed % (2**31)),
            *TRAFFIC_OPTIONS,
            "--log",
            str(Path(self._tmp.name) / "sumo.log"),
        ]
        try:
            libsumo.start(args)
        except Exception as exc:  # libsumo raises its own exception types
            self._tmp.cleanup()
            raise SimgenError(
                f"SUMO did not start ({exc}); check the network file {self.net_file}"
            ) from None
        _active = f"seed {self.seed}"
        self.libsumo = libsumo
        self._getters = fast_getters(libsumo)
        self._add_egos()
        if self.focus_args is not None:
            self._add_foci()

    def _add_egos(self) -> None:
        """Insert the egos, each starting on an edge no earlier ego started on."""
        ls, starts = self.libsumo, set()
        route_ids = itertools.count()
        for eid in self.ids:
            if self.ego_kind == "robot":
                walkable = class_edges(self.net_file)["pedestrian"]
                robot = RobotEgo(ls, self.rng, walkable, eid, self.ego_speed, set(starts))
                robot.add()
                self.robots.append(robot)
                starts.add(robot.start_edge)
            else:
                edges, street = self._ego_edges, self._street
                car = CarEgo(ls, self.rng, edges, street, eid, self.ego_speed, route_ids, starts)
                car.add()
                self.cars.append(car)
                starts.add(car.start_edge)

    def _add_foci(self) -> None:
        """One :class:`Focus` per camera: per ego, or per junction a fixed camera watches;
        their agents' numbers come from one counter. The focus pedestrians are the
        simulation's: camera ``k`` of K keeps ``P // K`` of them, one more if ``k < P % K``
        (SUMO's step time grows with the persons it moves); escorts are per ego."""
        args = dict(self.focus_args)
        spots = args.pop("junction", None)
        if self.with_ego:
            spots = [None] * len(self.ids)
        elif not isinstance(spots, list):
            spots = [spots]
        numbers = itertools.count(FIRST_ID + 1)
        total = args.pop("pedestrians")
        lists, now = {"person": self._getters[1], "vehicle": self._getters[0]}, self._getters[6]
        alive = {k: sumo_ego.once_a_step(lambda f=f: set(f()), now) for k, f in lists.items()}
        for k, spot in enumerate(spots):
            args["pedestrians"] = total // len(spots) + int(k < total % len(spots))
            focus = Focus(
                self.libsumo,
                self.rng,
                self._street,
                class_edges(self.net_file)["pedestrian"],
                self._ego_edges,
                ego=self.ids[k] if self.with_ego else None,
                junction=spot,
                walker=bool(self.robots),
                numbers=numbers,
                hand_over=None if len(spots) == 1 else self._hand_over(k, spots),
                alive=alive,
                **args,
            )
            self.foci.append(focus)
            if self.cars:
                self.cars[k].on_new_route = focus.retarget

    def _hand_over(self, k: int, spots: list[str | None]) -> Callable[..., bool]:
        """Camera ``k``'s hand-over (see :class:`Focus`): an agent goes to the focus of the
        nearest other camera within ``camera.radius`` of it, if any."""
        if self.with_ego:
            alive, getter = self._getters[1:5:3] if self.robots else self._getters[0:3:2]
            points = sumo_ego.once_a_step(camera_points(self.ids, alive, getter), self._getters[6])
        else:
            xy = np.array([self._street.junction_xy[j] for j in spots])
            points = lambda: xy  # noqa: E731
        return hand_over(k, points, self.foci, self.focus_args["reach"], self.libsumo.person)

    def close(self) -> None:
        global _active
        if self.libsumo is not None:
            try:
                self.libsumo.close()
            finally:
                _active = None
                self.libsumo = None
        if self._tmp is not None:
            self._tmp.cleanup()
            self._tmp = None

    def __enter__(self) -> SumoBackend:
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- stepping ----------------------------------------------------------------------
    def step(self) -> None:
        self.libsumo.simulationStep()

    def warm_up(self, seconds: float) -> None:
        """Step ``seconds`` of simulated time without recording (the ego keeps driving)."""
        vlist, step = self._getters[0], self._getters[-1]
        for _ in range(int(round(seconds / (self.dt * self.every)))):
            step()
            self.upkeep(vlist() if self.with_ego else (), ego_every=1)

    def upkeep(self, vids: tuple[str, ...], ego_every: int = EGO_CHECK_EVERY) -> bool:
        """What runs after each step besides SUMO's own traffic: the ego's route upkeep
        every ``ego_every`` frames (``vids``: the vehicles now in the simulation) and the
        focus traffic every :data:`FOCUS_EVERY`, both rounded to whole steps. True if the
        focus inserted or removed agents (ID lists read before it are then stale)."""
        self._steps += 1
        ego_every = max(1, ego_every // self.every)
        if self.with_ego and self._steps % ego_every == 0:
            if self.robots:
                persons = self._getters[1]()
                for robot in self.robots:
                    robot.keep_walking(persons)
            for car in self.cars:
                car.keep_driving(vids, self._getters[7])
        if self.foci and self._steps % max(1, FOCUS_EVERY // self.every) == 0:
            for focus in self.foci:
                focus.step()
            return True
        return False

    def agent_info(self, agent_id: str) -> AgentInfo:
        """Type and size of an agent, from the vType its id was given in the trip file."""
        info = self._infos.get(agent_id)
        if info is None:
            kind = agent_id.rstrip("0123456789")
            if agent_id in self.ids and not self.robots:  # another camera car
                typ, (length, width, height) = VTYPES["car"][0], EGO_SIZE
            elif kind == "ped":
                typ, length, width, height = PED
            elif kind in VTYPES:
                typ, _, length, width, height, _ = VTYPES[kind]
            else:  # only the trip file's ids can appear; anything else is a bug, not a car
                raise SimgenError(
                    f"SUMO reported agent {agent_id!r}, whose id names no known type "
                    f"(ped, {', '.join(VTYPES)}); the trip file and the backend disagree"
                )
            info = AgentInfo(agent_id, typ, length, width, height, offset=length / 2)
            self._infos[agent_id] = info
        return info

    def _codes_of(self, ids: tuple[str, ...]) -> np.ndarray:
        """Integer codes (into ``FrameBatch.ids``) of a frame's agent ids."""
        lookup = self._codes
        for a in ids:
            if a not in lookup:
                lookup[a] = len(self._id_list)
                self._id_list.append(a)
        return np.fromiter(map(lookup.__getitem__, ids), np.int64, len(ids))

    def record(self, n_frames: int) -> FrameBatch:
        """Step ``n_frames`` times and return the first camera's batch (see
        :meth:`record_egos`)."""
        return self.record_egos(n_frames)[0]

    def record_egos(self, n_frames: int) -> list[FrameBatch]:
        """Step through ``n_frames`` frames (once every ``every``, see :mod:`.substeps`),
        reading every agent's position and angle after each step; one batch per camera
        (``egos``), all from the same steps and reads.

        This loop is the generator's hot path (one getter call per agent and frame for the
        position, one for the angle), so lookups are hoisted out of it and everything else
        (the ego's rows, the arrays) is done once after it.
        """
        vlist, plist, vpos, vang, ppos, pang, now, _, step = self._getters
        xy: list[tuple[float, float]] = []
        ang: list[float] = []
        xy_ext, ang_ext = xy.extend, ang.extend
        codes: list[np.ndarray] = []
        times: list[float] = []
        # SUMO's ID lists rarely change between steps: reuse the previous frame's codes.
        last_ids: tuple[str, ...] = ()
        last_codes = np.zeros(0, dtype=np.int64)
        upkeep = self.upkeep
        # The loop keeps ~10^4 small tuples alive, which would set off Python's cyclic
        # collector hundreds of times a scene (a few ms); tuples of floats hold no cycles.
        gc_was_enabled = gc.isenabled()
        gc.disable()
        n_steps = steps_for(n_frames, self.every)
        try:
            for _ in range(n_steps):
                step()
                vids = vlist()
                pids = plist()
                if upkeep(vids):
                    vids, pids = vlist(), plist()
                xy_ext(map(vpos, vids))
                xy_ext(map(ppos, pids))
                ang_ext(map(vang, vids))
                ang_ext(map(pang, pids))
                ids = vids + pids
                if ids != last_ids:
                    last_ids, last_codes = ids, self._codes_of(ids)
                codes.append(last_codes)
                times.append(now())
            M = len(ang)
            frame = np.repeat(np.arange(n_steps), [len(c) for c in codes])
            agent = np.concatenate(codes) if codes else np.zeros(0, dtype=np.int64)
            xy_arr = np.fromiter(itertools.chain.from_iterable(xy), np.float64, 2 * M)
            heading = np.fromiter(ang, np.float64, M)  # SUMO's angle: degrees clockwise from north
            np.subtract(90.0, heading, out=heading)
            np.radians(heading, out=heading)
            del xy, ang, xy_ext, ang_ext  # free the tuples before the collector runs again
        finally:
            if gc_was_enabled:
                gc.enable()
        steps = FrameBatch(
            time=np.asarray(times, dtype=np.float64),
            frame=frame,
            agent=agent,
            ids=self._id_list,
            xy=xy_arr.reshape(M, 2),
            heading=heading,
            ego=np.full((n_steps, 4), np.nan),
        )
        whole = fill_frames(steps, self.every, n_frames, self.dt)
        if not self.ids:  # fixed cameras: they all see the same batch
            return [whole] * self.n_cameras
        codes = [self._codes.get(e) for e in self.ids]
        back = EGO_OFFSET if not self.robots else ROBOT_OFFSET
        # other camera robots are left out of every batch (the scenes have no robot type)
        drop = [c for c in codes if c is not None] if self.robots and len(codes) > 1 else []
        return [ego_view(whole, c, back, drop) for c in codes]

    def lonlat(self, x: float, y: float) -> tuple[float, float]:
        """SUMO's own geo conversion of a world point: (lon, lat) degrees."""
        return self.libsumo.simulation.convertGeo(x, y)


__all__ = ["EGO", "SimulationRunning", "SumoBackend", "running_simulation", "write_trips"]
