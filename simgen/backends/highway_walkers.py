"""Pedestrians for the highway-env backend (highway-env has none): walkers on sidewalks and
crossings, moved by a social-force model.

Our own model, not ``pysocialforce``: that package needs numba (a JIT compile in every worker
process) and toml, and models groups and obstacles we do not need. This one is Helbing &
Molnar's (1995) in numpy for all walkers at once: a driving force towards the next waypoint
at the walker's own speed, exponential repulsion between walkers (weighted to what lies
ahead) and from vehicles' footprints; each walker is then kept inside the band of the path
segment it walks (its sidewalk or crossing), so it never leaves the walkable area.

A walker's path is a polyline along one sidewalk, or along one sidewalk to a crossing, over
it and on along the sidewalk on the other side. At a crossing it waits on the kerb until no
vehicle is on or near the crossing and none would reach it within :attr:`SocialForce.gap`
seconds; while it crosses the backend makes it an obstacle that vehicles brake for.
No highway-env here: plain arrays in, plain arrays out (world frame, metres, seconds).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from simgen.backends.sumo_traffic import PED

ARRIVE = 0.6  # m: a waypoint this close is reached
SPAWN_RING = (30.0, 90.0)  # m from the ego where new walkers start (the camera looks that far)
DROP_BEYOND = 150.0  # m from the ego: walkers farther away are removed
CROSS_SHARE = 0.5  # of new walkers take a crossing where one is near
LOOK_EVERY = 3  # steps between a waiting walker's looks at the traffic (0.3 s at 10 fps)


@dataclass(frozen=True)
class SocialForce:
    """Parameters (SI units) of the social-force model and of crossing."""

    tau: float = 0.5  # s to reach the desired velocity
    a_ped: float = 2.1  # m/s^2, walker-walker repulsion strength
    b_ped: float = 0.3  # m, its range
    lam: float = 0.35  # weight of what lies behind a walker (1: isotropic)
    a_veh: float = 8.0  # m/s^2, vehicle repulsion strength
    b_veh: float = 0.5  # m, its range
    radius: float = PED[2] / 2  # m, a walker's body radius
    speed: tuple[float, float] = (1.34, 0.26)  # m/s, desired speed mean and spread
    gap: float = 5.0  # s: a vehicle closer in time than this to a crossing keeps walkers waiting
    clear: float = 3.0  # m: a vehicle footprint this close to a crossing keeps them waiting
    sidewalk_half: float = 1.0  # m, half the sidewalk width
    crossing_half: float = 1.5  # m, half the crossing width


def social_force(
    pos: np.ndarray, vel: np.ndarray, desired: np.ndarray, vehicles: np.ndarray, p: SocialForce
) -> np.ndarray:
    """Accelerations (P, 2) m/s^2 of walkers at ``pos`` (P, 2) with velocities ``vel`` (P, 2)
    that want to move at ``desired`` (P, 2) m/s, among ``vehicles`` (V, 5+): x, y, heading,
    length, width of each footprint."""
    acc = (desired - vel) / p.tau
    P = len(pos)
    if P > 1:
        d = pos[:, None, :] - pos[None, :, :]  # from j to i
        dist = np.linalg.norm(d, axis=2)
        np.fill_diagonal(dist, np.inf)
        n = d / np.maximum(dist, 1e-9)[..., None]
        mag = p.a_ped * np.exp((2 * p.radius - dist) / p.b_ped)
        e = _unit(np.where(np.linalg.norm(vel, axis=1, keepdims=True) > 0.1, vel, desired))
        cos = -(n * e[:, None, :]).sum(axis=2)  # 1 where j lies straight ahead of i
        w = p.lam + (1 - p.lam) * (1 + cos) / 2
        acc += ((mag * w)[..., None] * n).sum(axis=1)
    if len(vehicles) and P:
        rel, _ = box_offsets(pos, vehicles)  # (P, V, 2) from the nearest box point to the walker
        dist = np.linalg.norm(rel, axis=2)
        n = rel / np.maximum(dist, 1e-9)[..., None]
        mag = np.where(dist < 8.0, p.a_veh * np.exp((p.radius - dist) / p.b_veh), 0.0)
        acc += (mag[..., None] * n).sum(axis=1)
    return acc


def box_offsets(pos: np.ndarray, vehicles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For points ``pos`` (P, 2) and footprints ``vehicles`` (V, 5+): the vector (P, V, 2) from
    each footprint's nearest point to each point (zero inside), and whether it is inside."""
    c, h = vehicles[:, :2], vehicles[:, 2]
    half = vehicles[:, 3:5] / 2
    cos, sin = np.cos(h), np.sin(h)
    d = pos[:, None, :] - c[None]
    lx = d[..., 0] * cos + d[..., 1] * sin
    ly = -d[..., 0] * sin + d[..., 1] * cos
    ex = lx - np.clip(lx, -half[:, 0], half[:, 0])
    ey = ly - np.clip(ly, -half[:, 1], half[:, 1])
    inside = (ex == 0) & (ey == 0)
    return np.stack([ex * cos - ey * sin, ex * sin + ey * cos], axis=2), inside


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-9)


