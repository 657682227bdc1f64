"""One run's settings, passed whole from the command line to reconstruct, batch and the benchmarks."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

from secad.cad.convert_config import ConvertConfig
from secad.cad.refine.config import RefineConfig
from secad.errors import ConfigError
from secad.pipeline.field_mesh_config import FieldMeshConfig
from secad.train.config import FinetuneConfig

SETTINGS_FORMAT = "secad-run"


@dataclass(frozen=True)
class PictureConfig:
    """How a picture's shape code becomes a model when it decodes to no solid.

    The image encoder's code of a picture can fall where the voxel network never put a shape, and the heads
    then draw empty sketches. Such a code is moved `shares` of the way, in turn, towards the code of the
    nearest training shape (the weights file keeps them), then of the next, `neighbours` in all, and the
    first that builds a valid solid is the model: at share 1 it is that training shape's own code, which the
    network drew as a solid. report.json's "image_encoder" says which code the model came from.
    """

    shares: tuple[float, ...] = (0.25, 0.5, 0.75, 1.0)
    neighbours: int = 3  # 0: keep the picture's own code, solid or not

    def __post_init__(self) -> None:
        if not self.shares or any(not 0.0 < share <= 1.0 for share in self.shares) or list(self.shares) != sorted(
                set(self.shares)):
            raise ConfigError("PictureConfig", "shares", f"must rise within (0, 1], not {self.shares!r}")
        if self.neighbours < 0:
            raise ConfigError("PictureConfig", "neighbours", f"must be 0 or more, not {self.neighbours!r}")


@dataclass(frozen=True)
class RunOptions:
    """Everything a reconstruction's result depends on, one config per stage.

    `weights`: the pre-trained weights to fine-tune from; None takes the shipped weights (or
    $SECAD_WEIGHTS), "none" the initialization.

    `image_weights`: the image encoder that reads a picture input (secad.pipeline.reconstruct.reconstruct_image); None
    takes $SECAD_IMAGE_WEIGHTS, else the shipped ones. `picture`: what becomes of a picture's code that
    decodes to no solid.

    `shape_timeout`: seconds one shape's reconstruction may take before its worker process is stopped
    and the shape fails with that reason (None: no limit, and a single shape or a one-worker batch
    runs in this process). It guards against the work that counts cannot bound (one OpenCascade
    boolean can run for many minutes); the default lies above the slowest shape that finished in any
    measured run (388 s, beside other jobs), so that it does not decide a result that the counts
    would have reached. It is not one of the `settings`: it changes no model.
    """

    weights: str | None = None
    image_weights: str | None = None
    finetune: FinetuneConfig = field(default_factory=FinetuneConfig)
    convert: ConvertConfig = field(default_factory=ConvertConfig)
    refine: RefineConfig = field(default_factory=RefineConfig)
    field_mesh: FieldMeshConfig = field(default_factory=FieldMeshConfig)
    picture: PictureConfig = field(default_factory=PictureConfig)
    shape_timeout: float | None = 600.0

    def __post_init__(self) -> None:
        if self.shape_timeout is not None and not self.shape_timeout > 0:
            raise ConfigError("RunOptions", "shape_timeout", f"must be positive or None, not {self.shape_timeout!r}")

    def settings(self) -> dict[str, Any]:
        """The settings as plain data with the defaults resolved (the weights file actually used, the
        fine-tune weighting and steps actually run): what a resumed batch must share with the run that
        made its folder."""
        from secad.train.weights import image_weights_path, resolve_weights

        weights = resolve_weights(self.weights)
        image_weights = image_weights_path(self.image_weights)
        pretrained = weights is not None
        finetune = dataclasses.asdict(self.finetune)
        finetune["weighting"] = self.finetune.weighting_for(pretrained)
        finetune["steps"] = self.finetune.steps_for(pretrained)
        return {
            "format": SETTINGS_FORMAT,
            "weights": None if weights is None else str(weights.resolve()),
            "image_weights": None if image_weights is None else str(image_weights.resolve()),
            "finetune": _json_ready(finetune),
            "convert": _json_ready(dataclasses.asdict(self.convert)),
            "refine": _json_ready(dataclasses.asdict(self.refine)),
            "field_mesh": _json_ready(dataclasses.asdict(self.field_mesh)),
            "picture": _json_ready(dataclasses.asdict(self.picture)),
        }


def _json_ready(value: Any) -> Any:
    """Tuples as lists, at any depth, so that settings read back from JSON compare equal to fresh ones."""
    if isinstance(value, dict):
        return {key: _json_ready(item) for key, item in value.items()}
    if isinstance(value, list | tuple):
        return [_json_ready(item) for item in value]
    return value
