"""Yield (issue 9): usable-window counts, --min-usable, focus traffic, the fixed camera's junction.

Every check here compares the code with an independent truth: windows counted by hand with a
plain loop over each read-back scene, positions and headings read from libsumo's own getters,
junctions read from the network with sumolib. Small runs: 6 scenes of 60 frames, windows of
20 + 20 frames.
"""

from __future__ import annotations

import json
import re
from collections import Counter

import numpy as np
import pytest
from conftest import assert_same_dataset, run_generate

from simgen.backends.sumo_focus import BEHIND, FIRST_ID, GONE
from simgen.backends.sumo_map import read_net
from simgen.chunk import make_backend, run_chunk
from simgen.config import CameraConfig, GeneratorConfig, replace
from simgen.dataset.reader import Dataset
from simgen.generate import make_map
from simgen.maps import open_map
from simgen.window_index import WindowIndex
from simgen.windows import PROTOCOLS, WindowConfig, classify

SMALL = [
    "--n",
    "6",
    "--frames",
    "60",
    "--t-obs",
    "20",
    "--t-pred",
    "20",
    "--scenes-per-sim",
    "3",
    "--warmup",
    "60",
    "--seed",
    "0",
    "--quiet",
]
OWN = re.compile(r"(ped|car|bicycle|truck|bus)(\d+)")


# -- helpers ----------------------------------------------------------------------------
def hand_classes(scene, w: WindowConfig) -> dict[int, tuple[set, set, set]]:
    """For each window start of ``scene``: its (in-sight, hidden, seen-over-the-window) agent
    columns, one window and one agent at a time, straight from the rules in the issue and
    the windows module's doc (no cumulative sums, no code under test)."""
    T, N = scene.present.shape
    L = w.t_obs + w.t_pred
    out = {}
    for t0 in range(0, T - L + 1, w.stride):
        obs, win = slice(t0, t0 + w.t_obs), slice(t0, t0 + L)
        ins, hidden, seen = set(), set(), set()
        for j in range(N):
            pres_obs = bool(scene.present[obs, j].all())
            pres_win = bool(scene.present[win, j].all())
            vis_obs = int(scene.visible[obs, j].sum())
            vis_win = int(scene.visible[win, j].sum())
            front = int(scene.in_front[win, j].sum())
            if pres_obs and vis_obs >= w.min_visible * w.t_obs - 1e-9:
                ins.add(j)
            if pres_win and vis_obs == 0 and front >= w.min_truth * L - 1e-9:
                hidden.add(j)
            if pres_win and vis_win >= w.min_visible * L - 1e-9:
                seen.add(j)
        out[t0] = (ins, hidden, seen)
    return out


def hand_usable(scene, w: WindowConfig) -> dict[str, list[int]]:
    """The usable window starts of ``scene`` by protocol, from :func:`hand_classes`."""
    out: dict[str, list[int]] = {"natural": [], "masked": []}
    for t0, (ins, hidden, seen) in hand_classes(scene, w).items():
        if len(ins) >= w.min_in_sight and len(hidden) >= w.min_out_of_sight:
            out["natural"].append(t0)
        if len(seen) >= w.min_in_sight + w.min_out_of_sight:
            out["masked"].append(t0)
    return out


def printed(stdout: str) -> dict[str, str]:
    """The generator's summary lines by their first word."""
    lines = {}
    for line in stdout.splitlines():
        key, _, rest = line.partition(" ")
        lines[key] = rest.strip()
    return lines


def printed_counts(stdout: str) -> dict[str, dict[str, int]]:
    """``usable K of N scenes under natural, M under masked`` and ``windows A natural, B
    masked`` as {protocol: {scenes, windows}}."""
    lines = printed(stdout)
    u = re.fullmatch(
        r"(\d+) of \d+ scenes under natural, (\d+) under masked \(.*\)", lines["usable"]
    )
    w = re.match(r"(\d+) natural, (\d+) masked ", lines["windows"])
    assert u and w, stdout
    return {
        "natural": {"scenes": int(u[1]), "windows": int(w[1])},
        "masked": {"scenes": int(u[2]), "windows": int(w[2])},
    }


