"""The input's faces that no extrusion of the model can have: fillets and rounds across an extrusion's
caps, chamfers, drafts and doubly curved blends, each with how far the model stays from it.

An extrusion's surface has normals of two kinds only: along its axis (its caps) and perpendicular to it
(its walls, whose profile may hold arcs: a fillet along the extrusion is exact), or tilted towards it by
its draft where it is tapered. A point of the input
whose normal is oblique to every axis of the model lies on a face the model can only approximate, by
the steps of its slabs or by a corner. Such points are grouped into connected regions, and each region
is described the way a designer would name it: a cylindrical blend (its axis and radius, a round when
convex, a fillet when concave), one revolved about an axis of the model (a round or fillet on a circular
edge: its tube and ring radii), a conical or planar one (a chamfer or a draft) or a doubly curved one.
On a scan, whose normals come from neighbourhoods and turn over about its resolution at every corner,
only regions the model stays farther than that resolution from, on average, are listed.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import shapely
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from secad.cad.program import taper_offset
from secad.cad.refine.occupancy import program_inside, sketch_region


@dataclass
class BlendRegion:
    """One connected region of the input that no extrusion of the model has, in normalized units."""

    # "round", "fillet", "round on a circular edge", "fillet on a circular edge", "chamfer or draft",
    # "conical chamfer or draft", "doubly curved"
    kind: str
    area_share: float  # of the input's surface
    centroid: np.ndarray
    normal: np.ndarray  # the mean normal (a plane's normal)
    axis: np.ndarray | None  # a cylindrical blend's axis
    radius: float | None  # a cylindrical blend's radius, or a revolved one's tube radius
    ring_radius: float | None  # a revolved blend's distance of its tube's centres from its axis
    half_angle: float | None  # a conical blend's angle (degrees) between its normals and its axis
    mean_deviation: float | None  # distance of the model's surface along the normals (None: beyond reach)
    max_deviation: float | None
    beyond_reach: float  # share of the probed samples with no model surface within RefineConfig.blend_reach
    points: np.ndarray  # (K, 3) the region's surface samples
    normals: np.ndarray  # (K, 3) their unit normals
    # how the model has it, where it is made as an edge blend (secad.cad.refine.edge_blends)
    made_as: dict[str, Any] | None = None
    # it lies on a steep drafted wall of the model (a bevel the model has exactly): a chamfer may
    # take that wall's place where it fits as well; otherwise it is no blend to report
    on_bevel: bool = False


def oblique_mask(normals: np.ndarray, axes: np.ndarray, degrees: float) -> np.ndarray:
    """Which normals are farther than `degrees` from being parallel or perpendicular to every axis."""
    if len(axes) == 0:
        return np.ones(len(normals), dtype=bool)
    cosines = np.abs(normals @ axes.T)  # (N, A)
    limit = np.sin(np.radians(degrees))
    cap_or_wall = (cosines >= np.cos(np.radians(degrees))) | (cosines <= limit)
    return ~cap_or_wall.any(axis=1)


def on_drafted_walls(
    points: np.ndarray, normals: np.ndarray, program: dict[str, Any], reach: float, degrees: float
) -> np.ndarray:
    """Which surface points lie on a drafted wall of the program: within `reach` of a tapered
    cylinder's side at their height, their normals within `degrees` of its draft."""
    return drafted_wall_of(points, normals, program, reach, degrees) >= 0


def drafted_wall_of(
    points: np.ndarray, normals: np.ndarray, program: dict[str, Any], reach: float, degrees: float
) -> np.ndarray:
    """For each surface point, the position in program["cylinders"] of the tapered cylinder on whose
    drafted wall it lies (see `on_drafted_walls`), or -1."""
    found = np.full(len(points), -1, dtype=np.int64)
    for position, cylinder in enumerate(program["cylinders"]):
        offset = taper_offset(cylinder)
        if offset == 0.0:
            continue
        rotation = np.asarray(cylinder["rotation"], dtype=np.float64)
        local = (points - np.asarray(cylinder["origin"], dtype=np.float64)) @ rotation.T
        half = float(cylinder["half_height"])
        tilt = np.degrees(np.arccos(np.clip(np.abs(normals @ rotation[2]), 0.0, 1.0)))
        drafted = np.abs(tilt - (90.0 - abs(float(cylinder["taper"])))) <= degrees
        near = np.flatnonzero((np.abs(local[:, 2]) <= half + reach) & drafted)
        region = sketch_region(cylinder["loops"])
        if not len(near) or region.is_empty:
            continue
        planar = local[near, :2]
        shapely.prepare(region)
        inside = shapely.contains_xy(region, planar[:, 0], planar[:, 1])
        distance = shapely.distance(region.boundary, shapely.points(planar))
        along = np.clip((local[near, 2] + half) / (2.0 * half), 0.0, 1.0)
        # on the side at its height, the outline has moved outward by offset * along
        on_side = np.abs(np.where(inside, distance, -distance) + offset * along) <= reach
        found[near[on_side & (found[near] < 0)]] = position
    return found


