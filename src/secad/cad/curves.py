"""Sketch curves as plain data: what a curve dict is, and the geometry of curves and loops.

Curves are dicts in the program.json format (sketch-plane coordinates):
  {"type": "line", "start": [x, y], "end": [x, y]}
  {"type": "arc", "start": [x, y], "mid": [x, y], "end": [x, y]}
  {"type": "circle", "center": [x, y], "radius": r}
  {"type": "bspline", "degree": k, "knots": [distinct knots], "multiplicities": [m per knot],
   "control_points": [[x, y], ...], "periodic": bool}
B-splines are in OpenCascade's form (distinct knots with multiplicities; a periodic curve lists each
control point once and its first and last knot bound one period). A loop is a list of curves, each
starting where the one before ends, the last ending where the first starts.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from scipy.interpolate import BSpline

from secad.cad.contours import signed_area
from secad.errors import SecadError

Curve = dict[str, Any]
CURVE_KINDS = ("line", "arc", "circle", "bspline")


def bspline_to_scipy(curve: Curve) -> tuple[np.ndarray, np.ndarray, int]:
    """The full knot vector, control points and degree of a B-spline curve dict, as scipy uses them;
    a periodic curve is unwrapped into an unclamped open one over [t[k], t[-k-1]]."""
    k = int(curve["degree"])
    knots = np.asarray(curve["knots"], dtype=np.float64)
    multiplicities = np.asarray(curve["multiplicities"], dtype=np.int64)
    poles = np.asarray(curve["control_points"], dtype=np.float64)
    if not curve["periodic"]:
        return np.repeat(knots, multiplicities), poles, k
    if np.any(multiplicities != 1):
        raise ValueError("periodic B-splines with repeated knots are not supported")
    period = knots[-1] - knots[0]
    t = np.concatenate([knots[-k - 1 : -1] - period, knots, knots[1 : k + 1] + period])
    return t, np.vstack([poles, poles[:k]]), k




def arc_circle(start: np.ndarray, mid: np.ndarray, end: np.ndarray) -> tuple[np.ndarray, float]:
    """Centre and radius of the circle through three points."""
    matrix = 2 * np.array([mid - start, end - start])
    rhs = np.array([mid @ mid - start @ start, end @ end - start @ start])
    center = np.linalg.solve(matrix, rhs)
    return center, float(np.linalg.norm(start - center))


def arc_angles(curve: Curve) -> tuple[np.ndarray, float, float, float]:
    """Centre, radius, start angle and signed sweep (positive counter-clockwise) of an arc dict."""
    start, mid, end = (np.asarray(curve[key], dtype=np.float64) for key in ("start", "mid", "end"))
    center, radius = arc_circle(start, mid, end)
    angle_start, angle_mid, angle_end = (float(np.arctan2(*(p - center)[::-1])) for p in (start, mid, end))
    sweep_ccw = (angle_end - angle_start) % (2 * np.pi)
    mid_ccw = (angle_mid - angle_start) % (2 * np.pi)
    sweep = sweep_ccw if mid_ccw <= sweep_ccw else sweep_ccw - 2 * np.pi
    return center, radius, angle_start, sweep


def sample_curve(curve: Curve, count: int = 64) -> np.ndarray:
    """Points along a curve dict, from its start to its end (a full turn for closed curves)."""
    kind = curve["type"]
    if kind == "line":
        return np.array([curve["start"], curve["end"]], dtype=np.float64)
    if kind == "circle":
        angles = np.linspace(0, 2 * np.pi, count + 1)
        return np.asarray(curve["center"]) + curve["radius"] * np.stack([np.cos(angles), np.sin(angles)], axis=1)
    if kind == "arc":
        center, radius, angle_start, sweep = arc_angles(curve)
        angles = angle_start + np.linspace(0, sweep, count + 1)
        return center + radius * np.stack([np.cos(angles), np.sin(angles)], axis=1)
    if kind == "bspline":
        t, c, k = bspline_to_scipy(curve)
        spline = BSpline(t, c, k)
        parameters = np.linspace(t[k], t[len(t) - k - 1], count * max(1, len(c) // 8) + 1)
        return spline(parameters)
    raise ValueError(f"unknown curve type {kind!r}")


def sample_loop(curves: list[Curve], count: int = 64) -> np.ndarray:
    """Points around a loop: each curve's `sample_curve`, one after the other."""
    return np.vstack([sample_curve(curve, count) for curve in curves])


