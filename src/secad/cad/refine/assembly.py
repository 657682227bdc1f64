"""The refined program assembled from the chosen extrusions: stacked pieces of one profile merged into
one extrusion, each profile snapped onto its plane's earlier sketches and fitted as lines, arcs and
circles (or kept as its exact polygon), and the cylinders, boolean tree and trim box of program.json."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import shapely
from shapely.geometry import LinearRing, MultiPolygon, Polygon

from secad.cad.brep import BrepError
from secad.cad.curves import arc_circle, sample_curve
from secad.cad.program import PROGRAM_FORMAT, PROGRAM_VERSION
from secad.cad.refine import fitting, sections
from secad.cad.refine.axes import matrix_to_quaternion
from secad.cad.refine.config import RefineConfig
from secad.cad.refine.regions import clean_region
from secad.cad.refine.scan_surface import smooth_outline
from secad.cad.refine.selection import ADD, Candidate, Choice, Pool, merged_profile
from secad.cad.solid import tapered_loops


def cylinder_entry(
    index: int, frame: np.ndarray, low: float, high: float, profile: fitting.FittedProfile, rate: float = 0.0
) -> dict[str, Any]:
    """A program cylinder from `low` to `high` along the frame's normal; `rate`: how far a drafted
    profile (drawn at `low`) moves outward per unit of height, written as its taper in degrees."""
    middle = 0.5 * (low + high)
    origin = frame[2] * middle
    origin[np.abs(origin) < 1e-15] = 0.0
    entry: dict[str, Any] = {
        "index": index,
        "origin": [float(v) for v in origin],
        "rotation": [[float(v) for v in row] for row in frame],
        "quaternion": [float(v) for v in matrix_to_quaternion(frame)],
        "half_height": float(0.5 * (high - low)),
        "loops": profile.loops,
    }
    if rate != 0.0:
        entry["taper"] = -math.degrees(math.atan(rate))
    if profile.relations:
        entry["relations"] = profile.relations
    return entry


@dataclass
class Extrusion:
    operation: str
    frame: np.ndarray
    low: float
    high: float
    region: MultiPolygon
    sources: list[str]
    network: list[int]
    cylinder: dict[str, Any] | None = None  # a network cylinder kept as it is
    rate: float = 0.0  # a drafted one's: how far its region (at `low`) moves outward per unit of height
    # a drafted one's section at the top of the heights its draft was fitted over, and their distance
    top: MultiPolygon | None = None
    rise: float = 0.0


@dataclass
class SlabPiece:
    operation: str
    which: int
    low: float
    high: float
    polygon: shapely.Geometry
    sources: set[str]
    network: set[int]


def merge_stacked(
    pieces: list[SlabPiece], config: RefineConfig, fits_between: Callable[[SlabPiece, float, float], bool]
) -> list[SlabPiece]:
    """One piece for the same polygon in ranges on one axis that touch, or that a gap parts where the
    polygon `fits_between` the two (one extrusion, as drawn, and no pair of faces meeting in the plane
    between them): a slab too thin for the selection to pay for it leaves no step in a hole. Touching
    pieces are merged first, so that no piece of the polygon is left inside a merged gap."""
    for across_gaps in (False, True):
        merged = True
        while merged:
            merged = False
            for a in range(len(pieces)):
                for b in range(len(pieces)):
                    p, q = pieces[a], pieces[b]
                    if a == b or p.operation != q.operation or p.which != q.which or q.low < p.high - 1e-12:
                        continue
                    gap = q.low - p.high > 1e-12
                    if gap and not across_gaps:
                        continue
                    difference = shapely.symmetric_difference(p.polygon, q.polygon).area
                    largest = max(p.polygon.area, q.polygon.area)
                    if difference > config.merge_area_share * largest + config.min_region_area:
                        continue
                    if gap and not fits_between(p, p.high, q.low):
                        continue
                    pieces[a] = SlabPiece(
                        p.operation, p.which, p.low, q.high, p.polygon, p.sources | q.sources, p.network | q.network
                    )
                    del pieces[b]
                    merged = True
                    break
                if merged:
                    break
    return pieces


def chosen_extrusions(choices: list[Choice], pool: Pool, config: RefineConfig) -> list[Extrusion]:
    """The choices as extrusions: one per axis, extent and operation, after stacking equal profiles."""
    verbatim: list[Extrusion] = []
    pieces: list[SlabPiece] = []
    for choice in choices:
        c = choice.candidate
        if c.decomposition < 0:
            cylinder = c.cylinder
            assert cylinder is not None
            frame = np.asarray(cylinder["rotation"])
            verbatim.append(Extrusion(ADD, frame, 0, 0, MultiPolygon(), ["network"], [c.network_index], cylinder))
            continue
        if c.taper is not None:
            verbatim.extend(drafted_extrusions(c, choice.profile, pool, config))
            continue
        network = {c.network_index} if c.network_index is not None else set()
        for polygon in choice.profile.geoms:
            pieces.append(SlabPiece(c.operation, c.decomposition, c.low, c.high, polygon, {c.source}, set(network)))

    def fits_between(piece: SlabPiece, low: float, high: float) -> bool:
        """Whether the piece's polygon lies within the sections from `low` to `high`: in what all of
        them hold (an addition) or in what none of them does (a cut)."""
        decomposition = pool.decompositions[piece.which]
        levels = decomposition.levels
        first, last = int(np.argmin(np.abs(levels - low))), int(np.argmin(np.abs(levels - high))) - 1
        if abs(levels[first] - low) > 1e-12 or abs(levels[last + 1] - high) > 1e-12 or last < first:
            return False
        build = sections.range_intersection if piece.operation == ADD else sections.range_complement
        region = build(decomposition, first, last, config.coordinate_grid, config.min_region_area)
        beyond = shapely.difference(piece.polygon, region).area
        return beyond <= config.merge_area_share * piece.polygon.area + config.min_region_area

    pieces = merge_stacked(pieces, config, fits_between)
    groups: dict[tuple[Any, ...], list[SlabPiece]] = {}
    for piece in pieces:
        groups.setdefault((piece.operation, piece.which, round(piece.low, 9), round(piece.high, 9)), []).append(piece)
    extrusions = []
    for (operation, which, _, _), members in groups.items():
        low, high = members[0].low, members[0].high
        decomposition = pool.decompositions[which]
        levels = decomposition.levels
        if operation != ADD:
            # a cut that ends at the part's extent runs past it (RefineConfig.cut_overrun)
            low = low - config.cut_overrun if abs(low - levels[0]) < 1e-12 else low
            high = high + config.cut_overrun if abs(high - levels[-1]) < 1e-12 else high
        # The overlays that made the profile leave runs of vertices a grid step apart where the
        # sections of neighbouring slabs nearly coincide; the loops keep none of them (clean_ring), and
        # snapping to them costs the product of two sketches' vertex counts.
        region = merged_profile([m.polygon for m in members], config.coordinate_grid, config.min_region_area)
        region = clean_region(
            shapely.simplify(region, config.min_edge, preserve_topology=True),
            config.coordinate_grid,
            config.min_region_area,
        )
        extrusions.append(
            Extrusion(
                operation,
                decomposition.axis.frame,
                low,
                high,
                region,
                sorted(set().union(*(m.sources for m in members))),
                sorted(set().union(*(m.network for m in members))),
            )
        )
    return verbatim + extrusions


def drafted_extrusions(
    candidate: Candidate, profile: MultiPolygon, pool: Pool, config: RefineConfig
) -> list[Extrusion]:
    """A tapered candidate as its extrusion, and a drafted ring's hole as a cut; a cut that ends at the
    part's extent runs past it (RefineConfig.cut_overrun), its profile moved along its draft."""
    frame = pool.decompositions[candidate.decomposition].axis.frame
    levels = pool.decompositions[candidate.decomposition].levels
    taper = candidate.taper
    assert taper is not None
    rise = taper.fitted[1] - taper.fitted[0]
    drafted = [(candidate.operation, profile, taper.rate, taper.top)]
    if taper.hole is not None:
        drafted.append(("cut", MultiPolygon([taper.hole]), taper.hole_rate, taper.hole_top))
    extrusions = []
    for operation, region, rate, section in drafted:
        low, high = candidate.low, candidate.high
        if operation != ADD:
            low = low - config.cut_overrun if abs(low - levels[0]) < 1e-12 else low
            high = high + config.cut_overrun if abs(high - levels[-1]) < 1e-12 else high
        if low != candidate.low:
            moved = shapely.buffer(region, rate * (low - candidate.low), join_style="mitre", mitre_limit=10.0)
            region = clean_region(moved, config.coordinate_grid, config.min_region_area)
        tops = MultiPolygon([section]) if section is not None and rate != 0.0 else None
        extrusions.append(Extrusion(operation, frame, low, high, region, ["taper"], [], rate=rate, top=tops, rise=rise))
    return extrusions


