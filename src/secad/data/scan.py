"""Scans to prepared shapes: clean a point cloud, orient its normals, decide inside and outside.

The pipeline after preparation reads voxels, occupancy samples and surface samples (`PreparedShape`),
so a point cloud is prepared into exactly those:

1. Read (`secad.data.pointcloud`), refuse non-finite coordinates, drop exact duplicates, refuse too few
   points.
2. Outliers: a point goes when its k-th nearest neighbour is farther than `outlier_distance` times the
   cloud's median k-th-neighbour distance, or `outlier_local_distance` times the median of its own
   neighbours'. A radius test scaled by the cloud's own spacing: uneven density moves a surface
   point's k-th-neighbour distance by the square root of the density ratio (3.2 for 10x), while a
   stray point in the empty space around a part is an order of magnitude farther from its neighbours,
   and one near the surface is much farther from its neighbours than they are from each other. A
   mean + n sigma rule on that distance (the usual "statistical" removal) is pulled by the sparse part
   of an unevenly dense scan and cuts it away; a fixed radius cannot suit every density.
3. Degenerate clouds (all points on a line or a plane, by their principal extents) are refused.
4. Noise: where the points lie off their neighbours' planes by more than a small share of their
   spacing, each is moved onto that plane (noise averaged over the neighbourhood; edges are rounded by
   about its size, so a noise-free scan is left as it is). The neighbourhood grows while growing it
   moves the points much farther from their planes: one narrower than the noise fits the noise.
5. Normals, where the file has none: the smallest principal direction of the k nearest neighbours,
   oriented by propagation along a minimum spanning tree of the neighbour graph (Hoppe et al. 1992),
   whose edges avoid crossing thin walls; each connected part is then turned so that the winding
   number of the whole cloud is near 0 ahead of its normals and near 1 behind them.
6. Thin walls: on a wall thinner than a neighbourhood, the denoising of step 4 puts both faces' points
   on the mid-plane, and the winding number of the result is about 0.5 or 0 everywhere (the wall's
   inside is lost). Where the winding number just behind the points says so and the measured points
   around them form two layers (their moments averaged along the wall, so that a wall under three
   noise deviations thick is told from one noisy face), each such point is replaced by two, on the
   wall's two faces, whose mid-plane and thickness come from the moments of the measured points'
   distances (the thickness is read apart from the noise).
7. A side never scanned: where the area-weighted normals sum to much more than zero, the hole they
   point away from is closed by a plane where its rim lies on one (`close_unseen_side`).
8. Inside/outside: libigl's fast winding number of the oriented points, each point carrying the area
   of the disc that holds its k nearest neighbours divided by k (so sparse and dense regions weigh the
   same; capped, so that a stray point left over cannot outweigh the surface); inside where it is
   >= 0.5. Unlike a fitted surface it needs no watertight result: a hole left open (its rim not on
   one plane) leaves the winding number near 0.5 across the gap, which closes it where the part is
   thick.
9. Normalization: the bounding box of the cleaned points, as for meshes.

This module runs the steps and holds what they share (`Scan`; `ScanConfig` is in scan_config.py); the
steps live by job: cleaning (1-3) here, normals and the inside test (4, 5, 8) in scan_normals.py, thin
walls and an unseen side (6, 7) in scan_walls.py, and voxels, samples, the inside check and the
surface mesh of a prepared scan in scan_sampling.py.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from secad.data.pointcloud import PointCloud, read_point_cloud
from secad.data.scan_config import ScanConfig
from secad.data.scan_normals import (
    _probe_offsets,
    estimate_normals,
    orient_normals,
    point_areas,
    point_winding_numbers,
    project_to_planes,
)
from secad.data.scan_sampling import (
    _RAY_DIRECTIONS,
    inside_check,
    scan_occupancy_samples,
    scan_surface_samples,
    scan_voxels,
)
from secad.data.scan_walls import (
    close_unseen_side,
    rebuild_thin_walls,
    wall_half_thickness,
)
from secad.errors import InputError

log = logging.getLogger(__name__)

# the median of |x| for x drawn from the standard normal distribution: a Gaussian noise's median
# distance from the surface over its standard deviation
_MEDIAN_OF_ABSOLUTE_NORMAL = 0.6744897501960817


@dataclass
class Scan:
    """A cleaned point cloud: points, unit normals oriented outwards, per-point areas, and how it was made."""

    points: np.ndarray  # float64 (N, 3)
    normals: np.ndarray  # float64 (N, 3), unit
    areas: np.ndarray  # float64 (N,)
    report: dict[str, Any]
    normals_given: bool
    config: ScanConfig = field(default_factory=ScanConfig)
    wall_thickness: float = 0.0  # median thickness of the thin walls rebuilt (`rebuild_thin_walls`); 0: none
    # the last points, which no scanner measured: the plane closing a side never scanned (`close_unseen_side`)
    closing_points: int = 0
    # Where the points were denoised over a neighbourhood wider than `normal_neighbours` (the noise
    # several point spacings wide): each one's position as measured (on a rebuilt thin wall and on a
    # closing plane, the point itself), and the standard deviation of the noise across the surface.
    # A fit to the measured positions has the noise to average out but not the denoising's bias: the
    # points of a curved wall moved onto their neighbours' planes lie inside it by the neighbourhood's
    # sagitta, and a corner's are rounded, both growing with the neighbourhood's area. Over the
    # narrowest one the bias is smaller than what measured points cost a fit: a band wide enough for
    # their noise also holds the points of the blends and edges beside the curve.
    measured: np.ndarray | None = None
    noise: float = 0.0

    def winding_numbers(self, queries: np.ndarray) -> np.ndarray:
        """Fast winding number of the oriented points at each query (about 1 inside, 0 outside)."""
        return point_winding_numbers(self.points, self.normals, self.areas, queries, self.config)

    def inside(self, queries: np.ndarray) -> np.ndarray:
        """The inside test of preparation: winding number >= 0.5, within the points' bounding box (grown
        by half a point spacing). Where a side was not scanned the winding number can stay high beyond
        the points, but nothing was seen there."""
        queries = np.asarray(queries, dtype=np.float64)
        margin = 0.5 * math.sqrt(float(np.median(self.areas)))
        within = np.all((queries >= self.points.min(axis=0) - margin) & (queries <= self.points.max(axis=0) + margin),
                        axis=1)
        inside = np.zeros(len(queries), dtype=bool)
        if within.any():
            inside[within] = self.winding_numbers(queries[within]) >= 0.5
        return inside

    def normalized(self, center: np.ndarray, scale: float) -> Scan:
        """The scan moved and scaled by (x - center) / scale."""
        measured = None if self.measured is None else (self.measured - center) / scale
        return Scan((self.points - center) / scale, self.normals, self.areas / scale**2, self.report,
                    self.normals_given, self.config, self.wall_thickness / scale, self.closing_points,
                    measured, self.noise / scale)


# ---------------------------------------------------------------------------------------------
# Cleaning


def _check_finite(cloud: PointCloud, path: object) -> None:
    bad = ~np.isfinite(cloud.points).all(axis=1)
    if bad.any():
        raise InputError(path, f"{int(bad.sum())} of {len(bad)} points have NaN or infinite coordinates")


def _usable_normals(normals: np.ndarray | None) -> np.ndarray | None:
    """The file's normals as unit vectors, or None when some are not finite or of zero length."""
    if normals is None:
        return None
    lengths = np.linalg.norm(normals, axis=1)
    if not (np.isfinite(normals).all() and (lengths > 1e-12).all()):
        return None
    return normals / lengths[:, None]