class Walkways:
    """Sidewalk centre lines (each (K, 2)) and crossings (each (2, 2)), with arc lengths."""

    def __init__(self, sidewalks: list[np.ndarray], crossings: list[np.ndarray]):
        self.lines = [np.asarray(s, dtype=np.float64) for s in sidewalks]
        self.crossings = [np.asarray(c, dtype=np.float64) for c in crossings]
        self.arc = [
            np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(s, axis=0), axis=1))])
            for s in self.lines
        ]
        spots = []  # (line, arc length, x, y) every 2 m: where walkers may start
        for k, a in enumerate(self.arc):
            at = np.arange(0.0, a[-1], 2.0)
            xy = self.point(k, at)
            spots.append(np.column_stack([np.full(len(at), k), at, xy]))
        self.spots = np.concatenate(spots) if spots else np.zeros((0, 4))

    def point(self, k: int, at: np.ndarray | float) -> np.ndarray:
        s, a = self.lines[k], self.arc[k]
        return np.column_stack([np.interp(at, a, s[:, 0]), np.interp(at, a, s[:, 1])])

    def piece(self, k: int, s0: float, s1: float) -> np.ndarray:
        """Line ``k`` from arc length ``s0`` to ``s1`` (either way), as a polyline."""
        a = self.arc[k]
        s0, s1 = np.clip([s0, s1], 0.0, a[-1])
        lo, hi = min(s0, s1), max(s0, s1)
        inner = a[(a > lo) & (a < hi)]
        at = np.concatenate([[lo], inner, [hi]])
        pts = self.point(k, at if s1 >= s0 else at[::-1])
        return pts

    def nearest(self, xy: np.ndarray) -> tuple[int, float]:
        """(line, arc length) of the sidewalk spot nearest to ``xy``."""
        j = int(np.argmin(np.linalg.norm(self.spots[:, 2:] - xy, axis=1)))
        k = int(self.spots[j, 0])
        s, a = self.lines[k], self.arc[k]
        seg = s[1:] - s[:-1]
        t = np.clip(((xy - s[:-1]) * seg).sum(1) / np.maximum((seg * seg).sum(1), 1e-12), 0, 1)
        d = np.linalg.norm(s[:-1] + t[:, None] * seg - xy, axis=1)
        i = int(np.argmin(d))
        return k, float(a[i] + t[i] * np.linalg.norm(seg[i]))


@dataclass
class Path:
    """A walker's waypoints (K, 2), each segment's band half-width (K-1,), and which segment
    is a crossing (-1: none) and which crossing."""

    points: np.ndarray
    half: np.ndarray
    cross_seg: int = -1
    crossing: int = -1


def make_path(w: Walkways, rng: np.random.Generator, ego_xy: np.ndarray, p: SocialForce,
              ring: tuple[float, float]) -> Path | None:  # fmt: skip
    """A new walker's path starting ``ring`` metres from the ego (None if no sidewalk is
    there): along one sidewalk, or with :data:`CROSS_SHARE` over a crossing near the ego."""
    near = [
        i for i, c in enumerate(w.crossings) if np.linalg.norm(c.mean(0) - ego_xy) < ring[1] + 30
    ]
    if near and rng.random() < CROSS_SHARE:
        ci = near[int(rng.integers(len(near)))]
        c = w.crossings[ci]
        e1, e2 = (c, c[::-1])[int(rng.integers(2))]
        k1, s1 = w.nearest(e1)
        k2, s2 = w.nearest(e2)
        before = w.piece(k1, s1 + rng.choice([-1, 1]) * rng.uniform(5, 30), s1)
        after = w.piece(k2, s2, s2 + rng.choice([-1, 1]) * rng.uniform(10, 60))
        pts = np.concatenate([before, [e1, e2], after])
    else:
        d = np.linalg.norm(w.spots[:, 2:] - ego_xy, axis=1)
        ok = np.flatnonzero((d >= ring[0]) & (d <= ring[1]))
        if len(ok) == 0:
            return None
        k, s0 = w.spots[ok[int(rng.integers(len(ok)))], :2]
        pts = w.piece(int(k), s0, s0 + rng.choice([-1, 1]) * rng.uniform(40, 150))
        ci, e1 = -1, None
    keep = np.concatenate([[True], np.linalg.norm(np.diff(pts, axis=0), axis=1) > 1e-6])
    pts = pts[keep]
    # The crossing is the segment that starts at e1 (its first occurrence).
    cross_at = -1 if e1 is None else int(np.argmin(np.linalg.norm(pts - e1, axis=1)))
    if len(pts) < 2:
        return None
    half = np.full(len(pts) - 1, p.sidewalk_half)
    if cross_at >= 0:
        half[cross_at] = p.crossing_half
    return Path(pts, half, cross_at, ci)


