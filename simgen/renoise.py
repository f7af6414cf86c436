"""``python -m simgen.renoise``: draw new noise on an existing dataset without re-simulating.

Example::

    python -m simgen.renoise data/sim --out data/sim-rtk --noise rtk
    python -m simgen.renoise data/sim --out data/sim-s7 --seed 7
    python -m simgen.renoise data/sim --out data/sim-g05 --noise sweep:same:gaussian:0.05

Exact tracks, camera and labels are copied: the frames table byte for byte (hard-linked where
the file system allows), the tracks table with only the noise columns redrawn (``gps_x``,
``gps_y``, ``gps_valid``, ``lat``, ``lon`` and the noise-drawn extras: low-rate GPS
variants, IMU), the scenes table with only its ``noise`` JSON replaced, the maps folder
hard-linked. With ``--seed S`` every scene's noise seed becomes
``simgen.seeds.noise_seed(S, scene_id)``; without it each scene keeps its own, so
``--noise`` alone changes the model but not the random draws (a sweep's settings share
their base noise). With no ``--noise`` the dataset's own noise config is redrawn. Renoising
with the generator's run seed and config reproduces the source's tables exactly.
Shards are written to temporary names and renamed when complete; the manifest records the
full new noise config, the source and the seed.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from simgen import __version__, seeds
from simgen.build import to_latlon
from simgen.dataset import (
    MANIFEST,
    TABLES,
    Dataset,
    read_manifest,
    sha256,
    shard_name,
    write_json_atomic,
    write_parquet,
)
from simgen.errors import SimgenError, cli_errors
from simgen.noise import NoiseConfig, draw_noise, is_noise_column, parse_noise_spec

NOISE_COLUMNS = ("gps_x", "gps_y", "gps_valid", "lat", "lon")


def resolve_noise(noise: Any, base: NoiseConfig) -> NoiseConfig:
    """``noise`` as a :class:`NoiseConfig`: None (``base``), a ``--noise`` string, a
    :class:`~simgen.sweep.SweepSetting` (added to ``base``) or a NoiseConfig."""
    from simgen.sweep import SweepSetting

    if noise is None:
        return base
    if isinstance(noise, str):
        return parse_noise_spec(noise, base=base)
    if isinstance(noise, SweepSetting) or hasattr(noise, "noise_config"):
        return noise.noise_config(base)
    if isinstance(noise, NoiseConfig):
        noise.resolved()
        return noise
    raise SimgenError(
        f"noise must be a spec string, a SweepSetting or a NoiseConfig, got {noise!r}"
    )


def _prepare_out(src: Path, out: Path, overwrite: bool) -> None:
    if out.resolve() == src.resolve() or src.resolve() in out.resolve().parents:
        raise SimgenError(f"--out {out} must be a new folder outside the source dataset {src}")
    if out.exists() and not out.is_dir():
        raise SimgenError(f"--out {out} is a file, not a folder; choose a folder path")
    if out.is_dir() and any(out.iterdir()):
        if not overwrite:
            raise SimgenError(
                f"--out {out} is not empty; pass --overwrite to replace the dataset there"
            )
        read_manifest(out)  # refuse to delete anything that is not ours
        for name in (*TABLES, "maps"):
            shutil.rmtree(out / name, ignore_errors=True)
        (out / MANIFEST).unlink()
    try:
        for name in TABLES:
            (out / name).mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise SimgenError(
            f"cannot write to --out {out} ({exc.strerror}); choose a writable folder"
        ) from None


def _link(src: Path, dst: Path) -> None:
    """Hard-link ``src`` to ``dst`` (copy where links are not possible)."""
    try:
        os.link(src, dst)
    except OSError:
        shutil.copyfile(src, dst)


def _link_tree(src: Path, dst: Path) -> None:
    for path in sorted(src.rglob("*")):
        target = dst / path.relative_to(src)
        if path.is_dir():
            target.mkdir(parents=True, exist_ok=True)
        elif not target.exists():
            target.parent.mkdir(parents=True, exist_ok=True)
            _link(path, target)


class _Maps:
    """Projection strings and (lazily) building indexes of the dataset's maps, by name."""

    def __init__(self, maps_dir: Path):
        self.dirs: dict[str, Path] = {}
        self.proj: dict[str, str] = {}
        for meta_file in sorted(maps_dir.glob("*/map.json")):
            meta = json.loads(meta_file.read_text())
            self.dirs.setdefault(meta["name"], meta_file.parent)
            self.proj.setdefault(meta["name"], meta["proj"])
        self._buildings: dict[str, Any] = {}

    def projection(self, name: str) -> str:
        if name not in self.proj:
            raise SimgenError(
                f"map {name!r} is missing from the dataset's maps folder; regenerate the dataset"
            )
        return self.proj[name]

    def buildings(self, name: str) -> Any:
        if name not in self._buildings:
            from simgen.backends.sumo_map import load_buildings
            from simgen.visibility import BuildingIndex

            self.projection(name)
            self._buildings[name] = BuildingIndex(load_buildings(self.dirs[name]))
        return self._buildings[name]


