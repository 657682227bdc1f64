"""Round trips of the CAD conversion on analytic sketches (no network): contours, curves, B-rep,
STEP, program.py, post-processing and failure reporting."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from secad.cad import brep
from secad.cad.convert import ConvertConfig, convert_field, write_outputs
from secad.cad.program import count_primitives, load_program
from secad.cad.solid import build_solid
from secad.shape_field import ExtrusionField, ShapeField


def box_sdf(points: np.ndarray, center: tuple[float, float], half: tuple[float, float]) -> np.ndarray:
    d = np.abs(points - np.asarray(center)) - np.asarray(half)
    return np.linalg.norm(np.maximum(d, 0.0), axis=1) + np.minimum(d.max(axis=1), 0.0)


def disc_sdf(points: np.ndarray, center: tuple[float, float], radius: float) -> np.ndarray:
    return np.linalg.norm(points - np.asarray(center), axis=1) - radius


def rectangle_with_hole(points: np.ndarray) -> np.ndarray:
    return np.maximum(box_sdf(points, (0.0, 0.0), (0.3, 0.2)), -disc_sdf(points, (0.05, 0.0), 0.1))


RECTANGLE_WITH_HOLE_AREA = 0.6 * 0.4 - np.pi * 0.1**2


def l_profile(points: np.ndarray) -> np.ndarray:
    return np.minimum(box_sdf(points, (-0.2, 0.05), (0.1, 0.25)), box_sdf(points, (0.05, -0.15), (0.35, 0.05)))


L_PROFILE_AREA = 0.2 * 0.5 + 0.7 * 0.1 - 0.2 * 0.1


def disc_in_ring_in_square(points: np.ndarray) -> np.ndarray:
    """Depth 0: a square with a round hole (depth 1) and a disc in that hole (depth 2)."""
    square_with_hole = np.maximum(box_sdf(points, (0.0, 0.0), (0.4, 0.4)), -disc_sdf(points, (0.0, 0.0), 0.3))
    return np.minimum(square_with_hole, disc_sdf(points, (0.0, 0.0), 0.12))


NESTED_AREA = 0.8 * 0.8 - np.pi * 0.3**2 + np.pi * 0.12**2


def rotation_quaternion(axis: tuple[float, float, float], angle: float) -> np.ndarray:
    axis_array = np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis)
    return np.concatenate([[np.cos(angle / 2)], np.sin(angle / 2) * axis_array])


IDENTITY = np.array([1.0, 0.0, 0.0, 0.0])
TILTED = rotation_quaternion((1.0, 1.0, 0.3), 0.5)
FAST = {"overlap_resolution": 32, "freecad": False}  # the FreeCAD export has tests of its own


def field_of(
    *cylinders: ExtrusionField, center: tuple[float, float, float] = (0, 0, 0), scale: float = 1.0
) -> ShapeField:
    return ShapeField(name="analytic", cylinders=list(cylinders), center=np.asarray(center, float), scale=scale)


def reimported(step_path: Path) -> object:
    from build123d import import_step

    return import_step(str(step_path)).wrapped


@pytest.mark.parametrize("curves", ["lines-arcs", "bspline"])
@pytest.mark.parametrize(
    ("sketch", "area", "quaternion"),
    [
        (rectangle_with_hole, RECTANGLE_WITH_HOLE_AREA, TILTED),
        (l_profile, L_PROFILE_AREA, IDENTITY),
        (disc_in_ring_in_square, NESTED_AREA, TILTED),
    ],
    ids=["rectangle-hole-rotated", "l-profile", "nested-rotated"],
)
def test_step_round_trip_volume(tmp_path: Path, sketch, area: float, quaternion: np.ndarray, curves: str) -> None:
    half_height = 0.12
    field = field_of(ExtrusionField(quaternion, np.array([0.02, -0.03, 0.01]), half_height, sketch))
    result = convert_field(field, ConvertConfig(curves=curves, normalized=True, **FAST))
    assert result.valid and not result.built.failures
    write_outputs(result, tmp_path / "out")
    shape = reimported(tmp_path / "out" / "model.step")
    assert brep.problems(shape) == []
    expected = area * 2 * half_height
    assert brep.volume(shape) == pytest.approx(expected, rel=0.01)


def test_lines_arcs_gives_four_lines_and_a_circle() -> None:
    field = field_of(ExtrusionField(TILTED, np.zeros(3), 0.1, rectangle_with_hole))
    result = convert_field(field, ConvertConfig(**FAST))
    (cylinder,) = result.program["cylinders"]
    outer, hole = cylinder["loops"]
    assert (outer["depth"], outer["operation"], hole["depth"], hole["operation"]) == (0, "add", 1, "cut")
    assert [curve["type"] for curve in outer["curves"]] == ["line"] * 4
    assert [curve["type"] for curve in hole["curves"]] == ["circle"]
    corners = sorted(tuple(np.round(curve["start"], 3)) for curve in outer["curves"])
    assert corners == [(-0.3, -0.2), (-0.3, 0.2), (0.3, -0.2), (0.3, 0.2)]  # sharp and exact
    assert hole["curves"][0]["radius"] == pytest.approx(0.1, abs=1e-3)
    assert count_primitives(result.program) == 2


def test_nested_loops_have_depths_and_parents() -> None:
    result = convert_field(
        field_of(ExtrusionField(IDENTITY, np.zeros(3), 0.1, disc_in_ring_in_square)), ConvertConfig(**FAST)
    )
    loops = result.program["cylinders"][0]["loops"]
    assert [(loop["depth"], loop["parent"]) for loop in loops] == [(0, None), (1, 0), (2, 1)]
    assert [loop["operation"] for loop in loops] == ["add", "cut", "add"]


def test_input_units_and_program_script(tmp_path: Path) -> None:
    """Outputs are in the input's units (x * scale + center); program.py rebuilds the same solid."""
    center, scale, half_height = (100.0, -20.0, 5.0), 40.0, 0.1
    field = field_of(
        ExtrusionField(TILTED, np.array([0.1, 0.0, -0.05]), half_height, l_profile), center=center, scale=scale
    )
    result = convert_field(field, ConvertConfig(**FAST))
    out = tmp_path / "out"
    report = write_outputs(result, out)
    expected = L_PROFILE_AREA * 2 * half_height * scale**3
    assert report["volume"] == pytest.approx(expected, rel=0.01)
    program = load_program(out / "program.json")
    assert program["units"] == "input"
    assert program["cylinders"][0]["origin"] == pytest.approx(np.array([0.1, 0.0, -0.05]) * scale + center, abs=1e-6)

    target = tmp_path / "edited.step"
    run = subprocess.run(
        [sys.executable, str(out / "program.py"), str(target)], capture_output=True, text=True, timeout=120
    )
    assert run.returncode == 0, run.stderr
    printed = float(run.stdout.split("volume")[-1])
    assert printed == pytest.approx(report["volume"], rel=1e-3)
    rebuilt = reimported(target)
    assert brep.problems(rebuilt) == []
    assert brep.volume(rebuilt) == pytest.approx(report["volume"], rel=1e-3)
    # where the solid is, not only how large: the two solids coincide
    assert brep.symmetric_difference_volume(rebuilt, reimported(out / "model.step")) < 1e-3 * report["volume"]

    default = subprocess.run([sys.executable, str(out / "program.py")], capture_output=True, text=True, timeout=120)
    assert default.returncode == 0 and (out / "program.step").is_file()


