"""`secad edit` and secad.cad.edit.Program on an analytic program: every edit changes the volume the
way geometry says, the edited folder is complete and rebuilds from its program.py, and a bad edit is
refused without leaving anything behind or touching the input."""

from __future__ import annotations

import math
import re
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from secad.cad import brep
from secad.cad.curves import offset_curves
from secad.cad.edit import Program
from secad.cad.program import PROGRAM_FORMAT, PROGRAM_VERSION, load_program
from secad.cli import main
from secad.errors import SecadError
from secad.pipeline.edit import apply_edit
from secad.shape_field import quaternion_to_matrix

IDENTITY = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]


def rectangle(half_x: float, half_y: float) -> list[dict[str, Any]]:
    corners = [(-half_x, -half_y), (half_x, -half_y), (half_x, half_y), (-half_x, half_y)]
    return [
        {"type": "line", "start": list(corners[k]), "end": list(corners[(k + 1) % 4])} for k in range(4)
    ]


def stadium(length: float, radius: float) -> list[dict[str, Any]]:
    """Counter-clockwise: bottom line, right half circle, top line, left half circle."""
    h = length / 2
    return [
        {"type": "line", "start": [-h, -radius], "end": [h, -radius]},
        {"type": "arc", "start": [h, -radius], "mid": [h + radius, 0.0], "end": [h, radius]},
        {"type": "line", "start": [h, radius], "end": [-h, radius]},
        {"type": "arc", "start": [-h, radius], "mid": [-h - radius, 0.0], "end": [-h, -radius]},
    ]


def cylinder(index: int, origin: tuple[float, float, float], half_height: float, curves: list) -> dict:
    return {
        "index": index,
        "origin": list(origin),
        "rotation": IDENTITY,
        "quaternion": [1.0, 0.0, 0.0, 0.0],
        "half_height": half_height,
        "loops": [{"depth": 0, "operation": "add", "parent": None, "curves": curves}],
    }


# 0 and 3 overlap (x in [-0.4, -0.2] and [-0.3, -0.1]); 1, 2 and 4 are isolated.
VOLUME_0 = 0.2 * 0.2 * 0.2
VOLUME_1 = 0.2 * 0.1 * 0.1
VOLUME_2 = math.pi * 0.1**2 * 0.2
VOLUME_3 = 0.2 * 0.2 * 0.2
VOLUME_4 = (2 * 0.05 * 0.1 + math.pi * 0.05**2) * 0.1
OVERLAP_03 = 0.1 * 0.2 * 0.2
TOTAL = VOLUME_0 + VOLUME_1 + VOLUME_2 + VOLUME_3 + VOLUME_4 - OVERLAP_03


def analytic_program() -> dict[str, Any]:
    return {
        "format": PROGRAM_FORMAT,
        "version": PROGRAM_VERSION,
        "units": "normalized",
        "normalization": {"center": [0.0, 0.0, 0.0], "scale": 1.0},
        "cylinders": [
            cylinder(0, (-0.3, 0.0, 0.0), 0.1, rectangle(0.1, 0.1)),
            cylinder(1, (0.3, 0.0, 0.0), 0.05, rectangle(0.1, 0.05)),
            cylinder(2, (0.0, 0.3, 0.0), 0.1, [{"type": "circle", "center": [0.0, 0.0], "radius": 0.1}]),
            cylinder(3, (-0.2, 0.0, 0.0), 0.1, rectangle(0.1, 0.1)),
            cylinder(4, (0.0, -0.3, 0.0), 0.05, stadium(0.1, 0.05)),
        ],
        "boolean": "union",
    }


def assert_volume(program: Program, expected: float) -> None:
    assert program.build().volume() == pytest.approx(expected, rel=2e-3)


