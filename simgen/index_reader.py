"""A stored window index read a few row groups at a time, for datasets too large to hold
every window's entry in memory.

:class:`~simgen.window_index.WindowIndex` holds every window's entry (about 70 B a window:
1.1 GB for the 16M windows of a million scenes, in every training process).
:class:`IndexReader` holds per scene only its window count, its split and two sums (about
25 B a scene), and reads a scene's entries from the index file's row groups when the scene
is read (:meth:`IndexReader.scene_windows`), keeping the last groups read. The index file
is the same one (``DATASET/windows/<protocol>-<key>.parquet``), written in row groups of
:data:`~simgen.window_index.ROW_GROUP` windows; a missing or stale one is built first.

Example::

    reader = IndexReader.open("data/sim", protocol="natural")
    train = reader.split("train")
    sw = train.scene_windows(int(train.scene_ids()[0]))  # that scene's windows
    window = sw[0]
"""

from __future__ import annotations

import copy
import json
import os
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from simgen.dataset.reader import Dataset
from simgen.errors import SimgenError
from simgen.index_build import META, SPLITS
from simgen.window_index import SceneWindows, SplitConfig, WindowIndex, index_path
from simgen.windows import WindowConfig

_SCAN = ("scene_id", "split", "in_sight", "out_of_sight")  # what the per-scene scan reads


def stored_key(path: Path) -> str | None:
    """The key recorded in the index file at ``path`` (its schema metadata only), or None
    if there is no readable file."""
    try:
        meta = pq.read_schema(path).metadata or {}
        return json.loads(meta.get(META, b"{}")).get("key")
    except (pa.ArrowInvalid, OSError, ValueError):
        return None