def test_output_folder_contents(tmp_path: Path) -> None:
    import ezdxf
    import trimesh

    field = field_of(
        ExtrusionField(IDENTITY, np.zeros(3), 0.1, rectangle_with_hole),
        ExtrusionField(rotation_quaternion((1, 0, 0), np.pi / 2), np.array([0.0, 0.1, 0.0]), 0.05, l_profile),
    )
    out = tmp_path / "out"
    report = write_outputs(convert_field(field, ConvertConfig(**{**FAST, "freecad": True})), out)
    for name in ("model.step", "model.stl", "model.glb", "program.json", "program.py", "report.json"):
        assert (out / name).is_file(), name
    on_disk = json.loads((out / "report.json").read_text())
    assert on_disk["num_primitives"] == report["num_primitives"] == 3 and on_disk["valid"] is True
    freecad = ["model.FCMacro", "model.FCStd"] if on_disk["freecad"].get("freecad") else ["model.FCMacro"]
    assert sorted(on_disk["files"]) == sorted(
        ["model.step", "model.stl", "model.glb", "program.json", "program.py", *freecad]
        + [f"sketches/cylinder_{i}.{suffix}" for i in (0, 1) for suffix in ("png", "svg", "dxf")]
    )
    assert all((out / name).is_file() for name in on_disk["files"])
    scene = trimesh.load(out / "model.glb")
    assert sorted(scene.graph.nodes_geometry) == ["cylinder_0", "cylinder_1"]
    colours = {tuple(scene.geometry[name].visual.face_colors[0]) for name in scene.geometry}
    assert len(colours) == 2
    stl = trimesh.load(out / "model.stl")
    assert stl.is_watertight
    assert stl.volume == pytest.approx(report["volume"], rel=0.01)
    document = ezdxf.readfile(out / "sketches" / "cylinder_0.dxf")
    assert sorted(entity.dxftype() for entity in document.modelspace()) == ["CIRCLE"] + ["LINE"] * 4
    assert (out / "sketches" / "cylinder_1.png").stat().st_size > 0
    assert "<path" in (out / "sketches" / "cylinder_1.svg").read_text()


def test_postprocessing_drops_duplicate_flat_and_empty() -> None:
    def nothing(points: np.ndarray) -> np.ndarray:
        return np.ones(len(points))

    field = field_of(
        ExtrusionField(IDENTITY, np.zeros(3), 0.2, rectangle_with_hole),
        ExtrusionField(IDENTITY, np.array([0.0, 0.0, 0.005]), 0.19, rectangle_with_hole),  # inside the first
        ExtrusionField(IDENTITY, np.array([0.0, 0.0, 0.3]), 0.005, l_profile),  # flat
        ExtrusionField(IDENTITY, np.zeros(3), 0.2, nothing),  # empty sketch
        ExtrusionField(TILTED, np.array([0.1, 0.1, 0.1]), 0.1, l_profile),  # kept
    )
    result = convert_field(field, ConvertConfig(**FAST))
    reasons = {entry.index: entry.reason for entry in result.dropped}
    assert sorted(reasons) == [1, 2, 3]
    assert "overlaps cylinder 0" in reasons[1]
    assert "flat" in reasons[2] and "empty" in reasons[3]
    assert [c["index"] for c in result.program["cylinders"]] == [0, 4]
    assert result.valid


