"""The parametric FreeCAD document: model.FCStd opens and recomputes in FreeCAD to the package's solid,
its sketches solve without conflicts or redundancies, and editing a dimension (a Pad length, a
circle's diameter) changes the volume as it should. Skipped without FreeCAD."""

from __future__ import annotations

import copy
import json
import math
import shutil
import subprocess
import zipfile
from pathlib import Path
from typing import Any
from xml.etree import ElementTree

import pytest

from cad_programs import (
    L_PLATE_AREA,
    PLATE_VOLUME,
    PROGRAMS,
    all_programs,
    built_solid,
    circle,
    cylinder,
    loop,
    polygon_area,
    polyline,
    slot_with_arcs,
    z_profile,
)
from cad_programs import program as make_program
from secad.cad import brep, freecad
from secad.cad.freecad import FreeCADError, find_freecad, freecad_macro, write_freecad
from secad.cad.program import load_program
from secad.cad.solid import build_solid

needs_freecad = pytest.mark.skipif(find_freecad() is None, reason="FreeCAD (freecadcmd) is not installed")


ALL = all_programs()

# Opens each document, recomputes it, reports the states and the model's volume (of a fine
# triangulation, and "exact": Shape.Volume, right for planes and cylinders but percent-level off on
# B-spline faces) and exports its shape as BREP;
# then applies each edit (an object's property, or a named sketch constraint) and reports again;
# "properties" ([object, property] pairs) are reported as read after the first recompute.
_INSPECT = r"""
import json
import FreeCAD as App
import Mesh

def value(read):
    if hasattr(read, "Base"):  # a placement: its position
        return list(read.Base)
    return getattr(read, "Value", read)  # a quantity's number

def state(doc, model):
    shape = model.Shape
    return {"errors": [f"{o.Name}: {o.State}" for o in doc.Objects if "Invalid" in o.State or "Error" in o.State],
            "valid": shape.isValid() and len(shape.Solids) > 0, "exact": shape.Volume,
            "volume": Mesh.Mesh(shape.tessellate(1e-4 * shape.BoundBox.DiagonalLength)).Volume}

jobs = json.load(open(JOBS))
results = []
for job in jobs:
    doc = App.openDocument(job["fcstd"])
    doc.recompute()
    model = doc.getObject(job["model"])
    entry = state(doc, model)
    entry["properties"] = {f"{name}.{prop}": value(getattr(doc.getObject(name), prop))
                           for name, prop in job.get("properties", [])}
    model.Shape.exportBrep(job["fcstd"] + ".brep")
    entry["edits"] = []
    for edit in job["edits"]:
        target = doc.getObject(edit["object"])
        if "constraint" in edit:
            target.setDatum(edit["constraint"], App.Units.Quantity(edit["value"], App.Units.Length))
        else:
            setattr(target, edit["property"], edit["value"])
        doc.recompute()
        entry["edits"].append(state(doc, model))
    App.closeDocument(doc.Name)
    results.append(entry)
print("INSPECTED " + json.dumps(results))
"""


def inspect(jobs: list[dict[str, Any]], folder: Path) -> list[dict[str, Any]]:
    """Run _INSPECT over the jobs in one FreeCAD process."""
    found = find_freecad()
    assert found is not None
    (folder / "jobs.json").write_text(json.dumps(jobs))
    script = folder / "inspect.FCMacro"
    script.write_text(f"JOBS = {str(folder / 'jobs.json')!r}\n" + _INSPECT)
    run = subprocess.run(freecad._command(found, script), capture_output=True, text=True, timeout=600)
    lines = [line for line in run.stdout.splitlines() if line.startswith("INSPECTED ")]
    assert lines, run.stdout[-2000:] + run.stderr[-2000:]
    return json.loads(lines[-1][len("INSPECTED ") :])