def regions(points: np.ndarray, link: float, min_points: int) -> list[np.ndarray]:
    """Connected groups of points whose neighbours lie within `link`, largest first; smaller groups dropped."""
    if len(points) == 0:
        return []
    pairs = cKDTree(points).query_pairs(link, output_type="ndarray")
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(len(points), len(points)))
    count, labels = connected_components(graph, directed=False)
    groups = [np.flatnonzero(labels == label) for label in range(count)]
    return sorted((g for g in groups if len(g) >= min_points), key=lambda g: (-len(g), int(g[0])))


def grown_cone(
    members: np.ndarray, points: np.ndarray, normals: np.ndarray, axis: np.ndarray, half_angle: float,
    link: float, degrees: float,
) -> np.ndarray:
    """The indices of a conical region's samples (`members` of all `points`) with the samples added
    whose normals keep the region's `half_angle` to its `axis` (within `degrees`) and that lie within
    `link` of it, again and again: the rest of the cone, where it was parted from the region."""
    turning = np.degrees(np.arccos(np.clip(np.abs(normals @ axis), 0.0, 1.0)))
    on_cone = np.abs(turning - half_angle) <= degrees
    on_cone[members] = False
    candidates = np.flatnonzero(on_cone)
    if not len(candidates):
        return members
    tree = cKDTree(points[candidates])
    taken = np.zeros(len(candidates), dtype=bool)
    frontier = points[members]
    while len(frontier):
        near = {index for found in tree.query_ball_point(frontier, link) for index in found}
        new = np.array(sorted(index for index in near if not taken[index]), dtype=np.int64)
        taken[new] = True
        frontier = points[candidates[new]]
    return np.sort(np.concatenate([members, candidates[taken]]))


def fit_cylinder(points: np.ndarray, normals: np.ndarray, axis: np.ndarray) -> tuple[float, float]:
    """The signed radius r (positive: convex, the centre behind the surface) and RMS residual of
    points = centre + r * normals, across `axis`, by least squares."""
    frame = np.linalg.svd(np.eye(3) - np.outer(axis, axis))[0][:, :2]
    across, facing = points @ frame, normals @ frame
    lengths = np.linalg.norm(facing, axis=1, keepdims=True)
    facing = facing / np.maximum(lengths, 1e-12)
    count = len(points)
    design = np.zeros((2 * count, 3))
    design[0::2, 0], design[1::2, 1] = 1.0, 1.0
    design[0::2, 2], design[1::2, 2] = facing[:, 0], facing[:, 1]
    solution, *_ = np.linalg.lstsq(design, across.reshape(-1), rcond=None)
    residual = design @ solution - across.reshape(-1)
    return float(solution[2]), float(np.sqrt(np.mean(residual**2) * 2))


def fit_torus(points: np.ndarray, normals: np.ndarray, axis: np.ndarray) -> tuple[float, float, float]:
    """A blend revolved about a line along `axis` (a round on a circular edge): the signed tube radius r
    (positive: convex), the ring radius R and the RMS residual, by least squares. The axis's position is
    where the normals' lines, seen along it, meet; each point is then centre-of-tube + r * normal in the
    plane through the axis (the meridian), the tube's centres on one circle of radius R."""
    frame = np.linalg.svd(np.eye(3) - np.outer(axis, axis))[0][:, :2]
    across, facing = points @ frame, normals @ frame
    lengths = np.linalg.norm(facing, axis=1)
    usable = lengths > 1e-6
    if np.count_nonzero(usable) < 3:
        return 0.0, 0.0, np.inf
    # lines through `across` along `facing`: the point nearest to all of them, in the plane across the axis
    centre = meeting_point(across[usable], facing[usable] / lengths[usable, None])
    outwards = across - centre
    distance = np.linalg.norm(outwards, axis=1)
    radial = outwards / np.maximum(distance[:, None], 1e-12)
    heights, normal_up = points @ axis, normals @ axis
    normal_out = np.einsum("ij,ij->i", facing, radial)
    count = len(points)
    design = np.zeros((2 * count, 3))
    design[0::2, 0], design[0::2, 2] = 1.0, normal_out  # distance = R + r * normal_out
    design[1::2, 1], design[1::2, 2] = 1.0, normal_up  # height = H + r * normal_up
    target = np.empty(2 * count)
    target[0::2], target[1::2] = distance, heights
    solution, *_ = np.linalg.lstsq(design, target, rcond=None)
    residual = design @ solution - target
    return float(solution[2]), float(solution[0]), float(np.sqrt(np.mean(residual**2) * 2))


