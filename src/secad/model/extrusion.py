"""Differentiable extrusion of a 2D sketch SDF, occupancy conversion and the softmax union (sec. 4.1)."""

from __future__ import annotations

import torch


def extrusion_sdf(sketch_sdf: torch.Tensor, z_box: torch.Tensor, half_height: torch.Tensor) -> torch.Tensor:
    """SDF of the sketch extruded over -h <= z <= h (paper eq. 3).

    sdf = min(max(s, |z| - h), 0) + ||(max(s, 0), max(|z| - h, 0))||. `half_height` broadcasts
    against the point axes (e.g. (B, N, 1) against (B, N, P)).
    """
    height_distance = z_box.abs() - half_height
    inside = torch.clamp(torch.maximum(sketch_sdf, height_distance), max=0.0)
    # vector_norm's gradient at the zero vector is zero (not NaN), which matters on the box edges.
    outside = torch.linalg.vector_norm(
        torch.stack([torch.relu(sketch_sdf), torch.relu(height_distance)], dim=-1), dim=-1
    )
    return inside + outside


def occupancy_from_sdf(sdf: torch.Tensor, eta: float) -> torch.Tensor:
    """O = sigmoid(-eta * sdf) (paper eq. 4)."""
    return torch.sigmoid(-eta * sdf)


def union_occupancy(cylinder_occupancy: torch.Tensor, phi: float, detach_weights: bool = False) -> torch.Tensor:
    """O = sum_i softmax(phi * O)_i * O_i over the cylinder axis, dim 1 of (B, N, P) (paper eq. 5)."""
    weights = torch.softmax(phi * cylinder_occupancy, dim=1)
    if detach_weights:
        weights = weights.detach()
    return (weights * cylinder_occupancy).sum(dim=1)
