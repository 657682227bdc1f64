"""Profiles from cross-sections: the input cut into slabs between its cap planes along an axis.

Between two consecutive cap planes perpendicular to an axis, an extruded part's section only changes
where faces that are neither caps nor walls (a hole drilled across, a slanted face) pass. Each slab
gets the region present at every height in it (what an extrusion over the slab may fill without
over-filling) and the region present at some height (what an extrusion must fill to leave nothing out).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from shapely.geometry import MultiPolygon, Polygon, box

from secad.cad.refine.axes import Axis
from secad.cad.refine.config import RefineConfig
from secad.cad.refine.regions import clean_region, overlay
from secad.cad.refine.surface import Surface


@dataclass
class Slab:
    """The input between two cap planes along an axis."""

    low: float
    high: float
    intersection: MultiPolygon  # present at every section height
    union: MultiPolygon  # present at some section height
    heights: list[float] = field(default_factory=list)  # where it was sectioned

    @property
    def prismatic(self) -> bool:
        return len(self.heights) == 1


@dataclass
class Decomposition:
    """The slabs of the input along one axis, bottom to top."""

    axis: Axis
    slabs: list[Slab]
    frame_box: Polygon  # the input's bounding rectangle in the sketch plane, grown by a margin

    @property
    def levels(self) -> np.ndarray:
        return np.array([self.slabs[0].low] + [slab.high for slab in self.slabs])


def slab_levels(surface: Surface, axis: Axis, config: RefineConfig) -> np.ndarray:
    """The slab boundaries: the input's extent along the axis and its cap planes between. An end of the
    extent with a cap plane within `end_cap_distance` is that plane (a scan's noise reaches past its caps)."""
    low, high = surface.extent(axis.normal)
    heights = [
        level.height for level in surface.cap_levels(axis.normal, config.face_axis_degrees, config.level_tolerance)
    ]
    if heights:
        ends = (
            min(heights) if min(heights) - low < config.end_cap_distance else low,
            max(heights) if high - max(heights) < config.end_cap_distance else high,
        )
        if ends[1] - ends[0] >= config.min_slab:
            low, high = ends
    inner = sorted(h for h in heights if low + config.min_slab < h < high - config.min_slab)
    levels = [low]
    for height in inner:
        if height - levels[-1] >= config.min_slab:
            levels.append(height)
    if high - levels[-1] < config.min_slab and len(levels) > 1:
        levels.pop()
    levels.append(high)
    return np.asarray(levels)


def section_heights(
    low: float, high: float, spans: np.ndarray, features: np.ndarray, config: RefineConfig
) -> list[float]:
    """Where to section a slab: its middle if no slanted face crosses it, else just inside both ends
    and at the slanted faces' corners in between (at most `max_section_heights`)."""
    crossing = (spans[:, 0] < high - config.section_inset) & (spans[:, 1] > low + config.section_inset)
    if not crossing.any():
        return [0.5 * (low + high)]
    inset = min(config.section_inset, 0.25 * (high - low))
    inner = features[(features > low + inset) & (features < high - inset)]
    budget = config.max_section_heights - 2
    if len(inner) > budget:
        inner = inner[np.linspace(0, len(inner) - 1, budget).round().astype(int)]
    # a section through a vertex is ambiguous: step off by a little
    nudged = [
        h + 0.5 * config.section_inset if h + config.section_inset < high else h - 0.5 * config.section_inset
        for h in inner
    ]
    return [low + inset, *nudged, high - inset]


def _sectioned(
    surface: Surface, axis: Axis, levels: np.ndarray, spans: np.ndarray, features: np.ndarray, config: RefineConfig
) -> list[Slab]:
    """The slabs between consecutive levels with their sections."""
    plans = [section_heights(lo, hi, spans, features, config) for lo, hi in zip(levels[:-1], levels[1:], strict=True)]
    flat = np.array([h for plan in plans for h in plan])
    sections = surface.sections(axis.frame, flat, config)
    slabs = []
    position = 0
    for (low, high), plan in zip(zip(levels[:-1], levels[1:], strict=True), plans, strict=True):
        parts = sections[position : position + len(plan)]
        position += len(plan)
        if len(parts) == 1:
            inter = union = parts[0]
        else:
            inter = parts[0]
            for part in parts[1:]:
                inter = clean_region(
                    overlay("intersection", inter, part, config.coordinate_grid),
                    config.coordinate_grid,
                    config.min_region_area,
                )
            union = overlay("union", parts, None, config.coordinate_grid)
        inter = clean_region(inter, config.coordinate_grid, config.min_region_area)
        union = clean_region(union, config.coordinate_grid, config.min_region_area)
        if len(plan) > 1 and union.area - inter.area <= config.section_change * union.length:
            middle = len(plan) // 2
            parts[middle] = clean_region(parts[middle], config.coordinate_grid, config.min_region_area)
            slabs.append(Slab(float(low), float(high), parts[middle], parts[middle], [plan[middle]]))
            continue
        slabs.append(Slab(float(low), float(high), inter, union, plan))
    return slabs


def decompose(surface: Surface, axis: Axis, config: RefineConfig) -> Decomposition | None:
    """The slabs along an axis with their sections; None when its cap planes make more than `max_slabs`.

    A slab whose section changes much within it (a tapered wall, a slanted face: what is present at
    every height differs from what is present at some height by more than `subdivide_mismatch` of the
    latter) is cut into thinner slabs, so that a staircase of extrusions can follow it: into
    `subdivisions` each, or, where that would make more than `max_slabs`, into as many as the slabs
    left over allow (see `subdivision_counts`)."""
    levels = slab_levels(surface, axis, config)
    if len(levels) - 1 > config.max_slabs:
        return None
    spans = surface.slanted_spans(axis.normal, config.face_axis_degrees)
    features = surface.feature_levels(axis.normal, config.face_axis_degrees)
    coarse = _sectioned(surface, axis, levels, spans, features, config)
    mismatches = []
    for slab in coarse:
        mismatch = slab.union.area - slab.intersection.area
        thick = slab.high - slab.low >= config.subdivisions * config.min_slab * config.min_subdivision_slabs
        changes = not slab.prismatic and thick and mismatch > config.subdivide_mismatch * max(slab.union.area, 1e-12)
        mismatches.append(mismatch if changes else 0.0)
    counts = subdivision_counts(np.asarray(mismatches), config.subdivisions, config.max_slabs)
    slabs = []
    for slab, count in zip(coarse, counts, strict=True):
        if count > 1:
            finer = np.linspace(slab.low, slab.high, count + 1)
            slabs.extend(_sectioned(surface, axis, finer, spans, features, config))
        else:
            slabs.append(slab)
    corners = np.array(
        [[x, y, z] for x in surface.bounds[:, 0] for y in surface.bounds[:, 1] for z in surface.bounds[:, 2]]
    )
    planar = corners @ axis.frame[:2].T
    frame_box = box(*(planar.min(axis=0) - config.frame_margin), *(planar.max(axis=0) + config.frame_margin))
    return Decomposition(axis, slabs, frame_box)


def subdivision_counts(mismatches: np.ndarray, most: int, max_slabs: int) -> np.ndarray:
    """Into how many slabs to cut each slab whose section changes within it by `mismatches` (an area;
    0 for a slab to keep whole), at most `most` each and `max_slabs` in all.

    A staircase of n steps over a slab leaves about mismatch / n of it unfollowed, so each further step
    goes to the slab where it follows the most, mismatch / (n (n + 1)); where the budget allows, every
    changing slab gets `most` steps."""
    counts = np.ones(len(mismatches), dtype=np.int64)
    changing = mismatches > 0
    spare = max_slabs - len(mismatches)
    if spare >= int(changing.sum()) * (most - 1):
        counts[changing] = most
        return counts
    for _ in range(max(spare, 0)):
        gains = np.where(changing & (counts < most), mismatches / (counts * (counts + 1)), 0.0)
        best = int(np.argmax(gains))
        if gains[best] <= 0.0:
            break
        counts[best] += 1
    return counts


def range_intersection(
    decomposition: Decomposition, first: int, last: int, grid: float, min_area: float
) -> MultiPolygon:
    """The region present in every slab first..last (inclusive)."""
    region = decomposition.slabs[first].intersection
    for slab in decomposition.slabs[first + 1 : last + 1]:
        region = clean_region(overlay("intersection", region, slab.intersection, grid), grid, min_area)
    return region


def range_union(decomposition: Decomposition, first: int, last: int, grid: float, min_area: float) -> MultiPolygon:
    """The region present in some slab first..last (inclusive)."""
    parts = [slab.union for slab in decomposition.slabs[first : last + 1]]
    return clean_region(overlay("union", parts, None, grid), grid, min_area)


def range_complement(decomposition: Decomposition, first: int, last: int, grid: float, min_area: float) -> MultiPolygon:
    """The empty region of every slab first..last (inclusive), within the bounding rectangle."""
    union = range_union(decomposition, first, last, grid, min_area)
    return clean_region(overlay("difference", decomposition.frame_box, union, grid), grid, min_area)