def _shown(fcstd: Path) -> list[str]:
    """The features that the document's GuiDocument.xml marks visible."""
    with zipfile.ZipFile(fcstd) as archive:
        root = ElementTree.fromstring(archive.read("GuiDocument.xml"))
    return [
        provider.get("name")
        for provider in root.iter("ViewProvider")
        for prop in provider.iter("Property")
        if prop.get("name") == "Visibility" and prop.find("Bool").get("value") == "true"
    ]


def _read_brep(path: Path) -> Any:
    from OCP.BRep import BRep_Builder
    from OCP.BRepTools import BRepTools
    from OCP.TopoDS import TopoDS_Shape

    shape = TopoDS_Shape()
    assert BRepTools.Read_s(shape, str(path), BRep_Builder())
    return shape


@pytest.fixture(scope="module")
def documents(tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[Path, dict[str, Any]]]:
    """Every program's folder (model.FCMacro, model.FCStd) and write_freecad's result."""
    made = {}
    for name, program in ALL.items():
        folder = tmp_path_factory.mktemp(name)
        made[name] = folder, write_freecad(program, folder)
    return made


@needs_freecad
def test_documents_recompute_to_the_package_solid(documents: dict, tmp_path: Path) -> None:
    names = sorted(documents)
    jobs = [{"fcstd": str(documents[name][0] / "model.FCStd"), "model": documents[name][1]["model"], "edits": []}
            for name in names]  # fmt: skip
    for name, inspected in zip(names, inspect(jobs, tmp_path), strict=True):
        folder, result = documents[name]
        assert result["files"] == ["model.FCMacro", "model.FCStd"] and result["freecad"]
        assert sorted(path.name for path in folder.iterdir()) == ["model.FCMacro", "model.FCStd", "model.FCStd.brep"]
        assert _shown(folder / "model.FCStd") == [result["model"]]  # what FreeCAD's GUI shows on opening
        assert inspected["errors"] == [] and inspected["valid"], name
        built = built_solid(name, ALL[name])
        expected = brep.volume(built.shape)
        assert inspected["volume"] == pytest.approx(expected, rel=5e-3), name
        assert result["volume"] == pytest.approx(expected, rel=5e-3)
        # the very solid, not only its volume
        shape = _read_brep(folder / "model.FCStd.brep")
        symmetric = brep.volume(brep.cut(shape, built.shape)) + brep.volume(brep.cut(built.shape, shape))
        assert symmetric < 5e-3 * expected, name
        for sketch in result["sketches"]:
            assert sketch["status"] == 0 and not sketch["conflicting"] and not sketch["redundant"], (name, sketch)
            assert sketch["skipped"] == [], (name, sketch)  # every coincidence, horizontal and vertical taken
            assert sketch["dof"] >= 0 and sketch["dimensions"] > 0


@needs_freecad
def test_designer_constraints_fix_rectilinear_sketches(documents: dict) -> None:
    """Lines that are horizontal or vertical, their lengths and a corner's position leave nothing free;
    circles get a diameter and a centre."""
    for name in ("l-plate", "z-bracket", "plate-holes-boss", "difference-tree"):
        sketches = documents[name][1]["sketches"]
        assert [sketch["dof"] for sketch in sketches] == [0] * len(sketches), name
    (l_plate,) = documents["l-plate"][1]["sketches"]
    # 6 coincidences, 6 horizontal or vertical, 2 for the corner, 4 of the 6 lengths (2 follow)
    assert (l_plate["constraints"], l_plate["dimensions"]) == (18, 6)
    assert l_plate["skipped"] == []


