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
   about its size, so a noise-free scan is left as it is).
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
"""

from __future__ import annotations

import logging
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import scipy.sparse
from scipy import ndimage
from scipy.spatial import cKDTree

from secad.data.pointcloud import PointCloud, read_point_cloud
from secad.errors import InputError, SecadError

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ScanConfig:
    """How a point cloud is cleaned, given normals and tested for inside (defaults chosen on train shapes)."""

    min_points: int = 100
    # A denser scan is thinned at random first: time grows with the points, and on noisy train scans
    # 60k points gave better normals than 100k (k neighbours then span more than the noise)
    max_points: int = 60_000
    outlier_neighbours: int = 8
    outlier_distance: float = 4.0  # times the median k-th-neighbour distance of the cloud
    outlier_local_distance: float = 2.5  # times the median k-th-neighbour distance of the point's neighbours
    # A point stands for at most this many times the median point's area: one still far from its
    # neighbours after outlier removal must not outweigh the surface in the winding number.
    max_relative_area: float = 16.0
    normal_neighbours: int = 24
    area_neighbours: int = 16
    # Principal extents (standard deviations) relative to the largest below which the points lie on
    # a plane (smallest) or a line (middle): a scan of a flat sheet has no inside.
    min_relative_thickness: float = 1e-4
    # Points are moved onto their neighbours' planes when their median distance from those planes is
    # above this share of the point spacing (a noise-free scan is left as it is, its edges sharp).
    noise_to_denoise: float = 0.05
    winding_expansion_order: int = 1  # order 2 is 3x slower for the same IoU on train shapes
    winding_accuracy: float = 2.0  # libigl's beta: near/far-field split of the Barnes-Hut sum
    # Thin walls: a point is on a wall the inside test cannot see when, a point spacing behind it, the
    # winding number (median over its normal_neighbours) stays below sheet_inside (a wall that the
    # denoising collapsed reads about 0.5 there, the rim of a side never scanned 0.6-0.75) and the
    # measured points around it form two layers (`wall_half_thickness`: 0 for one noisy face, with a
    # standard deviation of about 0.07 over 256 points; 0.13 for faces 1.8 noise deviations apart,
    # 0.23 for 2.4), their moments pooled over sheet_pooling steps along the wall (`pooled_moments`),
    # which narrows that spread. Such walls are rebuilt as two faces where they hold at least
    # sheet_min_share of the points.
    sheet_inside: float = 0.7
    sheet_two_layers: float = 0.06
    sheet_min_share: float = 0.01
    sheet_pooling: int = 128
    # A wall's mid-plane and thickness are read from this many of the uncollapsed points around each
    # wall point: enough that the neighbourhood is far wider than the wall and its noise.
    sheet_neighbours: int = 256
    # A side never scanned (`close_unseen_side`): the points' area-weighted normals sum to more than
    # this share of their area (a closed scan's sum to about 0).
    unseen_side_share: float = 0.2
    # Rim points (`rim_points`): their neighbours' centroid this share of the neighbours' mean distance
    # away, in a direction whose cosine with the hole's is at least rim_alignment.
    rim_shift: float = 0.3
    rim_alignment: float = 0.9
    # The walls' points within this many point spacings below the rim points give the rim's level.
    rim_window: float = 1.5
    # The plane across the rim closes the hole when its area is the hole's within this share, and no
    # more than unseen_side_past_share of the points lie more than two windows past it.
    unseen_side_area_tolerance: float = 0.25
    unseen_side_past_share: float = 0.01
    # A mesh none of whose edges is longer than this share of its largest extent samples its surface on a
    # fine, even pitch (marching cubes of a voxel grid, a remeshed scan) instead of following its faces:
    # its facets turn along staircases and ripples, and it is read as max_points points of its surface.
    # A CAD tessellation has long edges on its planar faces and rulings (at least 5 % of the part on
    # every Fusion 360 mesh of the shared data); marching cubes of a 1/96 grid, 1.5 %.
    sampled_mesh_edge: float = 0.03
    # The inside test checked against the points' own evidence: from inside samples, rays in the 14
    # directions of a cube's faces and corners are marched through the points' cells (2 point spacings,
    # grown by one cell so that the gaps between points close); a sample from which at least
    # escape_rays of them leave the points' box without meeting a point sees out, and a share of them
    # above filled_share says that the inside test filled space the scanner saw through: a thin-walled
    # channel filled into a bar, 0.35-0.43 of its inside samples; 11 train scans (0.25 % noise, 1 %
    # outliers), 0-0.003, and one at 0.029 whose inside test calls 8 % of its inside samples wrongly
    # (benchmarks/scan_inside_check.py). Only reported: what fills a channel is the plane that closes
    # its open side (close_unseen_side), and a filled pocket no ray sees out of is not caught.
    escape_samples: int = 2000
    escape_rays: int = 3
    filled_share: float = 0.02

    def __post_init__(self) -> None:
        if self.min_points < 4:
            raise SecadError(f"min_points must be at least 4, got {self.min_points}")
        if self.max_points < self.min_points:
            raise SecadError("max_points must be at least min_points")
        for name in ("outlier_neighbours", "normal_neighbours", "area_neighbours"):
            if getattr(self, name) < 3:
                raise SecadError(f"{name} must be at least 3, got {getattr(self, name)}")
        if self.sheet_neighbours < 8:
            raise SecadError(f"sheet_neighbours must be at least 8, got {self.sheet_neighbours}")
        if not 0.5 < self.sheet_inside <= 1.0:
            raise SecadError(f"sheet_inside must be in (0.5, 1], got {self.sheet_inside}")
        if not 0.0 < self.sheet_two_layers < 2.0 / 3.0:
            raise SecadError(f"sheet_two_layers must be in (0, 2/3), got {self.sheet_two_layers}")
        if not 0.0 <= self.sheet_min_share <= 1.0:
            raise SecadError(f"sheet_min_share must be in [0, 1], got {self.sheet_min_share}")
        if self.sheet_pooling < 0:
            raise SecadError(f"sheet_pooling must be at least 0, got {self.sheet_pooling}")
        if not 0.0 < self.unseen_side_share <= 1.0:
            raise SecadError(f"unseen_side_share must be in (0, 1], got {self.unseen_side_share}")
        if not (0.0 < self.rim_shift < 1.0 and -1.0 <= self.rim_alignment <= 1.0 and self.rim_window > 0.0):
            raise SecadError("rim_shift must be in (0, 1), rim_alignment in [-1, 1] and rim_window above 0")
        if not 0.0 <= self.unseen_side_past_share <= 1.0:
            raise SecadError(f"unseen_side_past_share must be in [0, 1], got {self.unseen_side_past_share}")
        if not 0.0 <= self.sampled_mesh_edge < 1.0:
            raise SecadError(f"sampled_mesh_edge must be in [0, 1), got {self.sampled_mesh_edge}")
        if self.escape_samples < 0 or not 1 <= self.escape_rays <= 14 or not 0.0 <= self.filled_share <= 1.0:
            raise SecadError("escape_samples must be at least 0, escape_rays in [1, 14] and filled_share in [0, 1]")
        if not self.unseen_side_area_tolerance >= 0.0:
            raise SecadError(f"unseen_side_area_tolerance must be at least 0, got {self.unseen_side_area_tolerance}")
        if not (self.outlier_distance > 1.0 and self.outlier_local_distance > 1.0):
            raise SecadError("outlier_distance and outlier_local_distance must be above 1")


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
        return Scan((self.points - center) / scale, self.normals, self.areas / scale**2, self.report,
                    self.normals_given, self.config, self.wall_thickness / scale, self.closing_points)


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


def local_planes(points: np.ndarray, neighbours: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each point's neighbourhood (N, k) as a plane: its centroid and unoriented unit normal (the least
    principal direction)."""
    local = points[neighbours]
    centroids = local.mean(axis=1)
    local = local - centroids[:, None, :]
    covariance = np.einsum("nki,nkj->nij", local, local)
    _, vectors = np.linalg.eigh(covariance)
    return centroids, vectors[:, :, 0]


