"""refine_program: a network program made exact from the input.

The network's cylinders are the proposal: each one whose extrusion axis lies within a few degrees of
one of the input's dominant planar directions is snapped to it, its caps move to the input's cap
planes and its profile becomes the part of the input's sections that it covers at all its heights.
Those cylinders join the extrusions that the input's own slabs offer (per axis: the region present at
every height of a range of slabs, the region present at some height, the region empty at every
height), and the selection keeps as few as fit the input on occupancy samples. The result is built and
checked as a B-rep; a cylinder whose fitted curves fail is rebuilt from the exact section polygon, and
a refined model that fits the samples worse than the network's program gives way to it.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import shapely
from shapely.geometry import MultiPolygon

from secad.cad import brep
from secad.cad.program import count_primitives
from secad.cad.refine import sections
from secad.cad.refine.assembly import Extrusion, assemble, chosen_extrusions
from secad.cad.refine.axes import candidate_axes, snap_axis
from secad.cad.refine.blends import blend_regions, blends_report
from secad.cad.refine.config import RefineConfig
from secad.cad.refine.edge_blends import OPERATIONS, fit_edge_blends
from secad.cad.refine.fitting import OrientedPoints
from secad.cad.refine.occupancy import cylinder_inside, occupancy_iou, program_inside, sketch_region
from secad.cad.refine.regions import clean_region, overlay
from secad.cad.refine.selection import (
    ADD,
    Candidate,
    Pool,
    Selection,
    loop_price,
    occupancy_samples,
    select,
)
from secad.cad.refine.surface import Surface
from secad.cad.refine.typed import refined_typed
from secad.cad.solid import build_solid, unmeshed_problem

log = logging.getLogger(__name__)


@dataclass
class RefinementResult:
    """The refined program (normalized units), what the refinement did and, where it was applied, the
    solid built from the program in the units `refine_program` was asked for (a BuiltSolid)."""

    program: dict[str, Any]
    report: dict[str, Any] = field(default_factory=dict)
    solid: Any = None


# ------------------------------------------------------------------------------ network cylinders


def _network_candidates(
    program: dict[str, Any], pool: Pool, config: RefineConfig
) -> tuple[list[Candidate], list[dict[str, Any]]]:
    """Per network cylinder: the snapped, section-profiled candidate (or the cylinder as it is, when
    its axis is near no dominant direction) and the report entry."""
    axes = [d.axis for d in pool.decompositions]
    candidates: list[Candidate] = []
    entries: list[dict[str, Any]] = []
    for position, cylinder in enumerate(program["cylinders"]):
        index = int(cylinder.get("index", position))
        rotation = np.asarray(cylinder["rotation"], dtype=np.float64)
        entry: dict[str, Any] = {"index": index}
        axis, angle = snap_axis(rotation[2], axes, config)
        entry["axis_degrees"] = round(float(angle), 4)
        if axis is None:
            entry.update(axis_snapped=False, profile_source="network")
            mask = cylinder_inside(cylinder, pool.samples.points)
            candidate = Candidate(ADD, "network", -1, 0.0, 0.0, network_index=index, mask=mask, cylinder=cylinder)
            pool.candidates.append(candidate)
            candidates.append(candidate)
            entries.append(entry)
            continue
        which = next(position for position, known in enumerate(axes) if known is axis)
        decomposition = pool.decompositions[which]
        normal = axis.normal
        origin = np.asarray(cylinder["origin"], dtype=np.float64)
        half = float(cylinder["half_height"])
        sign = 1.0 if float(rotation[2] @ normal) >= 0 else -1.0
        center = float(origin @ normal)
        extent = half * abs(float(rotation[2] @ normal))
        low, high = center - extent, center + extent
        levels = decomposition.levels
        snapped_low = _nearest_level(levels, low, config.cap_snap_distance)
        snapped_high = _nearest_level(levels, high, config.cap_snap_distance)
        first = int(np.searchsorted(levels, snapped_low + 1e-9, side="right") - 1)
        last = int(np.searchsorted(levels, snapped_high - 1e-9, side="left") - 1)
        entry.update(axis_snapped=True, axis=normal.tolist(), axis_sign=sign)
        if not (0 <= first <= last < len(decomposition.slabs)):
            entry.update(profile_source="network", note="its extent holds no slab of the input")
            entries.append(entry)
            continue
        entry["caps_moved"] = [round(float(levels[first] - low), 6), round(float(levels[last + 1] - high), 6)]
        region = _projected_region(cylinder, axis.frame)
        grown = region.buffer(config.region_margin) if not region.is_empty else region
        inter = sections.range_intersection(decomposition, first, last, config.coordinate_grid, config.min_region_area)
        profile = _network_profile(inter, grown, config)
        if profile.is_empty:
            entry.update(profile_source="network", note="its region covers none of the input's sections")
            entries.append(entry)
            continue
        candidate = pool.add_network_candidate(which, float(levels[first]), float(levels[last + 1]), profile, index)
        candidate.first, candidate.last = first, last
        candidates.append(candidate)
        entry["profile_source"] = "section"
        entries.append(entry)
    return candidates, entries


def _network_profile(section: MultiPolygon, grown: shapely.Geometry, config: RefineConfig) -> MultiPolygon:
    """The part of the section that a network cylinder's grown region picks. The region decides which
    parts of the section the cylinder extrudes, not where their edges lie: a piece of the section that
    it misses and that is nowhere thicker than twice `region_margin` (a corner the network rounded off)
    stays in the profile, so that no edge of the profile is the network's."""
    profile = overlay("intersection", section, grown, config.coordinate_grid)
    missed = overlay("difference", section, profile, config.coordinate_grid)
    pieces = [g for g in getattr(missed, "geoms", [missed]) if g.geom_type == "Polygon" and not g.is_empty]
    slivers = [piece for piece in pieces if piece.buffer(-config.region_margin).is_empty]
    if slivers:
        profile = overlay("union", [profile, *slivers], None, config.coordinate_grid)
    return clean_region(profile, config.coordinate_grid, config.min_region_area)


