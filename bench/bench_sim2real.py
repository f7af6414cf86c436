"""Sim -> real: OST fine-tuned from a sim checkpoint against OST trained from scratch on the
same real windows for the same number of steps, both scored on the real set's test split.

The real set is a pickle in the public OST layouts (``--real jrdb:jrdb.pkl`` or
``--real vifi:vifi_data.pkl``; split by sequence, :mod:`model.real`). Without ``--real``
the bench makes a *stand-in*: ``--preset jrdb`` scenes (a walking robot, a 3760 x 480
panorama, 15 Hz, lidar-like centres; another seed, map and camera than the sim training
set) exported with ``python -m simgen.export --format jrdb-pkl``. The stand-in shows the
pipeline and the effect of pre-training across a domain gap; it is not a result on JRDB::

    python bench/bench_sim2real.py                       # stand-in, ~20 min on 2 busy cores
    python bench/bench_sim2real.py --real jrdb:JRDB/jrdb.pkl --steps 2000

The sim checkpoint is trained here unless ``--init CKPT`` names one (its window lengths
must match ``--t-obs``/``--t-pred``): with ``--pretrain sim`` (the default for Vi-Fi) on
``bench_model.py``'s training set (urban scenes, random pinhole cameras, read as ``sim:``);
with ``--pretrain jrdb-export`` (the default for a JRDB-layout real set, the stand-in
included) on ``--preset jrdb`` scenes of another seed exported as a JRDB-layout pickle (the
panorama's boxes, as a user with real JRDB would pre-train)::

    python bench/bench_sim2real.py                   # stand-in, pre-trained on jrdb-export
    python bench/bench_sim2real.py --pretrain sim    # pre-trained on urban sim: scenes
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import torch  # noqa: E402

from bench.bench_model import RANDOM_CAMERAS, fmt, generate  # noqa: E402
from model import checkpoint  # noqa: E402
from model.data import Collate, DataConfig, open_data  # noqa: E402
from model.evaluation import evaluate  # noqa: E402
from model.train import main as train_main  # noqa: E402

COLUMNS = ("SUM", "MSE-D", "MSE-P", "ADE", "FDE")


def standin(work: Path, n: int, seed: int, name: str = "standin") -> Path:
    """A JRDB-layout pickle of ``--preset jrdb`` scenes (made once, then reused)."""
    pkl = work / f"{name}-jrdb-s{seed}-n{n}.pkl"
    if pkl.is_file():
        return pkl
    ds = work / f"jrdb-s{seed}-n{n}"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    if not (ds / "manifest.json").is_file():
        cmd = [sys.executable, "-m", "simgen.generate", "--preset", "jrdb", "--n", str(n),
               "--seed", str(seed), "--out", str(ds), "--workers", "2", "--quiet"]  # fmt: skip
        subprocess.run(cmd, cwd=ROOT, env=env, check=True)
    cmd = [sys.executable, "-m", "simgen.export", str(ds), "--format", "jrdb-pkl",
           "--out", str(pkl), "--agents", "0"]  # fmt: skip
    subprocess.run(cmd, cwd=ROOT, env=env, check=True)
    return pkl


def score(ckpt: Path, spec: str, t_obs: int, t_pred: int) -> dict:
    model = checkpoint.load_model(checkpoint.read(ckpt))
    cfg = DataConfig(spec=spec, t_obs=t_obs, t_pred=t_pred)
    test = open_data(cfg, "test")
    return evaluate(model, torch.utils.data.DataLoader(test, 64, collate_fn=Collate(t_obs)))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--real", default=None, help="jrdb:PATH or vifi:PATH (default: a stand-in)")
    p.add_argument("--init", type=Path, default=None, help="a sim OST checkpoint to start from")
    p.add_argument("--steps", type=int, default=300, help="training steps on the real windows")
    p.add_argument("--pretrain-epochs", type=int, default=30, help="sim epochs (without --init)")
    p.add_argument(
        "--pretrain", default="auto", choices=("auto", "sim", "jrdb-export"),
        help="pre-train on urban sim scenes (sim:) or on exported --preset jrdb scenes (jrdb:); "
        "auto: jrdb-export for a JRDB-layout real set, else sim",
    )  # fmt: skip
    p.add_argument(
        "--pretrain-scenes", type=int, default=80, help="--pretrain jrdb-export: scenes (seed 3)"
    )
    p.add_argument("--t-obs", type=int, default=30, help="observed frames")
    p.add_argument("--t-pred", type=int, default=30, help="predicted frames")
    p.add_argument("--standin-scenes", type=int, default=40, help="jrdb scenes of the stand-in")
    p.add_argument("--seed", type=int, default=0, help="training seed (both runs)")
    p.add_argument(
        "--work", type=Path, default=ROOT / "data" / "bench-sim2real", help="work folder"
    )
    p.add_argument("--out", type=Path, default=None, help="write the table as JSON here")
    args = p.parse_args(argv)
    torch.set_num_threads(1)  # small models: as fast, and robust to other load on the cores
    args.work.mkdir(parents=True, exist_ok=True)
    To, Tp = args.t_obs, args.t_pred
    win = ["--t-obs", str(To), "--t-pred", str(Tp), "--quiet", "--device", "cpu"]
    t0 = time.perf_counter()
    real = args.real or f"jrdb:{standin(args.work, args.standin_scenes, 7)}"
    init = args.init
    if args.pretrain == "auto":
        args.pretrain = "jrdb-export" if real.startswith("jrdb:") else "sim"
    if init is None and args.pretrain == "jrdb-export":
        data = f"jrdb:{standin(args.work, args.pretrain_scenes, 3, name='pretrain')}"
    elif init is None:
        sim = ROOT / "data" / "bench-model" / f"train-s0-n80-f{3 * (To + Tp)}-cam"
        generate(sim, 80, 0, 2, 3 * (To + Tp), (To, Tp), RANDOM_CAMERAS)
        data = f"sim:{sim}"
    if init is None:
        run = args.work / f"{args.pretrain}-ost-{To}-{args.pretrain_epochs}"
        code = train_main(["--data", data, "--model", "ost", "--out", str(run),
                           "--epochs", str(args.pretrain_epochs), "--seed", str(args.seed),
                           *win])  # fmt: skip
        if code:
            return code
        init = run / "best.pt"
    rows = []
    for name, extra in (("fine-tuned from sim", ["--init", str(init)]), ("from scratch", [])):
        tag = f"ft-{args.pretrain if args.init is None else 'init'}" if extra else "scratch"
        run = args.work / f"real-{tag}-{args.steps}"
        code = train_main(["--data", real, "--model", "ost", "--out", str(run),
                           "--epochs", "100000", "--max-steps", str(args.steps),
                           "--seed", str(args.seed), *extra, *win])  # fmt: skip
        if code:
            return code
        rows.append({"init": name, "steps": args.steps, **score(run / "last.pt", real, To, Tp)})
    kind = "stand-in (--preset jrdb, exported)" if args.real is None else real
    source = str(args.init) if args.init else f"--pretrain {args.pretrain}"
    print(f"real set: {kind}; pre-trained: {source}; {To} + {Tp} frames; {args.steps} steps each; "
          f"{rows[0]['agents']} test targets; {time.perf_counter() - t0:.0f} s")  # fmt: skip
    print("| OST | steps | " + " | ".join(COLUMNS) + " |")
    print("|---" * (len(COLUMNS) + 2) + "|")
    for r in rows:
        print(f"| {r['init']} | {r['steps']} | " + " | ".join(fmt(r[c]) for c in COLUMNS) + " |")
    gain = 1 - rows[0]["SUM"] / rows[1]["SUM"]
    print(f"fine-tuned SUM vs from scratch: {100 * gain:+.0f} % lower")
    if args.out:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "bench_sim2real.json").write_text(json.dumps(rows, indent=2, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
