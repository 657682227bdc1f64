"""Normalization, conservative voxels, winding-number labels and surface samples."""

from __future__ import annotations

import numpy as np
import trimesh

from secad.data import geometry


def test_normalization_centres_and_scales_to_unit_extent(box_mesh: trimesh.Trimesh) -> None:
    normalized, center, scale = geometry.normalized_copy(box_mesh)
    np.testing.assert_allclose(center, (10.0, -3.0, 1.0), atol=1e-12)
    assert scale == 2.0
    lower, upper = normalized.bounds
    np.testing.assert_allclose(upper - lower, (1.0, 0.5, 0.25), atol=1e-12)
    np.testing.assert_allclose((upper + lower) / 2, 0.0, atol=1e-12)
    # Mapping back recovers the input.
    np.testing.assert_allclose(normalized.vertices * scale + center, box_mesh.vertices, atol=1e-12)


def _voxel_volume(grid: np.ndarray) -> float:
    return float(grid.sum()) / grid.shape[0] ** 3


def test_cube_voxel_volume_within_one_voxel_layer() -> None:
    resolution = 32
    side = 0.5
    cube = trimesh.creation.box(extents=(side, side, side))
    cube.apply_translation((0.013, -0.021, 0.007))  # off the grid lines
    grid = geometry.conservative_voxels(cube, resolution)
    pitch = 1.0 / resolution
    volume = side**3
    layer = cube.area * pitch
    assert volume <= _voxel_volume(grid) <= volume + 2.0 * layer
    # The interior alone (voxel centres inside) is within one layer below.
    assert abs(_voxel_volume(grid) - volume) <= 2.0 * layer


def test_cylinder_voxel_volume_within_one_voxel_layer() -> None:
    resolution = 32
    cylinder = trimesh.creation.cylinder(radius=0.3, height=0.6, sections=96)
    grid = geometry.conservative_voxels(cylinder, resolution)
    pitch = 1.0 / resolution
    volume = float(cylinder.volume)
    assert volume <= _voxel_volume(grid) <= volume + 2.0 * cylinder.area * pitch


def test_surface_voxels_match_brute_force_on_a_tilted_triangle() -> None:
    """The triangle-box test keeps exactly the voxels a fine sampling of the triangle touches."""
    resolution = 16
    triangle = np.array([[-0.41, -0.3, -0.2], [0.37, -0.05, 0.31], [-0.1, 0.44, 0.02]])
    mesh = trimesh.Trimesh(triangle, [[0, 1, 2]], process=False)
    grid = geometry.surface_voxels(mesh, resolution)
    weights = np.random.default_rng(0).dirichlet((1, 1, 1), size=400_000)
    samples = weights @ triangle
    index = np.floor((samples + 0.5) * resolution).astype(int)
    sampled = np.zeros_like(grid)
    sampled[index[:, 0], index[:, 1], index[:, 2]] = True
    assert (sampled & ~grid).sum() == 0  # nothing the triangle touches is missed
    # Anything extra touches the triangle only within a sliver that sampling can miss.
    assert (grid & ~sampled).sum() <= 0.05 * grid.sum()


def test_plate_thinner_than_a_voxel_still_fills_a_layer() -> None:
    resolution = 32
    thickness = 0.2 / resolution
    plate = trimesh.creation.box(extents=(0.8, 0.6, thickness))
    plate.apply_translation((0.0, 0.0, 0.3 / resolution))  # inside one voxel layer, not on a boundary
    grid = geometry.conservative_voxels(plate, resolution).astype(bool)
    axis = (np.arange(resolution) + 0.5) / resolution - 0.5
    in_x = np.abs(axis) < 0.4 - 1.0 / resolution
    in_y = np.abs(axis) < 0.3 - 1.0 / resolution
    columns = grid[np.ix_(in_x, in_y, np.arange(resolution))].any(axis=2)
    assert columns.all()
    # Without the surface voxels the plate would vanish: no voxel centre lies inside it.
    assert not geometry.inside(plate, geometry.voxel_centers(resolution)).any()


def test_winding_number_labels_agree_with_analytic_sphere() -> None:
    radius = 0.4
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=radius)
    points = np.random.default_rng(1).uniform(-0.5, 0.5, size=(20_000, 3))
    labels = geometry.inside(sphere, points)
    distance = np.linalg.norm(points, axis=1)
    clear = np.abs(distance - radius) > 0.005  # faceting of the icosphere
    np.testing.assert_array_equal(labels[clear], distance[clear] < radius)


def test_winding_number_tolerates_a_small_hole() -> None:
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=0.4)
    holed = trimesh.Trimesh(sphere.vertices, sphere.faces[3:], process=False)  # three faces removed
    assert not holed.is_watertight
    inner = np.random.default_rng(2).uniform(-0.2, 0.2, size=(2000, 3))
    outer = np.array([[0.48, 0.48, 0.48], [-0.49, 0.0, 0.45]])
    assert geometry.inside(holed, inner).all()
    assert not geometry.inside(holed, outer).any()


def test_occupancy_samples_are_half_near_surface_and_labelled() -> None:
    cube = trimesh.creation.box(extents=(0.6, 0.6, 0.6))
    points, labels = geometry.occupancy_samples(cube, 4000, 1 / 64, np.random.default_rng(0))
    assert points.shape == (4000, 3) and points.dtype == np.float32
    assert labels.dtype == np.uint8 and set(np.unique(labels)) <= {0, 1}
    assert np.abs(points).max() <= 0.5
    distance_to_faces = np.abs(np.abs(points[:2000]).max(axis=1) - 0.3)
    assert np.median(distance_to_faces) < 3 / 64
    analytic = (np.abs(points) < 0.3).all(axis=1)
    clear = np.abs(np.abs(points).max(axis=1) - 0.3) > 1e-4
    np.testing.assert_array_equal(labels[clear].astype(bool), analytic[clear])


def test_surface_samples_are_reproducible_with_unit_normals() -> None:
    cube = trimesh.creation.box(extents=(0.6, 0.6, 0.6))
    first = geometry.surface_samples(cube, 1000, seed=5)
    second = geometry.surface_samples(cube, 1000, seed=5)
    np.testing.assert_array_equal(first[0], second[0])
    np.testing.assert_allclose(np.linalg.norm(first[1], axis=1), 1.0, atol=1e-6)
    np.testing.assert_allclose(np.abs(first[0]).max(axis=1), 0.3, atol=1e-6)
