"""The benchmark script runs from a fresh clone and prints figures that add up.

Speed itself is never asserted here (the machine's speed drifts); only that the bench
measures what it says: both sides time the same scenes, and the phases sit inside the run.
"""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).parents[1]


def run_bench(*args: str) -> str:
    proc = subprocess.run(
        [sys.executable, "bench/bench_generate.py", *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr
    return proc.stdout


@pytest.mark.slow
def test_ratio_and_phases_parts_print_consistent_figures():
    out = run_bench(
        "--parts", "ratio", "phases", "--ratio-n", "4", "--per-sim", "2", "--repeats", "1"
    )
    raw = float(re.search(r"raw libsumo stepping \+ position getters:\s+([\d.]+) s", out)[1])
    gen = float(re.search(r"generator \(simulate \+ label \+ write\):\s+([\d.]+) s", out)[1])
    median = float(re.search(r"ratio generator / raw: median ([\d.]+) over 2 simulations", out)[1])
    assert raw > 0 and gen > 0
    # With two simulations the median is the mean of their ratios, which lies between them.
    lo, hi = map(float, re.search(r"range ([\d.]+)-([\d.]+)", out).groups())
    assert lo <= median <= hi
    phases = dict(re.findall(r"^  (\S.*?)\s{2,}([\d.]+)$", out, flags=re.M))
    label = float(phases["label: all (build_scene)"])
    parts = sum(
        float(phases[k])
        for k in phases
        if k.startswith("label: ") and "all" not in k and "of which" not in k
    )
    assert 0 < parts <= label + 0.05  # the labelled phases happen inside build_scene
    assert float(phases["label:   of which building rays"]) <= float(phases["label: occlusion"])
    write = float(phases["write: all (write_shard)"])
    assert 0 < float(phases["write: Parquet"]) <= write
