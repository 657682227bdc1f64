"""Fillets and chamfers: the input's blends that run along an edge of the model, made as the designer
made them, by a fillet() or chamfer() of that edge.

A blend region (secad.cad.refine.blends) is a face no extrusion has; across an extrusion's cap the
sections approximate it by steps, thin slabs cut or added beside the edge it rounds. A designer drew the
sharp edge and blended it. So for each region, largest first:

1. its width across the edge: the extent of its points in the plane across the blend (across its
   axis for a cylindrical blend, in the meridian plane for one revolved about an axis, across its
   longest direction for a flat chamfer); regions of one blend that an axis seen edge-on split are
   joined first;
2. the steps: the extrusions whose removal changes the model only within that width of the region;
   without them the model has the sharp edge;
3. the sharp edges of that model which the region runs along their whole length, off its surface
   (the edges of steps lie on it), a few of them (many are a polygon's);
4. the size: a fillet's radius as fitted to its surface, a chamfer's as far as it reaches from the
   edges; the designer's round number for it (the typed grid's unit system) where one lies within
   the input's faceting of it;
5. kept where the model, blended, builds valid, lies on the region's surface (nearer it than the
   steps) and fits the occupancy samples better than without it (the samples near the region
   tested against the built solid's triangulation, as a blend is no extrusion that
   secad.cad.refine.occupancy knows).

A bevel the model already has exactly, as a steeply drafted extrusion (a countersink, a chamfered
rim), is a region too: where a chamfer of the edge that extrusion bevels fits as well without it, the
chamfer takes its place, as the designer's operation.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import replace
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from secad.cad import brep
from secad.cad.program import boolean_tree, taper_offset, tree_leaves
from secad.cad.refine.blends import BlendRegion, meeting_point
from secad.cad.refine.config import RefineConfig, TypedDimensionsConfig
from secad.cad.refine.occupancy import occupancy_iou, program_inside
from secad.cad.solid import EDGE_POINT_TOLERANCE
from secad.errors import SecadError

# the operation that makes each kind of blend region (secad.cad.refine.blends); doubly curved ones have none
OPERATIONS = {
    "round": "fillet",
    "fillet": "fillet",
    "round on a circular edge": "fillet",
    "fillet on a circular edge": "fillet",
    "chamfer or draft": "chamfer",
    "conical chamfer or draft": "chamfer",
}

log = logging.getLogger(__name__)

# regions are one blend when their points, joined, lie across a section at most this much wider
SAME_SECTION = 1.25

Build = Callable[[dict[str, Any]], tuple[Any, list[str]]]


def across_blend(region: BlendRegion) -> np.ndarray:
    """The region's points in the plane across the blend, (K, 2)."""
    points, normals = region.points, region.normals
    if region.axis is None:
        # a flat chamfer: it runs along the longest direction of its points
        centred = points - points.mean(axis=0)
        along = np.linalg.svd(centred, full_matrices=False)[2][0]
    else:
        along = np.asarray(region.axis, dtype=np.float64)
    frame = np.linalg.svd(np.eye(3) - np.outer(along, along))[0][:, :2]
    across = points @ frame
    if region.axis is None or region.kind in ("round", "fillet"):
        return across
    # revolved about the axis: (distance from the axis, height along it), the meridian plane
    facing = normals @ frame
    lengths = np.linalg.norm(facing, axis=1)
    usable = lengths > 1e-6
    if np.count_nonzero(usable) < 3:
        return across
    centre = meeting_point(across[usable], facing[usable] / lengths[usable, None])
    return np.stack([np.linalg.norm(across - centre, axis=1), points @ along], axis=1)


def width(region: BlendRegion) -> float:
    """The chord across the blend: the extent of its section along its own longest direction."""
    section = across_blend(region)
    centred = section - section.mean(axis=0)
    direction = np.linalg.svd(centred, full_matrices=False)[2][0]
    spread = centred @ direction
    return float(spread.max() - spread.min())


