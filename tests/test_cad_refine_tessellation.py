"""The arc tolerances follow the input's own tessellation: measured on its bent edges
(`MeshSurface.tessellation`), they grow for a coarsely exported part so that its arcs stay arcs, and stay
as configured for a finely tessellated one."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
import trimesh

from cad_programs import empty_program
from secad.cad.refine.config import RefineConfig
from secad.cad.refine.refine import refine_program
from secad.cad.refine.surface import MeshSurface
from secad.data import geometry


def _surface(mesh: trimesh.Trimesh) -> MeshSurface:
    center, scale = geometry.normalization(mesh)
    return MeshSurface.from_input(mesh, center, scale)


def _tube(sections: int) -> trimesh.Trimesh:
    """A tube 30 tall, radii 10 and 6, its walls tessellated into `sections` strips."""
    return trimesh.creation.annulus(r_min=6.0, r_max=10.0, height=30.0, sections=sections)


def _curve_kinds(program: dict[str, Any]) -> list[str]:
    return [c["type"] for cylinder in program["cylinders"] for loop in cylinder["loops"] for c in loop["curves"]]


def test_a_cylinders_chords_are_measured() -> None:
    """24 strips: each chord spans 15 degrees, so it lies r (1 - cos 7.5 deg) from the arc; a box has no
    bent edge and measures nothing."""
    config = RefineConfig()
    mesh = trimesh.creation.cylinder(radius=10.0, height=30.0, sections=24)
    measured = _surface(mesh).tessellation(config)
    assert measured.turn_degrees == pytest.approx(15.0, abs=1e-6)
    assert measured.sagitta == pytest.approx(10.0 * (1 - np.cos(np.radians(7.5))) / 30.0, rel=1e-3)
    box = _surface(trimesh.creation.box((3.0, 2.0, 1.0))).tessellation(config)
    assert box.sagitta == 0.0 and box.turn_degrees == 0.0


def test_the_tolerances_grow_only_above_the_configured_ones() -> None:
    config = RefineConfig()
    fine = config.for_tessellation(1e-5, 3.0)
    assert fine.tessellation_sagitta == config.tessellation_sagitta and fine.corner_degrees == config.corner_degrees
    coarse = config.for_tessellation(0.01, 33.0)
    assert coarse.tessellation_sagitta == pytest.approx(config.sagitta_margin * 0.01)
    assert coarse.corner_degrees == pytest.approx(config.turn_margin * 33.0)


def test_a_coarsely_tessellated_tube_comes_back_as_two_circles() -> None:
    """32 strips leave the outer wall's chords 0.16 % of the part off its circle, past the configured
    sagitta: with the measured one the tube is one extrusion of two circles; with the configured one the
    outer circle is a polygon of lines (the inner wall's chords, 0.1 % off, pass either way)."""
    mesh = _tube(32)
    surface = _surface(mesh)
    measured = refine_program(empty_program(mesh), surface, RefineConfig())
    assert measured.report["tessellation"]["tessellation_sagitta"] > RefineConfig().tessellation_sagitta
    assert _curve_kinds(measured.program) == ["circle", "circle"]
    fixed = refine_program(empty_program(mesh), surface, RefineConfig(sagitta_margin=0.0))
    assert sorted(set(_curve_kinds(fixed.program))) == ["circle", "line"]


def test_a_section_across_a_coarse_cylinders_triangles_is_one_circle() -> None:
    """Where a section crosses the triangles of a coarsely tessellated cylinder whose strips are not
    planar (as CAD programs' STL writers leave them around a cross hole), its vertices lie anywhere
    from the circle to the chords' sagitta inside it and the ring turns back by a hair at some of
    them. With the measured tessellation that ring is one circle, between the cylinder and its chords;
    a dent twice the sagitta deep keeps it from being one."""
    from secad.cad.refine.fitting import fit_ring, turning_angles

    radius, strips = 0.1, 24  # normalized units: a bore of 6 in a part 60 across
    sagitta = radius * (1 - np.cos(np.pi / strips))  # of the tessellation's chords
    config = RefineConfig().for_tessellation(sagitta, 360.0 / strips)
    angles = np.linspace(0.0, 2 * np.pi, 4 * strips, endpoint=False)
    depth = np.random.default_rng(0).uniform(0.0, sagitta, len(angles))
    points = (radius - depth)[:, None] * np.stack([np.cos(angles), np.sin(angles)], axis=1)
    assert (turning_angles(points) < 0).any()
    curves = fit_ring(points, config).curves
    assert [curve["type"] for curve in curves] == ["circle"]
    assert radius - sagitta <= curves[0]["radius"] <= radius
    dented = points.copy()
    dented[10:14] *= 1 - 2 * sagitta / radius
    assert "circle" not in [curve["type"] for curve in fit_ring(dented, config).curves]


def test_an_outline_within_the_sagitta_of_the_inputs_box_is_no_overhang() -> None:
    """A disc's outline in a sketch frame turned 30 degrees about z: its box's corners lie outside
    the part, its vertices do not; and a circle that the coarse input's box falls short of by less
    than the sagitta (the margin) is not trimmed, while one beyond it is."""
    from shapely.geometry import MultiPolygon, Point

    from secad.cad.refine.assembly import Extrusion, reaches_out
    from secad.cad.refine.selection import ADD

    turn = np.radians(30.0)
    frame = np.array([[np.cos(turn), np.sin(turn), 0.0], [-np.sin(turn), np.cos(turn), 0.0], [0.0, 0.0, 1.0]])
    disc = MultiPolygon([Point(0.0, 0.0).buffer(0.4, quad_segs=64)])
    extrusion = Extrusion(ADD, frame, -0.2, 0.2, disc, ["section"], [])
    bounds = np.array([[-0.4, -0.4, -0.2], [0.4, 0.4, 0.2]])
    assert not reaches_out(extrusion, bounds, 1e-6)
    coarse = bounds * np.array([[0.99, 0.99, 1.0]])  # the coarse input's box, 0.004 inside the circle
    assert not reaches_out(extrusion, coarse, 0.005)
    assert reaches_out(extrusion, coarse, 0.001)
