"""Walls a scan cannot see as it is: thin walls whose two faces the denoising collapsed, rebuilt as
two faces, and a side never scanned, closed by the plane of its rim (steps 6 and 7 of
secad.data.scan).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import scipy.sparse
import scipy.sparse.csgraph
from scipy import ndimage, signal
from scipy.spatial import cKDTree

from secad.data.scan_config import ScanConfig
from secad.data.scan_normals import point_winding_numbers
from secad.planes import fit_planes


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
    """For each centre, the plane of the measured points around it (centroid, unit normal) and the
    distances from it of the `neighbours` measured points nearest the centre along the plane, (M, k)
    float32.

    The plane is fitted to twice as many points, the nearest in space; the distances are those of the
    half of them nearest along the plane, which on a wall thinner than the neighbourhood is wide is a
    cylinder across it. The nearest in space would favour the points near a centre on the mid-plane
    (a sphere around it reaches less far along the wall at the faces than at the middle): both layers
    drawn in and their outer noise cut, a wall of a few noise deviations comes out a few percent thin.
    """
    tree = cKDTree(measured)
    k = min(neighbours, len(measured))
    wide = min(2 * k, len(measured))
    centroids, normals = np.empty_like(centres), np.empty_like(centres)
    offsets = np.empty((len(centres), k), dtype=np.float32)
    for start in range(0, len(centres), chunk):
        stop = min(start + chunk, len(centres))
        _, index = tree.query(centres[start:stop], k=wide)
        group = measured[index.reshape(stop - start, wide)]
        centroid, normal, _ = fit_planes(group)
        relative = group - centres[start:stop, None, :]
        across = np.matmul(relative, normal[:, :, None])[:, :, 0]
        along = np.square(relative).sum(axis=2) - np.square(across)
        cylinder = np.argpartition(along, k - 1, axis=1)[:, :k]
        centroids[start:stop], normals[start:stop] = centroid, normal
        # distances from the plane through the centroid rather than the centre
        offsets[start:stop] = np.take_along_axis(across, cylinder, axis=1) - np.einsum(
            "nj,nj->n", centroid - centres[start:stop], normal)[:, None]
    return centroids, normals, offsets


def wall_moments(offsets: np.ndarray, neighbours: np.ndarray, config: ScanConfig) -> np.ndarray:
    """The second and fourth moments (M, 2) of the wall points' distances from their planes (M, k),
    pooled along the wall (`pooled_moments` over the neighbour graph (M, n)), without the distances
    that neither face gives.

    A distance beyond the half thickness plus `sheet_trim` noise deviations (both as the pooled moments
    read them) is a stray point the outlier test left: in a thin plate's box many lie within a few
    noise deviations of it, and the fourth moment weighs them so much that one per neighbourhood thins
    the wall by several percent. The bound is read again from the moments without them,
    `sheet_trim_passes` times; a two-layer Gaussian keeps all but a few in 10,000 of its points.
    """
    squares = np.square(offsets, dtype=np.float32)

    def pooled_without(kept: np.ndarray) -> np.ndarray:
        count = np.maximum(kept.sum(axis=1), 1)
        kept_squares = np.where(kept, squares, np.float32(0.0))
        moments = np.stack([kept_squares.sum(axis=1, dtype=np.float64),
                            np.square(kept_squares).sum(axis=1, dtype=np.float64)], axis=1) / count[:, None]
        return pooled_moments(moments, neighbours, config.sheet_pooling)

    pooled = pooled_without(np.ones(offsets.shape, dtype=bool))
    for _ in range(config.sheet_trim_passes):
        half, _ = wall_half_thickness(pooled)
        noise = np.sqrt(np.clip(pooled[:, 0] - half**2, 0.0, None))
        # relative slack: two noise-free faces sit at exactly the half thickness, up to rounding
        bound = (half + config.sheet_trim * noise) * (1.0 + 1e-6)
        pooled = pooled_without(squares <= (bound**2)[:, None])
    return pooled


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


def enclosed_patches(layered: np.ndarray, candidates: np.ndarray, neighbours: np.ndarray) -> np.ndarray:
    """`layered` (over the wall points `candidates`, indices into the points) with every patch of wall
    points that are not, whose neighbours (N, k: every point's) outside the patch are all layered wall
    points, taken as layered too.

    How clearly a neighbourhood's points form two layers varies along a wall, more so where stray
    points crowd it: a wall 1.8 noise deviations thick reads 0.13 on the whole but dips below
    `sheet_two_layers` in patches, which left as they are would be holes through it. The rim of a side
    never scanned, one noisy face, borders on points off the wall and stays.
    """
    count = len(neighbours)
    unlayered = np.zeros(count, dtype=bool)
    unlayered[candidates[~layered]] = True
    if not unlayered.any():
        return layered
    members = np.flatnonzero(unlayered)
    rows = np.repeat(members, neighbours.shape[1])
    columns = neighbours[members].reshape(-1)
    inside = unlayered[columns]
    graph = scipy.sparse.csr_matrix((np.ones(int(inside.sum())), (rows[inside], columns[inside])),
                                    shape=(count, count))
    _, labels = scipy.sparse.csgraph.connected_components(graph, directed=True, connection="weak")
    two_layered = np.zeros(count, dtype=bool)
    two_layered[candidates[layered]] = True
    # a patch is enclosed when no neighbour of its points is neither in it nor layered wall
    border = ~inside & ~two_layered[columns]
    open_patches = np.unique(labels[rows[border]])
    enclosed = unlayered & ~np.isin(labels, open_patches)
    return layered | enclosed[candidates]


def patch_thickness(half: np.ndarray, two_layered: np.ndarray, positions: np.ndarray) -> np.ndarray:
    """The half thicknesses (M,) of wall points, those that read no thickness at all (moments of one
    layer, in the patches that `enclosed_patches` takes into a wall) given the half thickness of the
    nearest `two_layered` point (positions (M, 3)). With a thickness of 0 the wall's two faces would lie
    on one spot, where they cancel in the winding number and coincide."""
    flat = ~two_layered & (half <= 0.0)
    if not flat.any() or not two_layered.any():
        return half
    _, nearest = cKDTree(positions[two_layered]).query(positions[flat], k=1)
    filled = half.copy()
    filled[flat] = half[two_layered][nearest]
    return filled


def rebuild_thin_walls(points: np.ndarray, normals: np.ndarray, areas: np.ndarray, measured: np.ndarray,
                       neighbours: np.ndarray, config: ScanConfig
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any] | None]:
    """Walls the inside test cannot see, rebuilt as their two faces.

    Each point on such a wall (`points_on_unseen_walls`) whose measured (not denoised) points around it
    form two layers is replaced by two, on the wall's faces (`wall_planes`; `wall_half_thickness` of the
    moments pooled along the wall, stray points left out, by `wall_moments`: one neighbourhood's measure
    is too noisy to tell a wall under three noise deviations thick from one noisy face, a region's is
    not; a point of a patch taken into a wall that reads no thickness has its nearest two-layered
    point's, `patch_thickness`), each with the point's area and the face's outward normal. The winding
    number of the result is then about 1 between the faces. Returns the points, normals and areas,
    the measured positions beside them (a rebuilt point's own), and a report (None where no wall was
    found).
    """
    wall = points_on_unseen_walls(points, normals, areas, neighbours, config)
    enough = max(1, math.ceil(config.sheet_min_share * len(points)))
    if wall.sum() < enough:
        return points, normals, areas, measured, None
    candidates = np.flatnonzero(wall)
    centroids, plane_normals, offsets = wall_planes(measured, points[candidates], config.sheet_neighbours)
    _, near = cKDTree(points[candidates]).query(points[candidates], k=min(config.normal_neighbours + 1,
                                                                           len(candidates)))
    half, two_layers = wall_half_thickness(wall_moments(offsets, near, config))
    # One noisy face (as at the rim of a side the scanner never saw) is no wall; a patch that reads as
    # one inside a wall that reads as two is the wall.
    two_layered = two_layers >= config.sheet_two_layers
    layered = enclosed_patches(two_layered, candidates, neighbours)
    half = patch_thickness(half, two_layered, points[candidates])
    wall[candidates[~layered]] = False
    count = int(wall.sum())
    if count < enough:
        return points, normals, areas, measured, None
    on_wall, centroids, plane_normals, half = (points[wall], centroids[layered], plane_normals[layered],
                                               half[layered])
    mid = on_wall - np.einsum("ij,ij->i", on_wall - centroids, plane_normals)[:, None] * plane_normals
    offset = half[:, None] * plane_normals
    points = np.concatenate([points[~wall], mid + offset, mid - offset])
    measured = np.concatenate([measured[~wall], points[len(measured) - count:]])
    normals = np.concatenate([normals[~wall], plane_normals, -plane_normals])
    areas = np.concatenate([areas[~wall], areas[wall], areas[wall]])
    report = {
        "points": count,
        "share": round(count / len(wall), 4),
        "median_thickness": float(2.0 * np.median(half)),
        "rule": (f"winding number one point spacing behind the point below {config.sheet_inside:g} (median over "
                 f"its neighbours) and its {config.sheet_neighbours} nearest measured points along the wall in "
                 f"two layers (at least {config.sheet_two_layers:g}, pooled over {config.sheet_pooling} steps "
                 f"along the wall, points beyond the half thickness plus {config.sheet_trim:g} noise deviations "
                 "left out); each such point replaced by two, on the wall's faces"),
    }
    return points, normals, areas, measured, report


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


def rim_levels(heights: np.ndarray, rim: np.ndarray, window: float, prominence: float) -> list[np.ndarray]:
    """The rim points (a mask) grouped by the level their walls end at, one mask per level.

    Points a step from the wall's end are taken for rim points along edges and curved faces too, spread
    over every height; those of a level crowd within a neighbourhood of it. Counted over five windows
    of height, a level is a peak of at least `_MIN_RIM_POINTS` that stands out from the valleys beside
    it by `prominence` of its count (two levels a few windows apart are two peaks)."""
    rim_heights = heights[rim]
    low = float(rim_heights.min()) - 3.0 * window
    bins = np.floor((rim_heights - low) / window).astype(int)
    counts = np.convolve(np.bincount(bins, minlength=int(bins.max()) + 4), np.ones(5), mode="same")
    peaks, found = signal.find_peaks(counts, height=_MIN_RIM_POINTS, distance=4, prominence=1)
    peaks = peaks[found["prominences"] >= prominence * counts[peaks]]
    return [rim & (np.abs(heights - (low + (peak + 0.5) * window)) <= 2.5 * window) for peak in peaks]


def close_unseen_side(points: np.ndarray, normals: np.ndarray, areas: np.ndarray, config: ScanConfig
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict[str, Any] | bool]:
    """A side the scanner never saw, closed by planes where its rim lies on them.

    The area-weighted normals of a closed surface sum to zero; those of a scan missing a side sum to
    the hole's area (projected across that sum's direction) facing away from it. Where that is more
    than `unseen_side_share` of the scanned area, the hole's rim (`rim_points`) is grouped by the level
    its walls end at (`rim_levels`, `rim_level`): the underside of a stepped part ends at several. A
    level is a plane across the hole's direction only where the walls there do not slant towards the
    hole (the median cosine of its rim points' normals with the direction at most `rim_wall_cosine`:
    the rim of a curved side, such as a cylinder's lower half, faces partly into the hole; the short
    walls of a thin plate read their top face's normals too, which face away). On each, the cells of a
    grid that the walls reaching the level enclose (`enclosed_cells`), less those that the walls going
    on past it enclose, get a point each, facing out of the hole. A thin plate whose bottom face was
    not scanned otherwise has a winding number near 0.5 all through it. The planes are kept only where
    their area together matches the hole's within `unseen_side_area_tolerance` and rim points run along
    every outline that no wall goes on past, so a hole whose rim is not on planes (or not found whole)
    is left open. Returns the points, normals and areas with the planes' points added, and a report
    (False where no side is missing).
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
    sideways = np.abs(normals @ direction) < 0.5
    low = plane.min(axis=0) - (_MAX_RIM_CLOSING + 2) * spacing
    shape = tuple(np.ceil((plane.max(axis=0) - low) / spacing).astype(int) + _MAX_RIM_CLOSING + 3)

    def cells_of(mask: np.ndarray) -> np.ndarray:
        drawing = np.zeros(shape, dtype=bool)
        cells = np.floor((plane[mask] - low) / spacing).astype(int)
        drawing[cells[:, 0], cells[:, 1]] = True
        return drawing

    def across_from(mask: np.ndarray) -> np.ndarray:
        # the points within `_RIM_REACH` point spacings of one of `mask`, across the plane
        if not mask.any():
            return np.zeros(len(points), dtype=bool)
        return cKDTree(plane[mask]).query(plane, k=1)[0] <= _RIM_REACH * spacing

    # Per level: the cells the points from two windows before it to one past it fall in (walls that end
    # there and walls that go on), those of the points from one to three windows past it (walls that go
    # on), and those of its rim points. The part lies behind a level where its walls end: the first
    # enclose the part's section there, the second the section past it, and the plane is between.
    levels, wall_cosines = [], []
    for members in rim_levels(heights, rim, window, config.rim_peak_prominence):
        wall_cosine = float(np.median(normals[members] @ direction))
        wall_cosines.append(round(wall_cosine, 3))
        if wall_cosine > config.rim_wall_cosine:
            continue
        middle = float(np.median(heights[members]))
        # the walls that end at the level: sideways, beside its rim, and not going on past it
        going_on = (heights > middle + 2.0 * window) & (heights <= middle + 4.0 * window)
        near_rim = sideways & across_from(members) & ~across_from(going_on)
        level = rim_level(heights, members, near_rim, window)
        levels.append((level, cells_of((heights >= level - 2.0 * window) & (heights <= level + window)),
                       cells_of((heights > level + window) & (heights <= level + 3.0 * window)),
                       cells_of(members & (np.abs(heights - level) <= 2.0 * window))))
    report["rim_wall_cosines"] = wall_cosines
    if not levels:
        return points, normals, areas, {**report, "closed": False,
                                        "why": "every level of the rim slants towards the hole"}

    def section(drawn: np.ndarray, closing: int) -> np.ndarray:
        # the cells the drawn outline, widened by `closing` cells, encloses, grown back to the middle of
        # the widened outline, where the walls are
        if not drawn.any():
            return drawn
        return ndimage.binary_dilation(enclosed_cells(ndimage.binary_dilation(drawn, iterations=closing)),
                                       iterations=closing)

    def supported(fill: np.ndarray, past: np.ndarray, rim_cells: np.ndarray, closing: int) -> bool:
        # Walls that end at the level have rim points along the outline of what they enclose; the
        # outline along walls that go on past it has none.
        edge = fill & ~ndimage.binary_erosion(fill) & ~ndimage.binary_dilation(past, iterations=closing + 1)
        near_edge = ndimage.binary_dilation(edge, iterations=closing + 1)
        return not edge.any() or (rim_cells & near_edge).sum() >= _MIN_RIM_SUPPORT * edge.sum()

    # The drawn outlines are widened, a cell at a time, until the planes hold the hole's area. A strip
    # narrower than the widening, along a wall that goes on past the level, is the two sections' edges
    # apart by the noise, not a face: it is opened away.
    fills: list[tuple[float, np.ndarray]] = []
    filled_area = 0.0
    for closing in range(1, _MAX_RIM_CLOSING + 1):
        fills = []
        for level, reaching, past, rim_cells in levels:
            past_section = section(past, closing)
            fill = ndimage.binary_opening(section(reaching, closing) & ~past_section, iterations=closing)
            if fill.any() and supported(fill, past_section, rim_cells, closing):
                fills.append((level, fill))
        filled_area = sum(float(fill.sum()) for _, fill in fills) * spacing**2
        if abs(filled_area - hole_area) <= config.unseen_side_area_tolerance * hole_area:
            break
    else:
        fills = []
    report["plane_area_share"] = round(filled_area / hole_area, 4)
    if not fills:
        return points, normals, areas, {**report, "levels": [{"level": round(level, 6), "points_added": 0}
                                                              for level, *_ in levels],
                                        "closed": False, "why": "the rim does not enclose the hole's area on planes"}
    planes = [((np.argwhere(fill) + 0.5) * spacing + low) @ axes + level * direction for level, fill in fills]
    added = np.concatenate(planes)
    report.update({"closed": True, "points_added": len(added),
                   "levels": [{"level": round(level, 6), "points_added": len(plane_points)}
                              for (level, _), plane_points in zip(fills, planes, strict=True)],
                   "rule": (f"a point per cell of {spacing:.4g} that the points from {2.0 * config.rim_window:g} "
                            f"point spacings before a level to {config.rim_window:g} past it enclose an odd "
                            f"number of times and those from {config.rim_window:g} to "
                            f"{3.0 * config.rim_window:g} past it do not, on the plane points . direction = "
                            "level, facing along direction")})
    return (np.concatenate([points, added]), np.concatenate([normals, np.tile(direction, (len(added), 1))]),
            np.concatenate([areas, np.full(len(added), spacing**2)]), report)


_MIN_RIM_POINTS = 32


_RIM_REACH = 1.5  # point spacings across the plane from a rim point to the walls that end there


_MAX_RIM_CLOSING = 6  # cells the drawn rim is widened by at most, to close the gaps between its points


# rim cells along the outline of what the level's points enclose, per cell of that outline
_MIN_RIM_SUPPORT = 0.2
