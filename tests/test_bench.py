"""The benchmark script runs from a fresh clone and prints figures that add up.

Speed itself is never asserted here (the machine's speed drifts); only that the bench
measures what it says: both sides time the same scenes, and the phases sit inside the run.
"""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import numpy as np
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
    lo, hi = map(float, re.search(r"range ([\d.]+)-([\d.]+)", out).groups())
    # Each simulation's line: raw vs generator ms a scene, then every whole run raw/generator.
    sims = re.findall(
        r"simulation (\d+): ([\d.]+) vs ([\d.]+) ms a scene \(whole runs, raw/generator: ([\d/ ]+)\)",
        out,
    )
    assert [int(k) for k, *_ in sims] == [0, 1]
    per = 2  # --per-sim
    raw_ms = [float(r) for _, r, _, _ in sims]
    gen_ms = [float(g) for _, _, g, _ in sims]
    assert raw > 0 and gen > 0
    # The totals are the simulations' per-scene figures added up (0.1 ms rounding each).
    assert raw == pytest.approx(sum(raw_ms) * per / 1000, abs=0.01 + 2 * 0.05 * per / 1000)
    assert gen == pytest.approx(sum(gen_ms) * per / 1000, abs=0.01 + 2 * 0.05 * per / 1000)
    # The ratio recomputed from the printed per-simulation times: two simulations, so the
    # median is the mean of the two ratios, and the range is their min and max.
    ratios = sorted(g / r for g, r in zip(gen_ms, raw_ms, strict=True))
    assert lo == pytest.approx(ratios[0], abs=0.006)
    assert hi == pytest.approx(ratios[1], abs=0.006)
    assert median == pytest.approx(sum(ratios) / 2, abs=0.006)
    # One repeat: each side's fastest run is its only run, so the whole-run figure is the
    # simulation's cost (start-up + scenes + write) a scene, rounded to 1 ms.
    for (*_, whole), want_r, want_g in zip(sims, raw_ms, gen_ms, strict=True):
        (run,) = whole.split()
        got_r, got_g = map(float, run.split("/"))
        assert got_r == pytest.approx(want_r, abs=0.6) and got_g == pytest.approx(want_g, abs=0.6)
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


