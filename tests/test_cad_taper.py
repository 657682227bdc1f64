"""Drafted extrusions: a cylinder's taper in program.json, its B-rep, its occupancy, its script, and the
refinement that finds cones and drafted walls in the input's sections."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from cad_programs import cylinder, empty_program, loop, program, tessellated
from secad.cad import brep
from secad.cad.program import round_program, taper_offset, validate_program
from secad.cad.refine.config import RefineConfig
from secad.cad.refine.occupancy import cylinder_inside
from secad.cad.refine.refine import refine_program
from secad.cad.refine.surface import MeshSurface
from secad.cad.script import render_script
from secad.cad.solid import build_solid
from secad.errors import InputError


def _circle(radius: float) -> list[dict[str, Any]]:
    return [{"type": "circle", "center": [0.0, 0.0], "radius": radius}]


def _square(half: float) -> list[dict[str, Any]]:
    corners = [(-half, -half), (half, -half), (half, half), (-half, half)]
    return [{"type": "line", "start": list(corners[k]), "end": list(corners[(k + 1) % 4])} for k in range(4)]


def _program(loops: list[list[dict[str, Any]]], taper: float, half_height: float = 1.0) -> dict[str, Any]:
    """One cylinder about the z axis from 0 to 2 * half_height: the first loop its outline, the others
    its holes."""
    entries = [loop(loops[0])] + [loop(curves, depth=1, parent=0) for curves in loops[1:]]
    drafted = {**cylinder(0, entries, half_height, origin=(0.0, 0.0, half_height)), "taper": taper}
    return program(drafted)


def _frustum(r0: float, r1: float, height: float) -> float:
    return math.pi * height / 3.0 * (r0 * r0 + r0 * r1 + r1 * r1)


def test_a_tapered_circle_is_a_cone_frustum_and_a_holed_square_loses_material_on_both_walls() -> None:
    pytest.importorskip("OCP")
    grown = build_solid(_program([_circle(1.0)], -45.0))
    assert grown.valid
    assert brep.signed_volume(grown.shape) == pytest.approx(_frustum(1.0, 3.0, 2.0), rel=1e-9)
    # a positive taper shrinks the material: the square inward, its hole outward
    shrink = 2.0 * math.tan(math.radians(10.0))
    holed = build_solid(_program([_square(2.0), _circle(1.0)], 10.0))
    assert holed.valid
    square = 2.0 / 3.0 * (16.0 + (4.0 - 2 * shrink) ** 2 + 4.0 * (4.0 - 2 * shrink))
    assert brep.signed_volume(holed.shape) == pytest.approx(square - _frustum(1.0, 1.0 + shrink, 2.0), rel=1e-9)
    assert taper_offset(_program([_square(2.0)], 10.0)["cylinders"][0]) == pytest.approx(-shrink)


def test_a_taper_that_folds_an_edge_over_leaves_the_cylinder_out_with_the_reason() -> None:
    pytest.importorskip("OCP")
    # a square 0.2 wide shrunk by 2 tan(60 degrees) at its top turns inside out
    built = build_solid(_program([_square(0.1)], 60.0))
    assert not built.valid
    assert built.failures and "taper" in built.failures[0].reason


def test_a_taper_must_be_a_number_short_of_a_right_angle() -> None:
    validate_program(_program([_circle(1.0)], -30.0))
    for bad in (90.0, -95.0, float("nan"), "steep"):
        steep = _program([_circle(1.0)], -30.0)
        steep["cylinders"][0]["taper"] = bad
        with pytest.raises(InputError, match="taper"):
            validate_program(steep)
    assert round_program(_program([_circle(1.0)], 12.3456789012))["cylinders"][0]["taper"] == 12.345679


def test_the_occupancy_of_a_tapered_cylinder_follows_its_draft() -> None:
    cylinder = _program([_circle(1.0)], -45.0)["cylinders"][0]
    # radius 1 at the bottom, 3 at the top: inside at r < 1 + z
    points = np.array(
        [[0.9, 0, 0], [1.1, 0, 0], [1.9, 0, 1.0], [2.1, 0, 1.0], [2.9, 0, 2.0], [0.0, 0, 2.1]], dtype=float
    )
    assert cylinder_inside(cylinder, points).tolist() == [True, False, True, False, True, False]
    shrinking = _program([_square(2.0), _circle(1.0)], 10.0)["cylinders"][0]
    shrink = math.tan(math.radians(10.0))
    # at height z the hole's radius is 1 + z tan(10 degrees) and the square's half width 2 - z tan(10 degrees)
    hole, side = 1.0 + 1.5 * shrink, 2.0 - 1.5 * shrink
    probes = np.array(
        [[hole + 0.05, 0.0, 1.5], [hole - 0.05, 0.0, 1.5], [side - 0.05, 0.0, 1.5], [side + 0.05, 0.0, 1.5]]
    )
    assert cylinder_inside(shrinking, probes).tolist() == [True, False, True, False]


def test_the_script_extrudes_with_the_taper_and_builds_the_same_solid(tmp_path: Path) -> None:
    pytest.importorskip("build123d")
    program = _program([_square(2.0), _circle(1.0)], 10.0)
    script = tmp_path / "program.py"
    script.write_text(render_script(program, "drafted"))
    text = script.read_text()
    assert "TAPER_0 = 10.0" in text and "extrude(amount=HEIGHT_0, taper=TAPER_0)" in text
    run = subprocess.run(
        [sys.executable, str(script), str(tmp_path / "out.step")], capture_output=True, text=True, timeout=120
    )
    assert run.returncode == 0, run.stderr
    volume = float(run.stdout.split()[-1])
    assert volume == pytest.approx(brep.signed_volume(build_solid(program).shape), rel=2e-3)


def _refined(part: Any) -> tuple[Any, float]:
    """The refinement on its own (no network proposal) of a build123d part's tessellation, and the
    part's normalization scale."""
    mesh = tessellated(part)
    program = empty_program(mesh)
    center, scale = np.asarray(program["normalization"]["center"]), float(program["normalization"]["scale"])
    return refine_program(program, MeshSurface.from_input(mesh, center, scale), RefineConfig(tapers=True)), scale


