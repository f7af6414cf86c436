"""Noise models against their own parameters, over long samples with fixed seeds.

Tolerances are stated per test; they sit at >= 4 standard errors of the estimate, so a
correct model fails them with negligible probability (and the seeds are fixed anyway).
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from simgen.backends.base import Building
from simgen.errors import SimgenError
from simgen.noise import (
    DEFAULT_BY_TYPE,
    PRESETS,
    GpsNoise,
    NoiseConfig,
    NoiseContext,
    draw_noise,
    parse_noise_spec,
)
from simgen.noise.fixes import Dropout, LowRate
from simgen.noise.models import Drift, GaussMarkov, Nlos, Spikes, WhiteGaussian
from simgen.noise.registry import model_from_spec
from simgen.noise.settings import (
    HORIZON,
    SCALE,
    SweepConfig,
    SweepSetting,
    injected_models,
    parse_setting,
)


def rng(seed: int = 0) -> np.random.Generator:
    return np.random.default_rng(seed)


def runs(mask: np.ndarray) -> np.ndarray:
    """Lengths of the runs of True along axis 0, over all columns."""
    padded = np.concatenate(
        [np.zeros((1, mask.shape[1]), bool), mask, np.zeros((1, mask.shape[1]), bool)]
    )
    d = np.diff(padded.astype(np.int8), axis=0)
    starts, ends = np.nonzero(d.T == 1), np.nonzero(d.T == -1)
    return ends[1] - starts[1]


# -- additive models ---------------------------------------------------------------------
def test_white_mean_and_sigma():
    sigma, n = 1.7, 200_000 * 2
    e = WhiteGaussian(sigma).sample(20_000, 10, 0.1, rng(1))
    assert e.shape == (20_000, 10, 2)
    assert abs(e.mean()) < 4 * sigma / np.sqrt(n)  # 4 standard errors
    assert e.std() == pytest.approx(sigma, rel=0.01)  # SE of sigma ~ 0.16 %


def test_gauss_markov_mean_sigma_and_autocorrelation_at_tau():
    sigma, tau, dt = 2.0, 20.0, 1.0
    T, N = 20_000, 40
    e = GaussMarkov(sigma, tau).sample(T, N, dt, rng(2))
    # ~T * N / (2 tau) = 20,000 independent samples per axis: SE of the mean ~0.014 sigma.
    assert abs(e.mean()) < 0.1 * sigma
    assert e.std() == pytest.approx(sigma, rel=0.03)
    lag = int(tau / dt)
    x = e - e.mean(axis=0)
    rho = (x[lag:] * x[:-lag]).mean() / (x * x).mean()
    assert rho == pytest.approx(np.exp(-1), abs=0.03)
    rho2 = (x[2 * lag :] * x[: -2 * lag]).mean() / (x * x).mean()
    assert rho2 == pytest.approx(np.exp(-2), abs=0.03)


def test_gauss_markov_is_stationary_from_the_first_frame():
    e = GaussMarkov(3.0, 60.0).sample(50, 40_000, 0.1, rng(3))
    assert e[0].std() == pytest.approx(3.0, rel=0.02)
    assert e[-1].std() == pytest.approx(3.0, rel=0.02)


def test_drift_variance_grows_linearly_in_time():
    sigma, dt = 0.3, 0.1
    e = Drift(sigma).sample(400, 20_000, dt, rng(4))
    assert np.all(e[0] == 0)
    t = np.arange(400) * dt
    var = e.var(axis=(1, 2))
    # 40,000 samples per frame: the sample variance has ~0.7 % relative SE.
    np.testing.assert_allclose(var[1:], sigma**2 * t[1:], rtol=0.04)
    slope = np.polyfit(t, var, 1)[0]
    assert slope == pytest.approx(sigma**2, rel=0.02)
    assert e[-1].std() == pytest.approx(sigma * np.sqrt(t[-1]), rel=0.02)


def test_spike_rate_and_magnitude_single_frame():
    rate, magnitude, dt = 0.05, 12.0, 0.1
    m = Spikes(rate=rate, magnitude=magnitude, duration=dt)  # one-frame spikes: each is an onset
    e = m.sample(50_000, 20, dt, rng(5))
    norm = np.linalg.norm(e, axis=2)
    on = norm > 0
    expected = rate * 50_000 * 20 * dt  # 5,000 onsets, SE ~1.4 %
    assert on.sum() == pytest.approx(expected, rel=0.06)
    np.testing.assert_allclose(norm[on], magnitude, rtol=1e-12)
    # directions uniform: the mean offset vanishes
    assert np.abs(e[on].mean(axis=0)).max() < 0.1 * magnitude


def test_spike_duration_and_rms():
    rate, magnitude, duration, dt = 0.02, 10.0, 1.5, 0.1
    m = Spikes(rate=rate, magnitude=magnitude, duration=duration)
    e = m.sample(100_000, 10, dt, rng(6))
    norm = np.linalg.norm(e, axis=2)
    lengths = runs(norm > 0)
    # Overlaps are rare (rate * duration = 3 %): most runs are exactly one spike long.
    assert np.median(lengths) == m.frames(dt) == 15
    isolated = np.isclose(norm[norm > 0], magnitude)
    assert isolated.mean() > 0.9
    # Mean square per axis = magnitude**2 / 2 * rate * duration (overlaps included).
    assert (e**2).mean() == pytest.approx(magnitude**2 / 2 * rate * duration, rel=0.1)


def test_dropout_fraction_and_mean_burst_length():
    fraction, burst, dt = 0.1, 2.0, 0.1
    valid = Dropout(fraction=fraction, burst=burst).valid(40_000, 50, dt, rng(7))
    lost = ~valid
    # ~10,000 bursts: SE of the fraction ~1.4 % relative, of the burst mean ~1 %.
    assert lost.mean() == pytest.approx(fraction, rel=0.05)
    assert runs(lost).mean() == pytest.approx(burst / dt, rel=0.05)
    good = runs(valid)
    assert good.mean() == pytest.approx(burst / dt * (1 - fraction) / fraction, rel=0.05)


def test_dropout_loss_probabilities_per_state():
    d = Dropout(fraction=0.3, burst=1.0, loss_good=0.05, loss_bad=0.6)
    lost = ~d.valid(40_000, 20, 0.1, rng(8))
    assert lost.mean() == pytest.approx(0.3 * 0.6 + 0.7 * 0.05, rel=0.03)


# -- low-rate sampling -------------------------------------------------------------------
def _lowrate_draw(mode: str):
    T, N, dt = 300, 5, 0.1
    time = 60.0 + np.arange(T) * dt
    t = time[:, None]
    pos = np.stack([1.4 * t + np.arange(N), 3 * np.sin(t + np.arange(N))], axis=-1)
    present = np.ones((T, N), bool)
    present[:37, 0] = False  # agent 0 appears mid-period
    pos[~present] = np.nan
    dev = GpsNoise.from_spec(
        [
            {"type": "gauss_markov", "sigma": 2.0, "tau": 10.0},
            {"type": "lowrate", "hz": 1.0, "mode": mode},
        ]
    )
    d = dev.draw(NoiseContext(pos, present, time, dt), rng(9))
    return pos, present, time, d


@pytest.mark.parametrize("mode", ["hold", "nearest", "interp"])
def test_low_rate_fixes_equal_the_1hz_fixes_at_sample_times(mode):
    pos, present, time, d = _lowrate_draw(mode)
    epoch = d.epoch
    fix = pos + d.error  # what the receiver measures at every frame
    k = np.round(time * 1.0, 6)
    assert np.array_equal(epoch[:, 1], np.isclose(k, np.round(k)))  # whole seconds
    assert epoch[:, 1].sum() == 30
    for xy, _ in (d.nearest, d.interp, (d.gps, d.valid)):
        np.testing.assert_array_equal(xy[epoch], fix[epoch])
    # gps - pos is exactly the drawn error at fix epochs
    np.testing.assert_allclose((d.gps - pos)[epoch], d.error[epoch], atol=1e-9)


def test_low_rate_hold_nearest_interp_between_fixes():
    pos, present, time, d = _lowrate_draw("hold")
    fix = pos + d.error
    e = np.flatnonzero(d.epoch[:, 1])
    a, b = e[3], e[4]
    for t in range(a, b):
        np.testing.assert_array_equal(d.gps[t, 1], fix[a, 1])  # held
        w = (time[t] - time[a]) / (time[b] - time[a])
        np.testing.assert_allclose(
            d.interp[0][t, 1], fix[a, 1] + w * (fix[b, 1] - fix[a, 1]), atol=1e-12
        )
        near = a if time[t] - time[a] <= time[b] - time[t] + 1e-9 else b  # ties: earlier
        np.testing.assert_array_equal(d.nearest[0][t, 1], fix[near, 1])
    # before an agent's first fix, every variant holds that first fix
    first = np.flatnonzero(d.epoch[:, 0])[0]
    assert first >= 37
    np.testing.assert_array_equal(
        d.gps[37:first, 0], np.repeat(fix[first : first + 1, 0], first - 37, 0)
    )
    assert not d.valid[:37, 0].any()


# -- the scene draw ------------------------------------------------------------------------
def _scene(T=120, N=6, seed=0):
    r = rng(seed)
    pos = np.cumsum(r.normal(0, 0.2, (T, N, 2)), axis=0) + r.uniform(-50, 50, (1, N, 2))
    heading = np.cumsum(r.normal(0, 0.05, (T, N)), axis=0)
    present = np.ones((T, N), bool)
    present[:10, 0] = present[-20:, 1] = False
    pos[~present] = np.nan
    heading[~present] = np.nan
    types = np.array(
        ["pedestrian", "vehicle", "pedestrian", "bus", "vehicle", "bicycle"], dtype=object
    )[:N]
    return pos, heading, present, types


def test_gps_minus_pos_is_the_drawn_error_and_nan_where_absent():
    pos, heading, present, types = _scene()
    cfg = NoiseConfig(by_type={"pedestrian": "phone"}, default="vehicle-gnss", imu="phone")
    d = draw_noise(pos, types, 0.1, cfg, 42, present=present, heading=heading)
    full = types != "pedestrian"  # full-rate devices: every frame
    np.testing.assert_allclose((d.gps - pos)[present & full], d.error[present & full], atol=1e-9)
    fix = d.extras["gps_fix"]
    np.testing.assert_allclose((d.gps - pos)[fix], d.error[fix], atol=1e-9)
    assert np.isnan(d.gps[~present]).all() and not d.gps_valid[~present].any()
    assert np.isfinite(d.gps[present]).all()
    assert list(d.extras) == [c for c, _ in cfg.extra_columns()]
    assert np.isnan(d.extras["imu_acc_x"][~present]).all()


def _stream(name: str) -> int:
    """An agent type's stream as draw.py documents it: first 8 bytes, little-endian."""
    return int.from_bytes(name.encode()[:8].ljust(8, b"\0"), "little")


