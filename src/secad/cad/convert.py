"""From a learned ShapeField to a CAD model and its files (paper section 4.3).

convert_field: per cylinder, sample the sketch SDF, extract the nested contours, fit curves; drop
flat, empty and duplicated cylinders; build the B-rep union through the program dict (so program.json,
program.py and model.step describe one and the same solid). write_outputs: every file of the output
folder, built under a temporary name and renamed into place when complete.
"""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from secad.atomic import atomic_directory, atomic_open
from secad.cad import contours, curves, postprocess
from secad.cad.program import (
    BuiltSolid,
    build_solid,
    count_primitives,
    program_from_arrays,
    program_json,
    render_script,
    trim_report,
)
from secad.errors import SecadError
from secad.shape_field import ShapeField, quaternion_to_matrix

log = logging.getLogger(__name__)

CURVE_MODES = ("lines-arcs", "bspline")


@dataclass
class ConvertConfig:
    grid: int = 256  # sketch SDF samples per side (the paper: a fine grid)
    curves: str = "lines-arcs"  # "lines-arcs" or "bspline" (the paper's periodic B-splines)
    normalized: bool = False  # write in normalized coordinates instead of the input's units
    min_area: float = 1e-4  # loops enclosing less (normalized units^2) are specks
    overlap_threshold: float = 0.95  # the paper: drop the smaller of two cylinders overlapping more
    min_height: float = 0.01  # the paper: drop cylinders with h below this
    mc_resolution: int = 256  # marching cubes of the learned occupancy (0: no mc.obj)
    fit_tolerance: float = 0.004  # lines-arcs: largest distance of the contour from its line or arc
    bspline_smoothing: float = 0.25  # Dierckx smoothing: mean distance from the contour, in pixels
    overlap_resolution: int = 64  # points per side of the grid that estimates overlaps
    mesh_tolerance: float = 1e-3  # STL/GLB chordal tolerance, relative to the shape's size
    eta: float = 150.0  # the learned field's occupancy sharpness (for mc.obj from the sketch grids)
    phi: float = 25.0  # the learned field's softmax-union modulation (for mc.obj)
    mc_max_deviation: float = 0.05  # largest tolerated gap between the grid-based and the exact field
    mc_exact_resolution: int = 64  # marching cubes of the exact field when the grid-based one deviates
    # Trim the model to the input's bounding box (when the field knows it), grown on every side by
    # trim_margin of the largest extent. The network never saw a sample outside that box, so an
    # extrusion running on past it is unconstrained, not learned; the part itself cannot reach past
    # its own box. The margin keeps the box's faces off the part's (coincident faces trouble the
    # booleans; no margin lost most of a thin sheet, val 21908_385686ec_0000) and covers the gap
    # between surface samples. A quarter voxel of the 64^3 input: on the 50 benchmark shapes, trimming
    # session 6's models further after the fact gave mean CD 2.093 (one voxel) -> 2.039 (half) ->
    # 2.022 (a quarter) (BENCHMARKS.md, "The trim margin again").
    trim: bool = True
    trim_margin: float = 1.0 / 256.0

    def __post_init__(self) -> None:
        if self.curves not in CURVE_MODES:
            raise SecadError(f"--curves must be one of {', '.join(CURVE_MODES)}, not {self.curves!r}")
        if self.grid < 16:
            raise SecadError(f"--grid {self.grid} is too coarse (at least 16)")
        if self.mc_resolution < 0:
            raise SecadError(f"--mc-resolution {self.mc_resolution} is negative")
        if not self.trim_margin >= 0:
            raise SecadError(f"trim margin {self.trim_margin} is negative")


@dataclass
class SketchResult:
    """One cylinder's sketch: its sampled SDF and loops with curves, in normalized units."""

    index: int
    grid: contours.SketchGrid
    loops: list[dict[str, Any]]  # {"depth", "parent", "curves"}


@dataclass
class ConversionResult:
    name: str
    program: dict[str, Any]  # the cylinders that built, in the output's units
    built: BuiltSolid
    sketches: dict[int, SketchResult]  # by cylinder index, the cylinders in the program
    dropped: list[postprocess.Dropped]
    config: ConvertConfig
    field: ShapeField
    timings: dict[str, float] = field(default_factory=dict)
    # every cylinder's sampled sketch (flat and dropped ones too: the learned field holds them all)
    field_grids: dict[int, contours.SketchGrid] = field(default_factory=dict)

    @property
    def num_primitives(self) -> int:
        return count_primitives(self.program)

    @property
    def valid(self) -> bool:
        return self.built.valid