def estimate_normals(points: np.ndarray, neighbours: np.ndarray) -> np.ndarray:
    """Unoriented unit normals: the least principal direction of each point's neighbours (N, k)."""
    return local_planes(points, neighbours)[1]


def project_to_planes(points: np.ndarray, neighbours: np.ndarray) -> np.ndarray:
    """Each point moved onto the plane of its neighbours: scanner noise across the surface is averaged
    over the neighbourhood, at the price of rounding edges by about the neighbourhood's size."""
    centroids, normals = local_planes(points, neighbours)
    return points - np.einsum("ij,ij->i", points - centroids, normals)[:, None] * normals


def _spanning_forest(points: np.ndarray, normals: np.ndarray, neighbours: np.ndarray):  # noqa: ANN202 (scipy)
    """Minimum spanning forest of the symmetric k-neighbour graph.

    An edge costs 1 - |n_i . n_j| (propagating a sign between parallel normals is safe) plus the product
    of how much each normal points along the edge: neighbours across a thin wall face each other
    along their normals, and a sign passed across the wall would turn one side inside out.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import minimum_spanning_tree

    count, k = neighbours.shape
    rows = np.repeat(np.arange(count), k - 1)
    cols = neighbours[:, 1:].reshape(-1)
    keep = rows != cols
    rows, cols = rows[keep], cols[keep]
    low, high = np.minimum(rows, cols), np.maximum(rows, cols)
    pairs = np.sort(low.astype(np.int64) * count + high)
    pairs = pairs[np.concatenate([[True], pairs[1:] != pairs[:-1]])]
    low, high = pairs // count, pairs % count
    direction = points[high] - points[low]
    direction /= np.maximum(np.linalg.norm(direction, axis=1, keepdims=True), 1e-300)
    parallel = np.abs(np.einsum("ij,ij->i", normals[low], normals[high]))
    across = (np.abs(np.einsum("ij,ij->i", normals[low], direction))
              * np.abs(np.einsum("ij,ij->i", normals[high], direction)))
    weight = (1.0 - parallel) + across + 1e-9  # a zero would read as no edge
    graph = coo_matrix((weight, (low, high)), shape=(count, count)).tocsr()
    return minimum_spanning_tree(graph)


def orient_normals(points: np.ndarray, normals: np.ndarray, neighbours: np.ndarray, areas: np.ndarray,
                   config: ScanConfig) -> tuple[np.ndarray, int]:
    """Consistently oriented normals, and the number of separately oriented parts of the cloud."""
    from scipy.sparse.csgraph import breadth_first_order, connected_components

    forest = _spanning_forest(points, normals, neighbours)
    parts, labels = connected_components(forest, directed=False)
    by_part = np.argsort(labels, kind="stable")
    starts = np.searchsorted(labels[by_part], np.arange(parts + 1))
    sign = np.ones(len(points))
    for part in range(parts):
        members = by_part[starts[part]:starts[part + 1]]
        if len(members) == 1:
            continue
        root = members[np.argmax(points[members, 2])]
        order, parent = breadth_first_order(forest, root, directed=False, return_predecessors=True)
        children = order[1:]
        step = np.where(np.einsum("ij,ij->i", normals[children], normals[parent[children]]) < 0, -1.0, 1.0)
        sign[children] = step
        # sign[node] *= sign[parent]: breadth-first order visits every parent before its children
        for node, up in zip(children.tolist(), parent[children].tolist(), strict=True):
            sign[node] *= sign[up]
    oriented = normals * sign[:, None]
    return _orient_parts(points, oriented, areas, labels, parts, config), parts


def _probe_offsets(points: np.ndarray, normals: np.ndarray, areas: np.ndarray, index: np.ndarray) -> np.ndarray:
    """Query points just ahead of and just behind the given points along their normals (2 x len(index))."""
    offset = 2.0 * math.sqrt(float(np.median(areas))) * normals[index]
    return np.concatenate([points[index] + offset, points[index] - offset])


def _orient_parts(points: np.ndarray, normals: np.ndarray, areas: np.ndarray, labels: np.ndarray, parts: int,
                  config: ScanConfig) -> np.ndarray:
    """Turn each separately oriented part so that the winding number is near 0 ahead of its normals and
    near 1 behind them (outside ahead, inside behind), largest part first.

    The whole cloud's winding number is the part's own plus the others'; the part's own changes sign
    when it is turned, so both signs are scored from two evaluations. Parts too small to score
    (fewer than `_SCORED_PART` points) take the sign of their nearest point in a scored part.
    """
    rng = np.random.default_rng(0)
    sizes = np.bincount(labels, minlength=parts)
    scored = [part for part in np.argsort(-sizes) if sizes[part] >= _SCORED_PART][:_MAX_SCORED_PARTS]
    if not scored:
        scored = [int(np.argmax(sizes))]
    oriented = normals.copy()
    for part in scored:
        members = np.flatnonzero(labels == part)
        probe = members if len(members) <= _PROBES else rng.choice(members, _PROBES, replace=False)
        queries = _probe_offsets(points, oriented, areas, probe)
        total = point_winding_numbers(points, oriented, areas, queries, config)
        own = point_winding_numbers(points[members], oriented[members], areas[members], queries, config)
        others = total - own
        target = np.concatenate([np.zeros(len(probe)), np.ones(len(probe))])
        keep = np.mean((others + own - target) ** 2)
        turn = np.mean((others - own - (1.0 - target)) ** 2)  # turned, ahead and behind swap
        if turn < keep:
            oriented[members] *= -1.0
    done = np.isin(labels, scored)
    if not done.all():
        rest = np.flatnonzero(~done)
        anchor = np.flatnonzero(done)
        _, nearest = cKDTree(points[anchor]).query(points[rest])
        agree = np.einsum("ij,ij->i", oriented[rest], oriented[anchor[nearest]]) < 0
        oriented[rest[agree]] *= -1.0
    return oriented


_SCORED_PART = 32
_MAX_SCORED_PARTS = 16
_PROBES = 256


def point_areas(points: np.ndarray, neighbours: int) -> np.ndarray:
    """Area each point stands for: the disc through its k-th nearest neighbour, shared by k points."""
    k = min(neighbours, len(points) - 1)
    distance, _ = cKDTree(points).query(points, k=k + 1)
    radius = distance[:, -1]
    return np.pi * radius**2 / k


def point_winding_numbers(points: np.ndarray, normals: np.ndarray, areas: np.ndarray, queries: np.ndarray,
                          config: ScanConfig) -> np.ndarray:
    """libigl's fast winding number of an oriented point cloud with per-point areas."""
    import igl

    if len(queries) == 0:
        return np.zeros(0)
    return np.asarray(igl.fast_winding_number(
        np.ascontiguousarray(points, dtype=np.float64), np.ascontiguousarray(normals, dtype=np.float64),
        np.ascontiguousarray(areas, dtype=np.float64), np.ascontiguousarray(queries, dtype=np.float64),
        config.winding_expansion_order, config.winding_accuracy,
    ))