def _ray_to_curve(point: np.ndarray, normal: np.ndarray, curve: dict[str, Any]) -> float | None:
    """How far along `normal` from `point` the curve's line or circle lies (the nearest crossing)."""
    if curve["type"] == "line":
        start, end = np.asarray(curve["start"], float), np.asarray(curve["end"], float)
        along = end - start
        across = normal[0] * along[1] - normal[1] * along[0]
        if abs(across) < 1e-12 * max(float(np.linalg.norm(along)), 1e-300):
            return None
        offset = start - point
        return float((offset[0] * along[1] - offset[1] * along[0]) / across)
    if curve["type"] == "circle":
        center, radius = np.asarray(curve["center"], float), float(curve["radius"])
    elif curve["type"] == "arc":
        center, radius = arc_circle(*(np.asarray(curve[key], float) for key in ("start", "mid", "end")))
    else:
        return None
    b = float(normal @ (point - center))
    k = float((point - center) @ (point - center)) - radius * radius
    if b * b - k < 0.0:
        return None
    roots = (-b - math.sqrt(b * b - k), -b + math.sqrt(b * b - k))
    return min(roots, key=abs)


def profile_rate(extrusion: Extrusion, profile: fitting.FittedProfile, config: RefineConfig) -> float:
    """A drafted extrusion's rate for its fitted profile: that of the curves fitted to its lowest and
    highest sections (`drafted_rate`) where they pair up and it lies within `taper_refit_share` of the
    sections' own; else the sections'."""
    if extrusion.top is None:
        return extrusion.rate
    fitted = drafted_rate(profile, fitting.fit_region(extrusion.top, config), extrusion.rise)
    if fitted is not None and abs(fitted - extrusion.rate) <= config.taper_refit_share * abs(extrusion.rate):
        return fitted
    return extrusion.rate