def _nearest_level(levels: np.ndarray, height: float, reach: float) -> float:
    nearest = float(levels[int(np.argmin(np.abs(levels - height)))])
    return nearest if abs(nearest - height) <= reach else float(np.clip(height, levels[0], levels[-1]))


def _projected_region(cylinder: dict[str, Any], frame: np.ndarray) -> shapely.Geometry:
    """The network sketch region seen along another frame's normal (the cylinder's axis snapped)."""
    region = sketch_region(cylinder["loops"])
    if region.is_empty:
        return region
    rotation = np.asarray(cylinder["rotation"], dtype=np.float64)
    origin = np.asarray(cylinder["origin"], dtype=np.float64)
    # the sketch plane to the frame's plane: an affine map, nearly a rotation when the axes agree
    to_world = rotation[:2].T  # (3, 2)
    linear = frame[:2] @ to_world  # (2, 2)
    shift = frame[:2] @ origin
    matrix = [linear[0, 0], linear[0, 1], linear[1, 0], linear[1, 1], shift[0], shift[1]]
    return shapely.affinity.affine_transform(region, matrix)


def step_problems(shape: Any) -> list[str]:
    """What BRepCheck finds wrong with the solid once written to STEP and read back, or which of its
    faces the mesher then cannot fill (the STEP writer can turn a face's curves into ones that no
    longer bound it cleanly)."""
    import tempfile
    from pathlib import Path

    import build123d

    from secad.cad.solid import as_build123d

    with tempfile.TemporaryDirectory(prefix="secad-refine-") as folder:
        path = Path(folder) / "check.step"
        try:
            build123d.export_step(as_build123d(shape), str(path))
            read = build123d.import_step(str(path)).wrapped
        except Exception as error:  # OpenCascade's writer and reader raise their own types
            return [f"the STEP round trip failed ({error})"]
        found = brep.problems(read)
        if not found:
            unmeshed = brep.untriangulated_faces(read, brep.diagonal(read))
            found = [unmeshed_problem(unmeshed)] if unmeshed else []
        return [f"after a STEP round trip: {problem}" for problem in found]


