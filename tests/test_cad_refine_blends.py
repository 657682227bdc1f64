"""report.json's blends: the faces of a part that no extrusion of its model has, named and measured."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
import trimesh

from secad.cad.refine.blends import fit_cylinder, fit_torus, oblique_mask
from secad.cad.refine.refine import refine_program
from secad.cad.refine.surface import MeshSurface
from secad.data import geometry


def _tessellated(part: Any) -> trimesh.Trimesh:
    vertices, triangles = part.tessellate(0.01, 0.1)
    return trimesh.Trimesh(np.array([[v.X, v.Y, v.Z] for v in vertices]), np.asarray(triangles))


def _block_with_rounded_edge() -> trimesh.Trimesh:
    """A 40 x 30 x 10 block whose top edge along x at y = 15 is rounded with radius 4."""
    from build123d import Axis, Box, BuildPart, fillet

    with BuildPart() as part:
        Box(40, 30, 10)
        fillet(part.edges().filter_by(Axis.X).sort_by(Axis.Z)[-1:].sort_by(Axis.Y)[-1], radius=4)
    return _tessellated(part.part)


def _disc(edge: str) -> trimesh.Trimesh:
    """A disc of radius 15 and height 10 whose top edge is rounded (radius 4) or chamfered (4 mm)."""
    from build123d import Axis, BuildPart, Cylinder, chamfer, fillet

    with BuildPart() as part:
        Cylinder(15, 10)
        top = part.edges().sort_by(Axis.Z)[-1]
        if edge == "round":
            fillet(top, radius=4)
        elif edge == "chamfer":
            chamfer(top, length=4)
    return _tessellated(part.part)


def _refined_blends(mesh: trimesh.Trimesh) -> dict[str, Any]:
    center, scale = geometry.normalization(mesh)
    surface = MeshSurface.from_input(mesh, center, scale)
    empty = {"cylinders": [], "normalization": {"center": center.tolist(), "scale": float(scale)}}
    return refine_program(empty, surface, units="input").report["blends"]


def test_a_disc_has_no_blends() -> None:
    blends = _refined_blends(_disc("none"))
    assert blends["count"] == 0 and blends["regions"] == [] and blends["area_share"] == 0


def test_a_rounded_edge_along_an_extrusion_is_an_arc_not_a_blend() -> None:
    """The block's rounded edge runs along x: extruded along x, its profile has the arc, exactly."""
    assert _refined_blends(_block_with_rounded_edge())["count"] == 0


def test_a_rounded_edge_across_the_caps_is_listed_with_how_far_the_model_steps_around_it() -> None:
    mesh = _disc("round")
    blends = _refined_blends(mesh)
    assert blends["count"] == 1 and blends["units"] == "input"
    region = blends["regions"][0]
    assert region["kind"] == "round on a circular edge"
    assert region["radius"] == pytest.approx(4.0, rel=0.05)
    assert region["ring_radius"] == pytest.approx(11.0, rel=0.02)
    assert abs(region["axis"][2]) == pytest.approx(1.0)
    # a quarter torus of tube radius 4 around a ring of radius 11
    area = 2 * np.pi * (11 * np.pi / 2 * 4 + 4 * 4)
    assert region["area_share"] == pytest.approx(area / mesh.area, rel=0.2)
    # the model steps around it: at most the round's own gap from the sharp corner, (sqrt 2 - 1) r
    assert 0 < region["max_deviation"] <= (np.sqrt(2) - 1) * 4 + 0.1
    assert region["centroid"][2] > 2


def test_a_chamfered_circular_edge_is_a_conical_blend() -> None:
    blends = _refined_blends(_disc("chamfer"))
    assert blends["count"] == 1
    region = blends["regions"][0]
    assert region["kind"] == "conical chamfer or draft" and region["radius"] is None
    assert abs(region["axis"][2]) == pytest.approx(1.0, abs=1e-3)
    assert region["normal_to_axis_degrees"] == pytest.approx(45.0, abs=1.0)


