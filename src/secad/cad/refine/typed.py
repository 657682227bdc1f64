"""Typed dimensions: the designer's grid read from the refined program, and its numbers snapped to it.

A designer types round numbers: lengths, positions, radii and depths on a grid of their unit system
(whole, half or tenth millimetres; sixteenths, thirty-seconds or sixty-fourths of an inch). The
input keeps them only to its own precision, and the refinement's fits (a circle through tessellated
vertices, a line through a section's vertices, a cap at its cap plane) keep them to their
tolerances. So the values of the refined program that a designer would have typed are collected in
the input's units: positions along each sketch axis that is a world axis (vertices, centres, caps)
relative to a datum, and diameters. The grid is the coarsest candidate step that explains almost as
many of them as any step does; each value within the snap tolerance of a multiple of it is moved
onto the multiple, and each sketch's origin moves onto the datum, so that program.json and program.py
write the designer's numbers.

Values are snapped one by one as a function of the value alone, so that equal values stay equal:
shared vertices stay shared, horizontal and vertical lines stay so, and sketches on one plane keep
their common walls. An arc is redrawn on its snapped circle where its snapped ends lie on it, and
through its snapped ends otherwise; relations that the snapped curves hold less well than the
unsnapped ones did are dropped. `typed_program` checks the snapped program as the refinement checks
every model (it must fit the occupancy samples as well, within `max_fit_loss`, and build a valid
solid) and keeps the unsnapped one otherwise.
"""

from __future__ import annotations

import copy
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from secad.cad.curves import arc_angles
from secad.cad.patterns import placed_patterns
from secad.cad.refine.config import TypedDimensionsConfig
from secad.cad.refine.occupancy import occupancy_iou, program_inside
from secad.cad.refine.relations import end_tangent, line_direction
from secad.cad.refine.typed_grid import (
    Grid,
    SketchAxis,
    collect_values,
    datum_options,
    estimate_grid,
    program_axes,
    world_frame,
)

if TYPE_CHECKING:
    from secad.cad.refine.config import RefineConfig

# ------------------------------------------------------------------------------------------ snapping


def position_key(value: float, axis: int) -> tuple[int, float]:
    """A world position as a key: positions equal to twelve digits are one."""
    return axis, float(f"{value:.12g}")


@dataclass
class _Snapper:
    """Snaps values (input units) to the grid within `tolerance` (input units), counting distinct
    values snapped and left."""

    grid: Grid
    tolerance: float
    # positions (world axis, value) that stay where they are, and those found to need it
    frozen: set[tuple[int, float]] = field(default_factory=set)
    to_freeze: set[tuple[int, float]] = field(default_factory=set)
    snapped: set[float] = field(default_factory=set)
    on_grid: set[float] = field(default_factory=set)
    left: set[float] = field(default_factory=set)

    def position(self, value: float, axis: int) -> float:
        if position_key(value, axis) in self.frozen:
            self.left.add(float(f"{value:.9g}"))
            return value
        relative = value - float(self.grid.datum[axis])
        return float(self.grid.datum[axis]) + self._snap(relative)

    def length(self, value: float) -> float:
        return self._snap(value)

    def _snap(self, value: float) -> float:
        step = self.grid.step
        multiple = step * round(value / step)
        key = float(f"{value:.9g}")
        if abs(value - multiple) <= self.tolerance:
            (self.snapped if value != multiple else self.on_grid).add(key)
            return float(multiple)
        self.left.add(key)
        return value


@dataclass
class _SketchMap:
    """A cylinder's sketch coordinates before and after snapping: along each in-plane axis that is a
    world axis, a point moves onto the grid (or keeps its world position) and is measured from the new
    origin; along the other axes it stays as it is."""

    axes: list[SketchAxis | None]
    origin: np.ndarray
    new_origin: np.ndarray
    center: np.ndarray
    scale: float
    snapper: _Snapper

    def point(self, values: Any, snap: bool = True) -> list[float]:
        moved = []
        for j, value in enumerate(values):
            axis = self.axes[j]
            if axis is None:
                moved.append(float(value))
                continue
            k = axis.world
            world = (self.origin[k] + axis.sign * float(value)) * self.scale + self.center[k]
            if snap:
                world = self.snapper.position(world, k)
            moved.append(float(axis.sign * ((world - self.center[k]) / self.scale - self.new_origin[k])))
        return moved

    def keys(self, values: Any) -> list[tuple[int, float]]:
        """The position keys of a point's coordinates along world axes."""
        found = []
        for j, value in enumerate(values):
            axis = self.axes[j]
            if axis is not None:
                world = (self.origin[axis.world] + axis.sign * float(value)) * self.scale + self.center[axis.world]
                found.append(position_key(world, axis.world))
        return found


