"""ost_env beyond tests/test_env.py: several masked targets per window, the ``human``
render mode with and without a display, and the episodes' batched observations (replay and
live) against windows cut and encoded one by one."""

from __future__ import annotations

import gymnasium as gym
import gymnasium.utils.env_checker
import numpy as np
import pytest
from test_env import cache, dataset, live, replay  # noqa: F401  (small dataset, map cache)

import ost_env  # noqa: F401
from ost_env.config import ConfigError


def test_masked_targets_sets_the_targets_per_window(dataset):  # noqa: F811
    """masked_targets=K: every window has K targets, each seen over the window (present at
    every frame, its exact projection in front in at least min_visible = 80% of them)."""
    for k in (1, 2, 3):
        env = gym.make("OST-Urban-v0", config=replay(dataset, masked_targets=k)).unwrapped
        obs, info = env.reset(seed=0)
        for _ in range(12):
            assert obs["out_mask"].sum() == k
            real = obs["out_mask"] > 0
            assert (info["truth_valid"][real].mean(axis=1) >= 0.8).all()
            assert not info["truth_valid"][~real].any()
            obs, _, term, _, info = env.step(env.action_space.sample())
            if term:
                obs, info = env.reset()
    with pytest.raises(ConfigError, match="masked_targets") as exc:
        gym.make("OST-Urban-v0", config=replay(dataset, masked_targets=5))  # 4 slots
    assert "\n" not in str(exc.value)
    with pytest.raises(ConfigError, match="masked_targets"):
        gym.make("OST-Urban-v0", config=replay(dataset, masked_targets=0))


def test_human_render_without_a_display_refuses_in_one_sentence(dataset, monkeypatch):  # noqa: F811
    import ost_env.render

    monkeypatch.setattr(ost_env.render, "has_display", lambda: False)
    with pytest.raises(gym.error.Error, match="needs a display") as exc:
        gym.make("OST-Urban-v0", config=replay(dataset), render_mode="human")
    msg = str(exc.value)
    assert "\n" not in msg and msg.count(". ") == 0 and "rgb_array" in msg


def test_human_render_shows_the_rgb_array_picture(dataset, monkeypatch):  # noqa: F811
    """With a display (SDL's dummy driver stands in for one), reset and every step show in
    the window exactly the picture that an rgb_array env gives for the same window."""
    import pygame

    from ost_env.render import has_display

    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")
    assert has_display()
    human = gym.make("OST-Urban-v0", config=replay(dataset), render_mode="human")
    human.unwrapped._viewer.fps = 1000  # do not wait out 1 s per frame here
    pictures = gym.make("OST-Urban-v0", config=replay(dataset), render_mode="rgb_array")

    def shown() -> np.ndarray:
        return pygame.surfarray.array3d(pygame.display.get_surface()).transpose(1, 0, 2)

    human.reset(seed=1)
    pictures.reset(seed=1)
    assert np.array_equal(shown(), pictures.render())
    first = shown()
    action = human.action_space.sample()
    assert human.step(action)[0] is not None and human.render() is None
    pictures.step(action)
    assert np.array_equal(shown(), pictures.render()) and not np.array_equal(shown(), first)
    human.close()
    assert not pygame.display.get_init()


@pytest.mark.parametrize("extra", [{}, {"flat_obs": True, "protocol": "natural"}])
def test_replay_episodes_observe_what_the_scenes_windows_give(dataset, extra):  # noqa: F811
    """The env gathers an episode's windows at once from the scene's rows; the same windows
    cut from the in-memory scene (simgen.window_cut) and encoded one by one give exactly the
    same observations and truths (no odometry noise, so no draw differs)."""
    from ost_env.observe import encode
    from simgen.dataset.reader import Dataset
    from simgen.window_cut import cut_window

    config = replay(dataset, odometry_noise=0.0, expose_camera=True, **extra)
    env = gym.make("OST-Urban-v0", config=config).unwrapped
    ds, rng = Dataset(dataset), np.random.default_rng(0)
    index = env._source.index
    checked = 0
    obs, info = env.reset(seed=3)
    for _ in range(25):
        k = index.scene_range(info["scene_id"]).start + env._j
        sid, t0, choice = index.entry(k)
        assert (sid, t0) == (info["scene_id"], info["t0"])
        w = cut_window(ds.scene(sid), t0, choice, env.config.protocol, index.config)
        want_obs, want_truth = encode(w, env.config, rng)
        assert gym.utils.env_checker.data_equivalence(obs, want_obs, exact=True)
        truth = {k: info[k] for k in want_truth}  # a step's info also holds the score
        assert gym.utils.env_checker.data_equivalence(truth, want_truth, exact=True)
        checked += 1
        obs, _, term, _, info = env.step(env.action_space.sample())
        if term:
            obs, info = env.reset()
    assert checked == 25


