"""Synthetic scans of a mesh: the point clouds a scanner would give, with its usual defects.

`synthetic_scan` samples the surface and then adds, each optionally: Gaussian noise, stray points,
a side the scanner never saw and a density that falls off across the part. The benchmark of point-cloud
input (`SCAN_VARIANTS`) is made of these.
"""

from __future__ import annotations

import numpy as np
import trimesh

from secad.errors import SecadError

SIDES = {"+x": (1, 0, 0), "-x": (-1, 0, 0), "+y": (0, 1, 0), "-y": (0, -1, 0), "+z": (0, 0, 1), "-z": (0, 0, -1)}
# A point is on the missing side when its normal is within 60 degrees of that side's direction.
MISSING_SIDE_COSINE = 0.5
# Stray points fill the bounding box grown by this share of the largest extent on every side.
OUTLIER_MARGIN = 0.05

# The variants of `secad bench scan`: name -> keyword arguments of `synthetic_scan`.
SCAN_VARIANTS: dict[str, dict] = {
    "uniform": {"noise": 0.0, "normals": True},
    "noise_0.25": {"noise": 0.0025, "normals": True},
    "noise_0.25_no_normals": {"noise": 0.0025, "normals": False},
    "noise_0.5": {"noise": 0.005, "normals": True},
    "noise_0.5_no_normals": {"noise": 0.005, "normals": False},
    "outliers_1": {"noise": 0.0025, "outliers": 0.01, "normals": False},
    "missing_side": {"noise": 0.0025, "missing_side": "-z", "normals": False},
    "uneven_density_10": {"noise": 0.0025, "density_ratio": 10.0, "normals": False},
}


def synthetic_scan(
    mesh: trimesh.Trimesh,
    *,
    points: int = 100_000,
    noise: float = 0.0025,
    outliers: float = 0.0,
    missing_side: str | None = None,
    normals: bool = True,
    density_ratio: float = 1.0,
    seed: int = 0,
) -> tuple[np.ndarray, np.ndarray | None]:
    """`points` points of a scan of `mesh` (its own units), and their normals when `normals`.

    - noise: standard deviation of isotropic Gaussian noise, as a share of the largest extent.
    - outliers: share of the points replaced by stray points uniform in the (slightly grown) bounding box.
    - missing_side: "+x", "-x", "+y", "-y", "+z" or "-z": every surface point whose normal faces that
      direction (within 60 degrees) is left out, as from a scanner that never looked from there.
    - density_ratio: the density falls off exponentially along x, the last point `density_ratio`
      times sparser than the first.
    Normals are the faces' own (a stray point gets a random one) and are not perturbed by the noise.
    """
    if points < 1:
        raise SecadError(f"points must be at least 1, got {points}")
    if not 0.0 <= outliers < 1.0 or noise < 0.0 or density_ratio < 1.0:
        raise SecadError("need 0 <= outliers < 1, noise >= 0 and density_ratio >= 1")
    if missing_side is not None and missing_side not in SIDES:
        raise SecadError(f"missing_side must be one of {', '.join(SIDES)}, got {missing_side!r}")
    rng = np.random.default_rng(seed)
    lower, upper = np.asarray(mesh.bounds, dtype=np.float64)
    extent = float((upper - lower).max())
    stray = int(round(outliers * points))
    wanted = points - stray
    kept_points, kept_normals = [], []
    have = 0
    draw = max(wanted, 1000)
    for _ in range(64):
        surface, face = trimesh.sample.sample_surface(mesh, draw, seed=rng)
        face_normals = np.asarray(mesh.face_normals)[face]
        keep = np.ones(len(surface), dtype=bool)
        if missing_side is not None:
            keep &= face_normals @ np.asarray(SIDES[missing_side], dtype=np.float64) <= MISSING_SIDE_COSINE
        if density_ratio > 1.0:
            along = (surface[:, 0] - lower[0]) / max(upper[0] - lower[0], 1e-300)
            keep &= rng.random(len(surface)) < density_ratio ** -along
        kept_points.append(surface[keep])
        kept_normals.append(face_normals[keep])
        have += int(keep.sum())
        if have >= wanted:
            break
        draw *= 2
    else:
        raise SecadError("the scan leaves out almost the whole surface (missing side or density too strict)")
    surface = np.concatenate(kept_points)[:wanted]
    surface_normals = np.concatenate(kept_normals)[:wanted]
    surface = surface + rng.normal(scale=noise * extent, size=surface.shape)
    margin = OUTLIER_MARGIN * extent
    strays = rng.uniform(lower - margin, upper + margin, size=(stray, 3))
    stray_normals = rng.normal(size=(stray, 3))
    stray_normals /= np.linalg.norm(stray_normals, axis=1, keepdims=True)
    all_points = np.concatenate([surface, strays])
    all_normals = np.concatenate([surface_normals, stray_normals])
    order = rng.permutation(len(all_points))
    return all_points[order], (all_normals[order] if normals else None)