def test_specks_are_dropped() -> None:
    def square_and_speck(points: np.ndarray) -> np.ndarray:
        return np.minimum(box_sdf(points, (0.0, 0.0), (0.2, 0.2)), disc_sdf(points, (0.4, 0.4), 0.004))

    result = convert_field(
        field_of(ExtrusionField(IDENTITY, np.zeros(3), 0.1, square_and_speck)), ConvertConfig(**FAST)
    )
    assert count_primitives(result.program) == 1


def _square_loop(size: float, depth: int = 0, parent: int | None = None) -> dict:
    corners = [(-size, -size), (size, -size), (size, size), (-size, size)]
    return {
        "depth": depth,
        "operation": "add" if depth % 2 == 0 else "cut",
        "parent": parent,
        "curves": [{"type": "line", "start": corners[i], "end": corners[(i + 1) % 4]} for i in range(4)],
    }


def _program(*cylinders: dict) -> dict:
    return {
        "format": "secad-program",
        "version": 1,
        "units": "normalized",
        "normalization": {"center": [0, 0, 0], "scale": 1.0},
        "cylinders": list(cylinders),
        "boolean": "union",
    }


def _cylinder(index: int, loops: list[dict], origin=(0.0, 0.0, 0.0)) -> dict:
    return {
        "index": index,
        "origin": list(origin),
        "rotation": np.eye(3).tolist(),
        "quaternion": [1, 0, 0, 0],
        "half_height": 0.1,
        "loops": loops,
    }


def test_failing_cylinder_is_reported_not_raised() -> None:
    bowtie = {
        "depth": 0,
        "operation": "add",
        "parent": None,
        "curves": [
            {"type": "line", "start": [0, 0], "end": [0.2, 0.2]},
            {"type": "line", "start": [0.2, 0.2], "end": [0.2, 0]},
            {"type": "line", "start": [0.2, 0], "end": [0, 0.2]},
            {"type": "line", "start": [0, 0.2], "end": [0, 0]},
        ],
    }
    crossing_hole = _square_loop(0.1, 1, 0)  # a hole that sticks out of its outer loop
    for curve in crossing_hole["curves"]:
        curve["start"] = [curve["start"][0] + 0.08, curve["start"][1]]
        curve["end"] = [curve["end"][0] + 0.08, curve["end"][1]]
    gap = _square_loop(0.1)
    gap["curves"][2]["start"] = [0.05, 0.1]  # the loop does not close
    program = _program(
        _cylinder(0, [_square_loop(0.2), _square_loop(0.1, 1, 0)]),
        _cylinder(1, [bowtie], origin=(0.3, 0.0, 0.0)),
        _cylinder(2, [gap], origin=(0.0, 0.3, 0.0)),
        _cylinder(3, [_square_loop(0.1), crossing_hole], origin=(0.0, -0.3, 0.0)),
    )
    built = build_solid(program)
    assert built.valid
    failures = {failure.index: failure for failure in built.failures}
    assert sorted(failures) == [1, 2, 3]
    assert failures[1].stage == "check" and "degenerate" in failures[1].reason  # ShapeFix flattens it
    assert failures[3].stage == "check" and "invalid face" in failures[3].reason
    assert failures[2].stage == "build" and failures[2].reason
    assert sorted(built.cylinder_shapes) == [0]
    assert built.volume() == pytest.approx((0.4**2 - 0.2**2) * 0.2, rel=1e-3)


def test_invalid_solid_writes_no_step(tmp_path: Path) -> None:
    """Without a valid solid the folder holds the program and the report, which says why, but no STEP."""
    result = convert_field(field_of(ExtrusionField(IDENTITY, np.zeros(3), 0.1, l_profile)), ConvertConfig(**FAST))
    result.built = build_solid(_program(_cylinder(0, [_square_loop(0.0)])))
    report = write_outputs(result, tmp_path / "out")
    assert not (tmp_path / "out" / "model.step").exists()
    assert (tmp_path / "out" / "program.json").is_file()
    on_disk = json.loads((tmp_path / "out" / "report.json").read_text())
    assert on_disk["valid"] is False and on_disk["problems"] == report["problems"] != []


def test_invalid_program_is_not_a_valid_solid() -> None:
    built = build_solid(_program(_cylinder(0, [_square_loop(0.0)])))
    assert not built.valid and built.shape is None and built.problems
    assert built.failures[0].index == 0


def _clockwise(loop: dict) -> dict:
    curves = [{"type": "line", "start": c["end"], "end": c["start"]} for c in reversed(loop["curves"])]
    return {**loop, "curves": curves}


def test_a_clockwise_profile_extrudes_to_an_outward_solid(tmp_path: Path) -> None:
    from secad.cad.exporters import write_step

    built = build_solid(_program(_cylinder(0, [_clockwise(_square_loop(0.2))])))
    assert built.valid
    assert brep.signed_volume(built.shape) == pytest.approx(0.4 * 0.4 * 0.2, rel=1e-6)
    write_step(built.shape, tmp_path / "model.step")
    assert brep.step_signed_volume(str(tmp_path / "model.step")) == pytest.approx(0.4 * 0.4 * 0.2, rel=1e-6)


