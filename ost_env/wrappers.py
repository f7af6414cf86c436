"""Wrappers a user of the OST env needs.

* :class:`ResidualAction`: the agent's action corrects a reference policy's (by default
  :class:`ost_env.policies.FittedCamera`): ``env action = clip(base(obs) + scale * a)``,
  so RL starts from the fitted camera instead of from noise. ``a`` has the env's action
  space; ``scale`` is in the env's action units: one unit of ``a`` moves a point by
  ``scale * action_reach * W / 2`` pixels across (0.25 at reach 2: a quarter image width).
* A flat observation is the env option ``flat_obs=True`` (every key 1-D).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np

from ost_env.policies import FittedCamera


class ResidualAction(gym.ActionWrapper, gym.utils.RecordConstructorArgs):
    """``step(a)`` acts with ``clip(base(obs) + scale * a, -1, 1)`` (see the module docstring).

    ``base`` is a policy factory taking the env (default :class:`FittedCamera`); the env
    must give the structured observation (``flat_obs`` off), which the base policy reads.
    """

    def __init__(
        self,
        env: gym.Env,
        base: Callable[[gym.Env], Callable[[dict[str, np.ndarray]], np.ndarray]] = FittedCamera,
        scale: float = 0.25,
    ):
        gym.utils.RecordConstructorArgs.__init__(self, base=base, scale=scale)
        gym.ActionWrapper.__init__(self, env)
        self.base = base(env)
        self.scale = float(scale)
        self._obs: dict[str, np.ndarray] | None = None

    def reset(self, **kwargs: Any):
        obs, info = self.env.reset(**kwargs)
        self._obs = obs
        return obs, info

    def step(self, action: np.ndarray):
        obs, reward, terminated, truncated, info = super().step(action)
        self._obs = obs
        return obs, reward, terminated, truncated, info

    def action(self, action: np.ndarray) -> np.ndarray:
        if self._obs is None:
            raise gym.error.ResetNeeded("ResidualAction: call reset() before step()")
        base = self.base(self._obs)
        return np.clip(base + self.scale * np.asarray(action), -1.0, 1.0).astype(np.float32)
