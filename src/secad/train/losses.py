"""The training objective: reconstruction MSE + lambda * sketch loss (paper section 4.2)."""

from __future__ import annotations

from dataclasses import dataclass

import torch

from secad.model.extrusion import occupancy_from_sdf
from secad.model.network import NetworkOutput


@dataclass
class Losses:
    total: torch.Tensor
    reconstruction: torch.Tensor
    sketch: torch.Tensor


def reconstruction_loss(occupancy: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    return torch.mean((occupancy - target) ** 2)


def sketch_loss(output: NetworkOutput, target: torch.Tensor, eta: float) -> torch.Tensor:
    """Sum over sketches of the mean squared error between the sketch's 2D occupancy at each point's
    projection and that point's target occupancy, over the points inside the extrusion box (|z| <= h).

    Averaged over the shapes of the batch. `target` is (B, P).
    """
    sketch_occupancy = occupancy_from_sdf(output.sketch_sdf, eta)  # (B, N, P)
    inside_box = (output.z_box.abs() <= output.boxes.half_height[..., None]).to(sketch_occupancy.dtype)
    squared_error = (sketch_occupancy - target[:, None, :]) ** 2
    per_sketch = (squared_error * inside_box).sum(-1) / inside_box.sum(-1).clamp(min=1.0)  # (B, N)
    return per_sketch.sum(-1).mean()


def secad_loss(output: NetworkOutput, target: torch.Tensor, eta: float, sketch_weight: float) -> Losses:
    reconstruction = reconstruction_loss(output.occupancy, target)
    sketch = sketch_loss(output, target, eta)
    return Losses(reconstruction + sketch_weight * sketch, reconstruction, sketch)


def occupancy_iou(occupancy: torch.Tensor, target: torch.Tensor, threshold: float = 0.5) -> float:
    """Intersection over union of the predicted and target inside sets."""
    predicted = occupancy >= threshold
    truth = target >= 0.5
    union = (predicted | truth).sum().item()
    return 1.0 if union == 0 else (predicted & truth).sum().item() / union
