"""Equal circles on a bolt circle or a grid are a pattern: found within a tolerance, and written into
program.py as one `Circle` under `PolarLocations` or `GridLocations` (test_cad_script.py checks that
such a script builds the package's solid)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cad_programs import flange, grid_plate
from secad.cad.patterns import GridPattern, PolarPattern, circle_pattern, pattern_positions, placed_patterns
from secad.cad.script import render_script


def _bolt_circle(count: int, radius: float, start: float, center: tuple[float, float] = (0.0, 0.0)) -> np.ndarray:
    angles = np.radians(start) + 2 * math.pi * np.arange(count) / count
    return np.stack([center[0] + radius * np.cos(angles), center[1] + radius * np.sin(angles)], axis=1)


def test_a_bolt_circle_is_a_polar_pattern_and_places_its_circles_back() -> None:
    centers = _bolt_circle(6, 17.0, 30.0, center=(5.0, -2.0))[[3, 0, 5, 1, 4, 2]]  # any order
    pattern = circle_pattern(centers, 1e-6)
    assert isinstance(pattern, PolarPattern)
    assert (pattern.count, pattern.radius) == (6, pytest.approx(17.0))
    assert pattern.center == pytest.approx((5.0, -2.0))
    placed = pattern_positions(pattern)
    assert np.abs(placed[:, None, :] - centers[None]).max(axis=2).min(axis=1).max() < 1e-9


def test_uneven_or_off_circle_centres_are_no_pattern() -> None:
    centers = _bolt_circle(6, 17.0, 30.0)
    moved = centers.copy()
    moved[2] += (0.01, 0.0)
    assert circle_pattern(moved, 1e-3) is None
    assert circle_pattern(centers[:2], 1e-6) is None  # two circles are a pair, not a pattern
    assert isinstance(circle_pattern(moved, 0.05), PolarPattern)  # within a coarser tolerance


def test_a_full_grid_is_a_grid_pattern_and_one_missing_is_not() -> None:
    centers = np.array([(x, y) for y in (-8.0, 8.0) for x in (-20.0, 0.0, 20.0)])
    pattern = circle_pattern(centers, 1e-6)
    assert pattern == GridPattern((0.0, 0.0), pytest.approx(20.0), pytest.approx(16.0), 3, 2)
    assert circle_pattern(centers[1:], 1e-6) is None


def test_program_py_draws_a_pattern_once() -> None:
    script = render_script(flange(), title="flange")
    assert "with PolarLocations(17.0, 6, start_angle=30.0, rotate=False):" in script
    assert script.count("Circle(") == 3  # the disc, the bore and the pattern's one hole
    script = render_script(grid_plate(), title="grid plate")
    assert "with GridLocations(20.0, 16.0, 3, 2):" in script
    assert script.count("Circle(") == 1


def test_the_start_angle_is_the_least_and_shortest() -> None:
    centers = _bolt_circle(6, 17.0, 30.0 + 1e-8)[[4, 2, 0, 1, 3, 5]]
    pattern = circle_pattern(centers, 1e-6)
    assert isinstance(pattern, PolarPattern) and pattern.start_degrees == 30.0
    pattern = circle_pattern(_bolt_circle(5, 10.0, -100.0), 1e-6)
    assert isinstance(pattern, PolarPattern) and pattern.start_degrees == pytest.approx(44.0)


def test_circles_near_a_pattern_are_placed_on_it() -> None:
    made = flange()
    rng = np.random.default_rng(3)
    for loop in made["cylinders"][0]["loops"][2:]:  # the six bolt holes, off by up to 0.003
        loop["curves"][0]["center"] = list(np.add(loop["curves"][0]["center"], rng.uniform(-0.003, 0.003, 2)))
        loop["curves"][0]["radius"] += float(rng.uniform(-0.003, 0.003))
    assert "PolarLocations" not in render_script(made, title="flange")  # the writer allows 2e-4
    placed, found = placed_patterns(made["cylinders"][0], 0.01, lambda length: round(length, 1))
    assert found == 1
    script = render_script({**made, "cylinders": [placed]}, title="flange")
    assert "with PolarLocations(17.0, 6, start_angle=30.0, rotate=False):" in script
    assert "RADIUS_0_2 = 3.0\n" in script
    assert placed_patterns(made["cylinders"][0], 1e-4)[1] == 0  # beyond the tolerance: left alone


def test_a_flange_mesh_comes_back_with_its_bolt_circle() -> None:
    pytest.importorskip("build123d")
    import trimesh
    from build123d import Align, BuildPart, Cylinder, Mode, PolarLocations

    from cad_programs import empty_program
    from secad.cad.refine.config import RefineConfig
    from secad.cad.refine.refine import in_input_units, refine_program
    from secad.cad.refine.surface import MeshSurface
    from secad.data import geometry

    bottom = (Align.CENTER, Align.CENTER, Align.MIN)
    with BuildPart() as part:
        Cylinder(25.0, 5.0, align=bottom)
        Cylinder(8.0, 5.0, align=bottom, mode=Mode.SUBTRACT)
        with PolarLocations(17.0, 6, start_angle=30.0):
            Cylinder(3.0, 5.0, align=bottom, mode=Mode.SUBTRACT)
    vertices, triangles = part.part.tessellate(0.05, 0.5)
    mesh = trimesh.Trimesh(np.array([[v.X, v.Y, v.Z] for v in vertices]), np.asarray(triangles))
    center, scale = geometry.normalization(mesh)
    result = refine_program(empty_program(mesh), MeshSurface.from_input(mesh, center, scale), RefineConfig())
    typed = result.report["typed_dimensions"]
    assert typed["applied"] and typed["patterns"] == 1, typed
    script = render_script(in_input_units(result.program), title="flange")
    assert "with PolarLocations(17.0, 6, start_angle=30.0, rotate=False):" in script, script
    assert "= 3.0\n" in script and "= 8.0\n" in script