def chain_drafts(cylinders: list[dict[str, Any]], extrusions: list[Extrusion], config: RefineConfig) -> list[list[int]]:
    """Drafted extrusions stacked on one axis, one's bottom where the other's top is (the steps of a
    dome's shell, a cone parted by a cap plane): the lower one goes on past the joint by
    `cut_overrun`, along its draft, so that the two cross there instead of meeting face to face. Two
    outlines that meet in one plane within the rounding of the program's numbers leave annular
    slivers a hair wide, which OpenCascade's mesher can fill across; crossing cones meet in a curve.
    Returns the chains (the positions of the extrusions that meet so, bottom up)."""
    stacks: dict[tuple[Any, ...], list[int]] = {}
    for position, extrusion in enumerate(extrusions):
        if "taper" in extrusion.sources:  # drafted, or the upright hole of a drafted ring
            key = (tuple(np.round(extrusion.frame.ravel(), 12)), extrusion.operation)
            stacks.setdefault(key, []).append(position)
    chains: list[list[int]] = []
    for members in stacks.values():
        members.sort(key=lambda p: extrusions[p].low)
        for lower, upper in zip(members[:-1], members[1:], strict=True):
            if abs(extrusions[lower].high - extrusions[upper].low) > 1e-9:
                continue
            below = cylinders[lower]
            normal = np.asarray(below["rotation"][2], dtype=np.float64)
            longer = {
                **below,
                "origin": (np.asarray(below["origin"], dtype=np.float64) + 0.5 * config.cut_overrun * normal).tolist(),
                "half_height": float(below["half_height"]) + 0.5 * config.cut_overrun,
            }
            if not drafts_cleanly(longer):
                continue
            cylinders[lower] = longer
            if chains and chains[-1][-1] == lower:
                chains[-1].append(upper)
            else:
                chains.append([lower, upper])
    return chains


def drafts_cleanly(entry: dict[str, Any]) -> bool:
    """Whether a tapered cylinder's loops can be offset to its top without folding over."""
    try:
        tapered_loops(entry)
    except BrepError:
        return False
    return True


