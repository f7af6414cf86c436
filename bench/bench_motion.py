"""How the agents move, with SUMO stepped once every S frames (``--frames-per-step S``).

Stepping SUMO less often makes the generator faster (``bench/bench_egos.py --steps``) and
changes the traffic: SUMO's models run at a longer step, and the frames between two steps
are interpolated (an agent's speed is then constant between steps). This bench generates
the same flags once per S and prints, from the tracks table, what a user of the data would
check: pedestrian and vehicle speeds frame to frame, vehicles' acceleration frame to frame
and over 1 s, and the usable windows::

    python bench/bench_motion.py                                  # S = 1, 3, 5
    python bench/bench_motion.py --steps 1 2 -- --n 200 --workers 2 --frames 400

Speeds are of the footprint centres (``x``, ``y``), in m/s, over consecutive frames of one
agent in one scene; "over 1 s" compares the mean speeds of two consecutive seconds.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_FLAGS = ["--n", "200", "--workers", "2", "--egos-per-sim", "8", "--frames", "200"]
VEHICLES = ("vehicle", "truck", "bus")


def motion(root: Path) -> dict[str, float]:
    """The motion figures of dataset ``root`` (see the module doc)."""
    t = pq.read_table(
        Path(root) / "tracks", columns=["scene_id", "agent_id", "agent_type", "frame", "x", "y"]
    )
    agent = t["agent_id"].combine_chunks().dictionary_encode().indices.to_numpy()
    scene, frame = t["scene_id"].to_numpy(), t["frame"].to_numpy()
    order = np.lexsort((frame, agent, scene))
    scene, agent, frame = scene[order], agent[order], frame[order]
    kind = np.asarray(t["agent_type"].to_numpy(zero_copy_only=False))[order]
    x, y = t["x"].to_numpy()[order], t["y"].to_numpy()[order]
    fps = json.loads((Path(root) / "manifest.json").read_text())["config"]["fps"]

    def follows(lag: int) -> np.ndarray:
        """Rows i whose row i + lag is the same agent ``lag`` frames later."""
        n = len(frame) - lag
        if n <= 0:
            return np.zeros(0, dtype=np.int64)
        same = (scene[lag:] == scene[:n]) & (agent[lag:] == agent[:n])
        return np.flatnonzero(same & (frame[lag:] - frame[:n] == lag))

    i = follows(1)
    speed = np.full(len(frame), np.nan)
    speed[i] = np.hypot(x[i + 1] - x[i], y[i + 1] - y[i]) * fps
    j = follows(1)
    j = j[np.isfinite(speed[j]) & np.isfinite(speed[j + 1])]
    acc = np.abs(speed[j + 1] - speed[j]) * fps
    sec = int(round(fps))  # frames in one second
    k = follows(2 * sec)
    u = np.hypot(x[k + sec] - x[k], y[k + sec] - y[k])  # m in the first second
    w = np.hypot(x[k + 2 * sec] - x[k + sec], y[k + 2 * sec] - y[k + sec])  # ... the next
    acc_1s = np.abs(w - u)
    ped, veh = kind[i] == "pedestrian", np.isin(kind[i], VEHICLES)
    s = speed[i]
    return {
        "ped_median": float(np.median(s[ped])),
        "ped_p99": float(np.percentile(s[ped], 99)),
        "ped_over3": float(np.mean(s[ped] > 3.0) * 100),
        "veh_median": float(np.median(s[veh])),
        "veh_stopped": float(np.mean(s[veh] < 0.1) * 100),
        "acc_p99": float(np.percentile(acc[np.isin(kind[j], VEHICLES)], 99)),
        "acc1_p99": float(np.percentile(acc_1s[np.isin(kind[k], VEHICLES)], 99)),
    }


def usable(root: Path) -> tuple[int, int]:
    """(natural, masked) usable windows, from the manifest's report."""
    u = json.loads((Path(root) / "manifest.json").read_text())["usable"]
    return u["natural"]["windows"], u["masked"]["windows"]


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, nargs="+", default=[1, 3, 5], help="values of S")
    p.add_argument("flags", nargs="*", help=f"generator flags after -- (default: {DEFAULT_FLAGS})")
    a = p.parse_args()
    flags = a.flags or DEFAULT_FLAGS
    print(f"config: python -m simgen.generate {' '.join(flags)} --frames-per-step S")
    print(f"{'S':>2} {'ped m/s':>8} {'p99':>5} {'>3 m/s %':>9} {'veh m/s':>8} {'stopped %':>10} "
          f"{'|acc| p99':>10} {'over 1 s':>9} {'natural':>8} {'masked':>7}")  # fmt: skip
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    with tempfile.TemporaryDirectory(prefix="bench-motion-") as tmp:
        for s in a.steps:
            out = Path(tmp) / f"s{s}"
            cmd = [sys.executable, "-m", "simgen.generate", *flags, "--frames-per-step", str(s)]
            cmd += ["--out", str(out), "--overwrite", "--quiet"]
            subprocess.run(cmd, env=env, check=True, stdout=subprocess.DEVNULL)
            m, (nat, mask) = motion(out), usable(out)
            print(
                f"{s:>2} {m['ped_median']:8.2f} {m['ped_p99']:5.2f} {m['ped_over3']:9.3f} "
                f"{m['veh_median']:8.2f} {m['veh_stopped']:10.1f} {m['acc_p99']:10.2f} "
                f"{m['acc1_p99']:9.2f} {nat:8d} {mask:7d}",
                flush=True,
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