# ---------------------------------------------------------------------------------------------
# Thin walls


def points_on_unseen_walls(points: np.ndarray, normals: np.ndarray, areas: np.ndarray, neighbours: np.ndarray,
                           config: ScanConfig) -> np.ndarray:
    """Points whose inside the winding number cannot see: a point spacing behind each, the winding number
    (median over its neighbours (N, k), so a wall is found as a region) stays below `sheet_inside`.

    On a wall thinner than a neighbourhood, the denoising moves both faces' points onto the mid-plane,
    whose normals then cancel or make an open sheet (winding number about 0.5 on both sides, or 0); on
    a closed surface the point behind is inside (about 1).
    """
    spacing = math.sqrt(float(np.median(areas)))
    behind = point_winding_numbers(points, normals, areas, points - spacing * normals, config)
    return np.median(behind[neighbours], axis=1) < config.sheet_inside


def wall_planes(measured: np.ndarray, centres: np.ndarray, neighbours: int,
                chunk: int = 4096) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For each centre, the plane of its `neighbours` nearest measured points (centroid, unit normal) and
    the second and fourth moments of their distances from it, (M, 2)."""
    tree = cKDTree(measured)
    k = min(neighbours, len(measured))
    centroids, normals = np.empty_like(centres), np.empty_like(centres)
    moments = np.empty((len(centres), 2))
    for start in range(0, len(centres), chunk):
        _, index = tree.query(centres[start:start + chunk], k=k)
        centroid, normal = local_planes(measured, index)
        offset = np.einsum("nkj,nj->nk", measured[index] - centroid[:, None, :], normal)
        centroids[start:start + chunk], normals[start:start + chunk] = centroid, normal
        moments[start:start + chunk] = np.stack([(offset**2).mean(axis=1), (offset**4).mean(axis=1)], axis=1)
    return centroids, normals, moments


def wall_half_thickness(moments: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Half the thickness of walls whose two faces were measured with the same Gaussian noise, from the
    moments (M, 2) of the points' distances from the mid-plane, and how clearly the points form two
    layers rather than one (0 for one noisy face, 2/3 for two noise-free faces).

    Two layers at +-a with noise sigma have m2 = sigma^2 + a^2 and m4 = 3 sigma^4 + 6 sigma^2 a^2 + a^4,
    so a^4 = (3 m2^2 - m4) / 2 whatever the noise; one layer (a = 0) has m4 = 3 m2^2.
    """
    m2, m4 = moments[:, 0], moments[:, 1]
    two_layers = 1.0 - m4 / np.maximum(3.0 * m2**2, 1e-300)
    return np.clip((3.0 * m2**2 - m4) / 2.0, 0.0, None) ** 0.25, two_layers