def remove_outliers(points: np.ndarray, neighbours: int, distance: float, local_distance: float) -> np.ndarray:
    """Boolean mask of the points to keep.

    A point goes when its k-th-neighbour distance is above `distance` x the cloud's median one (stray
    points in the empty space around the part, whose neighbours are other stray points), or above
    `local_distance` x the median of its own neighbours' (a stray point near the surface, whose
    neighbours lie on it and are much closer to each other than to it).
    """
    k = min(neighbours, len(points) - 1)
    spacing, index = cKDTree(points).query(points, k=k + 1)
    kth = spacing[:, -1]
    local = np.median(kth[index[:, 1:]], axis=1)
    return (kth <= distance * float(np.median(kth))) & (kth <= local_distance * local)


def principal_extents(points: np.ndarray) -> np.ndarray:
    """Standard deviations along the principal axes, largest first."""
    centred = points - points.mean(axis=0)
    values = np.linalg.eigvalsh(centred.T @ centred / len(points))
    return np.sqrt(np.clip(values[::-1], 0.0, None))


def _check_enough(count: int, config: ScanConfig, path: object, what: str) -> None:
    if count < config.min_points:
        raise InputError(path, f"too few points to reconstruct: {count}{what}, at least {config.min_points} needed")


def _check_not_flat(points: np.ndarray, config: ScanConfig, path: object) -> None:
    extents = principal_extents(points)
    if not extents[0] > 0:
        raise InputError(path, "all points coincide")
    if extents[1] <= config.min_relative_thickness * extents[0]:
        raise InputError(path, "all points lie on a line (degenerate: no surface to reconstruct)")
    if extents[2] <= config.min_relative_thickness * extents[0]:
        raise InputError(path, "all points lie on a plane (degenerate: a flat cloud encloses no volume)")


