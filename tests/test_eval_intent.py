"""`secad bench intent`: a designer program read with ast against a program.json of known values, every
val program of the Fusion 360 data read, and the command end to end."""

from __future__ import annotations

import ast
import csv
import json
from pathlib import Path
from typing import Any

import pytest

from secad.cli import main
from secad.eval import intent, program_summary

REPOSITORY = Path(__file__).resolve().parents[1]
VAL_PROGRAMS = REPOSITORY.parent / "shared" / "data" / "f360" / "val_programs"

# A 30 x 20 plate (its width carries the float noise the real programs have) with a hole of radius 4,
# extruded 5, and a cut of a circle of radius 3 (a CenterArc of a full turn), 2 deep.
DESIGNER = """
from build123d import *


def model_plate():
    with BuildPart() as part:
        with BuildSketch(Plane.XY):
            with BuildLine():
                Line((0, 0), (30.0000000405, 0))
                Line((30.0000000405, 0), (30.0000000405, 20))
                Line((30.0000000405, 20), (0, 20))
                Line((0, 20), (0, 0))
            make_face()
            with Locations((10, 10)):
                Circle(4, mode=Mode.SUBTRACT)
        extrude(amount=5)
        with BuildSketch(Plane(origin=(0, 0, 5), x_dir=(1, 0, 0), z_dir=(0, 0, 1))):
            with BuildLine():
                CenterArc((20, 10), 3, 0, 360)
            make_face()
        extrude(amount=-2, mode=Mode.SUBTRACT)
    return part.part
"""

# Our reconstruction of it: the plate 20.001 deep (off by 1e-3), the hole and both heights exact, and
# the cut drawn as a half disc, whose radius 3 is right and whose line of length 6 is extra.
PLATE = [
    {"type": "line", "start": [-15.0, -10.0], "end": [15.0, -10.0]},
    {"type": "line", "start": [15.0, -10.0], "end": [15.0, 10.001]},
    {"type": "line", "start": [15.0, 10.001], "end": [-15.0, 10.001]},
    {"type": "line", "start": [-15.0, 10.001], "end": [-15.0, -10.0]},
]
HALF_DISC = [
    {"type": "arc", "start": [3.0, 0.0], "mid": [0.0, 3.0], "end": [-3.0, 0.0]},
    {"type": "line", "start": [-3.0, 0.0], "end": [3.0, 0.0]},
]
IDENTITY = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]


def _cylinder(index: int, origin: list[float], half_height: float, loops: list[dict[str, Any]]) -> dict[str, Any]:
    return {
        "index": index,
        "origin": origin,
        "rotation": IDENTITY,
        "quaternion": [1.0, 0.0, 0.0, 0.0],
        "half_height": half_height,
        "loops": loops,
    }


def ours_program() -> dict[str, Any]:
    """The hand-written program.json of the reconstruction described above."""
    hole = {"type": "circle", "center": [-5.0, 0.0], "radius": 4.0}
    plate = _cylinder(
        0,
        [15.0, 10.0, 2.5],
        2.5,
        [
            {"depth": 0, "operation": "add", "parent": None, "curves": PLATE},
            {"depth": 1, "operation": "cut", "parent": 0, "curves": [hole]},
        ],
    )
    cut = _cylinder(1, [20.0, 10.0, 4.0], 1.0, [{"depth": 0, "operation": "add", "parent": None, "curves": HALF_DISC}])
    return {
        "format": "secad-program",
        "version": 1,
        "units": "input",
        "normalization": {"center": [15.0, 10.0, 2.5], "scale": 30.0},
        "cylinders": [plate, cut],
        "boolean": {"operation": "union", "operands": [{"operation": "difference", "operands": [0, 1]}]},
    }


# Our program.py carries a pattern (the real ones have none yet).
OURS_SCRIPT = """
from build123d import *

with BuildPart() as model:
    with BuildSketch():
        with PolarLocations(5, 4):
            Circle(1)
"""


def write_model_folder(folder: Path, name: str) -> Path:
    """A model folder with the program.json and program.py above, and a report.json naming the shape."""
    folder.mkdir(parents=True)
    (folder / "program.json").write_text(json.dumps(ours_program()), encoding="utf-8")
    (folder / "program.py").write_text(OURS_SCRIPT, encoding="utf-8")
    (folder / "report.json").write_text(json.dumps({"name": name}), encoding="utf-8")
    return folder


def test_known_values(tmp_path: Path) -> None:
    designer_path = tmp_path / "plate.py"
    designer_path.write_text(DESIGNER, encoding="utf-8")
    designer = program_summary.read_designer_program(designer_path)
    ours, extent = program_summary.read_our_program(write_model_folder(tmp_path / "plate", "plate"))
    assert extent == 30.0
    row = intent.compare("plate", ours, designer, extent)

    # Designer: 30, 20, 4, 5, 3, 2. Ours: 30, 20.001, 4, 5, 3, 2 and the extra 6.
    assert (row["designer_dimensions_1e-6"], row["ours_dimensions_1e-6"]) == (6, 7)
    assert row["recall_1e-6"] == pytest.approx(5 / 6)  # 20 is off by 1e-3 > 3e-5
    assert row["recall_1e-4"] == 1.0  # 1e-3 < 3e-3
    assert row["precision_1e-6"] == pytest.approx(5 / 7)
    assert row["precision_1e-4"] == pytest.approx(6 / 7)
    assert (row["ours_extrusions"], row["designer_extrusions"], row["extrusions_equal"]) == (2, 2, True)

    assert (row["designer_profiles"], row["ours_profiles"]) == (3, 3)
    designer_curves = [row[f"designer_{kind}s"] for kind in intent.CURVE_KINDS]
    ours_curves = [row[f"ours_{kind}s"] for kind in intent.CURVE_KINDS]
    assert designer_curves == [4, 0, 2, 0]  # the full-turn CenterArc is a circle
    assert ours_curves == [5, 1, 1, 0]
    assert row["ours_lines_per_profile"] == pytest.approx(5 / 3)
    assert (row["designer_patterns"], row["ours_patterns"]) == (0, 1)


