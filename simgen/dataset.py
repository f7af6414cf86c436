"""The dataset on disk: ``manifest.json`` plus three Parquet tables in long format.

Layout of a dataset folder::

    manifest.json                 format version, config, seeds, versions, shard list
    scenes/part-00000.parquet     one row per scene
    frames/part-00000.parquet     one row per scene x frame
    tracks/part-00000.parquet     one row per scene x frame x present agent
    maps/<name>/                  the SUMO network, buildings (poly + JSON)

One shard (one file per table) holds one chunk of scenes. Shards are written to a
temporary name and renamed when complete; the manifest is rewritten atomically after each
shard, so an interrupted run resumes from it. Any Parquet reader reads ``tracks/*.parquet``
as one table; :class:`Dataset` reads it back into :class:`~simgen.scene.Scene` objects.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from simgen import grid
from simgen.errors import SimgenError
from simgen.scene import Scene

FORMAT = "ost-sim"
FORMAT_VERSION = 1
TABLES = ("scenes", "frames", "tracks")
MANIFEST = "manifest.json"

f64, f32, i64, i32, s, b = (
    pa.float64(),
    pa.float32(),
    pa.int64(),
    pa.int32(),
    pa.string(),
    pa.bool_(),
)
SCHEMAS: dict[str, pa.Schema] = {
    "scenes": pa.schema(
        [
            ("scene_id", i64),
            ("seed", i64),
            ("backend", s),
            ("map", s),
            ("fps", f64),
            ("n_frames", i32),
            ("width", i32),
            ("height", i32),
            ("K", pa.list_(f64, 9)),
            ("lat0", f64),
            ("lon0", f64),
            ("noise", s),
        ]
    ),
    "frames": pa.schema(
        [
            ("scene_id", i64),
            ("frame", i32),
            ("time", f64),
            ("ego_x", f64),
            ("ego_y", f64),
            ("ego_z", f64),
            ("ego_yaw", f64),
            ("ego_pitch", f64),
            ("ego_roll", f64),
            ("extrinsic", pa.list_(f64, 12)),
            ("P", pa.list_(f64, 12)),
        ]
    ),
    "tracks": pa.schema(
        [
            ("scene_id", i64),
            ("frame", i32),
            ("agent_id", s),
            ("agent_type", s),
            ("length", f64),
            ("width", f64),
            ("height", f64),
            ("x", f64),
            ("y", f64),
            ("z", f64),
            ("heading", f64),
            ("gps_x", f64),
            ("gps_y", f64),
            ("gps_valid", b),
            ("lat", f64),
            ("lon", f64),
            ("u", f64),
            ("v", f64),
            ("x1", f64),
            ("y1", f64),
            ("x2", f64),
            ("y2", f64),
            ("depth", f64),
            ("in_fov", b),
            ("occlusion", f32),
            ("visible", b),
            # Extra columns (allowed to follow the contract's):
            ("in_front", b),
        ]
    ),
}


# -- scene <-> tables ----------------------------------------------------------------
class _Strings:
    """A string column as a dictionary and int32 codes into it (no per-row Python strings)."""

    def __init__(self, values: list[str], codes: np.ndarray):
        self.values, self.codes = values, codes

    @staticmethod
    def concat(parts: list[_Strings]) -> pa.Array:
        offsets = np.cumsum([0] + [len(p.values) for p in parts[:-1]])
        codes = np.concatenate([p.codes + o for p, o in zip(parts, offsets, strict=True)])
        values = pa.array([v for p in parts for v in p.values], type=pa.string())
        indices = pa.array(codes.astype(np.int32), type=pa.int32())
        return pa.DictionaryArray.from_arrays(indices, values).dictionary_decode()


def scene_columns(sc: Scene) -> dict[str, dict[str, Any]]:
    """The three tables' columns for one scene, as numpy arrays (and lists for ``scenes``).

    ``tracks`` holds the contract's columns, then ``Scene.extras`` in their dict order.
    """
    T = sc.n_frames
    scenes = {
        "scene_id": [sc.scene_id],
        "seed": [sc.seed],
        "backend": [sc.backend],
        "map": [sc.map],
        "fps": [float(sc.fps)],
        "n_frames": [T],
        "width": [sc.image_size[0]],
        "height": [sc.image_size[1]],
        "K": [sc.K.ravel().tolist()],
        "lat0": [sc.lat0],
        "lon0": [sc.lon0],
        "noise": [sc.noise_json()],
    }
    frames: dict[str, Any] = {
        "scene_id": np.full(T, sc.scene_id, dtype=np.int64),
        "frame": np.arange(T, dtype=np.int32),
        "time": sc.time,
    }
    for k, name in enumerate(("ego_x", "ego_y", "ego_z", "ego_yaw", "ego_pitch", "ego_roll")):
        frames[name] = sc.ego_pose[:, k]
    frames["extrinsic"] = sc.extrinsic.reshape(T, 12)
    frames["P"] = sc.P.reshape(T, 12)

    flat = np.flatnonzero(sc.present)
    t, i = np.divmod(flat, sc.n_agents)
    size = sc.size.take(i, axis=0)
    pos, gps, latlon = (grid.gather(a, flat) for a in (sc.pos, sc.gps, sc.latlon))
    c2, box = grid.gather(sc.center2d, flat), grid.gather(sc.box2d, flat)

    def rows(a: np.ndarray) -> np.ndarray:
        return a.reshape(-1).take(flat)

    codes = i.astype(np.int32)
    tracks: dict[str, Any] = {
        "scene_id": np.full(len(t), sc.scene_id, dtype=np.int64),
        "frame": t.astype(np.int32),
        "agent_id": _Strings([str(v) for v in sc.agent_id], codes),
        "agent_type": _Strings([str(v) for v in sc.agent_type], codes),
        "length": size[:, 0],
        "width": size[:, 1],
        "height": size[:, 2],
        "x": pos[:, 0],
        "y": pos[:, 1],
        "z": pos[:, 2],
        "heading": rows(sc.heading),
        "gps_x": gps[:, 0],
        "gps_y": gps[:, 1],
        "gps_valid": rows(sc.gps_valid),
        "lat": latlon[:, 0],
        "lon": latlon[:, 1],
        "u": c2[:, 0],
        "v": c2[:, 1],
        "x1": box[:, 0],
        "y1": box[:, 1],
        "x2": box[:, 2],
        "y2": box[:, 3],
        "depth": rows(sc.depth),
        "in_fov": rows(sc.in_fov),
        "occlusion": rows(sc.occlusion).astype(np.float32),
        "visible": rows(sc.visible),
        "in_front": rows(sc.in_front),
    }
    for name, arr in sc.extras.items():
        if name in tracks:
            raise SimgenError(f"scene extra {name!r} clashes with a contract column; rename it")
        tracks[name] = rows(arr)
    return {"scenes": scenes, "frames": frames, "tracks": tracks}


def columns_table(name: str, parts: list[dict[str, Any]]) -> pa.Table:
    """One Arrow table of table ``name`` from the :func:`scene_columns` of several scenes."""
    schema = SCHEMAS[name]
    if not parts:
        return schema.empty_table()
    names = list(parts[0])
    for part in parts[1:]:
        if list(part) != names:
            raise SimgenError(
                f"scenes of one shard have different {name} columns ({names} vs {list(part)})"
            )
    for extra in names[len(schema) :]:
        kind = np.asarray(parts[0][extra]).dtype
        schema = schema.append(pa.field(extra, pa.from_numpy_dtype(kind)))
    cols: dict[str, Any] = {}
    for field in schema:
        values = [p[field.name] for p in parts]
        if isinstance(values[0], _Strings):
            cols[field.name] = _Strings.concat(values)
        elif isinstance(values[0], list):
            cols[field.name] = [v for part in values for v in part]
        elif pa.types.is_fixed_size_list(field.type):
            flat_values = np.concatenate(values).reshape(-1)
            cols[field.name] = pa.FixedSizeListArray.from_arrays(
                pa.array(flat_values), field.type.list_size
            )
        else:
            cols[field.name] = np.concatenate(values)
    return pa.table(cols, schema=schema)


def scene_tables(sc: Scene) -> dict[str, pa.Table]:
    """The three tables' rows for one scene."""
    return {name: columns_table(name, [part]) for name, part in scene_columns(sc).items()}


