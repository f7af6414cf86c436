"""Generator speed against raw libsumo stepping, end-to-end throughput, and peak memory.

Prints three figures:

1. ratio: the generator's time for a set of chunks (start SUMO, simulate, project,
   occlusion, noise, write Parquet) divided by raw libsumo stepping of the same simulations
   (same seeds, same trips, same start-up and frames, reading every agent's position with
   libsumo's public getters). Neither side's warm-up is timed. Runs of the two sides
   alternate, ``--repeats`` times each; every scene's figure is its fastest over the runs
   (noise on a shared machine only adds time, and it comes in bursts shorter than a run),
   and so are the start-up and the shard write. The ratio printed is the median over the
   simulations. Goal: <= 1.5.
2. end-to-end: ``python -m simgen.generate --n N --workers W`` wall time and scenes/s.
   Goal: 1000 scenes of 200 frames in under 60 s with 2 workers.
3. peak memory (max RSS of the generator's processes) for two values of ``--n``:
   it should not grow with ``--n``.

Usage::

    python bench/bench_generate.py                 # all three, defaults as in the goals
    python bench/bench_generate.py --skip-full     # only the ratio and memory parts
    python bench/bench_generate.py --parts ratio   # only the ratio
    python bench/bench_generate.py --parts phases  # where the generator's time goes
    python bench/bench_generate.py --parts ratio highway  # both backends' ratios in one run
    python bench/bench_generate.py --ray --ray-n 200      # --ray beside --workers 2 (bench_ray.py)
    python bench/bench_generate.py --egos 1 2 4           # K egos per simulation (bench_egos.py)
    python bench/bench_generate.py --loader               # loader memory 1x -> 4x (bench_loader.py)

4. highway (only when asked, ``--parts highway``): the highway-env backend's scenes/s on each
   map of ``--highway-maps`` and its ratio to raw highway-env stepping of the same traffic
   (the same episodes reset with the same seeds, the ego and the traffic's entries and exits
   as the backend keeps them, every vehicle's position read; no walkers, no labels). Goal <= 1.5.
"""

from __future__ import annotations

import argparse
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from simgen.backends.sumo import SumoBackend
from simgen.chunk import make_backend, run_chunk
from simgen.config import GeneratorConfig
from simgen.dataset import write_shard
from simgen.generate import make_map
from simgen.maps import open_map


@dataclass
class Run:
    """One run of one simulation: seconds for start-up, for each scene, and for the rest
    (writing the shard; zero for raw stepping). The warm-up is never included."""

    start: float
    scenes: list[float]
    rest: float = 0.0


def raw_stepping(cfg: GeneratorConfig, chunk: int, net: Path, junction: str | None = None) -> Run:
    """Start the chunk's simulation and step its recorded frames, reading every agent's
    position with libsumo's public getters, timing each scene's frames. The traffic is the
    generator's: the ego's route upkeep and the focus traffic run on the same steps
    (``junction``: the one a fixed camera watches, see ``simgen.chunk.chunk_junction``)."""
    n_scenes = len(cfg.chunk_scenes(chunk))
    t0 = time.perf_counter()
    backend = make_backend(cfg, chunk, net, junction=junction)
    backend.start()
    import libsumo as ls

    V, Pn = ls.vehicle, ls.person
    scenes = []
    try:
        start = time.perf_counter() - t0
        backend.warm_up(cfg.traffic.warmup)
        for _ in range(n_scenes):
            t = time.perf_counter()
            for _ in range(cfg.frames):
                ls.simulationStep()
                backend.upkeep(V.getIDList())
                for v in V.getIDList():
                    V.getPosition(v)
                for p in Pn.getIDList():
                    Pn.getPosition(p)
            scenes.append(time.perf_counter() - t)
    finally:
        t = time.perf_counter()
        backend.close()
        start += time.perf_counter() - t
    return Run(start, scenes)