def test_live_episodes_stack_what_the_cut_windows_hold(cache):  # noqa: F811
    """A live clip's windows are simgen's scene_windows of its scene (same starts, same
    agents) and the encoder's arrays, gathered from the scene at once, are exactly those of
    the cut windows stacked one by one."""
    import dataclasses

    from ost_env.observe import stack_windows
    from simgen.window_cut import scene_windows

    env = gym.make("OST-Urban-v0", config=live(cache)).unwrapped
    try:
        env.reset(seed=2)
        ep = env._episode
        want = scene_windows(ep.scene, ep.protocol, ep.wcfg, seed=ep.seed)
        assert len(ep) == len(want) > 0
        for got, w in zip((ep[j] for j in range(len(ep))), want, strict=True):
            assert (got.t0, list(got.out_of_sight.agent_id)) == (
                w.t0,
                list(w.out_of_sight.agent_id),
            )
        a, b = ep.slots(), stack_windows(want)
        for f in dataclasses.fields(a):
            x, y = getattr(a, f.name), getattr(b, f.name)
            assert gym.utils.env_checker.data_equivalence(x, y, exact=True) or (
                isinstance(x, np.ndarray)
                and np.array_equal(x, y, equal_nan=True)
                and x.dtype == y.dtype
            ), f.name
    finally:
        env.close()


def test_observations_follow_the_env_rng_even_when_others_draw_from_it(dataset):  # noqa: F811
    """The encoder reads an episode's odometry draws ahead from a copy of np_random; when
    someone else draws from np_random between steps, the step's own draw differs from the
    foreseen one and the window is computed from the actual draw: every step equals the
    shown window encoded alone from a copy of np_random taken just before the step."""
    import copy

    from ost_env.observe import encode

    env = gym.make("OST-Urban-v0", config=replay(dataset, expose_camera=True)).unwrapped
    env.reset(seed=4)
    env.action_space.seed(0)
    for k in range(14):
        if k % 3 == 1:
            env.np_random.normal()  # a draw the encoder did not foresee
        before = copy.deepcopy(env.np_random)
        obs, _, term, _, info = env.step(env.action_space.sample())
        if term:
            env.reset()
            continue
        want, want_truth = encode(env.window, env.config, before)
        assert gym.utils.env_checker.data_equivalence(obs, want, exact=True), k
        truth = {key: info[key] for key in want_truth}
        assert gym.utils.env_checker.data_equivalence(truth, want_truth, exact=True), k
        assert env.np_random.bit_generator.state == before.bit_generator.state  # same draws


def test_verify_checksums_checks_each_shard_when_first_read(dataset, tmp_path):  # noqa: F811
    """A shard whose recorded SHA-256 does not match fails at its first read (here the
    window index's build, at make) with one sentence; verify_checksums=False (a dataset
    already checked) reads it as it is."""
    import json
    import shutil

    copy_ = tmp_path / "ds"
    shutil.copytree(dataset, copy_)
    manifest = json.loads((copy_ / "manifest.json").read_text())
    for rec in manifest["shards"]:
        rec["files"]["tracks"]["sha256"] = "0" * 64
    (copy_ / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(ConfigError, match="does not match its checksum") as exc:
        gym.make("OST-Urban-v0", config=replay(copy_)).reset(seed=0)  # (the index reads it)
    assert "\n" not in str(exc.value)
    trusting = gym.make("OST-Urban-v0", config=replay(copy_, verify_checksums=False))
    obs, _ = trusting.reset(seed=0)
    assert obs["out_mask"].sum() >= 1


def test_read_ahead_process_serves_the_same_episodes(dataset):  # noqa: F811
    """read_ahead="process" (the next scene built in a worker process, ost_env/ahead.py)
    gives the same observations, rewards and infos as no read-ahead at all, reseeded resets
    (a scene asked for ahead and then not served) included; the worker serves scenes, and
    closing the env ends it."""
    import time

    def run(mode: str, steps: int | None) -> tuple[list, int]:
        env = gym.make("OST-Urban-v0", config=replay(dataset, read_ahead=mode))
        env.action_space.seed(5)
        out, k, t0 = [env.reset(seed=5)], 0, time.perf_counter()
        source = env.unwrapped._source
        while (k < steps) if steps else (source._process is None or source._process.served < 4):
            assert time.perf_counter() - t0 < 60, "the worker process served no scene"
            step = env.step(env.action_space.sample())
            out.append(step)
            k += 1
            if k % 40 == 0:
                out.append(env.reset(seed=k))  # a new order: the scene asked for is not next
            elif step[2] or step[3]:
                out.append(env.reset())
            if steps is None and source._process is not None and not source._process.ready:
                time.sleep(0.01)  # give the worker's start a moment
        proc = source._process._proc if source._process is not None else None
        env.close()
        assert proc is None or proc.poll() is not None  # the worker has ended
        return out, k

    with_worker, k = run("process", None)
    alone, _ = run("off", k)
    assert gym.utils.env_checker.data_equivalence(with_worker, alone, exact=True)