def _countersunk_screw() -> Any:
    """A shank of radius 5 and a 45-degree head widening it to radius 10 over 5, as a screw's."""
    from build123d import BuildPart, Cone, Cylinder, Locations

    with BuildPart() as part:
        Cylinder(5, 25)
        with Locations((0, 0, 15)):
            Cone(5, 10, 5)
    return part.part


def test_a_countersunk_head_is_one_tapered_extrusion_at_its_angle() -> None:
    pytest.importorskip("build123d")
    part = _countersunk_screw()
    result, scale = _refined(part)
    tapered = [c for c in result.program["cylinders"] if c.get("taper")]
    assert len(tapered) == 1 and tapered[0]["taper"] == pytest.approx(-45.0, abs=0.5)
    assert len(result.program["cylinders"]) == 2  # the shank and the head
    drafted = [e for e in result.report["extrusions"] if "sections_taper_degrees" in e]
    assert len(drafted) == 1 and drafted[0]["sources"] == ["taper"] and drafted[0]["sections_taper_degrees"] < -44.0
    built = build_solid(result.program)
    assert built.valid
    assert brep.volume(built.shape) * scale**3 == pytest.approx(part.volume, rel=3e-3)  # the drawn part's


def test_a_widening_hole_is_a_tapered_cut_and_a_notched_plate_no_taper() -> None:
    from shapely.geometry import MultiPolygon, Point, box

    from secad.cad.refine.sections import Slab, slab_tapers

    heights = [0.0, 0.1, 0.2, 0.3]
    plate = box(-1.0, -1.0, 1.0, 1.0)
    # a hole whose radius grows by 0.5 per unit of height (a countersink), in a plate with upright sides
    sections = [MultiPolygon([plate.difference(Point(0, 0).buffer(0.2 + 0.5 * h, 256))]) for h in heights]
    slab = Slab(0.0, 0.3, sections[-1], sections[0], heights, sections)
    tapers = slab_tapers(slab, box(-1.5, -1.5, 1.5, 1.5), RefineConfig())
    assert [(t.operation, round(t.rate, 3)) for t in tapers] == [("cut", 0.5)]
    assert tapers[0].profile.area == pytest.approx(math.pi * 0.2**2, rel=3e-3)
    # a notch that deepens with height is no offset of the plate's outline: no taper
    notched = [MultiPolygon([plate.difference(box(0.9 - h, -0.1, 1.1, 0.1))]) for h in heights]
    slab = Slab(0.0, 0.3, notched[-1], notched[0], heights, notched)
    assert slab_tapers(slab, box(-1.5, -1.5, 1.5, 1.5), RefineConfig()) == []