def scale_curve(curve: Curve, factor: float) -> Curve:
    """The curve scaled by `factor` about the sketch origin."""
    kind = curve["type"]
    scaled = dict(curve)
    if kind == "line":
        scaled["start"] = [c * factor for c in curve["start"]]
        scaled["end"] = [c * factor for c in curve["end"]]
    elif kind == "arc":
        for key in ("start", "mid", "end"):
            scaled[key] = [c * factor for c in curve[key]]
    elif kind == "circle":
        scaled["center"] = [c * factor for c in curve["center"]]
        scaled["radius"] = curve["radius"] * factor
    elif kind == "bspline":
        scaled["control_points"] = [[c * factor for c in point] for point in curve["control_points"]]
    else:
        raise ValueError(f"unknown curve type {kind!r}")
    return scaled


# ------------------------------------------------------------------- intersections and offsets


def loop_centroid(curves: list[Curve]) -> np.ndarray:
    """Area centroid of the region a loop encloses (from a fine polygon of it)."""
    points = sample_loop(curves, 64)
    x, y = points[:, 0], points[:, 1]
    x_next, y_next = np.roll(x, -1), np.roll(y, -1)
    cross = x * y_next - x_next * y
    area = 0.5 * cross.sum()
    if abs(area) < 1e-15:
        return points.mean(axis=0)
    return np.array([((x + x_next) * cross).sum(), ((y + y_next) * cross).sum()]) / (6 * area)


def line_intersection(p: np.ndarray, d: np.ndarray, q: np.ndarray, e: np.ndarray) -> np.ndarray | None:
    """Where the lines p + s d and q + t e meet; None when they are parallel."""
    denominator = d[0] * e[1] - d[1] * e[0]
    if abs(denominator) < 1e-12 * np.linalg.norm(d) * np.linalg.norm(e):
        return None
    t = ((q[0] - p[0]) * e[1] - (q[1] - p[1]) * e[0]) / denominator
    return p + t * d


def line_circle_intersections(p: np.ndarray, d: np.ndarray, center: np.ndarray, radius: float) -> list[np.ndarray]:
    """The (zero, one or two) points where the line p + s d crosses a circle."""
    d = d / np.linalg.norm(d)
    foot = p + np.dot(center - p, d) * d
    gap = radius**2 - float(np.dot(foot - center, foot - center))
    if gap < 0:
        return []
    reach = math.sqrt(gap)
    return [foot - reach * d, foot + reach * d]


def circle_intersections(c1: np.ndarray, r1: float, c2: np.ndarray, r2: float) -> list[np.ndarray]:
    """The (zero or two) points where two circles cross."""
    distance = float(np.linalg.norm(c2 - c1))
    if distance < 1e-12 or distance > r1 + r2 or distance < abs(r1 - r2):
        return []
    along = (r1**2 - r2**2 + distance**2) / (2 * distance)
    across = math.sqrt(max(r1**2 - along**2, 0.0))
    unit = (c2 - c1) / distance
    base = c1 + along * unit
    normal = np.array([-unit[1], unit[0]])
    return [base - across * normal, base + across * normal]


def _offset_curve(curve: Curve, distance: float, orientation: float) -> dict[str, Any]:
    """The carrier of one offset curve: ("line", point, direction) or ("circle", centre, radius), and
    its offset end points. `orientation` is +1 for a counter-clockwise loop: the outward normal of a
    curve with tangent t is then (t_y, -t_x)."""
    if curve["type"] == "line":
        start, end = np.asarray(curve["start"], float), np.asarray(curve["end"], float)
        direction = end - start
        normal = orientation * np.array([direction[1], -direction[0]]) / np.linalg.norm(direction)
        return {"kind": "line", "point": start + distance * normal, "direction": direction,
                "start": start + distance * normal, "end": end + distance * normal}
    center, radius, angle_start, sweep = arc_angles(curve)
    # for a counter-clockwise arc in a counter-clockwise loop the outward normal is radial
    new_radius = radius + orientation * math.copysign(1.0, sweep) * distance
    if new_radius <= 0:
        raise SecadError(f"offset {distance:g} collapses an arc of radius {radius:.4g}")
    angle_end = angle_start + sweep
    return {"kind": "circle", "center": center, "radius": new_radius, "sweep": sweep, "angle_start": angle_start,
            "start": center + new_radius * np.array([math.cos(angle_start), math.sin(angle_start)]),
            "end": center + new_radius * np.array([math.cos(angle_end), math.sin(angle_end)])}


