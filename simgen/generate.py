"""``python -m simgen.generate``: simulate scenes and write a dataset.

Example::

    python -m simgen.generate --n 1000 --out data/sim --workers 2
    python -m simgen.generate --n 100000 --out /shared/sim --ray auto
    python -m simgen.generate --n 1000 --out data/sim --chunks 0:5   # one call of a job array
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib.util
import json
import os
import sys
import time
from collections import Counter
from pathlib import Path
from typing import Any

from simgen.cluster import (
    RAY_INSTALL,
    Task,
    check_address,
    parse_chunks,
    ray_available,
    run_pool,
    run_ray,
    run_serial,
    start_ray,
)
from simgen.config import SCENARIO_PRESETS, GeneratorConfig, apply_preset, replace
from simgen.dataset.manifest import update_manifest
from simgen.dataset.resume import clean_partial, prepare_out, verified_chunks
from simgen.errors import ArgumentParser, SimgenError, cli_errors
from simgen.noise.spec import parse_noise_spec
from simgen.produce import make_map, map_dir_of, produce_chunk
from simgen.report import summary, totals

__all__ = ["generate", "main", "make_map", "map_dir_of", "parse_chunks", "produce_chunk"]


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = ArgumentParser(
        prog="python -m simgen.generate",
        description="Simulate pedestrian and vehicle scenes with exact ground truth and write a dataset.",
    )
    p.add_argument("--n", type=int, default=1000, help="number of scenes (default 1000)")
    p.add_argument(
        "--out", type=Path, default=Path("data/sim"), help="dataset folder (default data/sim)"
    )
    p.add_argument(
        "--seed",
        type=int,
        default=0,
        help="run seed; same seed and config, same dataset (default 0)",
    )
    p.add_argument(
        "--backend", default="sumo", help="simulator: sumo (default) or highway (highway-env)"
    )
    p.add_argument(
        "--map",
        default=None,
        help="road network: grid (default), spider or rand; with --backend highway: highway "
        "(default), merge, roundabout or intersection",
    )
    p.add_argument(
        "--map-size",
        type=int,
        default=None,
        help="grid junctions per side / spider arms (default 4)",
    )
    p.add_argument(
        "--map-spacing", type=float, default=None, help="block length in metres (default 100)"
    )
    p.add_argument(
        "--frames",
        type=int,
        default=None,
        help="frames per scene (default 400, 40 s: 21 windows of 100 observed + 100 predicted "
        "frames at a 10-frame stride; preset vifi: 200, jrdb: 300)",
    )
    p.add_argument(
        "--fps", type=float, default=None, help="frame rate in Hz (default 10; preset jrdb: 15)"
    )
    p.add_argument(
        "--camera",
        default=None,
        choices=None,
        help="ego (camera on a moving car, default) or static (fixed at a crossing)",
    )
    p.add_argument(
        "--preset",
        default="urban",
        help=f"scenario preset: {', '.join(SCENARIO_PRESETS)} (default urban)",
    )
    p.add_argument(
        "--noise",
        default=None,
        help="positioning noise: a preset (phone, vehicle-gnss, rtk, lidar, clean), TYPE=PRESET,... or JSON",
    )
    p.add_argument(
        "--warmup",
        type=float,
        default=None,
        help="seconds simulated before the first recorded frame (default 200)",
    )
    p.add_argument(
        "--scenes-per-sim",
        type=int,
        default=100,
        help="scenes cut from one simulation (default 100)",
    )
    p.add_argument(
        "--t-obs",
        type=int,
        default=None,
        help="observed frames of a window, for the usable-window count (default 100)",
    )
    p.add_argument(
        "--t-pred",
        type=int,
        default=None,
        help="predicted frames of a window after the observed ones (default 100)",
    )
    p.add_argument(
        "--min-usable",
        default="none",
        help="write only scenes with a usable window under this protocol: natural, masked or "
        "none (default none: write every scene); --n then counts usable scenes",
    )
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="GROUP.FIELD=VALUE",
        help="override any config field, e.g. --set traffic.escorts=0 --set camera.far=80 "
        "--set camera.mount.height=1.5 (groups: map, traffic, buildings, camera, windows; "
        "repeatable; applied last, after --preset)",
    )
    p.add_argument(
        "--egos-per-sim",
        type=int,
        default=None,
        help="camera egos in one simulation, each recording its own scenes from the same "
        "traffic (default 1)",
    )
    p.add_argument(
        "--frames-per-step",
        type=int,
        default=None,
        help="frames per SUMO step, 1 to 5: SUMO steps once every N frames and the frames "
        "between are interpolated, for bulk data (faster; vehicles drive a little slower, "
        "see the README) (default 1: every frame simulated)",
    )
    p.add_argument("--workers", type=int, default=None, help="worker processes (default 1)")
    p.add_argument(
        "--ray",
        default=None,
        metavar="ADDRESS",
        help="run each simulation as a Ray task: auto (the cluster `ray start` runs here or "
        "RAY_ADDRESS names, else a new local one with every core), local, or a cluster's "
        "HOST:PORT; needs the ray extra",
    )
    p.add_argument(
        "--chunks",
        default=None,
        metavar="START:END",
        help="make only simulations START to END-1 (of --n / --scenes-per-sim), for job arrays: "
        "calls with the same flags into one --out make one dataset, even at once",
    )
    p.add_argument("--resume", action="store_true", help="continue an interrupted run in --out")
    p.add_argument("--overwrite", action="store_true", help="replace an existing dataset in --out")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p.parse_args(argv)


SETTABLE = ("map", "traffic", "buildings", "camera", "windows")


def apply_setting(cfg: GeneratorConfig, item: str) -> GeneratorConfig:
    """``GROUP.FIELD=VALUE`` (VALUE as JSON, else as text) applied to ``cfg``; a field that
    is itself a group of fields is reached with more dots (``camera.mount.height=1.5``)."""
    key, eq, text = item.partition("=")
    path = [k.strip() for k in key.strip().split(".")]
    if not eq or len(path) < 2 or path[0] not in SETTABLE or not all(path):
        raise SimgenError(
            f"--set {item!r} is not GROUP.FIELD=VALUE with GROUP one of {', '.join(SETTABLE)}; "
            "e.g. --set traffic.escorts=0"
        )
    key = ".".join(path)
    try:
        value = json.loads(text)
    except json.JSONDecodeError:
        value = text
    chain = [cfg]  # cfg, its group, ... down to the dataclass that holds the field
    for k, name in enumerate(path[:-1]):
        sub = getattr(chain[-1], name, None)
        if not dataclasses.is_dataclass(sub):
            raise SimgenError(
                f"--set {key}={text}: {'.'.join(path[: k + 1])} has no fields to set; "
                f"set it as {'.'.join(path[: k + 1])}=VALUE"
            )
        chain.append(sub)
    old = getattr(chain[-1], path[-1], None)
    if isinstance(old, float) and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    if dataclasses.is_dataclass(old):
        raise SimgenError(
            f"--set {key}={text}: set {key}'s fields one by one, as {key}.FIELD=VALUE"
        )
    if old is not None and type(value) is not type(old):
        raise SimgenError(
            f"--set {key}={text}: {key} is of type {type(old).__name__}, like its default {old!r}"
        )
    for holder, name in zip(reversed(chain), reversed(path), strict=False):
        value = replace(holder, **{name: value})
    return value


def config_from_args(a: argparse.Namespace) -> GeneratorConfig:
    cfg = apply_preset(GeneratorConfig(), a.preset)
    cfg = replace(
        cfg,
        n=a.n,
        seed=a.seed,
        backend=a.backend,
        frames=cfg.frames if a.frames is None else a.frames,
        fps=cfg.fps if a.fps is None else a.fps,
        scenes_per_sim=a.scenes_per_sim,
        min_usable=None if a.min_usable == "none" else a.min_usable,
    )
    kind = a.map
    if a.backend == "highway":
        if importlib.util.find_spec("highway_env") is None:
            raise SimgenError(
                "--backend highway needs highway-env, which is not installed; pip install -e ."
            )
        kind = "highway" if kind is None else kind
    m = {
        k: v
        for k, v in (("kind", kind), ("size", a.map_size), ("spacing", a.map_spacing))
        if v is not None
    }
    if m:
        cfg = replace(cfg, map=replace(cfg.map, **m))
    w = {k: v for k, v in (("t_obs", a.t_obs), ("t_pred", a.t_pred)) if v is not None}
    if w:
        cfg = replace(cfg, windows=replace(cfg.windows, **w))
    if a.warmup is not None:
        cfg = replace(cfg, traffic=replace(cfg.traffic, warmup=a.warmup))
    if a.egos_per_sim is not None:
        cfg = replace(cfg, traffic=replace(cfg.traffic, egos_per_sim=a.egos_per_sim))
    if a.frames_per_step is not None:
        cfg = replace(cfg, traffic=replace(cfg.traffic, frames_per_step=a.frames_per_step))
    if a.camera is not None:
        cfg = replace(cfg, camera=replace(cfg.camera, mode=a.camera))
    if a.noise is not None:
        cfg = replace(cfg, noise=parse_noise_spec(a.noise))
    for item in a.set:
        cfg = apply_setting(cfg, item)
    if a.workers is not None and a.workers < 1:
        raise SimgenError(f"--workers must be at least 1, got {a.workers}")
    if a.workers is not None and a.ray is not None:
        raise SimgenError(
            "--ray and --workers contradict each other (Ray runs one task per CPU of its "
            "cluster); drop --workers"
        )
    if a.resume and a.overwrite:
        raise SimgenError("--resume and --overwrite contradict each other; pass one of them")
    return cfg.validate()


# -- driver ---------------------------------------------------------------------------
def generate(
    cfg: GeneratorConfig,
    out: Path,
    workers: int = 1,
    resume: bool = False,
    overwrite: bool = False,
    progress: bool = True,
    chunks: range | None = None,
    ray: str | None = None,
    task: Task | None = None,
    timings: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Generate (or finish) the dataset ``out``, or only its chunks ``chunks``; returns the
    manifest (of the whole dataset: complete once every chunk is there, whoever made it).

    ``ray``: run the chunks as Ray tasks (``--ray ADDRESS``, see :mod:`simgen.cluster`)
    instead of ``workers`` processes. ``task`` replaces :func:`produce_chunk` (tests);
    ``timings`` gets ``ray_start_s`` and ``ray`` (what was started, in words).
    """
    from tqdm import tqdm

    if ray is not None:  # before anything is written
        if not ray_available():
            raise SimgenError(RAY_INSTALL)
        check_address(ray)
    out = Path(out)
    task = produce_chunk if task is None else task
    span = range(cfg.n_chunks) if chunks is None else chunks
    header = prepare_out(out, cfg, map_dir_of(cfg), resume, overwrite, chunked=chunks is not None)
    done = verified_chunks(out, span)
    clean_partial(out, done, span, everything=chunks is None)
    cache: dict[str, Any] = {}

    def add_usable(manifest: dict[str, Any]) -> None:
        manifest["usable"] = totals(manifest)["usable"]

    def prepare() -> None:
        make_map(cfg, out)
        update_manifest(out, header, add_usable, cache)

    todo = [c for c in span if c not in done]
    pooled = ray is None and (workers or 1) > 1 and len(todo) > 1
    if not pooled:
        prepare()  # else the pool's workers start while it runs
    bar = tqdm(
        total=sum(len(cfg.chunk_scenes(c)) for c in span),
        initial=sum(len(cfg.chunk_scenes(c)) for c in done),
        unit="scene",
        disable=not progress,
        desc="simulating",
        file=sys.stderr,
    )
    reported: Counter = Counter()  # scenes counted so far, by chunk

    def tick(chunk: int, made: int | None) -> None:
        made = reported[chunk] + 1 if made is None else made
        if made > reported[chunk]:
            bar.update(made - reported[chunk])
            reported[chunk] = made

    # The records are the truth (resume reads them): the manifest is rewritten at most every
    # max(1 s, 10 rewrites' time), so that its rewrites stay a small share of a long run.
    next_write = [0.0]  # monotonic seconds

    def finish(record: dict[str, Any]) -> None:
        if time.monotonic() >= next_write[0]:
            t = time.monotonic()
            update_manifest(out, header, add_usable, cache)
            next_write[0] = t + max(1.0, 10 * (time.monotonic() - t))
        bar.update(len(record["scene_ids"]) - reported[record["chunk"]])
        reported[record["chunk"]] = len(record["scene_ids"])

    started = stopped = False
    try:
        if ray is not None and todo:
            started, seconds, what = start_ray(ray)
            if timings is not None:
                timings.update(ray_start_s=seconds, ray=what)
            if started and progress:
                bar.write(f"{what} in {seconds:.1f} s", file=sys.stderr)
            run_ray(task, cfg.to_dict(), todo, str(out.absolute()), tick, finish)
        elif not pooled:
            run_serial(task, cfg.to_dict(), todo, str(out), tick, finish)
        else:
            run_pool(task, cfg.to_dict(), todo, str(out), tick, finish, workers, prepare)
    except BaseException:
        stopped = True
        raise
    finally:
        bar.close()
        if started:
            import ray as ray_module

            ray_module.shutdown()
        manifest = update_manifest(out, header, add_usable, cache)  # also after an error
        if stopped:  # the simulation folders and half-written shards of ended workers
            clean_partial(out, {r["chunk"] for r in manifest["shards"]}, span, everything=False)
    return manifest


@cli_errors(interrupted="completed shards are kept; rerun with --resume")
def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    cfg = config_from_args(args)
    chunks = parse_chunks(args.chunks, cfg.n_chunks)
    t0 = time.perf_counter()
    timings: dict[str, Any] = {}
    manifest = generate(
        cfg,
        args.out,
        workers=args.workers or 1,
        resume=args.resume,
        overwrite=args.overwrite,
        progress=not args.quiet,
        chunks=chunks,
        ray=args.ray,
        timings=timings,
    )
    span = range(cfg.n_chunks) if chunks is None else chunks
    mine = [r for r in manifest["shards"] if r["chunk"] in span]
    lines = [summary({**manifest, "shards": mine}, time.perf_counter() - t0, args.out)]
    if timings:  # --ray
        lines.append(f"ray       {timings['ray']} in {timings['ray_start_s']:.1f} s")
    if chunks is not None:
        state = "complete" if manifest["complete"] else "complete once every simulation is made"
        lines.append(
            f"chunks    {chunks.start}:{chunks.stop} of {cfg.n_chunks} simulations; the dataset "
            f"has {len(manifest['shards'])} ({state})"
        )
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    os.environ.setdefault("PYTHONHASHSEED", "0")
    sys.exit(main())
