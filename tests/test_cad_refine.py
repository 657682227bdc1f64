"""The refinement stage on prismatic parts drawn in build123d: poor proposals in, the exact part out."""

from __future__ import annotations

import copy
from typing import Any

import numpy as np
import pytest
import trimesh

from cad_programs import tessellated
from secad.cad.program import validate_program
from secad.cad.refine.axes import matrix_to_quaternion
from secad.cad.refine.config import RefineConfig
from secad.cad.refine.refine import refine_program
from secad.cad.refine.surface import MeshSurface
from secad.cad.solid import as_build123d, build_solid
from secad.data import geometry
from secad.shape_field import quaternion_to_matrix


def _l_plate() -> Any:
    from build123d import BuildLine, BuildPart, BuildSketch, Polyline, extrude, make_face

    with BuildPart() as part:
        with BuildSketch():
            with BuildLine():
                Polyline((0, 0), (60, 0), (60, 20), (25, 20), (25, 50), (0, 50), (0, 0))
            make_face()
        extrude(amount=4)
    return part.part


def _plate_with_holes_and_boss() -> Any:
    from build123d import Align, Box, BuildPart, Cylinder, Locations, Mode

    bottom = (Align.CENTER, Align.CENTER, Align.MIN)
    with BuildPart() as part:
        Box(80, 50, 6, align=bottom)
        with Locations((-25, 0, 0), (25, 0, 0)):
            Cylinder(5, 6, align=bottom, mode=Mode.SUBTRACT)
        with Locations((0, 0, 6)):
            Cylinder(10, 10, align=bottom)
    return part.part


def _z_bracket() -> Any:
    from build123d import BuildLine, BuildPart, BuildSketch, Plane, Polyline, extrude, make_face

    with BuildPart() as part:
        with BuildSketch(Plane.XZ):
            with BuildLine():
                Polyline((0, 0), (30, 0), (30, 38), (58, 38), (58, 40), (28, 40), (28, 2), (0, 2), (0, 0))
            make_face()
        extrude(amount=40)
    return part.part


def _t_slot_block() -> Any:
    from build123d import Align, Box, BuildLine, BuildPart, BuildSketch, Mode, Plane, Polyline, extrude, make_face

    with BuildPart() as part:
        Box(60, 40, 30, align=(Align.CENTER, Align.CENTER, Align.MIN))
        with BuildSketch(Plane.YZ):
            with BuildLine():
                Polyline((-5, 30), (-5, 20), (-10, 20), (-10, 12), (10, 12), (10, 20), (5, 20), (5, 30), (-5, 30))
            make_face()
        extrude(amount=30, both=True, mode=Mode.SUBTRACT)
    return part.part


PARTS = {
    "l_plate": _l_plate,
    "plate_holes_boss": _plate_with_holes_and_boss,
    "z_bracket": _z_bracket,
    "t_slot_block": _t_slot_block,
}


def _rotation_about(axis: int, degrees: float) -> np.ndarray:
    angle = np.radians(degrees)
    c, s = np.cos(angle), np.sin(angle)
    i, j = [k for k in range(3) if k != axis]
    rotation = np.eye(3)
    rotation[i, i], rotation[i, j], rotation[j, i], rotation[j, j] = c, -s, s, c
    return rotation


def _square(half: float) -> list[dict[str, Any]]:
    corners = [(-half, -half), (half, -half), (half, half), (-half, half)]
    return [{"type": "line", "start": list(corners[k]), "end": list(corners[(k + 1) % 4])} for k in range(4)]


def _proposal(kind: str, lower: np.ndarray, upper: np.ndarray) -> list[dict[str, Any]]:
    """Deliberately poor network cylinders over the normalized box: tilted by half a degree (a
    square too small and off centre), rounded (a circle over the box), or none."""
    if kind == "empty":
        return []
    center = 0.5 * (lower + upper) + 0.01
    thin = int(np.argmin(upper - lower))
    rotation = _rotation_about((thin + 1) % 3, 0.5) @ np.roll(np.eye(3), 2 - thin, axis=0)
    half = 0.9 * float(np.max(upper - lower)) / 2
    curves = _square(0.8 * half) if kind == "tilted" else [{"type": "circle", "center": [0.0, 0.0], "radius": half}]
    return [
        {
            "index": 0,
            "origin": center.tolist(),
            "rotation": rotation.tolist(),
            "quaternion": matrix_to_quaternion(rotation).tolist(),
            "half_height": 0.45 * float((upper - lower)[thin]),
            "loops": [{"depth": 0, "operation": "add", "parent": None, "curves": curves}],
        }
    ]