def test_a_lone_bias_device_gives_gps_minus_pos_equal_to_its_seeded_offsets():
    """gps - pos is the bias exactly, at every present frame: one offset per agent and axis,
    the first normal(0, sigma) draws of child 0 of default_rng([seed, type stream])."""
    pos, heading, present, types = _scene(T=80, N=6)
    pos = pos + 3000.0  # far from the origin, where a rounding slip would show
    cfg = NoiseConfig(by_type={}, default=[{"type": "bias", "sigma": 2.5}])
    d = draw_noise(pos, types, 0.1, cfg, 123, present=present)
    for name in sorted(set(types.tolist())):
        cols = np.flatnonzero(types == name)
        gen = np.random.default_rng([123, _stream(name)]).spawn(1)[0]
        bias = gen.normal(0.0, 2.5, size=(1, len(cols), 2))
        here = present[:, cols]
        got = (d.gps - pos)[:, cols]
        np.testing.assert_allclose(got[here], np.broadcast_to(bias, got.shape)[here], atol=1e-9)
    assert d.gps_valid[present].all() and not d.gps_valid[~present].any()
    assert np.isnan(d.gps[~present]).all()


def test_white_device_fixes_scatter_around_the_exact_track_with_its_sigma():
    T, N, sigma = 500, 400, 1.5
    r = rng(21)
    pos = r.uniform(-500, 500, (1, N, 2)) + np.cumsum(r.normal(0, 0.3, (T, N, 2)), axis=0)
    types = np.array(["vehicle"] * N, dtype=object)
    cfg = NoiseConfig(by_type={}, default=[{"type": "white", "sigma": sigma}])
    e = draw_noise(pos, types, 0.1, cfg, 4).gps - pos  # 400,000 values
    assert abs(e.mean()) < 4 * sigma / np.sqrt(e.size)
    assert e.std() == pytest.approx(sigma, rel=0.01)
    lag1 = (e[1:] * e[:-1]).mean() / e.var()
    assert abs(lag1) < 0.01  # white: consecutive frames independent (SE ~0.0016)