# ---------------------------------------------------------------------------------------------
# Normals


# ---------------------------------------------------------------------------------------------
# Thin walls


# ---------------------------------------------------------------------------------------------
# A side never scanned


# ---------------------------------------------------------------------------------------------
# The whole cleaning


def clean_scan(cloud: PointCloud, path: object, config: ScanConfig | None = None, seed: int = 0) -> Scan:
    """Clean a point cloud and give it oriented normals and areas; raises `InputError` for bad input."""
    config = config or ScanConfig()
    _check_finite(cloud, path)
    read = len(cloud.points)
    _check_enough(read, config, path, " in the file")
    points, first = np.unique(cloud.points, axis=0, return_index=True)
    normals = _usable_normals(cloud.normals)
    normals_note = None
    if cloud.normals is not None and normals is None:
        normals_note = "the file's normals are not all finite and non-zero, so they were estimated"
    if normals is not None:
        normals = normals[first]
    duplicates = read - len(points)
    _check_enough(len(points), config, path, " distinct")
    thinned = 0
    if len(points) > config.max_points:
        chosen = np.sort(np.random.default_rng(seed).choice(len(points), config.max_points, replace=False))
        thinned = len(points) - len(chosen)
        points = points[chosen]
        normals = normals[chosen] if normals is not None else None
    keep = remove_outliers(points, config.outlier_neighbours, config.outlier_distance, config.outlier_local_distance)
    outliers = int((~keep).sum())
    points = points[keep]
    normals = normals[keep] if normals is not None else None
    _check_enough(len(points), config, path, " after outlier removal")
    _check_not_flat(points, config, path)

    k = min(config.normal_neighbours, len(points) - 1)
    tree = cKDTree(points)
    _, neighbours = tree.query(points, k=k + 1)
    projected = project_to_planes(points, neighbours)
    spacing = math.sqrt(float(np.median(point_areas(points, config.area_neighbours))))
    residual = float(np.median(np.linalg.norm(projected - points, axis=1)))
    denoised = residual > config.noise_to_denoise * spacing
    measured = points
    plane_k = k
    if denoised and residual >= config.plane_noise_floor * spacing:
        projected, residual, plane_k = _planes_wider_than_the_noise(points, tree, projected, residual, k, config)
    if denoised:
        points = projected
        _, neighbours = cKDTree(points).query(points, k=k + 1)
    areas = point_areas(points, config.area_neighbours)
    areas = np.minimum(areas, config.max_relative_area * float(np.median(areas)))
    report: dict[str, Any] = {
        "input": "points",
        "points_read": read,
        "duplicates_removed": duplicates,
        "thinned": thinned,
        "outliers_removed": outliers,
        "outlier_test": f"k-th nearest neighbour (k={config.outlier_neighbours}) farther than "
                        f"{config.outlier_distance:g} x the cloud's median k-th-neighbour distance or "
                        f"{config.outlier_local_distance:g} x its neighbours' median",
        "points_used": len(points),
        "denoised": (f"projected onto the planes of their {plane_k} nearest neighbours (median distance from "
                     f"them {residual / spacing:.2f} x the point spacing)") if denoised else False,
    }
    noise = residual / _MEDIAN_OF_ABSOLUTE_NORMAL if denoised else 0.0
    widened = denoised and plane_k > k
    if denoised:
        report["noise"] = {"deviation": noise, "measured_positions_kept": widened,
                           "rule": "the points' median distance from their neighbours' planes over a Gaussian "
                                   "noise's (0.674 deviations); their positions as measured are kept, for the "
                                   f"curves' refit, where the neighbourhood grew past {k} points"}
    if normals is not None:
        report["normals"] = "given"
        # Given normals are trusted for direction; a file whose normals all point inwards is turned.
        if _point_inwards(points, normals, areas, config):
            normals = -normals
            report["normals_note"] = "the file's normals pointed inwards; turned outwards"
        parts = 1
    else:
        plane_neighbours = neighbours if plane_k == k else cKDTree(points).query(points, k=plane_k + 1)[1]
        normals = estimate_normals(points, plane_neighbours)
        normals, parts = orient_normals(points, normals, neighbours, areas, config)
        report["normals"] = "estimated"
        report["normal_estimation"] = (f"least principal direction of the {plane_k} nearest neighbours, oriented "
                                       f"along a minimum spanning tree of the {k}-neighbour graph, each part "
                                       "outwards by the winding number")
        report["oriented_parts"] = int(parts)
        if normals_note:
            report["normals_note"] = normals_note
    points, normals, areas, measured, walls = rebuild_thin_walls(points, normals, areas, measured, neighbours,
                                                                 config)
    report["thin_walls"] = walls or False
    measured_count = len(points)
    points, normals, areas, report["unseen_side"] = close_unseen_side(points, normals, areas, config)
    measured = np.concatenate([measured, points[measured_count:]])
    report["inside_test"] = (f"fast winding number of the oriented points (libigl, order "
                             f"{config.winding_expansion_order}), area per point from its "
                             f"{config.area_neighbours} nearest neighbours; inside where >= 0.5")
    return Scan(points, normals, areas, report, normals_given=report["normals"] == "given", config=config,
                wall_thickness=walls["median_thickness"] if walls else 0.0, closing_points=len(points) - measured_count,
                measured=measured if widened else None, noise=noise if widened else 0.0)


