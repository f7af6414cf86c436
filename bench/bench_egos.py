"""Scenes/s and usable windows/s with K = 1, 2, 4 egos per simulation (issue 14).

Runs ``python -m simgen.generate`` once per K, one after another, with the same flags
otherwise (default: ``--n 1000 --workers 2``, the urban preset), and prints for each K the
wall time, the CPU time of the generator's processes, scenes/s and the usable windows
(natural / masked) with their rate::

    python bench/bench_egos.py                          # K = 1, 2, 4, --n 1000 --workers 2
    python bench/bench_egos.py --egos 1 4 -- --n 200 --workers 1

The machine is shared: compare figures of one run only, and read the CPU time beside the
wall time (it is less moved by other work on the machine).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from simgen.report import totals  # noqa: E402

DEFAULT_FLAGS = ["--n", "1000", "--workers", "2"]


def run(k: int, flags: list[str], out: Path) -> dict[str, float]:
    """Generate with ``--egos-per-sim k``; wall and CPU seconds, scenes, usable windows."""
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, "-m", "simgen.generate", *flags, "--egos-per-sim", str(k)]
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    subprocess.run([*cmd, "--out", str(out), "--overwrite", "--quiet"], env=env, check=True)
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


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--egos", type=int, nargs="+", default=[1, 2, 4], help="values of K")
    p.add_argument(
        "flags", nargs="*", help="generator flags after -- (default: --n 1000 --workers 2)"
    )
    a = p.parse_args()
    flags = a.flags or DEFAULT_FLAGS
    print(f"config: python -m simgen.generate {' '.join(flags)} --egos-per-sim K")
    print(f"{'K':>2} {'wall s':>8} {'cpu s':>8} {'scenes/s':>9} {'natural':>8} {'masked':>7} "
          f"{'nat/s':>7} {'mask/s':>7} {'usable scenes':>14}")  # fmt: skip
    with tempfile.TemporaryDirectory(prefix="bench-egos-") as tmp:
        for k in a.egos:
            r = run(k, flags, Path(tmp) / f"k{k}")
            w = r["wall"]
            print(
                f"{k:>2} {w:8.1f} {r['cpu']:8.1f} {r['scenes'] / w:9.2f} {r['natural']:8d} "
                f"{r['masked']:7d} {r['natural'] / w:7.1f} {r['masked'] / w:7.1f} "
                f"{r['natural_scenes']:>6d} of {r['scenes']}",
                flush=True,
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
