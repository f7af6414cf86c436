"""Frames between simulator steps (``--frames-per-step``): the interpolation against a batch
worked out by hand, and a SUMO run stepped every other frame against libsumo's getters."""

import math

import numpy as np
import pytest
from conftest import sumo_backend

from simgen.backends.base import FrameBatch
from simgen.backends.substeps import fill_frames, steps_for


def _steps() -> FrameBatch:
    # Three steps 0.2 s apart. "a" is there at every step (a right turn), "b" only at the
    # first (it arrived), "c" from the second on, its heading crossing +-pi.
    rows = [  # step, agent, x, y, heading
        (0, 0, 0.0, 0.0, 0.0),
        (0, 1, 5.0, 5.0, 1.0),
        (1, 0, 2.0, 0.0, math.pi / 2),
        (1, 2, 1.0, 1.0, 3.0),
        (2, 0, 2.0, 4.0, math.pi / 2),
        (2, 2, 3.0, 3.0, -3.0),
    ]
    r = np.array(rows)
    return FrameBatch(
        time=np.array([10.0, 10.2, 10.4]),
        frame=r[:, 0].astype(np.int64),
        agent=r[:, 1].astype(np.int64),
        ids=["a", "b", "c"],
        xy=r[:, 2:4],
        heading=r[:, 4],
        ego=np.full((3, 4), np.nan),
    )


def test_steps_cover_the_frames():
    assert steps_for(5, 2) == 3  # frames 0, 2, 4
    assert steps_for(4, 2) == 3  # frames 0, 2 and one past the last, for frame 3
    assert steps_for(7, 3) == 3
    assert steps_for(200, 1) == 200


def test_frames_between_steps_are_interpolated_as_worked_out_by_hand():
    got = fill_frames(_steps(), 2, 5, 0.1)
    np.testing.assert_allclose(got.time, [10.0, 10.1, 10.2, 10.3, 10.4])
    want = [  # frame, agent, x, y, heading
        (0, 0, 0.0, 0.0, 0.0),
        (0, 1, 5.0, 5.0, 1.0),
        (1, 0, 1.0, 0.0, math.pi / 4),  # "b" is gone by the next step: not at frame 1
        (2, 0, 2.0, 0.0, math.pi / 2),
        (2, 2, 1.0, 1.0, 3.0),
        (3, 0, 2.0, 2.0, math.pi / 2),
        (3, 2, 2.0, 2.0, 3.0 + (2 * math.pi - 6.0) / 2),  # the short way round, past pi
        (4, 0, 2.0, 4.0, math.pi / 2),
        (4, 2, 3.0, 3.0, -3.0),
    ]
    w = np.array(want)
    np.testing.assert_array_equal(got.frame, w[:, 0])
    np.testing.assert_array_equal(got.agent, w[:, 1])
    np.testing.assert_allclose(got.xy, w[:, 2:4], atol=1e-12)
    np.testing.assert_allclose(got.heading, w[:, 4], atol=1e-12)
    assert got.ids == ["a", "b", "c"] and got.ego.shape == (5, 4)


def test_frames_past_the_last_one_are_dropped_and_one_frame_a_step_is_left_alone():
    steps = _steps()
    got = fill_frames(steps, 2, 4, 0.1)
    assert got.n_frames == 4 and got.frame.max() == 3
    np.testing.assert_allclose(got.xy[got.frame == 3], [[2.0, 2.0], [2.0, 2.0]])
    assert fill_frames(steps, 1, 3, 0.2) is steps
    thirds = fill_frames(steps, 3, 7, 0.2 / 3)
    a = thirds.agent == 0
    np.testing.assert_allclose(thirds.xy[a][:4, 0], [0.0, 2 / 3, 4 / 3, 2.0])


