"""Extrusion-box head: one linear layer from z to each cylinder's rotation, centre and half-height."""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import nn

from secad.model.config import ModelConfig

BOX_PARAMETERS = 8  # quaternion (4) + centre (3) + half-height (1)


@dataclass
class Boxes:
    """Each cylinder's extrusion box: rotation, centre and half-height, per shape."""

    quaternion: torch.Tensor  # (B, N, 4) unit, (w, x, y, z)
    center: torch.Tensor  # (B, N, 3)
    half_height: torch.Tensor  # (B, N) positive


class BoxHead(nn.Module):
    """One linear layer from the shape code z to every cylinder's box (paper section 4.1)."""

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        self.num_cylinders = config.num_cylinders
        self.initial_half_height = config.initial_half_height
        self.linear = nn.Linear(config.latent_dim, config.num_cylinders * BOX_PARAMETERS)
        self.axis_aligned_init()

    @torch.no_grad()
    def axis_aligned_init(self) -> None:
        """Start the boxes axis-aligned, their extrusion axes cycling through z, x, y, centred, with the
        configured initial half-height.

        Sketch-extrude models are mostly built on the principal planes, so this is a better start for
        from-scratch fine-tuning than random rotations; the weights from z start small so the code
        perturbs rather than decides the initial boxes.
        """
        self.linear.weight.mul_(0.1)
        bias = self.linear.bias.view(self.num_cylinders, BOX_PARAMETERS)
        bias.zero_()
        half_turn = math.sqrt(0.5)
        axis_quaternions = ((1.0, 0.0, 0.0, 0.0), (half_turn, 0.0, half_turn, 0.0), (half_turn, half_turn, 0.0, 0.0))
        for index in range(self.num_cylinders):
            bias[index, 0:4] = torch.tensor(axis_quaternions[index % 3])
            bias[index, 7] = self.initial_half_height

    def forward(self, z: torch.Tensor) -> Boxes:
        return boxes_from_raw(self.linear(z), self.num_cylinders)


def boxes_from_raw(raw: torch.Tensor, num_cylinders: int) -> Boxes:
    """The box head's (B, N * 8) linear output as boxes."""
    raw = raw.reshape(raw.shape[0], num_cylinders, BOX_PARAMETERS)
    quaternion = torch.nn.functional.normalize(raw[..., 0:4], dim=-1, eps=1e-8)
    center = raw[..., 4:7]
    # |raw| rather than a squashing function: an optimizer step moves h as fast as the centre, where
    # a sigmoid would scale its gradient by at most 1/4 and slow fine-tuning of the heights.
    half_height = raw[..., 7].abs()
    return Boxes(quaternion=quaternion, center=center, half_height=half_height)


def quaternion_to_matrix(quaternion: torch.Tensor) -> torch.Tensor:
    """(..., 4) unit (w, x, y, z) -> (..., 3, 3) R with q * v * q^-1 = R v (as secad.shape_field)."""
    w, x, y, z = quaternion.unbind(-1)
    rows = [
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    ]  # fmt: skip
    return torch.stack(rows, dim=-1).reshape(*quaternion.shape[:-1], 3, 3)


def world_to_box(points: torch.Tensor, boxes: Boxes) -> torch.Tensor:
    """(B, P, 3) normalized points -> (B, N, P, 3) in each box frame: x_box = R (x - c)."""
    rotation = quaternion_to_matrix(boxes.quaternion)  # (B, N, 3, 3)
    offset = points[:, None, :, :] - boxes.center[:, :, None, :]  # (B, N, P, 3)
    return torch.einsum("bnij,bnpj->bnpi", rotation, offset)


def box_to_world(points_box: torch.Tensor, boxes: Boxes) -> torch.Tensor:
    """The inverse of `world_to_box`: (B, N, P, 3) box-frame points -> normalized points."""
    rotation = quaternion_to_matrix(boxes.quaternion)
    return torch.einsum("bnji,bnpj->bnpi", rotation, points_box) + boxes.center[:, :, None, :]
