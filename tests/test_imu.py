"""Synthetic IMU: the noise-free channels integrate back to the exact track; gravity is g."""

from __future__ import annotations

import numpy as np
import pytest

from simgen.errors import SimgenError
from simgen.noise.imu import (
    GRAVITY,
    IMU_COLUMNS,
    MAG_FIELD_ENU,
    OST_ORDER,
    ImuConfig,
    integrate_imu,
    kinematics,
    synth_imu,
)

CLEAN = ImuConfig.from_spec("clean")


def col(imu: np.ndarray, group: str) -> np.ndarray:
    start = IMU_COLUMNS.index(f"imu_{group}_{'w' if group == 'quat' else 'x'}")
    return imu[..., start : start + (4 if group == "quat" else 3)]


def curvy(T: int = 600, N: int = 4, dt: float = 0.1, seed: int = 0):
    """Tracks with varying speed and turn rate; agent 3's heading is not its direction of travel."""
    r = np.random.default_rng(seed)
    t = np.arange(T)[:, None] * dt
    speed = 1.0 + 0.5 * np.sin(0.3 * t + r.uniform(0, 6, N)) + np.arange(N) * 3
    turn = 0.2 * np.sin(0.1 * t + r.uniform(0, 6, N))
    heading = np.cumsum(turn * dt, axis=0) + r.uniform(-np.pi, np.pi, N)
    vel = speed[..., None] * np.stack([np.cos(heading), np.sin(heading)], axis=-1)
    pos = np.cumsum(vel * dt, axis=0) + r.uniform(-100, 100, (1, N, 2))
    heading[:, 3] += 0.7  # sideways walking: body axes differ from the velocity
    return pos, (heading + np.pi) % (2 * np.pi) - np.pi


def test_integrating_noise_free_imu_reproduces_the_exact_track():
    dt = 0.1
    pos, heading = curvy(dt=dt)
    present = np.ones(heading.shape, bool)
    imu, valid = synth_imu(pos, heading, present, dt, CLEAN, np.random.default_rng(0))
    assert imu.shape == (*heading.shape, 19) and valid.all()
    vel0 = (pos[1] - pos[0]) / dt
    p, h = integrate_imu(imu, dt, pos[0], vel0, heading[0])
    assert np.abs(p - pos).max() < 1e-6  # metres, after 60 s and ~1 km
    wrapped = (h - heading + np.pi) % (2 * np.pi) - np.pi
    assert np.abs(wrapped).max() < 1e-9


def test_noise_free_channels_are_consistent():
    dt = 0.1
    pos, heading = curvy(T=200, dt=dt)
    present = np.ones(heading.shape, bool)
    imu, _ = synth_imu(pos, heading, present, dt, CLEAN, np.random.default_rng(0))
    acc, grav, lin = col(imu, "acc"), col(imu, "grav"), col(imu, "lin")
    np.testing.assert_allclose(grav, np.broadcast_to([0, 0, GRAVITY], grav.shape), atol=1e-12)
    np.testing.assert_allclose(acc, lin + grav, atol=1e-12)
    assert np.all(lin[..., 2] == 0)
    q = col(imu, "quat")
    np.testing.assert_allclose(np.linalg.norm(q, axis=-1), 1.0, atol=1e-12)
    yaw = 2 * np.arctan2(q[..., 3], q[..., 0])
    np.testing.assert_allclose(np.cos(yaw - heading), 1.0, atol=1e-12)
    mag = col(imu, "mag")
    np.testing.assert_allclose(
        np.linalg.norm(mag, axis=-1), np.linalg.norm(MAG_FIELD_ENU), rtol=1e-12
    )
    # |linear acceleration| equals |world acceleration| (a rotation), the world acceleration
    # by hand: second differences of the positions (central), 0 at the first and last frame.
    a_w = np.zeros_like(pos)
    a_w[1:-1] = (pos[2:] - 2 * pos[1:-1] + pos[:-2]) / dt**2
    np.testing.assert_allclose(
        np.linalg.norm(lin[..., :2], axis=-1), np.linalg.norm(a_w, axis=-1), atol=1e-9
    )
    # The yaw rate: backward differences of the unwrapped heading, 0 at the first frame.
    rate = np.zeros_like(heading)
    rate[1:] = np.diff(np.unwrap(heading, axis=0), axis=0) / dt
    np.testing.assert_allclose(col(imu, "gyro")[..., 2], rate, atol=1e-9)
    # kinematics gives the same two (the IMU's own finite differences).
    a_k, rate_k = kinematics(pos, heading, dt)
    np.testing.assert_allclose(a_k, a_w, atol=1e-9)
    np.testing.assert_allclose(rate_k, rate, atol=1e-9)
    # the OST loader's order: GRAV, LINEAR, Quaternion, MAG, GYRO, ACCEL
    names = [IMU_COLUMNS[i] for i in OST_ORDER]
    assert names[:3] == ["imu_grav_x", "imu_grav_y", "imu_grav_z"] and names[-1] == "imu_acc_z"
    assert sorted(OST_ORDER) == list(range(19))