def pooled_moments(moments: np.ndarray, neighbours: np.ndarray, steps: int) -> np.ndarray:
    """The moments (M, 2) averaged over the neighbour graph (M, k) `steps` times: each step replaces a
    point's by the mean of its neighbours', so that after n steps a point's moments stand for a region
    about sqrt(n) neighbourhoods across, of wall points only."""
    count, k = neighbours.shape
    mean_of_neighbours = scipy.sparse.csr_matrix(
        (np.full(count * k, 1.0 / k), neighbours.reshape(-1), np.arange(0, count * k + 1, k)), shape=(count, count))
    pooled = moments
    for _ in range(steps):
        pooled = mean_of_neighbours @ pooled
    return pooled


def rebuild_thin_walls(points: np.ndarray, normals: np.ndarray, areas: np.ndarray, measured: np.ndarray,
                       neighbours: np.ndarray, config: ScanConfig
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict[str, Any] | None]:
    """Walls the inside test cannot see, rebuilt as their two faces.

    Each point on such a wall (`points_on_unseen_walls`) whose measured (not denoised) points around it
    form two layers is replaced by two, on the wall's faces (`wall_planes`; `wall_half_thickness` of the
    moments pooled along the wall by `pooled_moments`: one neighbourhood's measure is too noisy to tell
    a wall under three noise deviations thick from one noisy face, a region's is not), each with the
    point's area and the face's outward normal. The winding number of the result is then about 1
    between the faces. Returns the points, normals and areas, and a report (None where no wall was found).
    """
    wall = points_on_unseen_walls(points, normals, areas, neighbours, config)
    enough = max(1, math.ceil(config.sheet_min_share * len(points)))
    if wall.sum() < enough:
        return points, normals, areas, None
    candidates = np.flatnonzero(wall)
    centroids, plane_normals, moments = wall_planes(measured, points[candidates], config.sheet_neighbours)
    _, near = cKDTree(points[candidates]).query(points[candidates], k=min(config.normal_neighbours + 1,
                                                                           len(candidates)))
    half, two_layers = wall_half_thickness(pooled_moments(moments, near, config.sheet_pooling))
    # One noisy face (as at the rim of a side the scanner never saw) is no wall.
    layered = two_layers >= config.sheet_two_layers
    wall[candidates[~layered]] = False
    count = int(wall.sum())
    if count < enough:
        return points, normals, areas, None
    on_wall, centroids, plane_normals, half = (points[wall], centroids[layered], plane_normals[layered],
                                               half[layered])
    mid = on_wall - np.einsum("ij,ij->i", on_wall - centroids, plane_normals)[:, None] * plane_normals
    offset = half[:, None] * plane_normals
    points = np.concatenate([points[~wall], mid + offset, mid - offset])
    normals = np.concatenate([normals[~wall], plane_normals, -plane_normals])
    areas = np.concatenate([areas[~wall], areas[wall], areas[wall]])
    report = {
        "points": count,
        "share": round(count / len(wall), 4),
        "median_thickness": float(2.0 * np.median(half)),
        "rule": (f"winding number one point spacing behind the point below {config.sheet_inside:g} (median over "
                 f"its neighbours) and its {config.sheet_neighbours} nearest measured points in two layers "
                 f"(at least {config.sheet_two_layers:g}, pooled over {config.sheet_pooling} steps along the "
                 "wall); each such point replaced by two, on the wall's faces"),
    }
    return points, normals, areas, report


# ---------------------------------------------------------------------------------------------
# A side never scanned


def rim_points(points: np.ndarray, neighbours: np.ndarray, open_towards: np.ndarray, shift: float,
               alignment: float) -> np.ndarray:
    """Boolean mask of the points on the rim of a hole that opens towards `open_towards` (unit): the
    centroid of each point's neighbours (N, k) lies away from the point by more than `shift` times their
    mean distance (so there are neighbours on one side only), and away from the hole (the direction from
    the centroid to the point within arccos(`alignment`) of `open_towards`). The direction tells a rim
    from a sharp edge, where the neighbours of the other face also shift the centroid, but sideways or
    up the wall."""
    offsets = points[neighbours[:, 1:]] - points[:, None, :]
    away = -offsets.mean(axis=1)
    length = np.linalg.norm(away, axis=1)
    spread = np.linalg.norm(offsets, axis=2).mean(axis=1)
    return (length > shift * spread) & (away @ open_towards > alignment * np.maximum(length, 1e-300))


