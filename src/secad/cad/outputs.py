"""The one writer of a model folder: the program, its solid's files, the sketch drawings and report.json.

`secad convert`, `secad reconstruct` and `secad edit` (and `Program.save`) all write through
`write_model_folder`, so every model folder holds the same files under the same names (secad.layout).
The folder is built under a temporary name and renamed into place when complete.
"""

from __future__ import annotations

import json
import logging
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from secad import layout
from secad.atomic import atomic_directory, atomic_open
from secad.cad import exporters, sketches
from secad.cad.freecad import FreeCADError, write_freecad
from secad.cad.program import program_json
from secad.cad.script import render_script
from secad.cad.solid import BuiltSolid

log = logging.getLogger(__name__)

# what report.json keeps of each FreeCAD sketch
SKETCH_SUMMARY = ("sketch", "cylinder", "dof", "dof_from", "constraints", "skipped")

@dataclass
class SketchImage:
    """What a sketch's PNG shows under its curves: a signed distance image (negative in material) over
    `extent` (x0, x1, y0, y1), and the loops drawn on it, in the image's units."""

    values: np.ndarray
    extent: tuple[float, float, float, float]
    loops: list[dict[str, Any]]


def write_model_files(
    folder: Path, program: dict[str, Any], built: BuiltSolid, tolerance: float, *, title: str = ""
) -> tuple[list[str], list[int]]:
    """program.json, program.py and, for a valid solid, model.step, model.stl and model.glb (meshed to
    the chordal `tolerance`, in the program's units) in `folder`; returns the names written and the
    cylinders model.glb leaves out (`exporters.write_glb`)."""
    with atomic_open(folder / layout.PROGRAM_JSON, "w", encoding="utf-8") as handle:
        handle.write(program_json(program))
    with atomic_open(folder / layout.PROGRAM_PY, "w", encoding="utf-8") as handle:
        handle.write(render_script(program, title=title))
    files = [layout.PROGRAM_JSON, layout.PROGRAM_PY]
    left_out: list[int] = []
    if built.valid:
        exporters.write_step(built.shape, folder / layout.MODEL_STEP)
        exporters.write_stl(built.shape, folder / layout.MODEL_STL, tolerance)
        left_out = exporters.write_glb(built.cylinder_shapes, folder / layout.MODEL_GLB, tolerance, built.shape)
        files += [layout.MODEL_STEP, layout.MODEL_STL, layout.MODEL_GLB]
    return files, left_out


def write_freecad_files(folder: Path, program: dict[str, Any], built: BuiltSolid) -> dict[str, Any]:
    """model.FCMacro and, where FreeCAD is installed, model.FCStd of a valid solid's program (see
    secad.cad.freecad); returns what report.json's "freecad" says: which files were made, the
    sketches' remaining degrees of freedom, the seconds, or why FreeCAD could not rebuild the model
    (the macro stays, for a user to run and inspect)."""
    if not built.valid:
        return {"files": [], "skipped": "no valid solid"}
    try:
        result = write_freecad(program, folder)
    except FreeCADError as error:
        return {"files": [layout.FREECAD_MACRO], "error": str(error)}
    summary = {key: result[key] for key in ("files", "freecad", "seconds") if key in result}
    summary["made"] = layout.FREECAD_DOCUMENT if layout.FREECAD_DOCUMENT in result["files"] else layout.FREECAD_MACRO
    summary["sketches"] = [
        {key: sketch[key] for key in SKETCH_SUMMARY if key in sketch} for sketch in result.get("sketches", [])
    ]
    return summary


def write_sketch_files(
    folder: Path, program: dict[str, Any], name: str, images: dict[int, SketchImage] | None = None
) -> list[str]:
    """Per cylinder of the program: a PNG of its sketch (over `images[index]` where given, else over a
    distance image computed from its curves), an SVG and a DXF of its curves in the program's units."""
    (folder / layout.SKETCHES).mkdir(exist_ok=True)
    files = []
    for cylinder in program["cylinders"]:
        index = int(cylinder["index"])
        loops = cylinder["loops"]
        image = (images or {}).get(index)
        if image is None:
            values, extent = sketches.curves_distance_image(loops)
            image = SketchImage(values, extent, loops)
        title = f"{name}: cylinder {index}, {len(loops)} loop{'s' if len(loops) != 1 else ''}"
        sketches.write_png(folder / layout.sketch_file(index, "png"), image.values, image.extent, image.loops, title)
        sketches.write_svg(folder / layout.sketch_file(index, "svg"), loops)
        sketches.write_dxf(folder / layout.sketch_file(index, "dxf"), loops)
        files += [layout.sketch_file(index, suffix) for suffix in layout.SKETCH_SUFFIXES]
    return files


def write_model_folder(
    out_dir: str | os.PathLike[str],
    program: dict[str, Any],
    built: BuiltSolid,
    report: dict[str, Any],
    *,
    name: str,
    mesh_tolerance: float,
    freecad: bool = True,
    images: dict[int, SketchImage] | None = None,
    before_commit: Callable[[Path, dict[str, Any]], None] | None = None,
) -> dict[str, Any]:
    """Write a whole model folder at `out_dir` (replacing one that is there once the new one is
    complete) and return its report.

    `report` is what report.json will hold; its "files" and "timings" entries are completed here.
    `mesh_tolerance` is the STL/GLB chordal tolerance relative to the part's size; `freecad` writes the
    FreeCAD document (`write_freecad_files`). `before_commit`
    runs on the complete temporary folder before report.json is written and the folder renamed, so a
    caller can add files (and say so in `report["files"]`) or evaluate the model into the report.
    """
    import time

    report = dict(report)
    stages = report.setdefault("convert_stages", {})
    size = float(program["normalization"]["scale"]) if program["units"] == "input" else 1.0
    with atomic_directory(out_dir) as folder:
        started = time.perf_counter()
        files, left_out = write_model_files(folder, program, built, mesh_tolerance * size, title=name)
        if left_out:
            log.warning("%s: model.glb leaves out cylinders %s, whose parts OpenCascade cannot triangulate "
                        "(model.step and model.stl hold the whole solid)", name, left_out)
            report["glb_left_out"] = {"cylinders": left_out, "because": "OpenCascade cannot triangulate their parts"}
        stages["export"] = round(time.perf_counter() - started, 4)
        if freecad:
            started = time.perf_counter()
            report["freecad"] = write_freecad_files(folder, program, built)
            if "error" in report["freecad"]:  # name the file where it will be, not the temporary folder
                report["freecad"]["error"] = report["freecad"]["error"].replace(str(folder), str(out_dir))
            files += report["freecad"]["files"]
            stages["freecad"] = round(time.perf_counter() - started, 4)
        started = time.perf_counter()
        files += write_sketch_files(folder, program, name, images)
        stages["sketch_files"] = round(time.perf_counter() - started, 4)
        report["files"] = files + list(report.get("files") or [])
        if before_commit is not None:
            before_commit(folder, report)
        with atomic_open(folder / layout.REPORT_JSON, "w", encoding="utf-8") as handle:
            json.dump(report, handle, indent=1)
            handle.write("\n")
    return report