def _acceptable(program: dict[str, Any], config: RefineConfig, units: str) -> tuple[Any, list[str]]:
    """The solid of a normalized program built in `units` and what is wrong with it (nothing: a valid
    solid of every cylinder)."""
    built = build_solid(in_input_units(program) if units == "input" else program)
    found = list(built.problems) + [f"cylinder {f.index}: {f.stage}: {f.reason}" for f in built.failures]
    if not found and config.check_step:
        found = step_problems(built.shape)
    return built, found


def _blended(
    refined: dict[str, Any], built: Any, found: list[Any], samples: Any, config: RefineConfig, units: str,
    typed: dict[str, Any], resolution: float,
) -> tuple[dict[str, Any], Any, dict[str, Any]]:
    """`fit_edge_blends` of the refined program. A trimmed program is tried without its trim first:
    the rim of a tilted extrusion reaches out of the input's box where the designer rounded or
    chamfered it, the trim cuts off the sharp edge the blend needs, and once the blend is made the
    solid may lie within the box; then the trim is left out."""
    def acceptable(program: dict[str, Any]) -> tuple[Any, list[str]]:
        return _acceptable(program, config, units)

    settings = config.edge_blends
    can_blend = settings.enabled and (resolution == 0 or settings.on_points)
    if "trim" in refined and can_blend and any(OPERATIONS.get(region.kind) is not None for region in found):
        untrimmed = {key: value for key, value in refined.items() if key != "trim"}
        untrimmed_built, problems = acceptable(untrimmed)
        if not problems:
            program, blended_built, report = fit_edge_blends(
                untrimmed, untrimmed_built, found, samples, config, acceptable, units, typed, resolution
            )
            box = (in_input_units(refined) if units == "input" else refined)["trim"]
            lower, upper = brep.bounds(blended_built.shape)
            if report["made"] and np.all(np.asarray(lower) >= box["min"]) and np.all(np.asarray(upper) <= box["max"]):
                return program, blended_built, report
    return fit_edge_blends(refined, built, found, samples, config, acceptable, units, typed, resolution)


def _exact_positions(built: Any, indices: list[int], extrusions: list[Extrusion]) -> tuple[set[int], set[int]]:
    """Which extrusions (positions) to draw with their exact section polygons after a fitted build
    failed: the fewest (those that failed, and of the cylinders sharing a face the mesher cannot fill,
    the one of least volume: a sliver between two is gone once either is drawn otherwise), and every
    one named (the fewest, and all cylinders that bring such faces)."""
    position = {index: p for p, index in enumerate(indices)}
    failed = {position[f.index] for f in built.failures if f.index in position}
    named = failed | {position[i] for i in built.unmeshable if i in position}
    fewest = set(failed)
    owned = {i for owners in built.unmeshed_face_owners for i in owners}
    fewest |= {position[i] for i in built.unmeshable if i in position and i not in owned}
    for owners in built.unmeshed_face_owners:
        candidates = [position[i] for i in owners if i in position]
        if candidates and not fewest.intersection(candidates):
            fewest.add(min(candidates, key=lambda p: (extrusions[p].region.area * (extrusions[p].high
                                                                                   - extrusions[p].low), p)))
    return fewest, named


