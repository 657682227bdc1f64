"""Checkpoints: written atomically, read with `weights_only=True`, checked against the model."""

from __future__ import annotations

import dataclasses
import io
import math
import pickle
import zipfile
from pathlib import Path
from typing import Any

import torch
from torch import nn

from secad.atomic import atomic_open, remove_stale_temporaries
from secad.errors import InputError
from secad.model.config import ModelConfig

CHECKPOINT_FORMAT = "secad-checkpoint"
FINETUNED_FORMAT = "secad-finetuned"
FORMAT_VERSION = 1


def atomic_torch_save(obj: object, path: str | Path) -> None:
    """`torch.save` through a temporary file, so a killed process never leaves a truncated checkpoint.

    The checkpoint is serialized in memory first: torch's file writer reports a full disk as a bare
    RuntimeError, a plain write reports it as the OSError it is.
    """
    buffer = io.BytesIO()
    torch.save(obj, buffer)
    with atomic_open(path, "wb") as handle:
        handle.write(buffer.getbuffer())


def save_checkpoint(path: str | Path, payload: dict[str, Any]) -> None:
    """Write `payload` (plain dicts, numbers, strings and tensors) with the checkpoint format tags.

    A run killed while writing leaves its temporary behind; one process writes a run's checkpoints,
    one at a time, so once this one is in place any other temporary of the same file is such a leftover.
    """
    path = Path(path)
    atomic_torch_save({"format": CHECKPOINT_FORMAT, "format_version": FORMAT_VERSION, **payload}, path)
    remove_stale_temporaries(path.parent, path.name)


def read_torch_file(path: str | Path, expected_format: str) -> dict[str, Any]:
    """Load a file written by this package, with clear errors for missing, corrupt or foreign files."""
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "no such checkpoint file")
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except (RuntimeError, EOFError, pickle.UnpicklingError, zipfile.BadZipFile, ValueError, OSError) as error:
        raise InputError(path, f"corrupt or truncated checkpoint ({type(error).__name__})") from error
    except Exception as error:  # the weights-only unpickler fails in many ways on mangled bytes (IndexError, ...)
        raise InputError(path, f"corrupt checkpoint ({type(error).__name__}: {error})") from error
    format_tag = data.get("format") if isinstance(data, dict) else None
    if not isinstance(format_tag, str) or format_tag != expected_format:
        raise InputError(path, f"not a {expected_format} file (written by another program or model?)")
    version = data.get("format_version")
    if not isinstance(version, int) or isinstance(version, bool) or version != FORMAT_VERSION:
        raise InputError(path, f"unsupported format version {version!r}")
    return data


def read_checkpoint(path: str | Path) -> dict[str, Any]:
    """A training checkpoint, read with weights_only=True and checked; InputError naming the file otherwise."""
    data = read_torch_file(path, CHECKPOINT_FORMAT)
    for key in ("model_config", "model", "step"):
        if key not in data:
            raise InputError(path, f"checkpoint lacks {key!r}")
    return data


# The paper's network has about 8 million parameters; a config far beyond that is a hostile or broken
# file, and building the network for it would exhaust memory instead of giving an error.
MAX_PARAMETERS = 250_000_000


def model_parameter_count(config: ModelConfig) -> int:
    """An upper estimate of the network's parameters, computed without building it."""
    channels = (1, *config.encoder_channels)
    encoder = sum(64 * c_in * c_out + c_out for c_in, c_out in zip(channels, channels[1:], strict=False))
    width, hidden = config.sketch_width, config.sketch_layers - 2
    sketch = config.num_cylinders * ((config.latent_dim + 3) * width + hidden * (width + 1) * width + width + 1)
    box = (config.latent_dim + 1) * config.num_cylinders * 8
    return encoder + sketch + box


def checkpoint_model_config(path: str | Path, data: dict[str, Any]) -> ModelConfig:
    """The file's model config, checked for types and for a size the network can be built at."""
    raw = data.get("model_config")
    if not isinstance(raw, dict):
        raise InputError(path, "checkpoint has no model config")
    try:
        config = ModelConfig.from_dict(raw)
    except Exception as error:  # noqa: BLE001 - any malformed config is the file's fault
        raise InputError(path, f"invalid model config in checkpoint ({error})") from error
    for name, value in dataclasses.asdict(config).items():
        # bool is an int subclass; a float where an int belongs would fail deep inside torch.
        expected = type(getattr(ModelConfig, name, value))
        if expected is int and (not isinstance(value, int) or isinstance(value, bool) or value < 1):
            raise InputError(path, f"invalid model config in checkpoint ({name} = {value!r})")
        if expected is bool and not isinstance(value, bool):
            raise InputError(path, f"invalid model config in checkpoint ({name} = {value!r})")
        if expected is float and (not isinstance(value, (int, float)) or not math.isfinite(value)):
            raise InputError(path, f"invalid model config in checkpoint ({name} = {value!r})")
    if any(channel < 1 for channel in config.encoder_channels):
        raise InputError(path, f"invalid model config in checkpoint (encoder_channels = {config.encoder_channels})")
    parameters = model_parameter_count(config)
    if parameters > MAX_PARAMETERS:
        raise InputError(
            path, f"model config asks for about {parameters:.3g} parameters, more than {MAX_PARAMETERS:.3g}"
        )
    return config


def load_module_state(module: nn.Module, state: dict[str, torch.Tensor], path: str | Path, what: str) -> None:
    """`load_state_dict` with strict key and shape checks that name the file."""
    if not isinstance(state, dict):
        raise InputError(path, f"the {what} weights are a {type(state).__name__}, not a dict of tensors")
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
