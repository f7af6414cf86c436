"""A scene's rows as numpy views (:class:`SceneRows`) and a shard decoded to numpy columns
with each scene's row ranges (:class:`Shard`): what :class:`~simgen.dataset.reader.Dataset`
caches."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pyarrow as pa

from simgen.dataset.schemas import RowGrid, Strings, table_columns


@dataclass
class SceneRows:
    """One scene's rows as read-only numpy views into a cached shard (copy before changing).

    ``frames`` (T rows, frame order) and ``tracks`` (R rows, frame-major) hold the tables'
    columns (:func:`~simgen.dataset.schemas.table_columns`); ``grid`` places the track rows
    on the scene's ``(T, N)`` grids, its agent columns being ``agent_id``'s sorted order as in
    :class:`Scene`.
    """

    meta: dict[str, Any]  # the scene's row of the scenes table
    frames: dict[str, Any]
    tracks: dict[str, Any]
    grid: RowGrid
    _stacks: dict[tuple[str, ...], np.ndarray] = field(default_factory=dict)
    # told the bytes of each stacked copy made (the cache holding the scene keeps its total)
    _grow: Callable[[int], None] | None = field(default=None, repr=False, compare=False)
    _col_bytes: int | None = field(default=None, repr=False, compare=False)

    def stacked(self, names: tuple[str, ...]) -> np.ndarray:
        """(R, k) track columns ``names`` side by side (one gather serves them all); kept."""
        if names not in self._stacks:
            self._stacks[names] = a = np.stack([self.tracks[c] for c in names], axis=1)
            if self._grow is not None:
                self._grow(a.nbytes)
        return self._stacks[names]

    @property
    def extra_bytes(self) -> int:
        """Bytes of the stacked copies this scene keeps."""
        return sum(a.nbytes for a in self._stacks.values())

    @property
    def nbytes(self) -> int:
        """Bytes of the scene's own columns and stacked copies (for a scene read alone)."""
        if self._col_bytes is None:  # the columns never change: counted once
            cols = [*self.frames.values(), *self.tracks.values()]
            self._col_bytes = sum(nbytes_of(v) for v in cols)
        return self._col_bytes + self.extra_bytes

    @property
    def agent_id(self) -> np.ndarray:
        """(N,) agent ids in agent-column order."""
        ids = self.tracks["agent_id"]
        return ids.values[self.grid.keys]

    @property
    def agent_type(self) -> np.ndarray:
        """(N,) agent types in agent-column order."""
        kinds = self.tracks["agent_type"]
        return kinds.values[kinds.codes[self.grid.first]]


class Shard:
    """One shard decoded to numpy columns, with each scene's row ranges."""

    def __init__(self, tables: dict[str, pa.Table]):
        self.cols = {name: table_columns(t) for name, t in tables.items()}
        self.meta = {r["scene_id"]: r for r in tables["scenes"].to_pylist()}
        self.ranges: dict[str, dict[int, tuple[int, int]]] = {}
        for name in ("frames", "tracks"):
            cols = self.cols[name]
            sid, frame = cols["scene_id"], cols["frame"]
            d_sid, d_frame = np.diff(sid), np.diff(frame)
            if not np.all((d_sid > 0) | ((d_sid == 0) & (d_frame >= 0))):
                # Not written by simgen (its rows come in scene then frame order): sort once.
                order = np.lexsort((cols["frame"], sid))
                self.cols[name] = cols = {c: v[order] for c, v in cols.items()}
                sid = cols["scene_id"]
            ids, lo = np.unique(sid, return_index=True)
            hi = np.append(lo[1:], len(sid))
            self.ranges[name] = {
                int(s): (int(a), int(b)) for s, a, b in zip(ids, lo, hi, strict=True)
            }
        self._rows: dict[int, SceneRows] = {}
        self._nbytes = sum(nbytes_of(v) for cols in self.cols.values() for v in cols.values())
        self._grow: Callable[[int], None] | None = None  # as SceneRows._grow

    def _grew(self, n: int) -> None:
        self._nbytes += n
        if self._grow is not None:
            self._grow(n)

    def rows(self, scene_id: int) -> SceneRows:
        if scene_id not in self._rows:
            f0, f1 = self.ranges["frames"].get(scene_id, (0, 0))
            t0, t1 = self.ranges["tracks"].get(scene_id, (0, 0))
            frames = {c: v[f0:f1] for c, v in self.cols["frames"].items()}
            tracks = {c: v[t0:t1] for c, v in self.cols["tracks"].items()}
            meta = self.meta[scene_id]
            grid = RowGrid(tracks["frame"], tracks["agent_id"].codes, meta["n_frames"])
            self._rows[scene_id] = SceneRows(meta, frames, tracks, grid, _grow=self._grew)
        return self._rows[scene_id]

    @property
    def nbytes(self) -> int:
        """Bytes of the shard's columns and its scenes' stacked copies."""
        return self._nbytes


def nbytes_of(v: Any) -> int:
    if isinstance(v, Strings):
        return v.codes.nbytes + sum(len(s) + 50 for s in v.values)  # ~ a Python str's size
    return v.nbytes


def side_by_side(
    tracks: dict[str, Any],
    floats: tuple[str, ...],
    flags: tuple[str, ...],
    r: np.ndarray,
    n_rows: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The track rows ``r`` (any shape; ``n_rows`` for none) uses, side by side in row order
    with a row of nothing after them, and ``r`` as places in them: ``floats`` (k + 1,
    len(floats)) float64 (NaN last), ``present`` then ``flags`` (k + 1, 1 + len(flags)) bool
    (False last) and the places (``r``'s shape). Only the rows used are copied."""
    need = np.zeros(n_rows + 1, dtype=bool)
    need[r] = True
    rows = np.flatnonzero(need[:n_rows])
    at = np.empty(n_rows + 1, dtype=np.intp)  # a used row's place (the others never read)
    at[rows], at[n_rows] = np.arange(len(rows)), len(rows)
    fl = np.full((len(rows) + 1, len(floats)), np.nan)
    bl = np.zeros((len(rows) + 1, 1 + len(flags)), dtype=bool)
    bl[:-1, 0] = True
    for c, name in enumerate(floats):
        fl[:-1, c] = tracks[name][rows]
    for c, name in enumerate(flags):
        bl[:-1, 1 + c] = tracks[name][rows]
    return fl, bl, at[r]
