"""Fillets and chamfers: program.json's edge blends are built, validated and scaled, and the refinement
makes the input's blends across an extrusion's cap as the designer did, a chamfer or fillet of the
sharp edge with the designer's size, instead of a staircase of thin slabs."""

from __future__ import annotations

import copy
import importlib
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from cad_programs import BLENDED_PLATE_VOLUME, blended_plate, empty_program
from secad.cad import brep
from secad.cad.program import validate_program
from secad.cad.refine.config import RefineConfig, TypedDimensionsConfig
from secad.cad.refine.edge_blends import (
    SolidFrame,
    chosen_size,
    edges_along_pieces,
    fit_edge_blends,
    program_without,
    size_candidates,
    tree_without,
)
from secad.cad.refine.refine import in_input_units, refine_program
from secad.cad.refine.surface import MeshSurface
from secad.cad.solid import build_solid
from secad.data import geometry
from secad.errors import InputError

REPOSITORY = Path(__file__).resolve().parents[1]


def test_edge_blends_are_made_on_the_combined_solid() -> None:
    built = build_solid(blended_plate())
    assert built.valid, built.problems
    assert brep.volume(built.shape) == pytest.approx(BLENDED_PLATE_VOLUME, rel=1e-4)
    unblended = blended_plate()
    del unblended["edge_blends"]
    assert brep.volume(built.shape) < brep.volume(build_solid(unblended).shape) - 70.0


def test_a_point_on_no_edge_is_a_problem_of_the_build() -> None:
    program = blended_plate()
    program["edge_blends"][1]["edges"] = [[0.0, -10.0, 3.0]]  # on the plate's top face, no edge
    built = build_solid(program)
    assert not built.valid
    assert built.problems[0].startswith("edge blend 1 (fillet 2): no edge of the solid through")


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda b: b.update(operation="round"), "'operation' must be 'fillet' or 'chamfer'"),
        (lambda b: b.update(size=-1.0), "'size' must be positive"),
        (lambda b: b.update(size=float("nan")), "edge blend 0 'size'"),
        (lambda b: b.update(edges=[]), "'edges' must name at least one edge"),
        (lambda b: b.update(edges=[[1.0, 2.0]]), "edge blend 0 edge point"),
    ],
)
def test_bad_edge_blends_are_named(change: Any, message: str) -> None:
    program = blended_plate()
    change(program["edge_blends"][0])
    with pytest.raises(InputError, match="edge blend 0") as raised:
        validate_program(program, "program.json")
    assert message in str(raised.value)


def test_edge_blends_are_scaled_into_the_input_units() -> None:
    program = blended_plate()
    normalized = copy.deepcopy(program)
    center, scale = np.array([1.0, -2.0, 0.5]), 10.0
    normalized.update(units="normalized", normalization={"center": center.tolist(), "scale": scale})
    for cylinder in normalized["cylinders"]:
        cylinder["origin"] = ((np.asarray(cylinder["origin"]) - center) / scale).tolist()
        cylinder["half_height"] /= scale
        for loop in cylinder["loops"]:
            for curve in loop["curves"]:
                for key in ("start", "end", "center"):
                    if key in curve:
                        curve[key] = (np.asarray(curve[key]) / scale).tolist()
                if "radius" in curve:
                    curve["radius"] /= scale
    for blend in normalized["edge_blends"]:
        blend["size"] /= scale
        blend["edges"] = ((np.asarray(blend["edges"]) - center) / scale).tolist()
    back = in_input_units(normalized)
    for ours, theirs in zip(back["edge_blends"], program["edge_blends"], strict=True):
        assert ours["operation"] == theirs["operation"]
        assert ours["size"] == pytest.approx(theirs["size"], abs=1e-9)
        assert np.allclose(ours["edges"], theirs["edges"], atol=1e-9)
    assert build_solid(back).valid


def test_leaving_out_cylinders_keeps_the_rest_of_the_tree() -> None:
    tree = {"operation": "union", "operands": [{"operation": "difference", "operands": [0, 1, 2]}, 3]}
    assert tree_without(tree, {1}) == {"operation": "union", "operands": [
        {"operation": "difference", "operands": [0, 2]}, 3]}  # fmt: skip
    assert tree_without(tree, {1, 2}) == {"operation": "union", "operands": [0, 3]}
    assert tree_without(tree, {0}) == 3  # a difference without its base is gone, tools and all
    assert tree_without(tree, {0, 3}) is None
    program = blended_plate()
    without = program_without(program, {1})
    assert [c["index"] for c in without["cylinders"]] == [0]
    assert without["boolean"] == {"operation": "union", "operands": [0]}


