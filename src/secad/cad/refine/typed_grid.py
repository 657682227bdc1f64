"""The designer's grid, read from a refined program: the values a designer types (positions along
the world axes, measured from a datum, and diameters) in the input's units, and the coarsest step of
a unit system that explains most of them beyond chance. `secad.cad.refine.typed` snaps the program
to it.

A sketch whose normal is a world axis is first turned about its normal onto the world's axes
(`world_frame`), so that its coordinates are world coordinates that a designer could have typed.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from secad.cad.curves import arc_angles
from secad.cad.refine.axes import matrix_to_quaternion
from secad.cad.refine.config import TypedDimensionsConfig


@dataclass
class Grid:
    """A designer's grid: the step (input units), the unit and step it was read as, and per world axis
    the datum positions are measured from (input units) and what it is."""

    step: float
    unit: str
    label: str
    datum: np.ndarray
    datum_names: list[str]
    explained: float
    values: int


@dataclass
class SketchAxis:
    """A sketch axis (a row of the cylinder's rotation) that is a world axis: which one and its sign."""

    world: int
    sign: float


def world_axis(row: np.ndarray) -> SketchAxis | None:
    """The world axis a unit vector is (exactly, up to float noise), or None."""
    k = int(np.argmax(np.abs(row)))
    if abs(abs(float(row[k])) - 1.0) > 1e-12:
        return None
    return SketchAxis(k, 1.0 if row[k] > 0 else -1.0)


def candidate_steps(config: TypedDimensionsConfig) -> list[tuple[float, str, str]]:
    """(step in input units, unit, label) for every unit and designer step, one per distinct step."""
    found: dict[float, tuple[float, str, str, float]] = {}
    for unit, millimetre in config.units:
        steps = [(s, f"{s:g} mm", s) for s in config.metric_steps]
        steps += [(s * 25.4, f"1/{round(1 / s)} inch" if s < 1 else f"{s:g} inch", s * 25.4) for s in config.inch_steps]
        for millimetres, label, real in steps:
            step = float(np.float64(millimetres * millimetre))
            key = float(f"{step:.12g}")
            closeness = abs(np.log(real / config.typical_step_mm))
            if key not in found or closeness < found[key][3]:
                found[key] = (step, unit, label, closeness)
    return sorted(((s, u, lab) for s, u, lab, _ in found.values()), key=lambda item: -item[0])


def grid_residual(values: np.ndarray, step: float) -> np.ndarray:
    return np.abs(values - step * np.round(values / step))


def distinct(values: np.ndarray, tolerance: float) -> np.ndarray:
    """The values with those within `tolerance` of the one before (sorted) merged."""
    values = np.sort(np.asarray(values, dtype=np.float64))
    if len(values) == 0:
        return values
    keep = np.concatenate([[True], np.diff(values) > tolerance])
    return values[keep]


def estimate_grid(
    positions: list[np.ndarray],
    diameters: np.ndarray,
    datums: list[list[tuple[str, float]]],
    tolerance: float,
    config: TypedDimensionsConfig,
    snap_tolerance: float = 0.0,
) -> Grid | None:
    """The designer's grid from the typed values (input units): per world axis the positions along it
    (world coordinates) with that axis's candidate datums (name, coordinate), and the diameters. For
    each candidate step, each axis takes the datum that puts most of its positions on the grid; the
    share explained is corrected for what chance explains (a value within `tolerance` of a multiple
    of a step s by chance: 2 tolerance / s). The grid is the coarsest step that explains at least
    `coarse_share` as many as the best step, and at least `min_explained` values and `min_share` of
    them; None where there are fewer than `min_values` values or no step explains enough. A step that a value placed at
    random lies within `tolerance` or `snap_tolerance` of with more than `max_chance` is no candidate."""
    diameters = distinct(diameters, tolerance)
    count = sum(len(distinct(p, tolerance)) for p in positions) + len(diameters)
    if count < config.min_values:
        return None
    results = []
    for step, unit, label in candidate_steps(config):
        chance = min(1.0, 2 * tolerance / step)
        if 2 * max(tolerance, snap_tolerance) / step > config.max_chance:
            continue
        explained = int(np.count_nonzero(grid_residual(diameters, step) <= tolerance))
        chosen: list[tuple[str, float]] = []
        for values, options in zip(positions, datums, strict=True):
            best: tuple[int, str, float] | None = None
            for name, coordinate in options:
                shifted = distinct(values - coordinate, tolerance)
                hits = int(np.count_nonzero(grid_residual(shifted, step) <= tolerance))
                if best is None or hits > best[0]:
                    best = (hits, name, coordinate)
            assert best is not None
            explained += best[0]
            chosen.append((best[1], best[2]))
        excess = explained - chance * count
        results.append((step, unit, label, excess, chosen))
    if not results:
        return None
    best = max(r[3] for r in results)
    for step, unit, label, excess, chosen in results:  # coarsest first
        enough = excess >= config.min_explained and excess >= config.min_share * count
        if enough and excess >= config.coarse_share * best:
            datum = np.array([c for _, c in chosen])
            return Grid(step, unit, label, datum, [n for n, _ in chosen], round(excess / count, 4), count)
    return None


# ------------------------------------------------------------------------------ the program's values


def program_axes(program: dict[str, Any]) -> list[tuple[int, dict[str, Any], list[SketchAxis | None]]]:
    """Per cylinder (position, cylinder, its three rows as world axes or None)."""
    found = []
    for position, cylinder in enumerate(program["cylinders"]):
        rotation = np.asarray(cylinder["rotation"], dtype=np.float64)
        found.append((position, cylinder, [world_axis(row) for row in rotation]))
    return found


def typed_points(curve: dict[str, Any]) -> list[str]:
    """The keys of a curve's points that a designer places (not an arc's mid point, which follows)."""
    return {"line": ["start", "end"], "arc": ["start", "end"], "circle": ["center"]}.get(curve["type"], [])


def collect_values(program: dict[str, Any]) -> tuple[list[np.ndarray], np.ndarray]:
    """The typed values of a normalized program in input units: per world axis the world coordinates
    of the vertices, centres and caps along it, and the diameters of circles and arcs."""
    center = np.asarray(program["normalization"]["center"], dtype=np.float64)
    scale = float(program["normalization"]["scale"])
    positions: list[list[float]] = [[], [], []]
    diameters: list[float] = []
    framed = {"cylinders": [world_frame(cylinder) for cylinder in program["cylinders"]]}
    for _, cylinder, axes in program_axes(framed):
        origin = np.asarray(cylinder["origin"], dtype=np.float64)
        half = float(cylinder["half_height"])
        normal = axes[2]
        if normal is not None:
            k = normal.world
            for w in (-half, half):
                positions[k].append((origin[k] + normal.sign * w) * scale + center[k])
        splines = any(c["type"] == "bspline" for loop in cylinder["loops"] for c in loop["curves"])
        for loop in cylinder["loops"]:
            for curve in loop["curves"]:
                points = [np.asarray(curve[key], dtype=np.float64) for key in typed_points(curve)]
                if curve["type"] == "circle":
                    diameters.append(2 * float(curve["radius"]) * scale)
                elif curve["type"] == "arc":
                    arc_center, radius, _, _ = arc_angles(curve)
                    diameters.append(2 * radius * scale)
                    points.append(arc_center)
                if splines:
                    continue
                for point in points:
                    for j in (0, 1):
                        axis = axes[j]
                        if axis is not None:
                            k = axis.world
                            positions[k].append((origin[k] + axis.sign * point[j]) * scale + center[k])
    return [np.asarray(p, dtype=np.float64) for p in positions], np.asarray(diameters, dtype=np.float64)


def datum_options(
    bounds: np.ndarray, program: dict[str, Any], config: TypedDimensionsConfig
) -> list[list[tuple[str, float]]]:
    """Per world axis the datums of `config.datums` (name, coordinate in input units). `bounds`: the
    input's bounding box, normalized."""
    center = np.asarray(program["normalization"]["center"], dtype=np.float64)
    scale = float(program["normalization"]["scale"])
    lower, upper = (np.asarray(b, dtype=np.float64) * scale + center for b in bounds)
    coordinates = {
        "world origin": np.zeros(3),
        "lower end": lower,
        "middle": 0.5 * (lower + upper),
    }
    return [[(name, float(coordinates[name][k])) for name in config.datums] for k in range(3)]


def world_frame(cylinder: dict[str, Any]) -> dict[str, Any]:
    """The cylinder with its sketch turned about its normal onto the designer's axes where its normal
    is a world axis: x along the first world axis in the sketch plane, y = normal x x (as build123d's
    Plane.XY, Plane.YZ and Plane.ZX are), so that its coordinates are world coordinates. The solid is
    the same. A quarter turn swaps horizontal and vertical relations; a sketch with either keeps its
    frame where the turn is no quarter turn (the frame of a hole's axis is free to turn)."""
    rotation = np.asarray(cylinder["rotation"], dtype=np.float64)
    normal = world_axis(rotation[2])
    if normal is None:
        return cylinder
    x_axis = np.eye(3)[min(k for k in range(3) if k != normal.world)]
    frame = np.array([x_axis, np.cross(rotation[2], x_axis), rotation[2]])
    frame[np.abs(frame) < 1e-12] = 0.0
    turn = frame[:2] @ rotation[:2].T  # old sketch coordinates to new
    if np.array_equal(frame, rotation):
        return cylinder
    quarter = bool(np.all(np.isin(np.abs(np.round(turn, 12)), (0.0, 1.0))))
    if quarter:
        turn = np.round(turn, 12)
    relations = [dict(relation) for relation in cylinder.get("relations", [])]
    if any(relation["type"] in ("horizontal", "vertical") for relation in relations):
        if not quarter:
            return cylinder
        if turn[0, 0] == 0.0:
            swap = {"horizontal": "vertical", "vertical": "horizontal"}
            for relation in relations:
                relation["type"] = swap.get(relation["type"], relation["type"])

    def turned(values: Any) -> list[float]:
        return [float(v) + 0.0 for v in turn @ np.asarray(values, dtype=np.float64)]

    loops = []
    for loop in cylinder["loops"]:
        curves = []
        for curve in loop["curves"]:
            moved = dict(curve)
            for key in ("start", "mid", "end", "center"):
                if key in curve:
                    moved[key] = turned(curve[key])
            if "control_points" in curve:
                moved["control_points"] = [turned(point) for point in curve["control_points"]]
            curves.append(moved)
        loops.append({**loop, "curves": curves})
    entry = {
        **cylinder,
        "rotation": frame.tolist(),
        "quaternion": [float(v) for v in matrix_to_quaternion(frame)],
        "loops": loops,
    }
    if relations:
        entry["relations"] = relations
    return entry
