"""A parametric FreeCAD document of a program: model.FCMacro, and model.FCStd where FreeCAD is installed.

The macro builds, per cylinder, a Sketcher sketch on the cylinder's plane holding its loops (the
holes of a loop in the same sketch) and extrudes it symmetrically by the cylinder's height: a
PartDesign Body with a Pad (Midplane) when the sketch is one region, a Part Extrusion (Symmetric)
when it holds several (PartDesign keeps one solid per Body). A tapered cylinder's sketch lies on its
bottom plane (the cylinder's plane moved by -h along its normal) and is extruded by the full height
to one side, its TaperAngle the negative of the program's taper: FreeCAD's positive angle grows the
material (outer loops outward, holes inward, corners mitred), the program's shrinks it. A tapered
sketch with a circle for a hole is a Part Extrusion even when it is one region: FreeCAD 0.20's
tapered Pad drafts such a hole with the outer loop where that is no circle. The cylinders combine
as the program's boolean tree says (Part MultiFuse and Cut, refined), the trim is a Part Common with
a Part Box, and the program's edge blends are Part Fillet and Part Chamfer features of the result
(each edge the one nearest the blend's point on it; their radius or size is the feature's property
a person edits).

Each sketch carries the constraints a designer would set: Coincident where consecutive curves of a
loop meet, Horizontal and Vertical for lines that are exactly so, the program's optional
per-cylinder "relations" ({"type": T, "curves": [[loop, curve], ...]} with T one of RELATIONS), and
dimensions a person edits: each loop's first vertex (a circle's centre) from the sketch origin,
line lengths, arc radii and circle diameters, one for each group of equal curves. Where the solver
still finds a curve free (its dependent parameters, FreeCAD 0.20 and later), the curve's own
dimension or the x or y of one of its vertices is added, one at a time while one is taken; what
stays free is reported. A constraint is kept only if the solver still reports
no redundant, conflicting or malformed constraints with it and meets it without moving the sketch
by more than 0.1 % of its size (else it is taken back and the geometry restored: the solver can
"meet" perpendicularity of two parallel lines by collapsing one). The degrees of freedom left per sketch
(FreeCAD 0.20 does not expose its own count to Python) are the geometry's parameters less the rank
of the constraints' equations at the solved geometry, one SVD; a sketch with B-splines or a
constraint of another kind is counted by locking every point and radius in turn and counting the
locks the solver accepts, one solve per lock. The lock count can be wrong where the rank is not:
in a sketch that holds a partly redundant constraint (which the solver took), it can refuse locks
that remove a freedom, or take locks that remove none.

FreeCAD is never imported here: the macro (the module freecad_document.py with the program's data
written into it, and the code of freecad_rank.py in place of its import of it) runs in `freecadcmd`
(or a Python that imports FreeCAD's module) in a subprocess, so secad works without it.
"""

from __future__ import annotations

import importlib.resources
import json
import os
import pprint
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from secad import layout
from secad.atomic import atomic_open, atomic_path
from secad.cad.program import boolean_tree
from secad.errors import SecadError

RELATIONS = (
    "horizontal",
    "vertical",
    "parallel",
    "perpendicular",
    "equal_length",
    "tangent",
    "equal_radius",
    "concentric",
)
# where Debian's and Ubuntu's packages keep FreeCAD's Python module
MODULE_FOLDERS = ("/usr/lib/freecad-python3/lib", "/usr/lib/freecad/lib")
EXECUTABLES = ("freecadcmd", "FreeCADCmd")
REPORT_MARK = "SECAD-FREECAD-REPORT "
DEFAULT_TIMEOUT = 120.0


class FreeCADError(SecadError):
    """FreeCAD is missing, failed, or built a document that does not hold the model."""


def find_freecad() -> Path | None:
    """FreeCAD's headless executable on PATH (freecadcmd, FreeCADCmd), else a folder holding its
    Python module FreeCAD.so for this Python's version to import, else None."""
    for name in EXECUTABLES:
        found = shutil.which(name)
        if found:
            return Path(found)
    for folder in MODULE_FOLDERS:
        if (Path(folder) / "FreeCAD.so").is_file():
            return Path(folder)
    return None


# Imported from its lib folder, FreeCAD leaves out of sys.path what freecadcmd puts there: the folder
# of its Python workbenches (PartDesign is a package there) and each workbench's own folder.
_BOOTSTRAP = """
import os, runpy, sys
sys.path.append(sys.argv[1])
import FreeCAD
mods = os.path.join(FreeCAD.getResourceDir(), "Mod")
sys.path += [mods] + [os.path.join(mods, name) for name in sorted(os.listdir(mods))]
runpy.run_path(sys.argv[2], run_name="__main__")
"""


def _command(freecad: Path, macro: Path) -> list[str]:
    if freecad.is_dir():  # the bare module: run the macro in a Python that imports it
        return [sys.executable, "-c", _BOOTSTRAP, str(freecad), str(macro)]
    return [str(freecad), str(macro)]


