"""Curves fitted to a closed contour: the paper's periodic B-spline, or lines and arcs with sharp
corners (B-splines only where neither follows the contour). The curves are dicts as described in
`secad.cad.curves`."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.interpolate import splprep
from scipy.optimize import least_squares

from secad.cad.contours import crosses_itself
from secad.cad.curves import Curve, circle_intersections, line_circle_intersections, line_intersection


@dataclass
class LinesArcsConfig:
    """How closely lines and arcs must follow a contour, and what counts as a corner."""

    tolerance: float = 0.004  # largest distance of a contour point from its line or arc (normalized units)
    corner_angle_degrees: float = 30.0  # turning over the corner window that makes a corner
    corner_window: float = 3.0  # half-width of the window that measures turning, in pixels
    max_pieces: int = 8  # most lines and arcs between two corners (or around a loop without corners)


# ---------------------------------------------------------------------------------------------- B-splines


def _bspline_from_tck(t: np.ndarray, c: np.ndarray, k: int, periodic: bool) -> Curve:
    n = len(t)
    if periodic:
        knots = t[k : n - k]
        return {
            "type": "bspline",
            "degree": int(k),
            "knots": knots.tolist(),
            "multiplicities": [1] * len(knots),
            "control_points": c[: n - 2 * k - 1].tolist(),
            "periodic": True,
        }
    knots, multiplicities = np.unique(t, return_counts=True)
    return {
        "type": "bspline",
        "degree": int(k),
        "knots": knots.tolist(),
        "multiplicities": multiplicities.astype(int).tolist(),
        "control_points": c[: n - k - 1].tolist(),
        "periodic": False,
    }


def fit_periodic_bspline(points: np.ndarray, smoothing_distance: float, degree: int = 3) -> Curve:
    """Dierckx's smoothing fit of a closed periodic B-spline (the paper's curves); the smoothing factor
    allows each point a mean distance of `smoothing_distance` from the curve."""
    closed = np.vstack([points, points[:1]])
    smoothing = len(closed) * smoothing_distance**2
    last_error: Exception | None = None
    for factor in (1.0, 4.0, 16.0):
        try:
            (t, c, k), _ = splprep(closed.T, s=smoothing * factor, per=1, k=degree, quiet=1)
        except (ValueError, TypeError) as error:
            last_error = error
            continue
        t = np.asarray(t)
        if np.any(np.diff(t[degree : len(t) - degree]) <= 0):  # repeated knots: FITPACK gave up
            continue
        return _bspline_from_tck(t, np.asarray(c).T, k, periodic=True)
    raise ValueError(f"no periodic B-spline fits the contour ({last_error or 'repeated knots'})")


def fit_open_bspline(points: np.ndarray, start: np.ndarray, end: np.ndarray, smoothing_distance: float) -> Curve:
    """A clamped cubic B-spline through the contour piece, pinned to exactly `start` and `end`."""
    degree = 3 if len(points) >= 6 else 1
    smoothing = len(points) * smoothing_distance**2
    weights = np.ones(len(points))
    weights[[0, -1]] = 100.0  # hold the ends; the pinning below then moves them only a little
    (t, c, k), _ = splprep(points.T, w=weights, s=smoothing, k=degree, quiet=1)
    control = np.asarray(c).T.copy()
    n_control = len(t) - k - 1
    control = control[:n_control]
    control[0], control[-1] = start, end  # a clamped spline starts and ends at its end control points
    return _bspline_from_tck(np.asarray(t), control, k, periodic=False)


# ------------------------------------------------------------------------------------- lines and circles


def fit_circle(points: np.ndarray) -> tuple[np.ndarray, float]:
    """Least-squares circle: the algebraic (Kasa) fit, refined geometrically."""
    x, y = points[:, 0], points[:, 1]
    matrix = np.stack([x, y, np.ones_like(x)], axis=1)
    solution, *_ = np.linalg.lstsq(matrix, x**2 + y**2, rcond=None)
    center = solution[:2] / 2
    radius = float(np.sqrt(max(solution[2] + center @ center, 1e-18)))

    def residuals(parameters: np.ndarray) -> np.ndarray:
        return np.linalg.norm(points - parameters[:2], axis=1) - parameters[2]

    refined = least_squares(residuals, np.array([center[0], center[1], radius]), method="lm")
    return refined.x[:2], float(abs(refined.x[2]))


def fit_line(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Total least-squares line: a point on it and its unit direction."""
    middle = points.mean(axis=0)
    _, _, vt = np.linalg.svd(points - middle, full_matrices=False)
    return middle, vt[0]