def fit_loop(points: np.ndarray, pixel: float, config: ConvertConfig) -> list[curves.Curve]:
    """Curves of one loop in the chosen mode; a polygon when no fit converges or the fit crosses itself."""
    try:
        if config.curves == "bspline":
            fitted = [curves.fit_periodic_bspline(points, config.bspline_smoothing * pixel)]
        else:
            fitted = curves.fit_lines_arcs(points, pixel, curves.LinesArcsConfig(tolerance=config.fit_tolerance))
    except (ValueError, np.linalg.LinAlgError) as error:
        log.warning("curve fit failed (%s); using a polygon", error)
        return curves.polygon_curves(points, max(config.fit_tolerance, pixel))
    if not fitted:  # every piece shrank to a point (a loop a few pixels across)
        return curves.polygon_curves(points, max(config.fit_tolerance, pixel))
    # Fitted to the two sides of a thin part, curves can cross where the contour does not; BRepCheck
    # rejects that wire, or ShapeFix repairs it into faces that no mesher fills (val
    # 134027_a6a95d00_0004), so such a loop is a polygon from the start.
    if contours.crosses_itself(curves.sample_loop(fitted, 16)) and not contours.crosses_itself(points):
        log.info("fitted curves cross themselves; using a polygon")
        return curves.polygon_curves(points, max(config.fit_tolerance, pixel))
    return fitted


def convert_field(field: ShapeField, config: ConvertConfig | None = None) -> ConversionResult:
    """Turn a learned shape into a B-rep model and its program (never raises for bad geometry:
    cylinders that fail are left out and reported in `built.failures`)."""
    config = config or ConvertConfig()
    timings: dict[str, float] = {"sketches": 0.0, "curves": 0.0}
    dropped: list[postprocess.Dropped] = []
    sketches: dict[int, SketchResult] = {}
    field_grids: dict[int, contours.SketchGrid] = {}
    contour_loops: dict[int, list[contours.Loop]] = {}

    for index, cylinder in enumerate(field.cylinders):
        if not np.all(np.isfinite(cylinder.quaternion)) or not np.all(np.isfinite(cylinder.center)):
            dropped.append(postprocess.Dropped(index, "its box has non-finite numbers"))
            continue
        started = time.perf_counter()
        origin, side = contours.projected_square(cylinder.quaternion, cylinder.center)
        pixel = side / config.grid
        # two pixels of margin so that a sketch filling the projection still closes inside the grid
        origin, side = origin - 2 * pixel, side + 4 * pixel
        grid = contours.sample_sketch(cylinder.sketch_sdf, origin, side, config.grid)
        field_grids[index] = grid
        timings["sketches"] += time.perf_counter() - started
        if not cylinder.half_height >= config.min_height:
            dropped.append(
                postprocess.Dropped(index, f"flat: half height {cylinder.half_height:.4g} < {config.min_height}")
            )
            continue
        started = time.perf_counter()
        loops = contours.extract_loops(cylinder.sketch_sdf, grid, config.min_area)
        timings["sketches"] += time.perf_counter() - started
        if not loops:
            dropped.append(postprocess.Dropped(index, "empty sketch: no contour above the speck area"))
            continue
        started = time.perf_counter()
        fitted = [
            {"depth": loop.depth, "parent": loop.parent, "curves": fit_loop(loop.points, grid.pixel, config)}
            for loop in loops
        ]
        timings["curves"] += time.perf_counter() - started
        sketches[index] = SketchResult(index=index, grid=grid, loops=fitted)
        contour_loops[index] = loops

    started = time.perf_counter()
    points = postprocess.cube_points(config.overlap_resolution)
    insides = {
        index: postprocess.cylinder_inside(
            points,
            field.cylinders[index].quaternion,
            field.cylinders[index].center,
            field.cylinders[index].half_height,
            sketch.grid,
        )
        for index, sketch in sketches.items()
    }
    for entry in postprocess.drop_overlapping(insides, config.overlap_threshold):
        dropped.append(entry)
        del sketches[entry.index]
    timings["postprocess"] = time.perf_counter() - started

    started = time.perf_counter()
    trim = None
    if config.trim and field.bounds is not None:
        trim = np.asarray(field.bounds, dtype=np.float64) + np.array([[-1.0], [1.0]]) * config.trim_margin

    def make_program() -> dict[str, Any]:
        return program_from_arrays(
            [
                {
                    "index": index,
                    "origin": field.cylinders[index].center,
                    "rotation": quaternion_to_matrix(field.cylinders[index].quaternion),
                    "quaternion": np.asarray(field.cylinders[index].quaternion)
                    / np.linalg.norm(field.cylinders[index].quaternion),
                    "half_height": field.cylinders[index].half_height,
                    "loops": sketch.loops,
                }
                for index, sketch in sorted(sketches.items())
            ],
            center=np.asarray(field.center, dtype=np.float64),
            scale=float(field.scale),
            normalized=config.normalized,
            trim=trim,
        )

    program = make_program()
    built = build_solid(program)
    # Fitted lines and arcs can make a wire that OpenCascade cannot face or that BRepCheck rejects (a
    # tiny self-intersection where two fits meet); the contour's polygon within the fit tolerance is
    # then tried before the cylinder is given up.
    # A cylinder whose faces the mesher cannot fill (ShapeFix can leave such a face where fitted curves
    # cross: val 134027_a6a95d00_0004) makes the whole solid fail its STL, so it is refitted too.
    refit = sorted(
        ({f.index for f in built.failures if f.stage in ("build", "check")} | set(built.unmeshable)) & set(sketches)
    )
    if refit:
        for index in refit:
            tolerance = max(config.fit_tolerance, sketches[index].grid.pixel)
            for fitted, loop in zip(sketches[index].loops, contour_loops[index], strict=True):
                fitted["curves"] = curves.polygon_curves(loop.points, tolerance)
        log.info("cylinders %s: curves refitted as polygons after the B-rep failed", refit)
        program = make_program()
        built = build_solid(program)
    failed = {failure.index for failure in built.failures}
    if failed:
        program = {**program, "cylinders": [c for c in program["cylinders"] if c["index"] not in failed]}
        for index in failed:
            sketches.pop(index, None)
    timings["brep"] = time.perf_counter() - started
    for failure in built.failures:
        log.warning("cylinder %d left out (%s): %s", failure.index, failure.stage, failure.reason)
    if built.trim_failure is not None:
        log.warning("the model is not trimmed to the input's bounding box: %s", built.trim_failure)

    return ConversionResult(
        name=field.name,
        program=program,
        built=built,
        sketches=sketches,
        dropped=dropped,
        config=config,
        field=field,
        timings=timings,
        field_grids=field_grids,
    )


