"""HTML reports that open offline: one per model folder and one per `secad bench quality` run.

The 3D viewer runs on three.js (its minified build and four addons minified, under `static/` with
the MIT licence and a note of where they came from beside them), loaded through an import map of
data: URLs, so nothing is fetched: no network, and no module file for a browser's file:// rules to
refuse. A single report holds that import map
inline and is one self-contained file. The reports of a batch share one copy instead: a classic
script beside them (`report-assets/three-importmap.js`, which file:// pages may load) inserts the
same import map before the viewer's module runs. The GLB models and the PNG images are inlined as
base64 either way.
"""

from __future__ import annotations

import base64
import functools
import html
import json
import math
import os
from collections.abc import Sequence
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from secad import layout
from secad.atomic import atomic_open, atomic_path
from secad.errors import InputError
from secad.eval.keys import METRIC_KEYS

# Labels and scales of the metrics, in the paper's order.
METRIC_LABELS = {
    "cd": "CD ×1000 ↓",
    "ecd": "ECD ×100 ↓",
    "nc": "NC ↑",
    "num_primitives": "#P ↓",
    "iou": "IoU ↑",
    "valid": "valid solid",
}

# three.js modules and the bare specifier each is imported by. The relative imports inside the
# published files cannot resolve against a data: URL, so they are rewritten to these specifiers.
_THREE_MODULES = {
    "three/core": "three.core.min.js",
    "three": "three.module.min.js",
    "three/addons/utils/BufferGeometryUtils.js": "BufferGeometryUtils.min.js",
    "three/addons/utils/SkeletonUtils.js": "SkeletonUtils.min.js",
    "three/addons/controls/OrbitControls.js": "OrbitControls.min.js",
    "three/addons/loaders/GLTFLoader.js": "GLTFLoader.min.js",
}
_RELATIVE_IMPORTS = {
    '"./three.core.min.js"': '"three/core"',
    '"../utils/BufferGeometryUtils.js"': '"three/addons/utils/BufferGeometryUtils.js"',
    '"../utils/SkeletonUtils.js"': '"three/addons/utils/SkeletonUtils.js"',
}


def _static_text(name: str) -> str:
    return resources.files("secad.eval").joinpath("static", name).read_text(encoding="utf-8")


@functools.lru_cache(maxsize=1)
def _import_map() -> str:
    imports = {}
    for specifier, filename in _THREE_MODULES.items():
        source = _static_text(filename)
        for relative, bare in _RELATIVE_IMPORTS.items():
            source = source.replace(relative, bare)
        encoded = base64.b64encode(source.encode("utf-8")).decode("ascii")
        imports[specifier] = f"data:text/javascript;base64,{encoded}"
    return json.dumps({"imports": imports})


IMPORT_MAP_SCRIPT = "three-importmap.js"


def write_shared_assets(folder: str | os.PathLike[str]) -> Path:
    """The classic script that gives a page the viewer's import map, written into `folder` unless it is
    there already with this content; returns its path."""
    target = Path(folder) / IMPORT_MAP_SCRIPT
    map_text = json.dumps(_import_map())
    source = (
        "// Inserts the import map of the SECAD report viewer (three.js as data: URLs) before the\n"
        "// viewer's module runs; loaded as a classic script, which pages opened from disk may load.\n"
        "const secadImportMap = document.createElement('script');\n"
        "secadImportMap.type = 'importmap';\n"
        f"secadImportMap.textContent = {map_text};\n"
        "document.currentScript.after(secadImportMap);\n"
    )
    if not target.is_file() or target.read_text(encoding="utf-8") != source:
        target.parent.mkdir(parents=True, exist_ok=True)
        with atomic_open(target, "w", encoding="utf-8") as handle:
            handle.write(source)
    return target


def _script_json(data: object) -> str:
    """JSON safe inside a <script> element (no '</' that could close it)."""
    return json.dumps(data).replace("</", "<\\/")


def _b64(path: Path) -> str:
    return base64.b64encode(path.read_bytes()).decode("ascii")


def _format_value(value: Any) -> str:
    if value is None:
        return "n/a"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return "n/a" if math.isnan(value) else f"{value:.4f}"
    return html.escape(str(value))


def _data_value(value: Any) -> str:
    """The exact value, for machines reading the page (and the tests)."""
    return html.escape(json.dumps(value), quote=True)