def _planes_wider_than_the_noise(points: np.ndarray, tree: cKDTree, projected: np.ndarray, residual: float, k: int,
                                 config: ScanConfig) -> tuple[np.ndarray, float, int]:
    """The points projected onto the planes of their k nearest neighbours, k doubled from the given
    one while that moves the points' median distance from their planes (`residual`) up by more than
    `plane_noise_growth` (ScanConfig), up to `max_plane_neighbours`: the projection, its median
    distance and the k taken. A wider neighbourhood that reaches the far face of a thin wall moves the
    points farther from its plane too, but then their distances form two layers (`wall_half_thickness`
    of their moments, as thin walls are told: at least `sheet_two_layers`), where noise spreads them
    in one: that growth is the wall's, and k stays (the wall is rebuilt from the measured points).
    Stray points left by the outlier test lie far off every plane and would weigh most in the fourth
    moment, hiding the two layers: points farther than the wider planes' median distance plus
    `sheet_trim` noise deviations (from the narrower planes) are left out of that measure."""
    while 2 * k <= min(config.max_plane_neighbours, len(points) - 1):
        _, wider = tree.query(points, k=2 * k + 1)
        wider_projected = project_to_planes(points, wider)
        distances = np.linalg.norm(wider_projected - points, axis=1)
        wider_residual = float(np.median(distances))
        if wider_residual <= config.plane_noise_growth * residual:
            break
        near = distances[distances <= wider_residual + config.sheet_trim * residual / _MEDIAN_OF_ABSOLUTE_NORMAL]
        _, two_layers = wall_half_thickness(np.array([[np.mean(near**2), np.mean(near**4)]]))
        if two_layers[0] >= config.sheet_two_layers:
            break
        projected, residual, k = wider_projected, wider_residual, 2 * k
    return projected, residual, k


def samples_its_surface(mesh: Any, config: ScanConfig | None = None) -> bool:
    """Whether a mesh (a trimesh) is a fine, even sampling of its surface rather than a tessellation of its
    faces: every edge at most `sampled_mesh_edge` of its largest extent (0 turns the test off)."""
    lengths = np.asarray(mesh.edges_unique_length)
    share = (config or ScanConfig()).sampled_mesh_edge
    return len(lengths) > 0 and float(lengths.max()) <= share * float(np.max(mesh.extents))


