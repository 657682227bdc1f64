"""Circles shared exactly by the arcs and circles of sketches on one plane direction.

An arc is written as three points, so two arcs of one circle (the outline of a pipe in two stacked
extrusions, or a circle drawn as two arcs) come back as circles that differ by the rounding of those
points; for a short arc the circle through three rounded points moves by many times the rounding.
Coaxial cylinders that nearly coincide leave sliver faces in OpenCascade's booleans, which its
mesher cannot fill. So the circles of one direction that agree within a tolerance are made one (a
full circle's, else the longest arc's), and each arc's ends are put on it: along the line that
meets it there (the line keeps its direction), radially where it meets an arc of the same circle, at
the crossing where it meets another circle.
"""

from __future__ import annotations

import copy
from typing import Any

import numpy as np

from secad.cad.curves import arc_angles

Curve = dict[str, Any]


def sketch_frame(cylinder: dict[str, Any]) -> tuple[np.ndarray, np.ndarray]:
    """A cylinder's sketch origin and its axes as rows (x, y, the extrusion axis), as brep places them."""
    rotation = np.asarray(cylinder["rotation"], dtype=np.float64)
    x_axis, normal = rotation[0], rotation[2]
    return np.asarray(cylinder["origin"], dtype=np.float64), np.stack([x_axis, np.cross(normal, x_axis), normal])


def line_circle_crossing(
    point: np.ndarray, direction: np.ndarray, center: np.ndarray, radius: float
) -> np.ndarray | None:
    """Where the line through `point` along `direction` crosses a circle, the crossing nearest `point`."""
    length = float(np.linalg.norm(direction))
    if length == 0.0:
        return None
    unit = direction / length
    along = float((center - point) @ unit)
    squared = radius**2 - float(np.sum((point + along * unit - center) ** 2))
    if squared < 0.0:
        return None
    half = float(np.sqrt(squared))
    return point + min(along - half, along + half, key=abs) * unit


def circle_crossing(
    center_a: np.ndarray, radius_a: float, center_b: np.ndarray, radius_b: float, near: np.ndarray
) -> np.ndarray | None:
    """Where two circles cross, the crossing nearest `near`."""
    offset = center_b - center_a
    distance = float(np.linalg.norm(offset))
    if distance == 0.0 or distance > radius_a + radius_b or distance < abs(radius_a - radius_b):
        return None
    along = (radius_a**2 - radius_b**2 + distance**2) / (2 * distance)
    height = float(np.sqrt(max(radius_a**2 - along**2, 0.0)))
    unit = offset / distance
    base = center_a + along * unit
    normal = np.array([-unit[1], unit[0]])
    return min((base + height * normal, base - height * normal), key=lambda p: float(np.sum((p - near) ** 2)))


def _circle(curve: Curve) -> tuple[np.ndarray, float, float]:
    """Centre, radius and sweep (radians, 2 pi for a circle) of a circle or an arc."""
    if curve["type"] == "circle":
        return np.asarray(curve["center"], dtype=np.float64), float(curve["radius"]), 2 * np.pi
    center, radius, _, sweep = arc_angles(curve)
    return center, radius, abs(sweep)


def _shared_circles(program: dict[str, Any], tolerance: float) -> dict[tuple[int, int, int], tuple[np.ndarray, float]]:
    """Per (cylinder, loop, curve) of a circle or an arc in a group of circles that agree within
    `tolerance` but not all exactly: the group's circle (its full circle's, else its longest arc's)
    in the curve's sketch coordinates."""
    members = []  # (ordering, key, world centre, axis, radius, centre in the sketch)
    for c, cylinder in enumerate(program["cylinders"]):
        origin, axes = sketch_frame(cylinder)
        for l, loop in enumerate(cylinder["loops"]):
            for k, curve in enumerate(loop["curves"]):
                if curve["type"] not in ("circle", "arc"):
                    continue
                try:
                    center, radius, sweep = _circle(curve)
                except np.linalg.LinAlgError:
                    continue
                # full circles first, then the longest arcs: their circles are the best conditioned
                members.append(((-sweep, c, l, k), (c, l, k), origin + center @ axes[:2], axes[2], radius, center))
    members.sort(key=lambda m: m[0])
    groups: list[dict[str, Any]] = []
    exact = tolerance * 1e-6  # float noise: a circle this near its group's already is it
    for _, key, center, axis, radius, local in members:
        for group in groups:
            if abs(abs(float(axis @ group["axis"])) - 1.0) > 1e-12 or abs(radius - group["radius"]) > tolerance:
                continue
            offset = center - group["center"]
            distance = float(np.linalg.norm(offset - (offset @ group["axis"]) * group["axis"]))
            if distance <= tolerance:
                group["keys"].append(key)
                group["inexact"] |= distance > exact or abs(radius - group["radius"]) > exact
                break
        else:
            groups.append({"center": center, "axis": axis, "radius": radius, "keys": [key], "local": local,
                           "inexact": False})
    shared = {}
    for group in groups:
        if not group["inexact"]:
            continue
        first = group["keys"][0]
        shared[first] = (group["local"], group["radius"])
        for c, l, k in group["keys"][1:]:
            origin, axes = sketch_frame(program["cylinders"][c])
            offset = group["center"] - origin
            shared[(c, l, k)] = (np.array([offset @ axes[0], offset @ axes[1]]), group["radius"])
    return shared


