"""The plain data that passes from a fine-tuned network to the CAD converter.

The model stage turns a fine-tuned state into a `ShapeField`; the CAD stage reads only this, so it can
be tested with analytic sketches and run without torch.

Conventions: coordinates are normalized (the input's bounding-box centre at the origin,
its largest extent 1, so the shape fits [-0.5, 0.5]^3). A point `x` in that space maps into the box
frame of a cylinder by x_box = q * (x - c) * q^-1 with the quaternion q = (w, x, y, z) (unit) and the
centre c; the cylinder is the sketch region {(u, v): s(u, v) < 0} of the box-frame xy-plane extruded
over -h <= z_box <= h. The inverse, box frame to normalized space, is x = q^-1 * x_box * q + c.
Input units are recovered as x_input = x * scale + center.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

SketchSDF = Callable[[np.ndarray], np.ndarray]
"""(M, 2) box-frame (x, y) points -> (M,) signed distances, negative inside the sketch."""

OccupancyField = Callable[[np.ndarray], np.ndarray]
"""(M, 3) normalized points -> (M,) occupancy in [0, 1] of the whole shape."""


@dataclass
class ExtrusionField:
    """One learned sketch-extrude cylinder."""

    quaternion: np.ndarray  # (4,) w, x, y, z; world -> box frame as in the module docstring
    center: np.ndarray  # (3,) box centre in normalized coordinates
    half_height: float  # h: the cylinder spans -h..h along the box z axis
    sketch_sdf: SketchSDF


@dataclass
class ShapeField:
    """A whole learned shape: its cylinders and how to map it back to the input's units."""

    name: str
    cylinders: list[ExtrusionField]
    center: np.ndarray = field(default_factory=lambda: np.zeros(3))  # normalization centre (input units)
    scale: float = 1.0  # normalization scale: the input's largest bounding-box extent
    occupancy: OccupancyField | None = None  # the network's union occupancy, for marching cubes
    # (2, 3) lower and upper corner of the input's bounding box, normalized; None when not known
    bounds: np.ndarray | None = None


def quaternion_to_matrix(quaternion: np.ndarray) -> np.ndarray:
    """Rotation matrix R of a (w, x, y, z) quaternion, so that q * v * q^-1 = R @ v."""
    w, x, y, z = np.asarray(quaternion, dtype=np.float64) / np.linalg.norm(quaternion)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def world_to_box(points: np.ndarray, quaternion: np.ndarray, center: np.ndarray) -> np.ndarray:
    """x_box = q * (x - c) * q^-1 for each row of `points` (M, 3)."""
    rotation = quaternion_to_matrix(quaternion)
    return (np.asarray(points) - np.asarray(center)) @ rotation.T


def box_to_world(points: np.ndarray, quaternion: np.ndarray, center: np.ndarray) -> np.ndarray:
    """The inverse of `world_to_box`: x = q^-1 * x_box * q + c."""
    rotation = quaternion_to_matrix(quaternion)
    return np.asarray(points) @ rotation + np.asarray(center)
