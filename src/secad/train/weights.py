"""Shipped pre-trained weights: exporting a training checkpoint as a small file, and finding the default.

A weights file is an ordinary `secad-checkpoint` (so every reader of checkpoints reads it, with the
same checks) without the optimizer and RNG state, its tensors stored in bf16 or fp32. Loading copies
them into the fp32 parameters of a freshly built network of the file's own config.
"""

from __future__ import annotations

import importlib.resources
import logging
import os
from pathlib import Path
from typing import Any

import torch

from secad.errors import SecadError
from secad.train.checkpoints import checkpoint_model_config, read_checkpoint, save_checkpoint

log = logging.getLogger(__name__)

WEIGHTS_ENV = "SECAD_WEIGHTS"  # a path to use instead of the shipped weights; "none" for initialization
SHIPPED_WEIGHTS_NAME = "secad-f360.pt"
IMAGE_WEIGHTS_ENV = "SECAD_IMAGE_WEIGHTS"  # a path to use instead of the shipped image-encoder weights
SHIPPED_IMAGE_WEIGHTS_NAME = "secad-f360-image.pt"
STORAGE_DTYPES = {"bf16": torch.bfloat16, "fp16": torch.float16, "fp32": torch.float32}


def shipped_weights_path() -> Path:
    """secad/weights/secad-f360.pt, package data of the installed package (a wheel, or a clone's
    editable install alike)."""
    return Path(str(importlib.resources.files("secad").joinpath("weights", SHIPPED_WEIGHTS_NAME)))


def default_weights() -> Path | None:
    """The weights `secad reconstruct` uses when none are named: $SECAD_WEIGHTS when set ("none" meaning
    initialization), else the shipped file. An installation without it (built without its package
    data) starts from the initialization, and says so: minutes of fine-tuning per shape instead of
    seconds, and no proposal from the network."""
    chosen = os.environ.get(WEIGHTS_ENV)
    if chosen is not None:
        return None if chosen.strip().lower() in ("", "none") else Path(chosen)
    shipped = shipped_weights_path()
    if shipped.is_file():
        return shipped
    log.warning("the shipped weights %s are missing from this installation: the network starts from its "
                "initialization (name weights with --weights or $%s)", shipped, WEIGHTS_ENV)
    return None


def resolve_weights(weights: str | Path | None) -> Path | None:
    """A `--weights` value: None picks the default, "none" asks for initialization, else a path."""
    if weights is None:
        return default_weights()
    if str(weights).strip().lower() == "none":
        return None
    return Path(weights)


def image_weights_path(weights: str | Path | None) -> Path | None:
    """The image-encoder weights an `--image-weights` value names: the value, else $SECAD_IMAGE_WEIGHTS,
    else the shipped file; None when there are none."""
    if weights is not None:
        return Path(weights)
    chosen = os.environ.get(IMAGE_WEIGHTS_ENV)
    if chosen:
        return Path(chosen)
    shipped = Path(str(importlib.resources.files("secad").joinpath("weights", SHIPPED_IMAGE_WEIGHTS_NAME)))
    return shipped if shipped.is_file() else None


def resolve_image_weights(weights: str | Path | None) -> Path:
    """`image_weights_path`, or an error saying how to get image-encoder weights."""
    path = image_weights_path(weights)
    if path is None:
        raise SecadError(f"no image-encoder weights: this installation ships none ({SHIPPED_IMAGE_WEIGHTS_NAME}); "
                         f"train them with `secad train-image` and name them with --image-weights or "
                         f"${IMAGE_WEIGHTS_ENV}")
    return path


def export_weights(
    checkpoint: str | Path, out_path: str | Path, dtype: str = "bf16", notes: dict[str, Any] | None = None
) -> dict[str, Any]:
    """Write the model of a training checkpoint (last.pt or best.pt) as a weights file; returns its
    summary (config, step, parameter count, bytes)."""
    if dtype not in STORAGE_DTYPES:
        raise SecadError(f"unknown storage dtype {dtype!r}; choose one of {', '.join(STORAGE_DTYPES)}")
    data = read_checkpoint(checkpoint)
    config = checkpoint_model_config(checkpoint, data)
    storage = STORAGE_DTYPES[dtype]
    model = {
        key: tensor.to(storage) if tensor.is_floating_point() else tensor for key, tensor in data["model"].items()
    }
    payload = {
        "model_config": config.to_dict(),
        "model": model,
        "step": int(data["step"]),
        "epoch": int(data.get("epoch", 0)),
        "train_config": data.get("train_config", {}),
        "best_metric": float(data.get("best_metric", float("nan"))),
        "storage_dtype": dtype,
        "notes": {str(k): str(v) for k, v in (notes or {}).items()},
    }
    save_checkpoint(out_path, payload)
    return {
        "model_config": config.to_dict(),
        "step": payload["step"],
        "parameters": sum(t.numel() for t in model.values()),
        "bytes": Path(out_path).stat().st_size,
        "storage_dtype": dtype,
    }
