"""Curved faces of tessellated inputs: cylinder axes from their normals, and facets that are no planes."""

from __future__ import annotations

import numpy as np
import shapely
import trimesh
from shapely.geometry import Polygon

from secad.cad.refine.axes import candidate_axes, ruling_axes
from secad.cad.refine.config import RefineConfig
from secad.cad.refine.curved_faces import curved_facets, cylindrical_regions
from secad.cad.refine.surface import MeshSurface
from secad.data import geometry

TILTED = np.array([1.0, 2.0, 2.0]) / 3.0


def _prism(ring: np.ndarray, triangles: np.ndarray, height: float) -> trimesh.Trimesh:
    """The (N, 2) counterclockwise `ring`, its inside triangulated by the (T, 3) `triangles`,
    extruded along z by `height`."""
    count = len(ring)
    vertices = np.vstack([np.c_[ring, np.zeros(count)], np.c_[ring, np.full(count, height)]])
    around = np.arange(count)
    following = (around + 1) % count
    sides = np.vstack([np.c_[around, following, following + count], np.c_[around, following + count, around + count]])
    mesh = trimesh.Trimesh(vertices, np.vstack([triangles[:, ::-1], triangles + count, sides]))
    mesh.fix_normals()
    return mesh


def _convex_prism(ring: np.ndarray, height: float) -> trimesh.Trimesh:
    fan = np.c_[np.zeros(len(ring) - 2, dtype=np.int64), np.arange(1, len(ring) - 1), np.arange(2, len(ring))]
    return _prism(ring, fan, height)


def _coarse_cylinder() -> trimesh.Trimesh:
    angles = np.linspace(0.0, 2.0 * np.pi, 12, endpoint=False)
    return _convex_prism(0.2 * np.c_[np.cos(angles), np.sin(angles)], 0.9)


def _surface(mesh: trimesh.Trimesh) -> MeshSurface:
    center, scale = geometry.normalization(mesh)
    return MeshSurface.from_input(mesh, center, scale)


def _degrees(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.degrees(np.arccos(min(1.0, abs(float(a @ b) / np.linalg.norm(a) / np.linalg.norm(b))))))


def _regions(mesh: trimesh.Trimesh) -> list:
    surface = _surface(mesh)
    return cylindrical_regions(surface.mesh, surface.mesh.face_normals, surface.mesh.area_faces, 35.0, 0.5)


def test_the_normals_of_a_coarse_cylinder_give_its_axis() -> None:
    """Twelve strips of a tilted cylinder: one cylindrical region, the side, whose axis is the
    cylinder's to float precision. A sphere's normals leave every plane and a box's faces do not
    bend: neither has one."""
    cylinder = _coarse_cylinder()
    cylinder.apply_transform(trimesh.geometry.align_vectors([0, 0, 1], TILTED))
    regions = _regions(cylinder)
    assert len(regions) == 1
    assert _degrees(regions[0].axis, TILTED) < 1e-6
    side = 12 * 2 * 0.2 * np.sin(np.pi / 12) * 0.9  # the 12 strips' area
    assert abs(regions[0].area * cylinder.area - side) < 1e-9 * cylinder.area
    assert _regions(trimesh.creation.icosphere(subdivisions=3)) == []
    assert _regions(trimesh.creation.box([1.0, 0.6, 0.2])) == []


def test_the_strips_of_a_coarse_cylinder_are_facets_and_a_plates_sides_are_not() -> None:
    """A strip of a coarse cylinder is bent along both long sides and as wide as the strips beside
    it: a facet, no designer's plane, and the cylinder's only planar direction is its caps'. The flat
    sides of a plate with rounded corners are bent where the rounds join them, but far wider than
    the rounds' strips: planes."""
    cylinder = _coarse_cylinder()
    facets = curved_facets(cylinder, 0.5, 35.0, 3.0)
    side = np.abs(cylinder.face_normals[:, 2]) < 1e-9
    assert facets[side].all() and not facets[~side].any()
    directions = _surface(cylinder).planar_directions(0.5, 0.5, 35.0, 3.0)
    assert [tuple(np.round(d.direction, 9)) for d in directions] == [(0.0, 0.0, 1.0)]

    outline = shapely.buffer(Polygon([(0, 0), (1.0, 0), (1.0, 0.6), (0, 0.6)]), 0.1, quad_segs=4)
    plate = _convex_prism(np.asarray(outline.exterior.coords)[:-1][::-1 if not outline.exterior.is_ccw else 1], 0.3)
    facets = curved_facets(plate, 0.5, 35.0, 3.0)
    normals = plate.face_normals
    flat_sides = np.isclose(np.abs(normals[:, 0]), 1.0) | np.isclose(np.abs(normals[:, 1]), 1.0)
    rounds = (np.abs(normals[:, 2]) < 1e-9) & ~flat_sides
    assert flat_sides.any() and not facets[flat_sides].any()
    assert facets[rounds].mean() >= 0.5
    assert not facets[np.abs(normals[:, 2]) > 0.5].any()  # the top and the bottom


def test_a_shallow_arc_band_is_an_axis_by_its_area() -> None:
    """A band of radius 3 spanning 30 degrees turns little along its short length (its rulings fall
    short of `ruling_min_turning`), yet its two arc faces hold most of the surface: their normals
    give its axis, exactly, tilted off the world axes."""
    angles = np.radians(np.linspace(-15.0, 15.0, 16))
    outer = np.stack([3.0 * np.cos(angles), 3.0 * np.sin(angles)], axis=1)
    inner = np.stack([2.9 * np.cos(angles), 2.9 * np.sin(angles)], axis=1)[::-1]
    count = len(angles)
    outer_index, inner_index = np.arange(count - 1), 2 * count - 1 - np.arange(count - 1)
    strips = np.vstack([
        np.c_[outer_index, outer_index + 1, inner_index - 1], np.c_[outer_index, inner_index - 1, inner_index]
    ])
    band = _prism(np.vstack([outer, inner]), strips, 0.3)
    band.apply_transform(trimesh.geometry.align_vectors([0, 0, 1], TILTED))
    surface = _surface(band)
    config = RefineConfig()
    cone = config.direction_cluster_degrees
    rulings = [r for r in ruling_axes(surface, config) if _degrees(r.direction, TILTED) < cone]
    assert len(rulings) == 1
    assert rulings[0].turning < config.ruling_min_turning
    assert rulings[0].area > 0.5
    assert _degrees(rulings[0].direction, TILTED) < 1e-6
    assert any(_degrees(axis.normal, TILTED) < 1e-6 for axis in candidate_axes(surface, config))