def _literal(value: Any) -> str:
    return pprint.pformat(value, width=110, sort_dicts=False, compact=True)


def _cylinder_data(cylinder: dict[str, Any]) -> dict[str, Any]:
    data = {
        "index": int(cylinder["index"]),
        "origin": [float(v) for v in cylinder["origin"]],
        "rotation": [[float(v) for v in row] for row in cylinder["rotation"]],
        "height": 2.0 * float(cylinder["half_height"]),
        **({"taper": float(cylinder["taper"])} if float(cylinder.get("taper", 0.0)) != 0.0 else {}),
        "loops": [
            {"depth": int(loop["depth"]), "parent": loop.get("parent"), "curves": loop["curves"]}
            for loop in cylinder["loops"]
        ],
    }
    data["relations"] = [_relation(relation, data["index"]) for relation in cylinder.get("relations", [])]
    return data


def _relation(relation: Any, index: int) -> dict[str, Any]:
    """A relation of the program checked: a known type and [loop, curve] positions."""
    where = f"cylinder {index}: relation {relation!r}"
    if not isinstance(relation, dict) or relation.get("type") not in RELATIONS:
        kind = relation.get("type") if isinstance(relation, dict) else None
        raise FreeCADError(f"{where}: unknown relation {kind!r} (known: {', '.join(RELATIONS)})")
    curves = relation.get("curves")
    if not isinstance(curves, list) or not curves or not all(
        isinstance(pair, list) and len(pair) == 2 and all(isinstance(v, int) and not isinstance(v, bool) for v in pair)
        for pair in curves
    ):
        raise FreeCADError(f"{where}: 'curves' must be a list of [loop, curve] positions")
    return {"type": relation["type"], "curves": curves}


MACRO_TEMPLATE = "freecad_document.py"  # the macro's code, a module of this package that ruff checks
# the modules of this package whose code the macro holds in place of its import of them
MACRO_INLINED = {"from secad.cad.freecad_rank import rank_degrees_of_freedom": "freecad_rank.py"}
_DATA_BEGIN, _DATA_END = "# BEGIN DATA\n", "# END DATA\n"


def freecad_macro(program: dict[str, Any], fcstd_path: str | os.PathLike[str] = layout.FREECAD_DOCUMENT) -> str:
    """The source of model.FCMacro for a (validated) program: run in FreeCAD, it builds the document,
    saves it to `fcstd_path` (a relative path is taken beside the macro) and prints a line
    `SECAD-FREECAD-REPORT {json}` (see `write_freecad` for the fields). It is MACRO_TEMPLATE with its
    data block holding the program's cylinders, boolean tree and trim box."""
    package = importlib.resources.files("secad.cad")
    template = package.joinpath(MACRO_TEMPLATE).read_text(encoding="utf-8")
    for statement, module in MACRO_INLINED.items():
        line = next(line for line in template.splitlines(keepends=True) if line.startswith(statement))
        template = template.replace(line, package.joinpath(module).read_text(encoding="utf-8") + "\n\n")
    before, rest = template.split(_DATA_BEGIN, 1)
    _, after = rest.split(_DATA_END, 1)
    cylinders = [_cylinder_data(c) for c in program["cylinders"]]
    trim = program.get("trim")
    data = [
        f"# the document to save (a relative path is taken beside the macro); lengths in {program['units']} units",
        f"FCSTD = {str(fcstd_path)!r}",
        "# per cylinder: its sketch plane (origin; rows: sketch x axis, y axis, normal), the height it is",
        "# extruded to (half to each side of the plane), where given its taper (degrees the material's",
        "# outline moves inward from -h to +h), its loops (even depth adds, odd depth cuts) and",
        "# the relations between its curves ([loop, curve] positions)",
        f"CYLINDERS = {_literal(cylinders)}",
        "# how the cylinders combine: a cylinder index, or a union / difference (the first minus the rest)",
        f"TREE = {_literal(boolean_tree(program))}",
        "# the box (lower and upper corner) the model is trimmed to, or None",
        f"TRIM = {_literal([trim['min'], trim['max']] if trim is not None else None)}",
        "# fillets and chamfers of the model's edges, made in order: each edge the one nearest a point on it",
        f"EDGE_BLENDS = {_literal(program.get('edge_blends', []))}",
    ]
    header = [
        "# model.FCMacro: the parametric FreeCAD model of a secad program (FreeCAD 0.20 or later).",
        "# Run it with `freecadcmd model.FCMacro` or from FreeCAD's Macro menu: it builds the document and",
        f"# saves it as {Path(fcstd_path).name}.",
    ]
    return "\n".join(header) + "\n" + before + _DATA_BEGIN + "\n".join(data) + "\n" + _DATA_END + after