def test_sumo_stepped_every_other_frame_reports_its_steps_and_the_midpoints(grid):
    import libsumo

    backend = sumo_backend(grid / "net.net.xml", 0.1, 200.0, 5, every=2)
    backend.start()
    try:
        assert libsumo.simulation.getDeltaT() == pytest.approx(0.2)
        backend.warm_up(60.0)
        assert libsumo.simulation.getTime() == pytest.approx(60.0)
        batch = backend.record(3)  # two steps: frames 0 and 2, frame 1 between them
        want = {}
        for dom in (libsumo.vehicle, libsumo.person):
            for a in dom.getIDList():
                x, y = dom.getPosition(a)
                want[a] = (x, y, math.radians(90.0 - dom.getAngle(a)))
    finally:
        backend.close()
    np.testing.assert_allclose(batch.time, [60.2, 60.3, 60.4])
    rows = {
        f: {batch.ids[a]: (*xy, h) for a, xy, h in zip(*[v[batch.frame == f] for v in (
            batch.agent, batch.xy, batch.heading)], strict=True)}
        for f in range(3)
    }  # fmt: skip
    last = rows[2]  # the camera car's rows become the batch's ``ego``
    assert last.keys() == want.keys() - {"ego"} and len(last) > 5
    for a, r in last.items():  # the last frame is a step: exactly what SUMO reports
        np.testing.assert_allclose(r, want[a], rtol=0, atol=1e-9)
    both = rows[0].keys() & rows[2].keys()
    assert rows[1].keys() == both
    moving = 0
    for a in rows[1]:
        (x0, y0, h0), (x2, y2, h2) = rows[0][a], rows[2][a]
        x1, y1, h1 = rows[1][a]
        assert (x1, y1) == pytest.approx(((x0 + x2) / 2, (y0 + y2) / 2), abs=1e-9)
        turn = (h2 - h0 + math.pi) % (2 * math.pi) - math.pi
        assert h1 == pytest.approx(h0 + turn / 2, abs=1e-9)
        moving += math.hypot(x2 - x0, y2 - y0) > 0.1
    assert moving > 3
    assert np.isfinite(batch.ego).all()  # the camera car at every frame, the middle one too


def test_a_dataset_stepped_every_other_frame_is_whole_and_the_same_on_any_workers(tmp_path):
    import json

    from conftest import assert_same_dataset, read_table, run_generate

    flags = ["--n", "4", "--frames", "30", "--scenes-per-sim", "2", "--warmup", "30",
             "--seed", "3", "--frames-per-step", "2", "--quiet"]  # fmt: skip
    one, two = tmp_path / "one", tmp_path / "two"
    run_generate([*flags, "--workers", "1", "--out", one], timeout=300)
    run_generate([*flags, "--workers", "2", "--out", two], timeout=300)
    assert_same_dataset(one, two)
    config = json.loads((one / "manifest.json").read_text())["config"]
    assert config["traffic"]["frames_per_step"] == 2
    frames = read_table(one, "frames").to_pydict()
    for sid in set(frames["scene_id"]):
        t = np.array(
            [x for s, x in zip(frames["scene_id"], frames["time"], strict=True) if s == sid]
        )
        assert len(t) == 30  # every frame, the interpolated ones too, 0.1 s apart
        np.testing.assert_allclose(np.diff(np.sort(t)), 0.1, atol=1e-9)
    # Odd frames lie between two SUMO steps: where an agent keeps its heading over the three
    # frames, its centre is the midpoint of its centres at the steps either side.
    tr = read_table(one, "tracks").to_pydict()
    rows = {
        (s, a, f): (x, y, h)
        for s, a, f, x, y, h in zip(*[tr[c] for c in ("scene_id", "agent_id", "frame", "x",
                                                       "y", "heading")], strict=True)
    }  # fmt: skip
    checked = 0
    for (s, a, f), (x, y, h) in rows.items():
        before, after = rows.get((s, a, f - 1)), rows.get((s, a, f + 1))
        if f % 2 and before and after and before[2] == h == after[2] and before[:2] != after[:2]:
            assert (x, y) == pytest.approx(
                ((before[0] + after[0]) / 2, (before[1] + after[1]) / 2), abs=1e-9
            )
            checked += 1
    assert checked > 50


def test_a_batch_without_agents_still_has_every_frame():
    empty = FrameBatch(
        time=np.array([1.0, 1.2]),
        frame=np.zeros(0, np.int64),
        agent=np.zeros(0, np.int64),
        ids=[],
        xy=np.zeros((0, 2)),
        heading=np.zeros(0),
        ego=np.full((2, 4), np.nan),
    )
    got = fill_frames(empty, 2, 3, 0.1)
    np.testing.assert_allclose(got.time, [1.0, 1.1, 1.2])
    assert len(got.frame) == 0 and got.xy.shape == (0, 2) and got.ego.shape == (3, 4)
