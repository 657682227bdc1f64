"""Closed contours of a sketch, with their nesting, from its signed distance field.

The sketch SDF is sampled on a square grid over the region that the unit cube projects to on the
sketch plane; OpenCV's `findContours` (RETR_TREE, CHAIN_APPROX_TC89_L1, the Teh-Chin approximation
the paper names) gives the loops and their hierarchy. Contour vertices lie on pixel centres, up to
a pixel off the zero level; each loop is resampled densely and every point is moved onto the zero
level of the SDF by Newton steps along its gradient, so the loops are accurate to far below a pixel.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.ndimage import maximum_filter

from secad.shape_field import SketchSDF, world_to_box

UNIT_CUBE_CORNERS = np.array(
    [[x, y, z] for x in (-0.5, 0.5) for y in (-0.5, 0.5) for z in (-0.5, 0.5)], dtype=np.float64
)


@dataclass
class SketchGrid:
    """A sketch SDF sampled at pixel centres: values[row, col] at (x0 + (col+0.5)·pixel, y0 + (row+0.5)·pixel)."""

    values: np.ndarray  # (N, N) float64
    origin: np.ndarray  # (2,) lower-left corner x0, y0 of the square
    pixel: float  # side of one pixel

    @property
    def size(self) -> int:
        """Samples per side."""
        return int(self.values.shape[0])

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """(left, right, bottom, top), for plotting."""
        side = self.pixel * self.size
        return (self.origin[0], self.origin[0] + side, self.origin[1], self.origin[1] + side)

    def pixel_to_sketch(self, cols_rows: np.ndarray) -> np.ndarray:
        """(col, row) pixel coordinates (M, 2) -> sketch-plane points."""
        return self.origin + (np.asarray(cols_rows, dtype=np.float64) + 0.5) * self.pixel

    def inside(self, points: np.ndarray) -> np.ndarray:
        """Whether sketch points fall in a pixel whose sample is inside (s < 0); outside the grid: no."""
        cols_rows = np.floor((np.asarray(points) - self.origin) / self.pixel).astype(np.int64)
        in_grid = np.all((cols_rows >= 0) & (cols_rows < self.size), axis=1)
        result = np.zeros(len(points), dtype=bool)
        cols, rows = cols_rows[in_grid, 0], cols_rows[in_grid, 1]
        result[in_grid] = self.values[rows, cols] < 0
        return result


@dataclass
class Loop:
    """One closed contour: dense points on the zero level, counter-clockwise, without repeating the first."""

    points: np.ndarray  # (M, 2) sketch-plane coordinates
    depth: int  # 0 outer boundary, 1 hole, 2 island in a hole, ...
    parent: int | None  # index of the enclosing loop in the same list
    area: float  # enclosed area, positive


def projected_square(quaternion: np.ndarray, center: np.ndarray, margin: float = 0.0) -> tuple[np.ndarray, float]:
    """Lower-left corner and side of the square, centred on the projection of the unit cube onto the
    box's sketch plane, that holds that projection (plus `margin` on each side)."""
    corners = world_to_box(UNIT_CUBE_CORNERS, quaternion, center)[:, :2]
    low, high = corners.min(axis=0), corners.max(axis=0)
    middle = (low + high) / 2
    side = float((high - low).max()) + 2 * margin
    return middle - side / 2, side