def test_a_blend_takes_the_designers_number_within_the_faceting() -> None:
    """A 0.9976 mm chamfer on a part whose lengths are on a 10 mm grid is the designer's 1 mm (a finer
    standard step of the grid's unit system); 1/16 inch on an inch part; off the grid by more than
    the faceting, the measured size stays, tried after the grid's multiples."""
    config = TypedDimensionsConfig()
    metric = {"step_input_units": 10.0, "unit": "mm", "step": "10 mm"}
    found = size_candidates(0.9976 / 20, metric, 20.0, 1e-3, config)
    assert found[0] == (pytest.approx(1.0 / 20), True) and found[-1] == (0.9976 / 20, False)
    inch = {"step_input_units": 0.125, "unit": "inch", "step": "1/8 inch"}
    assert size_candidates(0.0631 / 3, inch, 3.0, 1e-3, config)[0] == (pytest.approx(0.0625 / 3), True)
    fine = {"step_input_units": 0.5, "unit": "mm", "step": "0.5 mm"}
    assert size_candidates(1.83 / 60, fine, 60.0, 1e-4, config) == [
        (pytest.approx(2.0 / 60), False), (pytest.approx(1.5 / 60), False), (1.83 / 60, False)]
    assert size_candidates(0.03, {"applied": False}, 60.0, 1e-3, config) == [(0.03, False)]
    # the designer's number wins over a better fit; else a later size must fit clearly better
    assert chosen_size([(False, 0.99, 0.0, 1.0), (True, 0.98, 0.0, 2.0)], 2e-4)[3] == 2.0
    assert chosen_size([(False, 0.98, 0.0, 1.0), (False, 0.9801, 0.0, 2.0)], 2e-4)[3] == 1.0
    assert chosen_size([(False, 0.98, 0.0, 1.0), (False, 0.99, 0.0, 2.0)], 2e-4)[3] == 2.0


def test_no_edge_blend_is_made_on_an_input_read_as_points() -> None:
    """A scan's or marching-cubes surface makes a chamfer fit as a round: its regions are left as the
    extrusions approximate them, and the report says why."""
    program = blended_plate()
    built = build_solid(program)
    program_back, built_back, report = fit_edge_blends(
        program, built, [], None, RefineConfig(), lambda p: (build_solid(p), []), "input", {}, resolution=0.01
    )
    assert program_back is program and built_back is built
    assert report["made"] == [] and "read as points" in report["skipped"]


def _prism(corners: np.ndarray) -> Any:
    """A prism 0.2 high on the polygon `corners`, built alone as the refinement builds its cylinders."""
    from secad.cad.solid import build_cylinder

    count = len(corners)
    return build_cylinder({
        "index": 0, "origin": [0.0, 0.0, 0.1], "rotation": np.eye(3).tolist(), "quaternion": [1.0, 0.0, 0.0, 0.0],
        "half_height": 0.1, "loops": [{"depth": 0, "operation": "add", "parent": None, "curves": [
            {"type": "line", "start": corners[k].tolist(), "end": corners[(k + 1) % count].tolist()}
            for k in range(count)]}]})


def test_a_blend_along_a_polygon_has_as_many_edges_on_its_pieces_and_collinear_ones_count_once() -> None:
    """Before the model without a blend's steps is built, the edges the blend runs along are counted
    on the cylinders that stay: a 60-sided disc's top rim is 60 edges, a square plate's top side
    split into ten collinear lines is one."""
    from scipy.spatial import cKDTree

    config = RefineConfig()
    reach = 0.05
    angles = np.linspace(0.0, 2.0 * np.pi, 60, endpoint=False)
    disc = _prism(0.4 * np.stack([np.cos(angles), np.sin(angles)], axis=1))
    # a round's surface beside the rim, a third of its width in and down from the sharp edge
    fine = np.linspace(0.0, 2.0 * np.pi, 2000, endpoint=False)
    rim = np.stack([(0.4 - reach / 3) * np.cos(fine), (0.4 - reach / 3) * np.sin(fine),
                    np.full_like(fine, 0.2 - reach / 3)], axis=1)
    frame = SolidFrame({"normalization": {"center": [0.0, 0.0, 0.0], "scale": 1.0}}, "normalized")
    assert edges_along_pieces([disc], [cKDTree(rim)], [reach], frame, config) == [60]
    side = np.linspace(-0.4, 0.4, 11)
    corners = np.concatenate([np.stack([side, np.full(11, -0.4)], axis=1)[:-1],
                              [[0.4, -0.4], [0.4, 0.4], [-0.4, 0.4]]])
    plate = _prism(corners)
    along = cKDTree(np.stack([np.linspace(-0.38, 0.38, 400), np.full(400, reach / 3 - 0.4),
                              np.full(400, 0.2 - reach / 3)], axis=1))
    tight = RefineConfig(edge_blends=type(config.edge_blends)(max_piece_edges=4))
    assert [edges_along_pieces([plate], [along], [reach], frame, each) for each in (config, tight)] == [[10], [1]]


