"""The replay read-ahead: the next episode's odometry draws foreseen, and ``read_ahead="auto"``.

The read-ahead prepares the next scene's encoder while the agent steps, its draws included:
it foresees the state ``np_random`` will be in at the next episode's first draw (this
episode's draws made, as many windows shown as the last episode cut short showed). These
tests check that the foresight is right whenever nothing else draws, that a wrong one only
costs time (the same observations as without any read-ahead), and that ``auto`` starts its
worker process only after a few episodes.
"""

from __future__ import annotations

import gymnasium as gym
import gymnasium.utils.env_checker
import numpy as np
from test_env import dataset, replay  # noqa: F401  (6 scenes of 7 windows)

import ost_env  # noqa: F401
from ost_env import observe, sources


def rollout(env: gym.Env, steps: int, seed: int) -> tuple[list, int]:
    """Random actions for ``steps`` steps (resets included); (everything returned, episodes)."""
    env.action_space.seed(seed)
    out, episodes = [env.reset(seed=seed)], 1
    for _ in range(steps):
        step = env.step(env.action_space.sample())
        out.append(step)
        if step[2] or step[3]:
            out.append(env.reset())
            episodes += 1
    return out, episodes


def test_the_next_episodes_draws_are_foreseen_and_right(dataset, monkeypatch):  # noqa: F811
    """With TimeLimit cutting every episode at 3 steps, from the third episode on each one's
    encoder arrives with its draws read ahead for exactly the state np_random is in (only a
    new pass over the scenes, whose order is drawn at its reset, is not foreseen), and the
    episodes are the ones the env gives without read-ahead."""
    hits, misses = [], []
    call = observe.Encoder.__call__

    def counting(self, j, rng):
        if self._foreseen is not None:
            (hits if rng.bit_generator.state == self._foreseen else misses).append(j)
        return call(self, j, rng)

    monkeypatch.setattr(observe.Encoder, "__call__", counting)
    env = gym.make("OST-Urban-v0", config=replay(dataset, read_ahead="thread"), max_episode_steps=3)
    ahead, episodes = rollout(env, 120, seed=3)
    passes = -(-episodes // len(env.unwrapped._source.scene_ids))
    env.close()
    assert episodes >= 30
    assert len(hits) >= episodes - passes - 2, (len(hits), len(misses), episodes, passes)
    assert hits == [0] * len(hits)  # used at the episode's first window
    monkeypatch.setattr(observe.Encoder, "__call__", call)
    plain = gym.make("OST-Urban-v0", config=replay(dataset, read_ahead="off"), max_episode_steps=3)
    alone, _ = rollout(plain, 120, seed=3)
    plain.close()
    assert gym.utils.env_checker.data_equivalence(ahead, alone, exact=True)


def test_a_wrong_foresight_costs_time_not_observations(dataset):  # noqa: F811
    """Someone drawing from np_random at each reset makes every foresight wrong: the
    episodes are still exactly those of an env without read-ahead given the same draws."""

    def run(mode: str) -> list:
        env = gym.make("OST-Urban-v0", config=replay(dataset, read_ahead=mode))
        env.action_space.seed(1)
        out = [env.reset(seed=1)]
        for _ in range(40):
            step = env.step(env.action_space.sample())
            out.append(step)
            if step[2] or step[3]:
                env.unwrapped.np_random.normal()  # not foreseen
                out.append(env.reset())
        env.close()
        return out

    assert gym.utils.env_checker.data_equivalence(run("thread"), run("off"), exact=True)


def test_auto_starts_its_worker_only_after_a_few_episodes(dataset, monkeypatch):  # noqa: F811
    """read_ahead="auto" (the default) starts no process for a short-lived env; after
    AUTO_EPISODES episodes, with a core free, it starts the worker, whose episodes are the
    same, and close() ends it."""
    monkeypatch.setattr(sources, "core_free", lambda: True)
    env = gym.make("OST-Urban-v0", config=replay(dataset, read_ahead="auto"), max_episode_steps=3)
    assert env.unwrapped.config.read_ahead == "auto" == ost_env.EnvConfig().read_ahead
    source = env.unwrapped._source
    _, episodes = rollout(env, 3 * (sources.AUTO_EPISODES - 1), seed=2)
    assert episodes <= sources.AUTO_EPISODES and source._process is None
    out, _ = rollout(env, 200, seed=2)
    process = source._process
    assert process is not None
    proc = process._proc
    env.close()
    assert proc is None or proc.poll() is not None
    plain = gym.make("OST-Urban-v0", config=replay(dataset, read_ahead="off"), max_episode_steps=3)
    want, _ = rollout(plain, 200, seed=2)
    plain.close()
    assert gym.utils.env_checker.data_equivalence(out, want, exact=True)


def test_copy_rng_continues_exactly_as_the_original():
    """observe.copy_rng (used to read draws ahead) is an independent generator in the same
    state, and rng_from_state rebuilds one from a state: both draw what the original draws."""
    rng = np.random.default_rng(7)
    rng.normal(size=5)
    state = rng.bit_generator.state
    twin, rebuilt = observe.copy_rng(rng), observe.rng_from_state(state)
    want = rng.normal(size=(3, 40, 3))
    assert np.array_equal(twin.normal(size=(3, 40, 3)), want)
    assert np.array_equal(rebuilt.normal(size=(3, 40, 3)), want)
    assert twin.bit_generator.state == rng.bit_generator.state != state


def test_auto_keeps_the_thread_when_no_core_is_free(dataset, monkeypatch):  # noqa: F811
    """With the cores busy "auto" never starts a worker process: busy by the load average
    of the last minute, or by the tasks running right now (the average lags behind envs
    just started, e.g. the workers of a vector env); idle, core_free says yes."""
    import os

    from simgen import cores as cores_module

    cores = sources.usable_cores()
    monkeypatch.setattr(os, "getloadavg", lambda: (float(cores), 0.0, 0.0))
    assert not sources.core_free()
    env = gym.make("OST-Urban-v0", config=replay(dataset), max_episode_steps=3)
    rollout(env, 90, seed=4)
    assert env.unwrapped._source._process is None and env.unwrapped._source._auto is False
    env.close()
    monkeypatch.setattr(os, "getloadavg", lambda: (0.0, 0.0, 0.0))
    real = cores_module.Path

    class Proc:  # /proc/loadavg saying `cores` tasks run now
        def __init__(self, path):
            self.path = str(path)

        def read_text(self):
            if self.path == "/proc/loadavg":
                return f"0.00 0.00 0.00 {cores}/300 1234\n"
            return real(self.path).read_text()

    monkeypatch.setattr(cores_module, "Path", Proc)
    assert sources.cpu_demand() == cores and not sources.core_free()
    monkeypatch.setattr(cores_module, "Path", real)
    monkeypatch.setattr(sources, "cpu_demand", lambda: 1.0)  # this process alone
    assert sources.core_free() == (cores >= 2)


def test_an_episode_longer_than_the_foreseen_one_gets_all_its_windows(dataset):  # noqa: F811
    """After episodes cut at 3 steps the read-ahead prepares 4 windows of each scene; an
    episode then stepped past them (the env itself, without TimeLimit) still shows every
    window of its scene, each equal to that window encoded alone from np_random's state
    before the step (the independent reference), up to its termination."""
    import copy

    from ost_env.observe import encode

    env = gym.make("OST-Urban-v0", config=replay(dataset, read_ahead="thread"), max_episode_steps=3)
    rollout(env, 30, seed=6)
    bare = env.unwrapped
    assert bare._shown == 4
    obs, _ = env.reset()
    assert len(bare._encoder) == min(4, len(bare._episode))
    shown = 1
    for _ in range(len(bare._episode)):
        before = copy.deepcopy(bare.np_random)
        obs, _, term, trunc, info = bare.step(bare.action_space.sample())
        if term:
            break
        shown += 1
        want, want_truth = encode(bare.window, bare.config, before)
        assert gym.utils.env_checker.data_equivalence(obs, want, exact=True), shown
        truth = {key: info[key] for key in want_truth}
        assert gym.utils.env_checker.data_equivalence(truth, want_truth, exact=True), shown
    assert term and shown == len(bare._episode) > 4
    env.close()


def test_closing_while_the_worker_starts_is_quiet(dataset):  # noqa: F811
    """An env closed while its worker process is still starting (a short-lived env whose
    "auto" read-ahead just asked for one) ends the worker and raises nothing in the
    starting thread."""
    import threading
    import time

    from ost_env.ahead import AheadProcess
    from ost_env.config import EnvConfig, merge

    cfg = merge(EnvConfig(), replay(dataset))
    errors = []
    hook, threading.excepthook = threading.excepthook, errors.append
    try:
        for wait in np.arange(0.0, 1.0, 0.1):  # before, during and after its start (~0.3-1 s)
            worker = AheadProcess(cfg)
            time.sleep(wait)
            worker.close()
            worker._starter.join(5)
            proc = worker._proc
            assert not worker.ready and (proc is None or proc.poll() is not None)
    finally:
        threading.excepthook = hook
    assert errors == []
