"""The SUMO backend: the one-simulation guard, start-up failures, maps and traffic."""

from dataclasses import asdict

import numpy as np
import pytest
from conftest import sumo_backend

from simgen.backends.sumo_map import build_map
from simgen.config import BuildingConfig, MapConfig
from simgen.errors import SimgenError
from simgen.maps import load_buildings


def test_second_simulation_in_one_process_is_refused(grid):
    from simgen.backends.sumo import SimulationRunning, running_simulation

    assert running_simulation() is None
    first = sumo_backend(grid / "net.net.xml", 0.1, 30.0, 1)
    first.start()
    try:
        assert running_simulation() == "seed 1"
        second = sumo_backend(grid / "net.net.xml", 0.1, 30.0, 2)
        with pytest.raises(SimulationRunning, match="already running in this process"):
            second.start()
        first.step()  # the first one is untouched
    finally:
        first.close()
    assert running_simulation() is None
    again = sumo_backend(grid / "net.net.xml", 0.1, 30.0, 2)
    again.start()  # sequential restarts are fine
    again.close()


def test_an_unreadable_network_is_a_clear_error(tmp_path, grid):
    bad = tmp_path / "broken.net.xml"
    bad.write_text("<net><edge id=")
    backend = sumo_backend(grid / "net.net.xml", 0.1, 30.0, 1)
    backend.net_file = bad
    with pytest.raises(SimgenError, match="broken.net.xml cannot be read"):
        backend.start()


def test_a_simulator_that_fails_to_start_is_a_clear_error(grid, monkeypatch):
    import libsumo

    def refuse(args):
        raise libsumo.TraCIException("Error: cannot open network")

    monkeypatch.setattr(libsumo, "start", refuse)
    backend = sumo_backend(grid / "net.net.xml", 0.1, 30.0, 1)
    with pytest.raises(SimgenError, match="SUMO did not start"):
        backend.start()
    monkeypatch.undo()
    ok = sumo_backend(grid / "net.net.xml", 0.1, 30.0, 1)
    ok.start()  # the guard was not left set by the failed start
    ok.close()


def test_recording_reports_centres_types_and_the_ego(grid):
    backend = sumo_backend(grid / "net.net.xml", 0.1, 200.0, 4)
    backend.start()
    try:
        backend.warm_up(60.0)
        batch = backend.record(10)
    finally:
        backend.close()
    assert batch.n_frames == 10
    np.testing.assert_allclose(np.diff(batch.time), 0.1, atol=1e-9)
    assert np.isfinite(batch.ego).all()  # the ego drives the whole time
    assert "ego" not in {batch.ids[c] for c in batch.agent}
    kinds = {backend.agent_info(batch.ids[c]).type for c in np.unique(batch.agent)}
    assert {"pedestrian", "vehicle"} <= kinds
    info = backend.agent_info("car17")
    assert (info.type, info.length, info.offset) == ("vehicle", 4.6, 2.3)


def test_recorded_rows_are_what_sumo_reports(grid):
    # The last recorded frame against libsumo's public getters at that moment.
    import gc
    import math

    import libsumo

    backend = sumo_backend(grid / "net.net.xml", 0.1, 200.0, 5)
    backend.start()
    try:
        backend.warm_up(60.0)
        batch = backend.record(12)
        assert gc.isenabled()  # the collector is paused only inside the loop
        gc.disable()
        backend.record(1)
        assert not gc.isenabled()  # ... and a caller's choice is kept
        gc.enable()
        batch = backend.record(3)
        last = batch.frame == batch.n_frames - 1
        got = {
            batch.ids[a]: (x, y, h)
            for a, (x, y), h in zip(
                batch.agent[last], batch.xy[last], batch.heading[last], strict=True
            )
        }
        want = {}
        for dom in (libsumo.vehicle, libsumo.person):
            for a in dom.getIDList():
                if a != "ego":
                    x, y = dom.getPosition(a)
                    want[a] = (x, y, math.radians(90.0 - dom.getAngle(a)))
        ex, ey = libsumo.vehicle.getPosition("ego")
        eh = math.radians(90.0 - libsumo.vehicle.getAngle("ego"))
    finally:
        backend.close()
    assert got.keys() == want.keys() and len(got) > 5
    for a, row in want.items():
        np.testing.assert_allclose(got[a], row, rtol=0, atol=1e-9)
    np.testing.assert_allclose(
        batch.ego[-1], [ex - 2.3 * math.cos(eh), ey - 2.3 * math.sin(eh), 0.0, eh], atol=1e-9
    )


def test_buildings_stay_off_the_roads(grid):
    import shapely

    from simgen.backends.sumo_map import road_lanes

    roads = shapely.union_all(
        [shapely.LineString(s).buffer(w / 2) for s, w, _ in road_lanes(grid / "net.net.xml")]
    )
    buildings = load_buildings(grid)
    assert len(buildings) > 20
    overlap = sum(shapely.Polygon(b.shape).intersection(roads).area for b in buildings)
    assert overlap < 1e-6
    heights = np.array([b.height for b in buildings])
    assert (
        heights.min() >= BuildingConfig().min_height
        and heights.max() <= BuildingConfig().max_height
    )


@pytest.mark.parametrize("kind", ["spider", "rand"])
def test_other_network_kinds_build_with_a_geo_reference(tmp_path, kind):
    cfg = MapConfig(kind=kind)
    d = build_map(tmp_path / kind, 3, **asdict(cfg), buildings=asdict(BuildingConfig()))
    text = (d / "net.net.xml").read_text()
    assert "+proj=tmerc" in text and "walkingarea" in text