def generator(
    cfg: GeneratorConfig, chunk: int, map_dir: Path, out: Path, backend_cls: type = SumoBackend
) -> Run:
    """The generator on the chunk: start-up, each scene (simulate and label) and the shard
    write, timed apart; the warm-up is excluded as in :func:`raw_stepping`."""
    info, buildings = open_map(map_dir)
    marks: list[float] = []
    original = backend_cls.warm_up

    def timed_warm_up(self, seconds):
        marks.append(time.perf_counter())
        original(self, seconds)
        marks.append(time.perf_counter())

    backend_cls.warm_up = timed_warm_up
    try:
        t0 = time.perf_counter()
        scenes = run_chunk(
            cfg, chunk, map_dir, info, buildings, on_scene=lambda: marks.append(time.perf_counter())
        )
        t_end = time.perf_counter()
        write_shard(out, chunk, scenes)
        rest = time.perf_counter() - t_end
    finally:
        backend_cls.warm_up = original
    start = (marks[0] - t0) + (t_end - marks[-1])  # up to the warm-up, and closing
    return Run(start, list(np.diff(marks[1:])), rest)


def ratio_part(n: int, per_sim: int, repeats: int) -> None:
    """Raw and generator runs of the same simulations, alternating, ``repeats`` times each.

    Timing noise on a shared machine only ever adds time, and on this kind of machine it
    comes in bursts shorter than a run. So each scene's figure is its fastest over the runs
    (as ``timeit`` takes the fastest of its repeats), and so are the start-up and the shard
    write; a simulation's cost is their sum. The printed ratio is the median over the
    simulations of generator cost / raw cost.
    """
    cfg = GeneratorConfig(n=n, scenes_per_sim=per_sim).validate()
    raws: list[list[Run]] = [[] for _ in range(cfg.n_chunks)]
    gens: list[list[Run]] = [[] for _ in range(cfg.n_chunks)]
    with tempfile.TemporaryDirectory() as tmp:
        map_dir = make_map(cfg, Path(tmp))
        net = map_dir / "net.net.xml"
        generator(cfg, 0, map_dir, Path(tmp) / "warm")  # imports and caches, not timed
        for rep in range(repeats):
            for chunk in range(cfg.n_chunks):
                out = Path(tmp) / f"ds{rep}"
                if (chunk + rep) % 2 == 0:
                    raws[chunk].append(raw_stepping(cfg, chunk, net))
                    gens[chunk].append(generator(cfg, chunk, map_dir, out))
                else:
                    gens[chunk].append(generator(cfg, chunk, map_dir, out))
                    raws[chunk].append(raw_stepping(cfg, chunk, net))
    raw_cost = [_fastest(r) for r in raws]
    gen_cost = [_fastest(g) for g in gens]
    ratios = sorted(g / r for g, r in zip(gen_cost, raw_cost, strict=True))
    median = statistics.median(ratios)
    raw, gen = sum(raw_cost), sum(gen_cost)
    print(
        f"[ratio] {n} scenes x {cfg.frames} frames in {cfg.n_chunks} simulations, one process, "
        f"fastest of {repeats} runs per scene"
    )
    print("        (start-up and recorded frames; the warm-up is the same in both and not timed)")
    print(f"  raw libsumo stepping + position getters: {raw:7.2f} s  ({n / raw:6.1f} scenes/s)")
    print(f"  generator (simulate + label + write):    {gen:7.2f} s  ({n / gen:6.1f} scenes/s)")
    print(
        f"  ratio generator / raw: median {median:.2f} over {len(ratios)} simulations "
        f"(range {ratios[0]:.2f}-{ratios[-1]:.2f}; goal <= 1.5)"
    )
    per = cfg.scenes_per_sim
    for chunk, (r, g) in enumerate(zip(raws, gens, strict=True)):
        whole = " ".join(
            f"{1000 * _total(x) / per:.0f}/{1000 * _total(y) / per:.0f}"
            for x, y in zip(r, g, strict=True)
        )
        print(
            f"    simulation {chunk}: {1000 * raw_cost[chunk] / per:.1f} vs "
            f"{1000 * gen_cost[chunk] / per:.1f} ms a scene (whole runs, raw/generator: {whole})"
        )