def mesh_surface_scan(mesh: Any, path: object, config: ScanConfig | None = None, seed: int = 0) -> Scan:
    """A mesh that samples its surface (`samples_its_surface`) read as a scan: `max_points` points drawn
    uniformly by area on its facets (seeded), cleaned, denoised and given normals from their neighbours
    as a scan's are, so that a staircase's facets average out into the planes and curves it follows."""
    import trimesh

    config = config or ScanConfig()
    points, _ = trimesh.sample.sample_surface(mesh, config.max_points, seed=seed)
    # a staircase of facets is no measurement noise: its points lie off their planes by the grid's
    # steps, which a wider neighbourhood would round the part's edges over, not average out
    plain = dataclasses.replace(config, max_plane_neighbours=config.normal_neighbours)
    scan = clean_scan(PointCloud(np.asarray(points, dtype=np.float64), None, "mesh"), path, plain, seed)
    longest = float(np.asarray(mesh.edges_unique_length).max())
    scan.report["input"] = "mesh surface points"
    scan.report["mesh_as_points"] = (
        f"every edge of the mesh is at most {longest / float(np.max(mesh.extents)):.2%} of its largest extent "
        f"(at most {config.sampled_mesh_edge:.0%}: its facets sample the surface on an even pitch rather than "
        f"follow its faces), so it was read as {config.max_points} points drawn on its facets, as a scan"
    )
    return scan


def _point_inwards(points: np.ndarray, normals: np.ndarray, areas: np.ndarray, config: ScanConfig) -> bool:
    """Whether the normals as a whole point inwards: the winding number is then near -1 inside, not +1."""
    probe = np.random.default_rng(0).choice(len(points), min(len(points), 512), replace=False)
    winding = point_winding_numbers(points, normals, areas, _probe_offsets(points, normals, areas, probe), config)
    return float(np.mean(winding)) < 0


def load_scan(path: str | os.PathLike[str], config: ScanConfig | None = None, seed: int = 0) -> Scan:
    """Read and clean a point-cloud file (in its own units)."""
    return clean_scan(read_point_cloud(path), Path(path), config, seed)


def scan_normalization(scan: Scan) -> tuple[np.ndarray, float]:
    """Centre and largest extent of the cleaned points' bounding box, as `geometry.normalization`."""
    lower, upper = scan.points.min(axis=0), scan.points.max(axis=0)
    return (lower + upper) / 2.0, float((upper - lower).max())


# ---------------------------------------------------------------------------------------------
# Voxels and samples in the normalized frame


def prepare_point_cloud(path: str | os.PathLike[str], name: str, config: Any,
                        scan_config: ScanConfig | None = None):  # noqa: ANN201 (PreparedShape)
    """A point-cloud file as a `PreparedShape` (normalized, as `prepare_mesh` gives for a mesh).

    `config` is the data stage's `PrepareConfig`. The shape's `preparation` dict records how the points
    were cleaned, where the normals came from and how inside was decided.
    """
    from secad.data.shape import shape_seed

    return prepare_scan(load_scan(path, scan_config or ScanConfig(), shape_seed(name, config.seed)), name, config)


_RAY_DIRECTIONS /= np.linalg.norm(_RAY_DIRECTIONS, axis=1, keepdims=True)


def prepare_scan(scan: Scan, name: str, config: Any):  # noqa: ANN201 (PreparedShape)
    """A cleaned scan (in its own units) as a `PreparedShape`, normalized by its bounding box."""
    from secad.data.shape import PreparedShape, shape_seed

    center, scale = scan_normalization(scan)
    unit = scan.normalized(center, scale)
    rng = np.random.default_rng(shape_seed(name, config.seed))
    voxels = scan_voxels(unit, config.resolution)
    points, occupancy = scan_occupancy_samples(unit, config.points, config.surface_noise, rng)
    surface_points, surface_normals = scan_surface_samples(unit, config.surface_points, rng)
    preparation = {**scan.report, "inside_check": inside_check(unit, points, occupancy, rng)}
    if preparation["inside_check"]["filled"]:
        log.warning("%s: the inside test fills space the scan sees through (%.0f %% of its inside samples see "
                    "out); thin walls may be lost", name, 100 * preparation["inside_check"]["seeing_out_share"])
    return PreparedShape(
        name=name, voxels=voxels, points=points, occupancy=occupancy, surface_points=surface_points,
        surface_normals=surface_normals, center=center, scale=scale, preparation=preparation,
    )