def scene_from_rows(scene_row: dict[str, Any], frames: pa.Table, tracks: pa.Table) -> Scene:
    """Rebuild a :class:`Scene` from its rows (frames sorted by frame, tracks by frame)."""
    T = int(scene_row["n_frames"])
    fr = {
        c: frames.column(c).to_numpy() for c in frames.column_names if c not in ("extrinsic", "P")
    }
    order = np.argsort(fr["frame"])
    ext = np.asarray(frames.column("extrinsic").combine_chunks().flatten()).reshape(-1, 3, 4)[order]
    P = np.asarray(frames.column("P").combine_chunks().flatten()).reshape(-1, 3, 4)[order]
    ego_pose = np.stack(
        [fr[k][order] for k in ("ego_x", "ego_y", "ego_z", "ego_yaw", "ego_pitch", "ego_roll")],
        axis=1,
    )
    tr = {c: tracks.column(c).to_numpy(zero_copy_only=False) for c in tracks.column_names}
    ids, inv = np.unique(tr["agent_id"].astype(object), return_inverse=True)
    N = len(ids)
    t = tr["frame"].astype(np.int64)

    def grid(values: np.ndarray, fill: Any, dtype: Any) -> np.ndarray:
        out = np.full((T, N) + values.shape[1:], fill, dtype=dtype)
        out[t, inv] = values
        return out

    first = np.zeros(N, dtype=np.int64)
    first[inv[::-1]] = np.arange(len(inv))[::-1]
    nan = np.nan
    present = grid(np.ones(len(t), dtype=bool), False, bool)
    pos = grid(np.stack([tr["x"], tr["y"], tr["z"]], axis=1), nan, np.float64)
    extras = {}
    for c in tracks.column_names:
        if c not in SCHEMAS["tracks"].names:
            extras[c] = grid(tr[c], nan if tr[c].dtype.kind == "f" else 0, tr[c].dtype)
    return Scene(
        scene_id=int(scene_row["scene_id"]),
        seed=int(scene_row["seed"]),
        backend=scene_row["backend"],
        map=scene_row["map"],
        fps=float(scene_row["fps"]),
        image_size=(int(scene_row["width"]), int(scene_row["height"])),
        K=np.asarray(scene_row["K"], dtype=np.float64).reshape(3, 3),
        lat0=float(scene_row["lat0"]),
        lon0=float(scene_row["lon0"]),
        noise=json.loads(scene_row["noise"]),
        time=fr["time"][order],
        ego_pose=ego_pose,
        extrinsic=ext,
        P=P,
        agent_id=ids.astype(object),
        agent_type=tr["agent_type"].astype(object)[first],
        size=np.stack([tr["length"][first], tr["width"][first], tr["height"][first]], axis=1),
        pos=pos,
        heading=grid(tr["heading"], nan, np.float64),
        present=present,
        gps=grid(np.stack([tr["gps_x"], tr["gps_y"]], axis=1), nan, np.float64),
        gps_valid=grid(tr["gps_valid"], False, bool),
        latlon=grid(np.stack([tr["lat"], tr["lon"]], axis=1), nan, np.float64),
        box2d=grid(np.stack([tr["x1"], tr["y1"], tr["x2"], tr["y2"]], axis=1), nan, np.float64),
        center2d=grid(np.stack([tr["u"], tr["v"]], axis=1), nan, np.float64),
        depth=grid(tr["depth"], nan, np.float64),
        in_front=grid(tr["in_front"], False, bool),
        in_fov=grid(tr["in_fov"], False, bool),
        occlusion=grid(tr["occlusion"].astype(np.float64), nan, np.float64),
        visible=grid(tr["visible"], False, bool),
        extras=extras,
    )