def _surface(mesh: Any) -> MeshSurface:
    center, scale = geometry.normalization(mesh)
    return MeshSurface.from_input(mesh, center, scale)


def _real_parts() -> Any:
    folder = str(REPOSITORY / "benchmarks")
    if folder not in sys.path:
        sys.path.insert(0, folder)
    return importlib.import_module("real_parts")


def _refined(part: Any, tessellation: str = "fine") -> tuple[dict[str, Any], dict[str, Any]]:
    """The refinement of a part's STL (benchmarks/real_parts.py's tessellation) from an empty
    proposal: its program in the part's units and its report."""
    mesh = _real_parts().triangles(part, tessellation)
    result = refine_program(empty_program(mesh), _surface(mesh), RefineConfig(), units="input")
    assert result.report["applied"]
    return in_input_units(result.program), result.report


def _puck() -> Any:
    """A disc of radius 15, 10 high, its top edge rounded with radius 3, a bore of radius 4."""
    from build123d import Align, BuildPart, Cylinder, Mode, fillet

    with BuildPart() as puck:
        Cylinder(15, 10, align=(Align.CENTER, Align.CENTER, Align.MIN))
        fillet(puck.edges().group_by()[-1], 3)
        Cylinder(4, 10, align=(Align.CENTER, Align.CENTER, Align.MIN), mode=Mode.SUBTRACT)
    return puck.part


@pytest.mark.slow
def test_a_chamfered_boss_comes_back_with_its_chamfer() -> None:
    """The boss's 2 mm chamfer on its top circle, from the part's fine STL: one chamfer of 2 on that
    edge, the step that approximated it gone, and the solid the design's to within its tessellation."""
    pytest.importorskip("build123d")
    design = _real_parts().chamfered_boss()
    program, report = _refined(design)
    assert program["edge_blends"] == [{"operation": "chamfer", "size": 2.0, "edges": [[-2.0, 0.0, 22.0]]}]
    made = report["edge_blends"]["made"]
    assert len(made) == 1 and made[0]["steps_removed"]
    assert made[0]["deviation_after"] < 0.1 * made[0]["deviation_before"]
    assert report["blends"]["regions"][0]["approximation"] == "made as a chamfer of 2.0 on 1 edge of the model"
    built = build_solid(program)
    assert built.valid
    assert brep.symmetric_difference_volume(built.shape, design.wrapped) < 1e-3 * brep.volume(design.wrapped)


@pytest.mark.slow
def test_a_rounded_edge_comes_back_as_a_fillet() -> None:
    pytest.importorskip("build123d")
    design = _puck()
    program, report = _refined(design)
    assert [(b["operation"], b["size"], len(b["edges"])) for b in program["edge_blends"]] == [("fillet", 3.0, 1)]
    assert report["blends"]["regions"][0]["kind"] == "round on a circular edge"
    built = build_solid(program)
    assert built.valid
    assert brep.symmetric_difference_volume(built.shape, design.wrapped) < 1e-3 * brep.volume(design.wrapped)


@pytest.mark.slow
def test_a_pattern_of_countersinks_is_one_chamfer() -> None:
    """Two holes countersunk by one 2 mm chamfer: the sections cut both countersinks as drafted cuts,
    which neither blend's removal alone leaves; as a family the two are one chamfer of 2 on both
    holes' top edges, and the drafted cuts are gone."""
    pytest.importorskip("build123d")
    design = _real_parts().countersunk_plate()
    program, report = _refined(design)
    [blend] = program["edge_blends"]
    assert (blend["operation"], blend["size"], len(blend["edges"])) == ("chamfer", 2.0, 2)
    for x, y, z in blend["edges"]:  # a point on each hole's top circle
        assert abs(np.hypot(abs(x) - 15.0, y) - 3.0) < 1e-6 and abs(z - 8.0) < 1e-6
    assert len({np.sign(edge[0]) for edge in blend["edges"]}) == 2
    [made] = report["edge_blends"]["made"]
    assert made["regions"] == 2 and made["steps_removed"]
    # the sections give each countersink exactly, as a drafted cut: the chamfer takes their place
    assert made["in_place_of"] == "drafted extrusions"
    assert not any(c.get("taper") for c in program["cylinders"])
    built = build_solid(program)
    assert built.valid
    assert brep.symmetric_difference_volume(built.shape, design.wrapped) < 1e-3 * brep.volume(design.wrapped)


