"""A prepared shape, what every stage after preparation reads, and the seed each shape is sampled with.

Both kinds of input (`secad.data.prepare` for meshes, `secad.data.scan` for point clouds) make one,
so it lives apart from either.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass

import numpy as np


@dataclass
class PreparedShape:
    """One shape as the network and the evaluation consume it (normalized coordinates)."""

    name: str
    voxels: np.ndarray  # uint8 (R, R, R), indexed [x, y, z]
    points: np.ndarray  # float32 (P, 3)
    occupancy: np.ndarray  # uint8 (P,), 1 inside
    surface_points: np.ndarray  # float32 (S, 3)
    surface_normals: np.ndarray  # float32 (S, 3)
    center: np.ndarray  # float64 (3,), input units
    scale: float  # input units per normalized unit
    # How the shape was prepared (input kind, cleaning, inside test), for report.json; None when unknown
    preparation: dict | None = None


ARRAY_FIELDS = ("voxels", "points", "occupancy", "surface_points", "surface_normals", "center")


def shape_seed(name: str, seed: int) -> int:
    """A per-shape seed that does not depend on the order or the process shapes are done in."""
    digest = hashlib.sha256(f"{seed}:{name}".encode()).digest()
    return int.from_bytes(digest[:8], "little")
