"""The dataset folder's bookkeeping: checking ``--out``, resuming, cleaning partial files.

A run writes shards under temporary names and renames them when complete, and rewrites the
manifest atomically after each shard; :func:`verified_chunks` and :func:`clean_partial`
turn whatever a killed run left into a state that ``--resume`` finishes.
"""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

from simgen import __version__
from simgen.config import GeneratorConfig
from simgen.dataset.files import sha256, shard_name
from simgen.dataset.manifest import FORMAT, FORMAT_VERSION, MANIFEST, read_manifest, versions
from simgen.dataset.schemas import TABLES
from simgen.errors import SimgenError


def clear_dataset(out: Path) -> None:
    """Delete the dataset in ``out`` (refusing a folder that holds no OST-Sim manifest)."""
    read_manifest(out)  # refuse to delete anything that is not ours
    for name in (*TABLES, "maps", "windows"):  # windows/: the window index files
        shutil.rmtree(out / name, ignore_errors=True)
    (out / MANIFEST).unlink()


def check_out_folder(out: Path) -> bool:
    """Refuse an ``--out`` that cannot be a dataset folder; True if it holds one already."""
    if out.exists() and not out.is_dir():
        raise SimgenError(f"--out {out} is a file, not a folder; choose a folder path")
    if out.is_dir() and any(out.iterdir()):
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
        probe = out / ".write-test"
        probe.write_text("")
        probe.unlink()
    except OSError as exc:
        raise SimgenError(
            f"cannot write to --out {out} ({exc.strerror}); choose a writable folder"
        ) from None


def prepare_out(
    out: Path, cfg: GeneratorConfig, map_dir: str, resume: bool, overwrite: bool
) -> dict[str, Any]:
    """Check ``--out`` and return the manifest to continue from (a fresh one if new);
    ``map_dir`` is the map folder relative to ``out``."""
    config = cfg.to_dict()
    if "," in str(out.absolute()):
        raise SimgenError(
            f"--out {out} has a comma in its path, which SUMO reads as a list of files; "
            "choose a folder path without commas"
        )
    if check_out_folder(out):
        if overwrite:
            clear_dataset(out)
        elif resume:
            manifest = read_manifest(out)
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
            return manifest
        else:
            raise SimgenError(
                f"a dataset already exists in {out}; pass --resume to continue it or --overwrite to replace it"
            )
    make_writable(out)
    return {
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


def verified_chunks(out: Path, manifest: dict[str, Any]) -> set[int]:
    """Chunks whose files exist and match the manifest; drops the rest from it."""
    good = []
    for rec in manifest["shards"]:
        ok = all(
            (out / f["path"]).is_file() and sha256(out / f["path"]) == f["sha256"]
            for f in rec["files"].values()
        )
        if ok:
            good.append(rec)
    manifest["shards"] = good
    return {r["chunk"] for r in good}


def clean_partial(out: Path, keep: set[int]) -> None:
    """Remove temporary files and shards that the manifest does not list."""
    names = {shard_name(c) for c in keep}
    for table in TABLES:
        folder = out / table
        if folder.is_dir():
            for f in folder.iterdir():
                if f.name not in names:
                    f.unlink()
    # build_map's temporary folders live in maps/ (an interrupted map build leaves one).
    for f in (*out.glob(".tmp-*"), *(out / "maps").glob(".tmp-*")):
        shutil.rmtree(f, ignore_errors=True)
