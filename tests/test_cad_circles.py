"""Arcs of one circle stay on one circle when a program is rounded (secad.cad.circles)."""

from __future__ import annotations

import copy

import numpy as np
import pytest
from shapely.geometry import LinearRing

from secad.cad.circles import circle_crossing, line_circle_crossing, welded_circles
from secad.cad.curves import arc_angles
from secad.cad.program import SHARED_CIRCLE_SHARE, round_program, validate_program
from secad.cad.refine.refine import in_input_units
from secad.cad.solid import build_solid

Z_UP = {"rotation": [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]], "quaternion": [1.0, 0.0, 0.0, 0.0]}

# Two stacked extrusions of a pipe's wall from the sections of a tee (normalized; the part is 60
# long): below, the wall as two arcs of its outer circle around the bore; above, where the branch
# enters, a piece of the wall between two lines, bounded by arcs of the same two circles. The
# circles through the arcs' points agree within 1e-4 of the part's size (the short arc's within
# 1.6e-4), not exactly; built so, the two leave a face on their common cap that OpenCascade cannot
# mesh.
PIPE_WALL = {
    "index": 6, "origin": [0.0, 0.0, -0.28], **Z_UP, "half_height": 0.12,
    "loops": [
        {"depth": 0, "operation": "add", "parent": None, "curves": [
            {"type": "arc", "start": [-0.0666667, -0.1732051], "mid": [-0.235074921, 0.187936236],
             "end": [-0.131937, -0.1969615]},
            {"type": "arc", "start": [-0.131937, -0.1969615], "mid": [-0.098263509, -0.1879362363],
             "end": [-0.0666667, -0.1732051]},
        ]},
        {"depth": 1, "operation": "cut", "parent": 0, "curves": [
            {"type": "circle", "center": [-0.1666667221, 0.0], "radius": 0.1499999665},
        ]},
    ],
}
WALL_PIECE = {
    "index": 9, "origin": [0.0, 0.0, -0.12], **Z_UP, "half_height": 0.04,
    "loops": [
        {"depth": 0, "operation": "add", "parent": None, "curves": [
            {"type": "line", "start": [0.0243986517, -0.0590614199], "end": [-0.0295168, -0.060719]},
            {"type": "arc", "start": [-0.0295168, -0.060719], "mid": [-0.3166661113, 0.0004161756],
             "end": [-0.0291763, 0.0598620388]},
            {"type": "line", "start": [-0.0291763, 0.0598620388], "end": [0.0241911111, 0.0598620388]},
            {"type": "arc", "start": [0.0241911111, 0.0598620388], "mid": [-0.3666673028, -0.0003665438],
             "end": [0.0243986517, -0.0590614199]},
        ]},
    ],
}


def _program(*cylinders: dict) -> dict:
    return {
        "format": "secad-program", "version": 1, "units": "normalized",
        "normalization": {"center": [10.0, 0.0, 0.0], "scale": 60.0},
        "cylinders": [copy.deepcopy(c) for c in cylinders],
        "boolean": {"operation": "union", "operands": [c["index"] for c in cylinders]},
    }


def _circles(program: dict) -> list[tuple[np.ndarray, float]]:
    found = []
    for cylinder in program["cylinders"]:
        origin = np.asarray(cylinder["origin"])[:2]
        for loop in cylinder["loops"]:
            for curve in loop["curves"]:
                if curve["type"] == "arc":
                    center, radius, _, _ = arc_angles(curve)
                elif curve["type"] == "circle":
                    center, radius = np.asarray(curve["center"]), curve["radius"]
                else:
                    continue
                found.append((center + origin, float(radius)))
    return found


def _closed(loop: dict) -> bool:
    curves = loop["curves"]
    if curves[0]["type"] == "circle":
        return True
    return all(np.array_equal(curves[k]["end"], curves[(k + 1) % len(curves)]["start"]) for k in range(len(curves)))


def test_stacked_arcs_of_one_circle_share_it_exactly_in_input_units() -> None:
    program = in_input_units(_program(PIPE_WALL, WALL_PIECE))
    validate_program(program)
    circles = _circles(program)
    reach = SHARED_CIRCLE_SHARE * 60.0
    for group in ([c for c in circles if c[1] > 11.0], [c for c in circles if c[1] < 10.0]):
        near = [(center, radius) for center, radius in group
                if np.abs(center - group[0][0]).max() <= reach and abs(radius - group[0][1]) <= reach]
        assert len(near) >= 2  # the pipe's wall and the piece share their outer circle and their bore
        for center, radius in near[1:]:
            assert np.abs(center - near[0][0]).max() < 1e-9 and abs(radius - near[0][1]) < 1e-9
    for cylinder in program["cylinders"]:
        for loop in cylinder["loops"]:
            assert _closed(loop)
    # the piece's straight edge stays straight: its ends moved along it
    line = program["cylinders"][1]["loops"][0]["curves"][2]
    assert line["start"][1] == line["end"][1] == pytest.approx(3.5917, abs=1e-4)
    built = build_solid(program)
    assert built.valid, built.problems