def _build(
    extrusions: list[Extrusion],
    program: dict[str, Any],
    first_index: int,
    config: RefineConfig,
    bounds: np.ndarray | None,
    units: str,
    oriented: OrientedPoints | None = None,
) -> tuple[dict[str, Any] | None, Any, dict[str, Any]]:
    """Assemble and build the extrusions: with fitted curves; else with the exact section polygons
    on the fewest cylinders, then on every one named, then everywhere (`_exact_positions`); else one
    extrusion at a time, leaving out those that break the solid. `oriented`: the input's points and
    normals that fitted curves are refitted to (`Surface.oriented_points`)."""
    notes: dict[str, Any] = {"attempts": []}
    refined, indices = assemble(extrusions, program, first_index, config, set(), bounds, True, oriented)
    built, found = _acceptable(refined, config, units)
    notes["attempts"].append({"curves": "fitted", "problems": found[:3]})
    if not found:
        notes["exact_polygons"] = []
        return refined, built, notes
    every = set(range(len(extrusions)))
    fewest, named = _exact_positions(built, indices, extrusions)
    ladder = [("exact where it failed", fewest, True)] if fewest != named else []
    ladder += [("exact", named or every, True), ("exact, unshared", every, False)]
    for attempt, exact, shared in ladder:
        refined, indices = assemble(extrusions, program, first_index, config, exact, bounds, shared, oriented)
        built, found = _acceptable(refined, config, units)
        notes["attempts"].append({"curves": attempt, "problems": found[:3]})
        if not found:
            notes["exact_polygons"] = sorted(indices[p] for p in exact)
            return refined, built, notes
    kept: list[int] = []
    best: tuple[dict[str, Any], Any] | None = None
    builds = 0
    for position in range(len(extrusions)):
        trial = kept + [position]
        if not any(extrusions[p].operation == ADD for p in trial):
            continue
        chosen = [extrusions[p] for p in trial]
        every = set(range(len(trial)))
        for exact_positions, shared in ((set(), True), (every, True), (every, False)):
            if builds == config.fallback_builds:
                break
            builds += 1
            refined, _ = assemble(chosen, program, first_index, config, exact_positions, bounds, shared, oriented)
            built, found = _acceptable(refined, config, units)
            if not found:
                kept, best = trial, (refined, built)
                break
        if builds == config.fallback_builds:
            notes["builds_spent"] = True  # the rest are left out: each trial is a full build
            break
    notes["fallback_builds"] = builds
    left_out = [p for p in range(len(extrusions)) if p not in kept]
    notes["left_out_extrusions"] = left_out
    if best is None:
        return None, None, notes
    return best[0], best[1], notes


# ------------------------------------------------------------------------------------- entry point


