"""ost_env: registration, the checkers on every id, determinism, copies, config errors, the
reward against hand-computed MSE, the camera map against the exact projections, the
one-live-env-per-process rule and the reference policies' order.

Live envs run in this process one at a time (libsumo holds one simulation per process):
every test that makes one closes it. Their map is built once into a temporary cache.
"""

from __future__ import annotations

import copy
import importlib
import json
import pickle
import shutil
import subprocess
import sys
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from conftest import ROOT, _env, run_generate
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import ost_env
from ost_env.config import ConfigError
from ost_env.live import LiveSimulationError
from ost_env.policies import POLICIES, evaluate, fit_homography
from ost_env.reward import score
from ost_env.spaces import action_to_pixels, pixels_to_action

IDS = list(ost_env.ENV_IDS)
# Small live episodes keep the checkers quick: 8 s clips after a 10 s warm-up.
LIVE_SMALL = {"episode_frames": 80, "warmup": 10.0, "clips_per_sim": 4}

# Warnings the checkers may give, each with its reason (anything else fails the test).
ALLOWED = {
    # SB3 advises 1-D (or image) Boxes; tracks are (frames, slots, xy) by nature, and SB3's
    # CombinedExtractor flattens such Boxes anyway. config={"flat_obs": True} gives 1-D
    # keys, and is checked below with no allow-list at all.
    "unconventional shape": "structured track observations",
    "seems that your observation": "3-D track Boxes are not images",
    "is an image but the": "3-D track Boxes are not images",
    "minimal resolution for an image": "3-D track Boxes are not images",
}


@pytest.fixture(scope="module")
def cache(tmp_path_factory) -> str:
    return str(tmp_path_factory.mktemp("ost-cache"))


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    """6 scenes of 100 frames (t_obs + t_pred = 40: 7 starts a scene)."""
    out = tmp_path_factory.mktemp("env") / "ds"
    run_generate(
        ["--n", "6", "--frames", "100", "--scenes-per-sim", "6", "--warmup", "30"]
        + ["--seed", "5", "--quiet", "--out", out]
    )
    return out


def replay(dataset: Path, **extra) -> dict:
    return {"dataset": str(dataset), "split": "train", **extra}


def live(cache: str, **extra) -> dict:
    return {"cache_dir": cache, **LIVE_SMALL, **extra}