def merged_regions(found: list[BlendRegion], degrees: float) -> list[tuple[BlendRegion, list[BlendRegion]]]:
    """The regions that are parts of one blend joined, each with the regions it joins, largest first.
    A blend that some axis of the model sees edge-on along a stretch (a chamfer on a circle, where its
    normals are square to a cross hole's axis) is split there into regions of the same operation,
    axis and section; joined, they run along the whole edge again."""
    groups: list[tuple[BlendRegion, list[BlendRegion]]] = []
    for region in found:
        operation = OPERATIONS.get(region.kind)
        for position, (joined, members) in enumerate(groups):
            if OPERATIONS.get(joined.kind) != operation or operation is None or joined.on_bevel != region.on_bevel:
                continue
            if (joined.axis is None) != (region.axis is None):
                continue
            parallel = region.axis is None or abs(float(np.dot(joined.axis, region.axis))) >= math.cos(
                math.radians(degrees))
            if not parallel:
                continue
            both = replace(
                joined,
                points=np.concatenate([joined.points, region.points]),
                normals=np.concatenate([joined.normals, region.normals]),
                area_share=joined.area_share + region.area_share,
                beyond_reach=min(joined.beyond_reach, region.beyond_reach),
            )
            if width(both) <= SAME_SECTION * max(width(joined), width(region)):
                groups[position] = (both, [*members, region])
                break
        else:
            groups.append((region, [region]))
    return sorted(groups, key=lambda group: -group[0].area_share)


def tree_without(node: int | dict[str, Any], drop: set[int]) -> int | dict[str, Any] | None:
    """A boolean (sub)tree without the cylinders in `drop` (None: nothing left; a difference without
    its base is gone, one without its tools is its base)."""
    if isinstance(node, int):
        return None if node in drop else node
    operands = [tree_without(operand, drop) for operand in node["operands"]]
    if node["operation"] == "difference":
        if operands[0] is None:
            return None
        tools = [operand for operand in operands[1:] if operand is not None]
        return {"operation": "difference", "operands": [operands[0], *tools]} if tools else operands[0]
    kept = [operand for operand in operands if operand is not None]
    if not kept:
        return None
    return kept[0] if len(kept) == 1 else {"operation": "union", "operands": kept}


def program_without(program: dict[str, Any], drop: set[int]) -> dict[str, Any] | None:
    """The program without the cylinders in `drop` (None when nothing is left)."""
    tree = tree_without(boolean_tree(program), drop)
    if tree is None:
        return None
    if isinstance(tree, int) or tree["operation"] != "union":
        tree = {"operation": "union", "operands": [tree]}
    kept = set(tree_leaves(tree))
    cylinders = [c for p, c in enumerate(program["cylinders"]) if int(c.get("index", p)) in kept]
    return {**program, "cylinders": cylinders, "boolean": tree}


def steps_of(
    program: dict[str, Any], inside: np.ndarray, points: np.ndarray, region: cKDTree, reach: float
) -> set[int]:
    """The cylinders whose removal changes the model (its inside at `points`) only within `reach` of
    the region: the steps that stand for the blend."""
    leaves = tree_leaves(boolean_tree(program))
    if len(leaves) < 2:
        return set()
    steps = set()
    for index in leaves:
        without = program_without(program, {index})
        if without is None:
            continue
        changed = program_inside(without, points) != inside
        if changed.any() and float(region.query(points[changed])[0].max()) <= reach:
            steps.add(index)
    return steps | orphaned_cuts(program, steps, points)


def _cut_leaves(node: int | dict[str, Any]) -> list[int]:
    """The cylinders a boolean tree cuts with: the leaves under a difference's later operands."""
    if isinstance(node, int):
        return []
    if node["operation"] == "difference":
        tools = [leaf for tool in node["operands"][1:] for leaf in tree_leaves(tool)]
        return [*_cut_leaves(node["operands"][0]), *tools]
    return [leaf for operand in node["operands"] for leaf in _cut_leaves(operand)]


