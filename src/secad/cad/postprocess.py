"""The paper's post-processing (section 4.3): duplicated, flat and empty cylinders go.

A cylinder whose half height is below the threshold, or whose sketch has no contour left after the
specks are dropped, is removed. Of two cylinders whose overlap coefficient |A ∩ B| / min(|A|, |B|)
exceeds the threshold, the smaller is removed. Volumes are estimated on a fixed grid of points in
the unit cube, with each cylinder's inside test taken from its rasterized sketch.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from secad.cad.contours import SketchGrid
from secad.shape_field import world_to_box


@dataclass
class Dropped:
    """A cylinder the conversion left out, and why."""

    index: int
    reason: str

    def as_dict(self) -> dict[str, object]:
        """As report.json lists it."""
        return {"index": self.index, "reason": self.reason}


def cube_points(resolution: int) -> np.ndarray:
    """Cell centres of a resolution^3 grid over [-0.5, 0.5]^3."""
    steps = (np.arange(resolution) + 0.5) / resolution - 0.5
    return np.stack(np.meshgrid(steps, steps, steps, indexing="ij"), axis=-1).reshape(-1, 3)


def cylinder_inside(
    points: np.ndarray, quaternion: np.ndarray, center: np.ndarray, half_height: float, grid: SketchGrid
) -> np.ndarray:
    """Which points lie in the cylinder: |z_box| <= h and the sketch pixel under them is inside."""
    local = world_to_box(points, quaternion, center)
    inside = np.abs(local[:, 2]) <= half_height
    inside[inside] = grid.inside(local[inside, :2])
    return inside


def overlap_coefficient(a: np.ndarray, b: np.ndarray) -> float:
    """|A and B| / min(|A|, |B|) of two inside masks (the paper's duplicate test)."""
    smaller = min(int(a.sum()), int(b.sum()))
    return float(np.logical_and(a, b).sum()) / smaller if smaller else 0.0


def drop_overlapping(insides: dict[int, np.ndarray], threshold: float) -> list[Dropped]:
    """Going from the largest cylinder down, drop each one whose overlap coefficient with a larger
    kept one exceeds `threshold`."""
    order = sorted(insides, key=lambda index: (-int(insides[index].sum()), index))
    kept: list[int] = []
    dropped: list[Dropped] = []
    for index in order:
        for other in kept:
            coefficient = overlap_coefficient(insides[index], insides[other])
            if coefficient > threshold:
                dropped.append(
                    Dropped(index, f"overlaps cylinder {other} (coefficient {coefficient:.3f} > {threshold})")
                )
                break
        else:
            kept.append(index)
    return dropped
