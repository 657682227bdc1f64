"""Patterns among a sketch's circles: equal holes (or bosses) on a circle at equal angles, or on a
rectangular grid along the sketch's axes, which a designer draws once and repeats (build123d's
`PolarLocations` and `GridLocations`) rather than one by one.

Centres and radii are sketch coordinates; two numbers are equal within `tolerance`. The refinement
(`placed_patterns`, through secad.cad.refine.typed) finds patterns within its snap tolerance and moves
the circles exactly onto them; the writer of program.py finds them within the rounding of the numbers
it writes, so that a pattern places every circle where the program has it to within that rounding.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np


@dataclass(frozen=True)
class PolarPattern:
    """`count` circles at equal angles on a circle of `radius` about `center`, the first at `start_degrees`."""

    center: tuple[float, float]
    radius: float
    count: int
    start_degrees: float


@dataclass(frozen=True)
class GridPattern:
    """A grid of `columns` x `rows` circles centred on `center`, `x_spacing` and `y_spacing` apart along
    the sketch's axes (build123d's GridLocations order: columns along x)."""

    center: tuple[float, float]
    x_spacing: float
    y_spacing: float
    columns: int
    rows: int


Pattern = PolarPattern | GridPattern


def polar_pattern(centers: np.ndarray, tolerance: float) -> PolarPattern | None:
    """The polar pattern of three or more centres (N, 2), or None: they lie on one circle about their
    mean at equal steps of 360 / N degrees."""
    count = len(centers)
    if count < 3:
        return None
    middle = centers.mean(axis=0)
    offsets = centers - middle
    radii = np.linalg.norm(offsets, axis=1)
    radius = float(radii.mean())
    if radius <= tolerance or np.abs(radii - radius).max() > tolerance:
        return None
    angles = np.sort(np.arctan2(offsets[:, 1], offsets[:, 0]))
    steps = np.diff(np.concatenate([angles, angles[:1] + 2 * math.pi]))
    # a step off by d radians moves a centre by radius x d
    if np.abs(steps - 2 * math.pi / count).max() * radius > tolerance:
        return None
    # any centre can be the first: the start is the least angle of one, written as the shortest
    # number that moves the centres by at most half the tolerance
    start = float(np.degrees(angles[0])) % (360.0 / count)
    start = short_angle(start, 0.5 * tolerance / radius) % (360.0 / count)
    return PolarPattern((float(middle[0]), float(middle[1])), radius, count, start)


def short_angle(degrees: float, radians: float) -> float:
    """`degrees` with the fewest decimals (up to 9) that stays within `radians` of it."""
    for decimals in range(10):
        shortened = round(degrees, decimals)
        if math.radians(abs(shortened - degrees)) <= radians:
            return shortened
    return degrees


def _lattice(values: np.ndarray, tolerance: float) -> tuple[np.ndarray, float] | None:
    """The distinct values (within `tolerance`) when they are equally spaced, with their spacing."""
    distinct: list[float] = []
    for value in np.sort(values):
        if not distinct or value - distinct[-1] > tolerance:
            distinct.append(float(value))
    levels = np.asarray(distinct)
    if len(levels) == 1:
        return levels, 0.0
    steps = np.diff(levels)
    spacing = float(steps.mean())
    if np.abs(steps - spacing).max() > tolerance:
        return None
    return levels, spacing


def grid_pattern(centers: np.ndarray, tolerance: float) -> GridPattern | None:
    """The grid pattern of four or more centres (N, 2), or None: every crossing of their equally spaced
    x and y values holds one of them, and there are at least two of each."""
    if len(centers) < 4:
        return None
    xs, ys = _lattice(centers[:, 0], tolerance), _lattice(centers[:, 1], tolerance)
    if xs is None or ys is None:
        return None
    (x_levels, x_spacing), (y_levels, y_spacing) = xs, ys
    columns, rows = len(x_levels), len(y_levels)
    if columns < 2 or rows < 2 or columns * rows != len(centers):
        return None
    crossings = np.array([(x, y) for y in y_levels for x in x_levels])
    nearest = np.abs(crossings[:, None, :] - centers[None, :, :]).max(axis=2).min(axis=1)
    if nearest.max() > tolerance:
        return None
    middle = (float(x_levels.mean()), float(y_levels.mean()))
    return GridPattern(middle, x_spacing, y_spacing, columns, rows)


def circle_pattern(centers: Sequence[Sequence[float]], tolerance: float) -> Pattern | None:
    """A grid or polar pattern of equal circles' centres, the grid first (four holes on a square are
    both, and a designer draws them as a grid)."""
    points = np.asarray(centers, dtype=np.float64).reshape(-1, 2)
    return grid_pattern(points, tolerance) or polar_pattern(points, tolerance)


def pattern_groups(
    circles: Sequence[tuple[int, Sequence[float], float, object]], tolerance: float
) -> list[tuple[list[int], Pattern]]:
    """Patterns among circles given as (loop position, centre, radius, key): circles of one key (what
    they do: add or cut, from which face) and one radius (within `tolerance`) that form a pattern, as
    (their loop positions, the pattern)."""
    groups: dict[tuple[object, float], list[tuple[int, Sequence[float]]]] = {}
    for position, center, radius, key in circles:
        for (other_key, other_radius), members in groups.items():
            if other_key == key and abs(other_radius - radius) <= tolerance:
                members.append((position, center))
                break
        else:
            groups[(key, radius)] = [(position, center)]
    found = []
    for members in groups.values():
        pattern = circle_pattern([center for _, center in members], tolerance)
        if pattern is not None:
            found.append(([position for position, _ in members], pattern))
    return found


def pattern_positions(pattern: Pattern) -> np.ndarray:
    """(N, 2) the centres a pattern places, in build123d's order (PolarLocations counter-clockwise from
    the start angle; GridLocations column by column)."""
    cx, cy = pattern.center
    if isinstance(pattern, PolarPattern):
        angles = np.radians(pattern.start_degrees) + 2 * math.pi * np.arange(pattern.count) / pattern.count
        return np.stack([cx + pattern.radius * np.cos(angles), cy + pattern.radius * np.sin(angles)], axis=1)
    xs = cx + pattern.x_spacing * (np.arange(pattern.columns) - (pattern.columns - 1) / 2)
    ys = cy + pattern.y_spacing * (np.arange(pattern.rows) - (pattern.rows - 1) / 2)
    return np.array([(x, y) for x in xs for y in ys])


def circle_loops(loops: Sequence[dict[str, Any]]) -> list[tuple[int, Sequence[float], float, object]]:
    """The loops of a sketch that are one circle, as `pattern_groups` takes them: (loop position,
    centre, radius, what the loop does: its depth and parent)."""
    return [
        (position, loop["curves"][0]["center"], float(loop["curves"][0]["radius"]), (loop["depth"], loop.get("parent")))
        for position, loop in enumerate(loops)
        if len(loop["curves"]) == 1 and loop["curves"][0]["type"] == "circle"
    ]


def placed_patterns(
    cylinder: dict[str, Any], tolerance: float, simplest: Callable[[float], float] = float
) -> tuple[dict[str, Any], int]:
    """The cylinder with the circles of each pattern among its loops moved exactly onto the pattern,
    and how many patterns there were. A grid's spacings are `simplest` of theirs, a pattern's radius
    and its circles' common radius half `simplest` of the diameter (a designer's number within the
    tolerance, or the value itself); a polar pattern's centre is that of a circle of the sketch that
    is concentric with it within the tolerance (the bore of a flange), or the mean of its circles'."""
    loops = cylinder["loops"]
    circles = circle_loops(loops)
    groups = pattern_groups(circles, tolerance)
    if not groups:
        return cylinder, 0
    placed = copy.deepcopy(cylinder)
    for members, pattern in groups:
        radius = 0.5 * simplest(2.0 * float(np.mean([loops[m]["curves"][0]["radius"] for m in members])))
        if isinstance(pattern, PolarPattern):
            others = [c for p, c, _, _ in circles if p not in members]
            near = [c for c in others if math.dist(c, pattern.center) <= tolerance]
            center = (float(near[0][0]), float(near[0][1])) if near else pattern.center
            radius_of_circle = 0.5 * simplest(2.0 * pattern.radius)
            start = short_angle(pattern.start_degrees, 0.5 * tolerance / radius_of_circle)
            pattern = PolarPattern(center, radius_of_circle, pattern.count, start)
        else:
            pattern = GridPattern(
                pattern.center, simplest(pattern.x_spacing), simplest(pattern.y_spacing), pattern.columns, pattern.rows
            )
        positions = pattern_positions(pattern)
        for member in members:
            curve = placed["loops"][member]["curves"][0]
            nearest = int(np.argmin(np.linalg.norm(positions - np.asarray(curve["center"]), axis=1)))
            curve["center"] = [float(v) for v in positions[nearest]]
            curve["radius"] = radius
    return placed, len(groups)
