"""One scene's rows straight from a shard file, through its per-scene row groups.

The writer gives each scene of a per-frame table (frames, tracks) its own Parquet row group
(:func:`simgen.dataset.files.write_parquet`), and the ``scene_id`` statistics of each group
say which scene it holds. :class:`SceneGroups` reads that map from the file's footer once
and then decodes only the group of the scene asked for, so a scene costs the same whatever
the order it is read in. Files written as one row group for many scenes (before simgen 0.3,
or by another tool) have no such map: :meth:`SceneGroups.open` returns None and the reader
decodes the whole shard instead.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq


class SceneGroups:
    """The row group of each scene of one Parquet file."""

    def __init__(self, file: pq.ParquetFile, groups: dict[int, int]):
        self.file, self.groups = file, groups
        self.schema = file.schema_arrow  # (made anew by each call of the property)

    @classmethod
    def open(cls, path: Path, read_dictionary: list[str]) -> SceneGroups | None:
        """The file's scene -> row group map, or None if a group holds several scenes."""
        present = set(pq.read_schema(path).names)
        file = pq.ParquetFile(path, read_dictionary=[c for c in read_dictionary if c in present])
        meta = file.metadata
        names = file.schema_arrow.names
        if "scene_id" not in names:
            return None
        col = names.index("scene_id")
        groups: dict[int, int] = {}
        for g in range(meta.num_row_groups):
            stats = meta.row_group(g).column(col).statistics
            if stats is None or not stats.has_min_max or stats.min != stats.max:
                return None
            if int(stats.min) in groups:
                return None  # a scene in two groups
            groups[int(stats.min)] = g
        return cls(file, groups)

    @property
    def num_rows(self) -> int:
        return self.file.metadata.num_rows

    def read(self, scene_id: int, columns: list[str] | None = None) -> pa.Table:
        """The rows of ``scene_id`` (an empty table if the file holds none of them), all
        columns or those named."""
        g = self.groups.get(scene_id)
        if g is None:
            empty = self.schema.empty_table()
            return empty if columns is None else empty.select(columns)
        # use_threads=False: a scene's row group is small; pyarrow's thread pool takes less
        # wall time for it but ~10 % more CPU, which readers running beside other work pay
        names = self.schema.names if columns is None else list(columns)
        if "scene_id" not in names:
            return self.file.read_row_group(g, columns=names, use_threads=False)
        # the group holds this scene alone (its statistics say so): its scene_id column is
        # made, not decoded (a tenth of the time of a scene's track columns)
        k = names.index("scene_id")
        table = self.file.read_row_group(g, columns=names[:k] + names[k + 1 :], use_threads=False)
        field = self.schema.field("scene_id")
        sid = pa.array(np.full(table.num_rows, scene_id), type=field.type)
        return table.add_column(k, field, sid)
