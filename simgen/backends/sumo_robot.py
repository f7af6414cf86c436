"""A walking-speed robot as the ego: a SUMO person that carries the camera rig.

The robot is a person of its own type (``robot``: a copy of SUMO's pedestrian type with the
robot's footprint, :data:`ROBOT_SIZE`) walking at ``speed`` m/s along sidewalks, walking
areas and crossings: SUMO routes it (``findIntermodalRoute``), so it waits at lights and
crosses where crossings are, among the other persons of the striping model. Whenever it
walks its last stage it is given a new walk from that stage's last edge to a random
sidewalk, so it walks for as long as the simulation lasts; if it ever leaves the
simulation (SUMO removes a person jammed for too long) it is inserted again elsewhere.
"""

from __future__ import annotations

import numpy as np

ROBOT_TYPE = "robot"
# m, length, width, height: a JackRabbot-sized footprint (our figure; the robot itself is
# never an agent of its scenes), its height the rig's default height.
ROBOT_SIZE = (0.6, 0.6, 1.2)
ROBOT_OFFSET = ROBOT_SIZE[0] / 2  # m, a person's reported front -> footprint centre
WALK_TRIES = 6  # random destinations tried when a new walk is needed


class RobotEgo:
    """Keeps person ``pid`` walking at ``speed`` m/s (see the module doc).

    Args:
        ls: the running libsumo module; rng: the simulation's generator;
        walkable: sorted ids of the normal edges persons may walk on;
        avoid: edges not to start on the first time (the other robots' starts).
    """

    def __init__(
        self,
        ls,
        rng: np.random.Generator,
        walkable: list[str],
        pid: str,
        speed: float,
        avoid: set[str] | frozenset[str] = frozenset(),
    ):
        self.ls, self.rng, self.walkable, self.pid, self.speed = ls, rng, walkable, pid, speed
        self.avoid = frozenset(avoid)
        self.start_edge: str | None = None
        self._typed = False

    def _type(self) -> None:
        if self._typed or ROBOT_TYPE in self.ls.vehicletype.getIDList():
            self._typed = True
            return
        vt = self.ls.vehicletype
        vt.copy("DEFAULT_PEDTYPE", ROBOT_TYPE)
        length, width, height = ROBOT_SIZE
        vt.setLength(ROBOT_TYPE, length)
        vt.setWidth(ROBOT_TYPE, width)
        vt.setHeight(ROBOT_TYPE, height)
        self._typed = True

    def _stages(self, start: str, pos: float = 0.0):
        """The stages of a walk from ``start`` to a random sidewalk, or None."""
        ls = self.ls
        for _ in range(WALK_TRIES):
            dest = self.walkable[int(self.rng.integers(len(self.walkable)))]
            if dest == start:
                continue
            try:
                stages = ls.simulation.findIntermodalRoute(
                    start, dest, pType=ROBOT_TYPE, departPos=pos
                )
            except ls.TraCIException:
                continue
            if stages and any(len(st.edges) > 1 for st in stages):
                return stages
        return None

    def add(self) -> None:
        """Insert the robot on a random sidewalk with a walk to another."""
        self._type()
        ls = self.ls
        for _ in range(WALK_TRIES):
            edge = self.walkable[int(self.rng.integers(len(self.walkable)))]
            if self.start_edge is None and edge in self.avoid:
                continue  # the first start: not where another robot starts
            pos = float(self.rng.uniform(0.2, 0.8)) * ls.lane.getLength(f"{edge}_0")
            stages = self._stages(edge, pos)
            if stages is None:
                continue
            try:
                ls.person.add(self.pid, edge, pos, typeID=ROBOT_TYPE)
            except ls.TraCIException:
                return  # added already and not yet departed: it walks from the next step
            for st in stages:
                ls.person.appendStage(self.pid, st)
            ls.person.setSpeed(self.pid, self.speed)
            if self.start_edge is None:
                self.start_edge = edge
            return

    def keep_walking(self, persons: tuple[str, ...]) -> None:
        """Re-insert the robot if it is gone; append a new walk while it walks its last."""
        ls = self.ls
        if self.pid not in persons:
            self.add()
            return
        if ls.person.getRemainingStages(self.pid) > 1:
            return
        edges = ls.person.getEdges(self.pid)
        if not edges:
            return
        stages = self._stages(edges[-1])
        if stages is not None:
            for st in stages:
                ls.person.appendStage(self.pid, st)