def _surface_chamfer(a: trimesh.Trimesh, b: trimesh.Trimesh, count: int = 3000) -> float:
    """Chamfer distance x 1000 (the metrics' scale) with exact point-to-surface distances, so that
    two tessellations of one solid score 0 (point-to-sample distances have a floor of their own)."""
    import igl

    rng = np.random.default_rng(0)
    total = 0.0
    for source, target in ((a, b), (b, a)):
        points, _ = trimesh.sample.sample_surface(source, count, seed=rng)
        squared, _, _ = igl.point_mesh_squared_distance(
            np.ascontiguousarray(points),
            np.asarray(target.vertices, dtype=np.float64),
            np.asarray(target.faces, dtype=np.int64),
        )
        total += float(np.mean(squared))
    return 1000.0 * total


def _proposal_of(name: str) -> tuple[trimesh.Trimesh, MeshSurface, dict[str, Any]]:
    """A part's mesh, its surface and a network-like proposal for it."""
    mesh = tessellated(PARTS[name]())
    center, scale = geometry.normalization(mesh)
    surface = MeshSurface.from_input(mesh, center, scale)
    kind = {"l_plate": "tilted", "plate_holes_boss": "rounded", "z_bracket": "empty", "t_slot_block": "tilted"}[name]
    program = {
        "format": "secad-program",
        "version": 1,
        "units": "normalized",
        "normalization": {"center": center.tolist(), "scale": scale},
        "cylinders": _proposal(kind, *surface.bounds),
        "boolean": "union",
    }
    return mesh, surface, program


@pytest.fixture(scope="module", params=sorted(PARTS))
def refined(request: pytest.FixtureRequest) -> dict[str, Any]:
    pytest.importorskip("build123d")
    name = request.param
    _, surface, program = _proposal_of(name)
    result = refine_program(copy.deepcopy(program), surface, RefineConfig())
    built = build_solid(result.program)
    vertices, triangles = as_build123d(built.shape).tessellate(1e-3, 0.5)
    output = trimesh.Trimesh(np.array([[v.X, v.Y, v.Z] for v in vertices]), np.asarray(triangles))
    return {"name": name, "result": result, "built": built, "mesh": surface.mesh, "output": output}


def test_the_refined_solid_is_built_in_the_units_asked_for() -> None:
    # the output is written in the input's units, where OpenCascade may reject what it accepts
    # normalized: the refinement builds and checks its solid there
    pytest.importorskip("build123d")
    mesh, surface, program = _proposal_of("l_plate")
    result = refine_program(copy.deepcopy(program), surface, RefineConfig(), units="input")
    assert result.report["applied"] and result.solid.valid
    box = as_build123d(result.solid.shape).bounding_box()
    np.testing.assert_allclose([box.min.X, box.min.Y, box.min.Z], mesh.bounds[0], atol=1e-3 * mesh.extents.max())
    np.testing.assert_allclose([box.max.X, box.max.Y, box.max.Z], mesh.bounds[1], atol=1e-3 * mesh.extents.max())
    with pytest.raises(ValueError, match="units"):
        refine_program(program, surface, units="millimetres")


def test_refined_part_is_the_drawn_part(refined: dict[str, Any]) -> None:
    result, built = refined["result"], refined["built"]
    assert result.report["applied"], result.report
    assert built.valid and not built.failures
    validate_program(result.program)
    assert _surface_chamfer(refined["output"], refined["mesh"]) < 0.05
    points = np.random.default_rng(1).uniform(-0.5, 0.5, size=(20000, 3))
    truth = geometry.inside(refined["mesh"], points)
    model = geometry.inside(refined["output"], points)
    assert np.count_nonzero(truth & model) / np.count_nonzero(truth | model) > 0.97


def test_frames_are_axis_aligned_and_lines_exact(refined: dict[str, Any]) -> None:
    for cylinder in refined["result"].program["cylinders"]:
        rotation = np.asarray(cylinder["rotation"])
        assert set(np.unique(rotation)) <= {-1.0, 0.0, 1.0}
        np.testing.assert_allclose(quaternion_to_matrix(np.asarray(cylinder["quaternion"])), rotation, atol=1e-12)
        for loop in cylinder["loops"]:
            for curve in loop["curves"]:
                if curve["type"] == "line":
                    dx, dy = np.subtract(curve["end"], curve["start"])
                    # every wall of these parts is axis-parallel: its line is exactly so
                    assert dx == 0.0 or dy == 0.0, curve