def sample_sketch(
    sketch_sdf: SketchSDF,
    origin: np.ndarray,
    side: float,
    resolution: int,
    *,
    coarse_step: int = 1,
    slope_factor: float | None = None,
) -> SketchGrid:
    """The sketch SDF at the pixel centres of a resolution^2 grid over the square at `origin` with side
    `side`: every pixel evaluated when `coarse_step` is 1.

    With a larger `coarse_step`, every coarse_step-th pixel centre is evaluated first. A cell between
    four of them is evaluated pixel by pixel only where the zero level may pass through it: where its
    corners differ in sign, or where the smallest |s| at a corner is within `slope_factor` times the
    local slope (the steepest change between neighbouring corners around the cell) times the cell's
    diagonal. Elsewhere the cell's values are interpolated bilinearly: their sign is the corners', and
    only the sign decides the contours. The network is evaluated at the part's boundary, a band a few
    pixels wide, rather than over the whole square; the sign matches the exhaustive grid wherever the
    field changes no faster than slope_factor times its slope between corners."""
    pixel = side / resolution
    centres = np.asarray(origin, dtype=np.float64)[None, :] + (np.arange(resolution)[:, None] + 0.5) * pixel

    def evaluate(rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
        points = np.stack([centres[cols.ravel(), 0], centres[rows.ravel(), 1]], axis=1)  # rows follow y, columns x
        values = np.asarray(sketch_sdf(points), dtype=np.float64).reshape(rows.shape)
        return np.where(np.isfinite(values), values, 1.0)  # a NaN is no evidence of material

    knots = np.unique(np.r_[np.arange(0, resolution, max(coarse_step, 1)), resolution - 1])
    if coarse_step <= 1 or len(knots) < 3:
        rows, cols = np.meshgrid(np.arange(resolution), np.arange(resolution), indexing="ij")
        return SketchGrid(values=evaluate(rows, cols), origin=np.asarray(origin, dtype=np.float64), pixel=pixel)
    if slope_factor is None or not slope_factor > 0:
        raise ValueError(f"coarse sampling (step {coarse_step}) needs a positive slope_factor, not {slope_factor}")

    knot_rows, knot_cols = np.meshgrid(knots, knots, indexing="ij")
    coarse = evaluate(knot_rows, knot_cols)
    gaps = np.diff(knots) * pixel
    along_x = np.abs(np.diff(coarse, axis=1)) / gaps[None, :]  # (K, K-1)
    along_y = np.abs(np.diff(coarse, axis=0)) / gaps[:, None]  # (K-1, K)
    cell_slope = np.maximum(np.maximum(along_x[:-1], along_x[1:]), np.maximum(along_y[:, :-1], along_y[:, 1:]))
    local_slope = maximum_filter(cell_slope, size=3, mode="nearest")
    corners = np.stack([coarse[:-1, :-1], coarse[:-1, 1:], coarse[1:, :-1], coarse[1:, 1:]])
    diagonal = np.hypot(gaps[:, None], gaps[None, :])
    crossed = (corners < 0).any(axis=0) & (corners >= 0).any(axis=0)
    near = crossed | (np.abs(corners).min(axis=0) <= slope_factor * local_slope * diagonal)

    # each pixel's cell and its position in it, the same along rows and columns
    index = np.arange(resolution)
    cell = np.clip(np.searchsorted(knots, index, side="right") - 1, 0, len(knots) - 2)
    t = (index - knots[cell]) / (knots[cell + 1] - knots[cell])
    low, high = np.ix_(cell, cell), np.ix_(cell + 1, cell + 1)
    values = (
        (1 - t)[:, None] * (1 - t)[None, :] * coarse[low]
        + (1 - t)[:, None] * t[None, :] * coarse[cell][:, cell + 1]
        + t[:, None] * (1 - t)[None, :] * coarse[cell + 1][:, cell]
        + t[:, None] * t[None, :] * coarse[high]
    )
    rows, cols = np.nonzero(near[low])
    if len(rows):
        values[rows, cols] = evaluate(rows, cols)
    return SketchGrid(values=values, origin=np.asarray(origin, dtype=np.float64), pixel=pixel)


def signed_area(points: np.ndarray) -> float:
    """Shoelace area of a closed polygon (M, 2): positive when it runs counter-clockwise."""
    x, y = points[:, 0], points[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))


