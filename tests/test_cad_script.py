"""program.py as a build123d script: it rebuilds the package's solid (volume, solids, faces and the
symmetric difference), runs from the command line and as a module, stays short and imports only
build123d and the standard library."""

from __future__ import annotations

import ast
import copy
import importlib.util
import re
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from cad_programs import CROSSING, L_PLATE_AREA, PATTERN_PARTS, PROGRAMS, all_programs, built_solid, l_plate
from secad.cad import brep
from secad.cad.program import load_program
from secad.cad.script import render_script
from secad.cad.solid import build_solid

ALL = {**all_programs(), **{name: make() for name, make in PATTERN_PARTS.items()}}


def _module(path: Path) -> Any:
    spec = importlib.util.spec_from_file_location(f"program_{abs(hash(path))}", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _count(shape: Any, kind: str) -> int:
    from OCP.TopAbs import TopAbs_FACE, TopAbs_SOLID
    from OCP.TopExp import TopExp_Explorer

    explorer = TopExp_Explorer(shape, {"face": TopAbs_FACE, "solid": TopAbs_SOLID}[kind])
    count = 0
    while explorer.More():
        count += 1
        explorer.Next()
    return count


def differences(shape: Any, reference: Any) -> list[str]:
    """How `shape` differs from `reference`: volume beyond 0.1 %, a different number of solids or
    faces, or a symmetric difference above 0.1 % of the volume (empty when they agree)."""
    volume, expected = brep.volume(shape), brep.volume(reference)
    found = []
    if abs(volume - expected) > 1e-3 * expected:
        found.append(f"volume {volume:.6g}, expected {expected:.6g}")
    for kind in ("solid", "face"):
        if _count(shape, kind) != _count(reference, kind):
            found.append(f"{_count(shape, kind)} {kind}s, expected {_count(reference, kind)}")
    symmetric = brep.volume(brep.cut(shape, reference)) + brep.volume(brep.cut(reference, shape))
    if symmetric > 1e-3 * expected:
        found.append(f"symmetric difference {symmetric:.4g} of volume {expected:.6g}")
    return found


def _curve_count(program: dict[str, Any]) -> int:
    return sum(len(loop["curves"]) for cylinder in program["cylinders"] for loop in cylinder["loops"])


@pytest.mark.parametrize("name", sorted(ALL))
def test_imported_script_builds_the_package_solid(tmp_path: Path, name: str) -> None:
    program = ALL[name]
    built = built_solid(name, program)
    assert built.valid and not built.failures and not built.repaired
    script = tmp_path / "program.py"
    script.write_text(render_script(program, title=name))
    module = _module(script)
    part = module.build()
    assert differences(part.wrapped, built.shape) == []
    assert module.volume(part) == pytest.approx(brep.volume(built.shape), rel=2e-3)  # what it prints


def test_script_run_writes_the_step(tmp_path: Path) -> None:
    from build123d import import_step

    program = ALL["trimmed"]
    script = tmp_path / "program.py"
    script.write_text(render_script(program, title="trimmed"))
    run = subprocess.run(
        [sys.executable, str(script), str(tmp_path / "out.step")], capture_output=True, text=True, timeout=120
    )
    assert run.returncode == 0, run.stderr
    built = build_solid(program)
    printed = float(run.stdout.split("volume")[-1])
    assert printed == pytest.approx(brep.volume(built.shape), rel=1e-3)
    assert differences(import_step(str(tmp_path / "out.step")).wrapped, built.shape) == []
    # without an argument the STEP goes beside the script
    subprocess.run([sys.executable, str(script)], check=True, capture_output=True, timeout=120, cwd=tmp_path.parent)
    assert (tmp_path / "program.step").is_file()


def test_moved_cylinders_are_told_apart(tmp_path: Path) -> None:
    """The comparison must catch a script that differs only in where its cylinders are: every
    cylinder moved by 0.37 keeps the volume and the faces."""
    program = ALL["plate-holes-boss"]
    moved = copy.deepcopy(program)
    for cylinder in moved["cylinders"]:
        cylinder["origin"] = [cylinder["origin"][0] + 0.37, *cylinder["origin"][1:]]
    script = tmp_path / "program.py"
    script.write_text(render_script(moved))
    found = differences(_module(script).build().wrapped, build_solid(program).shape)
    assert len(found) == 1 and found[0].startswith("symmetric difference")


@pytest.mark.parametrize("name", sorted(ALL))
def test_script_is_short_and_imports_build123d_and_the_standard_library(name: str) -> None:
    program = ALL[name]
    source = render_script(program, title=name)
    # a line or two per curve, a constant and a statement per edge blend
    assert len(source.splitlines()) <= 40 + 2 * _curve_count(program) + 2 * len(program.get("edge_blends", []))
    modules = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            modules |= {alias.name.split(".")[0] for alias in node.names}
        elif isinstance(node, ast.ImportFrom):
            modules.add((node.module or "").split(".")[0])
    assert "build123d" in modules
    assert modules - {"build123d"} <= set(sys.stdlib_module_names)
    # numbers as the program holds them, without float noise (0.30000000000000004)
    for literal in re.findall(r"(?<![\w.])-?\d+\.\d+(?:e-?\d+)?", source):
        assert len(literal.lstrip("-").replace(".", "").lstrip("0")) <= 12, literal


def test_editing_a_height_in_the_script_changes_the_solid(tmp_path: Path) -> None:
    source = render_script(l_plate(4.0))
    assert "HEIGHT_0 = 4.0\n" in source
    script = tmp_path / "program.py"
    script.write_text(source.replace("HEIGHT_0 = 4.0\n", "HEIGHT_0 = 10.0\n"))
    part = _module(script).build()
    assert brep.volume(part.wrapped) == pytest.approx(L_PLATE_AREA * 10.0, rel=1e-6)
    lower, upper = brep.bounds(part.wrapped)
    assert (lower[2], upper[2]) == pytest.approx((-5.0, 5.0))


@pytest.mark.parametrize("name", CROSSING)
def test_a_loop_that_crosses_itself_is_flagged_and_not_drawn(tmp_path: Path, name: str) -> None:
    """Loops that cross themselves build in the package only after ShapeFix; build123d, drawing them
    as they are, cannot make a face of them, and the package says which cylinders those are."""
    program = load_program(PROGRAMS / name)
    built = build_solid(program)
    assert built.repaired
    script = tmp_path / "program.py"
    script.write_text(render_script(program))
    with pytest.raises(Exception):  # noqa: B017 - build123d raises OpenCascade's own exception types
        _module(script).build()