def test_relations_are_recorded(refined: dict[str, Any]) -> None:
    program = refined["result"].program
    relations = [r for c in program["cylinders"] for r in c.get("relations", [])]
    kinds = {r["type"] for r in relations}
    assert {"horizontal", "vertical"} <= kinds
    if refined["name"] == "plate_holes_boss":
        assert "equal_radius" in kinds  # the two holes
    validate_program(program)


def test_designer_model(refined: dict[str, Any]) -> None:
    """As few extrusions as the part was drawn with."""
    cylinders = refined["result"].program["cylinders"]
    expected = {"l_plate": 1, "plate_holes_boss": 2, "z_bracket": 1, "t_slot_block": 1}[refined["name"]]
    assert len(cylinders) == expected
    if refined["name"] == "l_plate":
        (loop,) = cylinders[0]["loops"]
        assert [c["type"] for c in loop["curves"]] == ["line"] * 6


def test_network_cylinder_is_snapped_and_reported(refined: dict[str, Any]) -> None:
    """The proposal's cylinder, tilted by half a degree, is snapped to the part's axis; the report
    says by how much, where its caps went and whether its profile came from the sections."""
    report = refined["result"].report
    if refined["name"] == "z_bracket":  # the empty proposal: nothing to snap
        assert report["cylinders"] == []
        return
    (entry,) = report["cylinders"]
    assert entry["axis_snapped"]
    assert entry["axis_degrees"] == pytest.approx(0.5, abs=0.01)
    assert entry["profile_source"] == "section"
    assert len(entry["caps_moved"]) == 2
    assert report["fit_after"]["iou"] > report["fit_before"]["iou"]
    assert report["fit_against"] == "the input's surface (its generalized winding number)"


def test_in_input_units_keeps_the_solid(refined: dict[str, Any]) -> None:
    """The refined program mapped to the input's units is the same solid, scaled and moved back."""
    from secad.cad.refine.refine import in_input_units

    program = refined["result"].program
    converted = in_input_units(program)
    validate_program(converted)
    assert converted["boolean"] == program["boolean"]
    assert [c.get("relations") for c in converted["cylinders"]] == [c.get("relations") for c in program["cylinders"]]
    scale = program["normalization"]["scale"]
    assert build_solid(converted).volume() == pytest.approx(refined["built"].volume() * scale**3, rel=1e-3)


def test_a_loop_of_two_lines_encloses_nothing() -> None:
    """A network loop that runs out along a line and back (two lines, as a fit of a sliver contour can
    give) holds no points; the cylinder's other loops still do."""
    from secad.cad.refine.occupancy import cylinder_inside

    def line(start: tuple[float, float], end: tuple[float, float]) -> dict[str, Any]:
        return {"type": "line", "start": list(start), "end": list(end)}

    square = [line((-0.2, -0.2), (0.2, -0.2)), line((0.2, -0.2), (0.2, 0.2))]
    square += [line((0.2, 0.2), (-0.2, 0.2)), line((-0.2, 0.2), (-0.2, -0.2))]
    sliver = [line((0.3, 0.0), (0.35, 0.01)), line((0.35, 0.01), (0.3, 0.0))]
    cylinder = {"rotation": np.eye(3).tolist(), "origin": [0.0, 0.0, 0.0], "half_height": 0.1}
    points = np.array([[0.0, 0.0, 0.0], [0.32, 0.004, 0.0], [0.5, 0.5, 0.0]])
    only_sliver = {**cylinder, "loops": [{"depth": 0, "parent": None, "curves": sliver}]}
    assert not cylinder_inside(only_sliver, points).any()
    loops = [{"depth": 0, "parent": None, "curves": curves} for curves in (square, sliver)]
    both = {**cylinder, "loops": loops}
    assert cylinder_inside(both, points).tolist() == [True, False, False]