@pytest.mark.slow
def test_a_coarse_bushing_keeps_its_round_outline_and_its_chamfers() -> None:
    """The bushing's coarse STL: its outline's box falls short of the cylinder by the facets'
    sagitta, which is no overhang to trim; untrimmed, its outer top edge is one circle, and the
    model is the design's three chamfers (1.5 on the outer edge, 1 on both rims of the bore, one
    operation) with nothing else."""
    pytest.importorskip("build123d")
    design = _real_parts().chamfered_bushing()
    program, report = _refined(design, "coarse")
    assert "trim" not in program
    made = sorted((b["operation"], b["size"], len(b["edges"])) for b in program["edge_blends"])
    assert made == [("chamfer", 1.0, 2), ("chamfer", 1.5, 1)]
    assert not any(c.get("taper") for c in program["cylinders"])
    built = build_solid(program)
    assert built.valid
    assert brep.symmetric_difference_volume(built.shape, design.wrapped) < 1e-3 * brep.volume(design.wrapped)


@pytest.mark.slow
def test_a_coarse_knob_is_two_cylinders_and_its_fillet() -> None:
    """The knob's coarse STL (0.5 rad): neither its strips nor its round's quads give an axis, the
    fitted build holds, and the round is the design's fillet of 4 on the disc's top edge."""
    pytest.importorskip("build123d")
    design = _real_parts().rounded_knob()
    program, report = _refined(design, "coarse")
    assert [(b["operation"], b["size"], len(b["edges"])) for b in program["edge_blends"]] == [("fillet", 4.0, 1)]
    assert len(program["cylinders"]) == 2
    assert report["build"]["attempts"][0]["problems"] == []
    built = build_solid(program)
    assert built.valid
    assert brep.symmetric_difference_volume(built.shape, design.wrapped) < 1e-3 * brep.volume(design.wrapped)


@pytest.mark.slow
def test_a_coarse_shaft_is_three_cylinders_and_its_chamfer() -> None:
    """The cross-hole shaft's coarse STL: its outline is one circle though the slab's sections meet
    at vertices a hair apart, its cross hole one cut through though the sections along it split it
    in pieces, and its top chamfer is made though the cone faces the hole's axis on two of its
    facets: the shaft, the pin, the hole and a chamfer of 1.5."""
    pytest.importorskip("build123d")
    design = _real_parts().cross_hole_shaft()
    program, report = _refined(design, "coarse")
    assert [(b["operation"], b["size"], len(b["edges"])) for b in program["edge_blends"]] == [("chamfer", 1.5, 1)]
    assert len(program["cylinders"]) == 3
    assert all(loop["curves"][0]["type"] == "circle" for c in program["cylinders"] for loop in c["loops"])
    built = build_solid(program)
    assert built.valid
    assert brep.symmetric_difference_volume(built.shape, design.wrapped) < 2e-3 * brep.volume(design.wrapped)


@pytest.mark.slow
def test_a_turned_knob_keeps_its_fillet_and_needs_no_trim() -> None:
    """The knob turned off the world axes, its coarse STL: its disc's rim reaches out of the input's world-aligned
    box where the designer rounded it, so the model is trimmed; the fillet is tried on the untrimmed
    model, whose solid lies within the box once the fillet is made, and the trim is left out."""
    pytest.importorskip("build123d")
    from build123d import Rotation

    design = Rotation(23, -31, 47) * _real_parts().rounded_knob()
    program, report = _refined(design, "coarse")
    assert "trim" not in program
    made = [(b["operation"], len(b["edges"])) for b in program["edge_blends"]]
    assert made == [("fillet", 1)]
    assert abs(program["edge_blends"][0]["size"] - 4.0) < 0.05  # no grid in a turned frame: as fitted
    built = build_solid(program)
    assert built.valid
    assert brep.symmetric_difference_volume(built.shape, design.wrapped) < 1e-2 * brep.volume(design.wrapped)