def test_gravity_magnitude_is_g_with_noisy_orientation():
    pos, heading = curvy(T=300)
    present = np.ones(heading.shape, bool)
    imu, _ = synth_imu(
        pos, heading, present, 0.1, ImuConfig.from_spec("phone"), np.random.default_rng(1)
    )
    g = np.linalg.norm(col(imu, "grav"), axis=-1)
    np.testing.assert_allclose(g, 9.81, atol=1e-9)
    assert np.abs(col(imu, "grav")[..., :2]).max() > 1e-3  # the orientation error tilts it
    np.testing.assert_allclose(col(imu, "lin"), col(imu, "acc") - col(imu, "grav"), atol=1e-12)


def test_accelerometer_and_gyro_noise_match_their_parameters():
    T, N, dt = 2000, 200, 0.1
    pos = np.zeros((T, N, 2))  # at rest
    heading = np.zeros((T, N))
    spec = {
        "accel": [{"type": "white", "sigma": 0.1}, {"type": "bias", "sigma": 0.05}],
        "gyro": [{"type": "white", "sigma": 0.01}],
    }
    imu, _ = synth_imu(
        pos, heading, np.ones((T, N), bool), dt, ImuConfig.from_spec(spec), np.random.default_rng(2)
    )
    acc = col(imu, "acc") - [0, 0, GRAVITY]
    bias = acc.mean(axis=0)  # per agent and axis
    assert bias.std() == pytest.approx(0.05, rel=0.1)  # 600 biases: SE ~3 %
    assert (acc - bias).std() == pytest.approx(0.1, rel=0.01)
    gyro = col(imu, "gyro")
    assert abs(gyro.mean()) < 4 * 0.01 / np.sqrt(gyro.size)
    assert gyro.std() == pytest.approx(0.01, rel=0.01)


def test_imu_on_simulated_tracks(tiny_dataset):
    from simgen.dataset import Dataset

    ds = Dataset(tiny_dataset)
    checked = 0
    for sc in ds:
        dt = 1.0 / sc.fps
        imu, valid = synth_imu(
            sc.pos[..., :2], sc.heading, sc.present, dt, CLEAN, np.random.default_rng(0)
        )
        assert np.array_equal(valid, sc.present)
        assert np.isnan(imu[~sc.present]).all()
        for i in range(sc.n_agents):
            t = np.flatnonzero(sc.present[:, i])
            if len(t) < 3 or np.any(np.diff(t) != 1):
                continue
            seg = imu[t, i][:, None]
            p0, p1 = sc.pos[t[0], i, :2], sc.pos[t[1], i, :2]
            p, _ = integrate_imu(seg, dt, p0[None], ((p1 - p0) / dt)[None], sc.heading[t[:1], i])
            assert np.abs(p[:, 0] - sc.pos[t, i, :2]).max() < 1e-6, (sc.scene_id, sc.agent_id[i])
            checked += 1
    assert checked >= 5


@pytest.mark.parametrize(
    ("spec", "name"),
    [
        ("potato", "potato"),
        ({"accel": [{"type": "dropout"}]}, "dropout"),
        ({"gyro": [{"type": "nlos"}]}, "nlos"),
        ({"accel": [{"type": "white", "sigma": -1}]}, "sigma"),
        ({"wheel": []}, "wheel"),
        ({"field": [1, 2]}, "field"),
    ],
)
def test_invalid_imu_specs(spec, name):
    with pytest.raises(SimgenError) as exc:
        ImuConfig.from_spec(spec)
    assert name in str(exc.value) and "\n" not in str(exc.value)