def test_a_clean_device_reports_the_exact_track():
    pos, heading, present, types = _scene()
    d = draw_noise(pos, types, 0.1, parse_noise_spec("clean"), 9, present=present)
    np.testing.assert_array_equal(d.gps[present], pos[present])
    assert (d.error == 0).all() and d.gps_valid[present].all()


def test_seeded_reproducibility_and_stream_independence():
    pos, heading, present, types = _scene()
    cfg = NoiseConfig()
    a = draw_noise(pos, types, 0.1, cfg, 7, present=present)
    b = draw_noise(pos, types, 0.1, cfg, 7, present=present)
    c = draw_noise(pos, types, 0.1, cfg, 8, present=present)
    np.testing.assert_array_equal(a.gps, b.gps)
    np.testing.assert_array_equal(a.gps_valid, b.gps_valid)
    assert not np.allclose(a.error, c.error)
    # Removing the vehicles leaves the pedestrians' noise as it was.
    keep = np.flatnonzero(types == "pedestrian")
    p = draw_noise(pos[:, keep], types[keep], 0.1, cfg, 7, present=present[:, keep])
    np.testing.assert_array_equal(p.error, a.error[:, keep])


def test_appending_a_model_keeps_the_earlier_draws():
    pos, _, present, types = _scene()
    base = [{"type": "gauss_markov", "sigma": 2.0, "tau": 30.0}]
    ctx = NoiseContext(pos, present, np.arange(len(pos)) * 0.1, 0.1)
    a = GpsNoise.from_spec(base).draw(ctx, rng(3))
    b = GpsNoise.from_spec(base + [{"type": "white", "sigma": 1.0}]).draw(ctx, rng(3))
    resid = b.error - a.error
    assert resid.std() == pytest.approx(1.0, rel=0.05)


