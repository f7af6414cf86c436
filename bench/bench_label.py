"""Per-scene CPU ms of labelling (``simgen.build.build_scene``) and writing (``write_shard``).

Records one chunk's clips once (the simulator's frame batches and camera poses, before any
labelling), then labels them and writes their shard again and again, in this process alone,
and prints the first and the fastest repeat's ms a scene, phase by phase (the first pass
also pays for touching fresh memory, as a generator process does)::

    python bench/bench_label.py                       # the working tree
    python bench/bench_label.py --ref HEAD            # HEAD's simgen beside the working tree
    python bench/bench_label.py --repeats 5 -- --preset jrdb --scenes-per-sim 40

The recorded clips (``--inputs``, a pickle) are what both trees label, so the figures differ
by the labelling and writing code only; the shards' SHA-256 are compared too. CPU time
(``time.process_time``) of this process; run it alone (OMP_NUM_THREADS=1 is set).
"""

from __future__ import annotations

import argparse
import json
import os
import pickle
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_FLAGS = ["--scenes-per-sim", "100", "--egos-per-sim", "4"]
# (module, function): the phases timed inside build_scene and write_shard, as the calls the
# two modules make (a phase that a tree does not call reads 0).
PHASES = {
    "build": [
        ("stack_frames", "stack_frames"),
        ("cam.project_box_rows", "project"),
        ("occlusion", "occlusion"),
        ("draw_noise", "noise"),
        ("to_latlon", "latlon"),
    ],
    "writer": [
        ("scene_columns", "columns"),
        ("columns_table", "tables"),
        ("write_parquet", "parquet"),
        ("sha256", "sha256"),
    ],
}


def capture(flags: list[str], path: Path) -> None:
    """Simulate chunk 0 under ``flags`` and pickle what ``build_scene`` is given each clip."""
    sys.path.insert(0, str(ROOT))
    import simgen.chunk as chunk
    from simgen.generate import config_from_args, parse_args
    from simgen.maps import open_map
    from simgen.produce import make_map

    cfg = config_from_args(parse_args([*flags, "--out", str(path.parent)]))
    map_dir = make_map(cfg, path.parent / "data")
    info, buildings = open_map(map_dir)
    clips: list[dict] = []
    real = chunk.build_scene

    def record(sid, seed, batch, info_of, pose, cfg_, map_info, blds, noise_seed, desc):
        used = {batch.ids[c] for c in set(batch.agent.tolist())}
        infos = {i: info_of(i) for i in used}
        clips.append(dict(sid=sid, seed=seed, batch=batch, infos=infos, pose=pose, ns=noise_seed))
        return real(sid, seed, batch, info_of, pose, cfg_, map_info, blds, noise_seed, desc)

    chunk.build_scene = record
    chunk.run_chunk(cfg, 0, map_dir, info, buildings, work_dir=path.parent)
    with open(path, "wb") as f:
        pickle.dump({"cfg": cfg.to_dict(), "map_dir": str(map_dir), "clips": clips}, f)


