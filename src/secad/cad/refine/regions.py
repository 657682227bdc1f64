"""Regions of a sketch plane as shapely polygons: a section's chains of segments closed into a region,
booleans that fall back to a snapping grid where floating point fails, and the cleaning that drops
specks. `grid` is the snapping grid and `min_area` the smallest piece or hole kept (RefineConfig's
coordinate_grid and min_region_area)."""

from __future__ import annotations

import numpy as np
import shapely
from shapely.geometry import MultiPolygon, Polygon


def rings_to_region(
    segments: np.ndarray, grid: float, min_area: float, closing_gap: float, speck_share: float
) -> MultiPolygon:
    """The region that closed chains of 2D segments bound, by the even-odd rule (a section of a closed
    surface). A chain that does not close (a hole in the mesh) is closed when its ends lie within
    `closing_gap`; a ring enclosing less than `speck_share` x `min_area` is dropped before the rule (a
    larger one below `min_area` may still bound material beside its neighbours, and goes only after)."""
    snapped = np.round(segments / grid) * grid
    snapped = snapped[np.any(snapped[:, 0] != snapped[:, 1], axis=1)]
    if not len(snapped):
        return MultiPolygon()
    lines = shapely.line_merge(shapely.multilinestrings(shapely.linestrings(snapped)))
    parts = list(getattr(lines, "geoms", [lines]))
    rings: list[Polygon] = []
    for part in parts:
        coordinates = np.asarray(part.coords)
        if len(coordinates) < 3:
            continue
        gap = np.linalg.norm(coordinates[0] - coordinates[-1])
        if not np.allclose(coordinates[0], coordinates[-1]) and gap > closing_gap:
            continue
        polygon = Polygon(coordinates)
        if not polygon.is_valid:
            polygon = shapely.make_valid(polygon)
            polygon = shapely.union_all([g for g in getattr(polygon, "geoms", [polygon]) if g.geom_type == "Polygon"])
        if polygon.area > speck_share * min_area:
            rings.extend(g for g in getattr(polygon, "geoms", [polygon]) if g.geom_type == "Polygon")
    if not rings:
        return MultiPolygon()
    # even-odd: a ring inside an odd number of others bounds a hole
    rings.sort(key=lambda p: -p.area)
    tree = shapely.STRtree(rings)
    depth = np.zeros(len(rings), dtype=int)
    probes = [shapely.Point(r.exterior.coords[0]) for r in rings]
    for index, probe in enumerate(probes):
        for other in tree.query(probe, predicate="within"):
            if other != index and rings[other].area > rings[index].area:
                depth[index] += 1
    # the rings at depth k enclose those at depth k + 1: material is (E0 - E1) + (E2 - E3) + ...
    layers = [
        shapely.union_all([r for r, d in zip(rings, depth, strict=True) if d == k]) for k in range(depth.max() + 1)
    ]
    layers.append(Polygon())
    pieces = [overlay("difference", layers[k], layers[k + 1], grid) for k in range(0, len(layers) - 1, 2)]
    return clean_region(overlay("union", pieces, None, grid), grid, min_area)


def overlay(operation: str, first: shapely.Geometry, second: shapely.Geometry | None, grid: float) -> shapely.Geometry:
    """A boolean of polygons ("intersection", "difference" or "union"; `first` a list for a union of
    many) in floating point, or snapped to the grid where floating point fails (GEOS raises)."""
    function = {"intersection": shapely.intersection, "difference": shapely.difference}.get(operation)
    try:
        return shapely.union_all(first) if function is None else function(first, second)
    except shapely.errors.GEOSException:
        if function is None:
            return shapely.union_all(first, grid_size=grid)
        return function(first, second, grid_size=grid)


def clean_region(region: shapely.Geometry, grid: float, min_area: float) -> MultiPolygon:
    """The polygons of a geometry, valid, without pieces or holes below `min_area`."""
    if region is None or region.is_empty:
        return MultiPolygon()
    if not region.is_valid:
        region = shapely.set_precision(shapely.make_valid(region), grid)
    polygons = [g for g in getattr(region, "geoms", [region]) if g.geom_type == "Polygon" and g.area >= min_area]
    kept = []
    for polygon in polygons:
        holes = [h for h in polygon.interiors if Polygon(h).area >= min_area]
        kept.append(Polygon(polygon.exterior, holes))
    return MultiPolygon(kept) if kept else MultiPolygon()
