"""``python -m model.evaluate``: score checkpoints on a split, print the paper-style table.

    python -m model.evaluate --ckpt runs/ost/best.pt --data sim:data/sim_test
    python -m model.evaluate --ckpt runs/ost/best.pt runs/kf/best.pt --data sim:data/sim --units ost

The model and window settings come from each checkpoint (no model flags). Writes
``OUT/eval.csv`` and ``OUT/eval.json`` (``--out``, default the first checkpoint's folder).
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

from model import checkpoint
from model.data import Collate, open_data
from model.errors import DataError
from model.evaluation import evaluate
from model.metrics import UNITS
from model.train import pick_device
from simgen.errors import cli_errors

COLUMNS = ("SUM", "MSE-D", "MSE-P", "ADE", "FDE", "ATE-RMSE", "RPE-RMSE", "world_m")


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m model.evaluate", description=__doc__.split("\n")[0])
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
    p.add_argument("--batch-size", type=int, default=64, help="windows per batch")
    p.add_argument("--device", default="auto", help="cpu, cuda or auto")
    p.add_argument("--out", default=None, help="folder for eval.csv and eval.json")
    return p


def table(rows: list[dict[str, Any]], units: str) -> str:
    """The paper-style table: one row per model, lower is better everywhere."""
    unit = "px^2" if units == "px" else "px^2/2048"
    head = ["model", *COLUMNS, "windows"]
    lines = [
        f"MSE-D, MSE-P, SUM in {unit}; ADE, FDE, ATE-RMSE, RPE-RMSE in px; world_m in metres",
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


@cli_errors
def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    device = pick_device(args.device)
    rows = []
    for path in args.ckpt:
        blob = checkpoint.read(path)
        model = checkpoint.load_model(blob).to(device)
        data_cfg = checkpoint.data_config(blob, spec=args.data)
        ds = open_data(data_cfg, args.split)
        if len(ds) == 0:
            raise DataError(f"{args.data} has no {args.split} windows")
        batches = torch.utils.data.DataLoader(
            ds, batch_size=args.batch_size, collate_fn=Collate(data_cfg.t_obs)
        )
        scores = evaluate(model, batches, device, args.units)
        rows.append({"model": model.cfg.name, "checkpoint": str(path), **scores})
    print(table(rows, args.units))
    out = Path(args.out) if args.out else Path(args.ckpt[0]).parent
    out.mkdir(parents=True, exist_ok=True)
    meta = {"data": args.data, "split": args.split, "units": args.units}
    (out / "eval.json").write_text(json.dumps({**meta, "rows": rows}, indent=2) + "\n")
    with open(out / "eval.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    print(f"wrote {out / 'eval.csv'} and {out / 'eval.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
