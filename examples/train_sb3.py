"""SB3 PPO on a small OST env, its mean reward printed beside the reference policies'.

    python examples/train_sb3.py [--dataset data/sim] [--steps 4096] [--windows 100]

Without ``--dataset`` the env is live (its own SUMO simulation). The observation is the
flat one (``flat_obs``: 1-D keys, SB3's preferred shape) with ``MultiInputPolicy``; a short
run like this one learns little, it shows that the env trains end to end.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402

import ost_env  # noqa: E402, F401
from ost_env.policies import POLICIES, evaluate  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", default=None, help="replay this dataset (default: live)")
    ap.add_argument("--steps", type=int, default=4096, help="PPO timesteps (4096)")
    ap.add_argument("--windows", type=int, default=100, help="windows scored per policy (100)")
    ap.add_argument("--seed", type=int, default=0, help="seed (0)")
    a = ap.parse_args(argv)
    from stable_baselines3 import PPO

    small = {"t_obs": 10, "t_pred": 10, "max_in_sight": 6, "max_out_of_sight": 2}
    if a.dataset:
        small["dataset"] = a.dataset
    env = gym.make("OST-Urban-v0", config={**small, "flat_obs": True})
    model = PPO("MultiInputPolicy", env, n_steps=512, batch_size=128, seed=a.seed, verbose=0)
    model.learn(total_timesteps=a.steps)

    def ppo(obs: dict[str, np.ndarray]) -> np.ndarray:
        return model.predict(obs, deterministic=True)[0]

    print(
        f"PPO {a.steps} steps   mean reward {evaluate(env, ppo, a.windows, a.seed)['reward']:.3f}"
    )
    env.close()
    ref = gym.make("OST-Urban-v0", config={**small, "expose_camera": True})
    for name, cls in POLICIES.items():
        r = evaluate(ref, cls(ref), a.windows, a.seed)["reward"]
        print(f"{name:16} mean reward {r:.3f}")
    ref.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