# -- files -----------------------------------------------------------------------------
def sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def write_parquet(table: pa.Table, path: Path) -> None:
    """Write ``table`` with the project's Parquet settings (not atomic: callers rename).

    Dictionary encoding only for string columns (on floats it triples the time and grows the
    file); statistics only on the join keys, where readers use them to skip row groups.
    """
    strings = [f.name for f in table.schema if pa.types.is_string(f.type)]
    keys = [c for c in ("scene_id", "frame", "agent_id") if c in table.column_names]
    pq.write_table(
        table,
        path,
        compression="zstd",
        compression_level=1,
        row_group_size=1 << 20,
        use_dictionary=strings,
        write_statistics=keys,
    )


def shard_name(chunk: int) -> str:
    return f"part-{chunk:05d}.parquet"


def write_shard(root: Path, chunk: int, scenes: list[Scene]) -> dict[str, Any]:
    """Write one chunk's three files (temporary name, then rename); return its manifest record."""
    parts: dict[str, list[dict[str, Any]]] = {name: [] for name in TABLES}
    for sc in scenes:
        for name, columns in scene_columns(sc).items():
            parts[name].append(columns)
    record: dict[str, Any] = {
        "chunk": chunk,
        "scene_ids": [sc.scene_id for sc in scenes],
        "files": {},
    }
    # All three files are written under temporary names first and renamed only once all
    # are complete, so a failure never leaves a half-written (or a lone) shard behind.
    tmps: dict[str, Path] = {}
    try:
        for name in TABLES:
            folder = Path(root) / name
            folder.mkdir(parents=True, exist_ok=True)
            tmps[name] = tmp = folder / f".{shard_name(chunk)}.tmp"
            table = columns_table(name, parts[name])
            write_parquet(table, tmp)
            record["files"][name] = {
                "path": f"{name}/{shard_name(chunk)}",
                "rows": table.num_rows,
                "sha256": sha256(tmp),
            }
    except BaseException:
        for tmp in tmps.values():
            tmp.unlink(missing_ok=True)
        raise
    for tmp in tmps.values():
        os.replace(tmp, tmp.with_name(shard_name(chunk)))
    return record


