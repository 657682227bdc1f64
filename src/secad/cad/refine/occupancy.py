"""Which points a program's solid holds, computed from its curves (no B-rep), to compare fits."""

from __future__ import annotations

from typing import Any

import numpy as np
import shapely
from shapely.geometry import MultiPolygon, Polygon

from secad.cad.curves import sample_curve
from secad.cad.program import boolean_tree, taper_offset


def loop_polygon(curves: list[dict[str, Any]], samples: int = 24) -> Polygon:
    points = np.vstack(
        [sample_curve(curve, samples)[:-1] if curve["type"] != "line" else [curve["start"]] for curve in curves]
    )
    if len(points) < 3:
        return Polygon()  # a loop of one or two lines (a sliver the conversion let through) encloses nothing
    polygon = Polygon(points)
    if not polygon.is_valid:
        polygon = shapely.make_valid(polygon)
        parts = [g for g in getattr(polygon, "geoms", [polygon]) if g.geom_type == "Polygon"]
        polygon = shapely.union_all(parts) if parts else Polygon()
    return polygon


def sketch_region(loops: list[dict[str, Any]]) -> shapely.Geometry:
    """The sketch region of a cylinder's loops: each even-depth loop minus its odd-depth children."""
    polygons = [loop_polygon(loop["curves"]) for loop in loops]
    pieces = []
    for position, loop in enumerate(loops):
        if loop["depth"] % 2 == 0:
            holes = [
                polygons[j] for j, other in enumerate(loops) if other.get("parent") == position and other["depth"] % 2
            ]
            pieces.append(
                shapely.difference(polygons[position], shapely.union_all(holes)) if holes else polygons[position]
            )
    return shapely.union_all(pieces) if pieces else MultiPolygon()


def tapered_inside(region: shapely.Geometry, planar: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """Which sketch points lie in the region moved outward by `offsets` (one per point; negative moves
    it inward): by their signed distance to its outline, so a reflex corner is rounded where a draft
    keeps it sharp (less than the offset off). Only points between the region moved by the least and
    by the most offset are measured; inside the one they are in, outside the other out."""
    inside = np.zeros(len(planar), dtype=bool)
    if not len(planar):
        return inside
    # (widened by a share of the offsets for the chords by which a buffer draws its rounded corners)
    margin = 0.02 * float(np.abs(offsets).max()) + 1e-12
    least, most = float(offsets.min()) - margin, float(offsets.max()) + margin
    surely, maybe = shapely.buffer(region, least), shapely.buffer(region, most)
    shapely.prepare(surely)
    shapely.prepare(maybe)
    inside = shapely.contains_xy(surely, planar[:, 0], planar[:, 1])
    band = np.flatnonzero(~inside & shapely.contains_xy(maybe, planar[:, 0], planar[:, 1]))
    if len(band):
        shapely.prepare(region)
        within = shapely.contains_xy(region, planar[band, 0], planar[band, 1])
        distance = shapely.distance(region.boundary, shapely.points(planar[band]))
        inside[band] = np.where(within, distance, -distance) >= -offsets[band]
    return inside


def cylinder_inside(cylinder: dict[str, Any], points: np.ndarray) -> np.ndarray:
    rotation = np.asarray(cylinder["rotation"], dtype=np.float64)
    local = (points - np.asarray(cylinder["origin"], dtype=np.float64)) @ rotation.T
    half_height = float(cylinder["half_height"])
    mask = np.abs(local[:, 2]) <= half_height
    indices = np.flatnonzero(mask)
    region = sketch_region(cylinder["loops"])
    mask[:] = False
    if len(indices) and not region.is_empty:
        offset = taper_offset(cylinder)
        if offset != 0.0:
            along = (local[indices, 2] + half_height) / (2.0 * half_height)
            mask[indices] = tapered_inside(region, local[indices, :2], offset * along)
        else:
            shapely.prepare(region)
            mask[indices] = shapely.contains_xy(region, local[indices, 0], local[indices, 1])
    return mask


def program_inside(program: dict[str, Any], points: np.ndarray) -> np.ndarray:
    """Boolean (M,): which points the program's solid holds (its boolean tree and trim box)."""
    points = np.asarray(points, dtype=np.float64)
    masks = {
        int(c.get("index", position)): cylinder_inside(c, points) for position, c in enumerate(program["cylinders"])
    }

    def evaluate(node: int | dict[str, Any]) -> np.ndarray:
        if isinstance(node, int):
            return masks.get(node, np.zeros(len(points), dtype=bool))
        operands = [evaluate(operand) for operand in node["operands"]]
        if node["operation"] == "union":
            return np.logical_or.reduce(operands) if operands else np.zeros(len(points), dtype=bool)
        result = operands[0].copy()
        for tool in operands[1:]:
            result &= ~tool
        return result

    inside = evaluate(boolean_tree(program)) if program["cylinders"] else np.zeros(len(points), dtype=bool)
    if "trim" in program:
        lower, upper = np.asarray(program["trim"]["min"]), np.asarray(program["trim"]["max"])
        inside &= np.all((points >= lower) & (points <= upper), axis=1)
    return inside


def occupancy_iou(inside_a: np.ndarray, inside_b: np.ndarray) -> float:
    """Intersection over union of two inside masks of the same points (1 where both are empty: they
    agree everywhere). The refinement compares its fits by it, and the evaluation scores models by it."""
    union = np.count_nonzero(inside_a | inside_b)
    return 1.0 if union == 0 else float(np.count_nonzero(inside_a & inside_b) / union)
