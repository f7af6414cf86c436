"""Reading a dataset back: :class:`Dataset` gives :class:`~simgen.scene.Scene` objects.

Layout of a dataset folder::

    manifest.json                 format version, config, seeds, versions, map folder, shards
    scenes/part-00000.parquet     one row per scene
    frames/part-00000.parquet     one row per scene x frame
    tracks/part-00000.parquet     one row per scene x frame x present agent
    maps/<name>/                  the SUMO network, buildings (poly + JSON)
    windows/<key>.parquet         window indexes (:mod:`simgen.window_index`), made on demand

One shard (one file per table) holds one chunk of scenes. Any Parquet reader reads
``tracks/*.parquet`` as one table; :class:`Dataset` checks each file against the manifest's
checksum the first time it reads it.

Random access: each scene of a shard has its own row group in the frames and tracks files
(:mod:`simgen.dataset.groups`), so a scene is decoded alone, into numpy columns, and kept in
a least-recently-used cache bounded by bytes: a scene costs the same in shuffled order as in
order. Files without per-scene groups (made before simgen 0.3) are decoded a whole shard at
a time into the same cache.
"""

from __future__ import annotations

import os
from collections import OrderedDict
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from simgen.config import GeneratorConfig
from simgen.dataset.files import sha256
from simgen.dataset.groups import SceneGroups
from simgen.dataset.manifest import read_manifest
from simgen.dataset.rows import SceneRows, Shard
from simgen.dataset.schemas import (
    SCHEMAS,
    TABLES,
    RowGrid,
    scene_from_columns,
    table_columns,
)
from simgen.errors import SimgenError
from simgen.scene import Scene

DEFAULT_CACHE_BYTES = 1 << 30  # decoded shards kept in memory (a 100-scene shard is ~100 MB)
OPEN_SHARDS = 16  # shards whose files a Dataset keeps open (see Dataset._groups)
_STRINGS = ["agent_id", "agent_type"]  # read as dictionaries: 5x faster than plain strings
_KEYS = ("scene_id", "frame", "agent_id", "agent_type")  # tracks columns every read keeps