def orphaned_cuts(program: dict[str, Any], steps: set[int], points: np.ndarray) -> set[int]:
    """The cuts that cut nothing (at `points`) once the steps are gone: the hole of a drafted ring
    whose extrusion was a step goes with it."""
    if not steps:
        return set()
    sharp = program_without(program, steps)
    if sharp is None:
        return set()
    inside = program_inside(sharp, points)
    orphans = set()
    for index in _cut_leaves(boolean_tree(sharp)):
        without = program_without(sharp, {index})
        if without is not None and np.array_equal(program_inside(without, points), inside):
            orphans.add(index)
    return orphans


class SolidFrame:
    """Between the normalized units of the program and the units the solid is built in."""

    def __init__(self, program: dict[str, Any], units: str) -> None:
        normalization = program.get("normalization", {"center": [0.0, 0.0, 0.0], "scale": 1.0})
        scaled = units == "input"
        self.center = np.asarray(normalization["center"], dtype=np.float64) if scaled else np.zeros(3)
        self.scale = float(normalization["scale"]) if scaled else 1.0

    def normalized(self, points: Any) -> np.ndarray:
        return (np.asarray(points, dtype=np.float64) - self.center) / self.scale

    def model(self, points: Any) -> list[list[float]]:
        return (np.asarray(points, dtype=np.float64) * self.scale + self.center).tolist()