def _joint(before: Curve, after: Curve, vertex: np.ndarray, far_before: np.ndarray, far_after: np.ndarray,
           circles: dict[int, tuple[np.ndarray, float]], k_before: int, k_after: int) -> np.ndarray | None:
    """Where the joint of two neighbouring curves goes once their arcs lie on their shared circles."""
    on_before, on_after = circles.get(k_before), circles.get(k_after)
    if on_before is None and on_after is None:
        return None
    if on_before is not None and on_after is not None:
        if np.array_equal(on_before[0], on_after[0]) and on_before[1] == on_after[1]:
            offset = vertex - on_before[0]
            return on_before[0] + on_before[1] * offset / max(float(np.linalg.norm(offset)), 1e-300)
        return circle_crossing(on_before[0], on_before[1], on_after[0], on_after[1], vertex)
    circle, other, far = (on_before, after, far_after) if on_before is not None else (on_after, before, far_before)
    if other["type"] == "line":
        return line_circle_crossing(vertex, far - vertex, *circle)
    if other["type"] == "arc":  # an arc of a circle of its own: the two circles' crossing
        center, radius, _ = _circle(other)
        return circle_crossing(circle[0], circle[1], center, radius, vertex)
    return None


def _welded_loop(curves: list[Curve], circles: dict[int, tuple[np.ndarray, float]], reach: float) -> list[Curve] | None:
    """The loop's curves with the arcs in `circles` (by position) on those circles; None where a
    joint cannot follow within `reach` or an arc would turn the other way."""
    count = len(curves)
    welded = copy.deepcopy(curves)
    for k, curve in enumerate(curves):
        if curve["type"] == "circle" and k in circles:
            welded[k]["center"], welded[k]["radius"] = circles[k][0].tolist(), float(circles[k][1])
    if count == 1:
        return welded
    for k in range(count):
        before, after = curves[(k - 1) % count], curves[k]
        if before["type"] not in ("line", "arc") or after["type"] not in ("line", "arc"):
            if (k - 1) % count in circles or k in circles:
                return None
            continue
        vertex = np.asarray(after["start"], dtype=np.float64)
        found = _joint(before, after, vertex, np.asarray(before["start"], dtype=np.float64),
                       np.asarray(after["end"], dtype=np.float64), circles, (k - 1) % count, k)
        if found is None:
            if (k - 1) % count in circles or k in circles:
                return None
            continue
        if float(np.linalg.norm(found - vertex)) > reach:
            return None
        welded[(k - 1) % count]["end"] = found.tolist()
        welded[k]["start"] = found.tolist()
    for k, curve in enumerate(curves):
        if curve["type"] != "arc" or k not in circles:
            continue
        center, radius = circles[k]
        _, _, start_angle, sweep = arc_angles(curve)
        start, end = (np.asarray(welded[k][key], dtype=np.float64) - center for key in ("start", "end"))
        a0 = float(np.arctan2(start[1], start[0]))
        turn = (float(np.arctan2(end[1], end[0])) - a0) % (2 * np.pi)
        new_sweep = turn if sweep > 0 else turn - 2 * np.pi
        if abs(new_sweep - sweep) > np.pi / 2:  # the ends passed each other: the arc would turn the other way
            return None
        middle = a0 + 0.5 * new_sweep
        welded[k]["mid"] = (center + radius * np.array([np.cos(middle), np.sin(middle)])).tolist()
    return welded


def welded_circles(program: dict[str, Any], tolerance: float) -> dict[str, Any]:
    """The program with the circles of one plane direction that agree within `tolerance` (centre
    and radius) made one, each arc's ends on its circle; a loop whose joints cannot follow within
    `tolerance` keeps its curves. Curves of other kinds and other loops keep theirs."""
    shared = _shared_circles(program, tolerance)
    if not shared:
        return program
    welded = dict(program)
    welded["cylinders"] = list(program["cylinders"])
    for c, cylinder in enumerate(program["cylinders"]):
        loops = None
        for l, loop in enumerate(cylinder["loops"]):
            circles = {k: shared[(c, l, k)] for k in range(len(loop["curves"])) if (c, l, k) in shared}
            if not circles:
                continue
            curves = _welded_loop(loop["curves"], circles, tolerance)
            if curves is None:
                continue
            loops = loops or list(cylinder["loops"])
            loops[l] = {**loop, "curves": curves}
        if loops is not None:
            welded["cylinders"][c] = {**cylinder, "loops": loops}
    return welded
