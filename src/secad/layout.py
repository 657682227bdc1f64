"""The names of the files SECAD writes, and the readers of its JSON records.

A model folder (`secad reconstruct`, `convert`, `edit`) holds the files named below; a batch folder
holds one model folder per shape beside its summary; a quality benchmark folder holds its shapes under
`shapes/`. Every writer and reader names them through this module, so a name is spelled once.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

# A model folder.
PROGRAM_JSON = "program.json"
PROGRAM_PY = "program.py"
MODEL_STEP = "model.step"
MODEL_STL = "model.stl"
MODEL_GLB = "model.glb"  # one node per cylinder, each in its own colour
FREECAD_DOCUMENT = "model.FCStd"
FREECAD_MACRO = "model.FCMacro"
FIELD_MESH = "mc.obj"  # marching cubes of the learned field
STATE = "state.pt"  # the fine-tuned network state the model was converted from
REPORT_JSON = "report.json"
REPORT_HTML = "report.html"
INPUT_GLB = "input.glb"  # the input, shown beside the model in report.html
INPUT_IMAGE = "input.png"  # a picture input as given (grey, at most 512 pixels a side), shown in report.html
ENCODER_IMAGE = "input_framed.png"  # the picture framed as the image encoder read it
SKETCHES = "sketches"
SKETCH_SUFFIXES = ("png", "svg", "dxf")

# A batch folder (`secad reconstruct` over many shapes).
BATCH_SUMMARY = "summary.csv"
BATCH_SETTINGS = "batch.json"
FAILED_SUFFIX = ".failed.json"  # <shape>.failed.json: why a shape failed
REPORT_ASSETS = "report-assets"  # the viewer's scripts, shared by the folder's report pages

# A quality benchmark folder (`secad bench quality`, `secad bench scan`).
BENCH_SHAPES = "shapes"
BENCH_RESULTS = "results.csv"
BENCH_SUMMARY = "summary.md"

# An interpolation folder (`secad interpolate`).
INTERPOLATION_JSON = "interpolation.json"
INTERPOLATION_STRIP = "strip.png"


def sketch_file(index: int, suffix: str) -> str:
    """A cylinder's sketch drawing, relative to the model folder: sketches/cylinder_<index>.<suffix>."""
    return f"{SKETCHES}/cylinder_{index}.{suffix}"


def interpolation_step(k: int) -> str:
    """The folder of step k of an interpolation."""
    return f"step_{k}"


def read_json_object(path: str | os.PathLike[str]) -> dict[str, Any] | None:
    """The JSON object in `path`, or None when the file is missing, unreadable or not an object (a
    record that a stopped run left unwritten counts as absent)."""
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return None
    return data if isinstance(data, dict) else None


def read_report(folder: str | os.PathLike[str]) -> dict[str, Any] | None:
    """A model folder's report.json, or None when the folder is not complete."""
    return read_json_object(Path(folder) / REPORT_JSON)
