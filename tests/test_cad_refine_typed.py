"""Typed dimensions (secad.cad.refine.typed_grid, .typed): the designer's grid read from a program's values, the
program snapped to it, and parts drawn in millimetres and in inches reconstructed with their numbers."""

from __future__ import annotations

import copy
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import trimesh

from cad_programs import empty_program
from secad.cad.program import round_program
from secad.cad.refine import typed, typed_grid
from secad.cad.refine.config import TypedDimensionsConfig
from secad.cad.refine.refine import in_input_units

CONFIG = TypedDimensionsConfig()
NO_DATUMS = [[("world origin", 0.0)]] * 3


def _estimate(positions: list[np.ndarray], diameters: np.ndarray, tolerance: float) -> typed_grid.Grid | None:
    return typed_grid.estimate_grid(positions, diameters, NO_DATUMS, tolerance, CONFIG)


def test_the_grid_of_a_part_typed_in_millimetres_is_half_a_millimetre() -> None:
    rng = np.random.default_rng(0)
    # millimetre input: positions on whole and half millimetres, read back to 1e-6 of a 100 mm part
    positions = [rng.integers(-100, 100, 12) * 0.5 + rng.normal(0, 1e-5, 12) for _ in range(3)]
    grid = _estimate(positions, np.array([6.0, 3.5]), tolerance=1e-3)
    assert grid is not None and grid.step == 0.5 and grid.unit == "mm"
    # one odd value does not make the grid finer
    positions[0] = np.append(positions[0], 12.37)
    grid = _estimate(positions, np.array([6.0, 3.5]), tolerance=1e-3)
    assert grid is not None and grid.step == 0.5


def test_the_grid_of_a_part_typed_in_inches_and_stored_in_centimetres() -> None:
    sixteenth = 2.54 / 16
    odd = np.array([1, 3, 5, 7, 9, 11, 13, 15, 17, 21])
    positions = [odd * sixteenth, odd[:5] * 2 * sixteenth, np.array([0.0, 4 * sixteenth])]
    grid = _estimate(positions, np.array([8 * sixteenth]), tolerance=1e-5)
    assert grid is not None and grid.label == "1/16 inch" and grid.unit == "cm"
    assert grid.step == pytest.approx(sixteenth, abs=1e-12)


def test_values_on_no_grid_give_none() -> None:
    rng = np.random.default_rng(1)
    positions = [rng.uniform(-50, 50, 20) for _ in range(3)]
    assert _estimate(positions, rng.uniform(1, 9, 5), tolerance=1e-4) is None
    assert _estimate([np.array([1.0]), np.array([]), np.array([])], np.array([2.0]), tolerance=1e-4) is None