def _page(
    title: str, body: str, *, viewer_data: dict[str, Any] | None, assets: str | None = None
) -> str:
    """The page; with `viewer_data`, the 3D viewer and its three.js import map, inline or (`assets`, a
    relative URL of the folder holding `write_shared_assets`' script) from the shared copy."""
    head_scripts = ""
    tail_scripts = ""
    if viewer_data is not None:
        if assets is None:
            head_scripts = f'<script type="importmap">{_import_map()}</script>'
        else:
            head_scripts = f'<script src="{html.escape(assets, quote=True)}/{IMPORT_MAP_SCRIPT}"></script>'
        tail_scripts = (
            f'<script type="application/json" id="secad-data">{_script_json(viewer_data)}</script>\n'
            f'<script type="module">{_static_text("viewer.js")}</script>'
        )
    return f"""<!DOCTYPE html>
<html lang="en">
<head>
<meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>{html.escape(title)}</title>
<style>{_static_text("report.css")}</style>
{head_scripts}
</head>
<body data-viewer-status="{"loading" if viewer_data is not None else "none"}">
{body}
{tail_scripts}
</body>
</html>
"""


def _metric_table(metrics: dict[str, Any]) -> str:
    rows = []
    for key, label in METRIC_LABELS.items():
        if key not in metrics:
            continue
        value = metrics[key]
        rows.append(
            f'<tr data-key="{key}"><th>{html.escape(label)}</th>'
            f'<td data-value="{_data_value(value)}">{_format_value(value)}</td></tr>'
        )
    return (
        '<table id="metrics"><thead><tr><th>metric</th><th>value</th></tr></thead><tbody>'
        + "".join(rows)
        + ("</tbody></table>")
    )


# The model's files a user opens, in the order the page lists them, with what each is for.
_MODEL_FILES = (
    (layout.FREECAD_DOCUMENT, "FreeCAD document: a constrained sketch and pad per cylinder"),
    (layout.FREECAD_MACRO, "FreeCAD macro that builds that document (run it in FreeCAD)"),
    (layout.MODEL_STEP, "STEP solid"),
    (layout.PROGRAM_PY, "build123d script: edit a number, run it"),
    (layout.PROGRAM_JSON, "the program as data (secad edit reads it)"),
    (layout.MODEL_STL, "STL mesh"),
)


def _file_links(out_dir: Path, report: dict[str, Any]) -> str:
    """Links to the model's files that are in the folder (relative, so the folder can move)."""
    items = [
        f'<li><a href="{html.escape(name, quote=True)}">{html.escape(name)}</a> — {html.escape(text)}</li>'
        for name, text in _MODEL_FILES
        if (out_dir / name).is_file()
    ]
    freecad = report.get("freecad")
    if isinstance(freecad, dict) and freecad.get("error"):
        items.append(f'<li class="bad">FreeCAD could not rebuild the model: {html.escape(str(freecad["error"]))}</li>')
    return '<ul id="files">' + "".join(items) + "</ul>" if items else ""


def _timing_table(timings: dict[str, Any]) -> str:
    rows = []
    for stage, seconds in timings.items():
        text = f"{seconds:.2f}" if isinstance(seconds, int | float) else _format_value(seconds)
        rows.append(
            f'<tr data-stage="{html.escape(str(stage))}"><th>{html.escape(str(stage))}</th>'
            f'<td data-value="{_data_value(seconds)}">{text}</td></tr>'
        )
    return (
        '<table id="timings"><thead><tr><th>stage</th><th>seconds</th></tr></thead><tbody>'
        + "".join(rows)
        + ("</tbody></table>")
    )


def _read_report_json(folder: Path) -> dict[str, Any]:
    path = folder / layout.REPORT_JSON
    if not path.is_file():
        raise InputError(folder, f"no {layout.REPORT_JSON} (is it a `secad reconstruct` output folder?)")
    report = layout.read_json_object(path)
    if report is None:
        raise InputError(path, "not a readable report (not a JSON object)")
    return report


def write_input_glb(input_mesh: str | os.PathLike[str], out_dir: Path, *, normalized: bool = False) -> Path:
    """The input mesh (or STEP) as out_dir/input.glb for the viewer; normalized like the data stage
    when the reconstruction was written in normalized coordinates, so both share one frame."""
    import trimesh

    from secad.data.geometry import normalized_copy
    from secad.data.mesh import load_mesh
    from secad.data.pointcloud import is_point_cloud_file

    if is_point_cloud_file(input_mesh):
        shown = _input_points(Path(input_mesh), normalized)
    else:
        shown = load_mesh(input_mesh)
        if normalized:
            shown, _, _ = normalized_copy(shown)
    target = out_dir / layout.INPUT_GLB
    with atomic_path(target, suffix=".glb") as temporary:
        trimesh.Scene(geometry={"input": shown}).export(temporary, file_type="glb")
    return target