def test_welding_moves_the_curves_no_farther_than_its_tolerance() -> None:
    fitted = _program(PIPE_WALL, WALL_PIECE)
    program = in_input_units(fitted)
    for before, after in zip(fitted["cylinders"], program["cylinders"], strict=True):
        for loop_before, loop_after in zip(before["loops"], after["loops"], strict=True):
            for curve_before, curve_after in zip(loop_before["curves"], loop_after["curves"], strict=True):
                for key in ("start", "mid", "end", "center"):
                    if key in curve_before:
                        moved = np.asarray(curve_after[key]) - np.asarray(curve_before[key]) * 60.0
                        assert np.abs(moved).max() <= SHARED_CIRCLE_SHARE * 60.0


def test_circles_that_differ_stay_apart_and_a_program_without_shared_circles_is_unchanged() -> None:
    piece = copy.deepcopy(WALL_PIECE)
    program = round_program(_program(piece))
    assert welded_circles(program, 1e-3) is program
    # a wall and a bore 1 apart (a thin tube) are two circles
    ring = {
        "index": 1, "origin": [0.0, 0.0, 0.0], **Z_UP, "half_height": 1.0,
        "loops": [
            {"depth": 0, "operation": "add", "parent": None,
             "curves": [{"type": "circle", "center": [0.0, 0.0], "radius": 10.0}]},
            {"depth": 1, "operation": "cut", "parent": 0,
             "curves": [{"type": "circle", "center": [0.0, 0.0], "radius": 9.0}]},
        ],
    }
    rings = {**_program(ring), "units": "input"}
    assert welded_circles(rings, 1e-3) is rings


def test_crossings() -> None:
    found = line_circle_crossing(np.array([3.0, 1.0]), np.array([-1.0, 0.0]), np.zeros(2), 2.0)
    assert found is not None and np.allclose(found, [np.sqrt(3.0), 1.0])
    assert line_circle_crossing(np.array([0.0, 3.0]), np.array([1.0, 0.0]), np.zeros(2), 2.0) is None
    found = circle_crossing(np.zeros(2), 5.0, np.array([8.0, 0.0]), 5.0, np.array([4.0, 2.0]))
    assert found is not None and np.allclose(found, [4.0, 3.0])
    assert circle_crossing(np.zeros(2), 1.0, np.array([5.0, 0.0]), 1.0, np.zeros(2)) is None


def test_an_arc_flatter_than_the_rounding_is_written_as_its_chord() -> None:
    """A fitted arc of a huge circle bends by less than the rounding of its points: rounded, its three
    points may lie on one line (OpenCascade then finds no arc and the cylinder does not build), so it
    is its chord. One that bends by more stays an arc."""
    def plate(bend: float) -> dict:
        return {
            "index": 0, "origin": [0.0, 0.0, 0.0], **Z_UP, "half_height": 0.05,
            "loops": [{"depth": 0, "operation": "add", "parent": None, "curves": [
                {"type": "line", "start": [-0.2, -0.1], "end": [0.2, -0.1]},
                {"type": "arc", "start": [0.2, -0.1], "mid": [0.1 + bend, 0.0], "end": [0.0, 0.1]},
                {"type": "line", "start": [0.0, 0.1], "end": [-0.2, -0.1]},
            ]}],
            "relations": [{"type": "tangent", "curves": [[0, 0], [0, 1]]},
                          {"type": "perpendicular", "curves": [[0, 0], [0, 2]]}],
        }

    flat = in_input_units(_program(plate(1e-12)))  # 60 long: rounded to 1e-4
    assert [curve["type"] for curve in flat["cylinders"][0]["loops"][0]["curves"]] == ["line"] * 3
    assert flat["cylinders"][0]["relations"] == [{"type": "perpendicular", "curves": [[0, 0], [0, 2]]}]
    assert build_solid(flat).valid
    bent = in_input_units(_program(plate(1e-3)))
    assert [curve["type"] for curve in bent["cylinders"][0]["loops"][0]["curves"]] == ["line", "arc", "line"]
    assert build_solid(bent).valid


def test_a_polygon_passing_within_the_rounding_of_itself_is_not_rounded_into_crossing_itself() -> None:
    """An exact section polygon with a notch whose tip comes within the rounding (1e-4 on a part 60
    long) of the opposite side: rounded as the rest of the program, the tip lands on that side and
    the loop touches itself (BRepCheck rejects the cylinder). It keeps more decimals; the others are
    rounded as before."""
    def notched(tip: float) -> dict:
        outline = [(-0.2, -0.1), (0.2, -0.1), (0.2, 0.1), (0.0, -0.1 + tip), (-0.2, 0.1)]
        lines = [{"type": "line", "start": list(a), "end": list(b)}
                 for a, b in zip(outline, outline[1:] + outline[:1], strict=True)]
        return {"index": 0, "origin": [0.0, 0.0, 0.0], **Z_UP, "half_height": 0.05,
                "loops": [{"depth": 0, "operation": "add", "parent": None, "curves": lines}]}

    close = in_input_units(_program(notched(0.41234567e-4 / 60.0)))  # that far from the bottom, in input units
    tip = close["cylinders"][0]["loops"][0]["curves"][3]["start"]
    assert tip[1] != -6.0 and LinearRing([c["start"] for c in close["cylinders"][0]["loops"][0]["curves"]]).is_simple
    assert build_solid(close).valid
    apart = in_input_units(_program(notched(0.3)))
    assert apart["cylinders"][0]["loops"][0]["curves"][3]["start"] == [0.0, 12.0]
