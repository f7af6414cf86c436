"""``python -m model.train``: train a model on sim or real windows, or fine-tune one.

    python -m model.train --data sim:data/sim --model ost --epochs 20 --out runs/ost
    python -m model.train --data jrdb:jrdb.pkl --init runs/ost/best.pt --epochs 5 --out runs/ft
    python -m model.train --data sim:data/sim --model ost --epochs 40 --out runs/ost --resume
    torchrun --nproc_per_node 2 -m model.train --data sim:data/sim --epochs 20 --out runs/ddp

Writes ``OUT/last.pt`` after every epoch, ``OUT/best.pt`` when the validation loss is the
lowest so far (both carry their configs, :mod:`model.checkpoint`) and ``OUT/log.csv``.

``--stream`` reads a sim dataset shard by shard with a bounded shuffle buffer
(:mod:`model.stream`) instead of keeping every window in memory; ``auto`` (the default)
streams when the in-memory estimate exceeds half the available memory, or under
``torchrun``. Under ``torchrun`` (``WORLD_SIZE`` > 1) the model is wrapped in
DistributedDataParallel (gloo on CPU, nccl on CUDA); each rank reads its own shards (or,
with ``--stream off``, its share of the windows through a DistributedSampler) for the same
number of steps, only rank 0 validates and writes checkpoints and the log, and each rank
writes what it read in the last epoch to ``OUT/stream/rank-R.json``.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import os
import random
import sys
import time
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from model import checkpoint
from model.augment import random_rotation
from model.baselines import build_model
from model.config import MODELS, model_config, parse_sets
from model.data import Collate, DataConfig, open_data, parse_spec
from model.errors import DataError
from model.evaluation import evaluate
from model.objective import losses
from model.stream import StreamConfig, StreamWindows, dist_info, open_stream, want_stream
from simgen.errors import ArgumentParser, cli_errors

# Adam's learning rate from scratch, and when fine-tuning (--init). On the sim -> real bench a
# checkpoint pre-trained with the decoder's world prior scored 167k zero-shot; fine-tuned
# 300 steps it scored 1.96M at 1e-3, 3.4M at 3e-4 and 119k at 1e-4.
LR, FINETUNE_LR = 1e-3, 1e-4


def parser() -> argparse.ArgumentParser:
    p = ArgumentParser(prog="python -m model.train", description=__doc__.split("\n")[0])
    p.add_argument("--data", required=True, help="sim:DATASET, vifi:vifi_data.pkl or jrdb:jrdb.pkl")
    p.add_argument("--model", default=None, help=f"one of {', '.join(MODELS)} (default ost)")
    p.add_argument("--out", required=True, help="folder for checkpoints and log.csv")
    p.add_argument("--epochs", type=int, default=10, help="epochs (passes over train windows)")
    p.add_argument("--max-steps", type=int, default=None, help="stop after this many steps")
    p.add_argument("--batch-size", type=int, default=32, help="windows per step")
    p.add_argument(
        "--lr", type=float, default=None,
        help=f"Adam learning rate (default {LR:g}; {FINETUNE_LR:g} with --init: at {LR:g} "
        "fine-tuning can undo what the pre-training learnt)",
    )  # fmt: skip
    p.add_argument("--weight-decay", type=float, default=0.0, help="Adam weight decay")
    p.add_argument("--seed", type=int, default=0, help="seeds torch, numpy and the shuffling")
    p.add_argument("--init", default=None, help="start from this checkpoint's weights (fine-tune)")
    p.add_argument("--resume", action="store_true", help="continue OUT/last.pt up to --epochs")
    p.add_argument("--device", default="auto", help="cpu, cuda or auto (cuda when present)")
    p.add_argument("--amp", action="store_true", help="bfloat16 autocast on CUDA")
    p.add_argument("--workers", type=int, default=0, help="DataLoader worker processes")
    p.add_argument(
        "--stream", default="auto",
        help="sim: on (read shard by shard, bounded memory), off (all windows in memory) or "
        "auto (on under torchrun or when the in-memory estimate exceeds half the free RAM)",
    )  # fmt: skip
    p.add_argument("--buffer", type=int, default=1024, help="--stream: shuffle buffer, windows")
    p.add_argument("--protocol", default="masked", help="sim: masked (the paper's) or natural")
    p.add_argument(
        "--masked-draws", type=int, default=1,
        help="sim, masked: each training window K times, with targets drawn by K index seeds "
        "(the paper draws the out-of-sight agent at random in training; default 1)",
    )  # fmt: skip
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
        "--truth", default="auto",
        help="sim: the targets' truth frames: image (where the point is in the image, as a "
        "real annotation), front (wherever in front of the camera) or auto (image for masked, "
        "front for natural)",
    )  # fmt: skip
    p.add_argument(
        "--set", action="append", default=[], metavar="FIELD=VALUE",
        help="override a model config field, e.g. --set vpp_reach=1.0 (repeatable)",
    )  # fmt: skip
    p.add_argument(
        "--rotate", action="store_true",
        help="turn each training window's positions about its origin by a random angle, its "
        "homography with them, so the world axes tell nothing of the camera (model.augment; "
        "for world-frame windows: fixed cameras, Vi-Fi)",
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


def loader(ds, batch_size: int, t_obs: int, shuffle: bool, seed: int, workers: int, sampler=None):
    """A DataLoader of :class:`~model.data.Batch`; a :class:`StreamWindows` shuffles itself."""
    stream = isinstance(ds, StreamWindows)
    g = torch.Generator().manual_seed(seed)
    return torch.utils.data.DataLoader(
        ds, batch_size=batch_size, shuffle=shuffle and not stream and sampler is None,
        sampler=sampler, collate_fn=Collate(t_obs), generator=None if stream else g,
        num_workers=workers,
    )  # fmt: skip


def init_distributed(device: torch.device) -> tuple[int, int, torch.device]:
    """(rank, world size, this rank's device): under ``torchrun`` (``WORLD_SIZE`` > 1) the
    process group is initialised from the environment (gloo on CPU, nccl on CUDA, each rank
    on GPU ``LOCAL_RANK``); else (0, 1, ``device``)."""
    world = int(os.environ.get("WORLD_SIZE", 1))
    if world <= 1:
        return 0, 1, device
    if device.type == "cuda":
        device = torch.device("cuda", int(os.environ.get("LOCAL_RANK", 0)))
        torch.cuda.set_device(device)
    backend = "nccl" if device.type == "cuda" else "gloo"
    torch.distributed.init_process_group(backend)
    rank, world = dist_info()
    return rank, world, device


def read_log(out: Path, rank: int, world: int, epoch: int, ds, keys: set) -> None:
    """``OUT/stream/rank-R.json``: the windows this rank took in ``epoch`` (a count), their
    scenes, the shard chunks those lie in (from the manifest), and whether this rank built
    the window index (rank 0 builds a missing one while the others wait, then read it)."""
    scenes = sorted({int(k[0]) for k in keys})
    index = ds.index
    where = {int(s): int(r["chunk"]) for r in index.dataset.shards for s in r["scene_ids"]}
    blob = {
        "rank": rank, "world_size": world, "epoch": epoch, "windows": len(keys),
        "stream": isinstance(ds, StreamWindows), "scenes": scenes,
        "shards": sorted({where[s] for s in scenes}), "index_built": bool(index.built),
    }  # fmt: skip
    (out / "stream").mkdir(parents=True, exist_ok=True)
    (out / "stream" / f"rank-{rank}.json").write_text(json.dumps(blob))


def setup(args: argparse.Namespace):
    """(model, data config, resumed checkpoint or None). A resumed run keeps its checkpoint's
    data config and ``--rotate``, whatever the flags say."""
    out = Path(args.out)
    resumed = checkpoint.read(out / "last.pt") if args.resume else None
    if resumed is not None:
        model = checkpoint.load_model(resumed, expect=args.model)
        data_cfg = checkpoint.data_config(resumed, spec=args.data)
        args.rotate = bool(resumed.get("rotate", args.rotate))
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
        truth=args.truth, masked_draws=args.masked_draws,
    )  # fmt: skip
    return model, data_cfg, None


def open_splits(args, data_cfg: DataConfig, world: int, progress: bool = False):
    """(train, valid) datasets: streamed (:mod:`model.stream`) or in memory, as ``--stream``
    says; a streamed valid set is read whole, in order, by the one rank that validates."""
    said = None if args.stream == "auto" else want_stream(args.stream, data_cfg, None, world)
    cfg = StreamConfig(buffer=args.buffer, seed=args.seed)
    draws = data_cfg.masked_draws > 1 and data_cfg.protocol == "masked"  # not streamed
    streamable = parse_spec(data_cfg.spec)[0] == "sim" and not draws
    # A stream's index is read per scene (simgen.index_reader): its whole index is never
    # held, and the auto choice is made from the same per-scene counts.
    train = None
    if streamable and said is not False:
        train = open_stream(data_cfg, "train", cfg, progress)
    stream = want_stream("auto", data_cfg, train, world) if said is None else said
    if not stream:
        train_ds = open_data(data_cfg, "train", progress)
        if len(train_ds) == 0:
            raise DataError(f"{args.data} has no training windows")
        return train_ds, open_data(data_cfg, "valid")
    if draws:
        raise DataError(
            f"--masked-draws {data_cfg.masked_draws} is not streamed (it reads the windows once "
            "per draw); pass --stream off, or --masked-draws 1"
        )
    if len(train) == 0:
        raise DataError(f"{args.data} has no training windows")
    plain = dataclasses.replace(cfg, shuffle=False, even=False)
    return train, open_stream(data_cfg, "valid", plain, rank=0, world_size=1)


def steps_per_epoch(ds, batch_size: int, workers: int) -> int | None:
    """Batches every rank takes in one epoch of a stream (workers batch their own windows)."""
    if not isinstance(ds, StreamWindows):
        return None
    counts = ds.counts(workers)
    W = max(1, workers)
    rank, _ = ds.ranks()
    return sum(-(-n // batch_size) for n in counts[rank * W : (rank + 1) * W])


def rank0_first(open_fn, rank: int, world: int):
    """``open_fn()`` on rank 0, then on the other ranks of ``world`` (rank 0 builds a missing
    window index while they wait). Where rank 0 fails, every rank stops with its error in one
    sentence, instead of waiting for torchrun to end them."""
    if world == 1:
        return open_fn()
    err: Exception | None = None
    if rank == 0:
        try:
            out = open_fn()
        except Exception as exc:  # told to the other ranks, then raised here as it came
            err = exc
        box = [None if err is None else str(err)]
        torch.distributed.broadcast_object_list(box, src=0)
        if err is not None:
            raise err
        return out
    box = [None]
    torch.distributed.broadcast_object_list(box, src=0)
    if box[0] is not None:
        raise DataError(f"rank 0 could not open the data: {box[0]}")
    return open_fn()


def learning_rate(args: argparse.Namespace) -> float:
    """``--lr``, else :data:`FINETUNE_LR` when fine-tuning (``--init``), else :data:`LR`."""
    if args.lr is not None:
        return args.lr
    return FINETUNE_LR if args.init is not None else LR


@cli_errors(
    interrupted="the checkpoints of the finished epochs are kept; rerun with --resume to go on"
)
def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    seed_everything(args.seed)
    rank, world, device = init_distributed(pick_device(args.device))
    try:
        return train(args, rank, world, device)
    finally:
        if world > 1:
            torch.distributed.destroy_process_group()


def train(args: argparse.Namespace, rank: int, world: int, device: torch.device) -> int:
    """Train as ``args`` say on this rank of ``world`` (rank 0 validates and writes)."""
    model, data_cfg, resumed = setup(args)
    model.to(device)
    train_ds, valid_ds = rank0_first(
        lambda: open_splits(args, data_cfg, world, progress=not args.quiet and rank == 0),
        rank,
        world,
    )
    To = data_cfg.t_obs
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    params = [p for p in model.parameters() if p.requires_grad]
    net = model
    if world > 1 and params:
        ids = [device.index] if device.type == "cuda" else None
        net = torch.nn.parallel.DistributedDataParallel(
            model, device_ids=ids, find_unused_parameters=True
        )
    lr = learning_rate(args)
    opt = torch.optim.Adam(params, lr=lr, weight_decay=args.weight_decay) if params else None
    epoch, step, best, history = 0, 0, float("inf"), []
    if resumed is not None:
        if opt is not None and resumed.get("optimizer"):
            opt.load_state_dict(resumed["optimizer"])
        epoch, step, best = resumed["epoch"], resumed["step"], resumed["best"]
        history = resumed.get("history", [])
        torch.set_rng_state(resumed["rng"])
    amp = args.amp and device.type == "cuda"
    log_path = out / "log.csv"
    quiet = args.quiet or rank > 0
    sampler = None
    if world > 1 and not isinstance(train_ds, StreamWindows):
        sampler = torch.utils.data.DistributedSampler(
            train_ds, world, rank, shuffle=True, seed=args.seed, drop_last=True
        )
    while epoch < args.epochs and (args.max_steps is None or step < args.max_steps):
        net.train()
        if sampler is not None:
            sampler.set_epoch(epoch)
        if isinstance(train_ds, StreamWindows):
            train_ds.set_epoch(epoch)
        seed = args.seed + epoch
        train = loader(train_ds, args.batch_size, To, True, seed, args.workers, sampler)
        n_steps = steps_per_epoch(train_ds, args.batch_size, args.workers)
        sums, n_win, t_train = {"loss": 0.0, "denoise": 0.0, "pred": 0.0}, 0, 0.0
        keys: set[tuple[int, int]] = set()
        bar = tqdm(train, desc=f"epoch {epoch + 1}/{args.epochs}", disable=quiet, leave=False)
        for k, b in enumerate(bar):
            if args.max_steps is not None and step >= args.max_steps:
                break
            if n_steps is not None and k >= n_steps:
                break
            t = time.perf_counter()
            if world > 1:  # what this rank read (OUT/stream/rank-R.json)
                keys.update(map(tuple, b.key.tolist()))
            b = b.to(device)
            if args.rotate:
                b = random_rotation(b)
            with torch.autocast(device.type, dtype=torch.bfloat16, enabled=amp):
                parts = losses(net(b), b, world=model.cfg.world_loss, huber=model.cfg.huber)
            if opt is not None:
                opt.zero_grad(set_to_none=True)
                parts["loss"].backward()
                torch.nn.utils.clip_grad_norm_(params, 1.0)
                opt.step()
            t_train += time.perf_counter() - t
            step += 1
            n_win += b.size
            for k2 in sums:
                sums[k2] += float(parts[k2].detach()) * b.size
            bar.set_postfix(loss=f"{float(parts['loss'].detach()):.4f}")
        epoch += 1
        if world > 1:  # the epoch's sums over every rank
            read_log(out, rank, world, epoch, train_ds, keys)
            tot = torch.tensor([*sums.values(), n_win, t_train], dtype=torch.float64)
            torch.distributed.all_reduce(tot)
            sums = dict(zip(sums, tot[:3].tolist(), strict=True))
            n_win, t_train = int(tot[3]), float(tot[4]) / world
        if rank == 0:
            best = finish_epoch(
                args, model, opt, data_cfg, valid_ds, device, To, out, log_path,
                (epoch, step, best, history), sums, n_win, t_train,
            )  # fmt: skip
        if world > 1:
            torch.distributed.barrier()
    if rank == 0 and not (out / "best.pt").exists():  # nothing to train (e.g. --epochs reached)
        checkpoint.save(out / "best.pt", model, data_cfg, best=best, epoch=epoch, step=step)
    if rank == 0:
        print(f"wrote {out / 'best.pt'} ({dataclasses.asdict(data_cfg)['spec']}, {step} steps)")
    return 0


def finish_epoch(
    args, model, opt, data_cfg, valid_ds, device, To, out, log_path, state, sums, n_win, t_train
) -> float:
    """Validate, log and checkpoint one finished epoch (rank 0); the best loss so far."""
    epoch, step, best, history = state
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
        "rotate": bool(args.rotate),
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
    return best


if __name__ == "__main__":
    sys.exit(main())