def _total(run: Run) -> float:
    return run.start + sum(run.scenes) + run.rest


def _fastest(runs: list[Run]) -> float:
    """Sum over a simulation's parts of each part's fastest time over the runs."""
    scenes = np.min([r.scenes for r in runs], axis=0)
    return min(r.start for r in runs) + float(scenes.sum()) + min(r.rest for r in runs)


def run_cli(args: list[str]) -> tuple[float, float]:
    """Wall seconds and peak RSS (MiB) of a generate run in a fresh process."""
    t0 = time.perf_counter()
    proc = subprocess.run(
        [sys.executable, "-m", "simgen.generate", *args, "--quiet"], capture_output=True, text=True
    )
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"generate failed: {proc.stderr.strip()}")
    # RUSAGE_CHILDREN holds the largest RSS among waited-for descendants (the workers too).
    peak = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
    return wall, peak


def full_part(n: int, workers: int) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        wall, _ = run_cli(["--n", str(n), "--workers", str(workers), "--out", f"{tmp}/ds"])
    print(
        f"[end-to-end] --n {n} --workers {workers}: {wall:.1f} s wall, {n / wall:.1f} scenes/s (goal: 1000 in < 60 s)"
    )


def memory_part(ns: list[int]) -> None:
    print("[memory] peak RSS of the generator by --n (workers 1, 100 frames a scene):")
    for n in ns:
        # Each measurement in its own interpreter, so RUSAGE_CHILDREN starts from zero.
        code = (
            "import sys; sys.argv=['x']; from bench.bench_generate import run_cli; import tempfile\n"
            f"d=tempfile.mkdtemp(); w,p=run_cli(['--n','{n}','--frames','100','--out',d+'/ds']); print(f'{{w:.1f}} {{p:.0f}}')"
        )
        out = subprocess.run(
            [sys.executable, "-c", code],
            capture_output=True,
            text=True,
            cwd=Path(__file__).parents[1],
        )
        if out.returncode != 0:
            raise SystemExit(out.stderr)
        wall, peak = out.stdout.split()
        print(f"  --n {n:5d}: peak {peak} MiB, {wall} s")


# (label, module, attribute) of the phases timed by --parts phases, outermost first.
PHASES = (
    ("record (step + read positions and headings)", "simgen.backends.sumo", "SumoBackend.record"),
    ("label: agent selection", "simgen.build", "stack_frames"),
    ("label: projection", "simgen.camera", "project_box_rows"),
    ("label: occlusion", "simgen.build", "occlusion"),
    ("label:   of which building rays", "simgen.visibility", "BuildingIndex.blocked"),
    ("label: noise", "simgen.build", "draw_noise"),
    ("label: lat/lon", "simgen.build", "to_latlon"),
    ("label: all (build_scene)", "simgen.chunk", "build_scene"),
    ("write: columns", "simgen.dataset.writer", "scene_columns"),
    ("write: Arrow tables", "simgen.dataset.writer", "columns_table"),
    ("write: Parquet", "simgen.dataset.writer", "write_parquet"),
    ("write: checksums", "simgen.dataset.writer", "sha256"),
    ("write: all (write_shard)", None, "write_shard"),  # None: this module
)