def refine_program(
    program: dict[str, Any], surface: Surface, config: RefineConfig | None = None, units: str = "normalized"
) -> RefinementResult:
    """Refine a program in normalized units against the input surface (see the module docstring).

    Returns the refined program (normalized units, a boolean tree of unions and differences, no trim
    box: every extrusion lies within the input's extent) and a report: per network cylinder what
    changed, the extrusions added and cut, the fit on occupancy samples before and after, timings.
    `units` ("normalized" or "input", by the program's normalization) are those the solid will be
    built in: each attempt to build it is checked there, as OpenCascade can reject in one what it
    accepts in the other (a face it cannot triangulate).
    """
    if units not in ("normalized", "input"):
        raise ValueError(f"units must be 'normalized' or 'input', not {units!r}")
    config = config or RefineConfig()
    tessellation = surface.tessellation(config)
    config = config.for_tessellation(tessellation.sagitta, tessellation.turn_degrees).for_resolution(surface.resolution)
    if program.get("units", "normalized") != "normalized":
        raise ValueError("refine_program takes a program in normalized units")
    timings: dict[str, float] = {}
    started = time.perf_counter()
    axes = candidate_axes(surface, config)
    timings["axes"] = time.perf_counter() - started

    started = time.perf_counter()
    decompositions = [d for d in (sections.decompose(surface, axis, config) for axis in axes) if d is not None]
    if not decompositions and axes:
        # every axis cuts the input into more slabs than allowed: the best one all the same
        decompositions = [sections.decompose(surface, axes[0], replace(config, max_slabs=10**9))]  # type: ignore[list-item]
    timings["sections"] = time.perf_counter() - started

    started = time.perf_counter()
    samples = occupancy_samples(surface, config)
    timings["samples"] = time.perf_counter() - started

    started = time.perf_counter()
    pool = Pool(decompositions, samples, config)
    slab_candidates = list(pool.candidates)
    network_candidates, cylinder_entries = _network_candidates(program, pool, config)
    timings["candidates"] = time.perf_counter() - started

    started = time.perf_counter()
    trials: dict[str, Selection] = {}
    pool.candidates = slab_candidates
    trials["slabs"] = select(pool, config)
    if network_candidates:
        pool.candidates = slab_candidates + network_candidates
        trials["slabs+network"] = select(pool, config)
    price = loop_price(samples.inside, config)

    def cost(selection: Selection) -> float:
        return selection.error_after + price * sum(choice.loops for choice in selection.choices)

    # on a tie the model that keeps the network's cylinders wins: it is the proposal made exact
    chosen_name = min(sorted(trials, key=lambda name: "network" not in name), key=lambda name: cost(trials[name]))
    selection = trials[chosen_name]
    if not selection.choices:
        # nothing pays for its loops (a part too small for the samples): the one that fits best
        selection = select(pool, replace(config, min_gain=0.0, max_extrusions=1))
    timings["selection"] = time.perf_counter() - started

    network_inside = (
        program_inside(program, samples.points) if program["cylinders"] else np.zeros(len(samples.inside), bool)
    )
    fit_before = occupancy_iou(network_inside, samples.inside)
    # The first samples are uniform in the part's box, as the evaluation's are; the rest lie within
    # surface_offset of the surface, where a model exact to the input's tessellation still differs.
    uniform = slice(0, config.occupancy_uniform)
    uniform_before = occupancy_iou(network_inside[uniform], samples.inside[uniform])

    started = time.perf_counter()
    first_index = 1 + max([int(c.get("index", p)) for p, c in enumerate(program["cylinders"])], default=-1)
    extrusions = chosen_extrusions(selection.choices, pool, config)
    refined, built, notes = (
        _build(extrusions, program, first_index, config, surface.bounds, units, surface.oriented_points())
        if extrusions
        else (None, None, {})
    )
    timings["build"] = time.perf_counter() - started
    # the designer's numbers: the built program snapped to its grid where it still fits and builds
    started = time.perf_counter()
    refined, built, typed = refined_typed(
        refined, built, samples, surface, config, lambda p: _acceptable(p, config, units), tessellation.sagitta
    )
    timings["typed"] = time.perf_counter() - started
    # the faces no extrusion has, and those of them the designer made as fillets and chamfers of edges
    started = time.perf_counter()
    found = blend_regions(surface, refined, config) if refined is not None else []
    timings["blends"] = time.perf_counter() - started
    started = time.perf_counter()
    refined, built, edge_blends = (
        _blended(refined, built, found, samples, config, units, typed, float(surface.resolution))
        if refined is not None
        else (refined, built, {"tried": 0, "made": []})
    )
    timings["edge_blends"] = time.perf_counter() - started

    # a fillet or chamfer is no extrusion: the samples near one were tested against the built solid
    refined_inside = edge_blends.pop("inside", None)
    if refined_inside is None and refined is not None:
        refined_inside = program_inside(refined, samples.points)
    fit_after = occupancy_iou(refined_inside, samples.inside) if refined_inside is not None else 0.0
    uniform_after = (
        occupancy_iou(refined_inside[uniform], samples.inside[uniform]) if refined_inside is not None else 0.0
    )
    use_refined = refined is not None and built is not None and built.valid and fit_after >= fit_before
    kept_network = {i for e in extrusions for i in e.network}
    for entry in cylinder_entries:
        entry["kept"] = entry["index"] in kept_network
    report: dict[str, Any] = {
        "applied": bool(use_refined),
        "strategy": chosen_name,
        "strategies": {name: {"error": s.error_after, "extrusions": len(s.choices)} for name, s in trials.items()},
        "axes": [
            {"normal": d.axis.normal.tolist(), "explained": round(d.axis.explained, 4), "slabs": len(d.slabs)}
            for d in decompositions
        ],
        "cylinders": cylinder_entries,
        "extrusions": [
            {"operation": e.operation, "sources": e.sources, "network": e.network, "low": e.low, "high": e.high}
            | ({"sections_taper_degrees": round(-math.degrees(math.atan(e.rate)), 6)} if e.rate else {})
            for e in extrusions
        ],
        "fit_before": {"iou": round(fit_before, 5), "uniform_iou": round(uniform_before, 5)},
        "fit_after": {"iou": round(fit_after, 5), "uniform_iou": round(uniform_after, 5)},
        # what the fits are measured against: a scan's (or a sampled mesh's) inside test is the winding
        # number of its points, which can be wrong where the points are (thin walls, a closed side)
        "fit_against": (
            "the scan's inside test (winding number of its oriented points)"
            if surface.resolution > 0
            else "the input's surface (its generalized winding number)"
        ),
        "samples": int(len(samples.inside)),
        "input_resolution": float(surface.resolution),
        # the cone within which the axes' caps were counted: wider than their walls' band where the
        # input's normals tilt by more (a noisy scan's)
        "cap_degrees": round(float(surface.cap_degrees(config.face_axis_degrees)), 4),
        # the input's tessellation as measured, and the arc tolerances it set (normalized units, degrees)
        "tessellation": {
            "measured_sagitta": float(tessellation.sagitta),
            "measured_turn_degrees": round(float(tessellation.turn_degrees), 4),
            "tessellation_sagitta": float(config.tessellation_sagitta),
            "corner_degrees": round(float(config.corner_degrees), 4),
        },
        "selection_log": selection.log,
        "build": notes,
        "timings": {key: round(value, 4) for key, value in timings.items()},
    }
    report["typed_dimensions"] = typed
    if refined is not None:
        report["relations"] = sum(len(c.get("relations", [])) for c in refined["cylinders"])
        report["num_primitives"] = count_primitives(refined)
        report["valid"] = bool(built is not None and built.valid)
    report["edge_blends"] = edge_blends
    started = time.perf_counter()
    returned = refined if use_refined else program
    normalization = returned.get("normalization", {"center": [0.0, 0.0, 0.0], "scale": 1.0})
    if not use_refined:
        found = blend_regions(surface, returned, config)
    report["blends"] = blends_report(found, normalization, units, config.blend_reach)
    report["timings"]["blends"] = round(timings["blends"] + time.perf_counter() - started, 4)
    if not use_refined:
        reason = (
            "no extrusion fits the input"
            if refined is None
            else (
                "the refined solid is not valid"
                if not (built is not None and built.valid)
                else "the network's program fits better"
            )
        )
        report["kept_network_because"] = reason
        log.info("refinement not applied: %s", reason)
        return RefinementResult(program, report)
    return RefinementResult(refined, report, built)


