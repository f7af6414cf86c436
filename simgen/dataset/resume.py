"""The dataset folder's bookkeeping: checking ``--out``, resuming, cleaning partial files.

A run writes shards under temporary names and renames them when complete, then the chunk's
record (``records/``, see :mod:`simgen.dataset.manifest`), and reassembles the manifest
atomically after each shard; :func:`verified_chunks` and :func:`clean_partial` turn whatever
a killed run left into a state that ``--resume`` finishes. Both work on a span of chunks: a
``--chunks`` call checks, repairs and deletes only files of its own chunks, so that other
calls can work on the same folder at the same time.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path
from typing import Any

from simgen import __version__
from simgen.config import GeneratorConfig
from simgen.dataset.files import (
    SIM_DIR,
    chunk_of,
    sha256,
    shard_name,
    sim_dir_chunk,
    write_json_atomic,
)
from simgen.dataset.manifest import (
    FORMAT,
    FORMAT_VERSION,
    LOCK,
    MANIFEST,
    RECORDS,
    locked,
    read_manifest,
    read_records,
    record_path,
    versions,
    write_record,
)
from simgen.dataset.schemas import TABLES
from simgen.errors import SimgenError

_OURS = (LOCK, ".write-test")  # what a call that is creating the dataset may have put there


def clear_dataset(out: Path) -> None:
    """Delete the dataset in ``out`` (refusing a folder that holds no OST-Sim manifest)."""
    read_manifest(out)  # refuse to delete anything that is not ours
    for name in (*TABLES, "maps", "windows", RECORDS):  # windows/: the window index files
        shutil.rmtree(out / name, ignore_errors=True)
    (out / MANIFEST).unlink()


def check_out_folder(out: Path) -> bool:
    """Refuse an ``--out`` that cannot be a dataset folder; True if it holds one already."""
    if out.exists() and not out.is_dir():
        raise SimgenError(f"--out {out} is a file, not a folder; choose a folder path")
    if out.is_dir() and any(not p.name.startswith(_OURS) for p in out.iterdir()):
        if not (out / MANIFEST).is_file():
            raise SimgenError(
                f"--out {out} is not empty and holds no OST-Sim dataset; choose an empty or new folder"
            )
        return True
    return False


def make_writable(out: Path) -> None:
    """Create ``out`` and check that files can be written there."""
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / f".write-test-{os.getpid()}"
        probe.write_text("")
        probe.unlink()
    except OSError as exc:
        raise SimgenError(
            f"cannot write to --out {out} ({exc.strerror}); choose a writable folder"
        ) from None


def _check_same_run(out: Path, manifest: dict[str, Any], config: dict[str, Any]) -> None:
    if manifest["config"] != config:
        raise SimgenError(
            f"the dataset in {out} was made with a different config; rerun with its flags, "
            "or use --overwrite or a new --out"
        )
    made_by = manifest.get("versions", {}).get("simgen")
    if made_by != __version__:
        raise SimgenError(
            f"the dataset in {out} was made by simgen {made_by} and this is {__version__}, "
            "whose scenes differ; finish it with that version, or use --overwrite or a new --out"
        )


def prepare_out(
    out: Path,
    cfg: GeneratorConfig,
    map_dir: str,
    resume: bool,
    overwrite: bool,
    chunked: bool = False,
) -> dict[str, Any]:
    """Check ``--out`` and return the manifest to continue from (a fresh one, written, if
    new); ``map_dir`` is the map folder relative to ``out``. A ``chunked`` call (``--chunks``)
    joins a dataset made with the same config without ``--resume``, and refuses
    ``--overwrite``, which would delete the other calls' chunks."""
    config = cfg.to_dict()
    if "," in str(out.absolute()):
        raise SimgenError(
            f"--out {out} has a comma in its path, which SUMO reads as a list of files; "
            "choose a folder path without commas"
        )
    if chunked and overwrite:
        raise SimgenError(
            "--overwrite with --chunks would delete the other calls' chunks; empty --out once "
            "before the calls start, or drop --overwrite"
        )
    if check_out_folder(out):
        if overwrite:
            clear_dataset(out)
        elif not (resume or chunked):
            raise SimgenError(
                f"a dataset already exists in {out}; pass --resume to continue it or --overwrite to replace it"
            )
        else:
            _check_same_run(out, read_manifest(out), config)
    make_writable(out)
    with locked(out):  # another call may have made the dataset since the check above
        if (out / MANIFEST).is_file():
            manifest = read_manifest(out)
            if not (resume or chunked or overwrite):
                raise SimgenError(
                    f"a dataset already exists in {out}; pass --resume to continue it or --overwrite to replace it"
                )
            _check_same_run(out, manifest, config)
            records = read_records(out)
            for rec in manifest["shards"]:  # a dataset made before records existed
                if rec["chunk"] not in records:
                    write_record(out, rec)
            return manifest
        manifest = {
            "format": FORMAT,
            "format_version": FORMAT_VERSION,
            "config": config,
            "seed": cfg.seed,
            "n_scenes": cfg.n,
            "n_chunks": cfg.n_chunks,
            "map_dir": map_dir,
            "versions": versions(),
            "shards": [],
            "complete": False,
        }
        write_json_atomic(out / MANIFEST, manifest)
        return manifest


def verified_chunks(out: Path, span: range) -> set[int]:
    """Chunks of ``span`` whose record exists and whose files match it; the records of the
    others in ``span`` are deleted (their chunks are made again)."""
    good = set()
    for chunk, rec in read_records(out).items():
        if chunk not in span:
            continue
        ok = all(
            (out / f["path"]).is_file() and sha256(out / f["path"]) == f["sha256"]
            for f in rec["files"].values()
        )
        if ok:
            good.add(chunk)
        else:
            record_path(out, chunk).unlink(missing_ok=True)
    return good


def clean_partial(out: Path, keep: set[int], span: range, everything: bool = True) -> None:
    """Remove the temporary files and simulation folders of the chunks in ``span``, and their
    shards and records that no kept record lists; with ``everything`` also files of no chunk
    and every temporary folder of map builds and simulations (only safe when no other call
    works on ``out``)."""
    names = {shard_name(c) for c in keep}
    for folder in (*(out / t for t in TABLES), out / RECORDS):
        if not folder.is_dir():
            continue
        for f in folder.iterdir():
            chunk = chunk_of(f.name)
            if chunk is None:
                gone = everything  # no chunk's: only a call that owns the whole folder knows
            elif chunk not in span:
                gone = everything  # another call's, unless this call owns the whole folder
            elif folder.name == RECORDS:
                gone = f.name.endswith(".tmp") or chunk not in keep  # a half-written copy
            else:
                gone = f.name not in names
            if gone:
                f.unlink()
    for f in out.glob(f"{SIM_DIR}*") if out.is_dir() else ():
        chunk = sim_dir_chunk(f.name)
        if chunk is not None and chunk in span:  # no simulation of this call's is running
            shutil.rmtree(f, ignore_errors=True)
    if everything:
        # build_map's temporary folders live in maps/ (an interrupted map build leaves one),
        # the simulations' in out; so do interrupted manifest writes.
        for f in (*out.glob(".tmp-*"), *(out / "maps").glob(".tmp-*"), *out.glob(".*.tmp")):
            if f.is_dir():
                shutil.rmtree(f, ignore_errors=True)
            else:
                f.unlink(missing_ok=True)