def rim_level(heights: np.ndarray, rim: np.ndarray, near_rim: np.ndarray, window: float) -> float:
    """Height at which the walls around a rim end (heights along the hole's direction).

    The rim points themselves lie up to a neighbourhood short of the end, and the noise spreads the
    walls' points past it. From a height `lo` a window below the rim points' median to as far past it,
    the walls' points (`near_rim`) are uniform up to the end blurred by the noise, which is symmetric:
    their mean is halfway between `lo` and the end."""
    middle = float(np.median(heights[rim]))
    lo = middle - window
    above = heights[near_rim & (heights >= lo) & (heights <= middle + 2.0 * window)]
    return 2.0 * float(above.mean()) - lo if len(above) else middle


def _plane_axes(direction: np.ndarray) -> np.ndarray:
    """Two unit vectors (2, 3) spanning the plane perpendicular to `direction`."""
    helper = np.eye(3)[int(np.argmin(np.abs(direction)))]
    first = np.cross(direction, helper)
    first /= np.linalg.norm(first)
    return np.stack([first, np.cross(direction, first)])


def enclosed_cells(outline: np.ndarray) -> np.ndarray:
    """Cells of a grid enclosed by the outline cells (a boolean image) an odd number of times: regions
    outside every outline loop count 0, those within one loop 1, a hole in them 2, and so on."""
    regions, region_count = ndimage.label(~outline)
    loops, _ = ndimage.label(outline, structure=np.ones((3, 3), dtype=bool))
    # which regions touch which outline loops, from the cells side by side along either grid axis
    pairs = []
    for region_side, loop_side in ((regions[1:, :], loops[:-1, :]), (regions[:-1, :], loops[1:, :]),
                                   (regions[:, 1:], loops[:, :-1]), (regions[:, :-1], loops[:, 1:])):
        touching = (region_side > 0) & (loop_side > 0)
        pairs.append(np.stack([region_side[touching], loop_side[touching]], axis=1))
    pairs = np.unique(np.concatenate(pairs), axis=0)
    border = np.unique(np.concatenate([regions[0], regions[-1], regions[:, 0], regions[:, -1]]))
    depth = np.full(region_count + 1, -1)
    depth[border[border > 0]] = 0
    frontier, level, seen_loops = set(border[border > 0].tolist()), 0, set()
    while frontier:
        loops_next = {loop for region, loop in pairs if region in frontier and loop not in seen_loops}
        seen_loops |= loops_next
        level += 1
        frontier = {region for region, loop in pairs if loop in loops_next and depth[region] < 0}
        depth[list(frontier)] = level
    return (depth[regions] % 2 == 1) & (regions > 0)


def close_unseen_side(points: np.ndarray, normals: np.ndarray, areas: np.ndarray, config: ScanConfig
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict[str, Any] | bool]:
    """A side the scanner never saw, closed by a plane where its rim lies on one.

    The area-weighted normals of a closed surface sum to zero; those of a scan missing a side sum to
    the hole's area (projected across that sum's direction) facing away from it. Where that is more
    than `unseen_side_share` of the scanned area, the hole's rim (`rim_points`, `rim_level`) is taken
    as the outline of a plane across the hole's direction: the cells of a grid that the rim encloses
    (`enclosed_cells`) get a point each, facing out of the hole. A thin plate whose bottom face was not
    scanned otherwise has a winding number near 0.5 all through it. The plane is kept only where no
    more than `unseen_side_past_share` of the points lie past it, its area matches the hole's within
    `unseen_side_area_tolerance` and rim points run along its outline, so a hole whose rim is not one
    plane (or not found whole) is left open. Returns the points, normals and areas with the plane's points
    added, and a report (False where no side is missing).
    """
    area_vector = (normals * areas[:, None]).sum(axis=0)
    hole_area = float(np.linalg.norm(area_vector))
    if hole_area <= config.unseen_side_share * float(areas.sum()):
        return points, normals, areas, False
    direction = -area_vector / hole_area
    report: dict[str, Any] = {"direction": [round(float(c), 4) for c in direction],
                              "hole_area_share": round(hole_area / float(areas.sum()), 4)}
    spacing = math.sqrt(float(np.median(areas)))
    k = min(config.area_neighbours, len(points) - 1)
    _, neighbours = cKDTree(points).query(points, k=k + 1)
    rim = rim_points(points, neighbours, direction, config.rim_shift, config.rim_alignment)
    if rim.sum() < _MIN_RIM_POINTS:
        return points, normals, areas, {**report, "closed": False, "why": "no rim found around the hole"}
    axes = _plane_axes(direction)
    heights, plane = points @ direction, points @ axes.T
    window = config.rim_window * spacing
    # the rim's walls: points facing sideways within `_RIM_REACH` point spacings of a rim point, across
    # the plane
    sideways = np.abs(normals @ direction) < 0.5
    near_rim = sideways & (cKDTree(plane[rim]).query(plane, k=1)[0] <= _RIM_REACH * spacing)
    level = rim_level(heights, rim, near_rim, window)
    # The part lies behind the plane: a level with points well past it is inside the part (the rim
    # points were found elsewhere too), not where its walls end.
    past = float(np.mean(heights > level + 2.0 * window))
    if past > config.unseen_side_past_share:
        return points, normals, areas, {**report, "level": round(level, 6), "points_past_level": round(past, 4),
                                        "closed": False, "why": "points lie past the plane of the rim"}
    # The outline: every point from two windows before the level to one past it. The part lies behind
    # the plane, so these are the walls where they end at it (the rim points alone leave gaps of a few
    # point spacings, and the normals of a wall only a few point spacings tall are not all sideways).
    outline = (heights >= level - 2.0 * window) & (heights <= level + window)
    low = plane.min(axis=0) - (_MAX_RIM_CLOSING + 2) * spacing
    shape = tuple(np.ceil((plane.max(axis=0) - low) / spacing).astype(int) + _MAX_RIM_CLOSING + 3)

    def cells_of(mask: np.ndarray) -> np.ndarray:
        drawing = np.zeros(shape, dtype=bool)
        cells = np.floor((plane[mask] - low) / spacing).astype(int)
        drawing[cells[:, 0], cells[:, 1]] = True
        return drawing

    drawn, rim_cells = cells_of(outline), cells_of(rim & (np.abs(heights - level) <= 2.0 * window))

    def supported(fill: np.ndarray, closing: int) -> bool:
        # Walls that pass the level (where the rim is not one plane) enclose the part's section there
        # too; walls that end at it have rim points along the outline of what they enclose.
        edge = fill & ~ndimage.binary_erosion(fill)
        near_edge = ndimage.binary_dilation(edge, iterations=closing + 1)
        return bool(edge.any()) and (rim_cells & near_edge).sum() >= _MIN_RIM_SUPPORT * edge.sum()

    # The drawn outline is widened, a cell at a time, until the cells it encloses (grown back to the
    # middle of the widened outline, where the walls end) hold the hole's area.
    fill, filled_area = None, 0.0
    for closing in range(1, _MAX_RIM_CLOSING + 1):
        enclosed = enclosed_cells(ndimage.binary_dilation(drawn, iterations=closing))
        candidate = ndimage.binary_dilation(enclosed, iterations=closing)
        filled_area = float(candidate.sum()) * spacing**2
        if abs(filled_area - hole_area) <= config.unseen_side_area_tolerance * hole_area:
            fill = candidate if supported(candidate, closing) else None
            break
    report.update({"level": round(level, 6), "plane_area_share": round(filled_area / hole_area, 4)})
    if fill is None:
        return points, normals, areas, {**report, "closed": False,
                                        "why": "the rim does not enclose the hole's area on one plane"}
    added = ((np.argwhere(fill) + 0.5) * spacing + low) @ axes + level * direction
    report.update({"closed": True, "points_added": len(added),
                   "rule": (f"a point per cell of {spacing:.4g} that the points from "
                            f"{2.0 * config.rim_window:g} point spacings before the level to "
                            f"{config.rim_window:g} past it enclose an odd number of times, on the plane "
                            "points . direction = level, facing along direction")})
    return (np.concatenate([points, added]), np.concatenate([normals, np.tile(direction, (len(added), 1))]),
            np.concatenate([areas, np.full(len(added), spacing**2)]), report)


