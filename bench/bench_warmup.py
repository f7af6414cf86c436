"""How long the warm-up must be: vehicles and persons in the simulation over simulated time.

Starts the first simulation of a run (urban preset, seed 0, the flags' K and S) and prints
the number of vehicles and persons every ``--every`` simulated seconds, so that a shorter
``--warmup`` can be chosen where the counts have levelled off::

    python bench/bench_warmup.py                           # K = 8, S = 1, to 400 s
    python bench/bench_warmup.py --egos 8 --frames-per-step 5 --until 300
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path
from tempfile import TemporaryDirectory

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from simgen.chunk import make_backend  # noqa: E402
from simgen.config import GeneratorConfig  # noqa: E402
from simgen.produce import make_map  # noqa: E402


def counts(egos: int, every: int, until: float, step: float, frames: int) -> list[tuple]:
    """(simulated s, vehicles, persons) from 0 to ``until`` s, every ``step`` s."""
    cfg = GeneratorConfig(frames=frames)
    cfg = replace(cfg, traffic=replace(cfg.traffic, egos_per_sim=egos, frames_per_step=every))
    cfg.validate()
    rows = []
    with TemporaryDirectory(prefix="bench-warmup-") as tmp:
        folder = make_map(cfg, Path(tmp))
        with make_backend(cfg, 0, folder / "net.net.xml", Path(tmp), None) as backend:
            ls, t = backend.libsumo, 0.0
            while True:
                rows.append((t, len(ls.vehicle.getIDList()), len(ls.person.getIDList())))
                if t + step > until + 1e-9:
                    break
                backend.warm_up(step)
                t += step
    return rows


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--egos", type=int, default=8, help="K, egos per simulation (default 8)")
    p.add_argument("--frames-per-step", type=int, default=1, help="S (default 1)")
    p.add_argument("--until", type=float, default=400.0, help="simulated seconds (default 400)")
    p.add_argument("--every", type=float, default=20.0, help="seconds between counts (20)")
    p.add_argument("--frames", type=int, default=200, help="frames per scene (default 200)")
    a = p.parse_args()
    print(f"urban preset, seed 0, simulation 0, K = {a.egos}, S = {a.frames_per_step}")
    print(f"{'t s':>6} {'vehicles':>9} {'persons':>8}")
    for t, v, n in counts(a.egos, a.frames_per_step, a.until, a.every, a.frames):
        print(f"{t:6.0f} {v:9d} {n:8d}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
