"""2D CNN encoder: a framed grey picture of a part to the shape code z (paper section 5.4).

A ResNet of basic blocks (two 3x3 convolutions with batch norm and an identity or 1x1 shortcut), as in He
et al.'s ResNet-18, narrower and with one input channel: the renders are grey, and on a laptop CPU the
width sets the training time. It is trained from scratch to regress the frozen voxel encoder's code of
the same shape, so its output is decoded by the voxel network's own box and sketch heads.
"""

from __future__ import annotations

import torch
from torch import nn

from secad.model.config import ImageEncoderConfig


class BasicBlock(nn.Module):
    """Two 3x3 convolutions and a shortcut; the first convolution strides when the stage shrinks."""

    def __init__(self, in_channels: int, out_channels: int, stride: int) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(in_channels, out_channels, 3, stride=stride, padding=1, bias=False)
        self.norm1 = nn.BatchNorm2d(out_channels)
        self.conv2 = nn.Conv2d(out_channels, out_channels, 3, padding=1, bias=False)
        self.norm2 = nn.BatchNorm2d(out_channels)
        self.shortcut: nn.Module = nn.Identity()
        if stride != 1 or in_channels != out_channels:
            self.shortcut = nn.Sequential(
                nn.Conv2d(in_channels, out_channels, 1, stride=stride, bias=False), nn.BatchNorm2d(out_channels)
            )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = torch.relu(self.norm1(self.conv1(x)))
        return torch.relu(self.norm2(self.conv2(y)) + self.shortcut(x))


class ImageEncoder(nn.Module):
    """(B, 1, S, S) framed grey images in [0, 1] -> (B, latent_dim) shape codes."""

    def __init__(self, config: ImageEncoderConfig) -> None:
        super().__init__()
        self.config = config
        first = config.stage_channels[0]
        # stride 4 before the first stage, as ResNet's 7x7 convolution and max pool
        self.stem = nn.Sequential(
            nn.Conv2d(1, first, 5, stride=2, padding=2, bias=False),
            nn.BatchNorm2d(first),
            nn.ReLU(),
            nn.MaxPool2d(3, stride=2, padding=1),
        )
        blocks: list[nn.Module] = []
        in_channels = first
        for stage, channels in enumerate(config.stage_channels):
            for block in range(config.blocks_per_stage):
                stride = 2 if stage > 0 and block == 0 else 1
                blocks.append(BasicBlock(in_channels, channels, stride))
                in_channels = channels
        self.stages = nn.Sequential(*blocks)
        self.head = nn.Linear(in_channels, config.latent_dim)
        for module in self.modules():
            if isinstance(module, nn.Conv2d):
                nn.init.kaiming_normal_(module.weight, mode="fan_out", nonlinearity="relu")
        for module in self.modules():
            # each residual branch starts as nothing: the block is its shortcut, which keeps a deep
            # stack trainable from the first step (Goyal et al., "zero-init residual")
            if isinstance(module, BasicBlock):
                nn.init.zeros_(module.norm2.weight)
        # the first prediction is the head's bias (the trainer sets it to the mean code), not noise as
        # large as the codes' own spread
        nn.init.zeros_(self.head.weight)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        # centred on the renders' white background: the background reads as 0 after the shift
        features = self.stages(self.stem(images - 1.0))
        return self.head(features.mean(dim=(2, 3)))
