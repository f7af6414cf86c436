"""Are two datasets the same? Their configs, and every shard's SHA-256, chunk by chunk.

Used by ``bench/same_dataset.py`` (one version of simgen against another) and by the tests
that check that ``--workers``, ``--ray`` and ``--chunks`` runs give one dataset.
"""

from __future__ import annotations

import json
from pathlib import Path

from simgen.dataset.manifest import MANIFEST


def shard_sums(root: Path) -> dict[str, dict[int, str]]:
    """SHA-256 of each shard of dataset ``root``, by table and chunk, from its manifest."""
    manifest = json.loads((Path(root) / MANIFEST).read_text())
    sums: dict[str, dict[int, str]] = {}
    for rec in manifest["shards"]:
        for table, f in rec["files"].items():
            sums.setdefault(table, {})[rec["chunk"]] = f["sha256"]
    return sums


def compare_datasets(a: Path, b: Path) -> tuple[bool, list[str]]:
    """Whether datasets ``a`` and ``b`` are byte for byte the same (config, completeness,
    each chunk's scene ids and shard checksums), with one line a table saying how they differ."""
    ma = json.loads((Path(a) / MANIFEST).read_text())
    mb = json.loads((Path(b) / MANIFEST).read_text())
    same = ma["config"] == mb["config"]
    lines = [f"config     {'same' if same else 'DIFFERS'}"]
    if ma.get("complete") != mb.get("complete"):
        same = False
        lines.append(f"complete   {ma.get('complete')} vs {mb.get('complete')}")
    ids_a = {r["chunk"]: r["scene_ids"] for r in ma["shards"]}
    ids_b = {r["chunk"]: r["scene_ids"] for r in mb["shards"]}
    if ids_a != ids_b:
        same = False
        lines.append("scene ids  DIFFER")
    sa, sb = shard_sums(a), shard_sums(b)
    for table in sorted(set(sa) | set(sb)):
        x, y = sa.get(table, {}), sb.get(table, {})
        differ = sorted(c for c in set(x) | set(y) if x.get(c) != y.get(c))
        lines.append(f"{table:<10} {len(x)} vs {len(y)} shards, {len(differ)} differ")
        same &= not differ
    lines.append("IDENTICAL" if same else "DIFFERENT")
    return same, lines