def measure(inputs: Path, repeats: int) -> dict:
    """Label and write the recorded clips ``repeats`` times; the fastest repeat's ms a scene."""
    import simgen.build as build
    import simgen.dataset.writer as writer
    from simgen.config import GeneratorConfig
    from simgen.dataset.files import sha256
    from simgen.maps import open_map

    with open(inputs, "rb") as f:
        data = pickle.load(f)
    cfg = GeneratorConfig.from_dict(data["cfg"])
    info, buildings = open_map(Path(data["map_dir"]))
    desc = cfg.noise.resolved()
    spent: dict[str, float] = {}

    def timed(module, dotted: str, label: str) -> None:
        owner = module
        *path, name = dotted.split(".")
        for p in path:
            owner = getattr(owner, p)
        if not hasattr(owner, name):
            return
        inner = getattr(owner, name)

        def wrapper(*args, **kwargs):
            t0 = time.process_time()
            try:
                return inner(*args, **kwargs)
            finally:
                spent[label] = spent.get(label, 0.0) + time.process_time() - t0

        setattr(owner, name, wrapper)

    for module, key in ((build, "build"), (writer, "writer")):
        for dotted, label in PHASES[key]:
            timed(module, dotted, label)
    first: dict[str, float] = {}
    best: dict[str, float] = {}
    clips = data["clips"]
    with tempfile.TemporaryDirectory(prefix="bench-label-") as tmp:
        for _ in range(repeats):
            spent.clear()
            t0 = time.process_time()
            scenes = [
                build.build_scene(
                    c["sid"],
                    c["seed"],
                    c["batch"],
                    c["infos"].__getitem__,
                    c["pose"],
                    cfg,
                    info,
                    buildings,
                    c["ns"],
                    desc,
                )  # fmt: skip
                for c in clips
            ]
            t1 = time.process_time()
            scenes.sort(key=lambda sc: sc.scene_id)
            record = writer.write_shard(Path(tmp), 0, scenes)
            t2 = time.process_time()
            now = {"label": t1 - t0, "write": t2 - t1, **spent}
            first = first or now
            best = {k: min(v, best.get(k, v)) for k, v in now.items()}
        shas = {name: sha256(Path(tmp) / f["path"]) for name, f in record["files"].items()}
    n = len(clips)
    rows = sum(int(sc.present.sum()) for sc in scenes)
    ms = {k: 1e3 * v / n for k, v in best.items()}
    return {"scenes": n, "rows": rows, "ms": ms, "first": {k: 1e3 * v / n for k, v in first.items()},
            "sha": shas}  # fmt: skip


def run_tree(tree: Path, inputs: Path, repeats: int) -> dict:
    env = {**os.environ, "PYTHONPATH": str(tree), "OMP_NUM_THREADS": "1", "PYTHONHASHSEED": "0"}
    cmd = [sys.executable, __file__, "--inputs", str(inputs), "--repeats", str(repeats)]
    out = subprocess.run([*cmd, "--json"], env=env, cwd=tree, check=True, capture_output=True)
    return json.loads(out.stdout.decode().splitlines()[-1])


def show(name: str, r: dict) -> None:
    for kind, ms in (("first", r["first"]), ("fastest", r["ms"])):
        parts = " ".join(f"{k} {v:.2f}" for k, v in ms.items() if k not in ("label", "write"))
        print(
            f"{name:>12} {kind:>7}: label {ms['label']:6.2f}  write {ms['write']:6.2f} ms a scene"
            f"  ({parts})",
            flush=True,
        )


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--ref", help="a git commit whose simgen is timed beside the working tree")
    p.add_argument("--repeats", type=int, default=3, help="label-and-write passes (fastest kept)")
    p.add_argument("--inputs", type=Path, help="the recorded clips (made if missing)")
    p.add_argument("--json", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("flags", nargs="*", help=f"generator flags after -- (default: {DEFAULT_FLAGS})")
    a = p.parse_args()
    if a.json:  # a child: time the simgen on PYTHONPATH
        print(json.dumps(measure(a.inputs, a.repeats)))
        return 0
    flags = a.flags or DEFAULT_FLAGS
    with tempfile.TemporaryDirectory(prefix="bench-label-") as tmp:
        inputs = a.inputs or Path(tmp) / "clips.pkl"
        if not inputs.exists():
            inputs.parent.mkdir(parents=True, exist_ok=True)
            capture(flags, inputs)
        trees = [("working tree", ROOT)]
        if a.ref:
            ref = Path(tmp) / "ref"
            subprocess.run(["git", "worktree", "add", "--detach", str(ref), a.ref], cwd=ROOT,
                           check=True, capture_output=True)  # fmt: skip
            trees.insert(0, (a.ref, ref))
        try:
            print(
                f"config: {' '.join(flags)}; per-scene CPU ms, the first and the fastest of {a.repeats} passes"
            )
            results = {}
            for name, tree in trees:
                results[name] = r = run_tree(tree, inputs, a.repeats)
                show(name, r)
            first = next(iter(results.values()))
            print(f"{first['scenes']} scenes, {first['rows']} track rows")
            if a.ref:
                same = len({json.dumps(r["sha"], sort_keys=True) for r in results.values()}) == 1
                print("shards: " + ("byte-identical" if same else "DIFFER"))
        finally:
            if a.ref:
                subprocess.run(["git", "worktree", "remove", "--force", str(ref)], cwd=ROOT,
                               check=False)  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
