"""Scenes/s and usable windows/s with K = 1, 2, 4 egos per simulation (issue 14), and with
S frames per SUMO step and W seconds of warm-up.

Runs ``python -m simgen.generate`` once per K (and S: ``--frames-per-step``, W:
``--warmup``), one after another, with the same flags otherwise (default: ``--n 1000 --workers 2``, the urban
preset), and prints for each the wall time, the CPU time of the generator's processes,
scenes/s and the usable windows (natural / masked) with their rate::

    python bench/bench_egos.py                          # K = 1, 2, 4, --n 1000 --workers 2
    python bench/bench_egos.py --egos 1 4 -- --n 200 --workers 1
    python bench/bench_egos.py --egos 1 8 --repeats 3 -- --n 1000 --workers 2 --frames 200
    python bench/bench_egos.py --egos 8 --steps 1 2 3 --repeats 3 -- --n 1000 --workers 2 --frames 200
    python bench/bench_egos.py --egos 8 --steps 1 5 --warmups 200 100 --repeats 3 -- --n 1000 --workers 2 --frames 200

The machine is shared: compare figures of one run only, and read the CPU time beside the
wall time (it is less moved by other work on the machine). ``--repeats R`` runs R rounds
(each round every K once, the order turned by one each round, so that a slow spell does not
fall on one K) and prints each K's median wall and CPU time with the wall range; the same
seed gives the same dataset every round, so the windows are the same.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from simgen.report import totals  # noqa: E402

DEFAULT_FLAGS = ["--n", "1000", "--workers", "2"]


def run(
    k: int, flags: list[str], out: Path, steps: int = 1, warmup: float | None = None
) -> dict[str, float]:
    """Generate with ``--egos-per-sim k --frames-per-step steps`` (and ``--warmup warmup``
    unless None); wall and CPU seconds, scenes, usable windows."""
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, "-m", "simgen.generate", *flags, "--egos-per-sim", str(k)]
    cmd += ["--frames-per-step", str(steps)]
    cmd += [] if warmup is None else ["--warmup", f"{warmup:g}"]
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    subprocess.run(
        [*cmd, "--out", str(out), "--overwrite", "--quiet"],
        env=env,
        check=True,
        stdout=subprocess.DEVNULL,  # the run summary; errors still reach stderr
    )
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    t = totals(json.loads((out / "manifest.json").read_text()))
    u = t["usable"]
    return {
        "wall": wall,
        "cpu": cpu,
        "scenes": t["scenes"],
        "natural": u["natural"]["windows"],
        "masked": u["masked"]["windows"],
        "natural_scenes": u["natural"]["scenes"],
    }


def rounds(ks: list, repeats: int) -> list:
    """The order the runs go in: ``repeats`` rounds of every K (or (K, S) pair), each round's
    order turned by one from the round before (K = 1, 4, 8 then 4, 8, 1 then 8, 1, 4)."""
    return [ks[(i + r) % len(ks)] for r in range(repeats) for i in range(len(ks))]


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--egos", type=int, nargs="+", default=[1, 2, 4], help="values of K")
    p.add_argument(
        "--steps", type=int, nargs="+", default=[1], help="values of S, frames per SUMO step"
    )
    p.add_argument(
        "--warmups",
        type=float,
        nargs="+",
        default=[None],
        help="values of W, --warmup seconds (default: the flags' or the preset's)",
    )
    p.add_argument(
        "--repeats", type=int, default=1, help="rounds of every K; medians are printed (default 1)"
    )
    p.add_argument(
        "flags", nargs="*", help="generator flags after -- (default: --n 1000 --workers 2)"
    )
    a = p.parse_args()
    if a.repeats < 1:
        p.error(f"--repeats must be at least 1, got {a.repeats}")
    flags = a.flags or DEFAULT_FLAGS
    warm = "" if a.warmups == [None] else " --warmup W"
    print(
        f"config: python -m simgen.generate {' '.join(flags)} --egos-per-sim K "
        f"--frames-per-step S{warm}"
    )
    if a.repeats > 1:
        print(f"{a.repeats} rounds; wall and CPU s are medians, the wall's range in brackets")
    print(f"{'K':>2} {'S':>2} {'W':>4} {'wall s':>8} {'cpu s':>8} {'scenes/s':>9} {'natural':>8} "
          f"{'masked':>7} {'nat/s':>7} {'mask/s':>7} {'usable scenes':>14}")  # fmt: skip
    configs = [(k, s, w) for k in a.egos for s in a.steps for w in a.warmups]
    runs: dict[tuple, list[dict[str, float]]] = {c: [] for c in configs}
    with tempfile.TemporaryDirectory(prefix="bench-egos-") as tmp:
        for k, s, w in rounds(configs, a.repeats):
            runs[k, s, w].append(run(k, flags, Path(tmp) / f"k{k}s{s}w{w}", s, w))
            if a.repeats == 1:
                show((k, s, w), runs[k, s, w])
    if a.repeats > 1:
        for c in configs:
            show(c, runs[c])
    return 0


def show(config: tuple, rs: list[dict[str, float]]) -> None:
    """One (K, S, W)'s line (W "-": the flags' warm-up): the median wall and CPU s of its
    runs (the wall's range if several)."""
    k, s, warmup = config
    warm = "-" if warmup is None else f"{warmup:g}"
    r = rs[0]
    w = statistics.median(x["wall"] for x in rs)
    cpu = statistics.median(x["cpu"] for x in rs)
    spread = ""
    if len(rs) > 1:
        walls = [x["wall"] for x in rs]
        spread = f"  (wall {min(walls):.1f}-{max(walls):.1f})"
    print(
        f"{k:>2} {s:>2} {warm:>4} {w:8.1f} {cpu:8.1f} {r['scenes'] / w:9.2f} {r['natural']:8d} "
        f"{r['masked']:7d} {r['natural'] / w:7.1f} {r['masked'] / w:7.1f} "
        f"{r['natural_scenes']:>6d} of {r['scenes']}{spread}",
        flush=True,
    )


if __name__ == "__main__":
    raise SystemExit(main())
