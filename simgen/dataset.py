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

import pyarrow as pa
import pyarrow.parquet as pq

from simgen.errors import SimgenError
from simgen.scene import Scene
from simgen.tables import SCHEMAS, TABLES, columns_table, scene_columns, scene_from_rows

FORMAT = "ost-sim"
FORMAT_VERSION = 1
MANIFEST = "manifest.json"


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
