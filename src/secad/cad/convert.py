"""From a learned ShapeField to a CAD model (paper section 4.3).

`convert_field`: per cylinder, sample the sketch SDF, extract the nested contours, fit curves; drop
flat, empty and duplicated cylinders; build the B-rep union through the program dict (so program.json,
program.py and model.step describe one and the same solid). `secad.cad.outputs` writes the result.
"""

from __future__ import annotations

import logging
import os
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from secad.cad import contours, fitting, postprocess
from secad.cad.convert_config import ConvertConfig
from secad.cad.curves import Curve, sample_loop
from secad.cad.outputs import SketchImage, write_model_folder
from secad.cad.program import count_primitives, program_from_arrays
from secad.cad.solid import BuiltSolid, build_solid, trim_report
from secad.shape_field import ShapeField, SketchSDF, quaternion_to_matrix

log = logging.getLogger(__name__)

@dataclass
class SketchResult:
    """One cylinder's sketch: its sampled SDF and loops with curves, in normalized units."""

    index: int
    grid: contours.SketchGrid
    loops: list[dict[str, Any]]  # {"depth", "parent", "curves"}


@dataclass
class ConversionResult:
    """A converted shape: its program (in the output's units), the solid built from it, each kept
    cylinder's sketch, what post-processing dropped and why, and the time each step took."""

    name: str
    program: dict[str, Any]  # the cylinders that built, in the output's units
    built: BuiltSolid | None  # None until built (`build_conversion`)
    sketches: dict[int, SketchResult]  # by cylinder index, the cylinders in the program
    dropped: list[postprocess.Dropped]
    config: ConvertConfig
    field: ShapeField
    timings: dict[str, float] = field(default_factory=dict)
    # every cylinder's sampled sketch (flat and dropped ones too: the learned field holds them all)
    field_grids: dict[int, contours.SketchGrid] = field(default_factory=dict)
    # each kept cylinder's pixel contours, which a failed B-rep is refitted from
    contour_loops: dict[int, list[contours.Loop]] = field(default_factory=dict)

    @property
    def num_primitives(self) -> int:
        """#P of the program: its extruded loops."""
        return count_primitives(self.program)

    @property
    def valid(self) -> bool:
        """Whether the solid is valid (closed, BRepCheck passes, meshable)."""
        return self.built is not None and self.built.valid


def fit_loop(points: np.ndarray, pixel: float, config: ConvertConfig) -> list[Curve]:
    """Curves of one loop in the chosen mode; a polygon when no fit converges or the fit crosses itself."""
    try:
        if config.curves == "bspline":
            fitted = [fitting.fit_periodic_bspline(points, config.bspline_smoothing * pixel)]
        else:
            fitted = fitting.fit_lines_arcs(points, pixel, fitting.LinesArcsConfig(tolerance=config.fit_tolerance))
    except (ValueError, np.linalg.LinAlgError) as error:
        log.warning("curve fit failed (%s); using a polygon", error)
        return fitting.polygon_curves(points, max(config.fit_tolerance, pixel))
    if not fitted:  # every piece shrank to a point (a loop a few pixels across)
        return fitting.polygon_curves(points, max(config.fit_tolerance, pixel))
    # Fitted to the two sides of a thin part, curves can cross where the contour does not; BRepCheck
    # rejects that wire, or ShapeFix repairs it into faces that no mesher fills, so such a loop is a
    # polygon from the start.
    if contours.crosses_itself(sample_loop(fitted, 16)) and not contours.crosses_itself(points):
        log.info("fitted curves cross themselves; using a polygon")
        return fitting.polygon_curves(points, max(config.fit_tolerance, pixel))
    return fitted


def sketch_grid(
    sketch_sdf: SketchSDF, quaternion: np.ndarray, center: np.ndarray, config: ConvertConfig
) -> contours.SketchGrid:
    """A cylinder's sketch SDF sampled as the conversion samples it: over the square that the unit
    cube projects to on its sketch plane, `config.grid` pixels a side (coarse first by
    `config.grid_coarse_step`)."""
    origin, side = contours.projected_square(quaternion, center)
    pixel = side / config.grid
    # two pixels of margin so that a sketch filling the projection still closes inside the grid
    origin, side = origin - 2 * pixel, side + 4 * pixel
    step, factor = config.grid_coarse_step, config.grid_slope_factor
    return contours.sample_sketch(sketch_sdf, origin, side, config.grid, coarse_step=step, slope_factor=factor)