def snap_program(
    program: dict[str, Any], grid: Grid, tolerance: float, config: TypedDimensionsConfig
) -> tuple[dict[str, Any], dict[str, int]]:
    """The normalized program with its typed values on the grid (`tolerance`: normalized) and each
    sketch's origin, along its world axes, on the grid's datum; and the count of distinct values
    moved onto the grid, already on it and left off it."""
    program = {**program, "cylinders": [world_frame(cylinder) for cylinder in program["cylinders"]]}
    # an arc whose snapped ends leave its snapped circle keeps its ends, and so does every point at
    # those positions: passes until no more positions need to stay (each pass adds some, or is the last)
    frozen: set[tuple[int, float]] = set()
    while True:
        snapper = _Snapper(grid, tolerance * float(program["normalization"]["scale"]), frozen=set(frozen))
        snapped = _snap_pass(program, snapper, config)
        if snapper.to_freeze <= frozen:
            break
        frozen |= snapper.to_freeze
    counts = {
        "snapped": len(snapper.snapped),
        "on_grid": len(snapper.on_grid - snapper.snapped),
        "left": len(snapper.left - snapper.snapped - snapper.on_grid),
    }
    return snapped, counts


def _snap_pass(program: dict[str, Any], snapper: _Snapper, config: TypedDimensionsConfig) -> dict[str, Any]:
    """One pass of `snap_program` with the snapper's frozen positions."""
    grid = snapper.grid
    center = np.asarray(program["normalization"]["center"], dtype=np.float64)
    scale = float(program["normalization"]["scale"])
    snapped = copy.deepcopy(program)
    for position, cylinder, axes in program_axes(program):
        target = snapped["cylinders"][position]
        origin = np.asarray(cylinder["origin"], dtype=np.float64)
        new_origin = origin.copy()
        half = float(cylinder["half_height"])
        normal = axes[2]
        if normal is not None:
            k = normal.world
            ends = []
            for w in (-half, half):
                world = (origin[k] + normal.sign * w) * scale + center[k]
                ends.append(normal.sign * ((snapper.position(world, k) - center[k]) / scale - origin[k]))
            low, high = sorted(ends)
            new_origin[k] = origin[k] + normal.sign * 0.5 * (low + high)
            target["half_height"] = float(0.5 * (high - low))
        # a loop with a B-spline keeps its sketch coordinates: its poles are no typed values
        splines = any(c["type"] == "bspline" for loop in cylinder["loops"] for c in loop["curves"])
        in_plane = [None, None] if splines else axes[:2]
        for axis in in_plane:
            if axis is not None:
                new_origin[axis.world] = (float(grid.datum[axis.world]) - center[axis.world]) / scale
        sketch = _SketchMap(in_plane, origin, new_origin, center, scale, snapper)
        for loop_position, loop in enumerate(cylinder["loops"]):
            curves = target["loops"][loop_position]["curves"]
            for curve_position, curve in enumerate(loop["curves"]):
                curves[curve_position] = _snapped_curve(curve, sketch, scale, config)
        target["origin"] = [float(v) for v in new_origin]
        if cylinder.get("relations"):
            target["relations"] = kept_relations(cylinder, target, config)
            if not target["relations"]:
                del target["relations"]
    return snapped