def phases_part(per_sim: int, repeats: int) -> None:
    """Where the generator's time goes: each phase's time a scene (fastest of ``repeats``
    runs of one simulation), next to raw stepping of the same simulation."""
    import importlib

    cfg = GeneratorConfig(n=per_sim, scenes_per_sim=per_sim).validate()
    totals: dict[str, float] = {}
    patches = []
    for label, module, attr in PHASES:
        owner = sys.modules[__name__] if module is None else importlib.import_module(module)
        *path, name = attr.split(".")
        for part in path:
            owner = getattr(owner, part)
        original = getattr(owner, name)

        def timed(*args, _f=original, _label=label, **kwargs):
            t = time.perf_counter()
            try:
                return _f(*args, **kwargs)
            finally:
                totals[_label] = totals.get(_label, 0.0) + time.perf_counter() - t

        patches.append((owner, name, original, timed))
    best: dict[str, float] = {}
    raw_best = float("inf")
    with tempfile.TemporaryDirectory() as tmp:
        map_dir = make_map(cfg, Path(tmp))
        generator(cfg, 0, map_dir, Path(tmp) / "warm")  # imports and caches, not timed
        for rep in range(repeats):
            raw_best = min(raw_best, sum(raw_stepping(cfg, 0, map_dir / "net.net.xml").scenes))
            totals.clear()
            for owner, name, _, timed in patches:
                setattr(owner, name, timed)
            try:
                generator(cfg, 0, map_dir, Path(tmp) / f"ds{rep}")
            finally:
                for owner, name, original, _ in patches:
                    setattr(owner, name, original)
            for label, value in totals.items():
                best[label] = min(best.get(label, float("inf")), value)
    print(f"[phases] one simulation of {per_sim} scenes, ms a scene, fastest of {repeats} runs:")
    print(
        f"  {'raw stepping + position getters (no start-up)':48s} {1000 * raw_best / per_sim:7.2f}"
    )
    for label, *_ in PHASES:
        print(f"  {label:48s} {1000 * best.get(label, 0.0) / per_sim:7.2f}")


def highway_raw(cfg: GeneratorConfig, chunk: int) -> Run:
    """Raw highway-env stepping of the chunk's episodes: the backend's own start-up and
    episodes (same seeds, the ego and the entry/exit upkeep of its traffic), each frame
    ``road.act(); road.step(dt)`` and every vehicle's position, but no walkers or labels."""
    t0 = time.perf_counter()
    backend = make_backend(cfg, chunk, Path())
    backend.start()
    backend.walkers = None  # new_episode then places none
    start = time.perf_counter() - t0
    scenes = []
    try:
        for _ in cfg.chunk_scenes(chunk):
            t = time.perf_counter()
            backend.new_episode()
            road, dt = backend.env.road, backend.dt
            for _ in range(cfg.frames):
                road.act()
                road.step(dt)
                backend._traffic()
                for v in road.vehicles:
                    v.position.tolist()
            scenes.append(time.perf_counter() - t)
    finally:
        t = time.perf_counter()
        backend.close()
        start += time.perf_counter() - t
    return Run(start, scenes)


def highway_part(maps: list[str], n: int, per_sim: int, frames: int, repeats: int) -> None:
    """The highway backend against raw highway-env stepping, per map (as :func:`ratio_part`)."""
    from simgen.backends.highway import HighwayBackend
    from simgen.config import MapConfig

    print(
        f"[highway] {n} scenes x {frames} frames per map in simulations of {per_sim}, one "
        f"process, fastest of {repeats} runs per scene (start-up and recorded frames)"
    )
    print(
        f"  {'map':13} {'raw scenes/s':>12} {'generator scenes/s':>19} {'ratio':>6}  (goal <= 1.5)"
    )
    with tempfile.TemporaryDirectory() as tmp:
        for kind in maps:
            cfg = GeneratorConfig(
                n=n, frames=frames, scenes_per_sim=per_sim, backend="highway",
                map=MapConfig(kind=kind),
            ).validate()  # fmt: skip
            map_dir = make_map(cfg, Path(tmp))
            generator(cfg, 0, map_dir, Path(tmp) / f"warm-{kind}", HighwayBackend)  # not timed
            raws: list[list[Run]] = [[] for _ in range(cfg.n_chunks)]
            gens: list[list[Run]] = [[] for _ in range(cfg.n_chunks)]
            for rep in range(repeats):
                for chunk in range(cfg.n_chunks):
                    out = Path(tmp) / f"{kind}{rep}"
                    raw_first = (chunk + rep) % 2 == 0
                    if raw_first:
                        raws[chunk].append(highway_raw(cfg, chunk))
                    gens[chunk].append(generator(cfg, chunk, map_dir, out, HighwayBackend))
                    if not raw_first:
                        raws[chunk].append(highway_raw(cfg, chunk))
            raw = sum(_fastest(r) for r in raws)
            gen = sum(_fastest(g) for g in gens)
            ratio = statistics.median(
                _fastest(g) / _fastest(r) for g, r in zip(gens, raws, strict=True)
            )
            print(f"  {kind:13} {n / raw:12.2f} {n / gen:19.2f} {ratio:6.2f}")