@needs_freecad
def test_editing_a_pad_length_and_a_diameter_changes_the_volume(documents: dict, tmp_path: Path) -> None:
    plate, plate_result = documents["plate-holes-boss"]
    l_plate, _ = documents["l-plate"]
    bracket, _ = documents["z-bracket"]
    jobs = [
        {"fcstd": str(l_plate / "model.FCStd"), "model": documents["l-plate"][1]["model"],
         "edits": [{"object": "Pad0", "property": "Length", "value": 10.0}]},
        {"fcstd": str(plate / "model.FCStd"), "model": plate_result["model"],
         "edits": [{"object": "Sketch0", "constraint": "diameter_1_0", "value": 10.0},
                   {"object": "Sketch1", "constraint": "diameter_0_0", "value": 20.0},
                   {"object": "Pad1", "property": "Length", "value": 4.0}]},
        {"fcstd": str(bracket / "model.FCStd"), "model": documents["z-bracket"][1]["model"],
         "edits": [{"object": "Pad0", "property": "Length", "value": 50.0}]},
    ]  # fmt: skip
    l_result, plate_inspected, bracket_result = inspect(jobs, tmp_path)
    assert l_result["edits"][0]["exact"] == pytest.approx(L_PLATE_AREA * 10.0, rel=1e-6)
    assert plate_inspected["exact"] == pytest.approx(PLATE_VOLUME, rel=1e-6)
    hole, boss, shorter = (edit["exact"] for edit in plate_inspected["edits"])
    assert hole == pytest.approx(PLATE_VOLUME - math.pi * (5**2 - 4**2) * 6, rel=1e-6)
    # the boss (radius 8 -> 10, height 10) stands on the plate from z = 3 to 13
    assert boss == pytest.approx(hole + math.pi * (10**2 - 8**2) * 10, rel=1e-6)
    # a symmetric Pad of 4 about z = 8 ends at z = 6, above the plate (z <= 3): a separate solid
    assert shorter == pytest.approx(boss - math.pi * 10**2 * (10 - 4), rel=1e-6)
    assert bracket_result["edits"][0]["exact"] == pytest.approx(polygon_area(z_profile(2.0)) * 50.0, rel=1e-6)
    for inspected in (l_result, plate_inspected, bracket_result):
        assert all(edit["valid"] and not edit["errors"] for edit in inspected["edits"])


@needs_freecad
def test_degrees_of_freedom_are_counted_where_a_constraint_follows_from_others(tmp_path: Path) -> None:
    """A disc drawn as two half circles that are tangent where they meet (which makes them concentric:
    that relation is refused as redundant), with the first vertex placed and a radius given (the
    other radius follows). One of the six tangency equations follows from the others, so ten
    parameters less a rank of eight leave two freedoms (the centre turning about the placed vertex,
    and where the second joint lies), which the solver finds free and two more coordinates fix. A
    sketch with B-splines is counted by locking its points."""
    arcs = [
        {"type": "arc", "start": [5.0, 0.0], "mid": [0.0, 5.0], "end": [-5.0, 0.0]},
        {"type": "arc", "start": [-5.0, 0.0], "mid": [0.0, -5.0], "end": [5.0, 0.0]},
    ]
    disc = cylinder(0, [loop(arcs)], 2.0)
    disc["relations"] = [
        {"type": "tangent", "curves": [[0, 0], [0, 1]]},
        {"type": "tangent", "curves": [[0, 1], [0, 0]]},
        {"type": "concentric", "curves": [[0, 0], [0, 1]]},
    ]
    (sketch,) = write_freecad(make_program(disc), tmp_path / "disc")["sketches"]
    assert sketch["skipped"] == ["concentric [[0, 0], [0, 1]]: redundant"]
    assert sketch["status"] == 0 and (sketch["constraints"], sketch["dimensions"]) == (7, 5)
    assert (sketch["dof"], sketch["dof_from"]) == (0, "rank") and "free" not in sketch
    blob = write_freecad(ALL["bspline-blob"], tmp_path / "blob")["sketches"]
    assert {entry["dof_from"] for entry in blob} == {"locks"}