def _write_json(path: Path, data: object) -> None:
    with atomic_open(path, "w", encoding="utf-8") as handle:
        json.dump(data, handle, indent=1)
        handle.write("\n")


def conversion_report(result: ConversionResult) -> dict[str, Any]:
    return {
        "name": result.name,
        "num_primitives": result.num_primitives,
        "valid": result.valid,
        "units": result.program["units"],
        "normalized": result.config.normalized,
        "curves": result.config.curves,
        "cylinders": [c["index"] for c in result.program["cylinders"]],
        "dropped": [entry.as_dict() for entry in result.dropped],
        "failures": [failure.as_dict() for failure in result.built.failures],
        "problems": result.built.problems if not result.valid else [],
        "trim": trim_report(result.program, result.built),
        "volume": result.built.volume() if result.valid else None,
        "config": asdict(result.config),
        "timings": {},
        "convert_stages": {key: round(value, 4) for key, value in result.timings.items()},
        "metrics": None,
    }


def _write_marching_cubes(
    result: ConversionResult, path: Path, units_factor: float, units_shift: np.ndarray
) -> dict[str, Any]:
    """mc.obj from the learned field: from the sketch grids when they reproduce the network's
    occupancy (checked on samples), else from the network itself at a coarser grid."""
    from secad.cad import exporters

    config = result.config
    assert result.field.occupancy is not None
    boxes = [
        (cylinder.quaternion, cylinder.center, cylinder.half_height, result.field_grids[index])
        for index, cylinder in enumerate(result.field.cylinders)
        if index in result.field_grids
    ]
    summary: dict[str, Any] = {"resolution": config.mc_resolution}
    values: np.ndarray | None = None
    if len(boxes) == len(result.field.cylinders):
        fast = exporters.sketch_grid_occupancy(boxes, config.eta, config.phi)
        values, deviation = exporters.checked_occupancy_grid(fast, result.field.occupancy, config.mc_resolution)
        summary.update(source="sketch grids", max_deviation=round(deviation, 5))
        if deviation > config.mc_max_deviation:
            log.warning("grid-based field deviates by %.3f from the network: mc.obj from the network", deviation)
            values = None
    if values is None:
        resolution = min(config.mc_resolution, config.mc_exact_resolution)
        values = exporters.occupancy_grid(result.field.occupancy, resolution)
        summary.update(source="network", resolution=resolution)
    mesh = exporters.marching_cubes_mesh(values, values.shape[0])
    if mesh is None:
        summary["skipped"] = "the field never crosses 0.5"
        return summary
    mesh.apply_scale(units_factor)
    mesh.apply_translation(units_shift)
    exporters.write_mesh(mesh, path)
    summary["faces"] = len(mesh.faces)
    return summary


