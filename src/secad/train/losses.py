"""The training objective: reconstruction MSE + lambda * sketch loss (paper section 4.2)."""

from __future__ import annotations

from dataclasses import dataclass

import torch

from secad.model.extrusion import occupancy_from_sdf
from secad.model.network import NetworkOutput


@dataclass
class Losses:
    """The loss terms of a step: total, reconstruction and sketch."""

    total: torch.Tensor
    reconstruction: torch.Tensor
    sketch: torch.Tensor


def reconstruction_loss(
    occupancy: torch.Tensor, target: torch.Tensor, point_weights: torch.Tensor | None = None
) -> torch.Tensor:
    """Mean squared occupancy error; `point_weights` (like `target`) weigh each point's term."""
    squared_error = (occupancy - target) ** 2
    if point_weights is not None:
        squared_error = squared_error * point_weights
    return torch.mean(squared_error)


def sketch_loss(
    output: NetworkOutput, target: torch.Tensor, eta: float, point_weights: torch.Tensor | None = None
) -> torch.Tensor:
    """Sum over sketches of the mean squared error between the sketch's 2D occupancy at each point's
    projection and that point's target occupancy, over the points inside the extrusion box (|z| <= h).

    Averaged over the shapes of the batch. `target` is (B, P); `point_weights` (B, P) make each mean a
    weighted one.
    """
    sketch_occupancy = occupancy_from_sdf(output.sketch_sdf, eta)  # (B, N, P)
    inside_box = (output.z_box.abs() <= output.boxes.half_height[..., None]).to(sketch_occupancy.dtype)
    if point_weights is not None:
        inside_box = inside_box * point_weights[:, None, :]
    squared_error = (sketch_occupancy - target[:, None, :]) ** 2
    # Weighted mean over the points in the box; the floor keeps an empty box at zero, not NaN.
    per_sketch = (squared_error * inside_box).sum(-1) / inside_box.sum(-1).clamp(min=1e-6)  # (B, N)
    return per_sketch.sum(-1).mean()


def secad_loss(
    output: NetworkOutput,
    target: torch.Tensor,
    eta: float,
    sketch_weight: float,
    point_weights: torch.Tensor | None = None,
) -> Losses:
    """The paper's objective; `point_weights` (B, P) weigh each point (see `PointSampler.loss_weights`)."""
    reconstruction = reconstruction_loss(output.occupancy, target, point_weights)
    sketch = sketch_loss(output, target, eta, point_weights)
    return Losses(reconstruction + sketch_weight * sketch, reconstruction, sketch)


def occupancy_iou(occupancy: torch.Tensor, target: torch.Tensor, threshold: float = 0.5) -> float:
    """Intersection over union of the predicted and target inside sets."""
    predicted = occupancy >= threshold
    truth = target >= 0.5
    union = (predicted | truth).sum().item()
    return 1.0 if union == 0 else (predicted & truth).sum().item() / union
