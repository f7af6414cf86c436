"""Checkpoints that carry their configuration: evaluation rebuilds the model with no flags.

A checkpoint is a ``torch.save`` dict: ``format`` (``FORMAT``), ``version``, ``model_config``
(:class:`~model.config.ModelConfig` as a dict), ``data_config``
(:class:`~model.data.DataConfig`), ``state_dict``, and for resuming ``optimizer``, ``epoch``,
``step``, ``best``, ``rng`` and ``history`` (one dict per epoch).
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path
from typing import Any

import torch
from torch import nn

from model.baselines import build_model
from model.config import ModelConfig
from model.data import DataConfig
from model.errors import DataError

FORMAT = "ost-sim-model"
VERSION = 1


def save(path: str | os.PathLike, model: nn.Module, data_cfg: DataConfig, **extra: Any) -> None:
    """Write a checkpoint atomically (temporary name, then rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    blob = {
        "format": FORMAT,
        "version": VERSION,
        "model_config": model.cfg.to_dict(),
        "data_config": dataclasses.asdict(data_cfg),
        "state_dict": model.state_dict(),
        **extra,
    }
    tmp = path.with_name(path.name + ".tmp")
    torch.save(blob, tmp)
    os.replace(tmp, path)


def read(path: str | os.PathLike) -> dict[str, Any]:
    """The checkpoint dict at ``path``; a missing file or one not written by
    ``model.train`` is a :class:`DataError` in one sentence."""
    path = Path(path)
    if not path.is_file():
        raise DataError(f"no checkpoint at {path}")
    try:
        blob = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as exc:  # torch raises many kinds on a foreign file
        raise DataError(
            f"{path} is not a readable torch checkpoint ({type(exc).__name__})"
        ) from None
    if not isinstance(blob, dict) or blob.get("format") != FORMAT:
        raise DataError(f"{path} is not a checkpoint written by model.train")
    return blob


def load_model(blob: dict[str, Any], expect: str | None = None) -> nn.Module:
    """The model a checkpoint dict describes, with its weights; ``expect`` a model name the
    checkpoint must hold."""
    cfg = ModelConfig.from_dict(blob["model_config"])
    if expect is not None and cfg.name != expect:
        raise DataError(f"the checkpoint holds model {cfg.name!r}, not {expect!r}")
    model = build_model(cfg)
    try:
        model.load_state_dict(blob["state_dict"])
    except RuntimeError:
        raise DataError(
            f"the checkpoint's weights do not fit model {cfg.name!r} as this version builds it"
        ) from None
    return model


# Data config fields added since checkpoints were first written, with the value the code
# before them had (not today's default): such a checkpoint trains and scores as it did.
DATA_LEGACY = {"truth": "front"}


def data_config(blob: dict[str, Any], **overrides: Any) -> DataConfig:
    """The checkpoint's data config with ``overrides`` (e.g. another ``spec``)."""
    return DataConfig(**{**DATA_LEGACY, **blob["data_config"], **overrides})
