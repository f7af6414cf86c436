"""The worker side of a run: one chunk simulated and written (shard and record), and the
run's map folder, built once and shared by every chunk."""

from __future__ import annotations

import os
import shutil
import tempfile
from collections import Counter
from dataclasses import asdict
from pathlib import Path
from typing import Any

from simgen.backends.sumo_map import build_map, map_name
from simgen.chunk import run_chunk
from simgen.config import GeneratorConfig
from simgen.dataset.manifest import write_record
from simgen.dataset.writer import write_shard
from simgen.errors import SimgenError
from simgen.maps import open_map
from simgen.report import chunk_stats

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
    write_record(Path(out), record)
    return record


def map_dir_of(cfg: GeneratorConfig) -> str:
    """The map folder of a run, relative to the dataset (recorded in the manifest)."""
    if cfg.backend == "highway":
        return f"maps/highway-{cfg.map.kind}-s{cfg.seed}"
    return f"maps/{map_name(**asdict(cfg.map))}-s{cfg.seed}"


def make_map(cfg: GeneratorConfig, root: Path) -> Path:
    """Build the run's map (if not there yet) into dataset folder ``root``; returns its folder.

    It is built in a folder of this call's own and renamed into place, so that calls
    building it at once (``--chunks``) never see a half-built one; where another call's
    rename won, its map is used (after checking that it is the same map)."""
    final = Path(root) / map_dir_of(cfg)
    if (final / "map.json").is_file():
        return final
    final.parent.mkdir(parents=True, exist_ok=True)
    own = Path(tempfile.mkdtemp(prefix=".tmp-map-", dir=final.parent))
    try:
        built = _build_map(cfg, own / final.name)
        try:
            os.rename(built, final)
        except OSError:
            if not (final / "map.json").is_file():
                raise
            if (final / "map.json").read_bytes() != (built / "map.json").read_bytes():
                raise SimgenError(
                    f"the map in {final} differs from the one this call built (another SUMO or "
                    "simgen version?); run every call of a dataset with the same installation"
                ) from None
    finally:
        shutil.rmtree(own, ignore_errors=True)
    return final


def _build_map(cfg: GeneratorConfig, folder: Path) -> Path:
    if cfg.backend == "highway":
        from simgen.backends.highway_road import build_highway_map

        m = cfg.map
        return build_highway_map(
            folder, cfg.seed, kind=m.kind, lat0=m.lat0, lon0=m.lon0, buildings=asdict(cfg.buildings)
        )
    return build_map(folder, cfg.seed, **asdict(cfg.map), buildings=asdict(cfg.buildings))