def _needs_buildings(cfg: dict[str, Any]) -> bool:
    devices = [*cfg["by_type"].values(), cfg["default"]]
    return any(m["type"] == "nlos" for d in devices for m in d)


def renoise_shard(
    tables: dict[str, pa.Table], cfg: NoiseConfig, seed: int | None, maps: _Maps
) -> tuple[pa.Table, pa.Table]:
    """New ``scenes`` and ``tracks`` tables of one shard with the noise of ``cfg`` redrawn.

    Rows keep their order; non-noise columns are the source's own arrays.
    """
    resolved = cfg.resolved()
    nlos = _needs_buildings(resolved)
    scenes, frames, tracks = tables["scenes"], tables["frames"], tables["tracks"]
    n = tracks.num_rows
    sid = tracks["scene_id"].to_numpy()
    frame = tracks["frame"].to_numpy().astype(np.int64)
    ids = pc.dictionary_encode(tracks["agent_id"]).combine_chunks()
    id_rank = np.argsort(
        np.argsort(np.asarray(ids.dictionary.to_pylist(), dtype=object), kind="stable")
    )
    agent = id_rank[ids.indices.to_numpy()]
    kinds = pc.dictionary_encode(tracks["agent_type"]).combine_chunks()
    kind_names = np.asarray(kinds.dictionary.to_pylist(), dtype=object)
    kind = kinds.indices.to_numpy()
    x, y = tracks["x"].to_numpy(), tracks["y"].to_numpy()
    heading = tracks["heading"].to_numpy()
    f_sid, f_frame, f_time = (frames[c].to_numpy() for c in ("scene_id", "frame", "time"))
    order = np.argsort(sid, kind="stable")
    f_order = np.lexsort((f_frame, f_sid))

    gps = np.full((n, 2), np.nan)
    valid = np.zeros(n, dtype=bool)
    cols = cfg.extra_columns()
    extras = {c: np.zeros(n, bool) if k == "bool" else np.full(n, np.nan) for c, k in cols}
    noise_json = []
    map_of_row = np.empty(n, dtype=object)
    for row in scenes.select(["scene_id", "map", "fps", "n_frames", "noise"]).to_pylist():
        s = row["scene_id"]
        lo, hi = np.searchsorted(sid[order], [s, s + 1])
        rows = order[lo:hi]
        flo, fhi = np.searchsorted(f_sid[f_order], [s, s + 1])
        t_time = f_time[f_order[flo:fhi]]
        T = int(row["n_frames"])
        t = frame[rows]
        uniq, inv = np.unique(agent[rows], return_inverse=True)
        N = len(uniq)
        first = np.zeros(N, dtype=np.int64)
        first[inv[::-1]] = np.arange(len(inv))[::-1]
        pos = np.full((T, N, 2), np.nan)
        pos[t, inv, 0], pos[t, inv, 1] = x[rows], y[rows]
        head = np.full((T, N), np.nan)
        head[t, inv] = heading[rows]
        present = np.zeros((T, N), dtype=bool)
        present[t, inv] = True
        old = json.loads(row["noise"])
        if seed is None and "seed" not in old:
            raise SimgenError(f"scene {s} records no noise seed; pass --seed to draw new ones")
        s_seed = seeds.noise_seed(seed, s) if seed is not None else int(old["seed"])
        d = draw_noise(
            pos,
            kind_names[kind[rows][first]],
            1.0 / float(row["fps"]),
            cfg,
            s_seed,
            present=present,
            heading=head,
            time=t_time,
            buildings=maps.buildings(row["map"]) if nlos else None,
        )
        gps[rows] = d.gps[t, inv]
        valid[rows] = d.gps_valid[t, inv]
        for c in extras:
            extras[c][rows] = d.extras[c][t, inv]
        noise_json.append(json.dumps({"seed": s_seed, **resolved}, sort_keys=True))
        map_of_row[rows] = row["map"]
    latlon = np.full((n, 2), np.nan)
    for name in set(map_of_row.tolist()):
        sel = map_of_row == name
        latlon[sel] = to_latlon(gps[sel], maps.projection(name))

    new = {
        "gps_x": gps[:, 0],
        "gps_y": gps[:, 1],
        "gps_valid": valid,
        "lat": latlon[:, 0],
        "lon": latlon[:, 1],
    }
    arrays, fields = [], []
    for f in tracks.schema:
        if f.name in new:
            arrays.append(pa.array(new[f.name], type=f.type))
        elif is_noise_column(f.name):
            continue
        else:
            arrays.append(tracks[f.name])
        fields.append(f)
    for c, k in cols:
        arrays.append(pa.array(extras[c], type=pa.bool_() if k == "bool" else pa.float64()))
        fields.append(pa.field(c, arrays[-1].type))
    new_tracks = pa.Table.from_arrays(arrays, schema=pa.schema(fields))
    i = scenes.schema.get_field_index("noise")
    new_scenes = scenes.set_column(
        i, scenes.schema.field(i), pa.array(noise_json, type=pa.string())
    )
    return new_scenes, new_tracks


