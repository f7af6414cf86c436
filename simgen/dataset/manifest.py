"""The dataset's ``manifest.json``: format, config, seeds, versions and the shard list.

Each finished chunk also leaves a record, ``records/chunk-00012.json`` (the manifest's entry
for that shard: chunk, scene ids, files with rows and SHA-256, stats), written atomically by
whoever wrote the shard, after the shard. The manifest's shard list is assembled from the
records (:func:`update_manifest`) under a lock on ``.lock``, so that several processes
(``--chunks`` calls into one folder, at once) can finish chunks of one dataset: the last to
write sees every record written before it, and ``complete`` turns true with the last chunk.
"""

from __future__ import annotations

import json
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from simgen import __version__
from simgen.dataset.files import write_json_atomic
from simgen.errors import SimgenError

FORMAT = "ost-sim"
FORMAT_VERSION = 1
MANIFEST = "manifest.json"
RECORDS = "records"  # one JSON record per finished chunk
LOCK = ".lock"  # flock'ed while the manifest is created or assembled (never written)


def versions() -> dict[str, str]:
    """Versions of simgen, Python and the packages that decide a dataset's content."""
    from importlib.metadata import PackageNotFoundError, version

    out = {"simgen": __version__, "python": sys.version.split()[0]}
    for pkg in ("numpy", "pyarrow", "eclipse-sumo", "libsumo", "shapely", "pyproj", "highway-env"):
        try:
            out[pkg] = version(pkg)
        except PackageNotFoundError:
            pass
    return out


def read_manifest(root: Path) -> dict[str, Any]:
    """The manifest of dataset ``root``, checked for format and version."""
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
    if not isinstance(manifest, dict) or manifest.get("format") != FORMAT:
        raise SimgenError(
            f"{path} is not an OST-Sim manifest; point at a folder made by simgen.generate"
        )
    if manifest.get("format_version") != FORMAT_VERSION:
        raise SimgenError(
            f"{root} has format version {manifest.get('format_version')}, this simgen reads {FORMAT_VERSION}; "
            "regenerate it with this version"
        )
    return manifest


def record_path(root: Path, chunk: int) -> Path:
    """Where chunk ``chunk``'s record lives in dataset ``root``."""
    return Path(root) / RECORDS / f"chunk-{chunk:05d}.json"


def write_record(root: Path, record: dict[str, Any]) -> None:
    """Write a finished chunk's record (after its shard files are in place), atomically."""
    path = record_path(root, record["chunk"])
    path.parent.mkdir(parents=True, exist_ok=True)
    write_json_atomic(path, record)


def read_records(root: Path, cache: dict[str, Any] | None = None) -> dict[int, dict[str, Any]]:
    """Every chunk record in dataset ``root`` by chunk. ``cache`` (a dict the caller keeps)
    saves re-reading records unchanged since the last call; an unreadable one is skipped
    (its chunk counts as not done)."""
    cache = {} if cache is None else cache
    out: dict[int, dict[str, Any]] = {}
    folder = Path(root) / RECORDS
    if not folder.is_dir():
        return out
    for path in sorted(folder.glob("chunk-*.json")):
        try:
            st = path.stat()
            key = (st.st_ino, st.st_mtime_ns, st.st_size)
            hit = cache.get(path.name)
            if hit is None or hit[0] != key:
                cache[path.name] = hit = (key, json.loads(path.read_text()))
        except (OSError, json.JSONDecodeError, UnicodeDecodeError):
            continue
        out[int(hit[1]["chunk"])] = hit[1]
    return out


@contextmanager
def locked(root: Path) -> Iterator[None]:
    """Hold an exclusive lock on dataset ``root`` (``flock`` on its ``.lock`` file; a no-op
    where the file system has no locks)."""
    try:
        import fcntl
    except ImportError:  # not POSIX: no concurrent calls there
        yield
        return
    with open(Path(root) / LOCK, "a") as f:
        try:
            fcntl.flock(f, fcntl.LOCK_EX)
        except OSError:
            pass  # a file system without locks: concurrent --chunks calls are not safe there
        try:
            yield
        finally:
            try:
                fcntl.flock(f, fcntl.LOCK_UN)
            except OSError:
                pass


def update_manifest(
    root: Path,
    header: dict[str, Any],
    finish: Callable[[dict[str, Any]], None] | None = None,
    cache: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Assemble ``manifest.json`` from ``header`` (every field but the shard list) and the
    records now in ``root``, write it atomically and return it. ``complete`` is true when
    every chunk of ``header["n_chunks"]`` has its record; ``finish(manifest)`` then adds
    the whole dataset's figures."""
    with locked(root):
        records = read_records(root, cache)
        manifest = {k: v for k, v in header.items() if k not in ("shards", "complete", "usable")}
        manifest["shards"] = [records[c] for c in sorted(records)]
        manifest["complete"] = set(records) >= set(range(header["n_chunks"]))
        if manifest["complete"] and finish is not None:
            finish(manifest)
        write_json_atomic(Path(root) / MANIFEST, manifest)
    return manifest
