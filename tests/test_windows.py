"""Windows and the window index, against windows worked out by hand on a tiny scene.

The hand scene: T = 12 frames, windows of t_obs = 4 + t_pred = 4 frames every 2 frames
(starts 0, 2, 4), min_visible 0.75 (3 of 4 observed frames, 6 of the 8 window frames),
min_truth 0.5 (4 of 8 frames in front), 2 in sight + 1 out of sight needed. Five agents:

    a  present 0-11, visible 0-11
    b  present 0-11, visible 0-5
    c  present 0-11, never visible, in front 0-6
    d  present 3-11, visible 3-11
    e  present 0-11, visible 2-11

start:           0          2          4
in_sight      a b        a b e      a d e
hidden        c          c          -      (c in front 7 of 8, 5 of 8, 3 of 8 frames)
seen          a b e      a e        a d e
natural       in ab/c    in abe/c   unusable
masked        usable     unusable   usable  (one of the seen drawn out of sight)
"""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from conftest import leftover_tmp

from simgen.dataset import Dataset, write_shard
from simgen.errors import SimgenError
from simgen.scene import Scene
from simgen.window_cut import Normalisation, cut_window, scene_windows
from simgen.window_index import FLOAT_FIELDS, SplitConfig, WindowIndex
from simgen.windows import WindowConfig, choose, classify, classify_scene, count_usable

CFG = WindowConfig(t_obs=4, t_pred=4, stride=2, min_visible=0.75, min_truth=0.5)
IDS = ["a", "b", "c", "d", "e"]
T = 12


def frames(*ranges: tuple[int, int]) -> np.ndarray:
    out = np.zeros(T, dtype=bool)
    for lo, hi in ranges:
        out[lo : hi + 1] = True
    return out