def test_a_cylinder_sectioned_across_its_axis_narrows_along_its_sides_only_and_is_no_draft() -> None:
    from shapely.geometry import MultiPolygon, box

    from secad.cad.refine.sections import Slab, fitted_rate, slab_tapers

    # a shaft of radius 1 and length 8 lying along x, sectioned across y at 0.3 and 0.35: each
    # section a rectangle whose sides move in as it narrows while its ends stay at x = 0 and 8; its
    # area changes within the tolerance of an offset's, the ends' points lie off it
    heights = [0.3, 0.35]
    sections = [MultiPolygon([box(0.0, -math.sqrt(1.0 - h**2), 8.0, math.sqrt(1.0 - h**2))]) for h in heights]
    parts = [section.geoms[0] for section in sections]
    assert fitted_rate(parts, np.asarray(heights), 0.006, 0.25, 0.75) is None
    slab = Slab(0.3, 0.35, sections[-1], sections[0], heights, sections)
    assert slab_tapers(slab, box(-1.0, -2.0, 9.0, 2.0), RefineConfig(tessellation_sagitta=0.006)) == []
    # the same rectangles drafted on every side are one taper
    drafted = [box(-d, -math.sqrt(0.91) - d, 8.0 + d, math.sqrt(0.91) + d) for d in (0.0, -0.05)]
    assert fitted_rate(drafted, np.asarray(heights), 0.006, 0.25, 0.75) == pytest.approx(-1.0, rel=0.02)


def test_a_drafted_wall_is_no_blend_of_the_tapered_extrusion_that_has_it_and_a_chamfer_elsewhere_is() -> None:
    from secad.cad.refine.blends import on_drafted_walls

    program = _program([_circle(1.0)], -45.0)  # a cone from radius 1 at z = 0 to 3 at z = 2
    tilted = [-math.sqrt(0.5), 0.0, math.sqrt(0.5)]
    points = np.array([[2.0, 0.0, 1.0], [2.0, 0.0, 1.0], [5.0, 0.0, 1.0], [2.0, 0.0, 3.0]])
    normals = np.array([[math.sqrt(0.5), 0.0, -math.sqrt(0.5)], [1.0, 0.0, 0.0], tilted, tilted])
    # on its side; on its side but upright (no draft of it); 45 degrees but away from it, twice
    assert on_drafted_walls(points, normals, program, 0.01, 1.0).tolist() == [True, False, False, False]


def test_a_bevel_the_model_has_as_a_draft_is_reported_only_once_made_a_chamfer() -> None:
    from secad.cad.refine.blends import BlendRegion, blends_report

    def region(on_bevel: bool, made_as: dict[str, Any] | None = None) -> BlendRegion:
        points = np.zeros((3, 3))
        return BlendRegion("conical chamfer or draft", 0.01, np.zeros(3), np.array([0.0, 0.0, 1.0]), None, None,
                           None, 45.0, 0.0, 0.0, 0.0, points, points, made_as=made_as, on_bevel=on_bevel)

    chamfer = {"operation": "chamfer", "size": 0.1, "edges": 1}
    report = blends_report([region(False), region(True), region(True, chamfer)], {"center": [0.0] * 3, "scale": 1.0},
                           "input", 0.1)
    assert report["count"] == 2 and report["area_share"] == pytest.approx(0.02)
    assert [entry["approximation"].split(" ")[0] for entry in report["regions"]] == ["by", "made"]