def test_the_step_file_is_read_back_once(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Both checks of the written file (turned inside out? the same solid?) take one reading of it: a
    large part's STEP file takes seconds to read."""
    from secad.cad.exporters import write_step

    reads = []
    read = brep.step_signed_volume
    monkeypatch.setattr(brep, "step_signed_volume", lambda path: reads.append(path) or read(path))
    built = build_solid(_program(_cylinder(0, [_square_loop(0.2)])))
    write_step(built.shape, tmp_path / "model.step")
    assert len(reads) == 1 and read(str(tmp_path / "model.step")) == pytest.approx(0.4 * 0.4 * 0.2, rel=1e-6)


def test_a_model_that_the_step_writer_turns_inside_out_is_written_outward(tmp_path: Path) -> None:
    """A fine-tuned model (a real fixture) whose valid solid reads back from OpenCascade's STEP writer
    with its volume negated, which the evaluator (rightly) calls no valid solid."""
    from secad.cad.exporters import write_step

    program = load_program(Path(__file__).parent / "data" / "programs" / "step_writer_inverts.json")
    built = build_solid(program)
    volume = brep.signed_volume(built.shape)
    assert built.valid and volume > 0
    write_step(built.shape, tmp_path / "model.step")
    assert brep.step_signed_volume(str(tmp_path / "model.step")) == pytest.approx(volume, rel=1e-4)
    # Its loops cross themselves and are valid only as ShapeFix repairs them, which the converter now
    # refits as polygons so that program.py (drawing loops as they are) can rebuild every model.
    assert built.repaired


def _fails_its_check(built) -> None:  # noqa: ANN001 - a BuiltSolid
    from secad.cad.solid import CylinderFailure

    built.failures.append(CylinderFailure(0, "check", "BRepCheck found defects: 1 invalid wire"))


def _cannot_be_meshed(built) -> None:  # noqa: ANN001 - a BuiltSolid
    built.valid, built.problems, built.unmeshable = False, ["OpenCascade cannot triangulate 2 faces"], [0]


@pytest.mark.parametrize("spoil", [_fails_its_check, _cannot_be_meshed], ids=["check", "mesher"])
def test_curves_that_fail_the_brep_are_refitted_as_polygons(monkeypatch: pytest.MonkeyPatch, spoil) -> None:
    """The first build of a cylinder whose fit holds arcs fails its check (as OpenCascade does on a
    tiny self-intersection where two fits meet) or leaves faces the mesher cannot fill; the converter
    retries with the contour's polygon."""
    import secad.cad.convert as convert

    real_build = convert.build_solid
    calls: list[list[str]] = []

    def build_spoiling_arcs(program: dict):  # noqa: ANN202
        kinds = sorted({curve["type"] for c in program["cylinders"] for loop in c["loops"] for curve in loop["curves"]})
        calls.append(kinds)
        built = real_build(program)
        if kinds != ["line"]:
            spoil(built)
        return built

    monkeypatch.setattr(convert, "build_solid", build_spoiling_arcs)
    field = field_of(ExtrusionField(IDENTITY, np.zeros(3), 0.1, lambda p: disc_sdf(p, (0.0, 0.0), 0.3)))
    result = convert_field(field, ConvertConfig(normalized=True, **FAST))
    assert len(calls) == 2 and calls[0] != ["line"] and calls[1] == ["line"]
    assert result.valid and not result.built.failures
    assert [c["index"] for c in result.program["cylinders"]] == [0]
    assert brep.volume(result.built.shape) == pytest.approx(np.pi * 0.3**2 * 0.2, rel=0.02)


# ------------------------------------------------------------------------------------ the trim box


def test_a_model_is_trimmed_to_the_inputs_bounding_box_and_program_py_trims_the_same(tmp_path: Path) -> None:
    """An extrusion running on past the input's box (where the network saw no samples) is cut back
    to the box grown by the margin, in the output's units; program.py rebuilds the trimmed solid."""
    center, scale, margin = (10.0, 0.0, -4.0), 2.0, 1.0 / 64.0
    # a 0.6 x 0.4 plate, 0.8 thick along z; the input is only 0.2 thick
    field = field_of(
        ExtrusionField(IDENTITY, np.zeros(3), 0.4, lambda p: box_sdf(p, (0.0, 0.0), (0.3, 0.2))),
        center=center,
        scale=scale,
    )
    field.bounds = np.array([[-0.5, -0.5, -0.1], [0.5, 0.5, 0.1]])
    result = convert_field(field, ConvertConfig(trim_margin=margin, **FAST))
    out = tmp_path / "out"
    report = write_outputs(result, out)
    assert report["trim"]["applied"] and report["trim"]["failure"] is None
    kept_thickness = 0.2 + 2 * margin
    assert report["volume"] == pytest.approx(0.6 * 0.4 * kept_thickness * scale**3, rel=0.01)
    program = load_program(out / "program.json")
    lower = np.array([-0.5, -0.5, -0.1]) - margin
    assert program["trim"]["min"] == pytest.approx(lower * scale + np.asarray(center), abs=1e-6)
    run = subprocess.run(
        [sys.executable, str(out / "program.py"), str(tmp_path / "rebuilt.step")], capture_output=True, text=True,
        timeout=120,
    )
    assert run.returncode == 0, run.stderr
    assert float(run.stdout.split("volume")[-1]) == pytest.approx(report["volume"], rel=1e-3)

    untrimmed = convert_field(field, ConvertConfig(trim=False, **FAST))
    assert "trim" not in untrimmed.program
    assert untrimmed.built.volume() == pytest.approx(0.6 * 0.4 * 0.8 * scale**3, rel=0.01)


def test_a_trim_box_that_misses_the_model_leaves_it_whole_and_says_so() -> None:
    program = _program(_cylinder(0, [_square_loop(0.2)]))
    program["trim"] = {"min": [0.5, 0.5, 0.5], "max": [0.9, 0.9, 0.9]}
    built = build_solid(program)
    assert built.valid and built.trim_failure == "nothing of the model lies inside the box"
    assert built.volume() == pytest.approx(0.4 * 0.4 * 0.2, rel=1e-3)


def test_a_program_with_a_malformed_trim_box_is_refused() -> None:
    from secad.cad.program import validate_program
    from secad.errors import InputError

    for trim, message in (
        ({"min": [0, 0, 0]}, "'min' and 'max'"),
        ({"min": [0, 0, 0], "max": [1, float("nan"), 1]}, "trim 'max'"),
        ({"min": [0, 0, 0], "max": [1, 0, 1]}, "is empty"),
    ):
        program = {**_program(_cylinder(0, [_square_loop(0.2)])), "trim": trim}
        with pytest.raises(InputError, match=message):
            validate_program(program, "program.json")


def test_no_trim_reaches_every_command_that_converts() -> None:
    from secad.cli import build_parser

    parser = build_parser()
    for argv in (
        ["convert", "state.pt", "-o", "out"],
        ["reconstruct", "part.stl", "-o", "out"],
        ["bench", "quality", "val", "-o", "out"],
    ):
        assert parser.parse_args(argv).trim is True
        assert parser.parse_args([*argv, "--no-trim"]).trim is False


def test_a_solid_that_cannot_be_triangulated_gives_a_clear_error(monkeypatch: pytest.MonkeyPatch) -> None:
    from build123d import Solid

    from secad.cad import exporters
    from secad.errors import SecadError

    def no_triangulation(self, tolerance, angular_tolerance=0.1):  # noqa: ANN001, ANN202
        return None.NbNodes()  # what build123d does on a face OpenCascade left unmeshed

    monkeypatch.setattr(Solid, "tessellate", no_triangulation)
    with pytest.raises(SecadError, match="could not triangulate"):
        exporters.tessellate(brep.box([0.0, 0.0, 0.0], [1.0, 1.0, 1.0]), 1e-3)


def test_a_part_the_glb_cannot_show_is_left_out_and_said_so(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A cylinder's part is cut by the tools as the solid is but not checked (only the GLB shows it):
    one OpenCascade cannot triangulate leaves the GLB without it, not the model without its files."""
    import trimesh

    from secad.cad import exporters
    from secad.errors import SecadError

    field = field_of(
        ExtrusionField(IDENTITY, np.zeros(3), 0.1, rectangle_with_hole),
        ExtrusionField(rotation_quaternion((1, 0, 0), np.pi / 2), np.array([0.0, 0.1, 0.0]), 0.05, l_profile),
    )
    result = convert_field(field, ConvertConfig(**FAST))
    unshowable = result.built.cylinder_shapes[1]
    tessellate = exporters.tessellate

    def failing(shape, tolerance, angular_tolerance=0.2):  # noqa: ANN001, ANN202
        if shape is unshowable:
            raise SecadError("OpenCascade could not triangulate the solid")
        return tessellate(shape, tolerance, angular_tolerance)

    monkeypatch.setattr(exporters, "tessellate", failing)
    report = write_outputs(result, tmp_path / "out")
    assert report["glb_left_out"]["cylinders"] == [1]
    assert sorted(trimesh.load(tmp_path / "out" / "model.glb").graph.nodes_geometry) == ["cylinder_0"]
    assert trimesh.load(tmp_path / "out" / "model.stl").volume == pytest.approx(report["volume"], rel=0.01)
    # with no part to show, the GLB shows the solid whole
    parts = [id(shape) for shape in result.built.cylinder_shapes.values()]

    def failing_every_part(shape, tolerance, angular_tolerance=0.2):  # noqa: ANN001, ANN202
        if id(shape) in parts:
            raise SecadError("OpenCascade could not triangulate the solid")
        return tessellate(shape, tolerance, angular_tolerance)

    monkeypatch.setattr(exporters, "tessellate", failing_every_part)
    report = write_outputs(result, tmp_path / "none")
    assert report["glb_left_out"]["cylinders"] == [0, 1]
    assert list(trimesh.load(tmp_path / "none" / "model.glb").graph.nodes_geometry) == ["model"]


def test_trial_builds_make_no_per_cylinder_parts_until_asked(monkeypatch: pytest.MonkeyPatch) -> None:
    """The refinement builds many programs to check them; the per-cylinder parts (each cut by every
    tool) are made only when the GLB asks for them, and then as the boolean tree cut the solid."""
    program = {
        "format": "secad-program", "version": 1, "units": "input",
        "normalization": {"center": [0.0, 0.0, 0.0], "scale": 4.0},
        "cylinders": [
            {"index": i, "origin": origin, "rotation": np.eye(3).tolist(), "quaternion": [1.0, 0.0, 0.0, 0.0],
             "half_height": 0.5, "loops": [{"depth": 0, "operation": "add", "parent": None,
                                            "curves": [{"type": "circle", "center": [0.0, 0.0], "radius": radius}]}]}
            for i, origin, radius in ((0, [0.0, 0.0, 0.0], 2.0), (1, [1.5, 0.0, 0.5], 1.0), (2, [0.0, 0.0, 0.0], 0.5))
        ],
        "boolean": {"operation": "difference", "operands": [{"operation": "union", "operands": [0, 1]}, 2]},
    }
    cuts = []
    real_cut = brep.cut
    monkeypatch.setattr(brep, "cut", lambda first, second: cuts.append(1) or real_cut(first, second))
    built = build_solid(program)
    assert built.valid and len(cuts) == 1  # the solid's own difference
    parts = built.cylinder_shapes
    assert sorted(parts) == [0, 1] and len(cuts) == 3  # then each part of the model cut by the tool
    assert brep.volume(parts[0]) == pytest.approx(np.pi * (4.0 - 0.25), rel=1e-3)
    assert built.cylinder_shapes is parts  # made once


# ------------------------------------------------------------- OpenCascade booleans that go wrong

PROGRAMS = Path(__file__).parent / "data" / "programs"


def test_a_fuse_that_comes_back_invalid_is_retried_glued(monkeypatch: pytest.MonkeyPatch) -> None:
    """A wall standing on a plate shares a face with it: the case OpenCascade's glue option is for.
    When the plain fuse fails, the glued fuse is checked against its operands and kept."""
    plate = brep.box([0.0, 0.0, 0.0], [3.0, 3.0, 0.2])
    wall = brep.box([0.0, 0.0, 0.2], [0.02, 3.0, 1.7])
    def failing(first, second):  # noqa: ANN001, ANN202
        raise brep.BrepError("the boolean union failed")

    monkeypatch.setattr(brep, "fuse", failing)
    fused = brep.fused_checked(plate, wall)
    assert brep.problems(fused) == []
    assert brep.volume(fused) == pytest.approx(3.0 * 3.0 * 0.2 + 0.02 * 3.0 * 1.5, rel=1e-6)


def test_a_trim_that_loses_part_of_the_model_is_not_applied(tmp_path: Path) -> None:
    """A real fixture: a wall (volume 0.051) on a plate (1.554), from loops that cross themselves and
    that ShapeFix repaired. OpenCascade's booleans go wrong on them: the intersection with the box can
    come back valid but without the plate. The model must keep the plate, trimmed or not."""
    from secad.cad.solid import trim_report

    program = load_program(PROGRAMS / "wall_on_plate.json")
    built = build_solid(program)
    assert built.valid
    volume = brep.volume(built.shape)
    assert volume > 1.5
    report = trim_report(program, built)
    assert report["applied"] == (built.trim_failure is None)
    # whatever OpenCascade does with the box, the model and its trim agree where the model is
    lower, upper = program["trim"]["min"], program["trim"]["max"]
    trimmed, reason = brep.trimmed(built.shape, lower, upper)
    disagree, occupied = brep.disagreement(trimmed, [built.shape], lower, upper)
    assert occupied > 20 and disagree <= max(3, brep.DISAGREEMENT * occupied), reason
    assert built.repaired  # loops that cross themselves: the converter refits such cylinders as polygons


def test_the_real_fuse_that_goes_wrong_is_retried_glued_and_then_leaves_out_the_wall() -> None:
    """The wall and plate of the fixture, unpatched: OpenCascade's plain fuse comes back inside out,
    the glued retry disagrees with the operands at sample points, so the union keeps the plate and
    reports the wall as left out (rather than a wrong solid)."""
    from secad.cad.solid import build_cylinder

    program = load_program(PROGRAMS / "wall_on_plate.json")
    wall, plate = (brep.checked(build_cylinder(cylinder))[0] for cylinder in program["cylinders"])
    assert brep.problems(brep.fuse(wall, plate)) != []  # the failure the retry is for
    with pytest.raises(brep.BrepError, match="glued union disagrees with its operands"):
        brep.fused_checked(wall, plate)
    union, left_out = brep.union([wall, plate])
    assert brep.signed_volume(union) == pytest.approx(brep.volume(plate), rel=1e-6)
    assert list(left_out) == [0] and "larger shape at position 1" in left_out[0]


def test_the_real_unmeshable_cylinder_builds_once_its_loops_are_polygons() -> None:
    """The fixture's cylinder 0 has cap faces no mesher fills; the converter's remedy, the loops as
    polygons within the fit tolerance (`fitting.polygon_curves`), makes it a valid, meshable solid of
    nearly the same volume."""
    from secad.cad.curves import sample_loop
    from secad.cad.fitting import polygon_curves

    program = load_program(PROGRAMS / "unmeshable_caps.json")
    built = build_solid(program)
    assert not built.valid and built.unmeshable == [0]
    tolerance = 0.002 * program["normalization"]["scale"]
    for loop in program["cylinders"][0]["loops"]:
        loop["curves"] = polygon_curves(sample_loop(loop["curves"], 32), tolerance)
    refitted = build_solid(program)
    assert refitted.valid and refitted.unmeshable == [] and not refitted.failures
    assert refitted.volume() == pytest.approx(built.volume(), rel=0.03)


def test_union_leaves_out_the_smaller_shape_when_a_fuse_fails(monkeypatch: pytest.MonkeyPatch) -> None:
    """A sliver fused first must not push the body out of the model when the two cannot be fused."""
    def failing(first, second, volumes):  # noqa: ANN001, ANN202
        raise brep.BrepError("the boolean union failed")

    monkeypatch.setattr(brep, "_fused_checked", failing)
    sliver = brep.box([0.0, 0.0, 0.0], [1.0, 1.0, 0.01])
    body = brep.box([0.0, 0.0, 0.0], [1.0, 1.0, 1.0])
    corner = brep.box([2.0, 0.0, 0.0], [2.1, 0.1, 0.1])
    result, failures = brep.union([sliver, None, body, corner])
    assert brep.signed_volume(result) == pytest.approx(1.0)
    assert set(failures) == {0, 3}
    assert "larger shape at position 2" in failures[0] and "failed" in failures[3]


def test_a_union_whose_volume_is_impossible_is_not_accepted(monkeypatch: pytest.MonkeyPatch) -> None:
    """A fuse that OpenCascade reports done and BRepCheck passes can still be wrong; a volume below the
    larger operand's is caught, and the glued fuse is tried instead."""
    first = brep.box([0.0, 0.0, 0.0], [1.0, 1.0, 1.0])
    second = brep.box([0.5, 0.0, 0.0], [1.5, 1.0, 1.0])
    monkeypatch.setattr(brep, "fuse", lambda a, b: brep.box([0.0, 0.0, 0.0], [0.5, 1.0, 1.0]))
    glued: list[bool] = []
    real_glued = brep.fuse_glued
    monkeypatch.setattr(brep, "fuse_glued", lambda a, b: glued.append(True) or real_glued(a, b))
    fused = brep.fused_checked(first, second)
    assert glued and brep.signed_volume(fused) == pytest.approx(1.5, rel=1e-6)
    monkeypatch.setattr(brep, "fuse_glued", lambda a, b: brep.box([0.0, 0.0, 0.0], [3.0, 1.0, 1.0]))
    with pytest.raises(brep.BrepError, match="outside"):
        brep.fused_checked(first, second)


def test_a_solid_with_faces_the_mesher_cannot_fill_is_not_valid() -> None:
    """A real fixture whose cylinder 0 has crossing arcs that ShapeFix repairs into cap faces that
    BRepCheck passes but no mesher fills. The solid has no STL, so it is not valid, and the cylinder is
    named for the converter to refit."""
    built = build_solid(load_program(PROGRAMS / "unmeshable_caps.json"))
    assert not built.valid
    assert any("cannot triangulate" in problem for problem in built.problems)
    assert built.unmeshable == [0]


def test_boundary_faces_hold_the_points_on_a_solids_faces_only() -> None:
    """A point is on the boundary where a face lies within the tolerance: on a face, just off one,
    not deep inside the solid (a solid's distance there would be 0) nor beyond it."""
    from OCP.BRepPrimAPI import BRepPrimAPI_MakeBox
    from OCP.gp import gp_Pnt

    box = BRepPrimAPI_MakeBox(gp_Pnt(0.0, 0.0, 0.0), 2.0, 1.0, 0.5).Shape()
    boundary = brep.BoundaryFaces(box, 1e-3)
    assert boundary.holds((1.0, 0.5, 0.5)) and boundary.holds((2.0, 0.3, 0.2)) and boundary.holds((0.0, 0.0, 0.0))
    assert boundary.holds((1.0, 1.0005, 0.25)) and boundary.holds((1.0, 0.9995, 0.25))
    assert not boundary.holds((1.0, 0.5, 0.25)) and not boundary.holds((1.0, 1.01, 0.25))
    assert not boundary.holds((3.0, 3.0, 3.0))


def test_a_face_only_the_booleans_make_names_the_cylinders_that_bring_it() -> None:
    """A real fixture: five cylinders of a turned pipe tee's scan model (refitted arcs). Each meshes
    on its own, but their union and difference leave one planar face the mesher cannot fill. The
    cylinder on whose boundary it lies is named, not the others, and with its loops as polygons the
    solid is valid and meshes."""
    from secad.cad.curves import sample_loop
    from secad.cad.fitting import polygon_curves
    from secad.cad.solid import build_cylinder

    program = load_program(PROGRAMS / "sliver_between_cylinders.json")
    built = build_solid(program)
    assert not built.valid and built.problems == ["OpenCascade cannot triangulate 1 face"]
    size = brep.diagonal(built.shape)
    assert all(brep.untriangulated_faces(build_cylinder(c), size) == 0 for c in program["cylinders"])
    # the face's corners and a point inside it lie on cylinder 11's boundary only (9 and 12 touch it)
    assert built.unmeshable == [11] and built.unmeshed_face_owners == [[11]]
    tolerance = 0.002 * program["normalization"]["scale"]
    for cylinder in program["cylinders"]:
        if cylinder["index"] == 11:
            for loop in cylinder["loops"]:
                loop["curves"] = polygon_curves(sample_loop(loop["curves"], 32), tolerance)
    refitted = build_solid(program)
    assert refitted.valid and refitted.unmeshable == [] and not refitted.failures
    assert refitted.volume() == pytest.approx(built.volume(), rel=0.01)


def test_a_face_the_step_round_trip_leaves_unmeshable_is_a_problem_of_the_refined_solid() -> None:
    """A real fixture: five cylinders of a tube's scan model with a side missing. The solid is valid
    and meshes; written to STEP and read back (as `secad evaluate` and every CAD program read it),
    one face no longer meshes, so the refinement does not accept it."""
    from secad.cad.refine.refine import step_problems

    built = build_solid(load_program(PROGRAMS / "unmeshable_after_step.json"))
    assert built.valid and not built.problems
    assert step_problems(built.shape) == ["after a STEP round trip: OpenCascade cannot triangulate 1 face"]


# ------------------------------------------------------------------ loops that cross themselves


def test_crosses_itself_finds_a_bow_tie_and_passes_repeated_corners() -> None:
    from secad.cad.contours import crosses_itself

    square = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    assert not crosses_itself(square)
    assert not crosses_itself(np.repeat(square, 2, axis=0))  # each curve's end is the next one's start
    assert crosses_itself(square[[0, 2, 1, 3]])
    sides = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 1e-3], [1.0, 0.0], [0.0, 1e-3]])  # a side touches the other
    assert crosses_itself(sides)