@needs_freecad
def test_relations_become_sketch_constraints(tmp_path: Path) -> None:
    """The program's relations: tangent joints take the slot's freedom away (without them, coordinates
    do); a relation that follows from the others is refused as redundant, and one that does not hold
    (perpendicular lines that are parallel, an arc and a hole that are not concentric) as moving the
    sketch."""
    program = copy.deepcopy(ALL["slot-arcs"])
    (unrelated,) = write_freecad(program, tmp_path / "free")["sketches"]
    tangents = [{"type": "tangent", "curves": [[0, c], [0, (c + 1) % 4]]} for c in range(4)]
    program["cylinders"][0]["relations"] = [
        *tangents,
        {"type": "equal_radius", "curves": [[0, 1], [0, 3]]},
        {"type": "parallel", "curves": [[0, 0], [0, 2]]},
        {"type": "perpendicular", "curves": [[0, 0], [0, 2]]},
        {"type": "concentric", "curves": [[0, 1], [1, 0]]},
    ]
    result = write_freecad(program, tmp_path / "related")
    (sketch,) = result["sketches"]
    # without the relations the slot is fixed by more coordinates, where the tangents now hold it
    assert unrelated["dof"] == sketch["dof"] == 0 and unrelated["dimensions"] > sketch["dimensions"]
    assert sketch["status"] == 0 and not sketch["conflicting"] and not sketch["redundant"]
    assert sketch["skipped"] == [
        "equal_radius [[0, 1], [0, 3]]: redundant",
        "parallel [[0, 0], [0, 2]]: redundant",
        "perpendicular [[0, 0], [0, 2]]: it moves the sketch",
        "concentric [[0, 1], [1, 0]]: it moves the sketch",
    ]
    assert result["volume"] == pytest.approx(build_solid(program).volume(), rel=5e-3)


@needs_freecad
def test_the_written_macro_rebuilds_the_document_beside_itself(documents: dict, tmp_path: Path) -> None:
    folder, _ = documents["trimmed"]
    copy_folder = tmp_path / "moved"
    copy_folder.mkdir()
    shutil.copy(folder / "model.FCMacro", copy_folder)
    found = find_freecad()
    assert found is not None
    run = subprocess.run(freecad._command(found, copy_folder / "model.FCMacro"), capture_output=True, text=True,
                         timeout=300)  # fmt: skip
    assert freecad.REPORT_MARK in run.stdout
    assert (copy_folder / "model.FCStd").stat().st_size > 0


@needs_freecad
@pytest.mark.parametrize("name", ["wall_on_plate.json", "step_writer_inverts.json"])
def test_loops_that_cross_themselves_fail_with_a_clear_error(tmp_path: Path, name: str) -> None:
    """Older programs whose loops cross themselves: FreeCAD's extrusion of such a sketch is no valid
    solid, which write_freecad says instead of saving a broken document."""
    with pytest.raises(FreeCADError, match=r"model.FCStd: FreeCAD could not rebuild the model: .*no valid solid"):
        write_freecad(load_program(PROGRAMS / name), tmp_path)
    assert not (tmp_path / "model.FCStd").exists()
    assert (tmp_path / "model.FCMacro").is_file()


def test_the_macro_is_one_file_that_imports_nothing_of_secad() -> None:
    """FreeCAD runs the macro on its own: the modules it is made from are written into it."""
    import ast

    source = freecad_macro(ALL["blended"])
    tree = ast.parse(source)
    imported = {alias.name for node in ast.walk(tree) if isinstance(node, ast.Import) for alias in node.names}
    imported |= {node.module or "" for node in ast.walk(tree) if isinstance(node, ast.ImportFrom)}
    assert not any(name.startswith("secad") for name in imported)
    functions = {node.name for node in ast.walk(tree) if isinstance(node, ast.FunctionDef)}
    assert {"rank_degrees_of_freedom", "edge_blend", "build"} <= functions
    assert "EDGE_BLENDS = [{'operation': 'chamfer'" in source.replace('"', "'")