def _designer(tmp_path: Path, body: str) -> program_summary.ProgramSummary:
    path = tmp_path / "design.py"
    path.write_text("with BuildPart() as part:\n" + "".join(f"    {line}\n" for line in body.splitlines()))
    return program_summary.read_designer_program(path)


def test_extrude_forms(tmp_path: Path) -> None:
    """A symmetric extrude accepts its amount or twice it; a two-sided one (the same sketch extruded
    again by name) is one operation whose sides accept either side or the whole span."""
    symmetric = _designer(tmp_path, "with BuildSketch(Plane.XY):\n    Circle(1)\nextrude(amount=0.55, both=True)")
    assert symmetric.extrusions == 1
    assert [d.accepted for d in symmetric.dimensions if d.value == 0.55] == [(0.55, 1.1)]

    two_sided = _designer(
        tmp_path,
        "with BuildSketch(Plane.XZ) as sk:\n    Circle(1)\nextrude(amount=6)\nextrude(sk.sketch, amount=-0.5)\n"
        "with BuildSketch(Plane.XY):\n    Circle(0.2)\nextrude(amount=-7, mode=Mode.SUBTRACT)",
    )
    assert two_sided.extrusions == 2
    depths = {d.value: d.accepted for d in two_sided.dimensions if d.value not in (1.0, 0.2)}
    assert depths == {6.0: (6.0, 6.5), 0.5: (0.5, 6.5), 7.0: (7.0,)}


def test_patterns_and_distinct() -> None:
    tree = ast.parse("Locations((0, 0))\nLocations((0, 0), (1, 1))\nGridLocations(1, 1, 2, 2)\nPolarLocations(3, 6)")
    assert program_summary.count_patterns(tree) == 3
    values = [program_summary.Dimension.plain(v) for v in (1.0, 1.0 + 1e-9, 2.0, 0.0)]
    assert [d.value for d in intent.distinct(values, 1e-6)] == [1.0, 2.0]  # a zero length is no dimension


@pytest.mark.skipif(not VAL_PROGRAMS.is_dir(), reason=f"no designer programs at {VAL_PROGRAMS}")
def test_every_val_program_parses() -> None:
    paths = sorted(VAL_PROGRAMS.glob("*.py"))
    assert len(paths) >= 100
    for path in paths:
        summary = program_summary.read_designer_program(path)
        assert summary.extrusions >= 1, path
        assert sum(summary.curves.values()) >= 1, path
        assert summary.profiles >= 1 and summary.dimensions, path


def test_command(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bench = tmp_path / "bench"
    write_model_folder(bench / "shapes" / "plate", "plate")
    write_model_folder(bench / "shapes" / "other", "other")  # no designer program: skipped
    programs = tmp_path / "programs"
    programs.mkdir()
    (programs / "plate.py").write_text(DESIGNER, encoding="utf-8")

    assert main(["bench", "intent", str(bench), "--programs", str(programs)]) == 0
    captured = capsys.readouterr()
    assert "dimension recall" in captured.out and "other: skipped" in captured.err
    with open(bench / intent.INTENT_CSV, newline="", encoding="utf-8") as handle:
        rows = list(csv.DictReader(handle))
    assert [row["name"] for row in rows] == ["plate"]
    assert float(rows[0]["recall_1e-4"]) == 1.0 and rows[0]["extrusions_equal"] == "True"
    markdown = (bench / intent.INTENT_MD).read_text(encoding="utf-8")
    assert "secad bench intent" in markdown and "| plate |" in markdown

    output = tmp_path / "elsewhere"
    model = bench / "shapes" / "plate"
    assert main(["bench", "intent", str(model), str(bench), "--programs", str(programs), "-o", str(output)]) == 0
    assert len((output / intent.INTENT_CSV).read_text(encoding="utf-8").splitlines()) == 3

    missing = tmp_path / "no-programs"
    assert main(["bench", "intent", str(bench), "--programs", str(missing)]) != 0
    assert str(missing) in capsys.readouterr().err

    (model / "program.json").write_text("{", encoding="utf-8")
    assert main(["bench", "intent", str(model), "--programs", str(programs), "-o", str(output)]) != 0
    assert str(model / "program.json") in capsys.readouterr().err


def test_fully_constrained_sketches_are_counted_from_the_report() -> None:
    """report.json's FreeCAD sketches: how many there are and how many have no degree of freedom left."""
    report = {"freecad": {"sketches": [{"sketch": "Sketch0", "dof": 0}, {"sketch": "Sketch1", "dof": 3}]}}
    assert program_summary.sketch_freedom(report) == (2, 1)
    assert program_summary.sketch_freedom({"freecad": None}) == (None, None)