def _plate_program(error: float) -> dict[str, Any]:
    """A 35 x 25 x 3 mm plate from (0, 0, 0) with a 5 mm hole 12.5 mm from two sides, in normalized
    units (centre of the box at the origin, largest extent 1), every number off by about `error` mm."""
    center, scale = np.array([17.5, 12.5, 1.5]), 35.0
    e = error

    def local(x: float, y: float) -> list[float]:
        return [(x - center[0]) / scale, (y - center[1]) / scale]

    corners = [(0 + e, 0 - e), (35 - e, 0 - e), (35 - e, 25 + e), (0 + e, 25 + e)]
    lines = [
        {"type": "line", "start": local(*corners[i]), "end": local(*corners[(i + 1) % 4])} for i in range(4)
    ]
    circle = {"type": "circle", "center": local(12.5 + e, 12.5 - e), "radius": (2.5 + e) / scale}
    return {
        "format": "secad-program",
        "version": 1,
        "units": "normalized",
        "normalization": {"center": center.tolist(), "scale": scale},
        "cylinders": [
            {
                "index": 0,
                "origin": [0.0, 0.0, e / scale],
                "rotation": [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
                "quaternion": [1.0, 0.0, 0.0, 0.0],
                "half_height": (1.5 + e) / scale,
                "loops": [
                    {"depth": 0, "operation": "add", "parent": None, "curves": lines},
                    {"depth": 1, "operation": "cut", "parent": 0, "curves": [circle]},
                ],
                "relations": [
                    {"type": "horizontal", "curves": [[0, 0]]},
                    {"type": "vertical", "curves": [[0, 1]]},
                    {"type": "horizontal", "curves": [[0, 2]]},
                    {"type": "vertical", "curves": [[0, 3]]},
                ],
            }
        ],
        "boolean": "union",
    }


def test_a_slightly_off_program_snaps_onto_the_designer_numbers() -> None:
    program = _plate_program(error=3e-4)
    positions, diameters = typed_grid.collect_values(program)
    bounds = np.array([[-0.5, -12.5 / 35, -1.5 / 35], [0.5, 12.5 / 35, 1.5 / 35]])
    datums = typed_grid.datum_options(bounds, program, CONFIG)
    grid = typed_grid.estimate_grid(positions, diameters, datums, 1e-3, CONFIG)
    assert grid is not None and grid.step == 0.5 and grid.datum_names == ["world origin"] * 3
    snapped, counts = typed.snap_program(program, grid, 2e-4, CONFIG)
    assert counts["snapped"] > 0 and counts["left"] == 0
    assert "np." not in repr(snapped)  # plain floats: the FreeCAD macro writes the numbers as Python
    written = in_input_units(snapped)
    cylinder = written["cylinders"][0]
    assert cylinder["origin"] == [0.0, 0.0, 1.5] and 2 * cylinder["half_height"] == 3.0
    lines = cylinder["loops"][0]["curves"]
    assert [line["start"] for line in lines] == [[0.0, 0.0], [35.0, 0.0], [35.0, 25.0], [0.0, 25.0]]
    assert all(a["end"] == b["start"] for a, b in zip(lines, lines[1:] + lines[:1], strict=True))
    hole = cylinder["loops"][1]["curves"][0]
    assert hole["center"] == [12.5, 12.5] and hole["radius"] == 2.5
    assert cylinder["relations"] == program["cylinders"][0]["relations"]


def test_values_off_the_grid_by_more_than_the_tolerance_stay() -> None:
    program = _plate_program(error=0.05)  # 1.4e-3 of the part: more than the snap tolerance
    positions, diameters = typed_grid.collect_values(program)
    grid = typed_grid.Grid(0.5, "mm", "0.5 mm", np.zeros(3), ["world origin"] * 3, 1.0, 10)
    snapped, counts = typed.snap_program(program, grid, 2e-4, CONFIG)
    assert counts["snapped"] == 0 and counts["left"] > 0
    # the sketch's origin moved onto the datum, and every point kept its place in the world
    before = round_program(in_input_units(copy.deepcopy(program)))["cylinders"][0]
    after = round_program(in_input_units(snapped))["cylinders"][0]
    assert after["origin"][:2] == [0.0, 0.0] and after["half_height"] == before["half_height"]
    for a, b in zip(before["loops"][0]["curves"], after["loops"][0]["curves"], strict=True):
        np.testing.assert_allclose(np.add(before["origin"][:2], a["start"]), b["start"], atol=1e-9)


def test_an_arc_snaps_with_its_circle_or_through_its_ends() -> None:
    # a quarter arc of radius 5 about (10, 10): its ends, centre and radius all snap together
    scale = 1.0
    program = {
        "normalization": {"center": [0.0, 0.0, 0.0], "scale": scale},
        "cylinders": [
            {
                "index": 0,
                "origin": [0.0, 0.0, 0.0],
                "rotation": [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
                "quaternion": [1.0, 0.0, 0.0, 0.0],
                "half_height": 1.0,
                "loops": [
                    {
                        "depth": 0,
                        "operation": "add",
                        "parent": None,
                        "curves": [
                            {
                                "type": "arc",
                                "start": [15.00001, 10.0],
                                "mid": [10 + 5 / 2**0.5, 10 + 5 / 2**0.5],
                                "end": [10.0, 14.99999],
                            }
                        ],
                    }
                ],
            }
        ],
    }
    grid = typed_grid.Grid(1.0, "mm", "1 mm", np.zeros(3), ["world origin"] * 3, 1.0, 10)
    snapped, _ = typed.snap_program(program, grid, 1e-4, CONFIG)
    arc = snapped["cylinders"][0]["loops"][0]["curves"][0]
    assert arc["start"] == [15.0, 10.0] and arc["end"] == [10.0, 15.0]
    np.testing.assert_allclose(np.hypot(*(np.subtract(arc["mid"], 10.0))), 5.0, atol=1e-12)


def _mesh_of(part: Any) -> trimesh.Trimesh:
    box = part.bounding_box()
    size = max(box.size.X, box.size.Y, box.size.Z)
    vertices, triangles = part.tessellate(size * 1e-3, 0.5)
    return trimesh.Trimesh(np.array([[v.X, v.Y, v.Z] for v in vertices]), np.asarray(triangles))


def _plate(length: float, width: float, thickness: float, hole: tuple[float, float], radius: float) -> Any:
    """A plate from the world origin with a hole through it."""
    from build123d import Align, Box, BuildPart, Cylinder, Locations, Mode

    lower = (Align.MIN, Align.MIN, Align.MIN)
    with BuildPart() as part:
        Box(length, width, thickness, align=lower)
        with Locations((hole[0], hole[1], 0)):
            Cylinder(radius, thickness, align=(Align.CENTER, Align.CENTER, Align.MIN), mode=Mode.SUBTRACT)
    return part.part


def _numbers(program: dict[str, Any]) -> set[float]:
    """Every number of program.json's cylinders' positions and sizes, in sketch coordinates."""
    found: set[float] = set()
    for cylinder in program["cylinders"]:
        found |= {abs(v) for v in cylinder["origin"]} | {2 * cylinder["half_height"]}
        for loop in cylinder["loops"]:
            for curve in loop["curves"]:
                for key in ("start", "end", "center"):
                    found |= {abs(v) for v in curve.get(key, [])}
                if "radius" in curve:
                    found.add(curve["radius"])
    return found


def test_a_millimetre_plate_is_reconstructed_with_its_numbers(tmp_path: Path) -> None:
    pytest.importorskip("build123d")
    from secad.pipeline.options import RunOptions
    from secad.pipeline.reconstruct import reconstruct

    path = tmp_path / "plate.stl"
    _mesh_of(_plate(35.0, 25.0, 3.0, (12.5, 12.5), 2.5)).export(path)
    reconstruct(path, tmp_path / "out", RunOptions())
    program = json.loads((tmp_path / "out" / "program.json").read_text())
    numbers = _numbers(program)
    assert {35.0, 25.0, 12.5, 3.0, 2.5} <= numbers
    # no near miss of a half millimetre is left (a cut through the plate runs on past it, on purpose)
    assert all(abs(2 * v - round(2 * v)) == 0 or abs(2 * v - round(2 * v)) > 1e-2 for v in numbers), sorted(numbers)
    written = json.loads((tmp_path / "out" / "report.json").read_text())
    report = written["refinement"]["typed_dimensions"]
    assert report["applied"] and report["step_input_units"] in (0.5, 1.0)
    assert "error" not in written.get("freecad", {}), written["freecad"]
    script = (tmp_path / "out" / "program.py").read_text()
    assert "Line((0.0, 0.0), (35.0, 0.0))" in script or "(35.0, 25.0)" in script
    assert "RADIUS_" in script and "= 2.5" in script


def test_an_inch_plate_in_centimetres_keeps_its_sixteenths() -> None:
    pytest.importorskip("build123d")
    from secad.cad.refine.config import RefineConfig
    from secad.cad.refine.refine import refine_program
    from secad.cad.refine.surface import MeshSurface
    from secad.data import geometry

    inch = 2.54
    mesh = _mesh_of(_plate(3 * inch, 2 * inch, inch / 4, (1.0625 * inch, 0.75 * inch), inch / 8))
    center, scale = geometry.normalization(mesh)
    surface = MeshSurface.from_input(mesh, center, scale)
    result = refine_program(empty_program(mesh), surface, RefineConfig())
    report = result.report["typed_dimensions"]
    assert report["applied"] and report["unit"] == "cm" and report["step"] in ("1/16 inch", "1/8 inch", "1/4 inch")
    numbers = _numbers(in_input_units(result.program))
    assert {7.62, 5.08, 0.635, 0.3175, 2.69875, 1.905} <= numbers, sorted(numbers)


def test_program_json_keeps_exact_short_numbers_and_rounds_fitted_ones() -> None:
    # a part of 91: lengths to four decimals, an exact sixteenth of an inch in cm to its five
    made = {
        "units": "input",
        "normalization": {"center": [0.0, 0.0, 0.0], "scale": 91.0},
        "cylinders": [
            {
                "origin": [0.15875 * 3, 12.50001234, 0.0],
                "rotation": [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
                "quaternion": [1.0, 0.0, 0.0, 0.0],
                "half_height": 0.1587493617,
                "loops": [],
            }
        ],
    }
    rounded = round_program(made)["cylinders"][0]
    assert rounded["origin"][:2] == [0.47625, 12.5]
    assert 2 * rounded["half_height"] == 0.3175  # the height a designer types, not twice a rounded half