def _snapped_curve(curve: dict[str, Any], sketch: _SketchMap, scale: float, config: TypedDimensionsConfig) -> dict:
    """A curve with its points and radius on the grid."""
    point, snapper = sketch.point, sketch.snapper
    kind = curve["type"]
    moved = dict(curve)
    if kind == "line":
        moved["start"], moved["end"] = point(curve["start"]), point(curve["end"])
    elif kind == "circle":
        moved["center"] = point(curve["center"])
        moved["radius"] = float(snapper.length(2 * float(curve["radius"]) * scale) / (2 * scale))
    elif kind == "arc":
        arc_center, radius, _, _ = arc_angles(curve)
        start, end = np.array(point(curve["start"])), np.array(point(curve["end"]))
        new_center = np.array(point(arc_center))
        new_radius = snapper.length(2 * radius * scale) / (2 * scale)
        on_circle = max(abs(np.linalg.norm(p - new_center) - new_radius) for p in (start, end))
        mid = np.asarray(curve["mid"], dtype=np.float64)
        if on_circle <= config.arc_tolerance:
            direction = mid - arc_center
            new_mid = new_center + new_radius * direction / np.linalg.norm(direction)
        else:
            # the circle does not pass through the snapped ends (its centre or radius is on no grid):
            # the arc stays as it is, its ends too (a short arc's circle turns far when an end moves)
            snapper.to_freeze.update(sketch.keys(curve["start"]) + sketch.keys(curve["end"]))
            start, end = np.array(point(curve["start"], False)), np.array(point(curve["end"], False))
            new_mid = np.array(point(mid, False))
        moved["start"], moved["mid"], moved["end"] = start.tolist(), new_mid.tolist(), end.tolist()
    elif kind == "bspline":
        moved["control_points"] = [point(p, False) for p in curve["control_points"]]
    return moved


# ----------------------------------------------------------------------------------------- relations


def _curve(cylinder: dict[str, Any], member: list[int]) -> dict[str, Any]:
    return cylinder["loops"][member[0]]["curves"][member[1]]


def _circle_of(curve: dict[str, Any]) -> tuple[np.ndarray, float]:
    if curve["type"] == "circle":
        return np.asarray(curve["center"], dtype=np.float64), float(curve["radius"])
    center, radius, _, _ = arc_angles(curve)
    return center, radius


def relation_error(cylinder: dict[str, Any], relation: dict[str, Any]) -> float:
    """How far a cylinder's curves are from holding a relation: a length (normalized) for positions
    and sizes, an angle (degrees) for directions."""
    curves = [_curve(cylinder, member) for member in relation["curves"]]
    kind = relation["type"]
    if kind in ("horizontal", "vertical"):
        vector = np.subtract(curves[0]["end"], curves[0]["start"])
        return float(abs(vector[1] if kind == "horizontal" else vector[0]))
    if kind in ("parallel", "perpendicular"):
        cosine = abs(float(line_direction(curves[0]) @ line_direction(curves[1])))
        angle = float(np.degrees(np.arccos(min(1.0, cosine))))
        return angle if kind == "parallel" else abs(90.0 - angle)
    if kind == "equal_length":
        lengths = [float(np.linalg.norm(np.subtract(c["end"], c["start"]))) for c in curves]
        return abs(lengths[0] - lengths[1])
    if kind == "tangent":
        a, b = end_tangent(curves[0], True), end_tangent(curves[1], False)
        if a is None or b is None:
            return 0.0
        return float(np.degrees(np.arccos(np.clip(float(a @ b), -1.0, 1.0))))
    circles = [_circle_of(c) for c in curves]
    if kind == "equal_radius":
        radii = [r for _, r in circles]
        return max(radii) - min(radii)
    centres = np.array([c for c, _ in circles])
    return float(np.linalg.norm(centres - centres[0], axis=1).max())


def kept_relations(before: dict[str, Any], after: dict[str, Any], config: TypedDimensionsConfig) -> list[dict]:
    """The relations of a cylinder that its snapped curves hold within `relation_tolerance` or as well
    as the unsnapped curves did."""
    kept = []
    for relation in before.get("relations", []):
        error = relation_error(after, relation)
        if error <= max(config.relation_tolerance, relation_error(before, relation)):
            kept.append(relation)
    return kept


# ------------------------------------------------------------------------------------------- the step


