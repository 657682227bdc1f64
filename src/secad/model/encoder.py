"""3D CNN encoder: a voxel grid to the shape code z (paper section 4.1)."""

from __future__ import annotations

import torch
from torch import nn

from secad.model.config import ModelConfig


class VoxelEncoder(nn.Module):
    """Conv3d kernel 4, stride 2, padding 1 for all layers but the last (stride 1, no padding).

    A 64^3 grid shrinks 64 -> 32 -> 16 -> 8 -> 4 -> 1, so the last layer's channels are z.
    """

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        in_channels = 1
        last = len(config.encoder_channels) - 1
        for index, out_channels in enumerate(config.encoder_channels):
            stride, padding = (1, 0) if index == last else (2, 1)
            layers.append(nn.Conv3d(in_channels, out_channels, 4, stride=stride, padding=padding))
            layers.append(nn.LeakyReLU(0.01))
            in_channels = out_channels
        self.layers = nn.Sequential(*layers)
        self.latent_dim = config.latent_dim

    def forward(self, voxels: torch.Tensor) -> torch.Tensor:
        """(B, 1, R, R, R) voxels -> (B, latent_dim) codes."""
        return self.layers(voxels).reshape(voxels.shape[0], self.latent_dim)