INPUT_POINTS_SHOWN = 30_000  # at most this many of a point cloud's points go into input.glb


def _input_points(path: Path, normalized: bool):  # noqa: ANN202 (trimesh.PointCloud)
    """The cleaned points of a scan (as preparation cleaned them, without the plane closing a side
    never scanned), thinned for the page."""
    import trimesh

    from secad.data.scan import load_scan, scan_normalization
    from secad.data.shape import shape_seed

    scan = load_scan(path, seed=shape_seed(path.stem, 0))
    points = scan.points[:len(scan.points) - scan.closing_points]
    if normalized:
        center, scale = scan_normalization(scan)
        points = (points - center) / scale
    if len(points) > INPUT_POINTS_SHOWN:
        points = points[np.random.default_rng(0).choice(len(points), INPUT_POINTS_SHOWN, replace=False)]
    return trimesh.PointCloud(points)


def _input_path(report: dict[str, Any], out_dir: Path, input_mesh: str | os.PathLike[str] | None) -> Path | None:
    if input_mesh is not None:
        return Path(input_mesh)
    recorded = report.get("input")
    if isinstance(recorded, str):
        candidate = Path(recorded)
        if not candidate.is_absolute():
            candidate = out_dir / candidate
        from secad.data.mesh import SUPPORTED_SUFFIXES

        if candidate.is_file() and candidate.suffix.lower() in SUPPORTED_SUFFIXES:
            return candidate
    return None


def write_report(
    out_dir: str | os.PathLike[str],
    *,
    input_mesh: str | os.PathLike[str] | None = None,
    shared_assets: str | os.PathLike[str] | None = None,
) -> Path:
    """Write out_dir/report.html for a model folder and return its path.

    Reads report.json, model.glb and sketches/*.png there. The input is shown beside the model when
    `input_mesh` is given, or report.json names an existing mesh/STEP file under "input", or the
    folder already holds input.glb (it is written there from the input mesh otherwise). With
    `shared_assets` (a folder, for a batch's many pages) the viewer's three.js is written there once
    and the page refers to it instead of holding its own copy.
    """
    out_dir = Path(out_dir)
    if not out_dir.is_dir():
        raise InputError(out_dir, "not a folder")
    assets = None
    if shared_assets is not None:
        script = write_shared_assets(shared_assets)
        assets = Path(os.path.relpath(script.parent, out_dir)).as_posix()
    report = _read_report_json(out_dir)
    source = _input_path(report, out_dir, input_mesh)
    if source is not None:
        write_input_glb(source, out_dir, normalized=bool(report.get("normalized", False)))
    model_glb = out_dir / layout.MODEL_GLB
    input_glb = out_dir / layout.INPUT_GLB
    viewer_data: dict[str, Any] | None = None
    if model_glb.is_file() or input_glb.is_file():
        viewer_data = {
            "model_glb": _b64(model_glb) if model_glb.is_file() else None,
            "input_glb": _b64(input_glb) if input_glb.is_file() else None,
        }

    name = str(report.get("name") or out_dir.name)
    metrics = dict(report.get("metrics") or {})
    for key in ("num_primitives", "valid"):
        if key not in metrics and key in report:
            metrics[key] = report[key]
    parts = [f"<h1>SECAD reconstruction: {html.escape(name)}</h1>"]
    picture = out_dir / layout.INPUT_IMAGE
    if picture.is_file():
        framed = out_dir / layout.ENCODER_IMAGE
        parts.append('<div class="sketches input-picture">')
        parts.append(f'<figure><img alt="input picture" src="data:image/png;base64,{_b64(picture)}">'
                     "<figcaption>the input picture</figcaption></figure>")
        if framed.is_file():
            parts.append(f'<figure><img alt="as the image encoder read it" src="data:image/png;base64,'
                         f'{_b64(framed)}"><figcaption>as the image encoder read it</figcaption></figure>')
        parts.append("</div>")
    if viewer_data is not None:
        parts.append(
            '<div class="viewer-wrap"><canvas id="viewer"></canvas><div class="pane-titles">'
            '<div class="pane-title"></div><div class="pane-title"></div></div></div>'
            '<div id="viewer-status">loading the 3D view…</div>'
            '<div id="primitive-toggles" aria-label="primitives"></div>'
            '<p class="muted">Drag to orbit, scroll to zoom, right-drag to pan. Each colour is one '
            "extruded cylinder of the model; untick it to hide it.</p>"
        )
    else:
        parts.append('<p class="bad">No model.glb in this folder: nothing to show in 3D.</p>')
    parts.append(_file_links(out_dir, report))
    parts.append("<h2>Metrics</h2>")
    parts.append(_metric_table(metrics) if metrics else '<p class="muted">Not evaluated.</p>')
    timings = report.get("timings")
    if isinstance(timings, dict) and timings:
        parts.append("<h2>Time</h2>")
        parts.append(_timing_table(timings))
    sketches = sorted((out_dir / layout.SKETCHES).glob("*.png")) if (out_dir / layout.SKETCHES).is_dir() else []
    if sketches:
        parts.append('<h2>Sketches</h2><div class="sketches">')
        for sketch in sketches:
            parts.append(
                f'<figure><img alt="{html.escape(sketch.stem)}" src="data:image/png;base64,{_b64(sketch)}">'
                f"<figcaption>{html.escape(sketch.stem)}</figcaption></figure>"
            )
        parts.append("</div>")
    target = out_dir / layout.REPORT_HTML
    with atomic_open(target, "w", encoding="utf-8") as handle:
        handle.write(_page(f"SECAD: {name}", "\n".join(parts), viewer_data=viewer_data, assets=assets))
    return target