def test_presets_have_their_stated_size():
    T, N = 6000, 200
    pos = np.zeros((T, N, 2))
    present = np.ones((T, N), bool)
    ctx = NoiseContext(pos, present, np.arange(T) * 0.1, 0.1)
    radial = {}
    for name, spec in PRESETS.items():
        d = GpsNoise.from_spec(spec).draw(ctx, rng(11))
        radial[name] = float(np.sqrt((d.error**2).sum(axis=2).mean()))
    assert 3.5 < radial["phone"] < 5.5  # "a few metres"
    assert 1.0 < radial["vehicle-gnss"] < 2.0  # 1-2 m
    assert 0.01 < radial["rtk"] < 0.05  # centimetres
    assert 0.04 < radial["lidar"] < 0.12
    assert radial["clean"] == 0
    assert set(DEFAULT_BY_TYPE.values()) <= set(PRESETS)


def test_nlos_error_only_where_buildings_hide_the_sky():
    square = np.array([[5.0, -20.0], [25.0, -20.0], [25.0, 20.0], [5.0, 20.0]])
    from simgen.visibility import BuildingIndex

    index = BuildingIndex([Building("b0", 20.0, square)])
    T = 400
    pos = np.zeros((T, 2, 2))
    pos[:, 1] = [-200.0, 0.0]  # far from any building
    present = np.ones((T, 2), bool)
    m = Nlos(reach=15.0, bias=8.0, sigma=0.0, n_sats=64)
    e = m.error(NoiseContext(pos, present, np.arange(T) * 0.1, 0.1, index), rng(12))
    assert np.all(e[:, 1] == 0)
    # The building fills the azimuths within ~+-70 deg of +x at 5-15 m; the error points
    # away from it (-x) with length f * bias.
    assert np.all(e[:, 0, 0] < -1.0)
    f = np.linalg.norm(e[0, 0]) / 8.0
    assert 0.2 < f < 0.5
    no_map = m.error(NoiseContext(pos, present, np.arange(T) * 0.1, 0.1, None), rng(12))
    assert np.all(no_map == 0)