def write_json_atomic(path: Path, data: dict[str, Any]) -> None:
    tmp = Path(path).with_name(f".{Path(path).name}.tmp")
    tmp.write_text(json.dumps(data, indent=1, sort_keys=True) + "\n")
    os.replace(tmp, path)


def read_manifest(root: Path) -> dict[str, Any]:
    path = Path(root) / MANIFEST
    if not path.is_file():
        raise SimgenError(
            f"{root} is not an OST-Sim dataset (no {MANIFEST}); generate one with `python -m simgen.generate --out {root}`"
        )
    try:
        manifest = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError):
        raise SimgenError(
            f"{path} is corrupt (not valid JSON); delete {root} and generate it again, or use a new --out"
        ) from None
    if manifest.get("format") != FORMAT:
        raise SimgenError(
            f"{path} is not an OST-Sim manifest; point at a folder made by simgen.generate"
        )
    if manifest.get("format_version") != FORMAT_VERSION:
        raise SimgenError(
            f"{root} has format version {manifest.get('format_version')}, this simgen reads {FORMAT_VERSION}; "
            "regenerate it with this version"
        )
    return manifest


class Dataset:
    """Read a generated dataset back as :class:`Scene` objects.

    ``Dataset(path)[k]`` is the scene with index ``k`` in manifest order; files are checked
    against the manifest's checksums the first time they are read (``verify=True``).
    """

    def __init__(self, root: str | os.PathLike, verify: bool = True):
        self.root = Path(root)
        self.manifest = read_manifest(self.root)
        self.verify = verify
        self._where: dict[int, dict[str, Any]] = {}
        for rec in sorted(self.manifest["shards"], key=lambda r: r["chunk"]):
            for sid in rec["scene_ids"]:
                self._where[sid] = rec
        self.scene_ids = sorted(self._where)
        self._checked: set[str] = set()
        self._cache: tuple[int, dict[str, pa.Table]] | None = None

    @property
    def config(self):
        from simgen.config import GeneratorConfig

        return GeneratorConfig.from_dict(self.manifest["config"])

    @property
    def complete(self) -> bool:
        return bool(self.manifest.get("complete"))

    def __len__(self) -> int:
        return len(self.scene_ids)

    def __iter__(self) -> Iterator[Scene]:
        for k in range(len(self)):
            yield self[k]

    def _read(self, rel: str, expected: dict[str, Any]) -> pa.Table:
        path = self.root / rel
        if not path.is_file():
            raise SimgenError(
                f"shard {path} is missing; rerun the generator with --resume to rebuild it"
            )
        if self.verify and rel not in self._checked:
            if sha256(path) != expected["sha256"]:
                raise SimgenError(
                    f"shard {path} does not match its checksum (corrupt or truncated); "
                    "rerun the generator with --resume to rebuild it"
                )
            self._checked.add(rel)
        try:
            table = pq.read_table(path)
        except (pa.ArrowInvalid, OSError) as exc:
            raise SimgenError(
                f"shard {path} cannot be read ({str(exc).splitlines()[0]}); rerun the generator with --resume to rebuild it"
            ) from None
        if table.num_rows != expected["rows"]:
            raise SimgenError(
                f"shard {path} has {table.num_rows} rows, the manifest says {expected['rows']}; rerun with --resume"
            )
        return table

    def shard_tables(self, rec: dict[str, Any]) -> dict[str, pa.Table]:
        if self._cache is not None and self._cache[0] == rec["chunk"]:
            return self._cache[1]
        tables = {
            name: self._read(rec["files"][name]["path"], rec["files"][name]) for name in TABLES
        }
        self._cache = (rec["chunk"], tables)
        return tables

    def scene(self, scene_id: int) -> Scene:
        """The scene with this ``scene_id``."""
        if scene_id not in self._where:
            raise SimgenError(f"scene {scene_id} is not in {self.root} (it has {len(self)} scenes)")
        import pyarrow.compute as pc

        tables = self.shard_tables(self._where[scene_id])
        pick = {
            name: tables[name].filter(pc.equal(tables[name]["scene_id"], scene_id))
            for name in TABLES
        }
        row = pick["scenes"].to_pylist()[0]
        return scene_from_rows(row, pick["frames"], pick["tracks"])

    def __getitem__(self, k: int) -> Scene:
        if not -len(self) <= k < len(self):
            raise IndexError(f"scene index {k} out of range for {len(self)} scenes")
        return self.scene(self.scene_ids[k])

    def table(self, name: str) -> pa.Table:
        """One whole table (all shards) as a pyarrow Table."""
        if name not in TABLES:
            raise SimgenError(f"unknown table {name!r}; use one of: {', '.join(TABLES)}")
        recs = sorted(self.manifest["shards"], key=lambda r: r["chunk"])
        parts = [self._read(r["files"][name]["path"], r["files"][name]) for r in recs]
        return pa.concat_tables(parts) if parts else SCHEMAS[name].empty_table()


def open_dataset(root: str | os.PathLike, verify: bool = True) -> Dataset:
    return Dataset(root, verify=verify)