def test_bench_egos_rounds_turn_the_order_and_medians_cover_every_round(monkeypatch):
    monkeypatch.syspath_prepend(str(ROOT))
    from bench.bench_egos import rounds

    assert rounds([1, 4, 8], 3) == [1, 4, 8, 4, 8, 1, 8, 1, 4]
    assert rounds([2], 2) == [2, 2]
    proc = subprocess.run(
        [sys.executable, "bench/bench_egos.py", "--egos", "1", "2", "--steps", "2",
         "--warmups", "5", "--repeats", "2", "--",
         "--n", "4", "--workers", "1", "--frames", "40", "--scenes-per-sim", "2",
         "--warmup", "5", "--t-obs", "10", "--t-pred", "10"],
        cwd=ROOT, capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    row = re.compile(r"^\s*\d+\s+\d+\s+\d+\s+[\d.]+\s+[\d.]+\s")  # K, S, W, wall, CPU, ...
    lines = [ln.split() for ln in proc.stdout.splitlines() if row.match(ln)]
    # one line a (K, S, W), after both rounds
    assert [ln[:3] for ln in lines] == [["1", "2", "5"], ["2", "2", "5"]]
    for ln in lines:
        lo, hi = map(float, re.search(r"wall ([\d.]+)-([\d.]+)", " ".join(ln)).groups())
        assert lo <= float(ln[3]) <= hi  # the median lies within the range of the rounds
        assert ln[-4:-2] == ["of", "4"]  # every scene counted


def test_bench_motion_figures_match_a_track_worked_out_by_hand(tmp_path, monkeypatch):
    import json

    import pyarrow as pa
    import pyarrow.parquet as pq

    monkeypatch.syspath_prepend(str(ROOT))
    from bench.bench_motion import motion

    # A car at 5 m/s for 10 frames, then 7 m/s (x = 0.5 f, then 5 + 0.7 (f - 10)); a walker
    # at 1.5 m/s; in scene 1, far away, a walker with the same id, whose frames go on from
    # the first's (sorted, its rows follow the first's): the two must not be joined.
    f = np.arange(30)
    car = np.where(f <= 10, 0.5 * f, 5 + 0.7 * (f - 10))
    rows = {"scene_id": [], "agent_id": [], "agent_type": [], "frame": [], "x": [], "y": []}
    for sid, aid, kind, xs, f0 in [(0, "v", "vehicle", car, 0),
                                   (0, "p", "pedestrian", 0.15 * f, 0),
                                   (1, "p", "pedestrian", 500 + 0.15 * f, 30)]:  # fmt: skip
        rows["scene_id"] += [sid] * 30
        rows["agent_id"] += [aid] * 30
        rows["agent_type"] += [kind] * 30
        rows["frame"] += (f0 + f).tolist()
        rows["x"] += xs.tolist()
        rows["y"] += [0.0] * 30
    (tmp_path / "tracks").mkdir()
    pq.write_table(pa.table(rows), tmp_path / "tracks" / "part-00000.parquet")
    (tmp_path / "manifest.json").write_text(json.dumps({"config": {"fps": 10.0}}))
    m = motion(tmp_path)
    assert m["ped_median"] == pytest.approx(1.5) and m["ped_over3"] == 0.0
    assert m["veh_median"] == pytest.approx(7.0) and m["veh_stopped"] == 0.0
    # speeds 5 (frames 0-9) then 7: one jump of 20 m/s^2 among 28 changes; p99 at 26.73 of 27
    assert m["acc_p99"] == pytest.approx(0.73 * 20.0)
    # |next second's metres - this second's| = 2 - 0.2 k for starts k = 0..9; p99 at 8.91 of 9
    assert m["acc1_p99"] == pytest.approx(1.8 + 0.91 * 0.2)


def test_bench_motion_prints_one_row_per_step_setting():
    proc = subprocess.run(
        [sys.executable, "bench/bench_motion.py", "--steps", "1", "2", "--",
         "--n", "2", "--workers", "1", "--frames", "40", "--scenes-per-sim", "2",
         "--warmup", "20", "--t-obs", "10", "--t-pred", "10"],
        cwd=ROOT, capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    rows = [ln.split() for ln in proc.stdout.splitlines() if re.match(r"^\s*\d+\s+[\d.]+\s", ln)]
    assert [r[0] for r in rows] == ["1", "2"] and all(len(r) == 10 for r in rows)
    assert all(0.5 < float(r[1]) < 2.5 for r in rows)  # walkers' median speed, m/s


def test_bench_warmup_counts_the_agents_at_each_simulated_time():
    proc = subprocess.run(
        [sys.executable, "bench/bench_warmup.py", "--egos", "2", "--frames-per-step", "2",
         "--until", "40", "--every", "20"],
        cwd=ROOT, capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    rows = [ln.split() for ln in proc.stdout.splitlines() if re.match(r"^\s*\d+\s+\d+\s+\d+$", ln)]
    assert [r[0] for r in rows] == ["0", "20", "40"]
    assert rows[0][1:] == ["0", "0"]  # nothing has departed before the first step
    assert int(rows[-1][1]) >= 2 and int(rows[-1][2]) > 0  # the two camera cars, the crowd


def test_bench_egos_passes_k_s_and_w_to_the_generator(tmp_path, monkeypatch):
    monkeypatch.syspath_prepend(str(ROOT))
    from bench import bench_egos

    seen = []
    monkeypatch.setattr(bench_egos.subprocess, "run", lambda cmd, **kw: seen.append(cmd))
    usable = {"natural": {"windows": 3, "scenes": 2}, "masked": {"windows": 1, "scenes": 1}}
    monkeypatch.setattr(bench_egos, "totals", lambda m: {"scenes": 2, "usable": usable})
    (tmp_path / "manifest.json").write_text("{}")
    got = bench_egos.run(8, ["--n", "2"], tmp_path, 5, 100.0)
    assert seen[0][3:] == [
        "--n",
        "2",
        "--egos-per-sim",
        "8",
        "--frames-per-step",
        "5",
        "--warmup",
        "100",
        "--out",
        str(tmp_path),
        "--overwrite",
        "--quiet",
    ]
    assert (got["scenes"], got["natural"], got["masked"]) == (2, 3, 1)
    bench_egos.run(1, ["--n", "2"], tmp_path)  # no W: the flags' own warm-up
    assert "--warmup" not in seen[1]