def write_bench_report(
    bench_dir: str | os.PathLike[str],
    rows: Sequence[dict[str, Any]],
    summary_rows: Sequence[dict[str, Any]],
    plots: Sequence[Path],
    *,
    title: str = "SECAD quality benchmark",
    shape_reports: dict[str, str] | None = None,
) -> Path:
    """bench_dir/report.html: the summary beside the paper, the plots and one row per shape.

    `summary_rows`: dicts with "method" and the metric keys; `rows`: dicts from results.csv;
    `shape_reports`: name -> relative link to that shape's own report.html.
    """
    bench_dir = Path(bench_dir)
    shape_reports = shape_reports or {}
    metric_keys = METRIC_KEYS
    parts = [f"<h1>{html.escape(title)}</h1>", f'<p class="muted">{len(rows)} shapes.</p>', "<h2>Summary</h2>"]
    header = "".join(f"<th>{html.escape(METRIC_LABELS[key])}</th>" for key in metric_keys)
    body = []
    for summary in summary_rows:
        cells = "".join(
            f'<td data-value="{_data_value(summary.get(key))}">{_format_value(summary.get(key))}</td>'
            for key in metric_keys
        )
        body.append(f"<tr><th>{html.escape(str(summary['method']))}</th>{cells}</tr>")
    parts.append(f'<table id="summary"><thead><tr><th></th>{header}</tr></thead><tbody>{"".join(body)}</tbody></table>')
    if plots:
        parts.append('<h2>Plots</h2><div class="plots">')
        for plot in plots:
            parts.append(f'<img alt="{html.escape(plot.stem)}" src="data:image/png;base64,{_b64(plot)}">')
        parts.append("</div>")
    parts.append("<h2>Shapes</h2>")
    columns = list(rows[0].keys()) if rows else []
    head = "".join(f"<th>{html.escape(column)}</th>" for column in columns)
    lines = []
    for row in rows:
        cells = []
        for column in columns:
            value = row.get(column)
            text = _format_value(value) if not isinstance(value, str) else html.escape(value)
            if column == "name" and str(value) in shape_reports:
                text = f'<a href="{html.escape(shape_reports[str(value)], quote=True)}">{text}</a>'
            cells.append(f"<td>{text}</td>")
        lines.append(f"<tr>{''.join(cells)}</tr>")
    parts.append(f'<table id="shapes"><thead><tr>{head}</tr></thead><tbody>{"".join(lines)}</tbody></table>')
    target = bench_dir / layout.REPORT_HTML
    with atomic_open(target, "w", encoding="utf-8") as handle:
        handle.write(_page(title, "\n".join(parts), viewer_data=None))
    return target
