"""``python -m simgen.generate``: simulate scenes and write a dataset.

Example::

    python -m simgen.generate --n 1000 --out data/sim --workers 2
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
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import asdict
from multiprocessing import get_context
from pathlib import Path
from typing import Any

from simgen.backends.sumo_map import build_map, map_name
from simgen.chunk import run_chunk
from simgen.config import SCENARIO_PRESETS, GeneratorConfig, apply_preset, replace
from simgen.dataset.files import write_json_atomic
from simgen.dataset.manifest import MANIFEST
from simgen.dataset.resume import clean_partial, prepare_out, verified_chunks
from simgen.dataset.writer import write_shard
from simgen.errors import SimgenError, cli_errors
from simgen.maps import open_map
from simgen.noise.spec import parse_noise_spec
from simgen.report import chunk_stats, summary, totals


class _Parser(argparse.ArgumentParser):
    """An argument parser whose errors are one-line :class:`SimgenError`s (exit 2), not a usage dump."""

    def error(self, message: str):
        raise SimgenError(f"{message}; see `{self.prog} --help`")


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = _Parser(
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
    p.add_argument("--workers", type=int, default=1, help="worker processes (default 1)")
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
    if a.camera is not None:
        cfg = replace(cfg, camera=replace(cfg.camera, mode=a.camera))
    if a.noise is not None:
        cfg = replace(cfg, noise=parse_noise_spec(a.noise))
    for item in a.set:
        cfg = apply_setting(cfg, item)
    if a.workers < 1:
        raise SimgenError(f"--workers must be at least 1, got {a.workers}")
    if a.resume and a.overwrite:
        raise SimgenError("--resume and --overwrite contradict each other; pass one of them")
    return cfg.validate()


# -- worker side ----------------------------------------------------------------------
_map_cache: dict[str, Any] = {}


def produce_chunk(
    cfg_dict: dict[str, Any], chunk: int, out: str, progress: Any = None
) -> dict[str, Any]:
    """Simulate one chunk and write its shard (runs in a worker process).

    ``progress`` receives the chunk index after each scene: a queue (``put``) from a worker
    process, or a callable in-process.
    """
    cfg = GeneratorConfig.from_dict(cfg_dict)
    map_dir = Path(out) / map_dir_of(cfg)
    if str(map_dir) not in _map_cache:
        _map_cache[str(map_dir)] = open_map(map_dir)
    info, buildings = _map_cache[str(map_dir)]
    if progress is None:
        on_scene = None
    elif callable(progress):
        on_scene = lambda: progress(chunk)  # noqa: E731
    else:
        on_scene = lambda: progress.put(chunk)  # noqa: E731
    skipped: Counter = Counter()
    scenes = run_chunk(
        cfg, chunk, map_dir, info, buildings, on_scene=on_scene, work_dir=Path(out), skipped=skipped
    )
    record = write_shard(Path(out), chunk, scenes)
    record["stats"] = chunk_stats(scenes, skipped, cfg.windows)
    return record


def map_dir_of(cfg: GeneratorConfig) -> str:
    """The map folder of a run, relative to the dataset (recorded in the manifest)."""
    if cfg.backend == "highway":
        return f"maps/highway-{cfg.map.kind}-s{cfg.seed}"
    return f"maps/{map_name(**asdict(cfg.map))}-s{cfg.seed}"


def make_map(cfg: GeneratorConfig, root: Path) -> Path:
    """Build the run's map (if not there yet) into dataset folder ``root``; returns its folder."""
    if cfg.backend == "highway":
        from simgen.backends.highway_road import build_highway_map

        m = cfg.map
        return build_highway_map(
            Path(root) / map_dir_of(cfg),
            cfg.seed,
            kind=m.kind,
            lat0=m.lat0,
            lon0=m.lon0,
            buildings=asdict(cfg.buildings),
        )
    return build_map(
        Path(root) / map_dir_of(cfg),
        cfg.seed,
        **asdict(cfg.map),
        buildings=asdict(cfg.buildings),
    )


# -- driver ---------------------------------------------------------------------------
def generate(
    cfg: GeneratorConfig,
    out: Path,
    workers: int = 1,
    resume: bool = False,
    overwrite: bool = False,
    progress: bool = True,
) -> dict[str, Any]:
    """Generate (or finish) the dataset ``out``; returns the final manifest."""
    from tqdm import tqdm

    out = Path(out)
    manifest = prepare_out(out, cfg, map_dir_of(cfg), resume, overwrite)
    done = verified_chunks(out, manifest)
    clean_partial(out, done)
    make_map(cfg, out)
    todo = [c for c in range(cfg.n_chunks) if c not in done]
    if todo:  # a resumed dataset whose shards were found bad is incomplete until repaired
        manifest["complete"] = False
    write_json_atomic(out / MANIFEST, manifest)
    cfg_dict = cfg.to_dict()
    bar = tqdm(
        total=cfg.n,
        initial=sum(len(cfg.chunk_scenes(c)) for c in done),
        unit="scene",
        disable=not progress,
        desc="simulating",
        file=sys.stderr,
    )

    reported: Counter = Counter()  # scenes counted so far, by chunk

    def tick(chunk: int) -> None:
        reported[chunk] += 1
        bar.update(1)

    def finish(record: dict[str, Any]) -> None:
        manifest["shards"].append(record)
        manifest["shards"].sort(key=lambda r: r["chunk"])
        write_json_atomic(out / MANIFEST, manifest)
        bar.update(len(record["scene_ids"]) - reported[record["chunk"]])
        reported[record["chunk"]] = len(record["scene_ids"])

    try:
        if workers == 1 or len(todo) <= 1:
            for c in todo:
                finish(produce_chunk(cfg_dict, c, str(out), progress=tick))
        else:
            ctx = get_context("spawn")
            with (
                ctx.Manager() as manager,
                ProcessPoolExecutor(max_workers=min(workers, len(todo)), mp_context=ctx) as pool,
            ):
                queue = manager.Queue()
                pending = {pool.submit(produce_chunk, cfg_dict, c, str(out), queue) for c in todo}
                while pending:
                    finished, pending = wait(pending, timeout=0.2, return_when=FIRST_COMPLETED)
                    while not queue.empty():
                        tick(queue.get_nowait())
                    for fut in finished:
                        finish(fut.result())
    finally:
        bar.close()
    manifest["complete"] = True
    manifest["usable"] = totals(manifest)["usable"]
    write_json_atomic(out / MANIFEST, manifest)
    return manifest


@cli_errors
def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    cfg = config_from_args(args)
    t0 = time.perf_counter()
    manifest = generate(
        cfg,
        args.out,
        workers=args.workers,
        resume=args.resume,
        overwrite=args.overwrite,
        progress=not args.quiet,
    )
    print(summary(manifest, time.perf_counter() - t0, args.out))
    return 0


if __name__ == "__main__":
    os.environ.setdefault("PYTHONHASHSEED", "0")
    sys.exit(main())