def in_input_units(program: dict[str, Any]) -> dict[str, Any]:
    """A normalized program (what refine_program returns) in the input's units, by its normalization:
    x_input = x * scale + center (edge blends' sizes and points too). Boolean tree and relations stay
    as they are (they name positions)."""
    from secad.cad.curves import scale_curve
    from secad.cad.program import round_program

    if program.get("units") != "normalized":
        raise ValueError("in_input_units takes a program in normalized units")
    center = np.asarray(program["normalization"]["center"], dtype=np.float64)
    scale = float(program["normalization"]["scale"])
    cylinders = []
    for cylinder in program["cylinders"]:
        entry = dict(cylinder)
        entry["origin"] = (np.asarray(cylinder["origin"], dtype=np.float64) * scale + center).tolist()
        entry["half_height"] = float(cylinder["half_height"]) * scale
        entry["loops"] = [
            {**loop, "curves": [scale_curve(curve, scale) for curve in loop["curves"]]} for loop in cylinder["loops"]
        ]
        cylinders.append(entry)
    converted = {**program, "units": "input", "cylinders": cylinders}
    if "trim" in program:
        converted["trim"] = {
            key: (np.asarray(program["trim"][key], dtype=np.float64) * scale + center).tolist()
            for key in ("min", "max")
        }
    if "edge_blends" in program:
        converted["edge_blends"] = [
            {**blend, "size": float(blend["size"]) * scale,
             "edges": (np.asarray(blend["edges"], dtype=np.float64) * scale + center).tolist()}
            for blend in program["edge_blends"]
        ]
    return round_program(converted)