def check_both(env: gym.Env, allowed: dict[str, str]) -> None:
    """Both checkers with every warning an error unless ``allowed`` names it."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        gym_check_env(env, skip_render_check=True)
        sb3_check_env(env, warn=True)
    bad = [str(w.message) for w in caught if not any(k in str(w.message) for k in allowed)]
    assert not bad, bad


# -- registration ------------------------------------------------------------------------
def test_ids_registered_with_time_limits_and_reimport_is_harmless():
    importlib.reload(ost_env)
    import ost_env as again  # noqa: F401

    for env_id in IDS:
        spec = gym.spec(env_id)
        assert spec.max_episode_steps == ost_env.MAX_EPISODE_STEPS
        assert spec.entry_point.startswith("ost_env.envs.urban:")


def test_make_with_module_prefix_needs_no_import(dataset):
    code = (
        "import sys, gymnasium as gym\n"
        "assert 'ost_env' not in sys.modules\n"
        f"env = gym.make('ost_env:OST-Urban-v0', config={{'dataset': {str(dataset)!r}}})\n"
        "obs, info = env.reset(seed=1)\n"
        "print(sorted(obs))\n"
    )
    proc = subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, env=_env(), capture_output=True, text=True
    )
    assert proc.returncode == 0, proc.stderr
    assert "out_gps" in proc.stdout


def test_variant_defaults_survive_a_user_config(dataset):
    env = gym.make("OST-Crossing-natural-v0", config=replay(dataset, t_obs=10))
    cfg = env.unwrapped.config
    assert (cfg.preset, cfg.protocol, cfg.t_obs) == ("vifi", "natural", 10)


# -- the checkers --------------------------------------------------------------------------
@pytest.mark.parametrize("env_id", IDS)
def test_checkers_replay(env_id, dataset):
    env = gym.make(env_id, config=replay(dataset))
    check_both(env.unwrapped, ALLOWED)
    flat = gym.make(env_id, config=replay(dataset, flat_obs=True, expose_camera=True))
    check_both(flat.unwrapped, {})  # 1-D keys: no warning at all


# highway-env's episodes take ~7 s through the checkers' resets: slow (still run in CI)
LIVE_IDS = [pytest.param(i, marks=pytest.mark.slow) if "Highway" in i else i for i in IDS]


@pytest.mark.parametrize("env_id", LIVE_IDS)
def test_checkers_live(env_id, cache):
    env = gym.make(env_id, config=live(cache))
    try:
        check_both(env.unwrapped, ALLOWED)
    finally:
        env.close()


# -- determinism and copies ----------------------------------------------------------------
def rollout(env: gym.Env, seed: int, steps: int) -> list:
    env.action_space.seed(seed)
    out = [env.reset(seed=seed)]
    for _ in range(steps):
        obs, reward, term, trunc, info = env.step(env.action_space.sample())
        out.append((obs, reward, term, trunc, info))
        if term or trunc:
            out.append(env.reset())
    return out


def same(a, b) -> bool:
    return gym.utils.env_checker.data_equivalence(a, b, exact=True)


def test_same_seed_same_50_steps_replay(dataset):
    a, b = (gym.make("OST-Urban-v0", config=replay(dataset)) for _ in range(2))
    ra, rb = rollout(a, 7, 50), rollout(b, 7, 50)
    assert same(ra, rb)
    assert not same(ra, rollout(b, 8, 50))


def test_same_seed_same_50_steps_live(cache):
    runs = []
    for _ in range(2):  # one live env at a time
        env = gym.make("OST-Urban-v0", config=live(cache))
        try:
            runs.append(rollout(env, 3, 50))
        finally:
            env.close()
    assert same(runs[0], runs[1])
    assert len({r[-1]["scene_id"] for r in runs[0] if len(r) == 2}) >= 2  # several clips


def copies_continue(env: gym.Env, seed: int, n: int) -> list[list]:
    """Reset ``env`` with ``seed``, step once, pickle and deep-copy it, then step the original
    and both copies with the same ``n`` actions (resetting where an episode ends): the runs."""
    env.reset(seed=seed)
    env.step(env.action_space.sample())
    copies = [pickle.loads(pickle.dumps(env)), copy.deepcopy(env)]
    actions = [env.action_space.sample() for _ in range(n)]
    runs = []
    for e in [env, *copies]:
        run = []
        for a in actions:
            step = e.step(a)
            run.append(step)
            if step[2]:
                run.append(e.reset())
        runs.append(run)
        e.close()
    return runs


def test_pickle_and_deepcopy_continue_identically(dataset):
    runs = copies_continue(gym.make("OST-Urban-v0", config=replay(dataset)).unwrapped, 4, 20)
    assert same(runs[0], runs[1]) and same(runs[0], runs[2])


def test_live_env_refuses_to_be_copied(cache):
    env = gym.make("OST-Urban-v0", config=live(cache))
    try:
        with pytest.raises(TypeError, match="cannot be pickled"):
            pickle.dumps(env.unwrapped)
    finally:
        env.close()


# -- one live simulation per process ---------------------------------------------------------
def test_second_live_env_refuses_with_one_sentence(cache):
    first = gym.make("OST-Urban-v0", config=live(cache))
    try:
        first.reset(seed=0)
        t_before = first.unwrapped._source.backend.libsumo.simulation.getTime()
        other = gym.make("OST-Crossing-v0", config=live(cache))  # making it is fine
        with pytest.raises(LiveSimulationError) as exc:
            other.reset(seed=1)  # starting a second simulation is not
        other.close()
        msg = str(exc.value)
        assert "only one live OST env" in msg and "\n" not in msg and msg.count(". ") == 0
        # the first simulation runs on, untouched
        assert first.unwrapped._source.backend.libsumo.simulation.getTime() == t_before
        first.step(first.action_space.sample())
    finally:
        first.close()
    second = gym.make("OST-Crossing-v0", config=live(cache))  # free again once closed
    try:
        second.reset(seed=0)
    finally:
        second.close()


# -- config errors ---------------------------------------------------------------------------
@pytest.mark.parametrize(
    "config, words",
    [
        ({"t_obs": 0}, "t_obs"),
        ({"max_out_of_sight": -1}, "max_out_of_sight"),
        ({"protocol": "hidden"}, "protocol"),
        ({"sensor_frame": "car"}, "sensor_frame"),
        ({"stirde": 5}, "'stirde'"),
        ({"t_obs": "20"}, "t_obs"),
        ({"reward_scale": 0.0}, "reward_scale"),
        ({"dataset": "/nonexistent/ds"}, "not an OST-Sim dataset"),
    ],
)
def test_bad_config_fails_at_make_in_one_sentence(config, words):
    with pytest.raises(ConfigError) as exc:
        gym.make("OST-Urban-v0", config=config)
    msg = str(exc.value)
    assert words in msg and "\n" not in msg


def test_dataset_errors(dataset, tmp_path):
    with pytest.raises(ConfigError, match="shorter than one window"):
        gym.make("OST-Urban-v0", config=replay(dataset, t_obs=60, t_pred=60))
    broken = tmp_path / "broken"
    shutil.copytree(dataset, broken)
    (broken / "manifest.json").write_text("{not json")
    with pytest.raises(ConfigError, match="corrupt"):
        gym.make("OST-Urban-v0", config=replay(broken))


def test_reset_options_config_takes_effect_and_is_checked(dataset):
    env = gym.make("OST-Urban-v0", config=replay(dataset))
    obs, _ = env.reset(seed=0, options={"config": {"t_obs": 10, "max_out_of_sight": 2}})
    assert obs["out_gps"].shape == (10, 2, 2)
    assert env.action_space.shape == (2, 30, 2)
    with pytest.raises(ConfigError, match="stride"):
        env.reset(options={"config": {"stride": 0}})


# -- reward -----------------------------------------------------------------------------------
def test_score_by_hand():
    # 2 slots x 3 frames (t_obs = 2); slot 1's frame 0 and slot 0's frame 2 unscored.
    truth = np.zeros((2, 3, 2))
    pred = np.array([[[3, 4], [0, 1], [9, 9]], [[7, 7], [1, 1], [0, 2]]], float)
    valid = np.array([[True, True, False], [False, True, True]])
    r = score(pred, truth, valid, t_obs=2, reward_scale=10.0)
    # observed: 25, 1, 2 -> 28 / 3; predicted: 4 -> 4 / 1
    assert r["mse_d"] == pytest.approx(28 / 3) and r["mse_p"] == pytest.approx(4.0)
    assert r["reward"] == pytest.approx(-(28 / 3 + 4) / 10)
    assert (r["ade"], r["fde"], r["n_d"], r["n_p"]) == (2.0, 2.0, 3, 1)


def test_env_reward_is_minus_mse_of_a_known_offset(dataset):
    """Acting with the truth shifted by (3, 4) px costs exactly 25 px^2 in each part."""
    env = gym.make("OST-Urban-v0", config=replay(dataset, action_reach=8.0)).unwrapped
    _, info = env.reset(seed=2)
    W, H = info["image_size"]
    assert np.array_equal(action_to_pixels(np.zeros(2), (W, H), 8.0), [W / 2, H / 2])
    valid = info["truth_valid"]
    shifted = info["truth_center2d"] + np.array([3.0, 4.0])
    action = pixels_to_action(shifted, (W, H), 8.0)
    inside = np.all(np.abs(action) < 1, axis=-1) | ~valid
    assert inside.all()  # reach 8 holds every truth of this window
    _, reward, _, _, step_info = env.step(action)
    assert step_info["mse_d"] == pytest.approx(25.0, rel=1e-4)
    assert step_info["mse_p"] == pytest.approx(25.0, rel=1e-4)
    assert reward == pytest.approx(-50.0 / env.config.reward_scale, rel=1e-4)
    assert step_info["n_d"] + step_info["n_p"] == valid.sum()


# -- the observation's geometry ---------------------------------------------------------------
@pytest.mark.parametrize("frame", ["ego", "window", "world"])
def test_camera_map_gives_back_the_exact_projections(dataset, frame):
    """info's camera (in the observation's sensor frame) applied to the exact positions in
    that frame reproduces the exact centre projections; the noisy fixes are the exact ones
    plus GPS noise of a few metres, not an offset frame."""
    env = gym.make("OST-Urban-v0", config=replay(dataset, sensor_frame=frame)).unwrapped
    obs, info = env.reset(seed=5)
    valid, C = info["truth_valid"], info["truth_camera"]
    s = info["truth_sensor"]  # (B, L, 2) units
    pts = np.concatenate([s, np.zeros(s.shape[:-1] + (1,)), np.ones(s.shape[:-1] + (1,))], -1)
    h = np.einsum("tij,btj->bti", C, pts)
    unit = h[..., :2] / h[..., 2:]
    W, H = info["image_size"]
    err = np.abs(unit * [W, H] - info["truth_center2d"])[valid]
    assert valid.any() and err.max() < 1e-6 * max(W, H) * 10
    gv = obs["out_gps_valid"] > 0
    dist = np.linalg.norm(obs["out_gps"] - np.swapaxes(s, 0, 1)[: env.config.t_obs], axis=-1)
    assert np.median(dist[gv]) * env.config.gps_scale < 15.0  # metres of GPS noise


def test_fit_homography_recovers_a_known_map():
    rng = np.random.default_rng(0)
    H = np.array([[0.8, 0.1, 0.3], [-0.05, 0.2, 0.6], [0.01, 0.4, 1.0]])
    src = rng.uniform(-1, 1, (30, 2))
    h = np.c_[src, np.ones(30)] @ H.T
    got = fit_homography(src, h[:, :2] / h[:, 2:])
    assert np.allclose(got / got[2, 2], H / H[2, 2], atol=1e-9)
    assert fit_homography(src[:3], src[:3]) is None


def test_reference_policies_in_order(dataset):
    env = gym.make("OST-Urban-v0", config=replay(dataset, expose_camera=True))
    means = {name: evaluate(env, cls(env), 30, seed=0)["reward"] for name, cls in POLICIES.items()}
    order = ("random", "fitted", "kalman", "oracle")
    assert [means[k] for k in order] == sorted(means[k] for k in order), json.dumps(means)
    assert means["random"] < means["true-cam"] < means["oracle"] <= 0, json.dumps(means)


# -- vector envs and SB3 ---------------------------------------------------------------------
def _make(env_id: str, config: dict):
    return lambda: gym.make(f"ost_env:{env_id}", config=config)  # spawned: imports ost_env


def test_sync_vector_replay_and_async_vector_live(dataset, cache):
    sync = gym.vector.SyncVectorEnv([_make("OST-Urban-v0", replay(dataset))] * 2)
    obs, _ = sync.reset(seed=1)
    assert obs["out_gps"].shape[0] == 2
    for _ in range(5):
        sync.step(sync.action_space.sample())
    sync.close()
    live_fns = [_make("OST-Urban-v0", live(cache)) for _ in range(2)]  # one per process
    vec = gym.vector.AsyncVectorEnv(live_fns, context="spawn")
    try:
        obs, _ = vec.reset(seed=[1, 2])
        assert not np.array_equal(obs["out_gps"][0], obs["out_gps"][1])
        for _ in range(5):
            _, reward, *_ = vec.step(vec.action_space.sample())
            assert reward.shape == (2,) and np.isfinite(reward).all()
    finally:
        vec.close()


def test_sb3_ppo_learns_a_few_steps(dataset):
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv

    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # a small net: more threads only contend on a loaded machine
    try:
        config = replay(dataset, flat_obs=True, t_obs=10, t_pred=10, max_out_of_sight=2)
        envs = DummyVecEnv([_make("OST-Urban-v0", config)] * 2)
        PPO("MultiInputPolicy", envs, n_steps=64).learn(total_timesteps=256)
    finally:
        torch.set_num_threads(threads)


@pytest.mark.slow
def test_sb3_subproc_vec_env_steps(dataset):
    from stable_baselines3.common.vec_env import SubprocVecEnv

    config = replay(dataset, flat_obs=True, t_obs=10, t_pred=10, max_out_of_sight=2)
    sub = SubprocVecEnv([_make("OST-Urban-v0", config)] * 2, start_method="spawn")
    try:
        sub.reset()
        _, reward, _, _ = sub.step(np.stack([sub.action_space.sample()] * 2))
        assert reward.shape == (2,)
    finally:
        sub.close()


def test_ego_frame_points_forward_and_left(dataset):
    """Independent of the env's own maps: in the ego frame (x forward along the camera's
    yaw, y to its left), a target in the image lies ahead (x > 0), and on the left half of
    the image exactly when y > 0 (the camera looks along x; u grows to its right)."""
    env = gym.make("OST-Urban-v0", config=replay(dataset, sensor_frame="ego")).unwrapped
    checked = 0
    for seed in range(4):
        _, info = env.reset(seed=seed)
        W, H = info["image_size"]
        uv, s = info["truth_center2d"], info["truth_sensor"]
        ok = info["truth_valid"] & (uv[..., 0] > 0) & (uv[..., 0] < W)
        ok &= np.abs(uv[..., 0] - W / 2) > 50  # clearly left or right of the centre
        assert (s[ok][:, 0] > 0).all()
        assert np.array_equal(s[ok][:, 1] > 0, uv[ok][:, 0] < W / 2)
        checked += ok.sum()
    assert checked > 20


def test_fitted_camera_maps_exact_positions_near_their_projections(dataset):
    """The map fitted from noisy in-sight pairs, applied to the targets' exact positions,
    lands near their exact projections (the error left is the fixes' noise in the fit)."""
    from ost_env.policies import FittedCamera

    env = gym.make("OST-Urban-v0", config=replay(dataset))
    fitted = FittedCamera(env)
    errors = []
    for seed in range(5):
        obs, info = env.reset(seed=seed)
        H, s, v = fitted.homography(obs), info["truth_sensor"], info["truth_valid"]
        h = np.c_[s[v], np.ones(v.sum())] @ H.T
        px = h[:, :2] / h[:, 2:] * info["image_size"]
        errors.append(np.median(np.linalg.norm(px - info["truth_center2d"][v], axis=1)))
    assert np.median(errors) < 300, errors  # px, in a 1280 x 720 image


class NoWait:
    """A pygame clock that does not wait (the human mode's frames come at render_fps = 1)."""

    def tick(self, fps: float = 0) -> int:
        return 0


def test_rgb_array_render_and_the_render_check(dataset, monkeypatch):
    import pygame

    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")  # the check makes "human" too: a display
    monkeypatch.setattr(pygame.time, "Clock", NoWait)  # no 1 s frames here
    env = gym.make("OST-Urban-v0", config=replay(dataset), render_mode="rgb_array")
    env.reset(seed=0)
    before = env.render()
    env.step(env.action_space.sample())
    after = env.render()
    for picture in (before, after):
        assert picture.dtype == np.uint8 and picture.shape == (400, 960, 3)
        assert len(np.unique(picture.reshape(-1, 3), axis=0)) > 20  # something drawn
    assert not np.array_equal(before, after)  # the action is drawn
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        gym_check_env(env.unwrapped, skip_render_check=False)
    with pytest.raises(gym.error.Error, match="render_mode"):
        type(env.unwrapped)(config=replay(dataset), render_mode="ansi")


def test_residual_action_wrapper(dataset):
    from ost_env.policies import FittedCamera
    from ost_env.wrappers import ResidualAction

    config = replay(dataset)
    wrapped = ResidualAction(gym.make("OST-Urban-v0", config=config))
    plain = gym.make("OST-Urban-v0", config=config)
    obs_w, _ = wrapped.reset(seed=3)
    obs_p, _ = plain.reset(seed=3)
    fitted = FittedCamera(plain)
    zero = np.zeros(wrapped.action_space.shape, np.float32)
    for _ in range(5):  # a zero residual is the fitted camera itself
        obs_w, r_w, term, _, _ = wrapped.step(zero)
        obs_p, r_p, *_ = plain.step(fitted(obs_p))
        assert r_w == r_p
        if term:
            break
    # the checkers see a wrapper: allowed for that reason, plus the shape advice above
    allowed = {**ALLOWED, "different from the unwrapped": "ResidualAction wraps the env"}
    check_both(wrapped, allowed)


def test_action_keyframes_are_interpolated_linearly(dataset):
    """K = 2 keyframes score as the straight line between them, frame by frame."""
    config = replay(dataset, action_keyframes=2)
    env = gym.make("OST-Urban-v0", config=config).unwrapped
    assert env.action_space.shape == (4, 2, 2)
    _, info = env.reset(seed=1)
    a = np.zeros((4, 2, 2), np.float32)
    a[:, 0], a[:, 1] = [-0.5, 0.25], [0.5, -0.25]
    L, To = env.config.length, env.config.t_obs
    f = np.arange(L) / (L - 1)
    line = np.stack([-0.5 + f, 0.25 - 0.5 * f], -1)  # by hand
    pred = action_to_pixels(np.broadcast_to(line, (4, L, 2)), info["image_size"], 2.0)
    want = score(pred, info["truth_center2d"], info["truth_valid"], To, 1e4)
    _, reward, _, _, got = env.step(a)
    assert reward == pytest.approx(want["reward"]) and got["mse_p"] == pytest.approx(want["mse_p"])
    check_both(gym.make("OST-Urban-v0", config=config).unwrapped, ALLOWED)
    with pytest.raises(ConfigError, match="action_keyframes"):
        gym.make("OST-Urban-v0", config=replay(dataset, action_keyframes=41))
    policy = POLICIES["fitted"](env)
    assert env.action_space.contains(policy(env.reset(seed=1)[0]))