def edges_along(
    shape: Any, region: cKDTree, reach: float, frame: SolidFrame, config: RefineConfig
) -> list[tuple[np.ndarray, np.ndarray]]:
    """The sharp edges of the solid that the region runs along (`reach`: its width): per edge, a point
    on it (its middle sample) and its samples, in normalized units."""
    found = []
    spacing = config.edge_blends.edge_spacing * reach * frame.scale
    for edge in brep.edges(shape):
        samples = frame.normalized(brep.edge_points(edge, spacing))
        distances = region.query(samples)[0]
        # along the region, and off its surface as the sharp edge it rounds is (a step's edges, which
        # the steps of a staircase put on the blend's surface, are not)
        along = np.mean(distances <= reach) >= config.edge_blends.edge_share
        if along and np.median(distances) >= config.edge_blends.sharp_share * reach:
            found.append((samples[len(samples) // 2], samples))
    return found


def edges_along_pieces(
    pieces: list[Any], regions: list[cKDTree], reaches: list[float], frame: SolidFrame, config: RefineConfig
) -> list[int]:
    """Per region, how many sharp edges of the pieces (shapes built alone) it runs along
    (`edges_along`); where that is more than `EdgeBlendsConfig.max_piece_edges`, counted again on the
    pieces with the edges that lie on one line or circle merged, as the model's are once built."""
    def count(shapes: list[Any]) -> list[int]:
        return [sum(len(edges_along(shape, region, reach, frame, config)) for shape in shapes)
                for region, reach in zip(regions, reaches, strict=True)]

    counts = count(pieces)
    if counts and max(counts) > config.edge_blends.max_piece_edges:
        counts = count([brep.unified(piece) for piece in pieces])
    return counts


def solid_mesh(shape: Any, frame: SolidFrame) -> Any:
    """A fine triangulation of the built solid, in normalized units (a trimesh)."""
    from secad.cad.exporters import tessellate

    mesh = tessellate(shape, 2e-4 * brep.diagonal(shape))
    mesh.vertices = frame.normalized(mesh.vertices)
    return mesh


def solid_fit(mesh: Any, points: np.ndarray, probes: np.ndarray) -> tuple[np.ndarray, float]:
    """Which points the solid (its triangulation) holds, by the winding number, and the mean distance
    of the probes from its surface."""
    import igl

    from secad.cad.refine.surface import winding_inside

    vertices = np.ascontiguousarray(mesh.vertices, dtype=np.float64)
    faces = np.ascontiguousarray(mesh.faces, dtype=np.int64)
    squared = igl.point_mesh_squared_distance(np.ascontiguousarray(probes, dtype=np.float64), vertices, faces)[0]
    return winding_inside(mesh)(points), float(np.mean(np.sqrt(squared)))


def near_fit(
    shape: Any, frame: SolidFrame, elsewhere: np.ndarray, near: np.ndarray, samples: Any, probes: np.ndarray
) -> tuple[float, float]:
    """The IoU on the occupancy samples of a model that holds `elsewhere` but, at the samples `near`
    the region, the built solid; and the mean distance of the probes from the solid's surface."""
    held = elsewhere.copy()
    held[near], deviation = solid_fit(solid_mesh(shape, frame), samples.points[near], probes)
    return occupancy_iou(held, samples.inside), deviation


def size_candidates(
    measured: float, typed: dict[str, Any], scale: float, within: float, config: TypedDimensionsConfig
) -> list[tuple[float, bool]]:
    """The sizes to try (normalized; `scale` input units each), each with whether it is a designer's
    number for the measured size: first the round numbers of the typed grid's unit system, on its
    step and the finer standard ones (a 1 mm chamfer on a part whose lengths are all on 10 mm), that
    lie within `within` of the measured size (the input's faceting moves a blend's faces by up to its
    sagitta), coarsest first; then the grid's multiples on either side of it (within half of it);
    then the measured size."""
    step, per_millimetre = typed.get("step_input_units"), dict(config.units).get(typed.get("unit"))
    if not step or per_millimetre is None:
        return [(measured, False)]
    step = float(step)
    metric = str(typed.get("step", "")).endswith("mm")
    millimetres = config.metric_steps if metric else [s * 25.4 for s in config.inch_steps]
    standard = [s * per_millimetre for s in millimetres]
    steps = sorted({s for s in standard if s <= step * (1 + 1e-9)} | {step}, reverse=True)
    designers: list[float] = []
    for each in steps:
        nearest = round(measured * scale / each) * each / scale
        if nearest > 0 and abs(nearest - measured) <= within and all(abs(nearest - d) > 1e-12 for d in designers):
            designers.append(nearest)
    unit = step / scale
    multiples = sorted({math.floor(measured / unit) * unit, math.ceil(measured / unit) * unit},
                       key=lambda value: abs(value - measured))
    others = [value for value in multiples
              if 0 < value and abs(value - measured) <= measured / 2 and all(abs(value - d) > 1e-12 for d in designers)]
    return [(value, True) for value in designers] + [(value, False) for value in others] + [(measured, False)]


def chosen_size(
    passing: list[tuple[bool, float, float, float]], max_fit_loss: float
) -> tuple[bool, float, float, float]:
    """Of the sizes that pass (designer's number or not, fit, deviation, size; in the order tried), the
    designer's number where there is one; else the best fit, an earlier one (a grid value) kept unless
    a later one fits better by more than `max_fit_loss`."""
    designers = next((entry for entry in passing if entry[0]), None)
    if designers is not None:
        return designers
    chosen = passing[0]
    for entry in passing[1:]:
        if entry[1] > chosen[1] + max_fit_loss:
            chosen = entry
    return chosen


class Trial:
    """Blends of one region's edges tried on the sharp solid as it is built (cheap: no program is
    built), each scored near the region and by its distance from the region's surface."""

    def __init__(self, shape: Any, edge_points: list[list[float]], frame: SolidFrame, elsewhere: np.ndarray,
                 near: np.ndarray, samples: Any, probes: np.ndarray, current_fit: float, allowed: float,
                 nearer_than: float | None) -> None:
        """`nearer_than` None: the blend replaces an exact drafted wall, and need only fit as well."""
        self.shape, self.edge_points, self.frame = shape, edge_points, frame
        self.elsewhere, self.near, self.samples, self.probes = elsewhere, near, samples, probes
        self.current_fit, self.allowed, self.nearer_than = current_fit, allowed, nearer_than

    def score(self, operation: str, size: float) -> tuple[float, float] | None:
        """The fit and surface deviation of the blend of that size (None: it cannot be made)."""
        try:
            blended, problems = brep.checked(brep.edge_blended(
                self.shape, operation, size * self.frame.scale, self.frame.model(self.edge_points),
                EDGE_POINT_TOLERANCE * brep.diagonal(self.shape)))
            if problems:
                raise brep.BrepError(problems[0])
            return near_fit(blended, self.frame, self.elsewhere, self.near, self.samples, self.probes)
        except (brep.BrepError, SecadError) as error:  # not made, or its solid cannot be triangulated
            log.debug("edge blend %s %.6g on %d edges: %s", operation, size, len(self.edge_points), error)
            return None

    def best(self, operation: str, measured: float, typed: dict[str, Any], scale: float,
             config: RefineConfig) -> tuple[float, float, float] | None:
        """The fit, deviation and size of the size taken for the operation, or None where no size lies
        on the region's surface (within `allowed`, nearer than the steps) and fits better."""
        passing = []
        for size, designers in size_candidates(measured, typed, scale, config.tessellation_sagitta, config.typed):
            scored = self.score(operation, size)
            if scored is None:
                continue
            fit, deviation = scored
            log.debug("edge blend %s %.6g on %d edges: fit %.5f (was %.5f), deviation %.3g (allowed %.3g, %s)",
                      operation, size, len(self.edge_points), fit, self.current_fit, deviation, self.allowed,
                      "as well" if self.nearer_than is None else f"{self.nearer_than:.3g}")
            if self.nearer_than is None:  # as well as the exact draft, to what a designer's number may lose
                fits = deviation <= self.allowed and fit >= self.current_fit - config.typed.max_fit_loss
            else:
                fits = (deviation <= min(self.allowed, self.nearer_than)
                        and fit > self.current_fit + config.edge_blends.min_gain)
            if fits:
                passing.append((designers, fit, deviation, size))
                if designers:
                    break  # the simplest designer's number that fits: it is the one taken
        if not passing:
            return None
        return chosen_size(passing, config.typed.max_fit_loss)[1:]


def blend_families(
    merged: list[tuple[BlendRegion, list[BlendRegion]]]
) -> list[list[tuple[BlendRegion, list[BlendRegion]]]]:
    """The blends grouped into families of equal ones (the same operation, width within
    SAME_SECTION, a fillet's radius too), largest first: a designer chamfers a pattern of holes, or
    rounds the edges of a pattern of bosses, in one operation, and the sections make one step for
    all of them (one cut sketch with a loop at each hole), which no single blend's removal leaves."""
    families: list[list[tuple[BlendRegion, list[BlendRegion]]]] = []
    for entry in merged:
        region = entry[0]
        for family in families:
            first = family[0][0]
            if OPERATIONS.get(first.kind) != OPERATIONS.get(region.kind) or first.on_bevel != region.on_bevel:
                continue
            widths = (width(first), width(region))
            if max(widths) > SAME_SECTION * min(widths):
                continue
            radii = (first.radius, region.radius)
            if OPERATIONS.get(region.kind) == "fillet" and None not in radii and max(radii) > SAME_SECTION * min(radii):
                continue
            family.append(entry)
            break
        else:
            families.append([entry])
    return families


def blend_attempts(
    merged: list[tuple[BlendRegion, list[BlendRegion]]]
) -> list[list[tuple[BlendRegion, list[BlendRegion]]]]:
    """The sets of blends to try, in order: each family of equal blends as one, then (where it has
    several) its blends one by one, as a family whose members differ in a way the grouping cannot
    see still has blends that can be made on their own."""
    attempts = []
    for family in blend_families(merged):
        attempts.append(family)
        if len(family) > 1:
            attempts.extend([entry] for entry in family)
    return attempts


def fit_edge_blends(
    program: dict[str, Any],
    built: Any,
    found: list[BlendRegion],
    samples: Any,
    config: RefineConfig,
    build: Build,
    units: str,
    typed: dict[str, Any],
    resolution: float = 0.0,
) -> tuple[dict[str, Any], Any, dict[str, Any]]:
    """The program (normalized) with the blends it can make as fillets and chamfers of its edges
    (program["edge_blends"]), the solid built from it, and a report; each made region's `made_as`
    is set. `build` builds a program as the refinement checks it; `typed` is the typed dimensions'
    report (its grid gives the designer's sizes); `resolution` the input's (0: an exact mesh)."""
    settings = config.edge_blends
    report: dict[str, Any] = {"tried": 0, "made": []}
    if resolution > 0 and not settings.on_points:
        report["skipped"] = "the input is read as points, whose surface does not tell a round from a chamfer"
        return program, built, report
    if not settings.enabled or built is None or not found:
        return program, built, report
    frame = SolidFrame(program, units)
    points = samples.points
    inside = program_inside(program, points)
    blends: list[dict[str, Any]] = list(program.get("edge_blends", []))
    made_near = np.zeros(len(points), dtype=bool)
    made: set[int] = set()  # ids of the regions made
    # the model without a family's steps, built once for every family that has the same steps (a
    # made blend changes the model, and the number of blends is part of the key)
    sharp_builds: dict[tuple[frozenset[int], int], tuple[Any, list[str]]] = {}
    usable = [entry for entry in merged_regions(found, config.blend_degrees)
              if OPERATIONS.get(entry[0].kind) is not None and entry[0].beyond_reach <= 0.5]
    for attempt in blend_attempts(usable):
        if report["tried"] >= settings.max_regions:
            break
        if any(id(region) in made for region, _ in attempt):
            continue
        report["tried"] += 1
        regions = [region for region, _ in attempt]
        operation = OPERATIONS[regions[0].kind]
        reaches = [width(region) for region in regions]
        reach = max(reaches)
        trees = [cKDTree(region.points) for region in regions]
        every_point = np.concatenate([region.points for region in regions])
        tree = cKDTree(every_point)
        near = tree.query(points)[0] <= 2.0 * reach
        probes = every_point[:: max(1, len(every_point) // settings.probes)]

        steps = steps_of(program, inside, points, tree, reach)
        # a bevel the model has as a drafted extrusion is replaced only with that extrusion
        on_bevel = all(region.on_bevel for region in regions)
        cylinders = {int(c.get("index", p)): c for p, c in enumerate(program["cylinders"])}
        if on_bevel and not any(taper_offset(cylinders[index]) for index in steps if index in cylinders):
            log.debug("%s of %d regions on drafted walls: no drafted step (steps %s)", operation, len(regions),
                      sorted(steps))
            continue
        sharp = program_without(program, steps) if steps else program
        if sharp is None:
            log.debug("%s of %d regions: its steps are the whole model", operation, len(regions))
            continue
        sharp_built = built
        if steps:
            # the edges the regions run along counted first on the cylinders that stay, each as built
            # alone: the model's edges are theirs, split or hidden by the booleans, so a polygon's many
            # there leave the model along many too, and the model without the steps is not built
            pieces = [built.shown.cylinders[index] for index in tree_leaves(boolean_tree(sharp))
                      if built.shown is not None and index in built.shown.cylinders]
            on_pieces = edges_along_pieces(pieces, trees, reaches, frame, config)
            if max(on_pieces) > settings.max_piece_edges:
                log.debug("%s of %d regions (steps %s): edges along them on the cylinders that stay %s", operation,
                          len(regions), sorted(steps), on_pieces)
                continue
            key = (frozenset(steps), len(blends))
            if key not in sharp_builds:
                sharp_builds[key] = build({**sharp, "edge_blends": blends})
            sharp_built, problems = sharp_builds[key]
            if problems:
                log.debug("%s of %d regions: the model without steps %s does not build (%s)", operation,
                          len(regions), sorted(steps), problems[0])
                continue
        # each blend runs along its own few edges (many along one are a polygon's, no designer's blend)
        alongs = [edges_along(sharp_built.shape, each_tree, each_reach, frame, config)
                  for each_tree, each_reach in zip(trees, reaches, strict=True)]
        if not all(alongs) or max(len(along) for along in alongs) > settings.max_edges:
            log.debug("%s of %d regions (steps %s): edges along them %s", operation, len(regions), sorted(steps),
                      [len(along) for along in alongs])
            continue
        along = [edge for each in alongs for edge in each]
        current_fit, current_deviation = near_fit(built.shape, frame, inside, near, samples, probes)
        sharp_inside = program_inside(sharp, points)
        trial = Trial(sharp_built.shape, [point.tolist() for point, _ in along], frame, sharp_inside, near, samples,
                      probes, current_fit, settings.max_deviation * reach + config.tessellation_sagitta,
                      None if on_bevel else settings.deviation_drop * current_deviation)
        # a chamfer's size as far as its flat reaches from its edges, the median over the family
        edge_distance = float(np.median([
            np.percentile(cKDTree(np.concatenate([samples_of_edge for _, samples_of_edge in each])).query(
                region.points)[0], 99)
            for region, each in zip(regions, alongs, strict=True)]))
        radii = [region.radius for region in regions if region.radius is not None]
        # on points the region's kind is not to be trusted (a chamfer's staircase reads as a round):
        # both operations are tried, the better fit kept
        tried = (operation,) if resolution <= 0 else ("chamfer", "fillet")
        results = []
        for each in tried:
            # a fillet's radius as fitted to its surface (its points near the faces it joins are no
            # longer oblique, so they fall short of its tangent lines); a chamfer's size as far as its
            # flat reaches from the edges
            measured = float(np.median(radii)) if each == "fillet" and radii else edge_distance
            best = trial.best(each, measured, typed, float(program["normalization"]["scale"]), config)
            if best is not None:
                results.append((best[0], each, best))
        if not results:
            continue
        _, operation, (fit, deviation, size) = max(results, key=lambda entry: entry[0])
        blend = {"operation": operation, "size": size, "edges": trial.edge_points}
        blended = {**sharp, "edge_blends": [*blends, blend]}
        blended_built, problems = build(blended)
        if problems:
            log.debug("edge blend %s %.6g: the program does not build (%s)", operation, size, problems[0])
            continue
        program, built = blended, blended_built
        blends = list(program["edge_blends"])
        inside = sharp_inside
        made_near |= near
        for region, members in attempt:
            made.add(id(region))
            for member in members:
                member.made_as = {"operation": operation, "size": size, "edges": len(along)}
        report["made"].append({
            "kind": regions[0].kind, "operation": operation, "size": round(size * frame.scale, 6),
            "edges": len(along), "regions": sum(len(members) for _, members in attempt),
            "steps_removed": sorted(steps),
            "in_place_of": "drafted extrusions" if on_bevel else "steps",
            "fit_before": round(current_fit, 5), "fit_after": round(fit, 5),
            "deviation_before": round(current_deviation * frame.scale, 6),
            "deviation_after": round(deviation * frame.scale, 6),
        })
    if report["made"]:
        # the samples near every blend made, tested against the final solid
        inside = program_inside(program, points)
        inside[made_near] = solid_fit(solid_mesh(built.shape, frame), points[made_near], points[:1])[0]
        report["inside"] = inside
    return program, built, report