def printed_dropped(stdout: str) -> dict[str, int]:
    """``dropped   3 no usable window, 1 no camera`` as {reason: count}; {} without the line."""
    line = printed(stdout).get("dropped")
    if line is None:
        return {}
    out = {}
    for part in line.split(", "):
        n, _, reason = part.partition(" ")
        out[reason] = int(n)
    return out


def is_own(agent_id: str) -> bool:
    m = OWN.fullmatch(agent_id)
    return bool(m) and int(m[2]) >= FIRST_ID


def small_cfg(**camera) -> GeneratorConfig:
    cfg = GeneratorConfig(n=3, frames=60, scenes_per_sim=3, seed=0)
    cfg = replace(cfg, traffic=replace(cfg.traffic, warmup=60.0))
    if camera:
        cfg = replace(cfg, camera=CameraConfig(**camera))
    return cfg.validate()


# -- 1. the reported counts are the window index's and the hand count -------------------------
@pytest.fixture(scope="module")
def plain_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("yield") / "ds"
    # A stricter rule than the default (6 agents in sight), so that the run has scenes with
    # and without a usable window whatever the traffic tuning.
    return out, run_generate([*SMALL, "--set", "windows.min_in_sight=6", "--out", out])


def test_reported_counts_equal_the_window_index_and_a_hand_count(plain_run, tmp_path):
    out, proc = plain_run
    manifest = json.loads((out / "manifest.json").read_text())
    w = WindowConfig(**manifest["config"]["windows"])
    assert (w.t_obs, w.t_pred) == (20, 20)  # the run's flags reached its window config

    # by hand, on the scenes read back from disk
    hand = {p: {} for p in PROTOCOLS}
    scenes = list(Dataset(out))
    assert len(scenes) == 6
    for sc in scenes:
        starts = hand_usable(sc, w)
        cl = classify(sc.present, sc.visible, sc.in_front, w)
        # the agents of every window, class by class, as counted by hand
        by_hand = hand_classes(sc, w)
        assert cl.starts.tolist() == list(by_hand)
        for k, t0 in enumerate(cl.starts.tolist()):
            got = tuple(
                set(np.flatnonzero(m[k]).tolist()) for m in (cl.in_sight, cl.hidden, cl.seen)
            )
            assert got == by_hand[t0], (sc.scene_id, t0)
        for p in PROTOCOLS:
            hand[p][sc.scene_id] = starts[p]
            assert cl.starts[cl.usable(p, w)].tolist() == starts[p], (p, sc.scene_id)
    expected = {
        p: {
            "scenes": sum(1 for s in hand[p].values() if s),
            "windows": sum(len(s) for s in hand[p].values()),
        }
        for p in PROTOCOLS
    }
    # the run has scenes with and without a usable window, so the counts are not trivial
    assert 0 < expected["natural"]["scenes"] < len(scenes), expected

    assert printed_counts(proc.stdout) == expected, proc.stdout
    assert manifest["usable"] == expected
    for p in PROTOCOLS:
        index = WindowIndex(out, protocol=p, config=w, index_dir=tmp_path / "index")
        counts = index.counts()
        assert len(index) == sum(counts["windows"].values()) == expected[p]["windows"]
        assert sum(counts["scenes"].values()) == expected[p]["scenes"]
        found: dict[int, list[int]] = {}
        for k in range(len(index)):
            sid, t0, _ = index.entry(k)
            found.setdefault(sid, []).append(t0)
        assert found == {s: t for s, t in hand[p].items() if t}, p
    assert not (out / "windows").exists()  # index_dir kept the dataset untouched