def _corner(before: dict[str, Any], after: dict[str, Any]) -> np.ndarray:
    """Where two consecutive offset curves meet: their intersection nearest the offset corner, or (for
    tangent or parallel neighbours, whose offset ends coincide) the mean of the two offset ends."""
    guess = 0.5 * (before["end"] + after["start"])
    if before["kind"] == "line" and after["kind"] == "line":
        point = line_intersection(before["point"], before["direction"], after["point"], after["direction"])
        candidates = [] if point is None else [point]
    elif before["kind"] == "line" or after["kind"] == "line":
        line, circle = (before, after) if before["kind"] == "line" else (after, before)
        candidates = line_circle_intersections(line["point"], line["direction"], circle["center"], circle["radius"])
    else:
        candidates = circle_intersections(before["center"], before["radius"], after["center"], after["radius"])
    if not candidates:
        return guess
    return min(candidates, key=lambda point: float(np.linalg.norm(point - guess)))


def offset_curves(curves: list[Curve], distance: float) -> list[Curve]:
    """A loop of lines, arcs or one circle moved `distance` outward from the region it encloses (inward
    when negative); corners are re-intersected so the loop stays closed."""
    if len(curves) == 1 and curves[0]["type"] == "circle":
        radius = curves[0]["radius"] + distance
        if radius <= 0:
            raise SecadError(f"offset {distance:g} collapses a circle of radius {curves[0]['radius']:.4g}")
        return [{**curves[0], "radius": radius}]
    kinds = {curve["type"] for curve in curves}
    if not kinds <= {"line", "arc"}:
        raise SecadError(f"offset works on loops of lines and arcs or one circle, not {', '.join(sorted(kinds))}")
    orientation = 1.0 if signed_area(sample_loop(curves, 16)) > 0 else -1.0
    carriers = [_offset_curve(curve, distance, orientation) for curve in curves]
    count = len(carriers)
    corners = [_corner(carriers[k - 1], carriers[k]) for k in range(count)]  # corners[k]: start of curve k
    result: list[Curve] = []
    for k, (curve, carrier) in enumerate(zip(curves, carriers, strict=True)):
        start, end = corners[k], corners[(k + 1) % count]
        if curve["type"] == "line":
            result.append({**curve, "start": start.tolist(), "end": end.tolist()})
            continue
        # the mid point: on the offset circle, halfway in angle between the new end points, on the
        # same side as the old arc's sweep
        center = carrier["center"]
        a0 = math.atan2(*(start - center)[::-1])
        a1 = math.atan2(*(end - center)[::-1])
        sweep = (a1 - a0) % (2 * math.pi) if carrier["sweep"] > 0 else -((a0 - a1) % (2 * math.pi))
        middle = a0 + sweep / 2
        mid = center + carrier["radius"] * np.array([math.cos(middle), math.sin(middle)])
        result.append({**curve, "start": start.tolist(), "mid": mid.tolist(), "end": end.tolist()})
    return result


def scale_about(curve: Curve, factor: float, center: np.ndarray) -> Curve:
    """A curve scaled by `factor` about a sketch point."""
    shifted = translate_curve(curve, -center)
    return translate_curve(scale_curve(shifted, factor), center)


def translate_curve(curve: Curve, shift: np.ndarray) -> Curve:
    """The curve moved by `shift` in the sketch plane."""
    moved = dict(curve)
    for key in ("start", "mid", "end", "center"):
        if key in curve:
            moved[key] = (np.asarray(curve[key], float) + shift).tolist()
    if "control_points" in curve:
        moved["control_points"] = (np.asarray(curve["control_points"], float) + shift).tolist()
    return moved