def _line_distances(points: np.ndarray, anchor: np.ndarray, direction: np.ndarray) -> np.ndarray:
    offset = points - anchor
    return np.abs(offset[:, 0] * direction[1] - offset[:, 1] * direction[0])


@dataclass
class _Piece:
    kind: str  # "line", "arc" or "bspline"
    first: int  # index of its first point (a vertex)
    last: int  # index of its last point (the next vertex), in the unwrapped point array
    anchor: np.ndarray | None = None  # line: a point on it; arc: the centre
    direction: np.ndarray | None = None  # line: unit direction
    radius: float = 0.0  # arc


def _interior(points: np.ndarray, margin: int) -> np.ndarray:
    """The points away from the ends of a piece, where the contour runs into a corner."""
    if margin > 0 and len(points) > 2 * margin + 4:
        return points[margin:-margin]
    return points


def _fit_piece(points: np.ndarray, first: int, last: int, config: LinesArcsConfig, margin: int) -> _Piece | None:
    segment = points[first : last + 1]
    if len(segment) < 3:
        return _Piece("line", first, last, *fit_line(segment))
    interior = _interior(segment, margin)
    anchor, direction = fit_line(interior)
    if _line_distances(interior, anchor, direction).max() <= config.tolerance:
        return _Piece("line", first, last, anchor, direction)
    if len(interior) >= 5:
        center, radius = fit_circle(interior)
        chord = float(np.linalg.norm(segment[-1] - segment[0]))
        deviation = np.abs(np.linalg.norm(interior - center, axis=1) - radius).max()
        if deviation <= config.tolerance and radius < 50 * max(chord, config.tolerance):
            return _Piece("arc", first, last, center, None, radius)
    return None


def _fits(points: np.ndarray, first: int, last: int, config: LinesArcsConfig) -> _Piece | None:
    """A line or arc through points[first..last] within tolerance (no margin), or None."""
    piece = _fit_piece(points, first, last, config, margin=0)
    if piece is not None and piece.kind == "arc":
        assert piece.anchor is not None
        angles = np.unwrap(np.arctan2(*(points[first : last + 1] - piece.anchor).T[::-1]))
        if abs(angles[-1] - angles[0]) > np.radians(300.0):
            return None  # nearly closed: leave it to the circle test or to two arcs
    return piece


def _greedy_cover(
    points: np.ndarray, first: int, last: int, config: LinesArcsConfig, max_pieces: int
) -> list[_Piece] | None:
    """Cover points[first..last] by consecutive lines and arcs, each grown as long as it fits
    (doubling, then bisecting its length); None if that needs more than `max_pieces`."""
    pieces: list[_Piece] = []
    begin = first
    while begin < last:
        if len(pieces) == max_pieces:
            return None
        good = min(begin + 2, last)
        best = _fits(points, begin, good, config)
        if best is None:
            return None
        step = 4
        bad = None
        while good < last:
            trial = min(begin + step, last)
            piece = _fits(points, begin, trial, config)
            if piece is None:
                bad = trial
                break
            good, best, step = trial, piece, step * 2
        while bad is not None and bad - good > 1:
            trial = (good + bad) // 2
            piece = _fits(points, begin, trial, config)
            if piece is None:
                bad = trial
            else:
                good, best = trial, piece
        pieces.append(best)
        begin = good
    return pieces


def find_corners(points: np.ndarray, window: int, angle_degrees: float) -> list[int]:
    """Indices where a closed contour turns by more than `angle_degrees` over +-`window` points,
    one per corner (the sharpest), in order."""
    count = len(points)
    if count < 2 * window + 3:
        return []
    before = points - np.roll(points, window, axis=0)
    after = np.roll(points, -window, axis=0) - points
    cross = before[:, 0] * after[:, 1] - before[:, 1] * after[:, 0]
    turning = np.abs(np.arctan2(cross, np.sum(before * after, axis=1)))
    threshold = np.radians(angle_degrees)
    corners: list[int] = []
    taken = np.zeros(count, dtype=bool)
    for index in np.argsort(-turning):
        if turning[index] < threshold:
            break
        if taken[index]:
            continue
        corners.append(int(index))
        neighbourhood = (index + np.arange(-window, window + 1)) % count
        taken[neighbourhood] = True
    return sorted(corners)