# -- 2. --min-usable natural ------------------------------------------------------------------
def test_min_usable_writes_only_usable_scenes_the_same_with_any_workers(tmp_path):
    runs = {}
    for workers in (1, 2):
        out = tmp_path / f"w{workers}"
        runs[workers] = (
            out,
            # A stricter rule than the default (8 agents in sight), so that clips get dropped
            # whatever the traffic tuning: the option is exercised, not just switched on.
            run_generate(
                [*SMALL, "--min-usable", "natural", "--set", "windows.min_in_sight=8"]
                + ["--workers", workers, "--out", out]
            ),
        )
    out, proc = runs[1]
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["config"]["min_usable"] == "natural"
    w = WindowConfig(**manifest["config"]["windows"])
    assert w.min_in_sight == 8
    scenes = list(Dataset(out))
    for sc in scenes:
        assert hand_usable(sc, w)["natural"], f"scene {sc.scene_id} has no usable natural window"

    skipped: Counter = Counter()
    for rec in manifest["shards"]:
        got = rec["stats"]["skipped"]
        assert all(isinstance(v, int) and v > 0 for v in got.values()), got
        skipped.update(got)
    # the dropped clips are the ones the summary names, and some were dropped (else the
    # option was not exercised by this seed: pick another)
    assert printed_dropped(proc.stdout) == dict(skipped), proc.stdout
    assert skipped["no usable window"] >= 1, skipped
    # --n usable scenes, with ids 0..n-1 (a dropped clip's id goes to the next clip), unless
    # the clip budget ran out, which the manifest then says
    missing = 6 - len(scenes)
    assert skipped.get("not made (clip budget spent)", 0) == missing
    assert sorted(sc.scene_id for sc in scenes) == list(range(len(scenes)))
    assert printed_counts(proc.stdout)["natural"]["scenes"] == len(scenes)

    assert_same_dataset(runs[1][0], runs[2][0])
    for f in (printed_counts, printed_dropped):
        assert f(runs[1][1].stdout) == f(runs[2][1].stdout)


# -- 3. the focus on a live ego simulation ------------------------------------------------
def _heading_unit(angle_deg: float) -> np.ndarray:
    """SUMO's angle (degrees clockwise from north) as a unit vector in the world frame."""
    a = np.radians(angle_deg)
    return np.array([np.sin(a), np.cos(a)])


def test_focus_keeps_its_agents_near_the_ego_and_nothing_jumps(tmp_path):
    cfg = small_cfg()
    t = cfg.traffic
    reach = cfg.camera.radius
    map_dir = make_map(cfg, tmp_path)
    backend = make_backend(cfg, 0, map_dir / "net.net.xml", tmp_path)
    backend.start()
    ls = backend.libsumo
    dt = cfg.dt
    ahead_counts, escort_counts = [], []
    fastest = {"vehicle": 0.0, "person": 0.0}
    prev: dict[str, tuple[np.ndarray, str]] = {}
    samples = 0
    try:
        backend.warm_up(t.warmup)
        for _ in range(int(round(60.0 / dt))):
            backend.record(1)
            now = ls.simulation.getTime()
            cur: dict[str, tuple[np.ndarray, str]] = {}
            for v in ls.vehicle.getIDList():
                cur[v] = (np.array(ls.vehicle.getPosition(v)), "vehicle")
            for p in ls.person.getIDList():
                road = ls.person.getRoadID(p)
                cur[p] = (np.array(ls.person.getPosition(p)), road)
            # frame-to-frame steps: vehicles anywhere (a lane change is no jump), persons
            # while they walk along one sidewalk
            for a, (x, where) in cur.items():
                if a not in prev:
                    continue
                x0, where0 = prev[a]
                speed = float(np.hypot(*(x - x0))) / dt
                if where == "vehicle":
                    assert speed < 20.0, f"{a} moved {speed * dt:.2f} m in one frame at {now:.1f} s"
                    fastest["vehicle"] = max(fastest["vehicle"], speed)
                elif where == where0 and not where.startswith(":"):
                    assert speed < 3.0, f"{a} moved {speed * dt:.2f} m in one frame on {where}"
                    fastest["person"] = max(fastest["person"], speed)
            prev = cur
            # once a second, right after the focus's check (simulation time on a whole second)
            if round(now / dt) % round(1.0 / dt) or "ego" not in cur:
                continue
            samples += 1
            ego = cur["ego"][0]
            fwd = _heading_unit(ls.vehicle.getAngle("ego"))
            ego_route = ls.vehicle.getRoute("ego")
            ego_rest = set(ego_route[ls.vehicle.getRouteIndex("ego") :])
            n_ahead = n_escorts = 0
            for a, (x, where) in cur.items():
                if not is_own(a):
                    continue
                d = x - ego
                dist, along = float(np.hypot(*d)), float(d @ fwd)
                assert dist <= reach + GONE + 1e-6, f"{a} kept {dist:.1f} m from the ego"
                assert along >= -BEHIND - 1e-6, f"{a} kept {-along:.1f} m behind the ego"
                if where != "vehicle":
                    n_ahead += dist <= reach and along >= 0
                elif (
                    ls.vehicle.getRoute(a)[-1] == ego_route[-1]
                    and ls.vehicle.getRoadID(a) in ego_rest
                    and along > 0
                ):
                    n_escorts += 1  # drives ahead on the ego's way, to the ego's destination
            ahead_counts.append(n_ahead)
            escort_counts.append(n_escorts)
    finally:
        backend.close()
    assert samples >= 50, samples
    assert np.mean(ahead_counts) >= t.focus_pedestrians / 2, ahead_counts
    assert max(escort_counts) <= t.escorts, escort_counts
    assert np.mean(escort_counts) >= 0.5, escort_counts  # escorts exist: the bound is not vacuous
    assert fastest["vehicle"] > 5.0 and fastest["person"] > 0.5, fastest  # things did move


