"""The three tables of a dataset and the conversion between a scene and their rows.

``SCHEMAS`` is the on-disk contract (column names and Arrow types) that other tools read.
:func:`scene_columns` turns a :class:`~simgen.scene.Scene` into the columns of its rows,
:func:`columns_table` makes one Arrow table of the columns of several scenes, and
:func:`scene_from_rows` rebuilds a scene from its rows.
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np
import pyarrow as pa

from simgen import grid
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
    """Rebuild a :class:`Scene` from its rows; ``near``, ``far`` and ``max_occlusion`` are
    the dataset's camera thresholds (the manifest's config), ``map_dir`` its map folder."""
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
        near=near,
        far=far,
        max_occlusion=max_occlusion,
        map_dir=map_dir,
    )