# -- configuration -----------------------------------------------------------------------
def test_config_round_trip_and_spec_forms():
    cfg = parse_noise_spec("pedestrian=phone-urban,vehicle=rtk,imu=phone")
    r = cfg.resolved()
    assert NoiseConfig.from_resolved(json.loads(json.dumps(r))).resolved() == r
    assert r["by_type"]["vehicle"] == PRESETS["rtk"]
    assert r["imu"]["accel"][0] == {"type": "white", "sigma": 0.02}
    assert parse_noise_spec("clean").resolved()["default"] == []
    j = parse_noise_spec(
        '{"by_type": {"pedestrian": [{"type": "white", "sigma": 2}]}, "default": "clean"}'
    )
    assert j.device_for("pedestrian").models == (WhiteGaussian(2.0),)
    assert j.device_for("truck").models == ()
    assert model_from_spec(LowRate(2.0, "interp").spec()) == LowRate(2.0, "interp")


BAD = [
    ({"type": "white", "sigma": -1}, "sigma"),
    ({"type": "gauss_markov", "sigma": 1, "tau": 0}, "tau"),
    ({"type": "gauss_markov", "sigma": 1, "tau": -5}, "tau"),
    ({"type": "drift", "sigma": float("nan")}, "sigma"),
    ({"type": "spike", "rate": -0.1}, "rate"),
    ({"type": "spike", "duration": 0}, "duration"),
    ({"type": "dropout", "fraction": 1.5}, "fraction"),
    ({"type": "dropout", "loss_bad": -0.1}, "loss_bad"),
    ({"type": "dropout", "loss_good": 2}, "loss_good"),
    ({"type": "dropout", "burst": 0}, "burst"),
    ({"type": "lowrate", "hz": 0}, "hz"),
    ({"type": "lowrate", "mode": "cubic"}, "mode"),
    ({"type": "nlos", "n_sats": 0}, "n_sats"),
    ({"type": "white", "sigma": "big"}, "sigma"),
    ({"type": "white", "sigmaa": 1}, "sigmaa"),
    ({"type": "pink", "sigma": 1}, "pink"),
]


@pytest.mark.parametrize(("spec", "name"), BAD)
def test_invalid_parameters_are_rejected_naming_them(spec, name):
    with pytest.raises(SimgenError) as exc:
        model_from_spec(spec)
    msg = str(exc.value)
    assert name in msg and "\n" not in msg


@pytest.mark.parametrize(
    ("text", "name"),
    [
        ("walkie-talkie", "walkie-talkie"),
        ("pedestrian=nope", "nope"),
        ("imu=tin-can", "tin-can"),
        ('{"by_type": {}, "colour": 1}', "colour"),
        ("sweep:sideways:gaussian:0.1", "sideways"),
        ("sweep:same:wobble:0.1", "wobble"),
        ("sweep:same:gaussian:2", "strength"),
        ("sweep:same:gaussian:-0.1", "strength"),
        ("sweep:same:gaussian", "sweep:MODE:TYPE:STRENGTH"),
    ],
)
def test_invalid_specs_are_rejected_naming_them(text, name):
    with pytest.raises(SimgenError) as exc:
        parse_noise_spec(text)
    assert name in str(exc.value) and "\n" not in str(exc.value)


def test_dropout_fraction_too_high_for_the_frame_rate():
    with pytest.raises(SimgenError, match="fraction"):
        Dropout(fraction=0.99, burst=0.1).valid(10, 1, 0.1, rng())


# -- the robustness sweep ------------------------------------------------------------------
def test_sweep_settings_grid():
    settings = SweepConfig().settings()
    assert len(settings) == 4 * 5 + 5
    assert settings[0].label == "same-gaussian-0"
    assert settings[-1].label == "cross-cross_mixed-0.1"
    assert parse_setting("sweep:cross:0.05") == SweepSetting("cross", "cross_mixed", 0.05)


