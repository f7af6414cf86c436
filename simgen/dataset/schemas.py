"""The three tables of a dataset and the conversion between a scene and their rows.

``SCHEMAS`` is the on-disk contract (column names and Arrow types) that other tools read.
:func:`scene_columns` turns a :class:`~simgen.scene.Scene` into the columns of its rows,
:func:`columns_table` makes one Arrow table of the columns of several scenes; back the other way,
:func:`table_columns` decodes a table to numpy columns, :class:`RowGrid` places a scene's rows on
its ``(T, N)`` grids and :func:`scene_from_columns` rebuilds the scene.
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from simgen.dataset.files import arrow_array
from simgen.errors import SimgenError
from simgen.scene import Scene

TABLES = ("scenes", "frames", "tracks")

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
class Strings:
    """A string column as a dictionary and int32 codes into it (no per-row Python strings)."""

    def __init__(self, values: list[str] | np.ndarray, codes: np.ndarray):
        self.values, self.codes = values, codes  # (V,) strings, (R,) int codes into them

    def __getitem__(self, rows: slice | np.ndarray) -> Strings:
        """The same strings for a subset of the rows."""
        return Strings(self.values, self.codes[rows])

    @staticmethod
    def concat(parts: list[Strings]) -> pa.Array:
        """The parts' strings, row by row, as one Arrow string array (not dictionary-encoded)."""
        offsets = np.cumsum([0] + [len(p.values) for p in parts[:-1]])
        codes = np.concatenate([p.codes + o for p, o in zip(parts, offsets, strict=True)])
        values = arrow_array([v for p in parts for v in p.values], pa.string())
        indices = arrow_array(codes.astype(np.int32, copy=False), pa.int32())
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
    for name, arr in sc.frame_extras.items():  # extra cameras' matrices (simgen.rig)
        if name in frames:
            raise SimgenError(f"frame extra {name!r} clashes with a contract column; rename it")
        frames[name] = np.asarray(arr).reshape(T, -1)
    if sc.cameras:  # only scenes with extra cameras have the column
        scenes["cameras"] = [json.dumps(sc.cameras, sort_keys=True)]

    flat = np.flatnonzero(sc.present)
    t, i = np.divmod(flat, sc.n_agents)

    def rows(a: np.ndarray, *k: int) -> np.ndarray:
        """Grid ``a`` (T, N) (or its trailing element ``k`` of (T, N, K)) at the present
        rows, as one contiguous column (taken from the strided view: no (R, K) copy)."""
        return (a[..., k[0]] if k else a).reshape(-1).take(flat)

    codes = i.astype(np.int32)
    tracks: dict[str, Any] = {
        "scene_id": np.full(len(t), sc.scene_id, dtype=np.int64),
        "frame": t.astype(np.int32),
        "agent_id": Strings([str(v) for v in sc.agent_id], codes),
        "agent_type": Strings([str(v) for v in sc.agent_type], codes),
        "length": sc.size[:, 0].take(i),
        "width": sc.size[:, 1].take(i),
        "height": sc.size[:, 2].take(i),
        "x": rows(sc.pos, 0),
        "y": rows(sc.pos, 1),
        "z": rows(sc.pos, 2),
        "heading": rows(sc.heading),
        "gps_x": rows(sc.gps, 0),
        "gps_y": rows(sc.gps, 1),
        "gps_valid": rows(sc.gps_valid),
        "lat": rows(sc.latlon, 0),
        "lon": rows(sc.latlon, 1),
        "u": rows(sc.center2d, 0),
        "v": rows(sc.center2d, 1),
        "x1": rows(sc.box2d, 0),
        "y1": rows(sc.box2d, 1),
        "x2": rows(sc.box2d, 2),
        "y2": rows(sc.box2d, 3),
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
    """One Arrow table of table ``name`` from the :func:`scene_columns` of several scenes.

    Each column is chunked, one chunk a scene, with the scenes' own arrays wrapped as they
    are (numbers without a copy): no shard-sized array is made, so a shard costs no fresh
    memory beyond its scenes' columns. The values are those of the concatenation.
    """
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
        first = parts[0][extra]
        if isinstance(first, list):  # a scenes-table extra: JSON text
            kind = pa.string()
        elif np.ndim(first) == 2:  # a frames-table extra of k floats a row
            kind = pa.list_(pa.from_numpy_dtype(np.asarray(first).dtype), np.shape(first)[1])
        else:
            kind = pa.from_numpy_dtype(np.asarray(first).dtype)
        schema = schema.append(pa.field(extra, kind))
    cols: list[pa.ChunkedArray] = []
    for field in schema:
        chunks = [_chunk(p[field.name], field.type) for p in parts]
        cols.append(pa.chunked_array([c for c in chunks if len(c)], type=field.type))
    return pa.Table.from_arrays(cols, schema=schema)


def _chunk(values: Any, kind: pa.DataType) -> pa.Array:
    """One scene's column (numpy array, list or :class:`Strings`) as an Arrow array."""
    if isinstance(values, Strings):
        return Strings.concat([values])
    if pa.types.is_fixed_size_list(kind):  # (rows, k) numbers, or a list of k-lists
        flat = np.asarray(values).reshape(-1)
        return pa.FixedSizeListArray.from_arrays(arrow_array(flat, kind.value_type), kind.list_size)
    return arrow_array(values, kind)  # numbers, or the scenes table's list of values


class RowGrid:
    """Where one scene's rows lie on its dense ``(T, N)`` grids: row ``r`` is frame ``t[r]``
    of agent column ``i[r]``; agent columns are the sorted distinct agent keys of the rows.

    The one conversion from present rows to grids, used by the reader, the window cut and
    renoise alike.
    """

    def __init__(self, frame: np.ndarray, agent: np.ndarray, n_frames: int):
        """``frame`` (R,) frame of each row, ``agent`` (R,) any sortable agent key."""
        self.keys, inv = np.unique(agent, return_inverse=True)  # (N,) sorted agent keys
        self.t = np.asarray(frame, dtype=np.int64)  # (R,)
        self.i = inv.reshape(-1).astype(np.int64)  # (R,)
        self.shape = (int(n_frames), len(self.keys))
        self.flat = self.t * self.shape[1] + self.i  # (R,) flat grid index
        first = np.zeros(len(self.keys), dtype=np.int64)
        first[self.i[::-1]] = np.arange(len(self.i))[::-1]
        self.first = first  # (N,) each agent's first row

    def grid(self, values: np.ndarray, fill: Any, dtype: Any = None) -> np.ndarray:
        """A ``(T, N, ...)`` grid of ``fill`` holding ``values`` (R, ...) at the rows' cells."""
        values = np.asarray(values)
        T, N = self.shape
        out = np.full((T * N,) + values.shape[1:], fill, dtype=dtype or values.dtype)
        out[self.flat] = values
        return out.reshape((T, N) + values.shape[1:])

    def present(self) -> np.ndarray:
        """(T, N) bool: where an agent has a row."""
        return self.grid(np.ones(len(self.t), dtype=bool), False)


def decode_strings(col: pa.ChunkedArray | pa.Array) -> Strings:
    """A string column as :class:`Strings` whose values are sorted, so that the codes order
    as the strings do (``np.unique`` on the codes gives the strings' sorted order)."""
    if isinstance(col, pa.ChunkedArray):
        if pa.types.is_dictionary(col.type):
            col = col.unify_dictionaries()
        col = col.combine_chunks()
    if not pa.types.is_dictionary(col.type):
        col = pc.dictionary_encode(col)
    values = col.dictionary.to_numpy(zero_copy_only=False).astype(object)
    order = np.argsort(values, kind="stable")
    rank = np.empty(len(order), dtype=np.int32)
    rank[order] = np.arange(len(order), dtype=np.int32)
    return Strings(values[order], rank[col.indices.to_numpy(zero_copy_only=False)])


def table_columns(table: pa.Table) -> dict[str, Any]:
    """A table's columns as numpy: fixed-size lists as (R, k) arrays, strings as
    :class:`Strings`, the rest as (R,) arrays."""
    out: dict[str, Any] = {}
    for field, col in zip(table.schema, table.columns, strict=True):
        if pa.types.is_string(field.type) or pa.types.is_dictionary(field.type):
            out[field.name] = decode_strings(col)
        elif pa.types.is_fixed_size_list(field.type):
            flat = pc.list_flatten(col).to_numpy()
            out[field.name] = flat.reshape(-1, field.type.list_size)
        else:
            out[field.name] = col.to_numpy()
    return out


EGO_POSE = ("ego_x", "ego_y", "ego_z", "ego_yaw", "ego_pitch", "ego_roll")


def scene_from_columns(
    scene_row: dict[str, Any],
    frames: dict[str, Any],
    tracks: dict[str, Any],
    *,
    near: float,
    far: float,
    max_occlusion: float,
    map_dir: str | None = None,
) -> Scene:
    """Rebuild a :class:`Scene` from one scene's columns (:func:`table_columns` of its rows,
    or slices of a shard's); ``near``, ``far`` and ``max_occlusion`` are the dataset's camera
    thresholds (the manifest's config), ``map_dir`` its map folder. Every array is new."""
    T = int(scene_row["n_frames"])
    order = np.argsort(frames["frame"])
    ext = frames["extrinsic"].reshape(-1, 3, 4)[order]
    P = frames["P"].reshape(-1, 3, 4)[order]
    ego_pose = np.stack([frames[k][order] for k in EGO_POSE], axis=1)
    ids, kinds = tracks["agent_id"], tracks["agent_type"]
    rows = RowGrid(tracks["frame"], ids.codes, T)
    first = rows.first
    tr = {c: v for c, v in tracks.items() if c not in ("agent_id", "agent_type")}
    grid, nan = rows.grid, np.nan

    def stack(*names: str) -> np.ndarray:
        return np.stack([tr[c] for c in names], axis=1)

    frame_extras = {
        c: np.asarray(v)[order] for c, v in frames.items() if c not in SCHEMAS["frames"].names
    }
    cameras = scene_row.get("cameras")
    extras = {}
    for c, v in tr.items():
        if c not in SCHEMAS["tracks"].names:
            v = v.values[v.codes] if isinstance(v, Strings) else v
            extras[c] = grid(v, nan if v.dtype.kind == "f" else 0, v.dtype)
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
        time=frames["time"][order],
        ego_pose=ego_pose,
        extrinsic=ext,
        P=P,
        agent_id=ids.values[rows.keys].astype(object),
        agent_type=kinds.values[kinds.codes[first]].astype(object),
        size=np.stack([tr["length"][first], tr["width"][first], tr["height"][first]], axis=1),
        pos=grid(stack("x", "y", "z"), nan, np.float64),
        heading=grid(tr["heading"], nan, np.float64),
        present=rows.present(),
        gps=grid(stack("gps_x", "gps_y"), nan, np.float64),
        gps_valid=grid(tr["gps_valid"], False, bool),
        latlon=grid(stack("lat", "lon"), nan, np.float64),
        box2d=grid(stack("x1", "y1", "x2", "y2"), nan, np.float64),
        center2d=grid(stack("u", "v"), nan, np.float64),
        depth=grid(tr["depth"], nan, np.float64),
        in_front=grid(tr["in_front"], False, bool),
        in_fov=grid(tr["in_fov"], False, bool),
        occlusion=grid(tr["occlusion"].astype(np.float64), nan, np.float64),
        visible=grid(tr["visible"], False, bool),
        extras=extras,
        near=near,
        far=far,
        max_occlusion=max_occlusion,
        map_dir=map_dir,
        frame_extras=frame_extras,
        cameras=json.loads(cameras) if cameras else {},
    )


def scene_from_rows(
    scene_row: dict[str, Any],
    frames: pa.Table,
    tracks: pa.Table,
    *,
    near: float,
    far: float,
    max_occlusion: float,
    map_dir: str | None = None,
) -> Scene:
    """:func:`scene_from_columns` of one scene's rows given as Arrow tables."""
    return scene_from_columns(
        scene_row,
        table_columns(frames),
        table_columns(tracks),
        near=near,
        far=far,
        max_occlusion=max_occlusion,
        map_dir=map_dir,
    )
