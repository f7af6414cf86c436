"""The SUMO backend: one libsumo simulation in this process, stepped at the frame rate.

Traffic is a trip file drawn from the chunk's generator (Poisson departures, random
origin and destination edges that allow the agent's class); SUMO routes each trip when it
departs. The ego vehicle gets a new random destination whenever it nears the end of its
route, so it drives for as long as the chunk lasts. Positions are converted from SUMO's
front-bumper (or a person's nose) to the centre of the footprint.
"""

from __future__ import annotations

import gc
import itertools
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from simgen.backends.base import AgentInfo, FrameBatch
from simgen.backends.sumo_focus import Focus, Street
from simgen.backends.sumo_getters import fast_getters
from simgen.backends.sumo_map import sumo_home
from simgen.backends.sumo_robot import ROBOT_OFFSET, RobotEgo
from simgen.backends.sumo_traffic import (
    EGO_MAX_SPEED,
    EGO_SIZE,
    PED,
    VTYPES,
    class_edges,
    write_trips,
)
from simgen.errors import SimgenError

EGO = "ego"

EGO_CHECK_EVERY = 5  # steps between checks of the ego's route (0.5 s at 10 fps)
EGO_OFFSET = EGO_SIZE[0] / 2  # m, front bumper -> footprint centre
FOCUS_EVERY = 10  # steps between the focus's checks (1 s at 10 fps)
LANE_CHANGE_S = 2.0  # s a lane change takes
EGO_TARGET_TRIES = 6  # random destinations compared when the ego needs a new one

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
        dt: step length in seconds (one frame).
        duration: seconds of traffic to draw (warm-up included).
        seed: SUMO's seed and the trip generator's.
        vehicle_rate, pedestrian_rate, shares: the background traffic (see :func:`write_trips`).
        ego: add an ego that moves for the whole run.
        ego_speed: the ego's speed cap, m/s.
        ego_kind: ``vehicle`` (a car on the roads) or ``robot`` (a walking-speed person
            on sidewalks and crossings, :mod:`~simgen.backends.sumo_robot`).
        focus: keyword arguments of :class:`~simgen.backends.sumo_focus.Focus` (pedestrians,
            escorts, reach, ahead, escort_speed; for a fixed camera also ``junction``), or
            None for background traffic only.
        work_dir: where the trip file and SUMO's log go (a ``.tmp-sumo-*`` folder, removed
            on close; the system temp folder if None).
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
    ):
        self.net_file = Path(net_file)
        self.work_dir = work_dir
        self.traffic = {
            "vehicle_rate": vehicle_rate,
            "pedestrian_rate": pedestrian_rate,
            "shares": dict(shares),
        }
        self.dt = dt
        self.duration = duration
        self.seed = int(seed)
        self.with_ego = ego
        self.ego_speed = ego_speed
        self.ego_kind = ego_kind
        self.robot: RobotEgo | None = None
        self.focus_args = focus
        self.focus: Focus | None = None
        self.rng = np.random.default_rng([self.seed, 0x5E0])
        self._tmp: tempfile.TemporaryDirectory | None = None
        self._codes: dict[str, int] = {}
        self._id_list: list[str] = []
        self._infos: dict[str, AgentInfo] = {}
        self._ego_edges: list[str] = class_edges(self.net_file)["passenger"]
        self._street = Street.of(str(self.net_file))
        self._ego_route_len = 0
        self._ego_count = 0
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

        self._tmp = tempfile.TemporaryDirectory(prefix=".tmp-sumo-", dir=self.work_dir)
        trips = Path(self._tmp.name) / "trips.rou.xml"
        write_trips(trips, self.net_file, self.duration, self.rng, **self.traffic)
        args = [
            "sumo",
            "-n",
            str(self.net_file),
            "-r",
            str(trips),
            "--step-length",
            f"{self.dt}",
            "--seed",
            str(self.seed % (2**31)),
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
        if self.with_ego and self.ego_kind == "robot":
            walkable = class_edges(self.net_file)["pedestrian"]
            self.robot = RobotEgo(libsumo, self.rng, walkable, EGO, self.ego_speed)
            self.robot.add()
        elif self.with_ego:
            self._add_ego()
        if self.focus_args is not None:
            self.focus = Focus(
                libsumo,
                self.rng,
                self._street,
                class_edges(self.net_file)["pedestrian"],
                self._ego_edges,
                ego=EGO if self.with_ego else None,
                walker=self.robot is not None,
                **self.focus_args,
            )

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

    # -- ego -------------------------------------------------------------------------
    def _add_ego(self) -> None:
        ls = self.libsumo
        start = self._ego_edges[int(self.rng.integers(len(self._ego_edges)))]
        rid = f"egoroute{self._ego_count}"
        self._ego_count += 1
        ls.route.add(rid, [start])
        ls.vehicle.add(EGO, rid, typeID="egotype", departLane="best", departSpeed="max")
        ls.vehicle.setMaxSpeed(EGO, self.ego_speed)
        self._new_ego_target()

    def _new_ego_target(self) -> None:
        """A new destination for the ego, chosen among a few random ones as the route with
        the fewest turns per edge (then the longest): it drives down streets the way a car
        crossing town does, instead of turning at every block, which would sweep its
        camera off everyone it was watching."""
        ls = self.libsumo
        best: tuple[float, int] | None = None
        best_target = None
        for _ in range(EGO_TARGET_TRIES):
            target = self._ego_edges[int(self.rng.integers(len(self._ego_edges)))]
            try:
                ls.vehicle.changeTarget(EGO, target)
            except ls.TraCIException:
                continue
            route = ls.vehicle.getRoute(EGO)
            if len(route) < 3:
                continue
            score = (self._street.turns(route) / len(route), -len(route))
            if best is None or score < best:
                best, best_target = score, target
        if best_target is not None:
            ls.vehicle.changeTarget(EGO, best_target)
        route = ls.vehicle.getRoute(EGO)
        self._ego_route_len = len(route)
        if self.focus is not None:
            self.focus.retarget(route[-1])

    def _keep_ego_driving(self, vids: tuple[str, ...]) -> None:
        ls = self.libsumo
        if EGO not in vids:
            if EGO not in ls.simulation.getPendingVehicles():
                self._add_ego()
            return
        route_index = self._getters[7]
        if route_index(EGO) >= self._ego_route_len - 2:
            self._new_ego_target()

    # -- stepping ----------------------------------------------------------------------
    def step(self) -> None:
        self.libsumo.simulationStep()

    def warm_up(self, seconds: float) -> None:
        """Step ``seconds`` of simulated time without recording (the ego keeps driving)."""
        vlist, step = self._getters[0], self._getters[-1]
        for _ in range(int(round(seconds / self.dt))):
            step()
            self.upkeep(vlist() if self.with_ego else (), ego_every=1)

    def upkeep(self, vids: tuple[str, ...], ego_every: int = EGO_CHECK_EVERY) -> bool:
        """What runs after each step besides SUMO's own traffic: the ego's route upkeep
        every ``ego_every`` steps (``vids``: the vehicles now in the simulation) and the
        focus traffic every :data:`FOCUS_EVERY`. True if the focus inserted or removed agents
        (ID lists read before it are then stale)."""
        self._steps += 1
        if self.with_ego and self._steps % ego_every == 0:
            if self.robot is not None:
                self.robot.keep_walking(self._getters[1]())
            else:
                self._keep_ego_driving(vids)
        if self.focus is not None and self._steps % FOCUS_EVERY == 0:
            self.focus.step()
            return True
        return False

    def agent_info(self, agent_id: str) -> AgentInfo:
        """Type and size of an agent, from the vType its id was given in the trip file."""
        info = self._infos.get(agent_id)
        if info is None:
            kind = agent_id.rstrip("0123456789")
            if kind == "ped":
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
        """Step ``n_frames`` times, reading every agent's position and angle after each step.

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
        try:
            for _ in range(n_frames):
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
            frame = np.repeat(np.arange(n_frames), [len(c) for c in codes])
            agent = np.concatenate(codes) if codes else np.zeros(0, dtype=np.int64)
            xy_arr = np.fromiter(itertools.chain.from_iterable(xy), np.float64, 2 * M)
            heading = np.fromiter(ang, np.float64, M)  # SUMO's angle: degrees clockwise from north
            np.subtract(90.0, heading, out=heading)
            np.radians(heading, out=heading)
            del xy, ang, xy_ext, ang_ext  # free the tuples before the collector runs again
        finally:
            if gc_was_enabled:
                gc.enable()
        xy_arr = xy_arr.reshape(M, 2)
        ego = np.full((n_frames, 4), np.nan)
        code = self._codes.get(EGO)
        if code is not None:
            mine = agent == code
            if mine.any():
                f, h = frame[mine], heading[mine]
                back = EGO_OFFSET if self.robot is None else ROBOT_OFFSET
                ego[f, 0] = xy_arr[mine, 0] - back * np.cos(h)
                ego[f, 1] = xy_arr[mine, 1] - back * np.sin(h)
                ego[f, 2] = 0.0
                ego[f, 3] = h
                keep = ~mine
                frame, agent, xy_arr, heading = (
                    frame[keep],
                    agent[keep],
                    xy_arr[keep],
                    heading[keep],
                )
        return FrameBatch(
            time=np.asarray(times, dtype=np.float64),
            frame=frame,
            agent=agent,
            ids=self._id_list,
            xy=xy_arr,
            heading=heading,
            ego=ego,
        )

    def lonlat(self, x: float, y: float) -> tuple[float, float]:
        """SUMO's own geo conversion of a world point: (lon, lat) degrees."""
        return self.libsumo.simulation.convertGeo(x, y)


__all__ = ["EGO", "SimulationRunning", "SumoBackend", "running_simulation", "write_trips"]