def test_the_build_fallback_is_bounded_by_a_count_of_builds(monkeypatch: pytest.MonkeyPatch) -> None:
    """Where every build fails, the one-at-a-time fallback stops after `fallback_builds` builds: a count,
    the same on every machine, not seconds."""
    from secad.cad.refine import refine as refine_module

    pytest.importorskip("build123d")
    _, surface, program = _proposal_of("plate_holes_boss")
    real = refine_module._acceptable
    calls: list[int] = []

    def always_fails(refined: dict[str, Any], config: RefineConfig, units: str) -> tuple[Any, list[str]]:
        calls.append(len(refined["cylinders"]))
        built, _ = real(refined, config, units)
        return built, ["a problem every build has"]

    monkeypatch.setattr(refine_module, "_acceptable", always_fails)
    result = refine_program(copy.deepcopy(program), surface, RefineConfig(fallback_builds=4))
    notes = result.report["build"]
    assert len(notes["attempts"]) == 3 and len(calls) == 3 + 4
    assert notes["fallback_builds"] == 4 and notes["builds_spent"] is True
    assert not result.report["applied"] and result.report["kept_network_because"] == "no extrusion fits the input"
    with pytest.raises(Exception, match="fallback_builds"):
        RefineConfig(fallback_builds=0)


def test_a_network_region_picks_parts_of_the_section_but_draws_none_of_its_edges() -> None:
    """A network cylinder's profile is the section where its grown region covers it, plus the slivers of
    the section that the region misses (a corner it rounded off): the profile's edges are the input's.
    A part of the section the region leaves out as a whole stays out."""
    import shapely
    from shapely.geometry import MultiPolygon, Point, box

    from secad.cad.refine.refine import _network_profile

    config = RefineConfig()
    # an L of two legs 0.2 wide; the network's region rounds its outer corner off by less than the margin
    section = MultiPolygon([shapely.union(box(-0.4, -0.4, 0.4, -0.2), box(-0.4, -0.4, -0.2, 0.4))])
    rounded = shapely.intersection(section.buffer(0.05), Point(0.0, 0.0).buffer(0.54))
    assert shapely.difference(section, rounded).area > 1e-4  # three corners
    profile = _network_profile(section, rounded, config)
    assert shapely.symmetric_difference(profile, section).area < 1e-9
    # a region over the horizontal leg alone: the vertical leg above it is no sliver and stays out
    one_leg = box(-0.45, -0.45, 0.45, -0.2)
    profile = _network_profile(section, one_leg, config)
    assert abs(profile.area - 0.8 * 0.2) < 1e-9


def test_a_hole_cut_in_pieces_is_one_cut_across_a_thin_gap() -> None:
    """Three cut pieces of one circle along an axis, the last two parted by a gap: touching pieces
    are one cut first, then the gap is bridged where the circle fits the sections there, and only
    there."""
    from shapely.geometry import Point

    from secad.cad.refine.assembly import SlabPiece, merge_stacked

    circle = Point(0.0, 0.0).buffer(0.1, quad_segs=16)

    def pieces() -> list[SlabPiece]:
        return [SlabPiece("cut", 1, low, high, circle, {"complement"}, set())
                for low, high in ((-0.3, -0.1), (0.0, 0.2), (-0.1, -0.05))]

    asked: list[tuple[float, float]] = []

    def fits(piece: SlabPiece, low: float, high: float) -> bool:
        asked.append((low, high))
        return True

    merged = merge_stacked(pieces(), RefineConfig(), fits)
    assert [(p.low, p.high) for p in merged] == [(-0.3, 0.2)]
    assert asked == [(-0.05, 0.0)]  # the touching pieces first: only the gap is asked about
    kept = merge_stacked(pieces(), RefineConfig(), lambda piece, low, high: False)
    assert sorted((p.low, p.high) for p in kept) == [(-0.3, -0.05), (0.0, 0.2)]


def test_a_sliver_between_cylinders_is_drawn_away_on_the_smallest_of_them() -> None:
    """After a fitted build fails, the fewest extrusions drawn as exact polygons: those that failed,
    and for each face the mesher cannot fill, the least voluminous of the cylinders it lies on (unless
    one of them is drawn otherwise already); and every one named, for the next attempt."""
    from shapely.geometry import MultiPolygon, box

    from secad.cad.refine.assembly import Extrusion
    from secad.cad.refine.refine import _exact_positions
    from secad.cad.solid import BuiltSolid, CylinderFailure

    def extrusion(size: float, height: float) -> Extrusion:
        return Extrusion("add", np.eye(3), 0.0, height, MultiPolygon([box(0, 0, size, size)]), [], [])

    extrusions = [extrusion(1.0, 1.0), extrusion(0.5, 1.0), extrusion(0.2, 0.1), extrusion(2.0, 1.0)]
    indices = [10, 11, 12, 13]
    built = BuiltSolid(shape=None, failures=[CylinderFailure(13, "union", "invalid")],
                       unmeshable=[10, 11, 12, 13], unmeshed_face_owners=[[10, 11], [12, 13], [10, 12]])
    fewest, named = _exact_positions(built, indices, extrusions)
    # [10, 11]: 11 is the smaller; [12, 13]: 13 failed already; [10, 12]: 12 is the smaller
    assert fewest == {1, 2, 3}
    assert named == {0, 1, 2, 3}