class IndexReader:
    """The windows of a stored index, per scene, read from its row groups on demand.

    ``len(reader)`` windows, ``reader.split("train")`` the train scenes' (a reader too),
    ``scene_ids()``, ``scene_stats()`` and ``scene_counts()`` as
    :class:`~simgen.window_index.WindowIndex` gives them, and ``scene_windows(scene_id)``
    the scene's windows (the same as the index's). ``peak_rows`` is the most index rows held
    at once, ``built`` whether :meth:`open` built the index. Open one with :meth:`open`,
    which builds the index if it is missing.
    """

    def __init__(
        self,
        path: str | os.PathLike,
        dataset: Dataset,
        protocol: str,
        config: WindowConfig,
        seed: int,
        split: SplitConfig,
    ):
        self.path, self.dataset = Path(path), dataset
        self.protocol, self.config, self.seed, self.split_config = protocol, config, seed, split
        self._file: pq.ParquetFile | None = None
        self._pid = -1
        meta = self._parquet().metadata
        lo, hi, parts, self._group_of = [], [], [], []  # (the non-empty groups)
        for g in range(meta.num_row_groups):
            table = self._parquet().read_row_group(g, columns=list(_SCAN))
            sid = table["scene_id"].to_numpy()
            if len(sid) == 0:
                continue
            self._group_of.append(g)
            lo.append(sid[0])
            hi.append(sid[-1])
            parts.append(_scene_sums(table, sid))
        self._group_lo, self._group_hi = np.array(lo, np.int64), np.array(hi, np.int64)
        self._scenes = _merge(parts)  # per scene: scene_id, windows, in/out sums, split
        self._sel = np.arange(len(self._scenes["scene_id"]))
        self._last: tuple[tuple[int, ...], WindowIndex] | None = None  # groups last read
        self.peak_rows = 0
        self.built = False  # True when :meth:`open` built the index

    @classmethod
    def open(
        cls,
        dataset: Dataset | str | os.PathLike,
        protocol: str = "natural",
        config: WindowConfig | None = None,
        seed: int = 0,
        split: SplitConfig | None = None,
        index_dir: str | os.PathLike | None = None,
        workers: int | None = None,
        progress: bool = False,
    ) -> IndexReader:
        """The reader of ``dataset``'s index for these settings (as
        :class:`~simgen.window_index.WindowIndex` takes them), built first if missing."""
        dataset = dataset if isinstance(dataset, Dataset) else Dataset(dataset)
        config = (config or WindowConfig()).validate()
        split = (split or SplitConfig()).validate()
        path, key = index_path(dataset, protocol, config, int(seed), split, index_dir)
        built = stored_key(path) != key
        if built:  # held only while it is written
            WindowIndex(
                dataset, protocol, config, seed, split, index_dir, workers=workers,
                progress=progress,
            )  # fmt: skip
        reader = cls(path, dataset, protocol, config, int(seed), split)
        reader.built = built
        return reader

    def _parquet(self) -> pq.ParquetFile:
        """The index file, opened once in each process (a forked DataLoader worker reopens)."""
        if self._file is None or self._pid != os.getpid():
            try:
                self._file = pq.ParquetFile(self.path)
            except (pa.ArrowInvalid, OSError) as exc:
                raise SimgenError(
                    f"the window index {self.path} cannot be read ({exc}); open the index "
                    "again to rebuild it"
                ) from None
            self._pid = os.getpid()
        return self._file

    def __len__(self) -> int:
        return int(self._scenes["windows"][self._sel].sum())

    @property
    def nbytes(self) -> int:
        """Bytes of the arrays this reader holds: per scene, per row group, and the entries
        of the row groups last read."""
        held = sum(a.nbytes for a in self._scenes.values()) + self._sel.nbytes
        held += self._group_lo.nbytes + self._group_hi.nbytes
        return held + (self._last[1].nbytes if self._last is not None else 0)

    def __getstate__(self) -> dict:
        """Pickled without the open file and the groups read (spawned DataLoader workers)."""
        return {**self.__dict__, "_file": None, "_last": None}

    def __copy__(self) -> IndexReader:
        new = object.__new__(IndexReader)
        new.__dict__.update(self.__dict__)
        new._last, new._file, new.peak_rows = None, None, 0
        return new

    def split(self, name: str) -> IndexReader:
        """The scenes of split ``name`` (train, valid or test)."""
        if name not in SPLITS:
            raise SimgenError(f"unknown split {name!r}; use one of: {', '.join(SPLITS)}")
        view = copy.copy(self)
        view._sel = self._sel[self._scenes["split"][self._sel] == SPLITS.index(name)]
        return view

    def scene_ids(self) -> np.ndarray:
        """(n,) the scene ids with windows in this reader (or split), in id order."""
        return self._scenes["scene_id"][self._sel]

    def scene_stats(self) -> dict[str, np.ndarray]:
        """As :meth:`WindowIndex.scene_stats <simgen.window_index.WindowIndex.scene_stats>`."""
        return {k: self._scenes[k][self._sel] for k in ("scene_id", "windows", *_SCAN[2:])}

    def scene_counts(self) -> dict[int, int]:
        """Scene id -> its windows in this reader (or split)."""
        s = self.scene_stats()
        return dict(zip(s["scene_id"].tolist(), s["windows"].tolist(), strict=True))

    def scene_windows(self, scene_id: int) -> SceneWindows:
        """The windows of scene ``scene_id``, read with the row groups that hold them (the
        last groups read are kept, so a shard's scenes read in a row read them once)."""
        sid = int(scene_id)
        groups = tuple(np.flatnonzero((self._group_lo <= sid) & (self._group_hi >= sid)).tolist())
        if self._last is None or self._last[0] != groups:
            self._last = None  # let the groups before go first
            table = (
                self._parquet().read_row_groups([self._group_of[g] for g in groups])
                if groups
                else pq.read_schema(self.path).empty_table()
            )
            self._last = groups, WindowIndex.over_rows(self, table)
            self.peak_rows = max(self.peak_rows, table.num_rows)
        return self._last[1].scene_windows(sid)


def _scene_sums(table: pa.Table, sid: np.ndarray) -> dict[str, np.ndarray]:
    """Per scene of one row group's rows (sorted by scene): its windows, the sums of its
    windows' listed agents (at least 1 each) and its split."""
    ids, start, n = np.unique(sid, return_index=True, return_counts=True)
    out = {"scene_id": ids, "windows": n}
    for name in ("in_sight", "out_of_sight"):
        listed = np.maximum(pc.list_value_length(table[name]).to_numpy(), 1)
        out[name] = np.add.reduceat(listed, start)
    names = table["split"].to_numpy(zero_copy_only=False).astype(str)[start]
    out["split"] = np.array([SPLITS.index(s) for s in names], dtype=np.int8)
    return out


def _merge(parts: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """The row groups' per-scene sums as one per-scene table (a scene that spans two
    groups is summed)."""
    keys = ("scene_id", "windows", "in_sight", "out_of_sight", "split")
    if not parts:
        return {k: np.zeros(0, dtype=np.int8 if k == "split" else np.int64) for k in keys}
    cat = {k: np.concatenate([p[k] for p in parts]) for k in keys}
    ids, start = np.unique(cat["scene_id"], return_index=True)
    out = {"scene_id": ids, "split": cat["split"][start]}
    for k in ("windows", "in_sight", "out_of_sight"):
        out[k] = np.add.reduceat(cat[k], start).astype(np.int32)
    return out


__all__ = ["IndexReader", "stored_key"]