def _intersect_lines(a: _Piece, b: _Piece) -> np.ndarray | None:
    """Where two fitted lines meet; None when they are within 5 degrees of parallel (then the contour's
    corner point is the better vertex)."""
    assert a.anchor is not None and a.direction is not None and b.anchor is not None and b.direction is not None
    cross = a.direction[0] * b.direction[1] - a.direction[1] * b.direction[0]
    if abs(cross) < np.sin(np.radians(5.0)):
        return None
    return line_intersection(a.anchor, a.direction, b.anchor, b.direction)


def _intersect_line_circle(line_piece: _Piece, arc_piece: _Piece, near: np.ndarray) -> np.ndarray | None:
    assert line_piece.anchor is not None and line_piece.direction is not None and arc_piece.anchor is not None
    offset = arc_piece.anchor - line_piece.anchor
    foot = line_piece.anchor + (offset @ line_piece.direction) * line_piece.direction
    if np.linalg.norm(arc_piece.anchor - foot) ** 2 > 0.96 * arc_piece.radius**2:
        # (nearly) tangent, as in a slot or a fillet: they meet where the line touches the circle
        return foot
    candidates = line_circle_intersections(line_piece.anchor, line_piece.direction, arc_piece.anchor, arc_piece.radius)
    return min(candidates, key=lambda p: float(np.linalg.norm(p - near)))


def _intersect_circles(a: _Piece, b: _Piece, near: np.ndarray) -> np.ndarray | None:
    assert a.anchor is not None and b.anchor is not None
    candidates = circle_intersections(a.anchor, a.radius, b.anchor, b.radius)
    return min(candidates, key=lambda p: float(np.linalg.norm(p - near))) if candidates else None


def _vertex(before: _Piece, after: _Piece, point: np.ndarray, reach: float, tolerance: float) -> np.ndarray:
    """Where two fitted pieces meet: the intersection of their line/circle near the contour's corner
    point (so corners come out sharp and exact), or the corner point itself."""
    meet: np.ndarray | None = None
    if before.kind == "line" and after.kind == "line":
        meet = _intersect_lines(before, after)
    elif before.kind == "line" and after.kind == "arc":
        meet = _intersect_line_circle(before, after, point)
    elif before.kind == "arc" and after.kind == "line":
        meet = _intersect_line_circle(after, before, point)
    elif before.kind == "arc" and after.kind == "arc":
        meet = _intersect_circles(before, after, point)
    # a line that runs tangentially into an arc stays within tolerance for sqrt(2 r tol) beyond the
    # tangent point, so the contour's junction can lie that far from the true one
    radii = [piece.radius for piece in (before, after) if piece.kind == "arc"]
    reach += float(np.sqrt(2 * max(radii) * tolerance)) if radii else 0.0
    if meet is None or np.linalg.norm(meet - point) > reach:
        return point
    return meet


def _smooth_junctions(points: np.ndarray, config: LinesArcsConfig) -> list[int]:
    """For a loop without corners (a slot, a rounded rectangle): where its lines and arcs meet
    tangentially. Cover it greedily from an arbitrary point, then again from the first junction
    found, so that no piece straddles the arbitrary start; [] if lines and arcs do not cover it."""
    closed = np.vstack([points, points[:1]])
    first_pass = _greedy_cover(closed, 0, len(points), config, config.max_pieces + 1)
    if first_pass is None or len(first_pass) < 2:
        return []
    shift = first_pass[0].last
    rotated = np.vstack([points[shift:], points[:shift], points[shift : shift + 1]])
    second_pass = _greedy_cover(rotated, 0, len(points), config, config.max_pieces)
    if second_pass is None or len(second_pass) < 2:
        return []
    return sorted((piece.first + shift) % len(points) for piece in second_pass)