def crosses_itself(points: np.ndarray) -> bool:
    """Whether the closed polyline through `points` has two non-adjacent edges that cross or touch."""
    corners = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    # repeated corners (one curve's end is the next one's start) would make neighbours look apart
    step = np.linalg.norm(corners - np.roll(corners, 1, axis=0), axis=1)
    corners = corners[step > 1e-12 * max(1.0, float(np.abs(corners).max(initial=0.0)))]
    count = len(corners)
    if count < 4:
        return False
    starts, ends = corners, np.roll(corners, -1, axis=0)

    def side(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
        # the sign of the cross product (b - a) x (c - a), broadcast over pairs of edges
        cross = (b[..., 0] - a[..., 0]) * (c[..., 1] - a[..., 1]) - (b[..., 1] - a[..., 1]) * (c[..., 0] - a[..., 0])
        return np.sign(cross)

    everything = np.arange(count)
    for first in range(0, count, 256):  # blocks of edges keep the arrays of pairs small
        rows = everything[first : first + 256]
        a, b = starts[rows][:, None], ends[rows][:, None]
        c, d = starts[None], ends[None]
        crossing = (side(a, b, c) * side(a, b, d) <= 0) & (side(c, d, a) * side(c, d, b) <= 0)
        # collinear edges give zero signs wherever they are, so their boxes must overlap as well
        crossing &= (np.minimum(a[..., 0], b[..., 0]) <= np.maximum(c[..., 0], d[..., 0])) & (
            np.minimum(c[..., 0], d[..., 0]) <= np.maximum(a[..., 0], b[..., 0])
        )
        crossing &= (np.minimum(a[..., 1], b[..., 1]) <= np.maximum(c[..., 1], d[..., 1])) & (
            np.minimum(c[..., 1], d[..., 1]) <= np.maximum(a[..., 1], b[..., 1])
        )
        gap = (everything[None] - rows[:, None]) % count
        crossing &= (gap > 1) & (gap < count - 1)  # an edge meets its two neighbours at shared corners
        if crossing.any():
            return True
    return False


def resample_closed(points: np.ndarray, spacing: float) -> np.ndarray:
    """Points at equal arc-length steps of about `spacing` along a closed polyline."""
    closed = np.vstack([points, points[:1]])
    lengths = np.linalg.norm(np.diff(closed, axis=0), axis=1)
    total = float(lengths.sum())
    if total <= 0:
        return points[:1]
    count = max(int(np.ceil(total / spacing)), 8)
    cumulative = np.concatenate([[0.0], np.cumsum(lengths)])
    targets = np.linspace(0.0, total, count, endpoint=False)
    x = np.interp(targets, cumulative, closed[:, 0])
    y = np.interp(targets, cumulative, closed[:, 1])
    return np.stack([x, y], axis=1)


def project_to_zero_level(sketch_sdf: SketchSDF, points: np.ndarray, pixel: float, iterations: int = 6) -> np.ndarray:
    """Move points onto s = 0 by Newton steps along the finite-difference gradient, each step at most
    two pixels; points where the field is flat (a clamped or broken SDF) stay where they are."""
    points = np.array(points, dtype=np.float64)
    step_size = 0.05 * pixel
    offsets = np.array([[step_size, 0.0], [-step_size, 0.0], [0.0, step_size], [0.0, -step_size]])
    for _ in range(iterations):
        stacked = np.concatenate([points] + [points + offset for offset in offsets])
        values = np.asarray(sketch_sdf(stacked), dtype=np.float64).reshape(5, len(points))
        value = values[0]
        gradient = np.stack([values[1] - values[2], values[3] - values[4]], axis=1) / (2 * step_size)
        norm_squared = np.sum(gradient**2, axis=1)
        usable = (norm_squared > 1e-6) & np.isfinite(value) & np.all(np.isfinite(gradient), axis=1)
        step = np.zeros_like(points)
        step[usable] = -(value[usable] / norm_squared[usable])[:, None] * gradient[usable]
        length = np.linalg.norm(step, axis=1)
        too_long = length > 2 * pixel
        step[too_long] *= (2 * pixel / length[too_long])[:, None]
        points += step
        if np.all(length[usable] < 1e-4 * pixel) if usable.any() else True:
            break
    return points


def _projected_if_simple(sketch_sdf: SketchSDF, points: np.ndarray, pixel: float, iterations: int) -> np.ndarray:
    """The loop projected onto s = 0, unless the projection makes it cross itself where it did not.

    Across a part thinner than a pixel or two the projection can pull the two sides of the loop
    past each other (a thin wall). OpenCascade rejects such a wire, or
    ShapeFix repairs it into a solid its booleans and mesher then get wrong, so the pixel contour,
    simple but up to a pixel off, is kept instead."""
    projected = project_to_zero_level(sketch_sdf, points, pixel, iterations=iterations)
    if crosses_itself(projected) and not crosses_itself(points):
        return points
    return projected


def _drop_close_points(points: np.ndarray, minimum: float) -> np.ndarray:
    keep = [0]
    for i in range(1, len(points)):
        if np.linalg.norm(points[i] - points[keep[-1]]) >= minimum:
            keep.append(i)
    if len(keep) > 1 and np.linalg.norm(points[keep[-1]] - points[keep[0]]) < minimum:
        keep.pop()
    return points[keep]


def extract_loops(
    sketch_sdf: SketchSDF,
    grid: SketchGrid,
    min_area: float,
    refine: bool = True,
) -> list[Loop]:
    """The loops of s < 0 on the grid, nested by depth, without those smaller than `min_area` (nor
    anything inside those); parents come before their children in the list."""
    mask = np.pad((grid.values < 0).astype(np.uint8), 1)  # a closed border so every loop closes
    contours, hierarchy = cv2.findContours(mask, cv2.RETR_TREE, cv2.CHAIN_APPROX_TC89_L1)
    if hierarchy is None or not contours:
        return []
    links = hierarchy[0]  # per contour: next, previous, first child, parent

    loops: list[Loop] = []
    kept_index: dict[int, int] = {}

    def depth_of(i: int) -> int:
        depth = 0
        while links[i][3] >= 0:
            i = int(links[i][3])
            depth += 1
        return depth

    order = sorted(range(len(contours)), key=depth_of)  # parents first
    for i in order:
        parent = int(links[i][3])
        if parent >= 0 and parent not in kept_index:
            continue  # inside a dropped speck
        pixel_points = contours[i][:, 0, :].astype(np.float64) - 1.0  # undo the padding
        points = grid.pixel_to_sketch(pixel_points)
        if len(points) < 3:
            # a one- or two-pixel speck, or a one-pixel-wide line: nothing to extrude
            continue
        if refine:
            points = resample_closed(points, 0.5 * grid.pixel)
            points = _projected_if_simple(sketch_sdf, points, grid.pixel, iterations=6)
            points = _drop_close_points(points, 0.25 * grid.pixel)
            points = resample_closed(points, 0.75 * grid.pixel)
            points = _projected_if_simple(sketch_sdf, points, grid.pixel, iterations=3)
        if len(points) < 3:
            continue
        area = signed_area(points)
        if abs(area) < min_area:
            continue
        if area < 0:
            points = points[::-1].copy()
        kept_index[i] = len(loops)
        loops.append(
            Loop(
                points=points,
                depth=depth_of(i),
                parent=kept_index[parent] if parent >= 0 else None,
                area=abs(area),
            )
        )
    return loops