def drafted_rate(bottom: fitting.FittedProfile, top: fitting.FittedProfile, rise: float) -> float | None:
    """How far the material's outline moves outward per unit of height from the curves fitted to a
    drafted region's lowest section to those fitted to its highest, `rise` above: the median over
    the bottom curves of the distance along each one's outward normal, from its middle, to the top
    curve of its kind whose middle is nearest. The sections' areas give the rate of their polygons'
    offset, which is the rate of fitted lines but falls short of fitted circles' by their chords'
    sagitta; measured on the fitted curves, a drafted circle keeps its designer's angle. None where
    the two fits do not pair up (other loops or kinds of curve)."""
    if rise <= 0.0 or len(bottom.loops) != len(top.loops):
        return None
    moves = []
    for low_loop, high_loop in zip(bottom.loops, top.loops, strict=True):
        kinds = sorted(c["type"] for c in low_loop["curves"])
        if low_loop["depth"] != high_loop["depth"] or kinds != sorted(c["type"] for c in high_loop["curves"]):
            return None
        middles = []
        for curve in high_loop["curves"]:
            samples = sample_curve(curve, 8)
            middles.append(samples[len(samples) // 2])
        sign = 1.0 if low_loop["depth"] % 2 == 0 else -1.0  # a hole's outward is the material's inward
        for curve in low_loop["curves"]:
            samples = sample_curve(curve, 8)
            middle = len(samples) // 2
            tangent = samples[min(middle + 1, len(samples) - 1)] - samples[max(middle - 1, 0)]
            normal = np.array([tangent[1], -tangent[0]]) / max(float(np.linalg.norm(tangent)), 1e-300)
            same = [k for k, other in enumerate(high_loop["curves"]) if other["type"] == curve["type"]]
            nearest = min(same, key=lambda k: float(np.linalg.norm(middles[k] - samples[middle])))
            distance = _ray_to_curve(samples[middle], normal, high_loop["curves"][nearest])
            if distance is None:
                return None
            moves.append(sign * distance)
    return float(np.median(moves)) / rise if moves else None


def wall_points(
    oriented: fitting.OrientedPoints | None, extrusion: Extrusion, config: RefineConfig
) -> fitting.WallPoints | None:
    """The input's oriented points that may lie on the extrusion's walls, in its sketch frame: those
    between its caps whose normals lie within `wall_refit_degrees` of its sketch plane. None where
    nothing is refitted (an exact mesh, or refitting off)."""
    if oriented is None or config.wall_refit_reach <= 0 or extrusion.rate != 0.0:
        return None  # (a drafted wall's points lie off its profile by their height)
    points, normals = oriented.points, oriented.normals
    frame = np.asarray(extrusion.frame, dtype=np.float64)
    heights = points @ frame[2]
    keep = (heights >= extrusion.low) & (heights <= extrusion.high)
    keep &= np.abs(normals @ frame[2]) <= np.sin(np.radians(config.wall_refit_degrees))
    side = 1.0 if extrusion.operation == ADD else -1.0
    walls = fitting.WallPoints(points[keep] @ frame[:2].T, normals[keep] @ frame.T, side, oriented.noise)
    band = walls.band(config)
    if extrusion.operation == ADD and extrusion.high - extrusion.low <= config.sheet_bands * band:
        between = (heights >= extrusion.low - band) & (heights <= extrusion.high + band)
        walls.sheet = fitting.SheetPoints(
            points[between] @ frame[:2].T, normals[between] @ frame[2], extrusion.high - extrusion.low
        )
    return walls


def sheet_fitting(config: RefineConfig, walls: fitting.WallPoints) -> RefineConfig:
    """The settings a sheet's outlines are fitted with: its lines, refitted to its points whatever
    their outline's waves, run as far as the outline stays within one band of them; its vertices may
    move, and its curves lie off the outline, by as much more as its outline's smoothing moved its
    corners."""
    band = walls.band(config)
    moved = config.sheet_smoothing * band
    return replace(
        config,
        line_tolerance=max(config.line_tolerance, band),
        wall_refit_reach=config.wall_refit_reach + moved,
        section_fit_tolerance=config.section_fit_tolerance + moved / 2,
    )


def sheet_outline(region: MultiPolygon, walls: fitting.WallPoints, config: RefineConfig) -> MultiPolygon:
    """A sheet's region (`RefineConfig.sheet_bands`) with its outlines smoothed over `sheet_smoothing`
    refit bands, its corners made sharp again as a scan's sections' are: where a sheet's points end
    wanders by their noise, and its edges have no points facing out of them that would straighten the
    lines."""
    sigma = config.sheet_smoothing * walls.band(config)
    span = config.scan_surface.rounded_corner_span * sigma
    # a run longer than the smoothing rounds a corner over is a round of the part's own (a fillet)
    return smooth_outline(region, sigma, config, span, config.scan_surface.sharp_corner_degrees, span)


def assemble(
    extrusions: list[Extrusion],
    program: dict[str, Any],
    first_index: int,
    config: RefineConfig,
    exact: set[int],
    bounds: np.ndarray | None = None,
    shared: bool = True,
    oriented: fitting.OrientedPoints | None = None,
) -> tuple[dict[str, Any], list[int]]:
    """A program of the extrusions; those whose position is in `exact` get the section polygon's lines
    instead of fitted curves; `shared`: sketches on one plane direction share near points, circles and
    edges; `oriented`: the input's points and normals that fitted curves are refitted to (see
    `wall_points`). Returns the program and each extrusion's cylinder index."""
    cylinders, adds, cuts, indices = [], [], [], []
    registries: dict[tuple[float, ...], fitting.SketchRegistry] = {}
    references: dict[tuple[float, ...], shapely.Geometry] = {}
    walls = [wall_points(oriented, extrusion, config) for extrusion in extrusions]
    regions, configs = [], []
    for extrusion, along in zip(extrusions, walls, strict=True):
        sheet = along is not None and along.sheet is not None
        regions.append(sheet_outline(extrusion.region, along, config) if sheet else extrusion.region)
        configs.append(sheet_fitting(config, along) if sheet else config)
    if shared and any(e.cylinder is None and position not in exact for position, e in enumerate(extrusions)):
        # a first pass finds every plane's circles, so that the second draws each shared wall alike
        # (exact polygons use none: where every profile is one, there is nothing to find)
        for extrusion, region, along, fit in zip(extrusions, regions, walls, configs, strict=True):
            if extrusion.cylinder is None and extrusion.rate == 0.0:
                key = tuple(np.round(extrusion.frame.ravel(), 12))
                registry = registries.setdefault(
                    key, fitting.SketchRegistry(config.share_distance, config.snap_distance)
                )
                fitting.fit_region(region, fit, registry, along)
        registries = {key: registry.second_pass() for key, registry in registries.items()}
    next_index = first_index
    for position, extrusion in enumerate(extrusions):
        if extrusion.cylinder is not None:
            entry = dict(extrusion.cylinder)
            index = int(entry["index"])
        else:
            key = tuple(np.round(extrusion.frame.ravel(), 12))
            # a drafted profile shares nothing: its walls meet no other sketch's above its own plane,
            # and a vertex moved onto another sketch's may fold its top over
            share = shared and extrusion.rate == 0.0
            registry = (
                registries.setdefault(key, fitting.SketchRegistry(config.share_distance, config.snap_distance))
                if share
                else None
            )
            region = regions[position]
            if share:
                region = snapped_to_sketches(region, references.get(key), config)
                references[key] = shapely.union_all([references.get(key, Polygon()), region.boundary])
            index = next_index
            next_index += 1
            if position in exact:
                profile = fitting.FittedProfile(polygon_loops(region, config, registry), [])
                entry = cylinder_entry(index, extrusion.frame, extrusion.low, extrusion.high, profile, extrusion.rate)
            else:
                profile = fitting.fit_region(region, configs[position], registry, walls[position])
                entry = cylinder_entry(
                    index,
                    extrusion.frame,
                    extrusion.low,
                    extrusion.high,
                    profile,
                    profile_rate(extrusion, profile, config),
                )
                if extrusion.rate != 0.0 and not drafts_cleanly(entry):
                    # fitted curves whose draft folds over (an arc of a smaller radius than the offset):
                    # the section polygon, whose draft was checked when it was offered
                    profile = fitting.FittedProfile(polygon_loops(region, config, None), [])
                    entry = cylinder_entry(
                        index, extrusion.frame, extrusion.low, extrusion.high, profile, extrusion.rate
                    )
        cylinders.append(entry)
        indices.append(index)
        (adds if extrusion.operation == ADD else cuts).append(index)
    tools: list[Any] = list(cuts)
    for chain in chain_drafts(cylinders, extrusions, config):
        members = [indices[p] for p in chain if extrusions[p].operation != ADD]
        if len(members) > 1:
            # chained cuts meet face to face: fused first, they leave no film where they meet
            tools = [t for t in tools if t not in members] + [{"operation": "union", "operands": members}]
    boolean: Any
    if cuts and adds:
        difference = {"operation": "difference", "operands": [{"operation": "union", "operands": adds}, *tools]}
        boolean = {"operation": "union", "operands": [difference]}
    else:
        boolean = {"operation": "union", "operands": adds or cuts}
    refined = {
        "format": PROGRAM_FORMAT,
        "version": PROGRAM_VERSION,
        "units": "normalized",
        "normalization": program.get("normalization", {"center": [0.0, 0.0, 0.0], "scale": 1.0}),
        "cylinders": cylinders,
        "boolean": boolean,
    }
    margin = config.overhang_trim_margin + config.tessellation_sagitta
    if bounds is not None and any(reaches_out(e, bounds, margin) for e in extrusions if e.operation == ADD):
        refined["trim"] = {"min": (bounds[0] - margin).tolist(), "max": (bounds[1] + margin).tolist()}
    return refined, indices


def reaches_out(extrusion: Extrusion, bounds: np.ndarray, margin: float) -> bool:
    """Whether an added extrusion pokes out of the input's bounding box grown by `margin` (a slanted
    envelope can)."""
    if extrusion.cylinder is not None or extrusion.region.is_empty:
        return extrusion.cylinder is not None
    # the outlines' vertices, not the corners of their box: a sketch frame turned about the axis has
    # its box's corners outside the part
    outline = shapely.get_coordinates(extrusion.region.boundary)
    top = outline
    if extrusion.rate > 0.0:
        grown = shapely.buffer(extrusion.region, extrusion.rate * (extrusion.high - extrusion.low), join_style="mitre")
        top = shapely.get_coordinates(grown.boundary)
    world = np.concatenate(
        [
            np.column_stack([points, np.full(len(points), w)])
            for points, w in ((outline, extrusion.low), (top, extrusion.high))
        ]
    )
    world = world @ extrusion.frame
    return bool(np.any(world < bounds[0] - margin) or np.any(world > bounds[1] + margin))


def snapped_to_sketches(region: MultiPolygon, reference: shapely.Geometry | None, config: RefineConfig) -> MultiPolygon:
    """The region with its vertices moved onto the vertices and edges of the sketches already made on
    the same plane direction where they are within `share_distance` (no sliver between them)."""
    if reference is None or reference.is_empty:
        return region
    moved = shapely.make_valid(shapely.snap(region, reference, config.share_distance))
    moved = clean_region(moved, config.coordinate_grid, config.min_region_area)
    # snapping must not change the region materially
    changed = shapely.symmetric_difference(moved, region).area if not moved.is_empty else np.inf
    if changed > config.snap_area_share * region.area + config.min_region_area:
        return region
    return moved


def polygon_loops(
    region: MultiPolygon, config: RefineConfig, registry: fitting.SketchRegistry | None = None
) -> list[dict]:
    """Loops of a region as the lines of its exact polygon."""
    loops = []
    for polygon in region.geoms:
        polygon = shapely.geometry.polygon.orient(polygon, 1.0)
        outer = len(loops)
        rings = [(np.asarray(polygon.exterior.coords), 0, None)]
        rings += [(np.asarray(hole.coords)[::-1], 1, outer) for hole in polygon.interiors]
        for coordinates, depth, parent in rings:
            ring = fitting.clean_ring(coordinates, config.min_edge)
            if registry is not None:
                registry.next_loop()
                snapped = fitting.clean_ring(np.array([registry.point(point) for point in ring]), config.min_edge)
                # points snapped onto those of other sketches can meet where the ring passes close to
                # itself (a narrow neck), and a wire through one vertex twice does not close
                if len(snapped) >= 3 and LinearRing(snapped).is_simple:
                    ring = snapped
            operation = "add" if depth == 0 else "cut"
            loops.append(
                {"depth": depth, "operation": operation, "parent": parent, "curves": fitting.polygon_curves(ring)}
            )
    return loops