def test_the_ego_camera_of_recorded_scenes_never_jumps(tmp_path):
    """No frame-to-frame camera step beyond the ego's speed cap (a lane change done in one
    step, a re-inserted ego or an uncapped ego would show)."""
    cfg = replace(small_cfg(), n=6, scenes_per_sim=6)
    map_dir = make_map(cfg, tmp_path)
    info, buildings = open_map(map_dir)
    scenes = run_chunk(cfg, 0, map_dir, info, buildings, work_dir=tmp_path)
    assert len(scenes) == 6
    limit = cfg.traffic.ego_speed * cfg.dt * 1.5 + 0.05
    travelled = 0.0
    for sc in scenes:
        assert np.isfinite(sc.ego_pose).all(), sc.scene_id
        step = np.hypot(*np.diff(sc.ego_pose[:, :2], axis=0).T)
        assert step.max() <= limit, (sc.scene_id, float(step.max()), limit)
        travelled += float(step.sum())
    assert travelled > 50.0, travelled  # the ego drove: the bound was exercised


def test_persons_do_not_jump_at_junctions(tmp_path):
    cfg = small_cfg()
    map_dir = make_map(cfg, tmp_path)
    backend = make_backend(cfg, 0, map_dir / "net.net.xml", tmp_path)
    backend.start()
    ls = backend.libsumo
    speeds: list[float] = []
    prev: dict[str, np.ndarray] = {}
    try:
        backend.warm_up(cfg.traffic.warmup)
        for _ in range(int(round(30.0 / cfg.dt))):
            backend.record(1)
            cur = {p: np.array(ls.person.getPosition(p)) for p in ls.person.getIDList()}
            for p, x in cur.items():
                if p in prev:
                    speeds.append(float(np.hypot(*(x - prev[p]))) / cfg.dt)
            prev = cur
    finally:
        backend.close()
    # SUMO's striping model with its defaults moves persons in junction walking areas by up
    # to 3 m in one 0.1 s step (about 4 in 1000 person-steps over 3 m/s, 99.9th percentile
    # 4-6 m/s); with the backend's finer walking-area paths and 1 m stripes a few in 10^4
    # remain (jammed persons that SUMO teleports).
    s = np.array(speeds)
    assert len(s) > 5000
    assert np.percentile(s, 99.9) < 3.0, f"99.9th percentile {np.percentile(s, 99.9):.2f} m/s"
    assert (s > 3.0).mean() < 1e-3, f"{(s > 3.0).sum()} of {len(s)} person-steps over 3 m/s"