def typed_program(
    program: dict[str, Any],
    solid: Any,
    points: np.ndarray,
    inside: np.ndarray,
    bounds: np.ndarray,
    snap_distance: float,
    resolution: float,
    config: TypedDimensionsConfig,
    build: Callable[[dict[str, Any]], tuple[Any, list[str]]],
    ambiguous: np.ndarray | None = None,
) -> tuple[dict[str, Any], Any, dict[str, Any]]:
    """The refined program with the designer's numbers where they fit, its solid, and report.json's
    "typed_dimensions". `points`, `inside`: the refinement's occupancy samples and the input's inside
    test at them; `bounds`: the input's bounding box (normalized); `snap_distance`: the refinement's
    snap tolerance; `resolution`: the input's (0 for an exact mesh); `build`: the refinement's build
    and check of a program (the solid and what is wrong with it); `ambiguous`: the samples within the
    input's faceting of its surface, which any program holds as well as another."""
    if not config.enabled:
        return program, solid, {"applied": False, "reason": "disabled"}
    positions, diameters = collect_values(program)
    scale = float(program["normalization"]["scale"])
    tolerance = max(config.estimate_tolerance, config.resolution_share * resolution) * scale
    snap_tolerance = config.snap_share * snap_distance
    datums = datum_options(bounds, program, config)
    grid = estimate_grid(positions, diameters, datums, tolerance, config, snap_tolerance * scale)
    report: dict[str, Any] = {"values": int(sum(len(p) for p in positions) + len(diameters))}
    snapped = program
    if grid is not None:
        report = {
            "unit": grid.unit,
            "step": grid.label,
            "step_input_units": grid.step,
            "datum": {axis: name for axis, name in zip("xyz", grid.datum_names, strict=True)},
            "explained": grid.explained,
            "values": grid.values,
        }
        snapped, counts = snap_program(program, grid, snap_tolerance, config)
        report.update(counts)
    snapped, report["patterns"] = _with_patterns(snapped, grid, snap_tolerance, config)
    if grid is None and not report["patterns"]:
        return program, solid, {**report, "applied": False, "reason": "no grid explains the values, no pattern"}

    def fit_of(candidate: dict[str, Any]) -> float:
        held = program_inside(candidate, points)
        # a sample within the input's faceting of its surface counts as held as the input holds it
        return occupancy_iou(held, np.where(ambiguous, held, inside) if ambiguous is not None else inside)

    fit, fit_snapped = fit_of(program), fit_of(snapped)
    report["fit"] = {"unsnapped": round(fit, 6), "snapped": round(fit_snapped, 6)}
    if fit_snapped < fit - config.max_fit_loss:
        return program, solid, {**report, "applied": False, "reason": "the snapped program fits the input worse"}
    built, problems = build(snapped)
    if problems or not built.valid:
        return program, solid, {**report, "applied": False, "reason": f"the snapped solid is not valid: {problems[:1]}"}
    return snapped, built, {**report, "applied": True}


def _with_patterns(
    program: dict[str, Any], grid: Grid | None, tolerance: float, config: TypedDimensionsConfig
) -> tuple[dict[str, Any], int]:
    """The program with each sketch's patterns of equal circles placed exactly (within `tolerance`,
    normalized), their radii and spacings on the grid where they are within the tolerance of it; and
    how many patterns were placed. Relations the placed circles hold less well are dropped."""
    scale = float(program["normalization"]["scale"])

    def simplest(length: float) -> float:
        if grid is None:
            return length
        multiple = grid.step * round(length * scale / grid.step)
        return multiple / scale if abs(length * scale - multiple) <= tolerance * scale else length

    cylinders, count = [], 0
    for cylinder in program["cylinders"]:
        placed, found = placed_patterns(cylinder, tolerance, simplest)
        if found and cylinder.get("relations"):
            placed["relations"] = kept_relations(cylinder, placed, config)
            if not placed["relations"]:
                del placed["relations"]
        cylinders.append(placed)
        count += found
    return ({**program, "cylinders": cylinders} if count else program), count


def refined_typed(
    program: dict[str, Any] | None,
    solid: Any,
    samples: Any,
    surface: Any,
    config: RefineConfig,
    build: Callable[[dict[str, Any]], tuple[Any, list[str]]],
    measured_sagitta: float,
) -> tuple[dict[str, Any] | None, Any, dict[str, Any]]:
    """`typed_program` for the refinement's built program (None: nothing was built), with its
    occupancy samples (`.points`, `.inside`, `.depth`), the input surface (`.bounds`,
    `.resolution`), its settings and the sagitta measured on the input's facets
    (`Surface.tessellation`)."""
    if program is None:
        return program, solid, {"applied": False, "reason": "no refined program"}
    # Samples nearer the input's surface than its faceting do not judge a snap: a coarse cylinder's
    # facets lie up to the sagitta inside the cylinder, so the designer's radius holds samples there
    # that the input does not.
    ambiguous = None
    band = config.sagitta_margin * measured_sagitta
    if band > 0:
        depth = samples.depth.copy()
        unknown = ~np.isfinite(depth)  # the uniform samples
        depth[unknown] = surface.distances(samples.points[unknown])
        ambiguous = depth <= band
    return typed_program(
        program,
        solid,
        samples.points,
        samples.inside,
        np.asarray(surface.bounds, dtype=np.float64),
        config.snap_distance,
        float(surface.resolution),
        config.typed,
        build,
        ambiguous,
    )