def meeting_point(points: np.ndarray, directions: np.ndarray) -> np.ndarray:
    """The point nearest, by least squares, to the lines through `points` along unit `directions`
    (2D: the axis of a surface of revolution seen along it, where its normals' lines meet)."""
    perpendicular = np.eye(points.shape[1])[None] - directions[:, :, None] * directions[:, None, :]
    return np.linalg.lstsq(perpendicular.sum(axis=0), (perpendicular @ points[:, :, None]).sum(axis=0),
                           rcond=None)[0].ravel()


def model_distance(
    program: dict[str, Any], points: np.ndarray, normals: np.ndarray, reach: float, steps: int
) -> np.ndarray:
    """Distance along each normal to the nearest change of the model's inside, sought in `steps` steps
    within `reach` on either side (NaN: none within reach)."""
    offsets = np.linspace(-reach, reach, steps)
    probes = points[:, None, :] + offsets[None, :, None] * normals[:, None, :]
    inside = program_inside(program, probes.reshape(-1, 3)).reshape(len(points), steps)
    changes = inside[:, 1:] != inside[:, :-1]
    middles = np.abs((offsets[1:] + offsets[:-1]) / 2)
    distance = np.where(changes, middles[None, :], np.inf).min(axis=1)
    return np.where(np.isfinite(distance), distance, np.nan)


def blend_regions(surface: Any, program: dict[str, Any], config: Any) -> list[BlendRegion]:
    """The regions of `surface` (secad.cad.refine.surface) that no extrusion of `program` (normalized)
    has, described and measured against the model; `config` is a RefineConfig (its blend_* fields)."""
    if not program["cylinders"]:
        return []  # no model to compare with
    rng = np.random.default_rng(config.seed)
    points, normals = surface.surface_samples(config.blend_samples, rng)
    normals = normals / np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-300)
    axes = np.array([np.asarray(c["rotation"], dtype=np.float64)[2] for c in program["cylinders"]]).reshape(-1, 3)
    degrees = max(config.blend_degrees, config.face_axis_degrees)
    # (a tapered cylinder's sides are the model's own, to the tessellation's sagitta; a steep one's
    # are offered to the edge blends as the chamfer a designer makes of a bevel)
    wall_of = drafted_wall_of(points, normals, program, 2.0 * config.tessellation_sagitta, degrees)
    tapers = np.array([abs(float(c.get("taper", 0.0))) for c in program["cylinders"]])
    blends = config.edge_blends
    bevel = (wall_of >= 0) & (tapers[wall_of] >= blends.bevel_degrees) & blends.enabled
    bevel &= surface.resolution == 0 or blends.on_points
    oblique = np.flatnonzero(oblique_mask(normals, axes, degrees) & ((wall_of < 0) | bevel))
    if len(oblique) == 0:
        return []
    # samples are spread evenly by area: their typical spacing links a region's samples, not its neighbours'
    probes = points[: min(len(points), config.blend_spacing_samples)]
    spacing = float(np.median(cKDTree(points).query(probes, k=2)[0][:, 1]))
    min_points = max(3, int(np.ceil(config.blend_min_share * len(points))))
    found = []
    link = config.blend_link * spacing
    claimed = np.zeros(len(points), dtype=bool)  # by a cone grown over the regions it was parted into
    for group in regions(points[oblique], link, min_points):
        members = oblique[group]
        if claimed[members].mean() > 0.5:
            continue
        region_points, region_normals = points[members], normals[members]
        mean_normal = region_normals.mean(axis=0)
        mean_normal /= max(float(np.linalg.norm(mean_normal)), 1e-300)
        spread = np.degrees(np.arccos(np.clip(region_normals @ mean_normal, -1.0, 1.0)))
        axis, radius, half_angle, ring_radius = None, None, None, None
        if np.percentile(spread, 90) <= degrees:
            kind = "chamfer or draft"
        else:
            # normals of a surface of revolution about `axis` keep one angle to it: a cylinder's 90 degrees
            # (a great circle of normals), a cone's its half-angle (a small circle)
            centred = region_normals - region_normals.mean(axis=0)
            axis = np.linalg.svd(centred, full_matrices=False)[2][2]
            along = region_normals @ axis
            turning = np.degrees(np.arccos(np.clip(np.abs(along), 0.0, 1.0)))
            if np.percentile(np.abs(turning - np.median(turning)), 90) > degrees:
                kind, axis = "doubly curved", None
                # a round on a circular edge of an extrusion: a torus about the extrusion's axis
                for candidate in axes:
                    signed, ring, residual = fit_torus(region_points, region_normals, candidate)
                    if ring > 0 and residual <= config.blend_fit * max(abs(signed), spacing):
                        kind = "round on a circular edge" if signed > 0 else "fillet on a circular edge"
                        axis, radius, ring_radius = candidate, abs(signed), ring
                        break
            elif np.median(np.abs(along)) <= np.sin(np.radians(degrees)):
                signed, residual = fit_cylinder(region_points, region_normals, axis)
                if residual <= config.blend_fit * max(abs(signed), spacing):
                    kind, radius = ("round" if signed > 0 else "fillet"), abs(signed)
                else:
                    kind, axis = "doubly curved", None
            else:
                kind, half_angle = "conical chamfer or draft", float(np.median(turning))
                # where the cone's normals pass through a direction square to another axis (a wall or
                # a cap of it), its samples were no blend and parted it: it takes them back, and the
                # rest of itself beyond them, as far as it goes on at its angle to its axis
                members = grown_cone(members, points, normals, axis, half_angle, link, degrees)
                region_points, region_normals = points[members], normals[members]
                claimed[members] = True
        probed = members[rng.permutation(len(members))[: config.blend_probes]]
        distances = model_distance(program, points[probed], normals[probed], config.blend_reach,
                                   config.blend_probe_steps)
        reached = distances[np.isfinite(distances)]
        if surface.resolution > 0 and len(reached) and float(reached.mean()) < surface.resolution:
            continue  # a scan's normals turn over about its resolution at every corner of the model
        found.append(BlendRegion(
            kind=kind,
            area_share=len(members) / len(points),
            centroid=region_points.mean(axis=0),
            normal=mean_normal,
            axis=axis,
            radius=radius,
            ring_radius=ring_radius,
            half_angle=half_angle,
            mean_deviation=float(reached.mean()) if len(reached) else None,
            max_deviation=float(reached.max()) if len(reached) else None,
            beyond_reach=float(np.mean(~np.isfinite(distances))),
            points=region_points,
            normals=region_normals,
            on_bevel=bool(bevel[members].mean() > 0.5),
        ))
    return found