_MIN_RIM_POINTS = 32
_RIM_REACH = 1.5  # point spacings across the plane from a rim point to the walls that end there
_MAX_RIM_CLOSING = 6  # cells the drawn rim is widened by at most, to close the gaps between its points
# rim cells along the outline of what the level's points enclose, per cell of that outline
_MIN_RIM_SUPPORT = 0.2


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
    _, neighbours = cKDTree(points).query(points, k=k + 1)
    projected = project_to_planes(points, neighbours)
    spacing = math.sqrt(float(np.median(point_areas(points, config.area_neighbours))))
    residual = float(np.median(np.linalg.norm(projected - points, axis=1)))
    denoised = residual > config.noise_to_denoise * spacing
    measured = points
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
        "denoised": (f"projected onto the planes of their {k} nearest neighbours (median distance from them "
                     f"{residual / spacing:.2f} x the point spacing)") if denoised else False,
    }
    if normals is not None:
        report["normals"] = "given"
        # Given normals are trusted for direction; a file whose normals all point inwards is turned.
        if _point_inwards(points, normals, areas, config):
            normals = -normals
            report["normals_note"] = "the file's normals pointed inwards; turned outwards"
        parts = 1
    else:
        normals = estimate_normals(points, neighbours)
        normals, parts = orient_normals(points, normals, neighbours, areas, config)
        report["normals"] = "estimated"
        report["normal_estimation"] = (f"least principal direction of the {k} nearest neighbours, oriented along a "
                                       "minimum spanning tree of the neighbour graph, each part outwards by the "
                                       "winding number")
        report["oriented_parts"] = int(parts)
        if normals_note:
            report["normals_note"] = normals_note
    points, normals, areas, walls = rebuild_thin_walls(points, normals, areas, measured, neighbours, config)
    report["thin_walls"] = walls or False
    measured_count = len(points)
    points, normals, areas, report["unseen_side"] = close_unseen_side(points, normals, areas, config)
    report["inside_test"] = (f"fast winding number of the oriented points (libigl, order "
                             f"{config.winding_expansion_order}), area per point from its "
                             f"{config.area_neighbours} nearest neighbours; inside where >= 0.5")
    return Scan(points, normals, areas, report, normals_given=report["normals"] == "given", config=config,
                wall_thickness=walls["median_thickness"] if walls else 0.0, closing_points=len(points) - measured_count)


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
    scan = clean_scan(PointCloud(np.asarray(points, dtype=np.float64), None, "mesh"), path, config, seed)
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