def fit_lines_arcs(points: np.ndarray, pixel: float, config: LinesArcsConfig | None = None) -> list[Curve]:
    """Lines and circular arcs (a circle for a round loop) that follow a closed counter-clockwise
    contour within the tolerance, meeting at sharp corners; a periodic B-spline for a loop without
    corners that is not a circle, and an open B-spline for a stretch between corners that neither a
    line nor an arc (nor a few of them) follows."""
    config = config or LinesArcsConfig()
    center, radius = fit_circle(points)
    if np.abs(np.linalg.norm(points - center, axis=1) - radius).max() <= config.tolerance:
        return [{"type": "circle", "center": center.tolist(), "radius": radius}]

    spacing = float(np.median(np.linalg.norm(np.diff(points, axis=0), axis=1)))
    window = max(2, int(round(config.corner_window * pixel / max(spacing, 1e-12))))
    corners = find_corners(points, window, config.corner_angle_degrees)
    if len(corners) == 0:
        corners = _smooth_junctions(points, config)
        if not corners:
            return [fit_periodic_bspline(points, 0.25 * pixel)]
    if len(corners) == 1:  # a teardrop: split the rest at its far point so no piece closes on itself
        far = int(np.argmax(np.linalg.norm(points - points[corners[0]], axis=1)))
        corners = sorted([corners[0], far])

    # unwrap so that every segment runs forward: start at the first corner, append the points again
    start = corners[0]
    ordered = np.vstack([points[start:], points[:start]])
    count = len(ordered)
    vertices = [c - start for c in corners] + [count]
    ordered_closed = np.vstack([ordered, ordered[:1]])

    pieces: list[_Piece] = []
    for first, last in zip(vertices[:-1], vertices[1:], strict=True):
        fitted = _fit_piece(ordered_closed, first, last, config, window)
        fitted_pieces = [fitted] if fitted else _greedy_cover(ordered_closed, first, last, config, config.max_pieces)
        pieces.extend(fitted_pieces if fitted_pieces else [_Piece("bspline", first, last)])
    pieces = _merge_pieces(pieces, ordered_closed)

    reach = max(4 * pixel, 4 * config.tolerance)
    vertex_points = []
    for i, piece in enumerate(pieces):
        before = pieces[i - 1]
        vertex_points.append(_vertex(before, piece, ordered_closed[piece.first], reach, config.tolerance))

    curves: list[Curve] = []
    for i, piece in enumerate(pieces):
        begin, end = vertex_points[i], vertex_points[(i + 1) % len(pieces)]
        if np.linalg.norm(end - begin) < 1e-9:
            continue
        stretch = ordered_closed[piece.first : piece.last + 1]
        if piece.kind == "line" or len(stretch) < 4:
            curves.append({"type": "line", "start": begin.tolist(), "end": end.tolist()})
        elif piece.kind == "arc":
            assert piece.anchor is not None
            middle = stretch[len(stretch) // 2] - piece.anchor
            mid = piece.anchor + piece.radius * middle / np.linalg.norm(middle)
            curves.append({"type": "arc", "start": begin.tolist(), "mid": mid.tolist(), "end": end.tolist()})
        else:
            curves.append(fit_open_bspline(stretch, begin, end, 0.25 * pixel))
    return curves


def _merge_pieces(pieces: list[_Piece], points: np.ndarray) -> list[_Piece]:
    """Join consecutive lines that are collinear (a corner that the turning test over-detected)."""
    merged: list[_Piece] = []
    for piece in pieces:
        if (
            merged
            and merged[-1].kind == "line"
            and piece.kind == "line"
            and _intersect_lines(merged[-1], piece) is None
        ):
            previous = merged.pop()
            joined = points[previous.first : piece.last + 1]
            merged.append(_Piece("line", previous.first, piece.last, *fit_line(joined)))
        else:
            merged.append(piece)
    return merged


def polygon_curves(points: np.ndarray, tolerance: float) -> list[Curve]:
    """A closed polygon within `tolerance` of the contour: the fallback when no spline fits.

    Simplifying a thin part can make its two sides cross, which OpenCascade rejects, so the tolerance
    is halved until the polygon is simple (if the contour is), down to a sixteenth."""
    contour = np.asarray(points, dtype=np.float64)
    corners = contour[:: max(1, len(contour) // 8)]
    contour_is_simple = not crosses_itself(contour)
    for shrink in (1, 2, 4, 8, 16):
        simplified = cv2.approxPolyDP(contour.astype(np.float32).reshape(-1, 1, 2), tolerance / shrink, True)[:, 0, :]
        if len(simplified) < 3:
            break
        corners = simplified.astype(np.float64)
        if not (contour_is_simple and crosses_itself(corners)):
            break
    return [
        {"type": "line", "start": corners[i].tolist(), "end": corners[(i + 1) % len(corners)].tolist()}
        for i in range(len(corners))
    ]


