"""The dataset's ``manifest.json``: format, config, seeds, versions and the shard list."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

from simgen import __version__
from simgen.errors import SimgenError

FORMAT = "ost-sim"
FORMAT_VERSION = 1
MANIFEST = "manifest.json"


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
