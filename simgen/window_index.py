"""The window index of a dataset: every usable ``(scene, t0, out-of-sight set)``, split by scene.

Built once from five track columns (``scene_id``, ``frame``, ``agent_id``, ``visible``,
``in_front``) with :func:`simgen.windows.classify` on all the scenes of a shard at once, and
stored beside the dataset as ``DATASET/windows/<protocol>-<key>.parquet`` (plain Parquet:
one row per window). ``key`` hashes the protocol, the :class:`WindowConfig`, the seed of the
masked draws, the split and the dataset's shard checksums, so a changed dataset or setting
gets a new file, and a file whose recorded key does not match (or that cannot be read) is
rebuilt. Scenes go to ``train``/``valid``/``test`` each on its own, by a hash of its id and
the split seed, so no scene is in two splits and adding scenes moves no other scene.

Example::

    index = WindowIndex("data/sim", protocol="natural")
    train = index.split("train")
    window = train[0]  # a simgen.window_cut.Window
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from simgen.dataset.files import atomic_write
from simgen.dataset.reader import Dataset, SceneRows
from simgen.dataset.rows import side_by_side
from simgen.dataset.schemas import EGO_POSE
from simgen.errors import SimgenError
from simgen.index_build import INDEX_VERSION, META, SPLITS, auto_workers, build_table
from simgen.window_cut import Window, assemble, slot_columns, slot_labels
from simgen.windows import PROTOCOLS, Choice, WindowConfig

# The track columns a window reads, side by side: floats (FIELDS' name -> column range).
_FLOATS = ("x", "y", "z", "gps_x", "gps_y", "u", "v", "x1", "y1", "x2", "y2")
FLOAT_FIELDS = {"pos": (0, 3), "gps": (3, 5), "center2d": (5, 7), "box2d": (7, 11)}
_VISUAL = slice(5, 11)
_FLAGS = ("visible", "in_front", "gps_valid")
_TRACK_COLUMNS = (*_FLOATS, *_FLAGS)  # what a window is cut from (the reader adds the keys)
# Rows a row group of a stored index: what an IndexReader reads at once (~0.3 MB held).
ROW_GROUP = 1 << 12


@dataclass(frozen=True)
class SplitConfig:
    """Fractions of scenes in train/valid/test (summing to 1) and the seed that deals them."""

    train: float = 0.8
    valid: float = 0.1
    test: float = 0.1
    seed: int = 0

    def validate(self) -> SplitConfig:
        fr = (self.train, self.valid, self.test)
        if min(fr) < 0 or abs(sum(fr) - 1) > 1e-9:
            raise SimgenError(f"split fractions must be >= 0 and sum to 1, got {fr}")
        return self

    def assign(self, scene_ids: np.ndarray) -> np.ndarray:
        """(n,) int8 split of each scene (index into ``SPLITS``), from its id alone."""
        u = np.array(
            [np.random.SeedSequence([self.seed, int(s)]).generate_state(1)[0] for s in scene_ids],
            dtype=np.float64,
        ).reshape(-1)
        u /= 2.0**32
        return (u >= self.train).astype(np.int8) + (u >= self.train + self.valid)


def index_key(ds: Dataset, protocol: str, cfg: WindowConfig, seed: int, split: SplitConfig) -> str:
    """The hash that names an index file (16 hex digits)."""
    shards = [[r["chunk"], {t: f["sha256"] for t, f in r["files"].items()}] for r in ds.shards]
    config = dataclasses.asdict(cfg)
    if config["masked_targets"] == 1:  # the default keeps the keys made before the option
        del config["masked_targets"]
    spec = {
        "version": INDEX_VERSION,
        "protocol": protocol,
        "config": config,
        "seed": int(seed),
        "split": dataclasses.asdict(split),
        "shards": shards,
    }
    return hashlib.sha256(json.dumps(spec, sort_keys=True).encode()).hexdigest()[:16]


def index_path(
    ds: Dataset,
    protocol: str,
    cfg: WindowConfig,
    seed: int,
    split: SplitConfig,
    index_dir: str | os.PathLike | None = None,
) -> tuple[Path, str]:
    """(the index file of these settings, its key): ``<protocol>-<key>.parquet`` in
    ``index_dir``, by default ``DATASET/windows``."""
    key = index_key(ds, protocol, cfg, seed, split)
    folder = Path(index_dir) if index_dir is not None else ds.root / "windows"
    return folder / f"{protocol}-{key}.parquet", key


def _load_table(path: Path, key: str) -> pa.Table | None:
    """The stored index at ``path`` if it is readable and made for ``key``, else None."""
    if not path.is_file():
        return None
    try:
        table = pq.read_table(path)
        meta = json.loads((table.schema.metadata or {}).get(META, b"{}"))
    except (pa.ArrowInvalid, OSError, ValueError):
        return None
    return table if meta.get("key") == key else None


class _Lists:
    """A list<int> column as offsets (K + 1,) and values."""

    def __init__(self, col: pa.ChunkedArray):
        col = col.combine_chunks()
        self.offsets = col.offsets.to_numpy() - col.offsets[0].as_py()
        self.offsets = self.offsets.astype(np.int64)
        self.values = pc.list_flatten(col).to_numpy()  # int32: half the memory of int64

    def __getitem__(self, k: int) -> np.ndarray:
        return self.values[self.offsets[k] : self.offsets[k + 1]].astype(np.int64)


class WindowIndex:
    """Every usable window of a dataset under one protocol and :class:`WindowConfig`.

    ``len(index)`` windows, ``index[k]`` the :class:`Window` (read from the dataset's
    cached shards), ``index.split("train")`` the windows of the train scenes (an index
    too), ``index.counts()`` windows, scenes and dropped agents per split. Windows are
    ordered by scene id, then start frame. ``index_dir`` stores the index elsewhere than
    ``DATASET/windows`` (for a read-only dataset); ``rebuild`` forces a new build.
    A build reads the shards in ``workers`` processes (``None``: as many as pay, see
    :mod:`simgen.index_build`; the index is the same for any number) and shows a progress
    bar with ``progress``.
    """

    def __init__(
        self,
        dataset: Dataset | str | os.PathLike,
        protocol: str = "natural",
        config: WindowConfig | None = None,
        seed: int = 0,
        split: SplitConfig | None = None,
        index_dir: str | os.PathLike | None = None,
        rebuild: bool = False,
        workers: int | None = None,
        progress: bool = False,
    ):
        if protocol not in PROTOCOLS:
            raise SimgenError(f"unknown protocol {protocol!r}; use one of: {', '.join(PROTOCOLS)}")
        self.dataset = dataset if isinstance(dataset, Dataset) else Dataset(dataset)
        self.protocol, self.seed = protocol, int(seed)
        self.config = (config or WindowConfig()).validate()
        self.split_config = (split or SplitConfig()).validate()
        self.path, key = index_path(
            self.dataset, protocol, self.config, self.seed, self.split_config, index_dir
        )
        folder = self.path.parent
        table = None if rebuild else _load_table(self.path, key)
        self.built = table is None  # True when this call built the index (not reused)
        if table is None:
            if workers is not None and workers < 1:
                raise SimgenError(f"workers must be at least 1, got {workers}")
            n = auto_workers(self.dataset) if workers is None else workers
            table = build_table(
                self.dataset,
                protocol,
                self.config,
                self.seed,
                self.split_config,
                key,
                folder,
                n,
                progress,
            )
            try:
                folder.mkdir(parents=True, exist_ok=True)
                atomic_write(
                    self.path, lambda tmp: pq.write_table(table, tmp, row_group_size=ROW_GROUP)
                )
            except OSError as exc:
                raise SimgenError(
                    f"cannot write the window index to {folder} ({exc.strerror}); "
                    "pass index_dir= a writable folder"
                ) from None
        self._hold(table)

    def _hold(self, table: pa.Table) -> None:
        """Keep what is used of ``table`` (index rows) as the numpy arrays below, about 70 B
        a window against 190 B with the table, which is not kept (``table`` reads the file
        again)."""
        self._last = None  # the SceneWindows last read
        self._rows = np.arange(table.num_rows)
        self._scene = table["scene_id"].to_numpy()
        self._t0 = table["t0"].to_numpy()  # int32
        split_names = table["split"].to_numpy(zero_copy_only=False).astype(str)
        self._split = np.full(len(split_names), -1, dtype=np.int8)
        for k, name in enumerate(SPLITS):
            self._split[split_names == name] = k
        self._in, self._out = _Lists(table["in_sight"]), _Lists(table["out_of_sight"])
        self._dropped = np.stack(
            [table[c].to_numpy() for c in ("dropped_in_sight", "dropped_out_of_sight")], axis=1
        )

    @classmethod
    def over_rows(cls, like: Any, table: pa.Table) -> WindowIndex:
        """An index of ``table``'s rows only (some row groups of a stored index, see
        :class:`simgen.index_reader.IndexReader`), with the dataset and settings of ``like``
        (an index or a reader of the same file)."""
        index = object.__new__(cls)
        for name in ("dataset", "protocol", "seed", "config", "split_config", "path"):
            setattr(index, name, getattr(like, name))
        index.built = False
        index._hold(table)
        return index

    def __len__(self) -> int:
        return len(self._rows)

    @property
    def nbytes(self) -> int:
        """Bytes of the arrays this index (or split) holds: every window's entry."""
        arrays = (self._rows, self._scene, self._t0, self._split, self._dropped)
        lists = (self._in.offsets, self._in.values, self._out.offsets, self._out.values)
        return sum(a.nbytes for a in (*arrays, *lists))

    @property
    def table(self) -> pa.Table:
        """The whole index as stored (every split's rows), read from :attr:`path`."""
        try:
            return pq.read_table(self.path)
        except (pa.ArrowInvalid, OSError) as exc:
            raise SimgenError(
                f"the window index {self.path} cannot be read any more ({exc}); "
                "open the WindowIndex again to rebuild it"
            ) from None

    def split(self, name: str) -> WindowIndex:
        """The windows of the scenes in split ``name`` (train, valid or test)."""
        if name not in SPLITS:
            raise SimgenError(f"unknown split {name!r}; use one of: {', '.join(SPLITS)}")
        view = object.__new__(WindowIndex)
        view.__dict__.update(self.__dict__)
        view._rows = self._rows[self._split[self._rows] == SPLITS.index(name)]
        view._last = None  # its positions differ
        return view

    def scene_ids(self) -> np.ndarray:
        """(n,) the distinct scene ids with windows in this index (or split)."""
        return np.unique(self._scene[self._rows])

    def scene_range(self, scene_id: int) -> range:
        """The positions ``k`` of scene ``scene_id``'s windows in this index (or split), in
        start-frame order (windows are ordered by scene, then start); empty if it has none."""
        rows = np.searchsorted(self._scene, [int(scene_id), int(scene_id) + 1])  # all rows
        lo, hi = np.searchsorted(self._rows, rows)  # their positions in this view
        return range(int(lo), int(hi))

    def scene_windows(self, scene_id: int) -> SceneWindows:
        """The windows of scene ``scene_id`` (``scene_range``), cut when read from grids of
        the scene built once: the same windows as ``index[k]``, cheaper read in a row."""
        return SceneWindows(self, scene_id)

    def scene_stats(self) -> dict[str, np.ndarray]:
        """Per scene with windows in this index (or split), in id order: ``scene_id``,
        ``windows`` and, summed over its windows, ``in_sight`` and ``out_of_sight`` (each
        window's listed agents, at least 1: what a loader's memory estimate counts)."""
        rows = self._rows
        sids, start, n = np.unique(self._scene[rows], return_index=True, return_counts=True)
        out = {"scene_id": sids, "windows": n}
        for name, lists in (("in_sight", self._in), ("out_of_sight", self._out)):
            listed = np.maximum(lists.offsets[rows + 1] - lists.offsets[rows], 1)
            out[name] = np.add.reduceat(listed, start) if len(rows) else listed
        return out

    def scene_counts(self) -> dict[int, int]:
        """Scene id -> its windows in this index (or split), for the scenes that have any."""
        stats = self.scene_stats()
        return dict(zip(stats["scene_id"].tolist(), stats["windows"].tolist(), strict=True))

    def counts(self) -> dict[str, Any]:
        """Windows and scenes per split, and agents dropped beyond the slots."""
        rows = self._rows
        out: dict[str, Any] = {"windows": {}, "scenes": {}}
        for k, name in enumerate(SPLITS):
            sel = rows[self._split[rows] == k]
            out["windows"][name] = len(sel)
            out["scenes"][name] = len(np.unique(self._scene[sel]))
        out["dropped_in_sight"] = int(self._dropped[rows, 0].sum())
        out["dropped_out_of_sight"] = int(self._dropped[rows, 1].sum())
        return out

    def entry(self, k: int) -> tuple[int, int, Choice]:
        """Window ``k``'s (scene_id, t0, choice of agents) without reading the dataset."""
        if not -len(self) <= k < len(self):
            raise IndexError(f"window index {k} out of range for {len(self)} windows")
        r = int(self._rows[k])
        choice = Choice(self._in[r], self._out[r], *map(int, self._dropped[r]))
        return int(self._scene[r]), int(self._t0[r]), choice

    def __getitem__(self, k: int) -> Window:
        scene_id, k = self.entry(k)[0], k % len(self)  # (entry checks the range)
        if self._last is None or self._last.scene_id != scene_id:  # one scene memo
            self._last = SceneWindows(self, scene_id)
        return self._last[k - self._last.ks.start]

    def windows(self, ks: list[int]) -> list[Window]:
        """A batch of windows, in the order given."""
        return [self[k] for k in ks]


