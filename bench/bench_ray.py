"""The Ray part of ``bench/bench_generate.py --ray``: scenes/s with ``--ray auto`` (a local Ray
on this machine's cores) beside ``--workers 2`` on the same config, in one run.

Each side is ``python -m simgen.generate`` in a fresh process and folder, in a session of its
own (Linux shares CPU between sessions first when autogroup scheduling is on: a side that ran
in this bench's session would compete with it, while Ray's workers run in the session of
Ray's raylet). The sides alternate ``repeats`` times; each side's figure is its fastest run.
A run's time is the ``elapsed`` of its summary (from the config read to the last manifest
write, so the pool's process start-up counts, the interpreter's import does not); Ray's
start-up (``ray.init`` of a local cluster, from its ``ray`` summary line) is taken out of the
Ray run and reported beside it, with the ratio both without and with it. Goal: Ray's overhead
within 10 % of ``--workers 2`` (ratio of the run times <= 1.10).
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _run(flags: list[str]) -> tuple[float, float]:
    """(elapsed s, Ray start-up s or 0) of one generate run in its own session."""
    proc = subprocess.run(
        [sys.executable, "-m", "simgen.generate", *flags, "--quiet"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        start_new_session=True,
        env={**os.environ, "OMP_NUM_THREADS": "1"},
    )
    if proc.returncode != 0:
        raise SystemExit(f"generate {flags} failed: {proc.stderr.strip()[-2000:]}")
    elapsed = float(re.search(r"^elapsed\s+([\d.]+) s", proc.stdout, re.M).group(1))
    ray = re.search(r"^ray\s+.* in ([\d.]+) s$", proc.stdout, re.M)
    return elapsed, float(ray.group(1)) if ray else 0.0


def ray_part(n: int, per_sim: int, repeats: int) -> dict[str, float]:
    """Print and return the figures: seconds for each side, Ray's start-up, the ratios."""
    flags = ["--n", str(n), "--scenes-per-sim", str(per_sim)]
    pool, rayed, startup = [], [], []
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(repeats):
            pool.append(_run([*flags, "--workers", "2", "--out", f"{tmp}/w2-{k}"])[0])
            elapsed, start = _run([*flags, "--ray", "auto", "--out", f"{tmp}/ray-{k}"])
            rayed.append(elapsed - start)
            startup.append(start)
    w2, r, s = min(pool), min(rayed), min(startup)
    fig = {
        "workers2_s": w2,
        "ray_s": r,
        "ray_startup_s": s,
        "ratio": r / w2,
        "ratio_with_startup": (r + s) / w2,
    }
    print(
        f"[ray] --n {n} --scenes-per-sim {per_sim} ({-(-n // per_sim)} simulations, default "
        f"frames), fastest of {repeats} alternating runs, {os.cpu_count()} cores:"
    )
    print(f"  --workers 2      {w2:7.1f} s  {n / w2:6.2f} scenes/s")
    print(f"  --ray auto       {r:7.1f} s  {n / r:6.2f} scenes/s (Ray's start-up not included)")
    print(f"  Ray start-up     {s:7.1f} s  (a local cluster's ray.init; runs: {_list(startup)})")
    print(
        f"  ratio ray / workers 2: {fig['ratio']:.3f} (goal <= 1.10); "
        f"with Ray's start-up {fig['ratio_with_startup']:.3f}"
    )
    print(f"  runs (s): workers 2 {_list(pool)}; ray {_list(rayed)}")
    return fig


def _list(xs: list[float]) -> str:
    return ", ".join(f"{x:.1f}" for x in xs)