def scan_voxels(scan: Scan, resolution: int) -> np.ndarray:
    """uint8 (R, R, R) conservative voxels of a normalized scan, indexed [x, y, z].

    A voxel is set when a point of the scan lies in it (walls thinner than a voxel, whose winding number
    may stay below 0.5 everywhere), or its centre or one of its corners is inside (the inside test's
    surface then passes through or around it, as for the mesh's conservative voxels). Corners are
    tested only in a band of `_VOXEL_BAND` voxels around the points; beyond it each connected region is
    on one side, so a few centres (and those on a coarse lattice) decide it, unless they disagree (a
    region that reaches inside through a side the scanner never saw), when every centre of the region
    is tested.
    """
    from scipy import ndimage

    cells = np.clip(np.floor((scan.points + 0.5) * resolution).astype(np.int64), 0, resolution - 1)
    occupied = np.zeros((resolution,) * 3, dtype=bool)
    occupied[cells[:, 0], cells[:, 1], cells[:, 2]] = True
    band = ndimage.binary_dilation(occupied, iterations=_VOXEL_BAND)
    grid = occupied.copy()
    pitch = 1.0 / resolution

    # In the band: centres and the corners of every voxel.
    near = np.argwhere(band)
    corner_ids = (near[:, None, :] + np.array(np.meshgrid([0, 1], [0, 1], [0, 1], indexing="ij")).reshape(3, -1).T)
    corner_ids = corner_ids.reshape(-1, 3)
    flat = (corner_ids[:, 0] * (resolution + 1) + corner_ids[:, 1]) * (resolution + 1) + corner_ids[:, 2]
    unique, inverse = np.unique(flat, return_inverse=True)
    corners = np.stack([unique // (resolution + 1) ** 2, (unique // (resolution + 1)) % (resolution + 1),
                        unique % (resolution + 1)], axis=1) * pitch - 0.5
    centres = (near + 0.5) * pitch - 0.5
    inside = scan.inside(np.concatenate([centres, corners]))
    corner_inside = inside[len(centres):][inverse.reshape(-1)].reshape(len(near), 8)
    hit = inside[: len(centres)] | corner_inside.any(axis=1)
    grid[near[hit, 0], near[hit, 1], near[hit, 2]] = True

    # Beyond the band: a few centres per connected region, all of them where those disagree.
    labels, count = ndimage.label(~band)
    if count:
        flat_labels = labels.ravel()
        order = np.argsort(flat_labels, kind="stable")
        starts = np.searchsorted(flat_labels[order], np.arange(1, count + 2))
        probes = [order[starts[r]:starts[r + 1]] for r in range(count)]
        # A few evenly spread members of each region, and every member on a lattice of every
        # _PROBE_STRIDE-th voxel, so that a region reaching inside through a gap is probed inside too.
        on_lattice = (np.stack(np.unravel_index(np.arange(grid.size), grid.shape), axis=1) % _PROBE_STRIDE == 0).all(1)
        picks = [np.union1d(m[np.linspace(0, len(m) - 1, min(_REGION_PROBES, len(m))).astype(int)],
                            m[on_lattice[m]]) for m in probes]
        centre_of = lambda index: (np.stack(np.unravel_index(index, grid.shape), axis=1) + 0.5) * pitch - 0.5  # noqa: E731
        probe_inside = scan.inside(centre_of(np.concatenate(picks)))
        bounds = np.cumsum([0] + [len(p) for p in picks])
        flat_grid = grid.reshape(-1)
        for region, members in enumerate(probes):
            votes = probe_inside[bounds[region]:bounds[region + 1]]
            if votes.all():
                flat_grid[members] = True
            elif votes.any():
                flat_grid[members[scan.inside(centre_of(members))]] = True
    return grid.astype(np.uint8)


_VOXEL_BAND = 2
_REGION_PROBES = 8
_PROBE_STRIDE = 4


def scan_occupancy_samples(scan: Scan, count: int, noise: float,
                           rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """As `geometry.occupancy_samples`: half near the surface (points drawn by area, plus Gaussian noise),
    half uniform in the cube, labelled by the inside test."""
    near_count = count // 2
    chosen = rng.choice(len(scan.points), near_count, p=scan.areas / scan.areas.sum())
    near = scan.points[chosen] + rng.normal(scale=noise, size=(near_count, 3))
    uniform = rng.uniform(-0.5, 0.5, size=(count - near_count, 3))
    points = np.clip(np.concatenate([near, uniform]), -0.5, 0.5)
    return points.astype(np.float32), scan.inside(points).astype(np.uint8)


def scan_surface_samples(scan: Scan, count: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """`count` of the scan's points, drawn by area (uniform over the surface), with their normals."""
    chosen = rng.choice(len(scan.points), count, p=scan.areas / scan.areas.sum())
    return scan.points[chosen].astype(np.float32), scan.normals[chosen].astype(np.float32)


def prepare_point_cloud(path: str | os.PathLike[str], name: str, config: Any,
                        scan_config: ScanConfig | None = None):  # noqa: ANN201 (PreparedShape)
    """A point-cloud file as a `PreparedShape` (normalized, as `prepare_mesh` gives for a mesh).

    `config` is the data stage's `PrepareConfig`. The shape's `preparation` dict records how the points
    were cleaned, where the normals came from and how inside was decided.
    """
    from secad.data.shape import shape_seed

    return prepare_scan(load_scan(path, scan_config or ScanConfig(), shape_seed(name, config.seed)), name, config)


# the 14 directions the rays of `escaping_rays` follow: a cube's faces and corners
_RAY_DIRECTIONS = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]]
                           + [[a, b, c] for a in (1, -1) for b in (1, -1) for c in (1, -1)], dtype=np.float64)
_RAY_DIRECTIONS /= np.linalg.norm(_RAY_DIRECTIONS, axis=1, keepdims=True)