def test_tapered_slabs_beyond_the_slab_budget_are_cut_more_coarsely() -> None:
    """Each frustum of a stack is a slab whose section shrinks along it; cut into `subdivisions` each
    they would make more slabs than `max_slabs`, and the axis (the part's only one) would be dropped.
    Each is cut into as many as the budget allows instead, the widest first."""
    from secad.cad.refine import sections
    from secad.cad.refine.axes import candidate_axes

    frustums = []
    for level, radius in enumerate((0.9, 0.75, 0.6, 0.45, 0.3)):
        frustum = trimesh.creation.cylinder(radius=radius, height=0.3, sections=64)
        top = frustum.vertices[:, 2] > 0
        frustum.vertices[top, :2] *= 0.7
        frustum.apply_translation([0.0, 0.0, 0.3 * level - 0.6])
        frustums.append(frustum)
    surface = MeshSurface(trimesh.util.concatenate(frustums))
    config = RefineConfig(max_slabs=20)
    along = next(axis for axis in candidate_axes(surface, config) if abs(axis.normal[2]) > 0.999)
    coarse = sections.slab_levels(surface, along, config)
    assert len(coarse) - 1 == 5 and 5 * config.subdivisions > config.max_slabs
    decomposition = sections.decompose(surface, along, config)
    assert decomposition is not None and len(decomposition.slabs) == config.max_slabs
    steps = [int(np.sum((decomposition.levels[:-1] >= low - 1e-9) & (decomposition.levels[:-1] < high - 1e-9)))
             for low, high in zip(coarse[:-1], coarse[1:], strict=True)]
    assert min(steps) >= 2 and steps == sorted(steps, reverse=True)


def test_subdivision_counts_spend_the_spare_slabs_where_the_section_changes_most() -> None:
    from secad.cad.refine.sections import subdivision_counts

    assert subdivision_counts(np.array([0.0, 2.0, 1.0]), 10, 40).tolist() == [1, 10, 10]
    counts = subdivision_counts(np.array([0.0, 4.0, 1.0, 0.0]), 10, 12)
    assert counts.sum() == 12 and counts[0] == counts[3] == 1 and counts[1] > counts[2] > 1
    assert subdivision_counts(np.array([1.0, 1.0]), 10, 2).tolist() == [1, 1]


def test_an_exact_polygon_keeps_its_own_vertices_where_snapping_would_make_it_touch_itself() -> None:
    """Two squares joined by a neck thinner than the sketches' share distance: snapped onto the
    vertices another sketch of the plane has at the neck, both sides of the neck meet, and the wire
    through those vertices twice does not close. The ring keeps its own vertices there."""
    from shapely.geometry import LinearRing, MultiPolygon, Polygon

    from secad.cad import brep
    from secad.cad.refine import fitting
    from secad.cad.refine.assembly import polygon_loops
    from secad.cad.solid import make_curve

    config = RefineConfig()
    neck = 0.4 * config.share_distance
    outline = [(-1.0, -0.5), (-0.01, -0.5), (-0.01, -neck), (0.01, -neck), (0.01, -0.5), (1.0, -0.5), (1.0, 0.5),
               (0.01, 0.5), (0.01, neck), (-0.01, neck), (-0.01, 0.5), (-1.0, 0.5)]
    region = MultiPolygon([Polygon(outline)])
    registry = fitting.SketchRegistry(config.share_distance, config.snap_distance)
    registry.next_loop()
    for point in ((-0.01, 0.0), (0.01, 0.0)):  # the other sketch's vertices, at the neck's middle
        registry.point(np.array(point))
    (loop,) = polygon_loops(region, config, registry)
    ring = np.array([curve["start"] for curve in loop["curves"]])
    assert LinearRing(ring).is_simple
    assert brep.loop([make_curve(curve) for curve in loop["curves"]]).Closed()