def test_a_projection_that_pulls_the_sides_of_a_thin_part_together_is_not_taken() -> None:
    """Onto the zero level of s(x, y) = y, the loop around a thin strip collapses onto one line, its
    two sides on top of each other: the pixel contour is kept instead."""
    from secad.cad.contours import _projected_if_simple, crosses_itself, resample_closed

    strip = resample_closed(np.array([[-0.5, -0.004], [0.5, -0.004], [0.5, 0.004], [-0.5, 0.004]]), 0.002)
    kept = _projected_if_simple(lambda points: points[:, 1].copy(), strip, 0.004, iterations=6)
    assert not crosses_itself(kept)
    np.testing.assert_array_equal(kept, strip)
    # where the projection keeps the loop simple it is taken: a disc's contour moves onto the circle
    angles = np.linspace(0.0, 2 * np.pi, 200, endpoint=False)
    rough = 0.3 * np.c_[np.cos(angles), np.sin(angles)] * (1 + 0.01 * np.cos(7 * angles))[:, None]
    moved = _projected_if_simple(lambda points: disc_sdf(points, (0.0, 0.0), 0.3), rough, 0.004, iterations=6)
    np.testing.assert_allclose(np.linalg.norm(moved, axis=1), 0.3, atol=1e-6)


def test_fitted_curves_that_cross_themselves_become_a_polygon(monkeypatch: pytest.MonkeyPatch) -> None:
    """Curves fitted to a simple contour that cross (as they can on thin parts) are replaced by the
    contour's polygon before any B-rep is built."""
    import secad.cad.convert as convert
    from secad.cad.contours import crosses_itself

    angles = np.linspace(0.0, 2 * np.pi, 120, endpoint=False)
    contour = 0.3 * np.c_[np.cos(angles), np.sin(angles)]
    bow_tie = [
        {"type": "line", "start": [-0.3, -0.3], "end": [0.3, 0.3]},
        {"type": "line", "start": [0.3, 0.3], "end": [0.3, -0.3]},
        {"type": "line", "start": [0.3, -0.3], "end": [-0.3, 0.3]},
        {"type": "line", "start": [-0.3, 0.3], "end": [-0.3, -0.3]},
    ]
    monkeypatch.setattr(convert.fitting, "fit_lines_arcs", lambda points, pixel, config=None: bow_tie)
    fitted = convert.fit_loop(contour, 0.004, ConvertConfig())
    assert fitted != bow_tie and all(curve["type"] == "line" for curve in fitted)
    corners = np.array([curve["start"] for curve in fitted])
    assert not crosses_itself(corners)
    assert np.abs(np.linalg.norm(corners, axis=1) - 0.3).max() < 0.005


