"""Seeded, area-uniform surface samples and the occupancy points of the evaluation.

Every random draw goes through a `numpy.random.Generator` built from the caller's seed, so that a
re-run of an evaluation gives the same numbers to the last bit.
"""

from __future__ import annotations

import numpy as np
import trimesh

# Distinct streams for the different point sets, so that changing one count does not shift another.
SURFACE_STREAM = 1
EDGE_STREAM = 2
OCCUPANCY_STREAM = 3


def generator(seed: int, stream: int) -> np.random.Generator:
    """The random generator of one sample stream of a seeded evaluation."""
    return np.random.default_rng([int(seed), int(stream)])


def sample_surface(mesh: trimesh.Trimesh, count: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """`count` points uniform by area on the mesh surface, with the unit normal of the face each lies on.

    Faces are drawn with probability proportional to their area, then a point uniform in the
    triangle (the square-root barycentric construction). Degenerate faces have zero area and are
    never drawn. The same mesh and generator state give the same points.
    """
    triangles = np.asarray(mesh.triangles, dtype=np.float64)
    edge_a = triangles[:, 1] - triangles[:, 0]
    edge_b = triangles[:, 2] - triangles[:, 0]
    cross = np.cross(edge_a, edge_b)
    double_area = np.linalg.norm(cross, axis=1)
    total = double_area.sum()
    if not total > 0:
        raise ValueError("mesh has no surface area to sample")
    cumulative = np.cumsum(double_area) / total
    face = np.searchsorted(cumulative, rng.random(count), side="right")
    face = np.minimum(face, len(triangles) - 1)
    r1 = np.sqrt(rng.random(count))
    r2 = rng.random(count)
    weight_a = (r1 * (1.0 - r2))[:, None]
    weight_b = (r1 * r2)[:, None]
    points = triangles[face, 0] + weight_a * edge_a[face] + weight_b * edge_b[face]
    with np.errstate(invalid="ignore", divide="ignore"):
        normals = cross[face] / double_area[face, None]
    return points, normals


def occupancy_points(count: int, rng: np.random.Generator, bounds: np.ndarray | None = None) -> np.ndarray:
    """`count` points uniform in the box `bounds` (2, 3): lower and upper corner; the normalized cube
    [-0.5, 0.5]^3 when None."""
    unit = rng.random((count, 3))
    if bounds is None:
        return unit - 0.5
    low, high = np.asarray(bounds, dtype=np.float64)
    return low + unit * (high - low)


def joint_bounds(*bounds: np.ndarray) -> np.ndarray:
    """The box (2, 3) that holds every given box (each (2, 3): lower and upper corner)."""
    stacked = np.asarray(bounds, dtype=np.float64)
    return np.stack([stacked[:, 0].min(axis=0), stacked[:, 1].max(axis=0)])
