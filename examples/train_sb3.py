"""SB3 PPO on an OST env, its mean reward printed beside the reference policies' and a
constant guess, all over the same windows.

    python examples/train_sb3.py [--id OST-Urban-v0] [--dataset data/sim] [--steps 4096]

Without ``--dataset`` the env is live (its own SUMO simulation). PPO sees the flat
observation (``flat_obs``: 1-D keys, SB3's preferred shape) with ``MultiInputPolicy``; the
reference policies read the structured one of an otherwise identical env. Every mean is
``evaluate()``'s: the reward per scored window, ``-(MSE-D + MSE-P) / reward_scale``, over
the first ``--windows`` windows after ``reset(seed=--seed)`` (the same windows for all, as
``python -m ost_env.policies`` scores them); SB3's own ``ep_rew_mean`` is a sum per episode
(up to 30 windows) instead. ``centre`` puts every point at the image centre: under the
masked protocol the targets are in the image, so this constant is a strong floor.

Each window is scored on its own and the action does not change the windows that follow,
so the task is a contextual bandit: PPO runs with ``gamma = 0`` (the value of a window is
its own reward, not the next 30 windows', which no action can change), rewards scaled to
unit variance for training only (``VecNormalize``; the printed means are the env's), and a
smaller initial action noise (``log_std_init=-1``: std 0.37 of the action's [-1, 1]) than
SB3's 1, whose clipped draws mostly land far off. Torch runs one thread: for networks this
small more threads only contend (about 30x slower here on a loaded 2-core machine).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402

import ost_env  # noqa: E402, F401
from ost_env.policies import POLICIES, evaluate  # noqa: E402


def make_ppo(env: gym.Env, seed: int = 0):
    """PPO for the OST bandit (see the module docstring) on ``env`` (a ``flat_obs`` env)."""
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    torch.set_num_threads(1)
    train = VecNormalize(DummyVecEnv([lambda: env]), norm_obs=False, gamma=0.0)
    return PPO(
        "MultiInputPolicy",
        train,
        n_steps=512,
        batch_size=128,
        gamma=0.0,
        policy_kwargs={"log_std_init": -1.0},
        seed=seed,
        verbose=0,
    )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--id", default="OST-Urban-v0", help="environment id (OST-Urban-v0)")
    ap.add_argument("--dataset", default=None, help="replay this dataset (default: live)")
    ap.add_argument("--steps", type=int, default=4096, help="PPO timesteps = windows (4096)")
    ap.add_argument("--windows", type=int, default=100, help="windows scored per policy (100)")
    ap.add_argument("--seed", type=int, default=0, help="seed of PPO and of the scored windows")
    ap.add_argument("--config", default="{}", help="more env options as JSON (default none)")
    a = ap.parse_args(argv)
    config = json.loads(a.config)
    if a.dataset:
        config["dataset"] = a.dataset
    env = gym.make(a.id, config={**config, "flat_obs": True})
    t = time.perf_counter()
    model = make_ppo(env, a.seed)
    model.learn(total_timesteps=a.steps)
    took = time.perf_counter() - t

    def ppo(obs: dict[str, np.ndarray]) -> np.ndarray:
        return model.predict(obs, deterministic=True)[0]

    r = evaluate(env, ppo, a.windows, a.seed)
    print(f"{a.id} {json.dumps(config)}, {a.windows} windows, seed {a.seed}")
    print(
        f"PPO ({a.steps} steps, {took:.0f} s)  mean reward {r['reward']:9.3f}  ADE {r['ade']:6.1f} px"
    )
    env.close()
    ref = gym.make(a.id, config={**config, "expose_camera": True})
    centre = np.zeros(ref.action_space.shape, np.float32)  # action 0: the image centre
    for name, policy in [("centre", lambda obs: centre)] + [
        (name, cls(ref)) for name, cls in POLICIES.items()
    ]:
        r = evaluate(ref, policy, a.windows, a.seed)
        print(f"{name:22} mean reward {r['reward']:9.3f}  ADE {r['ade']:6.1f} px")
    ref.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