def blends_report(
    found: list[BlendRegion], normalization: dict[str, Any], units: str, reach: float
) -> dict[str, Any]:
    """report.json's "blends": every region in the output's units (a normalized program's `units`
    "input" scales lengths by its normalization), with how the model approximates it; `reach` is how far
    the model's surface was sought (RefineConfig.blend_reach)."""
    scale = float(normalization["scale"]) if units == "input" else 1.0
    center = np.asarray(normalization["center"], dtype=np.float64) if units == "input" else np.zeros(3)

    def length(value: float | None) -> float | None:
        return None if value is None else round(value * scale, 6)

    entries = []
    reported = [region for region in found if region.made_as is not None or not region.on_bevel]
    for region in reported:
        if region.made_as is not None:
            made = region.made_as
            approximation = (f"made as a {made['operation']} of {length(made['size'])} on "
                             f"{made['edges']} edge{'s' if made['edges'] > 1 else ''} of the model")
        elif region.beyond_reach > 0.5:
            approximation = f"not modelled: no surface of the model within {length(reach)} of most of it"
        else:
            approximation = (f"by the caps, walls and corners of the extrusions around it, within "
                             f"{length(region.max_deviation)} (mean {length(region.mean_deviation)})")
        entries.append({
            "kind": region.kind,
            "area_share": round(region.area_share, 5),
            "centroid": [round(float(v), 6) for v in region.centroid * scale + center],
            "normal": [round(float(v), 6) for v in region.normal],
            "axis": None if region.axis is None else [round(float(v), 6) for v in region.axis],
            "radius": length(region.radius),
            "ring_radius": length(region.ring_radius),
            "normal_to_axis_degrees": None if region.half_angle is None else round(region.half_angle, 3),
            "mean_deviation": length(region.mean_deviation),
            "max_deviation": length(region.max_deviation),
            "approximation": approximation,
        })
    return {
        "units": units,
        "what": "faces of the input whose normals are oblique to every extrusion axis of the model: no "
                "extrusion has them, so the model approximates them",
        "count": len(entries),
        "area_share": round(sum(region.area_share for region in reported), 5),
        "regions": entries,
    }
