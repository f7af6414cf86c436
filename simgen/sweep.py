"""``python -m simgen.sweep``: renoise a dataset once per robustness-sweep setting.

The settings (mode x type x strength, as in the OST paper) and what each strength means are
in :mod:`simgen.noise.settings`. Example::

    python -m simgen.sweep data/sim --out data/sweep --workers 2
    python -m simgen.sweep data/sim --out data/sweep --workers 2 --resume   # after a Ctrl-C
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from tqdm import tqdm

from simgen.cluster import run_pool
from simgen.dataset.files import write_json_atomic
from simgen.dataset.renoise import renoise
from simgen.errors import ArgumentParser, SimgenError, cli_errors
from simgen.noise.settings import (
    CROSS_MIXED,
    DEFAULT_STRENGTHS,
    SCALE,
    SWEEP_TYPES,
    SweepConfig,
    SweepSetting,
    parse_number,
    parse_profile,
)


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = ArgumentParser(
        prog="python -m simgen.sweep",
        description="Renoise a dataset once per robustness-sweep setting (mode x type x strength).",
    )
    p.add_argument("dataset", type=Path, help="source dataset folder")
    p.add_argument(
        "--out", type=Path, required=True, help="folder for one dataset per setting and sweep.json"
    )
    p.add_argument("--modes", default="same,cross", help="comma list of same, cross (default both)")
    p.add_argument(
        "--types", default=",".join(SWEEP_TYPES), help="same-mode types (default all four)"
    )
    p.add_argument(
        "--strengths",
        default=",".join(f"{s:g}" for s in DEFAULT_STRENGTHS),
        help="comma list in [0, 1] (default 0,0.01,0.03,0.05,0.1)",
    )
    p.add_argument(
        "--scale", type=float, default=SCALE, help=f"metres per unit strength (default {SCALE:g})"
    )
    p.add_argument(
        "--profile",
        default=None,
        help="cross profile, e.g. phone=drift+dropout,gnss=spike,imu=gaussian",
    )
    p.add_argument(
        "--seed",
        type=int,
        default=None,
        help="also redraw the base noise with this seed (default: keep it)",
    )
    p.add_argument("--overwrite", action="store_true", help="replace existing outputs")
    p.add_argument(
        "--resume",
        action="store_true",
        help="keep the settings already finished in --out (after a Ctrl-C) and make the rest",
    )
    p.add_argument(
        "--workers", type=int, default=1, help="settings renoised in parallel (default 1)"
    )
    p.add_argument("--list", action="store_true", help="print the settings and exit")
    return p.parse_args(argv)


def _no_tick(chunk: int, made: int | None) -> None:
    """Nothing: a setting reports no progress until it is done."""


def _pool_task(cfg_dict: dict, k: int, out: str, progress: object) -> dict:
    """Setting ``k`` of ``cfg_dict["jobs"]`` in a pool worker (:func:`simgen.cluster.run_pool`)."""
    _run_one(*cfg_dict["jobs"][k])
    return {"chunk": k}


def _run_one(
    dataset: str,
    target: str,
    setting: SweepSetting,
    seed: int | None,
    overwrite: bool,
    resume: bool = False,
) -> str:
    renoise(dataset, target, noise=setting, seed=seed, overwrite=overwrite, resume=resume)
    return target


@cli_errors(interrupted="the finished settings are kept; rerun with --resume to make the rest")
def main(argv: list[str] | None = None) -> int:
    a = parse_args(argv)
    strengths = tuple(parse_number(s, "strength") for s in a.strengths.split(",") if s.strip())
    cfg = SweepConfig(
        modes=tuple(a.modes.split(",")),
        types=tuple(a.types.split(",")),
        strengths=strengths,
        scale=a.scale,
        profile=parse_profile(a.profile) if a.profile else dict(CROSS_MIXED),
    )
    settings = cfg.settings()
    if a.list:
        print("\n".join(s.label for s in settings))
        return 0
    if a.workers < 1:
        raise SimgenError(f"--workers must be at least 1, got {a.workers}")
    if a.resume and a.overwrite:
        raise SimgenError("--resume and --overwrite contradict each other; pass one of them")
    a.out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    jobs = [
        (str(a.dataset), str(a.out / s.label), s, a.seed, a.overwrite, a.resume) for s in settings
    ]
    # disable=None: a bar on a terminal only
    with tqdm(total=len(jobs), unit="setting", desc="sweep", disable=None) as bar:
        if a.workers == 1:
            for job in jobs:
                _run_one(*job)
                bar.update()
        else:  # the generator's pool: a Ctrl-C ends the running settings and stops at once
            todo, done = range(len(jobs)), lambda record: bar.update()  # noqa: E731
            run_pool(_pool_task, {"jobs": jobs}, todo, str(a.out), _no_tick, done, a.workers)
    index = [{**s.record(), "label": s.label, "path": s.label} for s in settings]
    write_json_atomic(a.out / "sweep.json", {"source": str(a.dataset), "settings": index})
    print(f"{len(settings)} settings in {a.out} ({time.perf_counter() - t0:.1f} s)")
    return 0


if __name__ == "__main__":
    from simgen.sweep import main as _main  # the importable module's classes, for workers

    sys.exit(_main())