def escaping_rays(points: np.ndarray, queries: np.ndarray, pitch: float) -> np.ndarray:
    """Per query, how many of 14 rays (`_RAY_DIRECTIONS`) leave the points' box without passing through
    a cell (of size `pitch`, grown by one cell) that holds a point: the directions it sees out in."""
    low, high = points.min(axis=0) - 2 * pitch, points.max(axis=0) + 2 * pitch
    shape = np.ceil((high - low) / pitch).astype(np.int64) + 1
    cells = np.zeros(tuple(shape), dtype=bool)
    index = np.floor((points - low) / pitch).astype(np.int64)
    cells[index[:, 0], index[:, 1], index[:, 2]] = True
    cells = ndimage.binary_dilation(cells)
    steps = int(np.ceil(np.linalg.norm(high - low) / (0.5 * pitch)))
    counts = np.zeros(len(queries), dtype=np.int64)
    for direction in _RAY_DIRECTIONS:
        alive = np.arange(len(queries))
        position = queries.astype(np.float64).copy()
        for _ in range(steps):
            if len(alive) == 0:
                break
            position += 0.5 * pitch * direction
            cell = np.floor((position - low) / pitch).astype(np.int64)
            out = np.any((cell < 0) | (cell >= shape), axis=1)
            counts[alive[out]] += 1
            keep = ~out
            keep[keep] = ~cells[cell[keep, 0], cell[keep, 1], cell[keep, 2]]
            alive, position = alive[keep], position[keep]
    return counts


def inside_check(unit: Scan, points: np.ndarray, occupancy: np.ndarray, rng: np.random.Generator) -> dict[str, Any]:
    """The inside test of a normalized scan checked against the points' own evidence (`escaping_rays`
    from up to `escape_samples` of the occupancy samples it calls inside), for report.json."""
    config = unit.config
    inside = np.flatnonzero(occupancy.astype(bool))
    chosen = inside[rng.permutation(len(inside))[: config.escape_samples]]
    spacing = math.sqrt(float(np.median(unit.areas)))
    counts = escaping_rays(unit.points, points[chosen].astype(np.float64), 2 * spacing)
    share = float(np.mean(counts >= config.escape_rays)) if len(chosen) else 0.0
    return {
        "samples": len(chosen),
        "seeing_out_share": round(share, 4),
        "filled": share > config.filled_share,
        "rule": (f"of the occupancy samples the inside test calls inside, the share from which at least "
                 f"{config.escape_rays} of 14 rays leave the points' box without meeting a point (cells of 2 "
                 f"point spacings, grown by one); above {config.filled_share} the inside test filled space the "
                 "scanner saw through (a thin-walled cavity)"),
    }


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


SCAN_SURFACE_RESOLUTION = 128  # the grid that a scan's surface is meshed on, per unit of its largest extent
# Where thin walls were rebuilt the grid is made finer, to this many cells across the median wall, up to
# MAX_SCAN_SURFACE_RESOLUTION (filling the grid from its band holds several arrays of the grid's size).
CELLS_ACROSS_WALL = 2
MAX_SCAN_SURFACE_RESOLUTION = 320


def scan_surface_resolution(unit: Scan) -> int:
    """The meshing grid for a normalized scan's surface: `SCAN_SURFACE_RESOLUTION`, finer where thin walls
    were rebuilt so that a wall spans `CELLS_ACROSS_WALL` cells (a wall thinner than a cell meshes as
    scattered fragments, and its sections come out empty)."""
    if unit.wall_thickness <= 0.0:
        return SCAN_SURFACE_RESOLUTION
    wanted = math.ceil(CELLS_ACROSS_WALL / unit.wall_thickness)
    return int(min(max(SCAN_SURFACE_RESOLUTION, wanted), MAX_SCAN_SURFACE_RESOLUTION))


def scan_surface_mesh(unit: Scan, resolution: int | None = None):  # noqa: ANN201 (trimesh.Trimesh)
    """The level 0.5 of a normalized scan's winding number, by marching cubes on a resolution^3 grid
    (`scan_surface_resolution` unless given) over [-0.5, 0.5]^3 (closed at the cube's faces): a surface
    of the scan for what needs a mesh (sections, planar directions). The winding number is evaluated
    only in a band around the points; beyond it each voxel takes the side of the band voxel nearest to
    it."""
    import trimesh
    from scipy import ndimage
    from skimage.measure import marching_cubes

    resolution = resolution or scan_surface_resolution(unit)
    pitch = 1.0 / resolution
    cells = np.clip(np.floor((unit.points + 0.5) * resolution).astype(np.int64), 0, resolution - 1)
    band = np.zeros((resolution,) * 3, dtype=bool)
    band[cells[:, 0], cells[:, 1], cells[:, 2]] = True
    band = ndimage.binary_dilation(band, iterations=2)
    values = np.zeros((resolution,) * 3, dtype=np.float32)
    near = np.argwhere(band)
    values[band] = unit.winding_numbers((near + 0.5) * pitch - 0.5).astype(np.float32)
    # off the band the field is flat: the value of the nearest band voxel (gathered a slab at a time,
    # so that no index array of the grid's size is made beyond the transform's own)
    nearest = ndimage.distance_transform_edt(~band, return_distances=False, return_indices=True)
    flat = values.reshape(-1)
    filled = np.empty_like(values)
    for x in range(resolution):
        filled[x] = flat[np.ravel_multi_index(tuple(nearest[:, x]), values.shape)]
    del nearest
    values = filled
    # as the inside test, nothing beyond the points' bounding box
    margin = 0.5 * math.sqrt(float(np.median(unit.areas)))
    centres = (np.arange(resolution) + 0.5) * pitch - 0.5
    for axis in range(3):
        outside = (centres < unit.points[:, axis].min() - margin) | (centres > unit.points[:, axis].max() + margin)
        values[(slice(None),) * axis + (outside,)] = 0.0
    if not values.min() < 0.5 < values.max():
        raise SecadError("the scan's inside test finds no surface to mesh")
    padded = np.pad(values, 1, constant_values=0.0)
    vertices, faces, _, _ = marching_cubes(padded, level=0.5)
    vertices = (vertices - 1 + 0.5) * pitch - 0.5
    return trimesh.Trimesh(vertices, faces[:, ::-1], process=True)
