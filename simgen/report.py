"""What a run made: per-chunk statistics, their totals and the end-of-run summary.

The figure of merit is **usable windows** (:mod:`simgen.windows`): a chunk counts, for each
protocol, its scenes with at least one usable window and its usable windows (at the
window config's stride), and the clips it dropped by reason. The manifest keeps each
chunk's figures with its shard and the totals under ``usable`` once the run is complete.
"""

from __future__ import annotations

from collections import Counter
from pathlib import Path
from typing import Any

from simgen.scene import Scene
from simgen.windows import PROTOCOLS, WindowConfig, classify_scene


def chunk_stats(scenes: list[Scene], skipped: Counter, windows: WindowConfig) -> dict[str, Any]:
    """One chunk's figures: agents by type, rows, visible rows, usable scenes and windows by
    protocol, and the clips dropped by reason."""
    agents: Counter = Counter()
    rows = visible = 0
    usable = {p: {"scenes": 0, "windows": 0} for p in PROTOCOLS}
    for sc in scenes:
        agents.update(sc.agent_type.tolist())
        rows += int(sc.present.sum())
        visible += int(sc.visible.sum())
        classes = classify_scene(sc, windows)
        for p in PROTOCOLS:
            k = int(classes.usable(p, windows).sum())
            usable[p]["scenes"] += int(k > 0)
            usable[p]["windows"] += k
    return {
        "agents": dict(agents),
        "rows": rows,
        "visible": visible,
        "usable": usable,
        "skipped": {k: v for k, v in sorted(skipped.items()) if v},
    }


def totals(manifest: dict[str, Any]) -> dict[str, Any]:
    """The chunks' figures added up over the manifest's shards."""
    agents: Counter = Counter()
    skipped: Counter = Counter()
    rows = visible = 0
    usable = {p: {"scenes": 0, "windows": 0} for p in PROTOCOLS}
    for rec in manifest["shards"]:
        st = rec["stats"]
        agents.update(st["agents"])
        skipped.update(st.get("skipped", {}))
        rows += st["rows"]
        visible += st["visible"]
        for p in PROTOCOLS:
            for k in ("scenes", "windows"):
                usable[p][k] += st["usable"][p][k]
    n = sum(len(r["scene_ids"]) for r in manifest["shards"])
    return {
        "scenes": n,
        "agents": dict(agents),
        "rows": rows,
        "visible": visible,
        "usable": usable,
        "skipped": dict(skipped),
    }


def summary(manifest: dict[str, Any], elapsed: float, out: Path) -> str:
    """The lines the generator prints at the end of a run."""
    t = totals(manifest)
    n, agents, u = t["scenes"], t["agents"], t["usable"]
    ins = t["visible"] / t["rows"] if t["rows"] else 0.0
    by_type = ", ".join(f"{k} {v}" for k, v in sorted(agents.items()))
    cfg = manifest["config"]
    w = cfg.get("windows", {})
    span = f"{w.get('t_obs', '?')} + {w.get('t_pred', '?')} frames, stride {w.get('stride', '?')}"
    lines = [
        f"dataset   {out}",
        f"scenes    {n} ({cfg['frames']} frames at {cfg['fps']:g} Hz)",
        f"agents    {sum(agents.values())} ({by_type})",
        f"in-sight  {ins:.1%} of agent-frames, out-of-sight {1 - ins:.1%}",
        f"usable    {u['natural']['scenes']} of {n} scenes under natural, "
        f"{u['masked']['scenes']} under masked ({span})",
        f"windows   {u['natural']['windows']} natural, {u['masked']['windows']} masked "
        f"({u['natural']['windows'] / max(elapsed, 1e-9):.1f} natural windows/s)",
    ]
    if t["skipped"]:
        dropped = ", ".join(f"{v} {k}" for k, v in sorted(t["skipped"].items()))
        lines.append(f"dropped   {dropped}")
    lines.append(f"elapsed   {elapsed:.1f} s ({n / max(elapsed, 1e-9):.1f} scenes/s)")
    return "\n".join(lines)