class Dataset:
    """Read a generated dataset back as :class:`Scene` objects.

    ``Dataset(path)[k]`` is the scene with index ``k`` in manifest order, ``ds.scene(sid)``
    the scene with that id and ``ds.scenes(sids)`` a batch of them. Files are checked
    against the manifest's checksums the first time they are read (``verify=True``).
    Decoded shards are kept in a least-recently-used cache of at most ``cache_bytes``
    bytes (default 1 GiB; the most recent shard is kept even if it alone is larger).
    """

    def __init__(
        self,
        root: str | os.PathLike,
        verify: bool = True,
        cache_bytes: int = DEFAULT_CACHE_BYTES,
    ):
        self.root = Path(root)
        self.manifest = read_manifest(self.root)
        self.verify = verify
        self.cache_bytes = int(cache_bytes)
        self._where: dict[int, dict[str, Any]] = {}
        for rec in self.shards:
            for sid in rec["scene_ids"]:
                self._where[sid] = rec
        self.scene_ids = sorted(self._where)
        self._checked: set[str] = set()
        camera = self.manifest["config"]["camera"]
        self._camera = (camera["near"], camera["far"], camera["max_occlusion"])
        self._cache: OrderedDict[int, Shard] = OrderedDict()
        # (scene_id, tracks columns or None for all) -> decoded rows
        self._scene_cache: OrderedDict[tuple[int, tuple[str, ...] | None], SceneRows] = (
            OrderedDict()
        )
        self._bytes = 0  # cached_bytes, kept as entries come, grow and go
        # Open shard files (Parquet footer and handle, ~0.7 MB each) and the scenes tables'
        # rows, for the OPEN_SHARDS shards read last: without a bound they grow with the dataset.
        self._groups: OrderedDict[str, SceneGroups | None] = OrderedDict()
        self._metas: OrderedDict[int, dict[int, dict[str, Any]]] = OrderedDict()

    @property
    def shards(self) -> list[dict[str, Any]]:
        """The manifest's shard records in chunk order."""
        return sorted(self.manifest["shards"], key=lambda r: r["chunk"])

    @property
    def config(self) -> GeneratorConfig:
        """The generator config that made the dataset."""
        return GeneratorConfig.from_dict(self.manifest["config"])

    @property
    def map_dir(self) -> Path:
        """The folder of the dataset's map (network, buildings), as the manifest records it."""
        rel = self.manifest.get("map_dir")
        if rel is None:
            raise SimgenError(
                f"{self.root}'s manifest records no map folder (made before simgen 0.3); "
                "regenerate the dataset with this version"
            )
        return self.root / rel

    @property
    def complete(self) -> bool:
        return bool(self.manifest.get("complete"))

    @property
    def cached_bytes(self) -> int:
        """Bytes of decoded scenes and shards held in the cache now (a running total)."""
        return self._bytes

    def _grew(self, n: int) -> None:
        self._bytes += n

    def _keep(self, entry: SceneRows | Shard) -> None:
        """Count a new cache entry (and its later stacked copies) in the total."""
        self._bytes += entry.nbytes
        entry._grow = self._grew

    def _drop(self, entry: SceneRows | Shard) -> None:
        entry._grow = None
        self._bytes -= entry.nbytes

    def __len__(self) -> int:
        return len(self.scene_ids)

    def __iter__(self) -> Iterator[Scene]:
        for k in range(len(self)):
            yield self[k]

    def _read_check(self, rel: str, expected: dict[str, Any]) -> Path:
        """The path of file ``rel``, checked to exist and (once) to match its checksum."""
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
        return path

    def check_files(self, scene_id: int) -> None:
        """Check the files of scene ``scene_id``'s shard against the manifest's checksums now
        (with ``verify``, once per file), so that a later read does not wait for it; raises
        as a read would. Safe to call from another thread than the one reading (a file
        checked by both at once is checked twice)."""
        rec = self._record(scene_id)
        for name in TABLES:
            self._read_check(rec["files"][name]["path"], rec["files"][name])

    def _read(
        self,
        rel: str,
        expected: dict[str, Any],
        columns: list[str] | None = None,
        as_dictionary: bool = False,
    ) -> pa.Table:
        path = self._read_check(rel, expected)
        try:
            names = pq.read_schema(path).names if as_dictionary else []
            table = pq.read_table(
                path, columns=columns, read_dictionary=[c for c in _STRINGS if c in names]
            )
        except (pa.ArrowInvalid, OSError) as exc:
            raise SimgenError(
                f"shard {path} cannot be read ({str(exc).splitlines()[0]}); rerun the generator with --resume to rebuild it"
            ) from None
        if table.num_rows != expected["rows"]:
            raise SimgenError(
                f"shard {path} has {table.num_rows} rows, the manifest says {expected['rows']}; rerun with --resume"
            )
        return table

    def shard_tables(
        self,
        rec: dict[str, Any],
        columns: dict[str, list[str]] | None = None,
        as_dictionary: bool = False,
    ) -> dict[str, pa.Table]:
        """One shard's three tables as Arrow tables (not cached); ``columns`` picks columns
        per table (all of a table not named there); ``as_dictionary`` reads ``agent_id`` and
        ``agent_type`` as dictionary arrays (faster to decode, other types than on disk)."""
        columns = columns or {}
        return {
            name: self._read(
                rec["files"][name]["path"], rec["files"][name], columns.get(name), as_dictionary
            )
            for name in TABLES
        }

    def _shard(self, rec: dict[str, Any]) -> Shard:
        chunk = rec["chunk"]
        if chunk in self._cache:
            self._cache.move_to_end(chunk)
            return self._cache[chunk]
        shard = Shard(self.shard_tables(rec, as_dictionary=True))
        self._cache[chunk] = shard
        self._keep(shard)
        self._evict()
        return shard

    def _evict(self) -> None:
        """Drop the least recently used scenes, then shards, down to ``cache_bytes`` (the
        last one read always stays)."""
        while self._bytes > self.cache_bytes and len(self._scene_cache) + len(self._cache) > 1:
            if self._scene_cache:
                self._drop(self._scene_cache.popitem(last=False)[1])
            else:
                self._drop(self._cache.popitem(last=False)[1])

    def _scene_groups(self, rec: dict[str, Any], name: str) -> SceneGroups | None:
        rel = rec["files"][name]["path"]
        if rel not in self._groups:
            path = self.root / rel
            self._read_check(rel, rec["files"][name])
            try:
                groups = SceneGroups.open(path, list(_STRINGS))
            except (pa.ArrowInvalid, OSError) as exc:
                raise SimgenError(
                    f"shard {path} cannot be read ({str(exc).splitlines()[0]}); rerun the generator with --resume to rebuild it"
                ) from None
            if groups is not None and groups.num_rows != rec["files"][name]["rows"]:
                raise SimgenError(
                    f"shard {path} has {groups.num_rows} rows, the manifest says {rec['files'][name]['rows']}; rerun with --resume"
                )
            self._groups[rel] = groups
            while len(self._groups) > 2 * OPEN_SHARDS:  # frames and tracks of each shard
                self._groups.popitem(last=False)
        self._groups.move_to_end(rel)
        return self._groups[rel]

    def _scene_alone(
        self, rec: dict[str, Any], scene_id: int, columns: tuple[str, ...] | None = None
    ) -> SceneRows | None:
        """The scene decoded from its own row groups (of the tracks table, ``columns`` and
        the keys only, if given), or None if its files have none."""
        frames_g, tracks_g = (self._scene_groups(rec, n) for n in ("frames", "tracks"))
        if frames_g is None or tracks_g is None:
            return None
        chunk = rec["chunk"]
        if chunk not in self._metas:
            table = self._read(rec["files"]["scenes"]["path"], rec["files"]["scenes"])
            self._metas[chunk] = {r["scene_id"]: r for r in table.to_pylist()}
            while len(self._metas) > OPEN_SHARDS:
                self._metas.popitem(last=False)
        self._metas.move_to_end(chunk)
        meta = self._metas[chunk][scene_id]
        tables = {}
        wanted = None if columns is None else list(dict.fromkeys((*_KEYS, *columns)))
        for name, groups in (("frames", frames_g), ("tracks", tracks_g)):
            try:
                tables[name] = groups.read(scene_id, wanted if name == "tracks" else None)
            except (pa.ArrowInvalid, OSError) as exc:
                path = self.root / rec["files"][name]["path"]
                raise SimgenError(
                    f"shard {path} cannot be read ({str(exc).splitlines()[0]}); rerun the generator with --resume to rebuild it"
                ) from None
        frames, tracks = table_columns(tables["frames"]), table_columns(tables["tracks"])
        for cols in (frames, tracks):
            if np.any(np.diff(cols["frame"]) < 0):  # not written by simgen: frame order
                order = np.argsort(cols["frame"], kind="stable")
                cols.update({c: v[order] for c, v in cols.items()})
        grid = RowGrid(tracks["frame"], tracks["agent_id"].codes, meta["n_frames"])
        return SceneRows(meta, frames, tracks, grid)

    def _record(self, scene_id: int) -> dict[str, Any]:
        if scene_id not in self._where:
            raise SimgenError(f"scene {scene_id} is not in {self.root} (it has {len(self)} scenes)")
        return self._where[scene_id]

    def scene_rows(self, scene_id: int, columns: tuple[str, ...] | None = None) -> SceneRows:
        """The rows of scene ``scene_id`` as numpy views (fast; what windows are cut from).

        ``columns`` names the tracks columns needed (besides the keys: scene_id, frame,
        agent_id, agent_type); a scene read for them alone decodes and keeps only those.
        """
        rec = self._record(scene_id)
        key = (scene_id, columns)
        if key in self._scene_cache:
            self._scene_cache.move_to_end(key)
            return self._scene_cache[key]
        if (scene_id, None) in self._scene_cache:  # a full read serves any columns
            self._scene_cache.move_to_end((scene_id, None))
            return self._scene_cache[(scene_id, None)]
        if rec["chunk"] in self._cache:
            return self._shard(rec).rows(scene_id)
        rows = self._scene_alone(rec, scene_id, columns)
        if rows is None:
            return self._shard(rec).rows(scene_id)
        self._scene_cache[key] = rows
        self._keep(rows)
        self._evict()
        return rows

    def scene(self, scene_id: int) -> Scene:
        """The scene with this ``scene_id``."""
        rows = self.scene_rows(scene_id)
        near, far, max_occlusion = self._camera
        return scene_from_columns(
            rows.meta,
            rows.frames,
            rows.tracks,
            near=near,
            far=far,
            max_occlusion=max_occlusion,
            map_dir=str(self.map_dir),
        )

    def scenes(self, scene_ids: Iterable[int]) -> list[Scene]:
        """The scenes with these ids, in the order given (read shard by shard)."""
        ids = [int(s) for s in scene_ids]
        for sid in ids:
            self._record(sid)
        by_shard = sorted(range(len(ids)), key=lambda k: (self._where[ids[k]]["chunk"], k))
        out: list[Scene | None] = [None] * len(ids)
        for k in by_shard:
            out[k] = self.scene(ids[k])
        return out  # type: ignore[return-value]

    def __getitem__(self, k: int) -> Scene:
        if not -len(self) <= k < len(self):
            raise IndexError(f"scene index {k} out of range for {len(self)} scenes")
        return self.scene(self.scene_ids[k])

    def table(self, name: str, columns: list[str] | None = None) -> pa.Table:
        """One whole table (all shards) as a pyarrow Table, optionally only ``columns``."""
        if name not in TABLES:
            raise SimgenError(f"unknown table {name!r}; use one of: {', '.join(TABLES)}")
        parts = [
            self._read(r["files"][name]["path"], r["files"][name], columns) for r in self.shards
        ]
        if not parts:
            schema = SCHEMAS[name]
            return (
                schema if columns is None else pa.schema([schema.field(c) for c in columns])
            ).empty_table()
        return pa.concat_tables(parts)
