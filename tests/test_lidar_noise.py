"""A second positioning device (``NoiseConfig.lidar``): JRDB-like lidar centres stored as
``lidar_x``, ``lidar_y``, ``lidar_valid`` beside the phones' ``gps``, on its own streams."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import read_table, run_generate

from simgen.config import GeneratorConfig, apply_preset
from simgen.noise import NoiseConfig, is_noise_column
from simgen.noise.draw import draw_noise
from simgen.noise.spec import parse_noise_spec

UNIT = [{"type": "white", "sigma": 1.0}]


def tracks(T=400, N=30, seed=0):
    rng = np.random.default_rng(seed)
    pos = np.cumsum(rng.normal(0, 0.1, (T, N, 2)), axis=0) + rng.uniform(-50, 50, (1, N, 2))
    types = np.array(["pedestrian"] * 20 + ["vehicle"] * 10, dtype=object)
    heading = np.zeros((T, N))
    return pos, types, heading


def test_the_lidar_draw_is_its_device_error_and_leaves_gps_and_imu_alone():
    pos, types, heading = tracks()
    base = NoiseConfig(imu="phone")
    with_lidar = NoiseConfig(imu="phone", lidar=UNIT)
    a = draw_noise(pos, types, 0.1, base, 3, heading=heading)
    b = draw_noise(pos, types, 0.1, with_lidar, 3, heading=heading)
    # the GPS, its low-rate variants and the IMU are the same draw with the lidar or without
    assert np.array_equal(a.gps, b.gps, equal_nan=True)
    for name, arr in a.extras.items():
        assert np.array_equal(arr, b.extras[name], equal_nan=True), name
    assert set(b.extras) - set(a.extras) == {"lidar_x", "lidar_y", "lidar_valid"}
    e = np.stack([b.extras["lidar_x"], b.extras["lidar_y"]], -1) - pos
    # white noise of sigma 1 m per axis, for every agent type, independent of the GPS error
    assert abs(e.std() - 1.0) < 0.02 and abs(e.mean()) < 0.02
    assert abs(np.corrcoef(e.ravel(), (a.gps - pos).ravel())[0, 1]) < 0.02
    assert b.extras["lidar_valid"].all()
    clean = draw_noise(pos, types, 0.1, NoiseConfig(lidar="clean"), 3, heading=heading)
    assert np.array_equal(np.stack([clean.extras["lidar_x"], clean.extras["lidar_y"]], -1), pos)


def test_the_lidar_device_in_noise_text_and_the_manifest():
    assert parse_noise_spec("pedestrian=phone,lidar=lidar").lidar == "lidar"
    assert parse_noise_spec('{"default": "clean", "lidar": "rtk"}').lidar == "rtk"
    assert parse_noise_spec("pedestrian=phone").lidar is None
    assert all(is_noise_column(c) for c in ("lidar_x", "lidar_y", "lidar_valid"))
    # configurations without one record no lidar key (their manifests are unchanged)
    assert "lidar" not in GeneratorConfig().to_dict()["noise"]
    j = apply_preset(GeneratorConfig(), "jrdb")
    d = j.to_dict()
    assert d["noise"]["lidar"] == [
        {"type": "white", "sigma": 0.05},
        {"type": "gauss_markov", "sigma": 0.03, "tau": 2.0},
    ]
    assert GeneratorConfig.from_dict(d).noise.resolved() == d["noise"]


@pytest.fixture(scope="module")
def jrdb(tmp_path_factory):
    out = tmp_path_factory.mktemp("jrdb-lidar") / "ds"
    flags = ["--preset", "jrdb", "--n", "2", "--scenes-per-sim", "2", "--frames", "60"]
    run_generate([*flags, "--warmup", "30", "--seed", "2", "--out", out])
    return out


def radial(t, name):
    return np.hypot(np.subtract(t[f"{name}_x"], t["x"]), np.subtract(t[f"{name}_y"], t["y"]))


def test_jrdb_stores_phone_gps_and_lidar_centres(jrdb):
    t = read_table(jrdb, "tracks").to_pydict()
    ped = np.array(t["agent_type"]) == "pedestrian"
    assert ped.sum() > 100
    lidar, gps = radial(t, "lidar"), radial(t, "gps")
    # lidar: 5 cm white + 3 cm Gauss-Markov per axis (radial median ~7 cm); phones: metres
    assert 0.04 < np.median(lidar) < 0.12 and np.percentile(lidar, 99.9) < 0.5
    assert np.median(gps[ped]) > 1.0
    assert np.all(t["lidar_valid"])
    scene = read_table(jrdb, "scenes").to_pylist()[0]
    assert json.loads(scene["noise"])["lidar"][0] == {"type": "white", "sigma": 0.05}


def test_renoise_redraws_the_lidar_columns_once(jrdb, tmp_path):
    from simgen.dataset.renoise import renoise

    out = tmp_path / "again"
    renoise(jrdb, out, seed=11)
    before, after = read_table(jrdb, "tracks"), read_table(out, "tracks")
    names = after.column_names
    # the same columns (renoise writes the noise's columns last), the lidar ones once
    assert names.count("lidar_x") == 1 and sorted(names) == sorted(before.column_names)
    a, b = before.to_pydict(), after.to_pydict()
    assert not np.array_equal(a["lidar_x"], b["lidar_x"])
    assert 0.04 < np.median(radial(b, "lidar")) < 0.12