def convert_field(field: ShapeField, config: ConvertConfig | None = None, *, build: bool = True) -> ConversionResult:
    """Turn a learned shape into a B-rep model and its program (never raises for bad geometry:
    cylinders that fail are left out and reported in `built.failures`). Without `build`, only the
    program: its solid is `build_conversion`'s (a caller that replaces the program saves the build)."""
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
        grid = sketch_grid(cylinder.sketch_sdf, cylinder.quaternion, cylinder.center, config)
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

    result = ConversionResult(
        name=field.name,
        program=_program_of(field, sketches, config),
        built=None,
        sketches=sketches,
        dropped=dropped,
        config=config,
        field=field,
        timings=timings,
        field_grids=field_grids,
        contour_loops=contour_loops,
    )
    return build_conversion(result) if build else result


def _program_of(field: ShapeField, sketches: dict[int, SketchResult], config: ConvertConfig) -> dict[str, Any]:
    """The program of the kept sketches, trimmed to the input's box grown by the margin."""
    trim = None
    if config.trim and field.bounds is not None:
        trim = np.asarray(field.bounds, dtype=np.float64) + np.array([[-1.0], [1.0]]) * config.trim_margin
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


def build_conversion(result: ConversionResult) -> ConversionResult:
    """The conversion's solid (`convert_field` builds it unless told not to): the program built, its
    cylinders refitted as polygons where the B-rep fails, and those that still fail left out."""
    started = time.perf_counter()
    config, sketches, contour_loops = result.config, dict(result.sketches), result.contour_loops
    program = _program_of(result.field, sketches, config)
    built = build_solid(program)
    # Fitted lines and arcs can make a wire that OpenCascade cannot face or that BRepCheck rejects (a
    # tiny self-intersection where two fits meet); the contour's polygon within the fit tolerance is
    # then tried before the cylinder is given up.
    # A cylinder whose faces the mesher cannot fill (ShapeFix can leave such a face where fitted curves
    # cross) makes the whole solid fail its STL, so it is refitted too.
    # A cylinder valid only after ShapeFix is refitted as well: program.py and the FreeCAD document draw
    # the loops as they are, and could not rebuild it.
    failed_checks = {f.index for f in built.failures if f.stage in ("build", "check")}
    refit = sorted((failed_checks | set(built.unmeshable) | set(built.repaired)) & set(sketches))
    if refit:
        for index in refit:
            tolerance = max(config.fit_tolerance, sketches[index].grid.pixel)
            loops = [dict(loop) for loop in sketches[index].loops]
            for fitted, loop in zip(loops, contour_loops[index], strict=True):
                fitted["curves"] = fitting.polygon_curves(loop.points, tolerance)
            sketches[index] = SketchResult(index=index, grid=sketches[index].grid, loops=loops)
        log.info("cylinders %s: curves refitted as polygons after the B-rep failed", refit)
        program = _program_of(result.field, sketches, config)
        built = build_solid(program)
    failed = {failure.index for failure in built.failures}
    if failed:
        program = {**program, "cylinders": [c for c in program["cylinders"] if c["index"] not in failed]}
        for index in failed:
            sketches.pop(index, None)
    timings = {**result.timings, "brep": time.perf_counter() - started}
    for failure in built.failures:
        log.warning("cylinder %d left out (%s): %s", failure.index, failure.stage, failure.reason)
    if built.trim_failure is not None:
        log.warning("the model is not trimmed to the input's bounding box: %s", built.trim_failure)
    return replace(result, program=program, built=built, sketches=sketches, timings=timings)


def conversion_report(result: ConversionResult) -> dict[str, Any]:
    """What report.json says of a conversion: the model's validity and #P, what was dropped or failed
    and why, the trim, the volume, the config and each step's seconds."""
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


def sketch_images(result: ConversionResult) -> dict[int, SketchImage]:
    """Each kept cylinder's learned sketch SDF under its fitted curves (normalized units), for the
    sketch PNGs."""
    return {
        index: SketchImage(sketch.grid.values, sketch.grid.extent, sketch.loops)
        for index, sketch in result.sketches.items()
    }


def write_outputs(
    result: ConversionResult,
    out_dir: str | os.PathLike[str],
    *,
    report_extra: dict[str, Any] | None = None,
    before_commit: Callable[[Path, dict[str, Any]], None] | None = None,
) -> dict[str, Any]:
    """The model folder of a conversion (secad.cad.outputs.write_model_folder), its sketch PNGs over
    the learned SDFs; returns the report. `before_commit` as in write_model_folder."""
    report = {**conversion_report(result), **(report_extra or {})}
    return write_model_folder(
        out_dir,
        result.program,
        result.built,
        report,
        name=result.name,
        mesh_tolerance=result.config.mesh_tolerance,
        freecad=result.config.freecad,
        images=sketch_images(result),
        before_commit=before_commit,
    )
