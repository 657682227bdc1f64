"""mc.obj, the marching-cubes mesh of the learned field: the grid-based field against the exact one."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import trimesh

from secad.cad import contours
from secad.cad.convert import ConvertConfig, convert_field
from secad.pipeline.field_mesh import FieldMeshConfig, checked_occupancy_grid, sketch_grid_occupancy, write_field_mesh
from secad.shape_field import ExtrusionField, ShapeField, world_to_box


def stadium(points: np.ndarray) -> np.ndarray:
    clamped = points.copy()
    clamped[:, 0] = np.maximum(np.abs(clamped[:, 0]) - 0.2, 0.0)
    return np.linalg.norm(clamped, axis=1) - 0.1


def test_sketch_grid_occupancy_reproduces_the_union_formula() -> None:
    """The fast marching-cubes field equals the paper's union of extrusion occupancies."""
    eta, phi = 150.0, 25.0
    quaternion = np.array([np.cos(0.3), np.sin(0.3), 0.0, 0.0])
    center, half_height = np.array([0.05, 0.0, 0.0]), 0.2
    origin, side = contours.projected_square(quaternion, center)
    grid = contours.sample_sketch(stadium, origin, side, 256)

    def exact(points: np.ndarray) -> np.ndarray:
        local = world_to_box(points, quaternion, center)
        sketch, height = stadium(local[:, :2]), np.abs(local[:, 2]) - half_height
        sdf = np.minimum(np.maximum(sketch, height), 0) + np.hypot(np.maximum(sketch, 0), np.maximum(height, 0))
        return 1 / (1 + np.exp(eta * sdf))  # one cylinder: the softmax union is the identity

    fast = sketch_grid_occupancy([(quaternion, center, half_height, grid)], eta, phi)
    values, deviation = checked_occupancy_grid(fast, exact, 48)
    assert values.shape == (48, 48, 48)
    assert deviation < 0.02
    # a field the grids do not reproduce is caught by the same check
    _, unrelated = checked_occupancy_grid(fast, lambda points: 1.0 - exact(points), 48)
    assert unrelated > 0.5


def test_field_mesh_falls_back_to_the_network_when_the_grids_disagree(tmp_path: Path) -> None:
    def ball_occupancy(points: np.ndarray) -> np.ndarray:
        return 1.0 / (1.0 + np.exp(150.0 * (np.linalg.norm(points, axis=1) - 0.3)))

    field = ShapeField(
        name="analytic",
        cylinders=[ExtrusionField(np.array([1.0, 0, 0, 0]), np.zeros(3), 0.1, stadium)],
        occupancy=ball_occupancy,
    )
    result = convert_field(field, ConvertConfig(overlap_resolution=32))
    summary = write_field_mesh(
        result,
        tmp_path / "mc.obj",
        FieldMeshConfig(resolution=32),
        eta=150.0,
        phi=25.0,
        units_factor=2.0,
        units_shift=np.array([1.0, 0.0, 0.0]),
    )
    # the stadium's grid does not reproduce the (unrelated) ball, so mc.obj comes from the field itself
    assert summary["source"] == "network" and summary["faces"] > 0
    mesh = trimesh.load(tmp_path / "mc.obj")
    assert mesh.volume == pytest.approx(4 / 3 * np.pi * 0.6**3, rel=0.1)  # in the output's units
    assert mesh.centroid == pytest.approx([1.0, 0.0, 0.0], abs=0.02)