def run_macro(
    macro_source: str, folder: Path, freecad: Path, timeout: float = DEFAULT_TIMEOUT
) -> tuple[dict[str, Any], str]:
    """Run a macro's source in FreeCAD (from a temporary file in `folder`, the working folder); the
    report it printed and FreeCAD's own output. Raises FreeCADError when FreeCAD cannot be started,
    runs past `timeout` seconds or prints no report (an exception in the macro: freecadcmd still
    exits with status 0 then)."""
    handle, name = tempfile.mkstemp(prefix=".model.", suffix=".FCMacro", dir=folder)
    macro = Path(name)
    try:
        with os.fdopen(handle, "w", encoding="utf-8") as file:
            file.write(macro_source)
        run = subprocess.run(_command(freecad, macro), capture_output=True, text=True, timeout=timeout, cwd=folder)
    except subprocess.TimeoutExpired as error:
        raise FreeCADError(f"{folder}: FreeCAD ({freecad}) did not finish the model within {timeout:g} s") from error
    except OSError as error:
        raise FreeCADError(f"FreeCAD ({freecad}) could not be run: {error}") from error
    finally:
        macro.unlink(missing_ok=True)
    output = run.stdout + run.stderr
    reports = [line for line in run.stdout.splitlines() if line.startswith(REPORT_MARK)]
    if run.returncode != 0 or not reports:
        raise FreeCADError(f"{folder}: FreeCAD ({freecad}) failed to build the model: {_last_lines(output)}")
    return json.loads(reports[-1][len(REPORT_MARK) :]), output


def _last_lines(output: str, count: int = 6) -> str:
    """FreeCAD's last few meaningful output lines (without its banner and progress bars)."""
    lines = [line.strip() for line in output.replace("\r", "\n").splitlines()]
    kept = [
        line
        for line in lines
        if line and not line.startswith(("#", "(", REPORT_MARK.strip())) and "FreeCAD" not in line
    ]
    return " | ".join(kept[-count:]) or "no output"


def write_freecad(
    program: dict[str, Any],
    folder: str | os.PathLike[str],
    freecad: str | os.PathLike[str] | None = None,
    timeout: float = DEFAULT_TIMEOUT,
) -> dict[str, Any]:
    """Write model.FCMacro into `folder` and, where FreeCAD is installed (`freecad`, else what
    `find_freecad` finds), run it to save model.FCStd beside it. Returns (for report.json):
      files: the names written; freecad: the FreeCAD used (None: not installed, only the macro);
      seconds: FreeCAD's run time, and stages: the macro's own time in its stages (constraints, dof,
      recompute, volume); model: the final feature's name; volume and solids of its shape;
      sketches: per sketch {sketch, cylinder, dof, constraints, dimensions, status, conflicting,
      redundant, skipped (constraints the solver refused), free (where given: the geometry the
      solver still finds free)}.
    Raises FreeCADError when FreeCAD fails or a feature of the document does not recompute."""
    folder = Path(folder)
    with atomic_open(folder / layout.FREECAD_MACRO, "w", encoding="utf-8") as handle:
        handle.write(freecad_macro(program, layout.FREECAD_DOCUMENT))
    result: dict[str, Any] = {"files": [layout.FREECAD_MACRO], "freecad": None, "seconds": None, "sketches": []}
    found = Path(freecad) if freecad is not None else find_freecad()
    if found is None:
        return result
    started = time.perf_counter()
    target = folder / layout.FREECAD_DOCUMENT
    # FreeCAD names the document after the file it saves, so it saves under the final name in a
    # scratch folder rather than under a temporary name beside the target.
    with tempfile.TemporaryDirectory(dir=folder, prefix=".freecad.") as scratch:
        saved = Path(scratch).resolve() / layout.FREECAD_DOCUMENT
        report, output = run_macro(freecad_macro(program, saved), folder, found, timeout)
        if report["errors"] or not report["valid"]:
            problems = "; ".join(report["errors"]) or f"the model ({report['model']}) is no valid solid"
            raise FreeCADError(f"{target}: FreeCAD could not rebuild the model: {problems} ({_last_lines(output)})")
        unsolved = [s["sketch"] for s in report["sketches"] if s["status"] != 0 or s["conflicting"] or s["redundant"]]
        if unsolved:
            raise FreeCADError(f"{target}: FreeCAD's solver finds conflicting or redundant constraints in {unsolved}")
        with atomic_path(target, suffix=".FCStd") as fcstd:
            os.replace(saved, fcstd)
    result.update(
        files=[layout.FREECAD_MACRO, layout.FREECAD_DOCUMENT],
        freecad=str(found),
        seconds=round(time.perf_counter() - started, 3),
        model=report["model"],
        volume=report["volume"],
        solids=report["solids"],
        stages={stage: round(seconds, 3) for stage, seconds in report["seconds"].items()},
        sketches=report["sketches"],
    )
    return result