class Walkers:
    """Up to ``target`` walkers kept near the ego: state arrays in the world frame.

    ``ids`` (P,), ``pos`` and ``vel`` (P, 2), ``heading`` (P,) radians from +x; ``crossing``
    (P,) True while a walker is on a crossing (the backend makes those obstacles).
    """

    def __init__(self, ways: Walkways, rng: np.random.Generator, target: int, p: SocialForce):
        self.ways, self.rng, self.target, self.p = ways, rng, int(target), p
        self._count = 0
        self._steps = 0
        self.clear()

    def clear(self) -> None:
        self.ids: list[str] = []
        self.paths: list[Path] = []
        self.pos = np.zeros((0, 2))
        self.vel = np.zeros((0, 2))
        self.heading = np.zeros(0)
        self.v0 = np.zeros(0)
        self.seg = np.zeros(0, dtype=np.int64)
        self.crossing = np.zeros(0, dtype=bool)
        # each walker's current segment a -> b, its band's half-width, its path's crossing
        # segment (-1: none) and number of segments, kept as arrays for the step
        self.a = np.zeros((0, 2))
        self.b = np.zeros((0, 2))
        self.half = np.zeros(0)
        self.cross_seg = np.zeros(0, dtype=np.int64)
        self.n_seg = np.zeros(0, dtype=np.int64)

    _ARRAYS = (
        "pos",
        "vel",
        "heading",
        "v0",
        "seg",
        "crossing",
        "a",
        "b",
        "half",
        "cross_seg",
        "n_seg",
    )

    def populate(self, ego_xy: np.ndarray) -> None:
        """Start a clip: ``target`` walkers anywhere within the spawn ring's outer radius."""
        self.clear()
        for _ in range(4 * self.target):
            if len(self.ids) >= self.target:
                break
            self._spawn(ego_xy, (0.0, SPAWN_RING[1]))

    def _spawn(self, ego_xy: np.ndarray, ring: tuple[float, float]) -> None:
        path = make_path(self.ways, self.rng, ego_xy, self.p, ring)
        if path is None:
            return
        start = path.points[0]
        if len(self.pos) and np.linalg.norm(self.pos - start, axis=1).min() < 1.0:
            return  # someone stands there
        d = _unit(path.points[1] - start)
        v0 = float(np.clip(self.rng.normal(*self.p.speed), 0.7, 1.9))
        self.ids.append(f"ped{self._count}")
        self._count += 1
        self.paths.append(path)
        self.pos = np.vstack([self.pos, start])
        self.vel = np.vstack([self.vel, d * v0])
        self.heading = np.append(self.heading, np.arctan2(d[1], d[0]))
        self.v0 = np.append(self.v0, v0)
        self.seg = np.append(self.seg, 0)
        self.crossing = np.append(self.crossing, False)
        self.a = np.vstack([self.a, start])
        self.b = np.vstack([self.b, path.points[1]])
        self.half = np.append(self.half, path.half[0])
        self.cross_seg = np.append(self.cross_seg, path.cross_seg)
        self.n_seg = np.append(self.n_seg, len(path.half))

    def _keep(self, mask: np.ndarray) -> None:
        idx = np.flatnonzero(mask)
        self.ids = [self.ids[i] for i in idx]
        self.paths = [self.paths[i] for i in idx]
        for name in self._ARRAYS:
            setattr(self, name, getattr(self, name)[idx])

    def step(self, dt: float, ego_xy: np.ndarray, vehicles: np.ndarray) -> None:
        """Move every walker ``dt`` seconds among ``vehicles`` (V, 5: x, y, heading, length,
        width; world frame), drop those done or far from the ego, and add one if short."""
        p = self.p
        P = len(self.ids)
        self._steps += 1
        if P:
            a, b = self.a, self.b
            desired = _unit(b - self.pos) * self.v0[:, None]
            safe: dict[tuple[float, ...], bool] = {}  # by crossing and way: asked once a step
            # walkers at a kerb wait for a gap in the traffic
            look = self._steps % LOOK_EVERY == 0  # walkers look at the traffic every 0.3 s
            for i in np.flatnonzero((self.seg == self.cross_seg) & ~self.crossing):
                key = (*a[i], *b[i])
                if key not in safe:
                    safe[key] = look and self.safe_to_cross(a[i], b[i], vehicles)
                if safe[key]:
                    self.crossing[i] = True
                else:
                    desired[i] = 0.0
            acc = social_force(self.pos, self.vel, desired, vehicles, p)
            vel = self.vel + acc * dt
            speed = np.linalg.norm(vel, axis=1, keepdims=True)
            vel *= np.minimum(1.0, 1.3 * self.v0[:, None] / np.maximum(speed, 1e-9))
            self.pos = self._confine(self.pos + vel * dt, a, b)
            self.vel = vel
            moving = np.linalg.norm(vel, axis=1) > 0.1
            self.heading = np.where(moving, np.arctan2(vel[:, 1], vel[:, 0]), self.heading)
            self._advance(a, b)
        far = np.linalg.norm(self.pos - ego_xy, axis=1) > DROP_BEYOND if P else np.zeros(0, bool)
        done = self.seg >= self.n_seg
        if P and (far | done).any():
            self._keep(~(far | done))
        if len(self.ids) < self.target:
            self._spawn(ego_xy, SPAWN_RING)

    def _confine(self, pos: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Each walker put back inside the band of its segment (its body within the band)."""
        u = b - a
        L = np.maximum(np.linalg.norm(u, axis=1), 1e-9)
        u = u / L[:, None]
        n = np.stack([-u[:, 1], u[:, 0]], axis=1)
        d = pos - a
        t = np.clip((d * u).sum(1), 0.0, L)
        lim = np.maximum(self.half - self.p.radius, 0.0)
        lat = np.clip((d * n).sum(1), -lim, lim)
        return a + t[:, None] * u + lat[:, None] * n

    def _advance(self, a: np.ndarray, b: np.ndarray) -> None:
        u = b - a
        L = np.linalg.norm(u, axis=1)
        along = ((self.pos - a) * u).sum(1) / np.maximum(L, 1e-9)
        reached = (np.linalg.norm(self.pos - b, axis=1) < ARRIVE) | (along >= L - ARRIVE)
        for i in np.flatnonzero(reached):
            pa = self.paths[i]
            if self.seg[i] == pa.cross_seg:
                self.crossing[i] = False  # over: back on the sidewalk
            k = self.seg[i] = self.seg[i] + 1
            if k < len(pa.half):
                self.a[i], self.b[i], self.half[i] = pa.points[k], pa.points[k + 1], pa.half[k]

    def safe_to_cross(self, c0: np.ndarray, c1: np.ndarray, vehicles: np.ndarray) -> bool:
        """No vehicle footprint within :attr:`SocialForce.clear` m of the crossing c0-c1, and
        none heading for it that would reach it within :attr:`SocialForce.gap` s."""
        mid = (c0 + c1) / 2
        reach = np.linalg.norm(c1 - c0) / 2 + self.p.clear + self.p.gap * 40.0  # 40 m/s at most
        vehicles = vehicles[np.linalg.norm(vehicles[:, :2] - mid, axis=1) < reach]
        if len(vehicles) == 0:
            return True
        pts = c0 + np.linspace(0, 1, 8)[:, None] * (c1 - c0)
        rel, _ = box_offsets(pts, vehicles)
        gap = np.linalg.norm(rel, axis=2).min(axis=0)  # (V,) m from the crossing
        if (gap < self.p.clear).any():
            return False
        h = vehicles[:, 2]
        fwd = np.stack([np.cos(h), np.sin(h)], axis=1)
        to = pts.mean(0) - vehicles[:, :2]
        heading_for = (to * fwd).sum(1) > 0
        speed = vehicles[:, 5] if vehicles.shape[1] > 5 else np.full(len(vehicles), 15.0)
        soon = gap < self.p.gap * np.maximum(speed, 0.0) + self.p.clear
        return not (heading_for & soon).any()