def hand_masks() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(T, 5) present, visible, in_front of agents a..e as in the module docstring."""
    present = np.stack(
        [frames((0, 11)), frames((0, 11)), frames((0, 11)), frames((3, 11)), frames((0, 11))], 1
    )
    visible = np.stack(
        [frames((0, 11)), frames((0, 5)), frames(), frames((3, 11)), frames((2, 11))], 1
    )
    in_front = np.stack([frames((0, 11))] * 2 + [frames((0, 6))] + [frames((0, 11))] * 2, 1)
    return present, visible, in_front & present


def hand_scene(scene_id: int = 0, order: list[int] | None = None) -> Scene:
    """A scene with the hand masks and distinct made-up values everywhere (agents in
    ``order`` of columns, a..e by default)."""
    order = order or list(range(5))
    present, visible, in_front = (m[:, order] for m in hand_masks())
    N = len(order)
    rng = np.random.default_rng(scene_id)
    f = (np.arange(T)[:, None] + 100 * np.array(order)[None, :]).astype(np.float64)

    def absent(a: np.ndarray, fill=np.nan) -> np.ndarray:
        a = a.copy()
        a[~present] = fill
        return a

    pos = absent(np.stack([f, f + 0.5, np.zeros_like(f)], axis=2))
    center = absent(np.stack([f * 3, f * 2], axis=2))
    # Projections exist nearer than the near plane too (as in real data): the window masks them.
    box = absent(np.stack([f, f + 1, f + 2, f + 3], axis=2))
    K = np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]])
    ext = np.tile(np.eye(4)[:3], (T, 1, 1)) + np.arange(T)[:, None, None] * 0.01
    return Scene(
        scene_id=scene_id,
        seed=1,
        backend="sumo",
        map="hand",
        fps=10.0,
        image_size=(640, 480),
        K=K,
        lat0=0.0,
        lon0=0.0,
        noise={"seed": 1},
        time=np.arange(T) / 10.0,
        ego_pose=np.stack([np.arange(T) * 2.0, np.arange(T) * -1.0] + [np.zeros(T)] * 4, 1),
        extrinsic=ext,
        P=K @ ext,
        agent_id=np.array([IDS[k] for k in order], dtype=object),
        agent_type=np.array([["pedestrian", "vehicle"][k % 2] for k in order], dtype=object),
        size=np.tile([4.0, 2.0, 1.5], (N, 1)),
        pos=pos,
        heading=absent(f * 0.01),
        present=present,
        gps=absent(pos[..., :2] + rng.normal(0, 1, (T, N, 2))),
        gps_valid=absent(np.ones((T, N), dtype=bool), False) & (np.arange(T)[:, None] != 5),
        latlon=absent(pos[..., :2] * 1e-5),
        box2d=box,
        center2d=center,
        depth=absent(np.where(in_front, 10.0, -1.0)),
        in_front=in_front,
        in_fov=visible,
        occlusion=absent(np.zeros((T, N))),
        visible=visible,
        near=0.5,
        far=60.0,
        max_occlusion=0.5,
    )


def write_dataset(root: Path, scenes: list[Scene]) -> Path:
    """A one-shard dataset of hand-made scenes."""
    rec = write_shard(root, 0, scenes)
    manifest = {
        "format": "ost-sim",
        "format_version": 1,
        "config": {"camera": {"near": 0.5, "far": 60.0, "max_occlusion": 0.5}},
        "map_dir": "maps/hand",
        "shards": [rec],
        "complete": True,
    }
    (root / "manifest.json").write_text(json.dumps(manifest))
    return root


def ids(group) -> list[str]:
    return [str(a) for a in group.agent_id[group.mask]]


def test_classify_by_hand():
    cl = classify(*hand_masks(), CFG)
    assert cl.starts.tolist() == [0, 2, 4]

    def named(m):
        return [[IDS[i] for i in np.flatnonzero(row)] for row in m]

    assert named(cl.in_sight) == [["a", "b"], ["a", "b", "e"], ["a", "d", "e"]]
    assert named(cl.hidden) == [["c"], ["c"], []]
    assert named(cl.seen) == [["a", "b", "e"], ["a", "e"], ["a", "d", "e"]]
    assert cl.usable("natural", CFG).tolist() == [True, True, False]
    assert cl.usable("masked", CFG).tolist() == [True, False, True]
    assert count_usable(hand_scene(), "natural", CFG) == 2


def test_choose_by_hand():
    cl = classify(*hand_masks(), CFG)
    agent_id = np.array(IDS, dtype=object)
    c0 = choose(cl, 0, agent_id, "natural", CFG, 0, 0)
    c1 = choose(cl, 1, agent_id, "natural", CFG, 0, 0)
    assert c0.in_sight.tolist() == [0, 1] and c0.out_of_sight.tolist() == [2]
    assert c1.in_sight.tolist() == [0, 1, 4] and c1.out_of_sight.tolist() == [2]
    # Two in-sight slots: e (last in id order) is dropped and counted.
    small = dataclasses.replace(CFG, max_in_sight=2)
    c1 = choose(cl, 1, agent_id, "natural", small, 0, 0)
    assert c1.in_sight.tolist() == [0, 1] and c1.dropped_in_sight == 1
    # masked at start 4: one of the seen a, d, e, drawn by numpy's generator seeded from
    # (seed, scene_id, t0); the other in-sight ones stay in sight.
    for seed in range(6):
        pick = ["a", "d", "e"][np.random.default_rng([seed, 7, 4]).choice(3, 1, replace=False)[0]]
        c = choose(cl, 2, agent_id, "masked", CFG, seed, 7)
        assert [IDS[i] for i in c.out_of_sight] == [pick]
        assert [IDS[i] for i in c.in_sight] == [x for x in ["a", "d", "e"] if x != pick]


def test_masked_targets_by_hand():
    """masked_targets=2: two of the seen a, d, e drawn (numpy's generator from (seed,
    scene_id, t0)), the third in sight; a window then needs 2 + 2 agents seen, so the start
    with three seen agents is usable with one target and not with two."""
    two = dataclasses.replace(CFG, masked_targets=2, max_out_of_sight=2).validate()
    cl = classify(*hand_masks(), CFG)
    agent_id = np.array(IDS, dtype=object)
    for seed in range(6):
        drawn = np.random.default_rng([seed, 7, 4]).choice(3, 2, replace=False)
        picks = sorted(["a", "d", "e"][k] for k in drawn)
        c = choose(cl, 2, agent_id, "masked", two, seed, 7)
        assert [IDS[i] for i in c.out_of_sight] == picks
        assert [IDS[i] for i in c.in_sight] == [x for x in ["a", "d", "e"] if x not in picks]
    n_seen = cl.seen.sum(axis=1)
    assert n_seen[2] == 3
    assert cl.usable("masked", CFG)[2] and not cl.usable("masked", two)[2]
    assert (cl.usable("masked", two) == (n_seen >= 4)).all()
    for bad in (0, 3):
        with pytest.raises(SimgenError, match="masked_targets"):
            dataclasses.replace(two, masked_targets=bad).validate()


def test_masked_is_reproducible_and_depends_on_seed():
    sc = hand_scene()
    draws = {}
    for seed in range(8):
        a = [ids(w.out_of_sight) for w in scene_windows(sc, "masked", CFG, seed)]
        b = [ids(w.out_of_sight) for w in scene_windows(sc, "masked", CFG, seed)]
        assert a == b and len(a) == 2
        draws[seed] = tuple(map(tuple, a))
    assert len(set(draws.values())) > 1, "the seed changes nothing"


def test_choice_does_not_depend_on_agent_order():
    ref = scene_windows(hand_scene(), "masked", CFG, 3)
    for order in ([4, 3, 2, 1, 0], [2, 0, 4, 1, 3]):
        got = scene_windows(hand_scene(order=order), "masked", CFG, 3)
        assert [ids(w.out_of_sight) for w in got] == [ids(w.out_of_sight) for w in ref]
        assert [ids(w.in_sight) for w in got] == [ids(w.in_sight) for w in ref]


def test_window_arrays_by_hand():
    sc = hand_scene()
    w0, w2 = scene_windows(sc, "natural", CFG)
    assert (w0.t0, w2.t0) == (0, 2) and w2.frames.tolist() == list(range(2, 10))
    assert ids(w2.in_sight) == ["a", "b", "e"] and ids(w2.out_of_sight) == ["c"]
    assert w2.in_sight.agent_id.shape == (16,) and w2.out_of_sight.agent_id.shape == (8,)
    assert w2.in_sight.agent_type[:3].tolist() == ["pedestrian", "vehicle", "pedestrian"]
    assert w2.in_sight.pos.shape == (8, 16, 3) and w2.out_of_sight.center2d.shape == (8, 8, 2)
    # e (column 4) at window frame 3 = scene frame 5: its made-up values.
    f = 5 + 400.0
    assert w2.in_sight.pos[3, 2].tolist() == [f, f + 0.5, 0.0]
    assert w2.in_sight.center2d[3, 2].tolist() == [3 * f, 2 * f]
    assert w2.in_sight.box2d[3, 2].tolist() == [f, f + 1, f + 2, f + 3]
    assert w2.in_sight.gps[3, 2].tolist() == sc.gps[5, 4].tolist()
    assert not w2.in_sight.gps_valid[3].any()  # frame 5 has no fix
    # b is visible up to frame 5 (window frame 3), present throughout.
    assert w2.in_sight.visible[:, 1].tolist() == [True] * 4 + [False] * 4
    assert w2.in_sight.present[:, 1].all() and not w2.in_sight.present[:, 3:].any()
    # c, out of sight: in front at frames 2-6 (window 0-4); truth masked after.
    c = w2.out_of_sight
    assert c.visual_valid[:, 0].tolist() == [True] * 5 + [False] * 3
    assert np.isnan(c.center2d[5:, 0]).all() and c.center2d[4, 0].tolist() == [3 * 206.0, 2 * 206.0]
    assert c.pos[7, 0].tolist() == [209.0, 209.5, 0.0]  # the exact position is always given
    assert np.isnan(c.pos[:, 1:]).all() and not c.mask[1:].any() and c.agent_id[1] == ""
    np.testing.assert_array_equal(w2.P, sc.P[2:10])
    np.testing.assert_array_equal(w2.K, sc.K)
    assert w2.image_size == (640, 480) and w2.time[0] == 0.2


def test_normalisation_round_trips():
    norm = Normalisation((100, 50), (10.0, 20.0), 5.0)
    assert norm.unit_pixels(np.array([50.0, 25.0])).tolist() == [0.5, 0.5]
    assert norm.unit_pixels(np.array([10.0, 5.0, 100.0, 50.0])).tolist() == [0.1, 0.1, 1, 1]
    assert norm.unit_metres(np.array([15.0, 20.0])).tolist() == [1.0, 0.0]
    assert norm.unit_metres(np.array([15.0, 20.0, 5.0])).tolist() == [1.0, 0.0, 1.0]
    rng = np.random.default_rng(0)
    for k in (2, 4):
        a = rng.normal(0, 500, (3, 7, k))
        np.testing.assert_allclose(norm.pixels(norm.unit_pixels(a)), a, rtol=1e-12)
    for k in (2, 3):
        a = rng.normal(0, 500, (3, 7, k))
        np.testing.assert_allclose(norm.metres(norm.unit_metres(a)), a, rtol=1e-12)
    w = scene_windows(hand_scene(), "natural", CFG)[1]
    assert w.norm.origin == (2.0 * 5, -1.0 * 5)  # the camera at the last observed frame, 5
    assert w.norm.scale == CFG.gps_scale and w.norm.image_size == (640, 480)
    unit = w.normalised()
    back = w.norm.pixels(unit["out_center2d"].astype(np.float64))
    np.testing.assert_allclose(back, w.out_of_sight.center2d, rtol=1e-6)  # float32 units
    np.testing.assert_allclose(w.norm.metres(unit["in_gps"]), w.in_sight.gps, rtol=1e-6)


def test_index_by_hand(tmp_path):
    scenes = [hand_scene(0), hand_scene(1)]
    root = write_dataset(tmp_path / "ds", scenes)
    index = WindowIndex(root, "natural", CFG)
    got = [
        (sid, t0, c.in_sight.tolist(), c.out_of_sight.tolist())
        for sid, t0, c in map(index.entry, range(len(index)))
    ]
    assert got == [
        (0, 0, [0, 1], [2]),
        (0, 2, [0, 1, 4], [2]),
        (1, 0, [0, 1], [2]),
        (1, 2, [0, 1, 4], [2]),
    ]
    masked = WindowIndex(root, "masked", CFG, seed=4)
    assert [masked.entry(k)[:2] for k in range(len(masked))] == [(0, 0), (0, 4), (1, 0), (1, 4)]
    for idx, proto, seed in ((index, "natural", 0), (masked, "masked", 4)):
        by_scene = {sc.scene_id: scene_windows(sc, proto, CFG, seed) for sc in scenes}
        flat = [w for sid in (0, 1) for w in by_scene[sid]]
        assert len(flat) == len(idx)
        for k, want in enumerate(flat):
            assert_window_equal(idx[k], want)


def assert_window_equal(a, b) -> None:
    for f in dataclasses.fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if f.name in ("in_sight", "out_of_sight"):
            for g in dataclasses.fields(x):
                u, v = np.asarray(getattr(x, g.name)), np.asarray(getattr(y, g.name))
                assert u.shape == v.shape, g.name
                if u.dtype.kind == "f":
                    np.testing.assert_array_equal(u, v, err_msg=f"{f.name}.{g.name}")
                else:
                    assert u.astype(str).tolist() == v.astype(str).tolist(), f"{f.name}.{g.name}"
        elif isinstance(x, np.ndarray):
            np.testing.assert_array_equal(x, y, err_msg=f.name)
        else:
            assert x == y, f.name


TINY_CFG = WindowConfig(t_obs=8, t_pred=8, stride=2, min_visible=0.5)


@pytest.mark.parametrize("protocol", ["natural", "masked"])
def test_index_counts_what_classify_counts(tiny_dataset, tmp_path, protocol):
    ds = Dataset(tiny_dataset)
    index = WindowIndex(ds, protocol, TINY_CFG, index_dir=tmp_path)
    per_scene = {sid: count_usable(ds.scene(sid), protocol, TINY_CFG) for sid in ds.scene_ids}
    assert sum(per_scene.values()) > 0, "the tiny dataset should hold windows"
    got = {sid: 0 for sid in ds.scene_ids}
    for k in range(len(index)):
        got[index.entry(k)[0]] += 1
    assert got == per_scene


def test_index_windows_are_the_scenes_arrays(tiny_dataset, tmp_path):
    ds = Dataset(tiny_dataset)
    index = WindowIndex(ds, "natural", TINY_CFG, index_dir=tmp_path)
    L = TINY_CFG.length
    for k in range(len(index)):
        sid, t0, choice = index.entry(k)
        sc, w = ds.scene(sid), index[k]
        assert_window_equal(w, cut_window(sc, t0, choice, "natural", TINY_CFG))
        col = {a: j for j, a in enumerate(sc.agent_id.astype(str))}
        cl = classify_scene(sc, TINY_CFG)
        wi = int(np.flatnonzero(cl.starts == t0)[0])
        for group, rule in ((w.in_sight, cl.in_sight), (w.out_of_sight, cl.hidden)):
            for slot, a in enumerate(group.agent_id[group.mask]):
                j = col[a]
                assert rule[wi, j]
                fr = slice(t0, t0 + L)
                np.testing.assert_array_equal(group.pos[:, slot], sc.pos[fr, j])
                np.testing.assert_array_equal(group.gps[:, slot], sc.gps[fr, j])
                assert group.gps_valid[:, slot].tolist() == sc.gps_valid[fr, j].tolist()
                truth = sc.in_front[fr, j]
                np.testing.assert_array_equal(
                    group.center2d[truth, slot], sc.center2d[fr, j][truth]
                )
                assert np.isnan(group.center2d[~truth, slot]).all()
                assert group.agent_type[slot] == sc.agent_type[j]
        np.testing.assert_array_equal(w.P, sc.P[t0 : t0 + L])


def test_scene_windows_are_the_scenes_windows_in_order(tiny_dataset, tmp_path):
    """scene_range / scene_windows (the env's per-scene reads) give each scene's windows:
    the index's positions of that scene found by a scan, cut as in-memory scenes cut them."""
    ds = Dataset(tiny_dataset)
    for protocol in ("natural", "masked"):
        index = WindowIndex(ds, protocol, TINY_CFG, index_dir=tmp_path)
        for view in (index, index.split("train")):
            entries = [view.entry(k) for k in range(len(view))]
            for sid in ds.scene_ids:
                ks = [k for k, e in enumerate(entries) if e[0] == sid]
                assert list(view.scene_range(sid)) == ks
                windows = view.scene_windows(sid)
                assert len(windows) == len(ks)
                for j, k in enumerate(ks):
                    _, t0, choice = entries[k]
                    want = cut_window(ds.scene(sid), t0, choice, protocol, TINY_CFG)
                    assert_window_equal(windows[j], want)
        assert len(index.scene_range(10**9)) == 0 and len(index.scene_windows(-1)) == 0


def test_scene_windows_gather_any_windows_at_once(tiny_dataset, tmp_path):
    """gather (the env's read of a scene's windows at once, copying only the track rows they
    use) gives each window's arrays as an in-memory scene cuts them, in any order, repeats
    included."""
    ds = Dataset(tiny_dataset)
    for protocol in ("natural", "masked"):
        index = WindowIndex(ds, protocol, TINY_CFG, index_dir=tmp_path)
        for sid in index.scene_ids():
            sw, sc = index.scene_windows(int(sid)), ds.scene(int(sid))
            js = [*range(len(sw))][::-1] + [0]
            t0, cols, used, fl, bl = sw.gather(js)
            for n, j in enumerate(js):
                _, start, choice = index.entry(sw.ks[j])
                w = cut_window(sc, start, choice, protocol, TINY_CFG)
                assert t0[n] == start and used[n].sum() == w.in_sight.n + w.out_of_sight.n

                def joint(name: str, w=w) -> np.ndarray:
                    return np.concatenate(
                        [getattr(w.in_sight, name), getattr(w.out_of_sight, name)], 1
                    )

                for name, (a, b) in FLOAT_FIELDS.items():
                    np.testing.assert_array_equal(fl[n, ..., a:b], joint(name))
                for c, name in enumerate(("present", "visible", "visual_valid", "gps_valid")):
                    np.testing.assert_array_equal(bl[n, ..., c], joint(name))


def test_split_by_scene():
    split = SplitConfig(seed=3)
    sids = np.arange(20000)
    got = split.assign(sids)
    assert np.bincount(got).tolist() == pytest.approx([16000, 2000, 2000], rel=0.05)
    assert split.assign(np.array([17, 5])).tolist() == [got[17], got[5]]  # each scene alone
    assert (SplitConfig(seed=4).assign(sids) != got).mean() > 0.2
    with pytest.raises(SimgenError, match="sum to 1"):
        SplitConfig(train=0.8, valid=0.3, test=0.1).validate()


def test_index_splits_hold_no_scene_twice(tiny_dataset, tmp_path):
    index = WindowIndex(
        tiny_dataset,
        "natural",
        TINY_CFG,
        split=SplitConfig(0.5, 0.25, 0.25, seed=1),
        index_dir=tmp_path,
    )
    parts = {name: index.split(name) for name in ("train", "valid", "test")}
    sets = {name: set(p.scene_ids().tolist()) for name, p in parts.items()}
    assert sum(len(p) for p in parts.values()) == len(index)
    assert sets["train"].isdisjoint(sets["valid"]) and sets["train"].isdisjoint(sets["test"])
    assert sets["valid"].isdisjoint(sets["test"])
    assert set().union(*sets.values()) == set(index.scene_ids().tolist())
    counts = index.counts()
    assert counts["windows"] == {name: len(p) for name, p in parts.items()}
    assert counts["scenes"] == {name: len(s) for name, s in sets.items()}
    for name, p in parts.items():
        assert all(
            index.split_config.assign(np.array([p.entry(k)[0]]))[0]
            == ["train", "valid", "test"].index(name)
            for k in range(len(p))
        )
    with pytest.raises(SimgenError, match="unknown split"):
        index.split("dev")


def test_index_file_is_reused_and_rebuilt_when_stale(tiny_dataset, tmp_path):
    root = tmp_path / "ds"
    shutil.copytree(tiny_dataset, root)
    first = WindowIndex(root, "natural", TINY_CFG)
    assert first.built and first.path.parent == root / "windows" and first.path.is_file()
    again = WindowIndex(root, "natural", TINY_CFG)
    assert not again.built and again.path == first.path and len(again) == len(first)
    assert WindowIndex(root, "natural", dataclasses.replace(TINY_CFG, stride=4)).built
    # A file that is not an index, or one made for another key, is rebuilt in place.
    first.path.write_bytes(b"not parquet")
    assert WindowIndex(root, "natural", TINY_CFG).built
    table = pq.read_table(first.path)
    pq.write_table(
        table.replace_schema_metadata({b"simgen.window_index": b'{"key": "x"}'}), first.path
    )
    assert WindowIndex(root, "natural", TINY_CFG).built
    assert not WindowIndex(root, "natural", TINY_CFG).built
    # The dataset changes (a shard rewritten, its checksum with it): a new index.
    manifest = json.loads((root / "manifest.json").read_text())
    rec = manifest["shards"][1]["files"]["tracks"]
    shard = root / rec["path"]
    pq.write_table(pq.read_table(shard), shard, compression="gzip")
    from simgen.dataset import sha256

    rec["sha256"] = sha256(shard)
    (root / "manifest.json").write_text(json.dumps(manifest))
    fresh = WindowIndex(root, "natural", TINY_CFG)
    assert fresh.built and fresh.path != first.path and len(fresh) == len(first)
    assert not leftover_tmp(root)


def test_bad_settings_are_named(tiny_dataset, tmp_path):
    with pytest.raises(SimgenError, match="unknown protocol"):
        WindowIndex(tiny_dataset, "random", index_dir=tmp_path)
    with pytest.raises(SimgenError, match="max_in_sight"):
        WindowConfig(max_in_sight=1).validate()
    with pytest.raises(SimgenError, match="max_out_of_sight"):
        WindowConfig(max_out_of_sight=0).validate()
    with pytest.raises(IndexError):
        WindowIndex(tiny_dataset, "natural", TINY_CFG, index_dir=tmp_path)[10**6]