@pytest.mark.parametrize("kind", ["gaussian", "spike", "drift"])
def test_sweep_strength_is_rms_error_as_a_fraction_of_scale(kind):
    s = 0.05
    models = injected_models(kind, s, SCALE)
    T = int(HORIZON / 0.1) + 1
    dev = GpsNoise.from_spec(models)
    N = 4000
    e = dev.draw(
        NoiseContext(np.zeros((T, N, 2)), np.ones((T, N), bool), np.arange(T) * 0.1, 0.1), rng(13)
    ).error
    if kind == "drift":
        rms = e[-1].std()  # reached at the horizon
    else:
        rms = np.sqrt((e**2).mean())
    assert rms == pytest.approx(s * SCALE, rel=0.06)


def test_sweep_dropout_strength_is_the_lost_fraction():
    (m,) = injected_models("dropout", 0.05, SCALE)
    lost = ~model_from_spec(m).valid(20_000, 50, 0.1, rng(14))
    assert lost.mean() == pytest.approx(0.05, rel=0.08)


def test_sweep_noise_config_same_and_cross():
    base = NoiseConfig(imu="phone")
    r0 = base.resolved()
    zero = SweepSetting("same", "spike", 0.0).noise_config(base).resolved()
    assert zero["by_type"]["pedestrian"] == r0["by_type"]["pedestrian"] and zero["imu"] == r0["imu"]
    same = SweepSetting("same", "drift", 0.1).noise_config(base).resolved()
    assert same["by_type"]["pedestrian"][-1]["type"] == "drift"
    assert same["default"][-1] == {"type": "drift", "sigma": 0.1 * SCALE / np.sqrt(HORIZON)}
    assert same["imu"]["accel"][-1]["type"] == "drift"
    assert same["sweep"]["mode"] == "same"
    cross = SweepSetting("cross", "cross_mixed", 0.1).noise_config(base).resolved()
    ped = [m["type"] for m in cross["by_type"]["pedestrian"][len(r0["by_type"]["pedestrian"]) :]]
    veh = [m["type"] for m in cross["by_type"]["vehicle"][len(r0["by_type"]["vehicle"]) :]]
    assert ped == ["drift", "dropout"] and veh == ["spike"]
    assert cross["imu"]["gyro"][-1] == {"type": "white", "sigma": 0.1}
    # The injected draws leave the base realisation alone: with strength 0.1 in gaussian
    # mode, every device's error is the base error plus white noise of 0.1 * 50 m = 5 m.
    pos, heading, present, types = _scene(T=400, N=6)
    a = draw_noise(pos, types, 0.1, base, 5, present=present, heading=heading)
    b = draw_noise(
        pos,
        types,
        0.1,
        SweepSetting("same", "gaussian", 0.1).noise_config(base),
        5,
        present=present,
        heading=heading,
    )
    added = (b.error - a.error)[present]  # (M, 2), M ~ 2,300 rows
    # A redrawn base would add the difference of two Gauss-Markov draws (3 m, tau 60 s):
    # an offset that lasts the scene, so consecutive frames of an agent would correlate.
    assert abs(added.mean()) < 4 * 5.0 / np.sqrt(added.size)
    assert added.std() == pytest.approx(5.0, rel=0.05)  # SE of sigma ~1.5 %
    per_agent = (b.error - a.error)[1:] * (b.error - a.error)[:-1]
    both = present[1:] & present[:-1]
    assert abs(per_agent[both].mean() / 25.0) < 0.1  # lag-1 autocorrelation ~0 (SE ~0.02)
    np.testing.assert_array_equal(a.gps_valid, b.gps_valid)  # no validity model injected


def test_low_rate_epochs_count_from_the_first_frame():
    """The default time axis gives the same fixes as the scene's own (nearest mode)."""
    pos, heading, present, types = _scene()
    cfg = NoiseConfig()  # phones: 1 Hz, nearest
    a = draw_noise(pos, types, 0.1, cfg, 3, present=present, time=60.1 + np.arange(len(pos)) * 0.1)
    b = draw_noise(pos, types, 0.1, cfg, 3, present=present)
    np.testing.assert_array_equal(a.gps, b.gps)
    np.testing.assert_array_equal(a.extras["gps_fix"], b.extras["gps_fix"])
    assert a.extras["gps_fix"][0, 2] and a.extras["gps_fix"][:, 2].sum() == 12  # 12 s of frames
