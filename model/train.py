"""``python -m model.train``: train a model on sim or real windows, or fine-tune one.

    python -m model.train --data sim:data/sim --model ost --epochs 20 --out runs/ost
    python -m model.train --data jrdb:jrdb.pkl --init runs/ost/best.pt --epochs 5 --out runs/ft
    python -m model.train --data sim:data/sim --model ost --epochs 40 --out runs/ost --resume

Writes ``OUT/last.pt`` after every epoch, ``OUT/best.pt`` when the validation loss is the
lowest so far (both carry their configs, :mod:`model.checkpoint`) and ``OUT/log.csv``.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import random
import sys
import time
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from model import checkpoint
from model.baselines import build_model
from model.config import MODELS, model_config, parse_sets
from model.data import Collate, DataConfig, open_data
from model.errors import DataError
from model.evaluation import evaluate
from model.objective import losses
from simgen.errors import cli_errors


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m model.train", description=__doc__.split("\n")[0])
    p.add_argument("--data", required=True, help="sim:DATASET, vifi:vifi_data.pkl or jrdb:jrdb.pkl")
    p.add_argument("--model", default=None, help=f"one of {', '.join(MODELS)} (default ost)")
    p.add_argument("--out", required=True, help="folder for checkpoints and log.csv")
    p.add_argument("--epochs", type=int, default=10, help="epochs (passes over train windows)")
    p.add_argument("--max-steps", type=int, default=None, help="stop after this many steps")
    p.add_argument("--batch-size", type=int, default=32, help="windows per step")
    p.add_argument("--lr", type=float, default=1e-3, help="Adam learning rate")
    p.add_argument("--weight-decay", type=float, default=0.0, help="Adam weight decay")
    p.add_argument("--seed", type=int, default=0, help="seeds torch, numpy and the shuffling")
    p.add_argument("--init", default=None, help="start from this checkpoint's weights (fine-tune)")
    p.add_argument("--resume", action="store_true", help="continue OUT/last.pt up to --epochs")
    p.add_argument("--device", default="auto", help="cpu, cuda or auto (cuda when present)")
    p.add_argument("--amp", action="store_true", help="bfloat16 autocast on CUDA")
    p.add_argument("--workers", type=int, default=0, help="DataLoader worker processes")
    p.add_argument("--protocol", default="masked", help="sim: masked (the paper's) or natural")
    p.add_argument("--t-obs", type=int, default=100, help="observed frames")
    p.add_argument("--t-pred", type=int, default=100, help="predicted frames")
    p.add_argument("--stride", type=int, default=10, help="sim: frames between window starts")
    p.add_argument("--index-dir", default=None, help="sim: where to keep the window index")
    p.add_argument("--d-model", type=int, default=64, help="feature width")
    p.add_argument("--layers", type=int, default=2, help="layers per sequence model")
    p.add_argument(
        "--frame", default="auto", help="sim: ego, world or auto (ego if the camera moves)"
    )
    p.add_argument(
        "--set", action="append", default=[], metavar="FIELD=VALUE",
        help="override a model config field, e.g. --set vpp_reach=1.0 (repeatable)",
    )  # fmt: skip
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)  # noqa: NPY002 (seeds any legacy np.random use)
    torch.manual_seed(seed)


def pick_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise DataError("--device cuda was asked for but torch sees no CUDA device")
    return torch.device(name)


def loader(ds, batch_size: int, t_obs: int, shuffle: bool, seed: int, workers: int):
    g = torch.Generator().manual_seed(seed)
    return torch.utils.data.DataLoader(
        ds, batch_size=batch_size, shuffle=shuffle, collate_fn=Collate(t_obs),
        generator=g, num_workers=workers,
    )  # fmt: skip


def setup(args: argparse.Namespace):
    """(model, data config, resumed checkpoint or None)."""
    out = Path(args.out)
    resumed = checkpoint.read(out / "last.pt") if args.resume else None
    if resumed is not None:
        model = checkpoint.load_model(resumed, expect=args.model)
        data_cfg = checkpoint.data_config(resumed, spec=args.data)
        return model, data_cfg, resumed
    if args.init is not None:
        blob = checkpoint.read(args.init)
        model = checkpoint.load_model(blob, expect=args.model)
        cfg = model.cfg
        if (cfg.t_obs, cfg.t_pred) != (args.t_obs, args.t_pred):
            raise DataError(
                f"--init {args.init} was trained on {cfg.t_obs} + {cfg.t_pred} frames; pass "
                f"--t-obs {cfg.t_obs} --t-pred {cfg.t_pred}"
            )
    else:
        cfg = model_config(
            args.model or "ost", t_obs=args.t_obs, t_pred=args.t_pred,
            d_model=args.d_model, layers=args.layers, **parse_sets(args.set),
        )  # fmt: skip
        model = build_model(cfg)
    data_cfg = DataConfig(
        spec=args.data, protocol=args.protocol, t_obs=args.t_obs, t_pred=args.t_pred,
        stride=args.stride, split_seed=0, index_dir=args.index_dir, frame=args.frame,
    )  # fmt: skip
    return model, data_cfg, None


@cli_errors
def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    seed_everything(args.seed)
    device = pick_device(args.device)
    model, data_cfg, resumed = setup(args)
    model.to(device)
    train_ds, valid_ds = open_data(data_cfg, "train"), open_data(data_cfg, "valid")
    if len(train_ds) == 0:
        raise DataError(f"{args.data} has no training windows")
    To = data_cfg.t_obs
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    params = [p for p in model.parameters() if p.requires_grad]
    opt = torch.optim.Adam(params, lr=args.lr, weight_decay=args.weight_decay) if params else None
    epoch, step, best, history = 0, 0, float("inf"), []
    if resumed is not None:
        if opt is not None and resumed.get("optimizer"):
            opt.load_state_dict(resumed["optimizer"])
        epoch, step, best = resumed["epoch"], resumed["step"], resumed["best"]
        history = resumed.get("history", [])
        torch.set_rng_state(resumed["rng"])
    amp = args.amp and device.type == "cuda"
    log_path = out / "log.csv"
    while epoch < args.epochs and (args.max_steps is None or step < args.max_steps):
        model.train()
        train = loader(train_ds, args.batch_size, To, True, args.seed + epoch, args.workers)
        sums, n_win, t_train = {"loss": 0.0, "denoise": 0.0, "pred": 0.0}, 0, 0.0
        bar = tqdm(train, desc=f"epoch {epoch + 1}/{args.epochs}", disable=args.quiet, leave=False)
        for b in bar:
            if args.max_steps is not None and step >= args.max_steps:
                break
            t = time.perf_counter()
            b = b.to(device)
            with torch.autocast(device.type, dtype=torch.bfloat16, enabled=amp):
                parts = losses(model(b), b, world=model.cfg.world_loss)
            if opt is not None:
                opt.zero_grad(set_to_none=True)
                parts["loss"].backward()
                torch.nn.utils.clip_grad_norm_(params, 1.0)
                opt.step()
            t_train += time.perf_counter() - t
            step += 1
            n_win += b.size
            for k in sums:
                sums[k] += float(parts[k].detach()) * b.size
            bar.set_postfix(loss=f"{float(parts['loss'].detach()):.4f}")
        epoch += 1
        valid = loader(valid_ds, args.batch_size, To, False, 0, args.workers)
        scores = evaluate(model, valid, device) if len(valid_ds) else {"loss": float("nan")}
        row = {
            "epoch": epoch,
            "step": step,
            **{f"train_{k}": v / max(n_win, 1) for k, v in sums.items()},
            "valid_loss": scores["loss"],
            "valid_SUM_px2": scores.get("SUM", float("nan")),
            "train_windows_per_s": n_win / t_train if t_train else float("nan"),
        }
        history.append(row)
        with open(log_path, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(row))
            w.writeheader()
            w.writerows(history)
        extra = {
            "optimizer": opt.state_dict() if opt is not None else None,
            "epoch": epoch, "step": step, "rng": torch.get_rng_state(), "history": history,
        }  # fmt: skip
        valid_loss = scores["loss"] if np.isfinite(scores["loss"]) else row["train_loss"]
        if valid_loss <= best:
            best = valid_loss
            checkpoint.save(out / "best.pt", model, data_cfg, best=best, **extra)
        checkpoint.save(out / "last.pt", model, data_cfg, best=best, **extra)
        if not args.quiet:
            print(
                f"epoch {epoch}: train loss {row['train_loss']:.5f}  valid loss "
                f"{row['valid_loss']:.5f}  valid SUM {row['valid_SUM_px2']:.1f} px^2  "
                f"{row['train_windows_per_s']:.0f} windows/s",
                file=sys.stderr,
            )
    if not (out / "best.pt").exists():  # nothing to train (e.g. --epochs reached already)
        checkpoint.save(out / "best.pt", model, data_cfg, best=best, epoch=epoch, step=step)
    print(f"wrote {out / 'best.pt'} ({dataclasses.asdict(data_cfg)['spec']}, {step} steps)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
