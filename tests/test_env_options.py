"""ost_env options beyond tests/test_env.py: several masked targets per window, and the
``human`` render mode with and without a display."""

from __future__ import annotations

import gymnasium as gym
import pytest
from test_env import dataset, replay  # noqa: F401  (the module's small generated dataset)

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