class _SceneFrames:
    """A scene's per-frame arrays and agent labels, and the window made from joint-slot rows."""

    def __init__(self, rows: SceneRows):
        fr, self.meta = rows.frames, rows.meta
        self.frame, self.time = fr["frame"], fr["time"]
        self.P = fr["P"].reshape(-1, 3, 4)
        self.ego = np.stack([fr[c] for c in EGO_POSE], axis=1)
        self.labels = (rows.agent_id, rows.agent_type)  # (N,) in agent-column order

    def window(
        self, index: WindowIndex, entry: tuple[int, int, Choice], fl: np.ndarray, bl: np.ndarray
    ) -> Window:
        """Window ``entry`` (scene_id, t0, choice) from floats ``fl`` (L * S, _FLOATS) and
        flags ``bl`` (L * S, present + _FLAGS) on the joint slots of :func:`slot_columns`."""
        (scene_id, t0, choice), cfg, meta = entry, index.config, self.meta
        L, S = cfg.length, cfg.max_in_sight + cfg.max_out_of_sight
        cols, slots = slot_columns(choice, cfg)
        grids = {"present": bl[:, 0].reshape(L, S)}
        for j, name in enumerate(_FLAGS):
            grids[name] = bl[:, 1 + j].reshape(L, S)
        for name, (a, b) in FLOAT_FIELDS.items():
            grids[name] = fl[:, a:b].reshape(L, S, b - a)
        f0 = int(np.searchsorted(self.frame, t0))
        return assemble(
            scene_id=scene_id,
            t0=t0,
            protocol=index.protocol,
            cfg=cfg,
            fps=meta["fps"],
            image_size=(meta["width"], meta["height"]),
            K=np.asarray(meta["K"], dtype=np.float64).reshape(3, 3),
            P=self.P[f0 : f0 + L].copy(),
            time=self.time[f0 : f0 + L].copy(),
            ego_pose=self.ego[f0 : f0 + L].copy(),
            grids=grids,
            agent_id=slot_labels(self.labels[0], cols, slots, S),
            agent_type=slot_labels(self.labels[1], cols, slots, S),
            choice=choice,
        )