def write_model_files(
    folder: Path, program: dict[str, Any], built: BuiltSolid, name: str, tolerance: float
) -> list[str]:
    """program.json, program.py and, for a valid solid, model.step, model.stl and model.glb (meshes to
    the chordal `tolerance`, in the program's units) in `folder`; the names written. Shared by
    `secad convert` and `secad edit`, so that both write one and the same set of files."""
    from secad.cad import exporters

    with atomic_open(folder / "program.json", "w", encoding="utf-8") as handle:
        handle.write(program_json(program))
    with atomic_open(folder / "program.py", "w", encoding="utf-8") as handle:
        handle.write(render_script(program, title=name))
    files = ["program.json", "program.py"]
    if built.valid:
        exporters.write_step(built.shape, folder / "model.step")
        exporters.write_stl(built.shape, folder / "model.stl", tolerance)
        exporters.write_glb(built.cylinder_shapes, folder / "model.glb", tolerance)
        files += ["model.step", "model.stl", "model.glb"]
    return files


def write_outputs(
    result: ConversionResult,
    out_dir: str | Path,
    *,
    report_extra: dict[str, Any] | None = None,
    before_commit: Callable[[Path, dict[str, Any]], None] | None = None,
) -> dict[str, Any]:
    """Write every output file into `out_dir` (replaced as a whole once complete) and return the report.

    The STEP, STL and GLB are written only for a valid solid; otherwise report.json says why.
    `before_commit(folder, report)` runs on the complete temporary folder before report.json is
    written and the folder renamed, so a caller can evaluate the files and add to the report.
    """
    from secad.cad import sketches

    report = conversion_report(result)
    if report_extra:
        report.update(report_extra)
    stages = report["convert_stages"]
    scale = float(result.field.scale)
    units_factor = 1.0 if result.config.normalized else scale
    units_shift = np.zeros(3) if result.config.normalized else np.asarray(result.field.center, dtype=np.float64)
    files: list[str] = []

    with atomic_directory(out_dir) as folder:
        started = time.perf_counter()
        tolerance = result.config.mesh_tolerance * units_factor
        files += write_model_files(folder, result.program, result.built, result.name, tolerance)
        stages["export"] = round(time.perf_counter() - started, 4)

        started = time.perf_counter()
        sketch_folder = folder / "sketches"
        sketch_folder.mkdir()
        program_cylinders = {c["index"]: c for c in result.program["cylinders"]}
        for index, sketch in sorted(result.sketches.items()):
            stem = f"cylinder_{index}"
            title = f"{result.name}: cylinder {index}, {len(sketch.loops)} loops (normalized units)"
            sketches.write_png(
                sketch_folder / f"{stem}.png", sketch.grid.values, sketch.grid.extent, sketch.loops, title
            )
            sketches.write_svg(sketch_folder / f"{stem}.svg", program_cylinders[index]["loops"])
            sketches.write_dxf(sketch_folder / f"{stem}.dxf", program_cylinders[index]["loops"])
            files += [f"sketches/{stem}.{suffix}" for suffix in ("png", "svg", "dxf")]
        stages["sketch_files"] = round(time.perf_counter() - started, 4)

        started = time.perf_counter()
        report["marching_cubes"] = None
        if result.config.mc_resolution > 0 and result.field.occupancy is not None:
            report["marching_cubes"] = _write_marching_cubes(result, folder / "mc.obj", units_factor, units_shift)
            if "faces" in report["marching_cubes"]:
                files.append("mc.obj")
        stages["marching_cubes"] = round(time.perf_counter() - started, 4)
        report["files"] = files
        if before_commit is not None:
            before_commit(folder, report)
        _write_json(folder / "report.json", report)
    return report