# -- 4. the fixed camera watches one junction, where the focus persons gather ----------------
def test_fixed_camera_watches_one_junction_where_focus_persons_gather(tmp_path):
    cfg = replace(small_cfg(mode="static"), n=4, scenes_per_sim=4)
    map_dir = make_map(cfg, tmp_path)
    net = read_net(str(map_dir / "net.net.xml"))
    lights = {
        n.getID(): np.array(n.getCoord()[:2])
        for n in net.getNodes()
        if n.getType() == "traffic_light"
    }
    assert len(lights) >= 2  # a choice to make, so "the same junction" means something
    info, buildings = open_map(map_dir)
    scenes = run_chunk(cfg, 0, map_dir, info, buildings, work_dir=tmp_path)
    assert len(scenes) == 4
    watched = set()
    for sc in scenes:
        cam = sc.ego_pose[0]
        assert np.allclose(sc.ego_pose, cam)  # a fixed camera
        node, dist = min(
            ((k, float(np.hypot(*(xy - cam[:2])))) for k, xy in lights.items()),
            key=lambda kd: kd[1],
        )
        assert dist < 40.0, (sc.scene_id, node, dist)
        to_node = lights[node] - cam[:2]
        off = (np.arctan2(to_node[1], to_node[0]) - cam[3] + np.pi) % (2 * np.pi) - np.pi
        assert abs(off) < np.radians(15), (sc.scene_id, np.degrees(off))  # it looks at it
        watched.add(node)
    assert len(watched) == 1, watched
    junction = lights[watched.pop()]

    dists, per_frame = [], []
    for sc in scenes:
        own = np.array([is_own(a) and a.startswith("ped") for a in sc.agent_id.astype(str)])
        assert own.any(), sc.scene_id
        d = np.hypot(*(sc.pos[:, own, :2] - junction).transpose(2, 0, 1))
        present = sc.present[:, own]
        dists.extend(d[present].tolist())
        per_frame.extend((present & (d <= cfg.camera.radius)).sum(axis=1).tolist())
    assert np.median(dists) < cfg.camera.radius, np.median(dists)
    assert np.mean(per_frame) >= cfg.traffic.focus_pedestrians / 2, np.mean(per_frame)


# -- 5. config errors -----------------------------------------------------------------------
@pytest.mark.parametrize(
    "flags, words",
    [
        (["--min-usable", "bogus"], ["--min-usable", "bogus", "natural"]),
        (["--min-usable", "natural", "--frames", "50"], ["--min-usable", "--frames 50", "200"]),
    ],
)
def test_bad_min_usable_is_one_clear_error(tmp_path, flags, words):
    out = tmp_path / "ds"
    proc = run_generate(["--n", "1", "--warmup", "0", "--quiet", "--out", out, *flags], check=False)
    assert proc.returncode == 2, (proc.returncode, proc.stdout, proc.stderr)
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), proc.stderr
    for word in words:
        assert word in lines[0], (word, lines[0])
    assert not out.exists()  # rejected before anything was simulated or written
    assert proc.stdout == ""


def test_helpers_count_a_hand_made_scene():
    """``hand_usable`` itself on a 3-agent scene worked out on paper."""

    class S:
        pass

    T, w = 6, WindowConfig(t_obs=2, t_pred=2, stride=1, min_visible=1.0, min_truth=0.5)
    sc = S()
    sc.present = np.ones((T, 3), bool)
    sc.visible = np.zeros((T, 3), bool)
    sc.in_front = np.ones((T, 3), bool)
    sc.visible[:, 0] = True  # agent 0 seen throughout
    sc.visible[:4, 1] = True  # agent 1 seen in frames 0-3
    sc.visible[3:, 2] = True  # agent 2 hidden in frames 0-2, then seen
    sc.in_front[:1, 2] = False
    # start 0: in sight {0, 1}, hidden {2} (unseen in 0-1, in front 3 of 4) -> natural;
    #          seen over the window {0, 1}: 2 < 3 -> not masked
    # start 1: in sight {0, 1}, hidden {2} -> natural; seen {0}
    # start 2: in sight {0, 1}, 2 seen at frame 3 so neither -> nothing; seen {0}
    assert hand_usable(sc, w) == {"natural": [0, 1], "masked": []}
    sc.visible[:, 1] = True
    sc.visible[2:, 2] = True
    # start 0: hidden {2} -> natural; seen {0, 1}.  start 1: 2 seen at frame 2 -> nothing.
    # start 2: in sight {0, 1, 2}, nobody hidden; seen {0, 1, 2} -> masked
    assert hand_usable(sc, w) == {"natural": [0], "masked": [2]}