class SceneWindows(Sequence):
    """One scene's windows of an index (:meth:`WindowIndex.scene_windows`): the scene's rows
    are read once, with a dense ``(T, N)`` grid of their row numbers, and windows are
    gathered from them (:meth:`gather`; ``sw[j]`` is what ``index[k]`` gives, without
    searching the rows again)."""

    def __init__(self, index: WindowIndex, scene_id: int):
        self.index, self.scene_id = index, int(scene_id)
        self.ks = index.scene_range(scene_id)
        if not self.ks:  # no window here: nothing to read
            return
        rows = index.dataset.scene_rows(self.scene_id, _TRACK_COLUMNS)
        self.tracks, self.n_rows = rows.tracks, len(rows.grid.t)
        self.row = rows.grid.grid(np.arange(self.n_rows), self.n_rows)  # (T, N), R: absent
        self.frames = _SceneFrames(rows)

    def __len__(self) -> int:
        return len(self.ks)

    def gather(self, js: Sequence[int]) -> tuple[np.ndarray, ...]:
        """Windows ``js`` (positions in this scene, >= 0) at once: start frames ``t0`` (n,),
        agent columns ``cols`` and ``used`` slots (n, S) on the joint slot axis, floats
        (n, L, S, 11) in ``FLOAT_FIELDS`` layout (NaN where nothing; image positions also
        unless in front) and flags (n, L, S, 4): present, visible, in_front, gps_valid."""
        ix, cfg = self.index, self.index.config
        rows = ix._rows[self.ks.start + np.asarray(js, dtype=np.int64)]  # rows of the table
        cols = np.zeros((len(rows), cfg.max_in_sight + cfg.max_out_of_sight), dtype=np.int64)
        used = np.zeros(cols.shape, dtype=bool)
        for lists, first in ((ix._in, 0), (ix._out, cfg.max_in_sight)):  # slot_columns' layout
            lo = lists.offsets[rows]
            n = lists.offsets[rows + 1] - lo
            w = np.repeat(np.arange(len(rows)), n)  # window and place of each listed agent
            k = np.arange(n.sum()) - np.repeat(n.cumsum() - n, n)
            cols[w, first + k], used[w, first + k] = lists.values[np.repeat(lo, n) + k], True
        t0 = ix._t0[rows].astype(np.int64)
        t = (t0[:, None] + np.arange(cfg.length))[:, :, None]
        r = np.where(used[:, None], self.row[t, cols[:, None]], self.n_rows)  # (n, L, S)
        floats, flags, r = side_by_side(self.tracks, _FLOATS, _FLAGS, r, self.n_rows)
        np.copyto(floats[:, _VISUAL], np.nan, where=~flags[:, 2:3])  # image: in front only
        return t0, cols, used, floats[r], flags[r]

    def __getitem__(self, j: int) -> Window:  # type: ignore[override]
        k = self.ks[j]
        _, _, used, fl, bl = self.gather([k - self.ks.start])
        fl, bl = (a.reshape(used.size * self.index.config.length, -1) for a in (fl, bl))
        return self.frames.window(self.index, self.index.entry(k), fl, bl)