def _write(table: pa.Table, final: Path) -> None:
    """Write ``table`` to ``final`` via a temporary name."""
    tmp = final.with_name(f".{final.name}.tmp")
    try:
        write_parquet(table, tmp)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    os.replace(tmp, final)


def renoise(
    dataset: str | os.PathLike,
    out: str | os.PathLike,
    noise: Any = None,
    seed: int | None = None,
    overwrite: bool = False,
) -> dict[str, Any]:
    """Write ``out``: the dataset ``dataset`` with its noise redrawn; returns the new manifest.

    Args:
        noise: None (the dataset's own config), a ``--noise`` spec string, a sweep setting
            or a NoiseConfig; seed: new run seed for the noise (None keeps each scene's).
    """
    src, out = Path(dataset), Path(out)
    ds = Dataset(src)
    manifest = ds.manifest
    if not manifest.get("complete"):
        raise SimgenError(
            f"{src} is incomplete; finish it with `python -m simgen.generate --resume` first"
        )
    if noise is None and seed is None:
        raise SimgenError("nothing to redraw: pass --noise SPEC, --seed S or both")
    cfg = resolve_noise(noise, NoiseConfig.from_resolved(manifest["config"]["noise"]))
    _prepare_out(src, out, overwrite)
    if (src / "maps").is_dir():
        _link_tree(src / "maps", out / "maps")
    maps = _Maps(out / "maps")
    new_manifest = {
        **manifest,
        "config": {**manifest["config"], "noise": cfg.resolved()},
        "shards": [],
        "complete": False,
        "renoise": {
            "source": str(src),
            "seed": seed,
            "simgen": __version__,
            "source_noise": manifest["config"]["noise"],
        },
    }
    write_json_atomic(out / MANIFEST, new_manifest)
    for rec in sorted(manifest["shards"], key=lambda r: r["chunk"]):
        tables = ds.shard_tables(rec)
        scenes, tracks = renoise_shard(tables, cfg, seed, maps)
        name = shard_name(rec["chunk"])
        files: dict[str, Any] = {}
        for table_name, table in (("scenes", scenes), ("tracks", tracks)):
            final = out / table_name / name
            _write(table, final)
            files[table_name] = {
                "path": f"{table_name}/{name}",
                "rows": table.num_rows,
                "sha256": sha256(final),
            }
        frames = out / "frames" / name
        tmp = frames.with_name(f".{name}.tmp")
        tmp.unlink(missing_ok=True)
        _link(src / rec["files"]["frames"]["path"], tmp)
        os.replace(tmp, frames)
        files["frames"] = dict(rec["files"]["frames"], path=f"frames/{name}")
        new_manifest["shards"].append({**rec, "files": {t: files[t] for t in TABLES}})
    new_manifest["complete"] = True
    write_json_atomic(out / MANIFEST, new_manifest)
    return new_manifest


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        prog="python -m simgen.renoise",
        description="Draw new positioning/IMU noise on an existing dataset (no re-simulation).",
    )
    p.add_argument("dataset", type=Path, help="source dataset folder (made by simgen.generate)")
    p.add_argument("--out", type=Path, required=True, help="new dataset folder")
    p.add_argument(
        "--noise",
        default=None,
        help="noise: a preset (phone, phone-urban, vehicle-gnss, rtk, lidar, clean), TYPE=PRESET,... "
        "(keys: agent types, default, imu), JSON, or sweep:MODE:TYPE:STRENGTH; "
        "default: the dataset's own",
    )
    p.add_argument(
        "--seed",
        type=int,
        default=None,
        help="noise run seed: scene k gets noise_seed(SEED, k) (default: keep each scene's seed)",
    )
    p.add_argument("--overwrite", action="store_true", help="replace a dataset already in --out")
    p.add_argument("--quiet", action="store_true", help="no summary line")
    return p.parse_args(argv)


@cli_errors
def main(argv: list[str] | None = None) -> int:
    a = parse_args(argv)
    t0 = time.perf_counter()
    manifest = renoise(a.dataset, a.out, noise=a.noise, seed=a.seed, overwrite=a.overwrite)
    if not a.quiet:
        n = sum(len(r["scene_ids"]) for r in manifest["shards"])
        print(f"renoised {n} scenes into {a.out} in {time.perf_counter() - t0:.2f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
