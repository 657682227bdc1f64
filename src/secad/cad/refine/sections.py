"""Profiles from cross-sections: the input cut into slabs between its cap planes along an axis.

Between two consecutive cap planes perpendicular to an axis, an extruded part's section only changes
where faces that are neither caps nor walls (a hole drilled across, a slanted face) pass. Each slab
gets the region present at every height in it (what an extrusion over the slab may fill without
over-filling) and the region present at some height (what an extrusion must fill to leave nothing out).
Where a piece of a slab's section, or a hole in it, grows or shrinks as one offset of itself along
the slab (a cone, a drafted wall), it is also a `Taper`: one drafted extrusion instead of a staircase.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import shapely
from shapely.geometry import LinearRing, MultiPolygon, Polygon, box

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
    sections: list[MultiPolygon] = field(default_factory=list)  # the sections at those heights

    @property
    def prismatic(self) -> bool:
        return len(self.heights) == 1


@dataclass
class Taper:
    """A region whose outline moves outward by `rate` per unit of height between `low` and `high` (a
    drafted wall, a cone): material of the sections ("add") or a hole in them ("cut"). A drafted ring
    (a shell whose inner wall drafts otherwise than its outer one) is the material within its outer
    outline less a `hole` drafted at its own `hole_rate`: an extrusion and a cut."""

    operation: str
    low: float
    high: float
    profile: Polygon  # the region at `low`
    rate: float
    fitted: tuple[float, float]  # the heights whose sections it was fitted to
    hole: Polygon | None = None  # a drafted ring's hole at `low`
    hole_rate: float = 0.0
    top: Polygon | None = None  # the section it was fitted to at fitted[1] (its hole's, for a ring's hole)
    hole_top: Polygon | None = None


@dataclass
class Decomposition:
    """The slabs of the input along one axis, bottom to top."""

    axis: Axis
    slabs: list[Slab]
    frame_box: Polygon  # the input's bounding rectangle in the sketch plane, grown by a margin
    tapers: list[Taper] = field(default_factory=list)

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
            slabs.append(Slab(float(low), float(high), parts[middle], parts[middle], [plan[middle]], [parts[middle]]))
            continue
        slabs.append(Slab(float(low), float(high), inter, union, plan, list(parts)))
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
    corners = np.array(
        [[x, y, z] for x in surface.bounds[:, 0] for y in surface.bounds[:, 1] for z in surface.bounds[:, 2]]
    )
    planar = corners @ axis.frame[:2].T
    frame_box = box(*(planar.min(axis=0) - config.frame_margin), *(planar.max(axis=0) + config.frame_margin))
    slabs: list[Slab] = []
    whole: list[Taper] = []  # over a slab between cap planes
    steps: list[Taper] = []  # over a step of a curved wall: a chord of its profile
    for slab, count, mismatch in zip(coarse, counts, mismatches, strict=True):
        # a slab whose section changes by less than `subdivide_mismatch` is left to the steps it has
        if config.tapers and not slab.prismatic and mismatch > 0.0:
            whole.extend(slab_tapers(slab, frame_box, config))
        if count > 1:
            finer = _sectioned(surface, axis, np.linspace(slab.low, slab.high, count + 1), spans, features, config)
            slabs.extend(finer)
            for step in finer:
                if config.tapers and not step.prismatic:
                    steps.extend(slab_tapers(step, frame_box, config))
        else:
            slabs.append(slab)
    tapers = continued_tapers(whole, np.array([coarse[0].low] + [slab.high for slab in coarse]), config) + steps
    return Decomposition(axis, slabs, frame_box, tapers)


def _single(region: shapely.Geometry) -> Polygon | None:
    polygons = [g for g in getattr(region, "geoms", [region]) if g.geom_type == "Polygon" and not g.is_empty]
    return polygons[0] if len(polygons) == 1 else None


def fitted_rate(
    parts: list[Polygon], heights: np.ndarray, tolerance: float, residual: float, point_residual: float
) -> float | None:
    """The rate at which the first part's outline moves outward with height to give the last (a mitred
    offset of it: their difference in area over their mean perimeter), or None where the parts change
    in another way: where some part lies further than `tolerance` (mean distance along its outline)
    or than `residual` times its distance to the first part off the offset first part, where some
    point of the last part's outline lies further than `tolerance` or `point_residual` times the
    distance the offset moves it (every edge of a drafted wall moves: a cylinder sectioned across
    its axis narrows like a draft along its sides while the ends of its outline stay put), or
    where the last differs from the first by no more than `tolerance`. The end sections set the
    rate: they lie next to the wall's edges, where a tessellation has its vertices, and sections
    between cut its triangles deeper inside a curved wall."""
    first, last = parts[0], parts[-1]
    length = 0.5 * (first.length + last.length)
    if shapely.symmetric_difference(first, last).area / length <= tolerance:
        return None
    rate = (last.area - first.area) / length / float(heights[-1] - heights[0])
    for part, height in zip(parts[1:], heights[1:], strict=True):
        length = 0.5 * (first.length + part.length)
        upright = shapely.symmetric_difference(first, part).area / length
        offset = shapely.buffer(first, rate * float(height - heights[0]), join_style="mitre", mitre_limit=10.0)
        if shapely.symmetric_difference(offset, part).area / length > max(tolerance, residual * upright):
            return None
    # the last part's points only (`offset` is the first moved to it): it has moved farthest, and
    # nearer the first the sections' noise is as large as the motion
    moved = abs(rate * float(heights[-1] - heights[0]))
    if shapely.hausdorff_distance(offset, last) > max(tolerance, point_residual * moved):
        return None
    return rate


def _folds(polygon: Polygon, offset: float) -> bool:
    """Whether moving the polygon's outline outward by `offset` (a mitred offset, as a drafted
    extrusion's top) folds one of its edges over or makes a ring cross itself: no extrusion has
    such a top."""
    for ring, outward in [(polygon.exterior, offset)] + [(hole, -offset) for hole in polygon.interiors]:
        points = np.asarray(ring.coords)[:-1]
        if LinearRing(points).is_ccw is False:
            points = points[::-1]
        edges = np.roll(points, -1, axis=0) - points
        lengths = np.linalg.norm(edges, axis=1)
        if np.any(lengths <= 0.0):
            return True
        normals = np.column_stack([edges[:, 1], -edges[:, 0]]) / lengths[:, None]  # outward of a ccw ring
        before = np.roll(normals, 1, axis=0)  # the edge ending at each vertex
        bend = 1.0 + np.einsum("ij,ij->i", before, normals)
        if np.any(bend <= 1e-9):
            return True  # an edge that turns back on itself has no mitre
        moved = points + outward * (before + normals) / bend[:, None]
        shifted = np.roll(moved, -1, axis=0) - moved
        if np.any(np.einsum("ij,ij->i", shifted, edges) <= 0.0) or not LinearRing(moved).is_simple:
            return True
    return False


def _taper_rate(parts: list[Polygon], heights: np.ndarray, config: RefineConfig) -> float | None:
    """`fitted_rate` at the tolerances of `config` (its taper_* fields and tessellation sagitta)."""
    tolerance = config.taper_tolerance * config.tessellation_sagitta
    return fitted_rate(parts, heights, tolerance, config.taper_residual, config.taper_point_residual)


def _tapered_runs(parts: list[Polygon], heights: np.ndarray, config: RefineConfig) -> list[tuple[int, int, float]]:
    """The longest runs of consecutive sections (first, last, rate) that one taper fits, bottom up; a
    run ends where the next section breaks the fit, and the next run starts at its last section."""
    whole = _taper_rate(parts, heights, config)
    if whole is not None:
        return [(0, len(parts) - 1, whole)]
    runs = []
    start = 0
    while start < len(parts) - 1:
        end, rate = start, None
        while end + 1 < len(parts):
            found = _taper_rate(parts[start : end + 2], heights[start : end + 2], config)
            if found is None:
                break
            end, rate = end + 1, found
        if rate is not None:
            runs.append((start, end, rate))
        start = max(end, start + 1)
    return runs


def slab_tapers(slab: Slab, frame_box: Polygon, config: RefineConfig) -> list[Taper]:
    """The drafted regions of a slab whose section changes within it: each piece of its material, and
    each hole in it, whose outline over a run of its sectioned heights is one offset of its outline at
    the run's lowest (`fitted_rate`, within `taper_tolerance` tessellation sagittas), at a draft of at
    most `max_taper_degrees`. A run that reaches the slab's first or last section reaches its cap
    plane; one that ends between stops at the section height where the wall turns."""
    heights = np.asarray(slab.heights)
    tapers = []
    grid, min_area = config.coordinate_grid, config.min_region_area
    holes = clean_region(overlay("difference", frame_box, slab.intersection, grid), grid, min_area)
    inner = [h for h in holes.geoms if not h.exterior.intersects(frame_box.exterior)]
    simplify = 0.25 * config.taper_tolerance * config.tessellation_sagitta
    for operation, pieces, steady_of, region_of in (
        (
            "add",
            list(slab.union.geoms),
            slab.intersection,
            # each polygon of a section lies within one piece of the slab's union: no overlay needed
            lambda section, piece: MultiPolygon([p for p in section.geoms if piece.contains(p.representative_point())]),
        ),
        ("cut", inner, slab.union, lambda section, piece: overlay("difference", piece, section, grid)),
    ):
        for piece in pieces:
            # a piece present at every height of the slab (or a hole empty at every height) keeps its walls
            steady = overlay("intersection" if operation == "add" else "difference", piece, steady_of, grid)
            if piece.area - steady.area <= config.taper_tolerance * config.tessellation_sagitta * piece.length:
                continue
            exact = [_single(clean_region(region_of(section, piece), grid, min_area)) for section in slab.sections]
            if any(part is None for part in exact):
                continue
            # the fits compare areas on parts simplified within a share of the tolerance (a fine mesh's
            # sections have thousands of vertices), and the extrusions are drawn from them
            parts = [_single(clean_region(shapely.simplify(part, simplify), grid, min_area)) for part in exact]
            if any(part is None for part in parts):
                continue
            for first, last, rate in _tapered_runs(parts, heights, config):  # type: ignore[arg-type]
                taper = _run_taper(operation, slab, parts, exact, heights, first, last, rate, config)  # type: ignore[arg-type]
                if taper is not None:
                    tapers.append(taper)
            if operation == "add" and all(len(part.interiors) == 1 for part in parts + exact):  # type: ignore[union-attr]
                tapers.extend(_ring_tapers(slab, parts, exact, heights, config))  # type: ignore[arg-type]
    return tapers


def _run_taper(
    operation: str,
    slab: Slab,
    parts: list[Polygon],
    exact: list[Polygon],
    heights: np.ndarray,
    first: int,
    last: int,
    rate: float,
    config: RefineConfig,
) -> Taper | None:
    """The taper of a run of sections, reaching the slab's cap planes where the run reaches its end
    sections or comes near them; None where it is too steep, vanishes or would fold an edge over. Its profile is drawn
    from the simplified `parts` (an exact section's runs of tiny edges fold over at the least draft),
    its top kept exact for the fit of its curves."""
    if abs(rate) > np.tan(np.radians(config.max_taper_degrees)):
        return None
    # a run that starts or ends within `taper_snap_share` of the slab's height from its cap plane
    # reaches it: a thin layer left between them would stay for no candidate to fill or cut
    near = config.taper_snap_share * (slab.high - slab.low)
    low = slab.low if first == 0 or heights[first] - slab.low <= near else float(heights[first])
    high = slab.high if last == len(parts) - 1 or slab.high - heights[last] <= near else float(heights[last])
    bottom = _single(shapely.buffer(parts[first], rate * (low - heights[first]), join_style="mitre", mitre_limit=10.0))
    if bottom is None or bottom.area <= config.min_region_area or high <= low or _folds(bottom, rate * (high - low)):
        return None
    fitted = (float(heights[first]), float(heights[last]))
    return Taper(operation, low, high, bottom, rate, fitted, top=exact[last])


def _ring_tapers(
    slab: Slab, parts: list[Polygon], exact: list[Polygon], heights: np.ndarray, config: RefineConfig
) -> list[Taper]:
    """A ring's drafted walls where its outer and inner outlines may draft apart (a cup's, a dome's
    shell): each run that its outer outline and its hole both follow, the hole perhaps upright (a
    taper of the whole ring fits only where both draft alike, and only roughly where they do not).
    `parts` are the sections fitted, `exact` the ones drawn."""
    outers = [Polygon(part.exterior) for part in parts]
    holes = [Polygon(part.interiors[0]) for part in parts]
    tolerance = config.taper_tolerance * config.tessellation_sagitta
    rings = []
    for first, last, rate in _tapered_runs(outers, heights, config):
        hole_rate = _taper_rate(holes[first : last + 1], heights[first : last + 1], config)
        upright = all(
            shapely.symmetric_difference(holes[first], hole).area <= tolerance * hole.length
            for hole in holes[first + 1 : last + 1]
        )
        hole_rate = 0.0 if hole_rate is None and upright else hole_rate
        if hole_rate is None:
            continue
        exact_outers = [Polygon(part.exterior) for part in exact]
        exact_holes = [Polygon(part.interiors[0]) for part in exact]
        outer = _run_taper("add", slab, outers, exact_outers, heights, first, last, rate, config)
        hole = _run_taper("cut", slab, holes, exact_holes, heights, first, last, hole_rate, config)
        if outer is not None and hole is not None and outer.profile.contains(hole.profile):
            outer.hole, outer.hole_rate, outer.hole_top = hole.profile, hole_rate, hole.top
            rings.append(outer)
    return rings


def continued_tapers(tapers: list[Taper], levels: np.ndarray, config: RefineConfig) -> list[Taper]:
    """The tapers, and each continued over up to `taper_continuation` of the cap `levels` below and
    above it where its region does not vanish there: a cone that a cap plane parts (a slot's floor)
    may be one extrusion, with what crosses it cut away."""
    result = list(tapers)
    for taper in tapers:
        if taper.hole is not None:
            continue  # a ring's hole need not go on as its outline does
        below = levels[levels < taper.low - 1e-12][::-1][: config.taper_continuation]
        above = levels[levels > taper.high + 1e-12][: config.taper_continuation]
        for low in [taper.low, *below]:
            for high in [taper.high, *above]:
                if low == taper.low and high == taper.high:
                    continue
                profile = _single(
                    shapely.buffer(taper.profile, taper.rate * (low - taper.low), join_style="mitre", mitre_limit=10.0)
                )
                if (
                    profile is None
                    or profile.area <= config.min_region_area
                    or _folds(profile, taper.rate * (high - low))
                ):
                    continue
                result.append(
                    Taper(taper.operation, float(low), float(high), profile, taper.rate, taper.fitted, top=taper.top)
                )
    return result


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