def test_the_distance_image_of_curves_is_signed_and_near_the_exact_distance() -> None:
    """The PNG's picture of a sketch without a learned SDF (a refined or edited one): a square with a
    round hole, negative in material, its values within a tenth of a pixel of the exact distance."""
    from secad.cad.sketches import curves_distance_image

    square = [
        {"type": "line", "start": [-1.0, -1.0], "end": [1.0, -1.0]},
        {"type": "line", "start": [1.0, -1.0], "end": [1.0, 1.0]},
        {"type": "line", "start": [1.0, 1.0], "end": [-1.0, 1.0]},
        {"type": "line", "start": [-1.0, 1.0], "end": [-1.0, -1.0]},
    ]
    hole = [{"type": "circle", "center": [0.0, 0.0], "radius": 0.5}]
    loops = [{"depth": 0, "parent": None, "curves": square}, {"depth": 1, "parent": 0, "curves": hole}]
    values, (x0, x1, y0, y1) = curves_distance_image(loops, size=100)
    pixel = (x1 - x0) / 100
    centres = x0 + (np.arange(100) + 0.5) * pixel
    x, y = np.meshgrid(centres, y0 + (np.arange(100) + 0.5) * pixel)
    outside_square = np.hypot(np.maximum(np.abs(x) - 1, 0), np.maximum(np.abs(y) - 1, 0))
    to_edges = np.where(outside_square > 0, outside_square, np.minimum(1 - np.abs(x), 1 - np.abs(y)))
    to_hole = np.abs(np.hypot(x, y) - 0.5)
    in_material = (np.maximum(np.abs(x), np.abs(y)) < 1) & (np.hypot(x, y) > 0.5)
    exact = np.where(in_material, -1.0, 1.0) * np.minimum(to_edges, to_hole)
    # the circle is a 48-sided polygon: its sagitta adds to the tenth of a pixel, and only pixels that
    # close to the circle may fall on the other side of it
    sagitta = 0.5 * (1 - np.cos(np.pi / 48))
    assert np.abs(values - exact).max() < 0.1 * pixel + sagitta + 1e-9
    assert (np.abs(exact[(values < 0) != (exact < 0)]) <= sagitta + 1e-9).all()
