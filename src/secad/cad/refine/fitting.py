"""Curves with design intent: lines, arcs and circles fitted to exact section polygons, and the sketch
relations (`relations`) that they satisfy, snapped where the fit to the section stays within tolerance.

A section of a tessellated part has its vertices on the part's true curves: straight walls give one
edge each, and a curved wall gives a run of short edges that turn a little at each vertex and whose
chords stay within the tessellation's sagitta of the true circle. So a loop is cut at its corners,
each stretch between corners is covered by as few lines and arcs as fit its vertices, and a
loop whose vertices all lie on one circle is a circle.

A section of an input read as points (a scan) is a mesh of its inside test: it lies off the part by
the noise and the meshing, and its corners are rounded. There each line and arc is fitted again to
the scan's own oriented points along it (`WallPoints`), and the loop's vertices are put where the
refitted curves meet.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import shapely
from shapely.geometry import LinearRing, MultiPolygon, Polygon
from shapely.geometry.polygon import orient

from secad.cad.curves import (
    Curve,
    arc_angles,
    circle_intersections,
    line_circle_intersections,
    line_intersection,
    sample_curve,
)
from secad.cad.fitting import fit_circle, fit_line
from secad.cad.refine.config import RefineConfig
from secad.cad.refine.relations import circle_relations, equal_lengths, snap_lines, tangent_relations


@dataclass
class Piece:
    kind: str  # "line" or "arc"
    first: int  # vertex index where it starts
    last: int  # vertex index where it ends (may exceed the count: the loop wraps)
    center: np.ndarray | None = None
    radius: float = 0.0


# a refitted curve's carrier: ("line", a point on it, its unit direction) or ("circle", centre, radius)
Carrier = tuple[str, np.ndarray, Any]


@dataclass(frozen=True)
class OrientedPoints:
    """An input's own points (N, 3) and unit outward normals, which the curves drawn on its sections are
    refitted to. `noise`: the standard deviation of the points' noise across the surface where they
    are a scan's positions as measured, 0 where they lie on it. Measured positions keep the noise but
    not the averaging's bias: averaged onto their neighbours' planes, the points of a curved wall move
    towards its inside by about the neighbourhood's sagitta, and a corner's are rounded."""

    points: np.ndarray
    normals: np.ndarray
    noise: float = 0.0


@dataclass(frozen=True)
class SheetPoints:
    """The input's points between the caps of a sheet (`RefineConfig.sheet_bands`), whatever way they
    face, for finding where the sheet ends: their sketch coordinates (N, 2), each one's normal along
    the extrusion axis (N,), and the sheet's thickness. A sheet's edge is sampled as densely as its
    faces, and its points lie where the sheet ends: they add the thickness, shared by the faces that
    cover the sheet, to how far the sheet seems to reach."""

    points: np.ndarray
    facing: np.ndarray
    thickness: float


@dataclass
class WallPoints:
    """An input's oriented points in a sketch's frame, for refitting its curves: their sketch
    coordinates (N, 2) and their unit normals (N, 3) in the frame (sketch x, y and the extrusion
    axis). `side` is +1 where the part's outside lies to the right of a counter-clockwise loop's travel
    (an addition's outline), -1 where it lies to the left (a cut's, or a hole's). `noise`: as in
    `OrientedPoints`; `sheet`: where the extrusion is a sheet, its points, which its lines are refitted
    to first."""

    points: np.ndarray
    normals: np.ndarray
    side: float = 1.0
    noise: float = 0.0
    sheet: SheetPoints | None = None

    def flipped(self) -> WallPoints:
        return WallPoints(self.points, self.normals, -self.side, self.noise, self.sheet)

    def band(self, config: RefineConfig) -> float:
        """How far from a curve its points are looked for: `wall_refit_band`, and wide enough to hold
        the noise (`wall_refit_noise` deviations)."""
        return max(config.wall_refit_band, config.wall_refit_noise * self.noise)


@dataclass
class FittedLoop:
    curves: list[Curve]
    relations: list[tuple[str, list[int]]] = field(default_factory=list)  # (type, curve positions)


# ------------------------------------------------------------------------------------------- registry


def circles_within(
    point: np.ndarray, circles: Sequence[tuple[np.ndarray, float]], tolerance: float, radius: float | None = None
) -> np.ndarray:
    """Positions (in order) of the circles whose curve may pass within `tolerance` of `point`, or, given
    a `radius`, whose center may lie within it of `point` and whose radius within it of `radius`.
    One vector test over all of them, widened by a few rounding steps so that it never leaves out one
    that the exact scalar test keeps: the callers test the few it returns as before."""
    if not len(circles):
        return np.zeros(0, dtype=np.int64)
    centers = np.array([center for center, _ in circles], dtype=np.float64)
    radii = np.array([known for _, known in circles], dtype=np.float64)
    distances = np.sqrt(np.sum((centers - np.asarray(point, dtype=np.float64)) ** 2, axis=1))
    slack = 1e-9 * (tolerance + np.abs(radii) + distances) + 1e-300
    if radius is None:
        near = np.abs(distances - radii) <= tolerance + slack
    else:
        near = (distances <= tolerance + slack) & (np.abs(radii - radius) <= tolerance + slack)
    return np.flatnonzero(near)


class SketchRegistry:
    """Points and circles already used by sketches on one plane direction. A new vertex or circle
    within `tolerance` of a registered one takes its exact coordinates, so that extrusions which share
    a wall share its curves exactly (nearly coincident curves leave sliver faces in the booleans)."""

    def __init__(self, tolerance: float, circle_tolerance: float) -> None:
        self.tolerance = tolerance
        self.circle_tolerance = circle_tolerance
        self.points: list[np.ndarray] = []
        self.owners: list[int] = []
        self.circles: list[tuple[np.ndarray, float]] = []
        # circles of an earlier pass over all sketches of the plane, which arcs follow where they can
        self.known_circles: list[tuple[np.ndarray, float]] = []
        self.owner = 0  # the loop being fitted: its own vertices never merge with each other

    def second_pass(self) -> SketchRegistry:
        """A fresh registry that knows this one's circles."""
        fresh = SketchRegistry(self.tolerance, self.circle_tolerance)
        fresh.known_circles = list(self.circles)
        return fresh

    def next_loop(self) -> None:
        self.owner += 1

    def point(self, point: np.ndarray) -> np.ndarray:
        if self.points:
            distances = np.linalg.norm(np.asarray(self.points) - point, axis=1)
            distances[np.asarray(self.owners) == self.owner] = np.inf
            nearest = int(np.argmin(distances))
            if distances[nearest] <= self.tolerance:
                return self.points[nearest].copy()
        self.points.append(np.array(point, dtype=np.float64))
        self.owners.append(self.owner)
        return np.array(point, dtype=np.float64)

    def circle(self, center: np.ndarray, radius: float) -> tuple[np.ndarray, float]:
        # circles merge only within the tighter circle tolerance: two walls of a thin tube are two circles
        for position in circles_within(center, self.circles, self.circle_tolerance, radius):
            known_center, known_radius = self.circles[position]
            close = np.linalg.norm(known_center - center) <= self.circle_tolerance
            if close and abs(known_radius - radius) <= self.circle_tolerance:
                return known_center.copy(), known_radius
        self.circles.append((np.array(center, dtype=np.float64), float(radius)))
        return np.array(center, dtype=np.float64), float(radius)


# ------------------------------------------------------------------------------------------- cleaning


def clean_ring(points: np.ndarray, tolerance: float) -> np.ndarray:
    """The ring's vertices without repeats and without vertices on the line through their neighbours
    (within `tolerance`), in one pass. Every vertex left out lies within `tolerance` of the edge that
    replaces it: dropping one vertex at a time against its neighbours alone would let a finely
    tessellated circle lose vertex after vertex until it is a polygon of a few long chords."""
    points = np.asarray(points, dtype=np.float64)
    if len(points) > 1 and np.allclose(points[0], points[-1]):
        points = points[:-1]
    count = len(points)
    if count <= 3:
        return points
    # the ring and its first vertex again; the vertices left out between two kept ones (indices into
    # it) are those between them in the ring
    ring = np.vstack([points, points[:1]])

    def between(first: int, last: int) -> np.ndarray:
        return ring[first + 1:last] if first < last else np.vstack([ring[first + 1:count], ring[:last]])

    def within(first: int, last: int) -> bool:
        """Whether every vertex between `first` and `last` lies within the tolerance of the chord
        between the two, along it."""
        a, chord = ring[first], ring[last] - ring[first]
        length_squared = float(chord @ chord)
        offsets = between(first, last) - a
        if length_squared == 0.0:
            return bool(np.all(np.abs(offsets).max(axis=1) < tolerance))
        cross = chord[0] * offsets[:, 1] - chord[1] * offsets[:, 0]
        forward = offsets @ chord
        inside = (cross * cross < tolerance * tolerance * length_squared) & (forward >= 0.0)
        return bool(np.all(inside & (forward <= length_squared)))

    kept = [0]
    for index in range(1, count + 1):
        if np.abs(ring[index] - ring[kept[-1]]).max() < tolerance:
            continue
        while len(kept) >= 2 and within(kept[-2], index):
            kept.pop()
        kept.append(index)
    # the pass ends on the first vertex again (or within the tolerance of it)
    if len(kept) > 1 and np.abs(ring[kept[-1]] - ring[0]).max() < tolerance:
        kept.pop()
    # the seam's first vertex may lie on the line through its neighbours too
    while len(kept) > 3 and within(kept[-1], kept[1]):
        kept.pop(0)
    while len(kept) > 3 and within(kept[-2], kept[0]):
        kept.pop()
    return ring[kept]


def turning_angles(points: np.ndarray) -> np.ndarray:
    """Signed turning (radians, counter-clockwise positive) at each vertex of a closed ring."""
    before = points - np.roll(points, 1, axis=0)
    after = np.roll(points, -1, axis=0) - points
    cross = before[:, 0] * after[:, 1] - before[:, 1] * after[:, 0]
    return np.arctan2(cross, np.einsum("ij,ij->i", before, after))


# -------------------------------------------------------------------------------------------- fitting


def _arc_fits(points: np.ndarray, turning: np.ndarray, first: int, last: int, config: RefineConfig) -> Piece | None:
    """An arc through vertices first..last (indices into the unwrapped ring), or None."""
    count = len(turning)
    if last - first < 2:
        return None
    inner = np.arange(first + 1, last) % count
    signs = np.sign(turning[inner])
    if not (np.all(signs > 0) or np.all(signs < 0)):
        return None
    if np.any(np.abs(turning[inner]) > np.radians(config.corner_degrees)):
        return None
    segment = points[np.arange(first, last + 1) % count]
    center, radius = fit_circle(segment)
    if not np.isfinite(radius) or radius <= 0 or radius > config.max_arc_radius:
        return None
    if np.abs(np.linalg.norm(segment - center, axis=1) - radius).max() > config.section_fit_tolerance:
        return None
    # every chord must stay within the tessellation's sagitta of the circle (a polygon inscribed in a
    # circle, whose long edges do not, stays lines)
    chords = np.linalg.norm(np.diff(segment, axis=0), axis=1)
    sagitta = radius - np.sqrt(np.maximum(radius**2 - (chords / 2) ** 2, 0.0))
    if sagitta.max() > config.tessellation_sagitta:
        return None
    # a tessellated arc has chords of about one length (equal steps of angle); a long edge among short
    # ones is a line running into the arc
    if chords.max() > config.arc_chord_ratio * chords.min():
        return None
    if abs(float(np.sum(turning[inner]))) > np.radians(config.max_arc_degrees):
        return None
    return Piece("arc", first, last, center, radius)


def _line_fits(points: np.ndarray, first: int, last: int, tolerance: float) -> bool:
    """Whether the vertices first..last lie within `tolerance` of the chord between the two, in order."""
    segment = points[np.arange(first, last + 1) % len(points)]
    chord = segment[-1] - segment[0]
    length = float(np.linalg.norm(chord))
    if length == 0.0:
        return False
    offsets = segment - segment[0]
    distance = np.abs(offsets[:, 0] * chord[1] - offsets[:, 1] * chord[0]) / length
    along = offsets @ chord / length
    return bool(distance.max() <= tolerance and np.all(np.diff(along) > 0))


def _grow(fits, start: int, last: int) -> int:
    """The largest end in start..last for which fits(end) holds, given that fits(start) does
    (doubling, then bisecting)."""
    good, step, bad = start, 1, None
    while good < last:
        trial = min(good + step, last)
        if not fits(trial):
            bad = trial
            break
        good, step = trial, step * 2
    while bad is not None and bad - good > 1:
        trial = (good + bad) // 2
        if fits(trial):
            good = trial
        else:
            bad = trial
    return good


def _known_arc(
    points: np.ndarray, begin: int, last: int, circles: Sequence[tuple[np.ndarray, float]], config: RefineConfig
) -> Piece | None:
    """The longest arc from vertex `begin` along a circle that another sketch on the plane already has
    (so that both draw the shared wall alike), each chord within the tessellation's sagitta of it."""
    count = len(points)
    best: Piece | None = None
    for position in circles_within(points[begin % count], circles, config.section_fit_tolerance):
        center, radius = circles[position]
        if abs(np.linalg.norm(points[begin % count] - center) - radius) > config.section_fit_tolerance:
            continue
        end, turned = begin, 0.0
        while end < last:
            a, b = points[end % count], points[(end + 1) % count]
            if abs(np.linalg.norm(b - center) - radius) > config.section_fit_tolerance:
                break
            chord = float(np.linalg.norm(b - a))
            if chord >= 2 * radius or radius - np.sqrt(radius**2 - (chord / 2) ** 2) > config.tessellation_sagitta:
                break
            turned += 2 * np.arcsin(min(1.0, chord / (2 * radius)))
            if turned > np.radians(config.max_arc_degrees):
                break
            end += 1
        if end > begin and (best is None or end > best.last):
            best = Piece("arc", begin, end, np.asarray(center, dtype=np.float64), float(radius))
    return best


def _cover(
    points: np.ndarray,
    turning: np.ndarray,
    first: int,
    last: int,
    config: RefineConfig,
    circles: Sequence[tuple[np.ndarray, float]] = (),
) -> list[Piece]:
    """Lines and arcs covering vertices first..last, each arc grown as far as it fits; an arc on a
    circle of `circles` wins over lines and over an arc of its own that reaches no further."""
    pieces: list[Piece] = []
    begin = first
    while begin < last:
        known = _known_arc(points, begin, last, circles, config) if circles else None
        good: Piece | None = None
        end = begin + 2
        if end <= last:
            good = _arc_fits(points, turning, begin, end, config)
        if known is not None and (good is None or known.last >= begin + 2):
            if good is None or known.last >= _grown_arc(points, turning, good, last, config).last:
                pieces.append(known)
                begin = known.last
                continue
        line_end = _grow(lambda trial, b=begin: _line_fits(points, b, trial, config.line_tolerance), begin + 1, last)
        if good is not None:
            good = _grown_arc(points, turning, good, last, config)
        # a line where it reaches as far as the arc: a scanned wall's vertices scatter within the
        # line tolerance, and any three of them turn a little
        if good is None or line_end >= good.last:
            pieces.append(Piece("line", begin, line_end))
            begin = line_end
            continue
        pieces.append(good)
        begin = good.last
    return pieces


def _grown_arc(points: np.ndarray, turning: np.ndarray, good: Piece, last: int, config: RefineConfig) -> Piece:
    """The arc from good.first grown as far as an arc fits (doubling, then bisecting)."""
    begin = good.first
    step = 1
    bad = None
    while good.last < last:
        trial = min(good.last + step, last)
        piece = _arc_fits(points, turning, begin, trial, config)
        if piece is None:
            bad = trial
            break
        good, step = piece, step * 2
    while bad is not None and bad - good.last > 1:
        trial = (good.last + bad) // 2
        piece = _arc_fits(points, turning, begin, trial, config)
        if piece is None:
            bad = trial
        else:
            good = piece
    return good


def _circle(points: np.ndarray, config: RefineConfig) -> tuple[np.ndarray, float] | None:
    """The circle a ring traces, or None: the ring goes round the fitted centre once, in one sense,
    each vertex within the fit tolerance plus half the tessellation's sagitta of the circle and each
    chord within the sagitta of it. A section across a tessellated cylinder has vertices where it
    crosses the triangles' diagonals as well as where it crosses their edges on the surface: those
    lie up to the sagitta inside the circle (up to half of it either side of the fitted one), and the
    ring can turn back by a hair at them, which a test of its turning's sign would refuse. The union
    of such sections (a slab's envelope) can also step back round the centre by a hair where the
    sections' vertices lie at different angles: a step back is allowed along up to that tolerance."""
    if len(points) < 6:
        return None
    center, radius = fit_circle(points)
    radial = np.linalg.norm(points - center, axis=1) - radius
    tolerance = config.section_fit_tolerance + config.tessellation_sagitta / 2
    if np.abs(radial).max() > tolerance:
        return None
    angles = np.arctan2(points[:, 1] - center[1], points[:, 0] - center[0])
    steps = np.angle(np.exp(1j * (np.roll(angles, -1) - angles)))  # each step wrapped to (-pi, pi]
    back = steps * np.sign(steps.sum()) < 0
    if np.any(np.abs(steps[back]) * radius > tolerance) or abs(abs(steps.sum()) - 2 * np.pi) > 1e-6:
        return None
    chords = np.linalg.norm(points - np.roll(points, 1, axis=0), axis=1)
    if (radius - np.sqrt(np.maximum(radius**2 - (chords / 2) ** 2, 0.0))).max() > config.tessellation_sagitta:
        return None
    return center, radius


def fit_pieces(
    points: np.ndarray, config: RefineConfig, circles: Sequence[tuple[np.ndarray, float]] = ()
) -> tuple[np.ndarray, list[Piece]] | Piece:
    """The ring's vertices rotated to start at a corner (or a likely junction) and its pieces; or a
    single circle piece. `circles`: circles that other sketches on the plane already have."""
    circle = _circle(points, config)
    if circle is not None:
        for center, radius in circles:  # the same circle as another sketch's, exactly
            if (
                np.linalg.norm(center - circle[0]) <= config.snap_distance
                and abs(radius - circle[1]) <= config.snap_distance
            ):
                return Piece("circle", 0, len(points), np.asarray(center), float(radius))
    if circle is not None:
        return Piece("circle", 0, len(points), circle[0], circle[1])
    turning = turning_angles(points)
    corners = np.flatnonzero(np.abs(turning) > np.radians(config.corner_degrees))
    if len(corners):
        start = int(corners[0])
    else:
        # no corner: start where the longest edge begins (a line's end, as in a slot)
        edges = np.linalg.norm(np.roll(points, -1, axis=0) - points, axis=1)
        start = int(np.argmax(edges))
    points = np.roll(points, -start, axis=0)
    turning = np.roll(turning, -start)
    count = len(points)
    breaks = [int(c) for c in np.flatnonzero(np.abs(turning) > np.radians(config.corner_degrees))]
    if not breaks or breaks[0] != 0:
        breaks = [0, *breaks]
    breaks.append(count)
    pieces: list[Piece] = []
    for first, last in zip(breaks[:-1], breaks[1:], strict=True):
        pieces.extend(_cover(points, turning, first, last, config, circles))
    return points, pieces


def _arc_curve(points: np.ndarray, piece: Piece, start: np.ndarray, end: np.ndarray) -> Curve:
    count = len(points)
    assert piece.center is not None
    center, radius = piece.center, piece.radius
    # the mid point on the circle, halfway along the vertices' angles in the direction of travel
    segment = points[np.arange(piece.first, piece.last + 1) % count]
    angles = np.unwrap(np.arctan2(segment[:, 1] - center[1], segment[:, 0] - center[0]))
    middle = 0.5 * (angles[0] + angles[-1])
    mid = center + radius * np.array([np.cos(middle), np.sin(middle)])
    return {"type": "arc", "start": start.tolist(), "mid": mid.tolist(), "end": end.tolist()}


def _registered(
    pieces: list[Piece], vertices: np.ndarray, registry: SketchRegistry | None
) -> tuple[list[Piece], np.ndarray]:
    """Pieces and vertices with the registry's circles and points where they are near."""
    if registry is None:
        return pieces, vertices
    count = len(pieces)
    vertices = vertices.copy()
    pieces = [Piece(p.kind, p.first, p.last, p.center, p.radius) for p in pieces]
    for piece in pieces:
        if piece.kind == "arc" and piece.center is not None:
            piece.center, piece.radius = registry.circle(piece.center, piece.radius)
    registry.next_loop()
    for k in range(count):
        vertices[k] = registry.point(vertices[k])
    return pieces, vertices


def _curves(points: np.ndarray, pieces: list[Piece], vertices: np.ndarray) -> list[Curve]:
    curves: list[Curve] = []
    for position, piece in enumerate(pieces):
        start = vertices[position]
        end = vertices[(position + 1) % len(pieces)]
        if piece.kind == "line":
            curves.append({"type": "line", "start": start.tolist(), "end": end.tolist()})
        else:
            curves.append(_arc_curve(points, piece, start, end))
    return curves


def _sampled(curve: Curve, tolerance: float) -> np.ndarray:
    """Points along a curve close enough that the polyline through them lies within `tolerance` of it
    (at least 16 per arc or circle), so that judging a fit by that polyline does not count the
    sampling's own chords against a long arc."""
    if curve["type"] == "circle":
        radius, sweep = float(curve["radius"]), 2 * np.pi
    elif curve["type"] == "arc":
        _, radius, _, sweep = arc_angles(curve)
    else:
        return sample_curve(curve, 16)
    # a chord of angle a lies r (1 - cos(a / 2)) from its arc at most
    step = 2 * np.arccos(max(-1.0, 1.0 - tolerance / max(float(radius), 1e-300)))
    return sample_curve(curve, max(16, int(np.ceil(abs(float(sweep)) / max(step, 1e-6)))))


def _loop_deviation(curves: list[Curve], points: np.ndarray, tolerance: float) -> float:
    """Largest distance of the ring's vertices from the loop, and of the loop from the ring (the loop
    sampled to within `tolerance`)."""
    sampled = np.vstack([_sampled(c, tolerance) for c in curves])
    loop = LinearRing(sampled)
    ring = LinearRing(points)
    return float(max(shapely.hausdorff_distance(loop, ring), 0.0))


def _facing(normals: np.ndarray, outward: np.ndarray, config: RefineConfig) -> np.ndarray:
    """Which of the normals (N, 3) face the way `outward` ((2,) or (N, 2), unit, in the sketch
    plane) does."""
    cosine = normals[:, :2] @ outward if outward.ndim == 1 else np.einsum("ij,ij->i", normals[:, :2], outward)
    return cosine >= np.cos(np.radians(config.wall_refit_degrees))


def _refitted_line(start: np.ndarray, end: np.ndarray, walls: WallPoints, config: RefineConfig) -> Carrier | None:
    """("line", a point, the direction) fitted to the points along the chord start-end, or None."""
    reach, band = config.wall_refit_reach, walls.band(config)
    chord = end - start
    length = float(np.linalg.norm(chord))
    if length <= 2 * reach:
        return None
    direction = chord / length
    offsets = walls.points - start
    along = offsets @ direction
    across = offsets[:, 0] * direction[1] - offsets[:, 1] * direction[0]
    near = (along > reach) & (along < length - reach) & (np.abs(across) <= band)
    outward = walls.side * np.array([direction[1], -direction[0]])
    near[near] &= _facing(walls.normals[near], outward, config)
    if np.count_nonzero(near) < config.wall_refit_min_points:
        return None
    anchor, fitted = fit_line(walls.points[near])
    fitted = fitted if fitted @ direction >= 0 else -fitted
    # the refitted line stays within reach of the chord's ends
    for point in (start, end):
        offset = point - anchor
        if abs(offset[0] * fitted[1] - offset[1] * fitted[0]) > reach:
            return None
    return ("line", anchor, fitted)


def _sheet_line(start: np.ndarray, end: np.ndarray, walls: WallPoints, config: RefineConfig) -> Carrier | None:
    """("line", a point, the direction) along where a sheet's points end near the chord start-end, or
    None. Each half of the chord gives a point of the line: the points of the sheet within
    `sheet_edge_depth` bands inside the chord give its density (per unit distance across the chord),
    which turns the count of those beyond into how far past that depth the sheet reaches; the edge's
    own points are taken off (the thickness over the number of faces that cover the sheet, read from
    which way the inner points face). Noise that scatters the points across the edge leaves their count
    as it is, so the edge is found where it is, not where the outermost points lie."""
    sheet = walls.sheet
    assert sheet is not None
    reach, band = config.wall_refit_reach, walls.band(config)
    depth = config.sheet_edge_depth * band
    chord = end - start
    length = float(np.linalg.norm(chord))
    margin = max(reach, 2 * depth)  # points nearer the ends than this belong to a corner as well
    if length <= 2 * margin:
        return None
    direction = chord / length
    outward = walls.side * np.array([direction[1], -direction[0]])
    offsets = sheet.points - start
    along, past = offsets @ direction, offsets @ outward
    ends = []
    for low, high in ((margin, 0.5 * length), (0.5 * length, length - margin)):
        near = (along > low) & (along < high)
        edge = _sheet_edge(past[near], sheet.facing[near], sheet.thickness, depth, reach + band, config)
        if edge is None:
            return None
        ends.append(start + 0.5 * (low + high) * direction + edge * outward)
    fitted = ends[1] - ends[0]
    fitted = fitted / float(np.linalg.norm(fitted))
    for point in (start, end):
        offset = point - ends[0]
        if abs(offset[0] * fitted[1] - offset[1] * fitted[0]) > reach:
            return None
    return ("line", ends[0], fitted)


def _sheet_edge(past: np.ndarray, facing: np.ndarray, thickness: float, depth: float, limit: float,
                config: RefineConfig, radius: float = np.inf, outward: float = 1.0) -> float | None:
    """How far past a line (or a circle of `radius` whose outside lies `outward`, +1 or -1, of the
    sheet) the sheet's points end, from their distances `past` it and their normals along the axis
    (`facing`): those between `depth` and twice that inside give the density, those from `depth`
    inside to `limit` outside how far the sheet reaches. None where fewer than `wall_refit_min_points`
    lie inside or none of them faces up or down. Per unit distance past a circle, a ring of it holds
    area in proportion to its radius there."""
    inner_points = (past > -2 * depth) & (past <= -depth)
    inner = int(np.count_nonzero(inner_points))
    cosine = np.cos(np.radians(config.wall_refit_degrees))
    faces = [int(np.count_nonzero(inner_points & (facing >= cosine))),
             int(np.count_nonzero(inner_points & (facing <= -cosine)))]
    if inner < config.wall_refit_min_points or max(faces) == 0:
        return None
    beyond = int(np.count_nonzero((past > -depth) & (past <= limit)))
    edge = thickness * max(faces) / sum(faces)  # the edge's own points, over the faces' count
    if not np.isfinite(radius):
        return depth * (beyond / inner - 1.0) - edge

    def held(distance: float) -> float:
        return radius * distance + outward * distance**2 / 2

    # beyond / density = held(E) - held(-depth) + edge * (radius + outward * E), solved for E
    total = beyond * (held(-depth) - held(-2 * depth)) / inner + held(-depth) - edge * radius
    linear = outward * radius + edge
    discriminant = linear**2 + 2 * outward * total
    if discriminant < 0:
        return None
    return float(-linear + np.sign(linear) * np.sqrt(discriminant))


def _sheet_circle(
    center: np.ndarray, radius: float, start_angle: float, sweep: float, walls: WallPoints, config: RefineConfig
) -> Carrier | None:
    """("circle", centre, radius) through where a sheet's points end along the arc of `sweep` radians
    from `start_angle` (a full circle: sweep 2 pi), or None: `_sheet_line`'s count at three stations
    along it (six round a full circle), each giving a point of the circle."""
    sheet = walls.sheet
    assert sheet is not None
    reach, band = config.wall_refit_reach, walls.band(config)
    depth = config.sheet_edge_depth * band
    outward = walls.side * (1.0 if sweep > 0 else -1.0)
    if outward > 0 and radius <= 2 * depth:
        return None  # the inner count would reach across the centre
    offsets = sheet.points - center
    past = outward * (np.linalg.norm(offsets, axis=1) - radius)
    travelled = np.mod((np.arctan2(offsets[:, 1], offsets[:, 0]) - start_angle) * np.sign(sweep), 2 * np.pi)
    full = abs(abs(sweep) - 2 * np.pi) < 1e-9
    margin = 0.0 if full else max(reach, 2 * depth) / radius
    span = abs(sweep) - 2 * margin
    if span <= 0:
        return None
    stations = 6 if full else 3
    ends = []
    for station in range(stations):
        low, high = margin + span * station / stations, margin + span * (station + 1) / stations
        near = (travelled > low) & (travelled < high)
        edge = _sheet_edge(past[near], sheet.facing[near], sheet.thickness, depth, reach + band, config, radius,
                           outward)
        if edge is None:
            return None
        angle = start_angle + np.sign(sweep) * 0.5 * (low + high)
        ends.append(center + (radius + outward * edge) * np.array([np.cos(angle), np.sin(angle)]))
    fitted_center, fitted_radius = fit_circle(np.asarray(ends))
    if not np.isfinite(fitted_radius) or fitted_radius > config.max_arc_radius:
        return None
    if full:
        return _within_reach(center, radius, start_angle, sweep, fitted_center, float(fitted_radius), reach)
    # The arc's ends may lie past where the sheet's round meets the lines beside it (a smoothed outline
    # reaches round a fillet farther than the fillet does), so only its middle is held within reach.
    middle = center + radius * np.array([np.cos(start_angle + sweep / 2), np.sin(start_angle + sweep / 2)])
    if abs(np.linalg.norm(middle - fitted_center) - fitted_radius) > reach:
        return None
    return ("circle", fitted_center, float(fitted_radius))


def _within_reach(
    center: np.ndarray, radius: float, start_angle: float, sweep: float, fitted_center: np.ndarray,
    fitted_radius: float, reach: float,
) -> Carrier | None:
    """The refitted circle where it stays within reach of the arc at its ends and middle (a shallow
    arc's centre may move far where the arc itself moves a little), else None."""
    if abs(abs(sweep) - 2 * np.pi) < 1e-9:
        moved = np.linalg.norm(fitted_center - center) + abs(fitted_radius - radius)
        return ("circle", fitted_center, fitted_radius) if moved <= reach else None
    for angle in (start_angle, start_angle + sweep / 2, start_angle + sweep):
        point = center + radius * np.array([np.cos(angle), np.sin(angle)])
        if abs(np.linalg.norm(point - fitted_center) - fitted_radius) > reach:
            return None
    return ("circle", fitted_center, fitted_radius)


def _refitted_circle(
    center: np.ndarray, radius: float, start_angle: float, sweep: float, walls: WallPoints, config: RefineConfig
) -> Carrier | None:
    """("circle", centre, radius) fitted to the points along the arc of `sweep` radians from
    `start_angle` (a full circle: sweep 2 pi), or None. On measured points the radius is corrected
    for their noise: noise along the circle moves a point out by its square over twice the radius, so
    that a least-squares fit comes out that much too large."""
    reach, band = config.wall_refit_reach, walls.band(config)
    offsets = walls.points - center
    distances = np.linalg.norm(offsets, axis=1)
    near = np.abs(distances - radius) <= band
    full = abs(abs(sweep) - 2 * np.pi) < 1e-9
    if not full:
        margin = reach / max(radius, 1e-300)
        if abs(sweep) <= 2 * margin:
            return None
        angles = np.arctan2(offsets[:, 1], offsets[:, 0])
        travelled = np.mod((angles - start_angle) * np.sign(sweep), 2 * np.pi)
        near &= (travelled > margin) & (travelled < abs(sweep) - margin)
    radial = offsets[near] / np.maximum(distances[near], 1e-300)[:, None]
    # a counter-clockwise arc's right-hand side is away from its centre
    outward = walls.side * (1.0 if sweep > 0 else -1.0) * radial
    near[near] &= _facing(walls.normals[near], outward, config)
    if np.count_nonzero(near) < config.wall_refit_min_points:
        return None
    fitted_center, fitted_radius = fit_circle(walls.points[near])
    if not np.isfinite(fitted_radius) or fitted_radius > config.max_arc_radius or walls.noise > fitted_radius / 2:
        return None
    fitted_radius -= walls.noise**2 / (2 * fitted_radius)
    return _within_reach(center, radius, start_angle, sweep, fitted_center, float(fitted_radius), reach)


def _refitted_arc(
    center: np.ndarray, radius: float, start_angle: float, sweep: float, walls: WallPoints, config: RefineConfig
) -> Carrier | None:
    """The arc's circle refitted to a sheet's points where it is a sheet's, else to its wall points."""
    carrier = _sheet_circle(center, radius, start_angle, sweep, walls, config) if walls.sheet is not None else None
    return carrier or _refitted_circle(center, radius, start_angle, sweep, walls, config)


def _projected(point: np.ndarray, carrier: Carrier) -> np.ndarray:
    kind, anchor, value = carrier
    if kind == "line":
        return anchor + ((point - anchor) @ value) * value
    offset = point - anchor
    return anchor + value * offset / max(float(np.linalg.norm(offset)), 1e-300)


def _meeting(old: np.ndarray, before: Carrier | None, after: Carrier | None, config: RefineConfig) -> np.ndarray:
    """Where two refitted carriers (either None: not refitted) meet nearest the old vertex, within
    reach of it; where they do not meet there (tangent or nearly parallel curves), the middle of the
    old vertex's projections onto them; the old vertex where neither is within reach."""
    reach = config.wall_refit_reach
    carriers = [c for c in (before, after) if c is not None]
    found: list[np.ndarray] = []
    if len(carriers) == 2:
        (kind_a, a, u), (kind_b, b, v) = carriers
        if kind_a == "line" and kind_b == "line":
            if abs(u[0] * v[1] - u[1] * v[0]) >= np.sin(np.radians(config.meet_degrees)):
                crossing = line_intersection(a, u, b, v)
                found = [] if crossing is None else [crossing]
        elif kind_a == "line":
            found = line_circle_intersections(a, u, b, v)
        elif kind_b == "line":
            found = line_circle_intersections(b, v, a, u)
        else:
            found = circle_intersections(a, u, b, v)
    near = [point for point in found if np.linalg.norm(point - old) <= reach]
    if near:
        return min(near, key=lambda point: float(np.linalg.norm(point - old)))
    projections = [_projected(old, carrier) for carrier in carriers]
    projections = [point for point in projections if np.linalg.norm(point - old) <= reach]
    return np.mean(projections, axis=0) if projections else old


def _known(center: np.ndarray, radius: float, circles: Sequence[tuple[np.ndarray, float]]) -> bool:
    return any(radius == known_radius and np.array_equal(center, known) for known, known_radius in circles)


def refit_pieces(
    points: np.ndarray,
    pieces: list[Piece],
    vertices: np.ndarray,
    walls: WallPoints,
    config: RefineConfig,
    circles: Sequence[tuple[np.ndarray, float]] = (),
) -> tuple[list[Piece], np.ndarray]:
    """The pieces and their vertices (each piece's first) with every line and arc fitted again to the
    wall points along it, those within `wall_refit_reach` of its ends (rounded corners) left out, and
    each vertex where the refitted curves meet. An arc on one of `circles` (another sketch of the
    plane has it, refitted already) keeps it, so that the sketches sharing a wall still draw it alike."""
    count = len(pieces)
    carriers: list[Carrier | None] = []
    refitted: list[Piece] = []
    for position, piece in enumerate(pieces):
        start, end = vertices[position], vertices[(position + 1) % count]
        piece = Piece(piece.kind, piece.first, piece.last, piece.center, piece.radius)
        if piece.kind == "line":
            carrier = _sheet_line(start, end, walls, config) if walls.sheet is not None else None
            if carrier is None:
                carrier = _refitted_line(start, end, walls, config)
        elif _known(piece.center, piece.radius, circles):  # type: ignore[arg-type]
            assert piece.center is not None
            carrier = ("circle", piece.center, piece.radius)
        else:
            assert piece.center is not None
            segment = points[np.arange(piece.first, piece.last + 1) % len(points)]
            angles = np.unwrap(np.arctan2(segment[:, 1] - piece.center[1], segment[:, 0] - piece.center[0]))
            carrier = _refitted_arc(piece.center, piece.radius, angles[0], angles[-1] - angles[0], walls, config)
            if carrier is not None:
                piece.center, piece.radius = carrier[1], carrier[2]
        carriers.append(carrier)
        refitted.append(piece)
    moved = np.array([_meeting(vertices[k], carriers[k - 1], carriers[k], config) for k in range(count)])
    return refitted, moved


def fit_ring(
    points: np.ndarray, config: RefineConfig, registry: SketchRegistry | None = None, walls: WallPoints | None = None
) -> FittedLoop:
    """Curves for one counter-clockwise ring of a section polygon, with their relations; with `walls`
    (an input read as points), refitted to them where the loop still follows the ring."""
    points = clean_ring(points, config.min_edge)
    refit = walls is not None and config.wall_refit_reach > 0 and (len(walls.points) > 0 or walls.sheet is not None)
    fitted = fit_pieces(points, config, registry.known_circles if registry is not None else ())
    if isinstance(fitted, Piece):
        assert fitted.center is not None
        center, radius = fitted.center, fitted.radius
        known = registry.known_circles if registry is not None else ()
        carrier = (
            _refitted_arc(center, radius, 0.0, 2 * np.pi, walls, config)  # type: ignore[arg-type]
            if refit and not _known(center, radius, known)
            else None
        )
        if carrier is not None:
            center, radius = carrier[1], carrier[2]
        if registry is not None:
            center, radius = registry.circle(center, radius)
        return FittedLoop([{"type": "circle", "center": center.tolist(), "radius": float(radius)}])
    points, pieces = fitted
    plain = np.array([points[piece.first % len(points)] for piece in pieces])
    attempts = [(pieces, plain)]
    if refit:
        known = registry.known_circles if registry is not None else ()
        attempts.insert(0, refit_pieces(points, pieces, plain, walls, config, known))  # type: ignore[arg-type]
    lines = [i for i, piece in enumerate(pieces) if piece.kind == "line"]
    for trial, vertices in attempts:
        snapped, relations = snap_lines(vertices, lines, config)
        curves = _curves(points, *_registered(trial, snapped, registry))
        if relations and not _acceptable(curves, points, config):
            curves, relations = _curves(points, *_registered(trial, vertices, registry)), []
        if _acceptable(curves, points, config):
            break
    else:
        curves = polygon_curves(points)
        relations = []
    lengths = {
        i: float(np.linalg.norm(np.subtract(c["end"], c["start"]))) for i, c in enumerate(curves) if c["type"] == "line"
    }
    relations += equal_lengths(lengths, config)
    relations += tangent_relations(curves, config.snap_degrees)
    return FittedLoop(curves, relations)


# Points per arc (or spline) where a fitted loop is checked to be simple: a tiny arc (its radius a
# few hundred-thousandths of the part's size) that turns nearly a full turn at a corner comes back
# against its neighbour between the points of a coarser sampling, and OpenCascade finds the wire
# invalid, which fails the whole build.
SIMPLE_LOOP_SAMPLES = 64


def _acceptable(curves: list[Curve], points: np.ndarray, config: RefineConfig) -> bool:
    if any(
        np.linalg.norm(np.subtract(c["end"], c["start"])) < config.coordinate_grid
        for c in curves
        if c["type"] != "circle"
    ):
        return False
    sampled = np.vstack([sample_curve(c, SIMPLE_LOOP_SAMPLES)[:-1] for c in curves])
    if len(sampled) < 3 or not LinearRing(sampled).is_simple:
        return False
    deviation = _loop_deviation(curves, points, config.judge_sampling * config.section_fit_tolerance)
    return deviation <= 2 * config.section_fit_tolerance + config.tessellation_sagitta


def polygon_curves(points: np.ndarray) -> list[Curve]:
    """The ring as lines between its vertices (exact, and always a simple loop if the ring is)."""
    count = len(points)
    return [
        {"type": "line", "start": points[i].tolist(), "end": points[(i + 1) % count].tolist()} for i in range(count)
    ]


# ------------------------------------------------------------------------------------------- profiles


@dataclass
class FittedProfile:
    """Loops (program.json form) of a region with the relations among their curves."""

    loops: list[dict]
    relations: list[dict]


def fit_region(
    region: MultiPolygon, config: RefineConfig, registry: SketchRegistry | None = None, walls: WallPoints | None = None
) -> FittedProfile:
    """Loops of a region: each polygon's exterior (depth 0) and its holes (depth 1), all counter-
    clockwise, with relations as program.json records them ([loop, curve] pairs). `walls`: the input's
    oriented points in the region's frame, `side` as for its exteriors (see `fit_ring`)."""
    loops: list[dict] = []
    relations: list[dict] = []
    for polygon in region.geoms:
        polygon = orient(Polygon(polygon.exterior, polygon.interiors), 1.0)
        outer = len(loops)
        rings = [(np.asarray(polygon.exterior.coords), 0, None)]
        rings += [(np.asarray(hole.coords)[::-1], 1, outer) for hole in polygon.interiors]
        for coordinates, depth, parent in rings:
            facing = None if walls is None else walls if depth == 0 else walls.flipped()
            fitted = fit_ring(coordinates, config, registry, facing)
            position = len(loops)
            loops.append(
                {"depth": depth, "operation": "add" if depth == 0 else "cut", "parent": parent, "curves": fitted.curves}
            )
            for kind, members in fitted.relations:
                relations.append({"type": kind, "curves": [[position, m] for m in members]})
    relations += circle_relations(loops, config)
    return FittedProfile(loops, relations)
