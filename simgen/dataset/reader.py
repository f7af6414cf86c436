"""Reading a dataset back: :class:`Dataset` gives :class:`~simgen.scene.Scene` objects.

Layout of a dataset folder::

    manifest.json                 format version, config, seeds, versions, map folder, shards
    scenes/part-00000.parquet     one row per scene
    frames/part-00000.parquet     one row per scene x frame
    tracks/part-00000.parquet     one row per scene x frame x present agent
    maps/<name>/                  the SUMO network, buildings (poly + JSON)

One shard (one file per table) holds one chunk of scenes. Any Parquet reader reads
``tracks/*.parquet`` as one table; :class:`Dataset` checks each file against the manifest's
checksum the first time it reads it.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

from simgen.config import GeneratorConfig
from simgen.dataset.files import sha256
from simgen.dataset.manifest import read_manifest
from simgen.dataset.schemas import SCHEMAS, TABLES, scene_from_rows
from simgen.errors import SimgenError
from simgen.scene import Scene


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
        camera = self.manifest["config"]["camera"]
        self._camera = (camera["near"], camera["far"], camera["max_occlusion"])
        self._cache: tuple[int, dict[str, pa.Table]] | None = None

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
        near, far, max_occlusion = self._camera
        return scene_from_rows(
            row,
            pick["frames"],
            pick["tracks"],
            near=near,
            far=far,
            max_occlusion=max_occlusion,
            map_dir=str(self.map_dir),
        )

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