def test_walls_and_caps_of_every_axis_are_not_oblique() -> None:
    axes = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])
    normals = np.array([[0, 0, 1], [0, 1, 0], [1, 0, 0], [0.6, 0.0, 0.8], [0.6, 0.8, 0.0]])
    assert oblique_mask(normals, axes, 5.0).tolist() == [False, False, False, True, False]
    assert oblique_mask(normals, np.zeros((0, 3)), 5.0).all()


def test_a_cylinder_fit_gives_the_signed_radius() -> None:
    angles = np.linspace(0.0, np.pi / 2, 50)
    normals = np.stack([np.cos(angles), np.sin(angles), np.zeros_like(angles)], axis=1)
    points = np.array([1.0, 2.0, 0.0]) + 3.0 * normals + np.outer(np.linspace(0, 5, 50), [0, 0, 1])
    radius, residual = fit_cylinder(points, normals, np.array([0.0, 0.0, 1.0]))
    assert radius == pytest.approx(3.0) and residual < 1e-9
    radius, _ = fit_cylinder(points, -normals, np.array([0.0, 0.0, 1.0]))
    assert radius == pytest.approx(-3.0)


def test_a_torus_fit_gives_the_tube_and_ring_radii_wherever_the_axis_is() -> None:
    """A quarter torus (tube radius 2 around a ring of radius 9) about a vertical line through (3, -1)."""
    ring, tube = np.meshgrid(np.linspace(0, 2 * np.pi, 40, endpoint=False), np.linspace(0, np.pi / 2, 12))
    normals = np.stack([np.cos(tube) * np.cos(ring), np.cos(tube) * np.sin(ring), np.sin(tube)], axis=-1).reshape(-1, 3)
    centres = np.stack([9 * np.cos(ring), 9 * np.sin(ring), np.full_like(ring, 5.0)], axis=-1).reshape(-1, 3)
    points = centres + 2.0 * normals + np.array([3.0, -1.0, 0.0])
    radius, ring_radius, residual = fit_torus(points, normals, np.array([0.0, 0.0, 1.0]))
    assert radius == pytest.approx(2.0) and ring_radius == pytest.approx(9.0) and residual < 1e-9
    radius, _, _ = fit_torus(points, -normals, np.array([0.0, 0.0, 1.0]))
    assert radius == pytest.approx(-2.0)


def test_a_cone_takes_back_its_samples_square_to_another_axis() -> None:
    """A 45 degree chamfer round a z axis, in a part with a y axis too: where the cone faces +x and
    -x its normals are square to y, so those samples are no blend and the cone falls in two. Grown
    from one piece at its angle to z, it is the whole ring again, and the top face and the wall it
    joins stay out."""
    from secad.cad.refine.blends import grown_cone, regions

    rng = np.random.default_rng(0)
    turn, height = rng.uniform(0.0, 2 * np.pi, 3000), rng.uniform(0.0, 1.0, 3000)
    radial = np.stack([np.cos(turn), np.sin(turn), np.zeros(3000)], axis=1)
    cone = (0.10 - 0.02 * height)[:, None] * radial + np.c_[np.zeros((3000, 2)), 0.48 + 0.02 * height]
    cone_normals = (radial + [0.0, 0.0, 1.0]) / np.sqrt(2.0)
    top_radius = 0.08 * np.sqrt(rng.uniform(0.0, 1.0, 3000))[:, None]
    top = top_radius * radial + [0.0, 0.0, 0.5]
    wall = 0.10 * radial + np.c_[np.zeros((3000, 2)), 0.48 - 0.03 * height]
    points = np.vstack([cone, top, wall])
    normals = np.vstack([cone_normals, np.tile([0.0, 0.0, 1.0], (3000, 1)), radial])
    axes = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0]])
    oblique = np.flatnonzero(oblique_mask(normals, axes, 5.0))
    pieces = regions(points[oblique], 0.01, 10)
    assert len(pieces) == 2  # parted where the cone faces +x and -x
    grown = grown_cone(oblique[pieces[0]], points, normals, np.array([0.0, 0.0, 1.0]), 45.0, 0.01, 5.0)
    assert grown.tolist() == list(range(3000))
