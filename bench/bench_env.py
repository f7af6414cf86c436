"""Env speed: OST-Urban-v0 replayed and live beside HighwayEnv's highway-fast-v0, one run.

    python bench/bench_env.py [--dataset data/sim] [--seconds 5] [--rounds 3] [--highway]

Each env takes random actions (resets included) for ``--seconds`` per round; rounds of the
envs alternate and each env counts its best round, because this machine's noise only ever
adds time. Replay runs twice: as made (each shard's SHA-256 checked at its first read, about
0.4 s per 110 MB shard of ``make demo``, which a short bench meets for most shards) and with
``verify_checksums=False``, the steady state of a long run whose shards are all checked; and
that steady state once more with the next scene prepared in a thread of the env's process
(``read_ahead="thread"``) instead of the default ``auto`` (a worker process after 4
episodes). Prints steps/s, frames/s (frames of 10 Hz clip the window moved per second:
``stride`` per step) and each against highway-fast-v0, then the live env's reset times:
the first reset (simulation start + warm-up; the map already cached), seeded resets (a
restart each) and plain resets (the next clip of the running simulation). ``--highway`` adds
``OST-Highway-v0`` live (highway-env's traffic on map highway) to the rounds and its reset
times (every reset records a new highway-env episode).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import gymnasium as gym  # noqa: E402

import ost_env  # noqa: E402, F401


def run_for(env: gym.Env, seconds: float, seed: int) -> tuple[int, float]:
    """(steps, wall seconds) of random actions for about ``seconds``, resets included."""
    env.action_space.seed(seed)
    env.reset(seed=seed)
    steps, t0 = 0, time.perf_counter()
    while True:
        for _ in range(20):
            _, _, term, trunc, _ = env.step(env.action_space.sample())
            steps += 1
            if term or trunc:
                env.reset()
        dt = time.perf_counter() - t0
        if dt >= seconds:
            return steps, dt


def reset_times(env: gym.Env, n: int) -> dict[str, float]:
    """Seconds: first reset, median seeded reset, median plain reset."""
    t = time.perf_counter()
    env.reset(seed=0)
    first = time.perf_counter() - t
    seeded, plain = [], []
    for k in range(n):
        t = time.perf_counter()
        env.reset(seed=k + 1)
        seeded.append(time.perf_counter() - t)
        t = time.perf_counter()
        env.reset()
        plain.append(time.perf_counter() - t)
    return {
        "first": first,
        "seeded": statistics.median(seeded),
        "plain": statistics.median(plain),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", default="data/sim", help="replayed dataset (data/sim)")
    ap.add_argument("--seconds", type=float, default=5.0, help="seconds per env and round (5)")
    ap.add_argument("--rounds", type=int, default=3, help="alternating rounds (3)")
    ap.add_argument("--resets", type=int, default=5, help="live resets timed of each kind (5)")
    ap.add_argument("--highway", action="store_true", help="also time OST-Highway-v0 live")
    a = ap.parse_args(argv)

    import highway_env  # noqa: F401

    replay = {"dataset": a.dataset}
    envs = {
        "highway-fast-v0": gym.make("highway-fast-v0"),
        "OST replay": gym.make("OST-Urban-v0", config=replay),
        "OST replay (steady)": gym.make(
            "OST-Urban-v0", config={**replay, "verify_checksums": False}
        ),
        "OST replay (thread)": gym.make(
            "OST-Urban-v0", config={**replay, "verify_checksums": False, "read_ahead": "thread"}
        ),
        "OST live": gym.make("OST-Urban-v0"),
    }
    if a.highway:
        envs["OST-Highway live"] = gym.make("OST-Highway-v0")
    stride = {name: 10 for name in envs}
    stride["highway-fast-v0"] = None
    best: dict[str, float] = {}
    try:
        times = {"OST live": reset_times(envs["OST live"], a.resets)}
        if a.highway:
            times["OST-Highway live"] = reset_times(envs["OST-Highway live"], a.resets)
        for r in range(a.rounds):
            for name, env in envs.items():
                steps, dt = run_for(env, a.seconds, seed=r)
                best[name] = max(best.get(name, 0.0), steps / dt)
    finally:
        for env in envs.values():
            env.close()
    base = best["highway-fast-v0"]
    print(f"{'env':20} {'steps/s':>10} {'frames/s':>10} {'x highway-fast':>15}")
    for name, sps in best.items():
        frames = f"{sps * stride[name]:10.0f}" if stride[name] else f"{'':>10}"
        print(f"{name:20} {sps:10.1f} {frames} {sps / base:15.1f}")
    for name, t in times.items():
        print(
            f"{name} reset: first {t['first'] * 1e3:.0f} ms (start + warm-up), "
            f"seeded {t['seeded'] * 1e3:.0f} ms (restart), plain {t['plain'] * 1e3:.0f} ms "
            "(next clip), medians"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
