"""OST-Highway-v0: the live env on simgen's highway-env backend (config checks, same seed ->
same episodes, several in one process side by side, pickle/deepcopy of a live env) and the
replay of a ``--backend highway`` dataset under both checkers.

The checkers on the live id run in tests/test_env.py (every registered id)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from conftest import run_generate
from test_env import ALLOWED, check_both, copies_continue, rollout, same

import ost_env  # noqa: F401  (registers the ids)
from ost_env.config import ConfigError

pytest.importorskip("highway_env")

# 8 s clips keep a highway-env episode ~0.2 s (highway) to ~0.4 s (intersection)
SMALL = {"episode_frames": 80}


@pytest.fixture(scope="module")
def cache(tmp_path_factory) -> str:
    return str(tmp_path_factory.mktemp("ost-hw-cache"))


def live(cache: str, **extra) -> dict:
    return {"cache_dir": cache, **SMALL, **extra}


@pytest.mark.parametrize(
    "env_id, config, words",
    [
        ("OST-Highway-v0", {"map": "grid"}, "not a map of the highway backend"),
        ("OST-Highway-v0", {"preset": "vifi"}, "ego car camera only"),
        ("OST-Urban-v0", {"backend": "highway"}, "'grid', not a map of the highway backend"),
        ("OST-Urban-v0", {"map": "merge"}, "not a map of the sumo backend"),
        ("OST-Urban-v0", {"backend": "carla"}, "backend is 'carla'"),
    ],
)
def test_backend_and_map_refused_by_name_in_one_sentence(env_id, config, words):
    with pytest.raises(ConfigError) as exc:
        gym.make(env_id, config=config)
    msg = str(exc.value)
    assert words in msg and "\n" not in msg


def test_highway_defaults():
    from ost_env.envs.urban import OSTHighwayEnv

    cfg = OSTHighwayEnv.default_config()
    assert (cfg.backend, cfg.map, cfg.episode_frames, cfg.protocol) == (
        "highway",
        "highway",
        150,
        "masked",
    )


@pytest.mark.slow
def test_same_seed_same_episodes_and_envs_side_by_side(cache):
    """Two seeds' rollouts alone, then the same two envs stepped in turn in one process (the
    intersection map changes highway-env's IDM class parameters process-wide): the same."""
    configs = [live(cache, map="intersection"), live(cache, map="highway")]
    alone = []
    for config in configs:
        env = gym.make("OST-Highway-v0", config=config)
        alone.append(rollout(env, 3, 12))
        env.close()
    assert len({r[-1]["scene_id"] for r in alone[1] if len(r) == 2}) >= 2  # several clips
    envs = [gym.make("OST-Highway-v0", config=config) for config in configs]
    runs = [[e.reset(seed=3)] for e in envs]
    for e in envs:
        e.action_space.seed(3)
    for _ in range(12):  # in turn: a step of one, then of the other
        for e, run in zip(envs, runs, strict=True):
            step = e.step(e.action_space.sample())
            run.append(step)
            if step[2] or step[3]:
                run.append(e.reset())
    for e in envs:
        e.close()
    assert same(alone[0], runs[0]) and same(alone[1], runs[1])
    again = gym.make("OST-Highway-v0", config=configs[1])
    assert not same(alone[1], rollout(again, 4, 12))
    again.close()


@pytest.mark.slow
def test_live_highway_env_pickles_and_copies_and_continues_identically(cache):
    runs = copies_continue(gym.make("OST-Highway-v0", config=live(cache)).unwrapped, 1, 12)
    assert same(runs[0], runs[1]) and same(runs[0], runs[2])
    assert len({r[-1]["scene_id"] for r in runs[0]}) >= 2  # a new clip recorded after copying


@pytest.mark.slow
def test_replay_of_a_highway_dataset(tmp_path):
    out = tmp_path / "hw"
    run_generate(
        ["--backend", "highway", "--map", "merge", "--n", "3", "--frames", "60"]
        + ["--scenes-per-sim", "3", "--seed", "2", "--quiet", "--out", out]
    )
    config = {"dataset": str(out), "split": "train"}
    env = gym.make("OST-Highway-v0", config=config)
    check_both(env.unwrapped, ALLOWED)
    obs, info = env.reset(seed=0)
    scenes = set()
    for _ in range(10):
        obs, reward, term, trunc, info = env.step(env.action_space.sample())
        scenes.add(info["scored_scene_id"])
        assert np.isfinite(reward)
        if term or trunc:
            env.reset()
    env.close()
    from simgen.dataset.reader import Dataset

    ds = Dataset(out)
    assert ds.config.backend == "highway"
    assert scenes <= {int(s) for s in ds.scene_ids}
