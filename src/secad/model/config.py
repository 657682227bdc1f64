"""Model hyper-parameters; the defaults are the paper's (section 4.1 and 4.4)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from secad.errors import SecadError

IMPLEMENTATIONS = ("fast", "reference")

# What a run may ask for: an implementation of the sketch heads, or "auto": the fast one where it is
# the faster (secad.model.network.resolve_impl).
IMPLEMENTATION_CHOICES = ("auto", *IMPLEMENTATIONS)

# The network's arithmetic (secad.model.network.SECADNet.precision).
PRECISIONS = ("bf16", "fp32")

# What a run may ask for: an arithmetic, or "auto": bf16 where the hardware has it, else fp32
# (secad.model.network.resolve_precision).
PRECISION_CHOICES = ("auto", *PRECISIONS)


@dataclass(frozen=True)
class ModelConfig:
    """SECAD-Net's architecture and the constants of its occupancy (the paper's by default)."""

    num_cylinders: int = 4  # N: extrusion cylinders, one sketch head each
    latent_dim: int = 256  # size of the shape code z
    sketch_layers: int = 4  # linear layers per sketch head, the last one giving the distance
    sketch_width: int = 512  # width of the hidden layers of a sketch head
    softplus_beta: float = 100.0
    sketch_init_radius: float = 0.25  # geometric initialization: the initial sketch is a disc of this radius
    eta: float = 150.0  # occupancy sharpness: O = sigmoid(-eta * sdf)
    phi: float = 25.0  # softmax union modulation (the authors' code uses 20)
    detach_union_weights: bool = False  # the authors' code detaches the softmax weights of the union
    encoder_channels: tuple[int, ...] = (32, 64, 128, 256, 256)
    voxel_resolution: int = 64
    initial_half_height: float = 0.5  # h of every box at initialization: the slab spans the unit cube

    def __post_init__(self) -> None:
        if self.num_cylinders < 1 or self.sketch_layers < 2 or self.sketch_width < 1:
            raise SecadError(f"invalid model config: {self}")
        if self.encoder_channels[-1] != self.latent_dim:
            raise SecadError(
                f"invalid model config: the last encoder channel count ({self.encoder_channels[-1]}) "
                f"must equal latent_dim ({self.latent_dim})"
            )
        expected_resolution = 4 * 2 ** (len(self.encoder_channels) - 1)
        if self.voxel_resolution != expected_resolution:
            raise SecadError(
                f"invalid model config: {len(self.encoder_channels)} encoder layers need voxels of "
                f"{expected_resolution}^3, not {self.voxel_resolution}^3"
            )

    def to_dict(self) -> dict[str, Any]:
        """As plain data, for checkpoints."""
        data = dataclasses.asdict(self)
        data["encoder_channels"] = list(self.encoder_channels)
        return data

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ModelConfig:
        """From a checkpoint's plain data; unknown keys are an error."""
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = set(data) - known
        if unknown:
            raise SecadError(f"unknown model config keys: {sorted(unknown)}")
        values = dict(data)
        if "encoder_channels" in values:
            values["encoder_channels"] = tuple(int(c) for c in values["encoder_channels"])
        return cls(**values)


def tiny_config(**overrides: Any) -> ModelConfig:
    """A small network of the same structure, for tests and quick experiments."""
    base: dict[str, Any] = dict(latent_dim=32, sketch_width=64, encoder_channels=(4, 8, 16, 32, 32))
    base.update(overrides)
    return ModelConfig(**base)


@dataclass(frozen=True)
class ImageEncoderConfig:
    """The single-view image encoder (paper section 5.4): a residual 2D CNN from a framed grey picture to
    the voxel encoder's shape code z, which the box and sketch heads then decode."""

    # pixels per side of the framed input (secad.data.images.frame_image): the renders are drawn at 128
    # and read at 64, which keeps a training epoch of the Fusion 360 train split within minutes on a
    # laptop CPU; the decoded extrusions are coarser than what 64 pixels show
    image_size: int = 64
    # Channels of the residual stages; each stage after the first halves the resolution. With the stem's
    # stride 4 a 128-pixel input leaves 4x4 cells for the last stage.
    stage_channels: tuple[int, ...] = (32, 64, 128, 256)
    blocks_per_stage: int = 2
    latent_dim: int = 256  # must equal the voxel network's ModelConfig.latent_dim

    def __post_init__(self) -> None:
        if self.image_size < 16 or not self.stage_channels or self.blocks_per_stage < 1 or self.latent_dim < 1:
            raise SecadError(f"invalid image encoder config: {self}")
        if any(channels < 1 for channels in self.stage_channels):
            raise SecadError(f"invalid image encoder config: stage channels {self.stage_channels}")

    def to_dict(self) -> dict[str, Any]:
        """As plain data, for checkpoints."""
        data = dataclasses.asdict(self)
        data["stage_channels"] = list(self.stage_channels)
        return data

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ImageEncoderConfig:
        """From a checkpoint's plain data; unknown keys are an error."""
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = set(data) - known
        if unknown:
            raise SecadError(f"unknown image encoder config keys: {sorted(unknown)}")
        values = dict(data)
        if "stage_channels" in values:
            values["stage_channels"] = tuple(int(c) for c in values["stage_channels"])
        return cls(**values)