@pytest.fixture(scope="module")
def model_folder(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A reconstruct-like folder written by the same writer as every edit."""
    folder = tmp_path_factory.mktemp("models") / "analytic"
    Program(analytic_program()).save(folder)
    return folder


def snapshot(folder: Path) -> dict[str, bytes]:
    return {str(path.relative_to(folder)): path.read_bytes() for path in sorted(folder.rglob("*")) if path.is_file()}


def test_whole_cylinder_edits_change_the_volume_as_geometry_says() -> None:
    base = Program(analytic_program())
    assert_volume(base, TOTAL)
    moved = base.move(1, 0.0, 0.1, 0.2)
    assert_volume(moved, TOTAL)  # still disjoint from the others
    # the cylinder itself, not only the volume, moved by (0, 0.1, 0.2)
    before, after = (brep.bounds(program.build().cylinder_shapes[1]) for program in (base, moved))
    assert np.allclose(np.subtract(after, before), [[0.0, 0.1, 0.2], [0.0, 0.1, 0.2]], atol=1e-6)
    assert_volume(base.delete(1), TOTAL - VOLUME_1)
    assert_volume(base.set_height(2, 0.4), TOTAL + VOLUME_2)  # full height 0.2 -> 0.4
    assert_volume(base.scale(1, 1.5), TOTAL + VOLUME_1 * (1.5**3 - 1))
    assert base.scale(1, 1.5).cylinder(1)["half_height"] == pytest.approx(0.075)
    # the methods return new programs: the base is unchanged
    assert base.to_dict() == Program(analytic_program()).to_dict()


def test_rotation_turns_the_cylinder_about_its_origin() -> None:
    rotated = Program(analytic_program()).rotate(1, "z", 90.0)
    entry = rotated.cylinder(1)
    assert np.allclose(quaternion_to_matrix(entry["quaternion"]), entry["rotation"], atol=1e-8)
    assert np.allclose(entry["rotation"][0], [0.0, 1.0, 0.0], atol=1e-9)  # sketch x axis now along y
    built = rotated.build()
    assert built.volume() == pytest.approx(TOTAL, rel=2e-3)
    from OCP.Bnd import Bnd_Box
    from OCP.BRepBndLib import BRepBndLib

    box = Bnd_Box()
    BRepBndLib.Add_s(built.cylinder_shapes[1], box)
    low, high = box.CornerMin(), box.CornerMax()
    # 0.2 x 0.1 footprint centred at (0.3, 0): after a quarter turn it spans 0.1 in x and 0.2 in y
    assert high.X() - low.X() == pytest.approx(0.1, abs=1e-6)
    assert high.Y() - low.Y() == pytest.approx(0.2, abs=1e-6)
    assert (low.X() + high.X()) / 2 == pytest.approx(0.3, abs=1e-6)


def test_difference_removes_the_overlap_and_deleting_its_base_removes_it_all() -> None:
    base = Program(analytic_program())
    cut = base.combine(0, 3, "difference")
    assert_volume(cut, VOLUME_0 - OVERLAP_03 + VOLUME_1 + VOLUME_2 + VOLUME_4)
    assert_volume(base.combine(3, 0, "difference"), VOLUME_3 - OVERLAP_03 + VOLUME_1 + VOLUME_2 + VOLUME_4)
    assert_volume(base.combine(0, 3, "union"), TOTAL)
    built = cut.build()
    assert 3 not in built.cylinder_shapes  # the tool is not part of the model (nor of the GLB)
    # cutting the union {1, 2} from {0 minus 3}: 1 and 2 are disjoint from 0, so nothing more changes
    nested = cut.combine(1, 2, "union").combine(0, 1, "difference")
    assert_volume(nested, VOLUME_0 - OVERLAP_03 + VOLUME_4)
    # the tool alone goes; the base of a difference takes its tools with it
    assert_volume(cut.delete(3), TOTAL - VOLUME_3 + OVERLAP_03)
    without_base = cut.delete(0)
    assert sorted(without_base.indices) == [1, 2, 4]
    assert_volume(without_base, VOLUME_1 + VOLUME_2 + VOLUME_4)
    with pytest.raises(SecadError, match="already combined"):
        cut.combine(3, 0, "union")


def test_loop_edits() -> None:
    base = Program(analytic_program())
    # rectangle 0.2 x 0.1 (height 0.1) grown by 0.01 on every side; the stadium's arcs grow too
    assert_volume(base.offset_loop(1, 0, 0.01), TOTAL - VOLUME_1 + 0.22 * 0.12 * 0.1)
    grown_stadium = (2 * 0.06 * 0.1 + math.pi * 0.06**2) * 0.1
    assert_volume(base.offset_loop(4, 0, 0.01), TOTAL - VOLUME_4 + grown_stadium)
    shrunk_stadium = (2 * 0.04 * 0.1 + math.pi * 0.04**2) * 0.1
    assert_volume(base.offset_loop(4, 0, -0.01), TOTAL - VOLUME_4 + shrunk_stadium)
    assert_volume(base.offset_loop(2, 0, -0.05), TOTAL - VOLUME_2 + math.pi * 0.05**2 * 0.2)
    assert_volume(base.scale_loop(1, 0, 0.5), TOTAL - VOLUME_1 * 0.75)  # area by 0.25, height kept
    assert_volume(base.set_curve(2, 0, 0, radius=0.05), TOTAL - VOLUME_2 * 0.75)
    # a clockwise loop grows outward too
    clockwise = [
        {"type": "line", "start": curve["end"], "end": curve["start"]} for curve in reversed(rectangle(0.1, 0.05))
    ]
    grown = np.array([curve["start"] for curve in offset_curves(clockwise, 0.01)])
    assert np.allclose(np.abs(grown).max(axis=0), [0.11, 0.06])


def test_bad_edits_are_refused_with_the_reason() -> None:
    base = Program(analytic_program())
    with pytest.raises(SecadError, match="no cylinder 7"):
        base.move(7, 0.0, 0.0, 0.1)
    with pytest.raises(SecadError, match="positive"):
        base.set_height(1, -0.2)
    with pytest.raises(SecadError, match="positive"):
        base.scale(1, 0.0)
    with pytest.raises(SecadError, match="axis"):
        base.rotate(1, "w", 10.0)
    with pytest.raises(SecadError, match="no loop 3"):
        base.scale_loop(1, 3, 2.0)
    with pytest.raises(SecadError, match="has no parameter"):
        base.set_curve(2, 0, 0, start=(0.0, 0.0))
    with pytest.raises(SecadError, match="collapses"):
        base.offset_loop(2, 0, -0.2)
    # moving one corner opens the loop: the method accepts it, building refuses it and says where
    opened = base.set_curve(1, 0, 0, end=(0.5, 0.5))
    with pytest.raises(SecadError, match="refused: cylinder 1 fails"):
        opened.build()


def test_edit_command_writes_a_complete_folder_that_rebuilds(
    model_folder: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    before = snapshot(model_folder)
    out = tmp_path / "edited"
    code = main([
        "edit", str(model_folder), "-o", str(out),
        "--height", "2", "0.4", "--delete", "1", "--move", "4", "0", "-0.1", "0", "--difference", "0", "3",
    ])
    assert code == 0, capsys.readouterr().err
    assert snapshot(model_folder) == before  # the input is never changed
    for name in ("model.step", "model.stl", "model.glb", "program.json", "program.py", "report.json", "report.html",
                 "sketches/cylinder_2.png", "sketches/cylinder_2.svg", "sketches/cylinder_0.dxf"):
        assert (out / name).is_file(), name
    assert not (out / "sketches" / "cylinder_1.png").exists()
    expected = VOLUME_0 - OVERLAP_03 + 2 * VOLUME_2 + VOLUME_4
    program = load_program(out / "program.json")
    assert program["boolean"]["operands"][0] == {"operation": "difference", "operands": [0, 3]}
    assert Program(program).build().volume() == pytest.approx(expected, rel=2e-3)
    # program.py, alone, rebuilds the edited solid
    step = tmp_path / "rebuilt.step"
    run = subprocess.run([sys.executable, str(out / "program.py"), str(step)], capture_output=True, text=True,
                         timeout=120)
    assert run.returncode == 0, run.stderr
    rebuilt = float(re.search(r"volume (\S+)", run.stdout).group(1))
    assert rebuilt == pytest.approx(expected, rel=2e-3)
    # the same solid, not just the same volume: their symmetric difference is (nearly) empty
    from build123d import import_step

    difference = brep.symmetric_difference_volume(import_step(str(step)).wrapped, Program(program).build().shape)
    assert difference < 1e-3 * expected
    # an edited folder edits again (order matters: the height applies after the scale)
    again = tmp_path / "again"
    assert main(["edit", str(out), "-o", str(again), "--scale", "2", "0.5", "--height", "2", "0.2"]) == 0
    assert Program.load(again).build().volume() == pytest.approx(
        VOLUME_0 - OVERLAP_03 + VOLUME_2 / 4 + VOLUME_4, rel=2e-3
    )


@pytest.mark.parametrize(
    ("edits", "message"),
    [
        (["--move", "9", "0", "0", "1"], "no cylinder 9"),
        (["--height", "1", "-0.2"], "must be positive"),
        (["--scale", "1", "0"], "must be positive"),
        (["--rotate", "1", "q", "30"], "axis"),
        (["--height", "x", "1"], "integer"),
        (["--offset-loop", "2", "0", "-0.3"], "collapses"),
        (["--taper", "1", "95"], "between -90 and 90"),
        (["--move", "1", "0", "0", "0", "--delete", "0", "--delete", "1", "--delete", "2", "--delete", "3",
          "--delete", "4"], "no cylinder"),
    ],
)
def test_refused_edit_leaves_nothing_behind(
    model_folder: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], edits: list[str], message: str
) -> None:
    before = snapshot(model_folder)
    out = tmp_path / "edited"
    assert main(["edit", str(model_folder), "-o", str(out), *edits]) == 1
    error = capsys.readouterr().err
    assert error.startswith("secad: error: ") and message in error
    assert not out.exists()
    assert list(tmp_path.iterdir()) == []  # no temporary folder either
    assert snapshot(model_folder) == before


def test_edit_into_the_input_folder_is_refused(model_folder: Path, capsys: pytest.CaptureFixture[str]) -> None:
    before = snapshot(model_folder)
    assert main(["edit", str(model_folder), "-o", str(model_folder), "--delete", "1"]) == 1
    assert "outside the input folder" in capsys.readouterr().err
    assert snapshot(model_folder) == before


def test_program_is_reachable_as_secad_cad_program() -> None:
    import secad.cad
    from secad.cad.edit import Program as EditProgram

    assert secad.cad.Program is EditProgram


def test_a_trimmed_program_keeps_its_trim_through_edits_until_untrimmed() -> None:
    # the trim box cuts cylinder 2 (the disc at y = 0.3, radius 0.1) at y = 0.3: half of it remains
    trimmed = Program({**analytic_program(), "trim": {"min": [-1.0, -1.0, -1.0], "max": [1.0, 0.3, 1.0]}})
    assert_volume(trimmed, TOTAL - VOLUME_2 / 2)
    assert_volume(trimmed.set_height(1, 0.2), TOTAL - VOLUME_2 / 2 + VOLUME_1)  # the box stays
    assert "trim" in trimmed.move(1, 0.0, 0.1, 0.0).to_dict()
    assert_volume(trimmed.untrimmed(), TOTAL)
    assert_volume(apply_edit(trimmed, "untrim", []), TOTAL)