def test_without_freecad_only_the_macro_is_written(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(freecad, "find_freecad", lambda: None)
    result = write_freecad(ALL["l-plate"], tmp_path)
    assert result["files"] == ["model.FCMacro"] and result["freecad"] is None
    assert sorted(path.name for path in tmp_path.iterdir()) == ["model.FCMacro"]
    source = (tmp_path / "model.FCMacro").read_text()
    compile(source, "model.FCMacro", "exec")
    assert "PartDesign::Pad" in source and "'half_height'" not in source


def test_an_unknown_relation_is_an_error() -> None:
    program = copy.deepcopy(ALL["l-plate"])
    program["cylinders"][0]["relations"] = [{"type": "symmetric", "curves": [[0, 0], [0, 1]]}]
    with pytest.raises(FreeCADError, match="unknown relation 'symmetric'"):
        freecad_macro(program)
    program["cylinders"][0]["relations"] = [{"type": "parallel", "curves": [0, 1]}]
    with pytest.raises(FreeCADError, match=r"\[loop, curve\] positions"):
        freecad_macro(program)


def test_a_sketch_of_many_curves_is_constrained_in_one_pass(tmp_path: Path) -> None:
    """A 60-gon (what is left where no lines and arcs fit): its joints are constrained without a solve
    per constraint, its degrees of freedom are not counted, and the document still rebuilds the solid."""
    from cad_programs import cylinder, loop, polyline, program

    corners = [(20 * math.cos(2 * math.pi * k / 60), 20 * math.sin(2 * math.pi * k / 60)) for k in range(60)]
    many = program(cylinder(0, [loop(polyline(corners))], 2.0))
    result = write_freecad(many, tmp_path)
    (sketch,) = result["sketches"]
    assert sketch["dof"] is None and sketch["conflicting"] == [] and sketch["redundant"] == []
    assert sketch["constraints"] >= 60  # a coincidence at every joint
    assert result["volume"] == pytest.approx(built_solid("60-gon", many).volume(), rel=5e-3)


@needs_freecad
def test_equal_sides_and_equal_holes_leave_no_freedom(tmp_path: Path) -> None:
    """A square whose sides are equal and four equal holes in it: each equal group has one dimension
    (a second length of an equal pair is one the solver takes and then finds redundant at the next
    dimension), and what the solver still finds free gets a coordinate: nothing is left free."""
    from cad_programs import circle, cylinder, loop, polyline

    square = loop(polyline([(0.0, 0.0), (10.16, 0.0), (10.16, 10.16), (0.0, 10.16)]))
    holes = [loop(circle((x, y), 0.635), 1, 0) for x, y in ((1.27, 1.27), (8.89, 1.27), (8.89, 8.89), (1.27, 8.89))]
    plate = cylinder(0, [square, *holes, loop(circle((5.08, 5.08), 2.54), 1, 0)], 0.3175)
    plate["relations"] = [
        *({"type": "equal_length", "curves": [[0, c], [0, c + 1]]} for c in range(3)),
        {"type": "equal_radius", "curves": [[1, 0], [2, 0], [3, 0], [4, 0]]},
    ]
    (sketch,) = write_freecad(make_program(plate), tmp_path / "plate")["sketches"]
    assert (sketch["dof"], sketch["dof_from"]) == (0, "rank") and "free" not in sketch, sketch
    assert not sketch["conflicting"] and not sketch["redundant"]


def _tapered(name: str) -> dict[str, Any]:
    """Programs of one cylinder to taper, by name: a cone frustum (a circle; mid plane z = 5), a square
    with a round hole, the tilted slot of lines and arcs around a round hole and without it, and a
    sketch of two regions (a disc with a ring-shaped hole holding an island, and a square beside it)."""
    if name.startswith("cone"):
        made = make_program(cylinder(0, [loop(circle((1.0, 2.0), 10.0))], 4.0, origin=(0.0, 0.0, 5.0)))
    elif name == "square-hole":
        square = loop(polyline([(-10.0, -10.0), (10.0, -10.0), (10.0, 10.0), (-10.0, 10.0)]))
        made = make_program(cylinder(0, [square, loop(circle((2.0, 1.0), 4.0), 1, 0)], 3.0))
    elif name.startswith("slot"):
        made = slot_with_arcs()
        if name == "slot-outline":
            del made["cylinders"][0]["loops"][1:]
    else:
        centre = (0.0, 0.0)
        disc = [loop(circle(centre, 20.0)), loop(circle(centre, 12.0), 1, 0), loop(circle(centre, 6.0), 2, 1)]
        beside = loop(polyline([(30.0, -5.0), (40.0, -5.0), (40.0, 5.0), (30.0, 5.0)]))
        made = make_program(cylinder(0, [*disc, beside], 2.0, origin=(1.0, 1.0, 1.0)))
    return made


TAPERED = [("cone", -45.0, "Pad0"), ("cone", 20.0, "Pad0"), ("square-hole", 10.0, "Extrusion0"),
           ("slot", -20.0, "Extrusion0"), ("slot", 20.0, "Extrusion0"), ("slot-outline", 20.0, "Pad0"),
           ("two-regions", 10.0, "Extrusion0")]  # fmt: skip


@needs_freecad
@pytest.mark.parametrize(("name", "taper", "feature"), TAPERED)
def test_tapered_cylinders_rebuild_the_package_solid(tmp_path: Path, name: str, taper: float, feature: str) -> None:
    """A tapered cylinder's sketch lies on its bottom plane and is extruded by the whole height along
    its normal with TaperAngle the negative of the taper (FreeCAD's positive angle grows the
    material): the document's solid is the B-rep's, holes growing as the material shrinks. A Pad
    where the sketch is one region without a circle for a hole (FreeCAD 0.20's tapered Pad drafts
    such a hole with the outer loop), else a Part Extrusion."""
    program = _tapered(name)
    program["cylinders"][0]["taper"] = taper
    result = write_freecad(program, tmp_path)
    (sketch,) = result["sketches"]
    assert sketch["status"] == 0 and not sketch["conflicting"] and not sketch["redundant"]
    assert sketch["skipped"] == [] and sketch["dof"] == 0
    built = build_solid(program)
    expected = brep.volume(built.shape)
    assert result["volume"] == pytest.approx(expected, rel=5e-3)
    pad = feature.startswith("Pad")
    properties = [
        [feature, "TaperAngle"],
        [feature, "Midplane" if pad else "Symmetric"],
        [feature, "Length" if pad else "LengthFwd"],
        ["Sketch0", "Placement"],
    ]
    job = {"fcstd": str(tmp_path / "model.FCStd"), "model": result["model"], "edits": [], "properties": properties}
    (inspected,) = inspect([job], tmp_path)
    assert inspected["errors"] == [] and inspected["valid"]
    assert result["model"] == ("Body0" if pad else feature)
    angle, two_sided, length, placed = (inspected["properties"][f"{o}.{p}"] for o, p in properties)
    cylinder_data = program["cylinders"][0]
    half_height = cylinder_data["half_height"]
    assert angle == pytest.approx(-taper) and two_sided is False and length == pytest.approx(2 * half_height)
    bottom = [o - half_height * n for o, n in zip(cylinder_data["origin"], cylinder_data["rotation"][2], strict=True)]
    assert placed == pytest.approx(bottom, abs=1e-9)
    shape = _read_brep(tmp_path / "model.FCStd.brep")
    symmetric_difference = brep.volume(brep.cut(shape, built.shape)) + brep.volume(brep.cut(built.shape, shape))
    assert symmetric_difference < 5e-3 * expected


def test_the_macro_holds_a_taper_only_for_a_tapered_cylinder() -> None:
    """An upright cylinder's data holds no taper; a tapered one's holds its angle."""

    def data(program: dict[str, Any]) -> str:
        return freecad_macro(program).split("# BEGIN DATA\n")[1].split("# END DATA\n")[0].replace('"', "'")

    assert "'taper'" not in data(ALL["l-plate"])
    program = _tapered("cone")
    program["cylinders"][0]["taper"] = 20.0
    assert "'taper': 20.0" in data(program)
