"""``python -m model.evaluate``: score checkpoints on a split, print the paper-style table.

    python -m model.evaluate --ckpt runs/ost/best.pt --data sim:data/sim_test
    python -m model.evaluate --ckpt runs/ost/best.pt runs/kf/best.pt --data sim:data/sim --units ost
    python -m model.evaluate --ckpt runs/ost/best.pt --data vifi:vifi_data.pkl --noise-sweep

The model and window settings come from each checkpoint (no model flags); ``--truth image``
or ``front`` scores a sim checkpoint's targets on other frames than it trained on. Writes
``OUT/eval.csv`` and ``OUT/eval.json`` (``--out``, default the first checkpoint's folder).

``--noise-sweep`` (the paper's robustness table, :mod:`model.noise_sweep`) scores every
checkpoint under each noise mode, type and strength injected into the GPS streams
(``--noise-modes``, ``--noise-types``, ``--noise-strengths`` narrow it; ``--noise-seed``)
and writes ``OUT/noise_sweep.csv`` and ``OUT/noise_sweep.json`` instead, the same for a seed.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from pathlib import Path
from typing import Any

import torch
from tqdm import tqdm

from model import checkpoint, noise_sweep
from model.data import Collate, open_data
from model.errors import DataError
from model.evaluation import evaluate
from model.metrics import UNITS
from model.train import pick_device
from simgen.dataset.files import atomic_write
from simgen.errors import ArgumentParser, cli_errors

COLUMNS = ("SUM", "MSE-D", "MSE-P", "ADE", "FDE", "ATE-RMSE", "RPE-RMSE", "SUM_near", "world_m")


def parser() -> argparse.ArgumentParser:
    p = ArgumentParser(prog="python -m model.evaluate", description=__doc__.split("\n")[0])
    p.add_argument("--ckpt", nargs="+", required=True, help="checkpoint(s) written by model.train")
    p.add_argument("--data", required=True, help="sim:DATASET, vifi:PKL or jrdb:PKL")
    p.add_argument(
        "--split",
        default="test",
        help="train, valid, test (default) or all (a test set generated on its own)",
    )
    p.add_argument(
        "--units", default="px", choices=UNITS,
        help="MSE-D/MSE-P/SUM in px^2 (px) or the public OST code's px^2/2048 scale (ost)",
    )  # fmt: skip
    p.add_argument(
        "--truth", default=None,
        help="sim: score the targets' truth on image or front frames (default: the "
        "checkpoint's; see model.train --truth)",
    )  # fmt: skip
    p.add_argument("--batch-size", type=int, default=64, help="windows per batch")
    p.add_argument("--device", default="auto", help="cpu, cuda or auto")
    p.add_argument("--out", default=None, help="folder for eval.csv and eval.json")
    p.add_argument(
        "--noise-sweep", action="store_true",
        help="score under injected GPS noise, every mode x type x strength (noise_sweep.csv)",
    )  # fmt: skip
    p.add_argument("--noise-modes", default=None, help="sweep: comma list of same, cross")
    p.add_argument(
        "--noise-types", default=None,
        help="sweep: comma list of gaussian, spike, drift, dropout (the same mode's types)",
    )  # fmt: skip
    p.add_argument(
        "--noise-strengths", default=None,
        help="sweep: comma list, paper units of 100 m (default 0,0.01,0.03,0.05,0.1)",
    )  # fmt: skip
    p.add_argument("--noise-seed", type=int, default=0, help="sweep: the noise draws' seed")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


def table(rows: list[dict[str, Any]], units: str) -> str:
    """The paper-style table: one row per model, lower is better everywhere."""
    unit = "px^2" if units == "px" else "px^2/2048"
    head = ["model", *COLUMNS, "windows"]
    lines = [
        f"MSE-D, MSE-P, SUM in {unit}; ADE, FDE, ATE-RMSE, RPE-RMSE in px; world_m in metres; "
        "SUM_near: the targets whose truth stays within one image size of the image centre",
        " | ".join(head),
        " | ".join("---" for _ in head),
    ]
    for r in rows:
        cells = [r["model"]]
        for c in COLUMNS:
            v = r[c]
            cells.append(
                "-" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.2f}"
            )
        cells.append(str(r["windows"]))
        lines.append(" | ".join(cells))
    return "\n".join(lines)


NOISE_COLUMNS = ("MSE-D", "MSE-P", "ATE-RMSE", "RPE-RMSE", "FDE")


def noise_table(rows: list[dict[str, Any]], units: str) -> str:
    """The paper's robustness table (``tab:noise-agg``): one row per model and noise run."""
    unit = "px^2" if units == "px" else "px^2/2048"
    head = ["model", "mode", "type", "strength", *NOISE_COLUMNS]
    lines = [
        f"MSE-D, MSE-P in {unit}; ATE-RMSE, RPE-RMSE, FDE in px; strength in units of 100 m",
        " | ".join(head),
        " | ".join("---" for _ in head),
    ]
    for r in rows:
        cells = [r["model"], r["noise_mode"], r["noise_type"], f"{r['noise_strength']:g}"]
        cells += ["-" if math.isnan(r[c]) else f"{r[c]:.4f}" for c in NOISE_COLUMNS]
        lines.append(" | ".join(cells))
    return "\n".join(lines)


