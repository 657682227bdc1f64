"""mc.obj: the surface of the learned field itself, by marching cubes, beside the CAD model.

It shows what the network learned before any CAD conversion. The 256^3 grid is evaluated from each
cylinder's sampled sketch grid (paper eqs. 3-5 with the sketch SDF interpolated from the grid), which
costs no network evaluation; a check on samples near the surface compares it with the network, and
where the two deviate the network itself is evaluated on a coarser grid.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch
import trimesh
from scipy.ndimage import map_coordinates
from skimage.measure import marching_cubes

from secad.cad import exporters
from secad.cad.convert import ConversionResult

# The model's own formulas, so that mc.obj cannot drift from what the network computes.
from secad.model.extrusion import extrusion_sdf, occupancy_from_sdf, union_occupancy
from secad.pipeline.field_mesh_config import FieldMeshConfig
from secad.shape_field import world_to_box

log = logging.getLogger(__name__)

OccupancyField = Callable[[np.ndarray], np.ndarray]


def occupancy_grid(occupancy: OccupancyField, resolution: int, chunk: int = 1 << 18) -> np.ndarray:
    """The field at the centres of a resolution^3 grid over [-0.5, 0.5]^3, indexed [i, j, k] = x, y, z,
    evaluated `chunk` points at a time so memory stays bounded."""
    steps = (np.arange(resolution) + 0.5) / resolution - 0.5
    values = np.empty(resolution**3, dtype=np.float32)
    flat_index = np.arange(resolution**3)
    for begin in range(0, resolution**3, chunk):
        index = flat_index[begin : begin + chunk]
        i, rest = np.divmod(index, resolution * resolution)
        j, k = np.divmod(rest, resolution)
        points = np.stack([steps[i], steps[j], steps[k]], axis=1)
        values[begin : begin + chunk] = np.asarray(occupancy(points), dtype=np.float32).reshape(-1)
    return values.reshape(resolution, resolution, resolution)


def sketch_grid_occupancy(
    boxes: list[tuple[np.ndarray, np.ndarray, float, Any]], eta: float, phi: float
) -> OccupancyField:
    """The network's union occupancy (paper eqs. 3-5) computed from each cylinder's sampled sketch
    grid instead of its MLP: the sketch SDF is bilinearly interpolated from the grid, which costs no
    network evaluation, so a 256^3 marching-cubes grid takes seconds instead of an hour on a CPU.
    `boxes` holds per cylinder (quaternion, centre, half height, SketchGrid)."""
    def occupancy(points: np.ndarray) -> np.ndarray:
        per_cylinder = []
        for quaternion, center, half_height, grid in boxes:
            local = world_to_box(points, quaternion, center)
            cols_rows = (local[:, :2] - grid.origin) / grid.pixel - 0.5
            sketch = map_coordinates(grid.values, [cols_rows[:, 1], cols_rows[:, 0]], order=1, mode="nearest")
            sdf = extrusion_sdf(
                torch.from_numpy(sketch), torch.from_numpy(local[:, 2]), torch.tensor(float(half_height))
            )
            per_cylinder.append(occupancy_from_sdf(sdf, eta))
        with torch.no_grad():
            return union_occupancy(torch.stack(per_cylinder)[None], phi)[0].numpy()

    return occupancy


def marching_cubes_mesh(
    occupancy: OccupancyField | np.ndarray, resolution: int, level: float = 0.5, chunk: int = 1 << 18
) -> Any | None:
    """The level-0.5 surface of the occupancy (a field, or its `occupancy_grid`) in normalized
    coordinates (closed at the cube's faces), or None if the field never crosses the level."""
    grid = occupancy if isinstance(occupancy, np.ndarray) else occupancy_grid(occupancy, resolution, chunk)
    if not (grid.min() < level < grid.max()):
        return None
    padded = np.pad(grid, 1, constant_values=0.0)  # closes the surface where the shape meets the cube
    vertices, faces, _, _ = marching_cubes(padded, level=level)
    vertices = (vertices - 1 + 0.5) / resolution - 0.5
    # marching cubes orients faces towards increasing values (inside); flip to point outward
    return trimesh.Trimesh(vertices, faces[:, ::-1], process=True)


def checked_occupancy_grid(
    fast: OccupancyField, exact: OccupancyField, resolution: int, samples: int = 2048, seed: int = 0
) -> tuple[np.ndarray, float]:
    """The fast field on the marching-cubes grid, and its largest deviation from the exact field on
    grid points near its level set and random ones (the check that the fast path is faithful)."""
    grid = occupancy_grid(fast, resolution)
    flat = grid.reshape(-1)
    generator = np.random.default_rng(seed)
    near = np.flatnonzero((flat > 0.05) & (flat < 0.95))
    chosen = np.concatenate(
        [
            generator.choice(near, min(samples, len(near)), replace=False) if len(near) else near,
            generator.choice(len(flat), samples // 2, replace=False),
        ]
    )
    i, rest = np.divmod(chosen, resolution * resolution)
    j, k = np.divmod(rest, resolution)
    steps = (np.arange(resolution) + 0.5) / resolution - 0.5
    points = np.stack([steps[i], steps[j], steps[k]], axis=1)
    deviation = float(np.abs(np.asarray(exact(points), dtype=np.float64).reshape(-1) - flat[chosen]).max())
    return grid, deviation


def write_field_mesh(
    result: ConversionResult,
    path: Path,
    config: FieldMeshConfig,
    *,
    eta: float,
    phi: float,
    units_factor: float,
    units_shift: np.ndarray,
) -> dict[str, Any]:
    """mc.obj of the learned field (the network's `eta` and `phi`), mapped to the output's units by
    x * units_factor + units_shift; returns what report.json says of it ("faces" when written)."""
    assert result.field.occupancy is not None
    boxes = [
        (cylinder.quaternion, cylinder.center, cylinder.half_height, result.field_grids[index])
        for index, cylinder in enumerate(result.field.cylinders)
        if index in result.field_grids
    ]
    summary: dict[str, Any] = {"resolution": config.resolution}
    values: np.ndarray | None = None
    if len(boxes) == len(result.field.cylinders):
        fast = sketch_grid_occupancy(boxes, eta, phi)
        values, deviation = checked_occupancy_grid(fast, result.field.occupancy, config.resolution)
        summary.update(source="sketch grids", max_deviation=round(deviation, 5))
        if deviation > config.max_deviation:
            log.warning("grid-based field deviates by %.3f from the network: mc.obj from the network", deviation)
            values = None
    if values is None:
        resolution = min(config.resolution, config.exact_resolution)
        values = occupancy_grid(result.field.occupancy, resolution)
        summary.update(source="network", resolution=resolution)
    mesh = marching_cubes_mesh(values, values.shape[0])
    if mesh is None:
        summary["skipped"] = "the field never crosses 0.5"
        return summary
    mesh.apply_scale(units_factor)
    mesh.apply_translation(units_shift)
    exporters.write_mesh(mesh, path)
    summary["faces"] = len(mesh.faces)
    return summary
