"""Checkpoints: written atomically, read with `weights_only=True`, checked against the model."""

from __future__ import annotations

import pickle
import zipfile
from pathlib import Path
from typing import Any

import torch
from torch import nn

from secad.atomic import atomic_torch_save
from secad.errors import InputError
from secad.model.config import ModelConfig

CHECKPOINT_FORMAT = "secad-checkpoint"
FINETUNED_FORMAT = "secad-finetuned"
FORMAT_VERSION = 1


def save_checkpoint(path: str | Path, payload: dict[str, Any]) -> None:
    """Write `payload` (plain dicts, numbers, strings and tensors) with the checkpoint format tags."""
    atomic_torch_save({"format": CHECKPOINT_FORMAT, "format_version": FORMAT_VERSION, **payload}, path)


def read_torch_file(path: str | Path, expected_format: str) -> dict[str, Any]:
    """Load a file written by this package, with clear errors for missing, corrupt or foreign files."""
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "no such checkpoint file")
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except (RuntimeError, EOFError, pickle.UnpicklingError, zipfile.BadZipFile, ValueError, OSError) as error:
        raise InputError(path, f"corrupt or truncated checkpoint ({type(error).__name__})") from error
    if not isinstance(data, dict) or data.get("format") != expected_format:
        raise InputError(path, f"not a {expected_format} file (written by another program or model?)")
    if data.get("format_version") != FORMAT_VERSION:
        raise InputError(path, f"unsupported format version {data.get('format_version')!r}")
    return data


def read_checkpoint(path: str | Path) -> dict[str, Any]:
    data = read_torch_file(path, CHECKPOINT_FORMAT)
    for key in ("model_config", "model", "step"):
        if key not in data:
            raise InputError(path, f"checkpoint lacks {key!r}")
    return data


def checkpoint_model_config(path: str | Path, data: dict[str, Any]) -> ModelConfig:
    try:
        return ModelConfig.from_dict(data["model_config"])
    except Exception as error:  # noqa: BLE001 - any malformed config is the file's fault
        raise InputError(path, f"invalid model config in checkpoint ({error})") from error


def load_module_state(module: nn.Module, state: dict[str, torch.Tensor], path: str | Path, what: str) -> None:
    """`load_state_dict` with strict key and shape checks that name the file."""
    expected = module.state_dict()
    missing = sorted(set(expected) - set(state))
    unexpected = sorted(set(state) - set(expected))
    if missing or unexpected:
        raise InputError(
            path, f"the {what} weights do not match this model (missing {missing[:3]}, unexpected {unexpected[:3]})"
        )
    for key, tensor in expected.items():
        if not isinstance(state[key], torch.Tensor) or state[key].shape != tensor.shape:
            got = tuple(state[key].shape) if isinstance(state[key], torch.Tensor) else type(state[key]).__name__
            raise InputError(path, f"the {what} weight {key!r} has shape {got}, the model needs {tuple(tensor.shape)}")
    module.load_state_dict(state)