def _check_flags(args: argparse.Namespace) -> list[tuple[str, str, float]]:
    """The sweep's runs, or [] without ``--noise-sweep`` (where its flags are an error)."""
    narrow = {
        "--noise-modes": args.noise_modes, "--noise-types": args.noise_types,
        "--noise-strengths": args.noise_strengths,
    }  # fmt: skip
    if not args.noise_sweep:
        given = [k for k, v in narrow.items() if v is not None]
        if given:
            raise DataError(f"{given[0]} narrows the noise sweep; add --noise-sweep")
        return []
    return noise_sweep.parse_flags(args.noise_modes, args.noise_types, args.noise_strengths)


def _write_csv(path: Path, rows: list[dict[str, Any]]) -> None:
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)


def _write(out: Path, name: str, meta: dict[str, Any], rows: list[dict[str, Any]]) -> None:
    out.mkdir(parents=True, exist_ok=True)
    text = json.dumps({**meta, "rows": rows}, indent=2) + "\n"
    atomic_write(out / f"{name}.json", lambda tmp: tmp.write_text(text))
    atomic_write(out / f"{name}.csv", lambda tmp: _write_csv(tmp, rows))
    print(f"wrote {out / (name + '.csv')} and {out / (name + '.json')}")


@cli_errors
def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    if args.batch_size < 1:
        raise DataError(f"--batch-size {args.batch_size} is not a positive number of windows")
    runs = _check_flags(args)
    device = pick_device(args.device)
    jobs = []  # every checkpoint and its data read before any run (errors come first)
    for path in args.ckpt:
        blob = checkpoint.read(path)
        model = checkpoint.load_model(blob).to(device)
        truth = {} if args.truth is None else {"truth": args.truth}
        data_cfg = checkpoint.data_config(blob, spec=args.data, **truth)
        ds = open_data(data_cfg, args.split, progress=not args.quiet)
        if len(ds) == 0:
            raise DataError(f"{args.data} has no {args.split} windows")
        batches = torch.utils.data.DataLoader(
            ds, batch_size=args.batch_size, collate_fn=Collate(data_cfg.t_obs)
        )
        jobs.append(({"model": model.cfg.name, "checkpoint": str(path)}, model, batches))
    rows = []
    with tqdm(
        total=len(runs) * len(jobs), desc="noise sweep", disable=args.quiet or not runs
    ) as bar:
        for head, model, batches in jobs:
            if not runs:
                rows.append({**head, **evaluate(model, batches, device, args.units)})
            for mode, kind, strength in runs:
                bar.set_postfix_str(f"{head['model']} {mode} {kind} {strength:g}")
                noisy = noise_sweep.noisy(batches, mode, kind, strength, args.noise_seed)
                scores = evaluate(model, noisy, device, args.units)
                scores.pop("seconds")  # the files are the same for a seed
                run = {"noise_mode": mode, "noise_type": kind, "noise_strength": strength}
                rows.append({**head, **run, **scores})
                bar.update()
    out = Path(args.out) if args.out else Path(args.ckpt[0]).parent
    meta = {"data": args.data, "split": args.split, "units": args.units}
    if runs:
        print(noise_table(rows, args.units))
        meta |= {"noise_seed": args.noise_seed, "strength_m": noise_sweep.PAPER_GPS_M}
        _write(out, "noise_sweep", meta, rows)
    else:
        print(table(rows, args.units))
        _write(out, "eval", meta, rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