def _drafted_cup() -> Any:
    """A cup drafted 5 degrees outside and 2 degrees inside (a moulded part's walls): its shell's
    outline and its cavity draft apart."""
    from build123d import BuildPart, BuildSketch, Circle, Mode, Plane, extrude

    with BuildPart() as part:
        with BuildSketch():
            Circle(10)
        extrude(amount=10, taper=5)
        with BuildSketch(Plane.XY.offset(10)):
            Circle(8)
        extrude(amount=-8, taper=2, mode=Mode.SUBTRACT)
    return part.part


def test_a_shell_whose_walls_draft_apart_is_a_tapered_extrusion_and_a_tapered_cut() -> None:
    pytest.importorskip("build123d")
    part = _drafted_cup()
    result, scale = _refined(part)
    drafts = sorted(c["taper"] for c in result.program["cylinders"] if c.get("taper"))
    # the cavity, a cut whose region grows upward, at its 2 degrees (its circles fitted at both ends);
    # the outside, whose lower section cuts the mesh's triangles, to within a degree of its 5
    assert len(drafts) == 2 and drafts[0] == pytest.approx(-2.0, abs=0.05) and drafts[1] == pytest.approx(5.0, abs=1.0)
    built = build_solid(result.program)
    assert built.valid
    assert brep.volume(built.shape) * scale**3 == pytest.approx(part.volume, rel=0.01)


def test_an_edit_drafts_a_cylinder_and_makes_it_upright_again() -> None:
    pytest.importorskip("OCP")
    from secad.cad.edit import Program

    upright = Program(_program([_square(2.0)], 0.0))
    drafted = upright.set_taper(0, 10.0)
    assert drafted.to_dict()["cylinders"][0]["taper"] == 10.0
    shrink = 2.0 * math.tan(math.radians(10.0))
    frustum = 2.0 / 3.0 * (16.0 + (4.0 - 2 * shrink) ** 2 + 4.0 * (4.0 - 2 * shrink))
    assert drafted.build().volume() == pytest.approx(frustum, rel=1e-3)
    assert "taper" not in drafted.set_taper(0, 0.0).to_dict()["cylinders"][0]
    assert drafted.set_taper(0, 0.0).build().volume() == pytest.approx(32.0, rel=1e-6)


def test_the_hole_of_a_ring_that_a_blend_replaces_goes_with_it() -> None:
    from secad.cad.refine.edge_blends import orphaned_cuts

    def square_at(index: int, half: float, low: float, high: float) -> dict[str, Any]:
        return cylinder(index, [loop(_square(half))], (high - low) / 2, origin=(0.0, 0.0, (low + high) / 2))

    base, ring, hole = square_at(0, 2.0, 0.0, 1.0), square_at(1, 1.5, 1.0, 1.2), square_at(2, 1.0, 1.0, 1.2)
    kept = square_at(3, 0.2, 0.0, 1.0)  # a hole through the base alone
    made = program(base, ring, hole, kept)
    made["boolean"] = {
        "operation": "union",
        "operands": [{"operation": "difference", "operands": [{"operation": "union", "operands": [0, 1]}, 2, 3]}],
    }
    points = np.random.default_rng(0).uniform([-2.5, -2.5, -0.5], [2.5, 2.5, 1.5], size=(20000, 3))
    # with the ring's extrusion gone, its hole cuts nothing; the base's hole still does
    assert orphaned_cuts(made, {1}, points) == {2}
    assert orphaned_cuts(made, set(), points) == set()


def test_drafts_are_offered_unless_turned_off() -> None:
    from secad.cli import build_parser
    from secad.pipeline.commands import run_options

    def tapers(*flags: str) -> bool:
        return run_options(build_parser().parse_args(["reconstruct", "in.ply", "-o", "out", *flags])).refine.tapers

    assert RefineConfig().tapers is True and tapers() is True
    assert tapers("--no-drafts") is False and tapers("--no-drafts", "--drafts") is True