def main() -> None:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--ratio-n", type=int, default=80, help="scenes for the ratio part (default 80)")
    p.add_argument(
        "--repeats", type=int, default=3, help="runs of each side per simulation (default 3)"
    )
    p.add_argument(
        "--per-sim", type=int, default=20, help="scenes per simulation there (default 20)"
    )
    p.add_argument(
        "--n", type=int, default=1000, help="scenes for the end-to-end part (default 1000)"
    )
    p.add_argument(
        "--workers", type=int, default=2, help="workers for the end-to-end part (default 2)"
    )
    p.add_argument(
        "--memory-n", type=int, nargs="+", default=[100, 400], help="--n values for the memory part"
    )
    p.add_argument("--skip-full", action="store_true", help="skip the end-to-end part")
    p.add_argument(
        "--parts",
        nargs="+",
        choices=("ratio", "full", "memory", "phases", "highway"),
        default=["ratio", "full", "memory"],
        help="which parts to run (default: ratio, full, memory; phases: where the time goes; "
        "highway: the highway-env backend against raw highway-env stepping)",
    )
    p.add_argument(
        "--highway-maps",
        nargs="+",
        default=["highway", "merge", "roundabout", "intersection"],
        help="maps of the highway part (default all four)",
    )
    p.add_argument(
        "--highway-n", type=int, default=4, help="scenes per map in the highway part (default 4)"
    )
    p.add_argument(
        "--highway-frames", type=int, default=200, help="frames a scene there (default 200)"
    )
    p.add_argument(
        "--ray",
        action="store_true",
        help="only the Ray part: --ray-n scenes with --ray auto beside --workers 2 (bench_ray.py)",
    )
    p.add_argument("--ray-n", type=int, default=200, help="scenes of the Ray part (default 200)")
    p.add_argument(
        "--ray-per-sim", type=int, default=20, help="scenes per simulation there (default 20)"
    )
    p.add_argument(
        "--egos",
        type=int,
        nargs="+",
        default=None,
        help="only: K egos a simulation (bench_egos.py)",
    )
    p.add_argument(
        "--loader",
        action="store_true",
        help="only: the model loader's peak memory (bench_loader.py)",
    )
    a = p.parse_args()
    here = Path(__file__).resolve().parent
    if a.egos or a.loader:
        script = ["bench_egos.py", "--egos", *map(str, a.egos)] if a.egos else ["bench_loader.py"]
        sys.exit(subprocess.call([sys.executable, str(here / script[0]), *script[1:]]))
    if a.ray:
        sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
        from bench.bench_ray import ray_part

        ray_part(a.ray_n, a.ray_per_sim, a.repeats)
        return
    if "ratio" in a.parts:
        ratio_part(a.ratio_n, a.per_sim, a.repeats)
    if "full" in a.parts and not a.skip_full:
        full_part(a.n, a.workers)
    if "phases" in a.parts:
        phases_part(a.per_sim, a.repeats)
    if "memory" in a.parts:
        memory_part(a.memory_n)
    if "highway" in a.parts:
        highway_part(a.highway_maps, a.highway_n, 2, a.highway_frames, a.repeats)


if __name__ == "__main__":
    main()
