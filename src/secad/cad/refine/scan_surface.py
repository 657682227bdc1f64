"""The refinement's `Surface` of a scan: planar statistics from its oriented points, sections from a
mesh of its inside test, smoothed along their outlines and with their rounded corners made sharp."""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence

import numpy as np
import scipy.sparse
import shapely
import trimesh
from scipy.spatial import cKDTree
from shapely.geometry import MultiPolygon, Polygon

from secad.cad.curves import line_intersection
from secad.cad.refine.config import RefineConfig, ScanSurfaceConfig
from secad.cad.refine.fitting import OrientedPoints
from secad.cad.refine.regions import clean_region
from secad.cad.refine.surface import (
    CapLevel,
    InsideTest,
    MeshSurface,
    PlanarDirection,
    RulingDirection,
    Tessellation,
    canonical,
    cap_or_wall,
    explained_share,
)
from secad.planes import fit_plane


def smooth_ring(coordinates: np.ndarray, sigma: float) -> np.ndarray:
    """A closed ring resampled evenly (four samples per `sigma`) and smoothed along its length by a
    Gaussian of standard deviation `sigma`."""
    from scipy.ndimage import gaussian_filter1d

    ring = np.asarray(coordinates, dtype=np.float64)
    if np.allclose(ring[0], ring[-1]):
        ring = ring[:-1]
    closed = np.vstack([ring, ring[:1]])
    along = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(closed, axis=0), axis=1))])
    count = max(int(np.ceil(along[-1] / (0.25 * sigma))), 8)
    stations = np.linspace(0.0, along[-1], count, endpoint=False)
    resampled = np.stack([np.interp(stations, along, closed[:, k]) for k in range(2)], axis=1)
    return gaussian_filter1d(resampled, sigma=count * sigma / along[-1], axis=0, mode="wrap")


def sharpen_corners(
    coordinates: np.ndarray, span: float, turn_degrees: float, longest_run: float = np.inf
) -> np.ndarray:
    """A closed ring with each rounded corner made sharp: a run of edges shorter than `span` between two
    longer ones, turning by more than `turn_degrees` in all and at most `longest_run` long, is replaced
    by the point where the two longer edges' lines meet, when that lies no farther from the run's ends
    than the run is long."""
    ring = np.asarray(coordinates, dtype=np.float64)
    if np.allclose(ring[0], ring[-1]):
        ring = ring[:-1]
    count = len(ring)
    if count < 5:
        return ring
    edges = np.roll(ring, -1, axis=0) - ring  # edge i runs from vertex i to vertex i + 1
    lengths = np.linalg.norm(edges, axis=1)
    short = lengths < span
    if short.all() or not short.any():
        return ring
    heading = np.arctan2(edges[:, 1], edges[:, 0])
    start = int(np.flatnonzero(~short)[0])
    replaced: dict[int, np.ndarray] = {}  # first vertex of a run -> its corner
    dropped: set[int] = set()
    run: list[int] = []
    for offset in range(1, count + 1):
        edge = (start + offset) % count
        if short[edge]:
            run.append(edge)
            continue
        if run:
            before, after = (run[0] - 1) % count, edge
            turn = np.angle(np.exp(1j * (heading[after] - heading[before])))
            corner = line_intersection(ring[before], edges[before], ring[after], edges[after])
            first = run[0]
            reach = max(float(lengths[run].sum()), span)
            if (
                abs(turn) > np.radians(turn_degrees)
                and float(lengths[run].sum()) <= longest_run
                and corner is not None
                and np.linalg.norm(corner - ring[first]) <= reach
                and np.linalg.norm(corner - ring[after]) <= reach
            ):
                replaced[first] = corner
                dropped.update((e + 1) % count for e in run)
        run = []
    kept = [replaced.get(i, ring[i]) for i in range(count) if i not in dropped]
    return np.asarray(kept) if len(kept) >= 3 else ring


def map_rings(
    region: MultiPolygon, function: Callable[[np.ndarray], np.ndarray], grid: float, min_area: float
) -> MultiPolygon:
    """The region with `function` applied to the coordinates of every outline."""
    polygons = []
    for polygon in region.geoms:
        holes = [function(np.asarray(h.coords)) for h in polygon.interiors]
        polygons.append(Polygon(function(np.asarray(polygon.exterior.coords)), holes))
    return clean_region(MultiPolygon(polygons) if polygons else MultiPolygon(), grid, min_area)


def smooth_region(region: MultiPolygon, sigma: float, grid: float, min_area: float) -> MultiPolygon:
    """The region with every outline smoothed by `smooth_ring`."""
    return map_rings(region, lambda ring: smooth_ring(ring, sigma), grid, min_area)


def smooth_outline(
    region: MultiPolygon,
    sigma: float,
    config: RefineConfig,
    span: float,
    turn_degrees: float,
    longest_run: float = np.inf,
) -> MultiPolygon:
    """The region with every outline smoothed along its length over `sigma` (`smooth_ring`), simplified
    by `section_simplify`, and with its corners, which the smoothing rounded, made sharp again
    (`sharpen_corners` over runs of edges shorter than `span`, at most `longest_run` long in all)."""
    grid, min_area, simplify = config.coordinate_grid, config.min_region_area, config.section_simplify
    smoothed = smooth_region(region, sigma, grid, min_area)
    if simplify > 0:
        smoothed = clean_region(shapely.simplify(smoothed, simplify, preserve_topology=True), grid, min_area)
    return map_rings(
        smoothed, lambda ring: sharpen_corners(ring, span, turn_degrees, longest_run), grid, min_area
    )


def _best_split(values: np.ndarray) -> int:
    """Where to cut sorted values in two so that the summed variance of the two sides is least."""
    count = len(values)
    prefix, squares = np.cumsum(values), np.cumsum(values**2)
    left = np.arange(1, count)
    right = count - left
    left_var = squares[:-1] - prefix[:-1] ** 2 / left
    right_var = (squares[-1] - squares[:-1]) - (prefix[-1] - prefix[:-1]) ** 2 / right
    return int(np.argmin(left_var + right_var)) + 1


def fibonacci_sphere(count: int) -> np.ndarray:
    """(count, 3) unit vectors spread evenly over the sphere."""
    index = np.arange(count) + 0.5
    z = 1.0 - 2.0 * index / count
    angle = np.pi * (1.0 + 5**0.5) * index
    radius = np.sqrt(1.0 - z**2)
    return np.stack([radius * np.cos(angle), radius * np.sin(angle), z], axis=1)


class ScanSurface(MeshSurface):
    """`Surface` of a scan (normalized coordinates): the planar statistics come from its oriented
    points, each standing for its area, because a surface meshed from a scan's inside test turns its
    planes into facets of the meshing grid; the sections and the extent come from that mesh.

    `resolution` is the smallest length the scan resolves (the larger of its point spacing and the
    meshing grid's pitch); the refinement's tolerances grow to it (`RefineConfig.for_resolution`).
    `measured`: each point's position as measured, its noise not averaged out, which the curves are
    refitted to (`oriented_points`; the points themselves where None), and `noise` that noise's
    standard deviation.
    """

    def __init__(
        self,
        mesh: trimesh.Trimesh,
        points: np.ndarray,
        normals: np.ndarray,
        areas: np.ndarray,
        inside: InsideTest,
        resolution: float,
        config: ScanSurfaceConfig | None = None,
        measured: np.ndarray | None = None,
        noise: float = 0.0,
    ) -> None:
        super().__init__(mesh, inside)
        self.resolution = float(resolution)
        self.config = config or ScanSurfaceConfig()
        self._points = np.asarray(points, dtype=np.float64)
        normals = np.asarray(normals, dtype=np.float64)
        self._point_normals = normals / np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-300)
        self._point_areas = np.asarray(areas, dtype=np.float64)
        self._point_area = float(self._point_areas.sum())
        self._measured = self._points if measured is None else np.asarray(measured, dtype=np.float64)
        self._noise = float(noise) if measured is not None else 0.0
        self._cones: dict[float, tuple[np.ndarray, np.ndarray, scipy.sparse.csr_matrix]] = {}

    def tessellation(self, config: RefineConfig) -> Tessellation:
        # the surface is meshed from the scan's inside test, not tessellated from curves: its facets
        # follow the meshing grid, and the scan's resolution already bounds the tolerances
        return Tessellation(0.0, 0.0)

    def ruling_directions(
        self, cluster_degrees: float, corner_degrees: float, count: int, bent_degrees: float, chord_ratio: float
    ) -> list[RulingDirection]:
        # The edges of a surface meshed from a scan's inside test follow the meshing grid, not the part,
        # so the rulings come from the points' normals: a face that runs straight along a direction
        # (a cylinder, a band whose section is an arc, a fillet) has its normals square to it, spread
        # round it, a band of the sphere of normals. The lattice direction whose band (normals within
        # `cluster_degrees` of square to it) holds the most area is settled on the plane that band's
        # normals lie in; its members leave, and the next band is sought, `count` times in all. The
        # planes square to a direction (a plate's two faces, a box's four) fill such a band too, but
        # as isolated sectors round it: a band is a ruling where its normals run round it without a
        # gap (`_band_ruling`).
        normals, areas = self._point_normals, self._point_areas
        sine = np.sin(np.radians(cluster_degrees))
        lattice = fibonacci_sphere(2 * self.config.ruling_lattice)
        lattice = lattice[lattice[:, 2] >= 0.0]  # a direction and its opposite have one band
        sampled = np.arange(0, len(normals), max(1, len(normals) // self.config.ruling_samples))
        in_band = np.abs(lattice @ normals[sampled].T) < sine  # (lattice, sampled)
        remaining = np.ones(len(normals), dtype=bool)
        found: list[RulingDirection] = []
        for _ in range(count):
            weights = np.where(remaining[sampled], areas[sampled], 0.0)
            if not weights.any():
                break
            direction = lattice[int(np.argmax(in_band @ weights))]
            for _ in range(self.config.mean_shift_steps):
                band = remaining & (np.abs(normals @ direction) < sine)
                if band.sum() < self.config.min_plane_points:
                    break
                scatter = (normals[band] * areas[band, None]).T @ normals[band]
                direction = np.linalg.eigh(scatter)[1][:, 0]
            band = np.flatnonzero(remaining & (np.abs(normals @ direction) < sine))
            if len(band) < self.config.min_plane_points:
                break
            remaining[band] = False
            ruling = self._band_ruling(direction, band, cluster_degrees)
            if ruling is not None:
                found.append(ruling)
        return sorted(found, key=lambda ruling: -ruling.turning)

    def _band_ruling(self, direction: np.ndarray, band: np.ndarray, cluster_degrees: float) -> RulingDirection | None:
        """The ruling of the points `band`, whose normals are square to `direction`, or None. The band's
        normals are parted into sectors of `cluster_degrees` round the direction; a sector is part of a
        curved face where it holds the area of a cylinder of `ruling_min_radius` resolutions, as long as
        the band, through the sector's angle. The longest circular run of such sectors is the curved
        face: a ruling where it turns through `ruling_min_degrees` at least. Its turning is the band's
        length times the run's angle (as a tessellation's rulings would give: secad.cad.refine.surface),
        its area the run's share of the surface."""
        first = np.eye(3)[int(np.argmin(np.abs(direction)))]
        first = first - (first @ direction) * direction
        first /= np.linalg.norm(first)
        second = np.cross(direction, first)
        normals, areas = self._point_normals[band], self._point_areas[band]
        sectors = max(4, int(round(360.0 / cluster_degrees)))
        width = 2.0 * np.pi / sectors
        angle = np.mod(np.arctan2(normals @ second, normals @ first), 2.0 * np.pi)
        sector = np.minimum((angle / width).astype(np.int64), sectors - 1)
        held = np.bincount(sector, weights=areas, minlength=sectors)
        heights = self._points[band] @ direction
        length = float(np.quantile(heights, 0.95) - np.quantile(heights, 0.05))
        if length <= 0.0:
            return None
        curved = held >= self.config.ruling_min_radius * self.resolution * length * width
        if curved.all():
            run = np.arange(sectors)
        else:
            # the longest run of curved sectors, going round past the last sector into the first
            start = int(np.flatnonzero(~curved)[0]) + 1
            order = (start + np.arange(sectors)) % sectors
            best: list[int] = []
            current: list[int] = []
            for index in order.tolist():
                current = [*current, index] if curved[index] else []
                if len(current) > len(best):
                    best = current
            run = np.asarray(best, dtype=np.int64)
        if len(run) * width < np.radians(self.config.ruling_min_degrees):
            return None
        share = float(held[run].sum() / self._point_area)
        return RulingDirection(canonical(direction), length * len(run) * width, share)

    def planar_directions(
        self, cluster_degrees: float, bent_degrees: float, corner_degrees: float, chord_ratio: float
    ) -> list[PlanarDirection]:
        # The points of a scan have no facets, so nothing of a tessellation is left out here.
        # Mean shift on the sphere of (sign-free) normals: from the densest normal still unassigned, the
        # area-weighted mean of the normals within the cone, until it settles; then its members leave.
        # The density is kept on a fine lattice of directions (a Fibonacci sphere): each normal adds its
        # area to its nearest lattice direction, and a direction's density is the area within its cone.
        normals = self._point_normals
        cosine = np.cos(np.radians(cluster_degrees))
        lattice, nearest, within = self._direction_cones(cluster_degrees)
        remaining = np.ones(len(normals), dtype=bool)
        found: list[PlanarDirection] = []
        for _ in range(self.config.max_directions):
            direction = self._densest_direction(remaining, lattice, nearest, within, cosine)
            if direction is None:
                break
            members = remaining & (np.abs(normals @ direction) >= cosine)
            if not members.any():
                break
            remaining &= ~members
            fitted = self._fitted_planes(direction, np.flatnonzero(members))
            if fitted is None:
                continue
            # scattered normals of one face's points can lead a search of their own: the same planes
            same = [d for d in found if abs(float(d.direction @ fitted.direction)) >= cosine]
            if same:
                same[0].area += fitted.area
            else:
                found.append(fitted)
        return sorted((d for d in found if d.area >= self.config.min_direction_share), key=lambda d: -d.area)

    def _direction_cones(self, degrees: float) -> tuple[np.ndarray, np.ndarray, scipy.sparse.csr_matrix]:
        """The lattice of directions (`direction_lattice` on a Fibonacci sphere), each normal's nearest
        lattice direction (sign-free) and which lattice directions lie within `degrees` of which, made
        once per cone."""
        if degrees not in self._cones:
            lattice = fibonacci_sphere(self.config.direction_lattice)
            both_ways = cKDTree(np.vstack([lattice, -lattice]))
            nearest = both_ways.query(self._point_normals)[1] % len(lattice)
            cones = both_ways.query_ball_point(lattice, 2.0 * np.sin(np.radians(degrees) / 2.0))
            rows = np.concatenate([np.full(len(c), i) for i, c in enumerate(cones)])
            columns = np.concatenate([np.asarray(c, dtype=np.int64) for c in cones]) % len(lattice)
            within = scipy.sparse.csr_matrix((np.ones(len(rows)), (rows, columns)), shape=(len(lattice),) * 2)
            self._cones[degrees] = (lattice, nearest, within)
        return self._cones[degrees]

    def _densest_direction(
        self,
        remaining: np.ndarray,
        lattice: np.ndarray,
        nearest: np.ndarray,
        within: scipy.sparse.csr_matrix,
        cosine: float,
    ) -> np.ndarray | None:
        """The lattice direction whose cone holds the most area of the remaining normals, moved to the
        area-weighted mean of the normals in its cone until it settles; None with no area left."""
        normals, areas = self._point_normals, self._point_areas
        held = np.bincount(nearest[remaining], weights=areas[remaining], minlength=len(lattice))
        if not held.any():
            return None
        direction = lattice[int(np.argmax(within @ held))]
        for _ in range(self.config.mean_shift_steps):
            dots = normals @ direction
            members = remaining & (np.abs(dots) >= cosine)
            total = (np.sign(dots[members]) * areas[members]) @ normals[members]
            if np.linalg.norm(total) == 0:
                break
            direction = total / np.linalg.norm(total)
        return direction

    @functools.cached_property
    def normal_tilt_degrees(self) -> float:
        """How far the points' normals tilt from their faces' (degrees, the deviation of each of the
        tilt's two components), read on the densest direction of normals (the mean shift of
        `planar_directions` within `tilt_seed_degrees`: a plane's normals gather closer than a curved
        face's): the median angle of the normals within `tilt_cone_degrees` of it, over a Rayleigh
        distribution's median (1.177 deviations). The normals of a noisy scan, each from a few
        points' plane, tilt by several degrees; a cone of fixed width holds fewer of them than a band
        of that width round a great circle does, so caps would explain less of the area than walls
        (`cap_degrees`)."""
        seed = self.config.tilt_seed_degrees
        lattice, nearest, within = self._direction_cones(seed)
        remaining = np.ones(len(self._point_normals), dtype=bool)
        direction = self._densest_direction(remaining, lattice, nearest, within, float(np.cos(np.radians(seed))))
        if direction is None:
            return 0.0
        dots = np.abs(self._point_normals @ direction)
        angles = np.degrees(np.arccos(np.clip(dots[dots >= np.cos(np.radians(self.config.tilt_cone_degrees))], 0, 1)))
        return float(np.median(angles) / np.sqrt(2.0 * np.log(2.0))) if len(angles) else 0.0

    def _fitted_planes(self, direction: np.ndarray, members: np.ndarray) -> PlanarDirection | None:
        """The direction of the planes that points facing `direction` lie in: the members grouped by
        height (a gap of more than the resolution parts two planes), a plane fitted to each group (its
        least principal direction), their normals averaged by area. Mean normals lean towards the
        rounded edges next to a face; the points of the face do not. A group narrower than the
        resolution across is the rounded strip along an edge, not a face; with no face left the
        direction is none (None)."""
        points, areas = self._points[members], self._point_areas[members]
        order = np.argsort(points @ direction)
        groups = np.split(order, np.flatnonzero(np.diff((points @ direction)[order]) > self.resolution) + 1)
        total, held = np.zeros(3), 0.0
        for group in groups:
            if len(group) < self.config.min_plane_points:
                continue
            _, normal, scatter = fit_plane(points[group])
            if np.sqrt(max(scatter[1] / len(group), 0.0)) < self.resolution:
                continue
            normal = normal * np.sign(normal @ direction)
            weight = float(areas[group].sum())
            total += weight * normal
            held += weight
        if held == 0.0:
            return None
        return PlanarDirection(canonical(total), held / self._point_area)

    def _heights(self, axis: np.ndarray) -> np.ndarray:
        return self._points @ (np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis))

    def explained_area(self, axis: np.ndarray, angle_degrees: float, others: Sequence[np.ndarray] = ()) -> float:
        return explained_share(self._point_normals, self._point_areas, axis, angle_degrees, others,
                               self.cap_degrees(angle_degrees))

    def cap_degrees(self, angle_degrees: float) -> float:
        # a cone as wide as most of the normals' tilt: a face's noisy normals then stay cap to its axis
        # about as often as they stay wall to an axis in its plane within the narrower band
        return max(angle_degrees, self.config.cap_tilts * self.normal_tilt_degrees)

    def cap_levels(self, axis: np.ndarray, angle_degrees: float, tolerance: float) -> list[CapLevel]:
        # Points facing along the axis, grouped where their heights follow each other within the
        # tolerance, those facing up apart from those facing down: the two faces of a wall thinner than
        # the noise overlap in height but not in the way they face. A level of each way closer than the
        # tolerance is one plane.
        alignment = self._point_normals @ (np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis))
        cosine = np.cos(np.radians(angle_degrees))
        levels = self._levels_of(np.flatnonzero(alignment >= cosine), axis, tolerance)
        levels += self._levels_of(np.flatnonzero(alignment <= -cosine), axis, tolerance)
        levels.sort(key=lambda level: level.height)
        merged: list[CapLevel] = []
        for level in levels:
            if merged and level.height - merged[-1].height <= tolerance:
                last = merged.pop()
                area = last.area + level.area
                height = (last.height * last.area + level.height * level.area) / area
                level = CapLevel(float(height), area)
            merged.append(level)
        return merged

    def _levels_of(self, caps: np.ndarray, axis: np.ndarray, tolerance: float) -> list[CapLevel]:
        # A group is a plane when it is thin (its heights within a few tolerances: noise) and holds
        # enough points to be a face; a curved wall touching the cone leaves wide or tiny groups.
        if not len(caps):
            return []
        heights = self._heights(axis)[caps]
        weights = self._point_areas[caps]
        order = np.argsort(heights)
        heights, weights = heights[order], weights[order]
        breaks = np.flatnonzero(np.diff(heights) > tolerance) + 1
        chunks = list(zip(np.split(heights, breaks), np.split(weights, breaks), strict=True))
        levels: list[CapLevel] = []
        while chunks:
            chunk_heights, chunk_weights = chunks.pop(0)
            if len(chunk_heights) < self.config.min_cap_points:
                continue
            if np.std(chunk_heights) > tolerance:
                # two planes that stray points join: part them where the two sides' spread is least,
                # or drop a group that is no plane at all
                if np.ptp(chunk_heights) <= self.config.cap_thickness * tolerance:
                    cut = _best_split(chunk_heights)
                    chunks[:0] = [
                        (chunk_heights[:cut], chunk_weights[:cut]),
                        (chunk_heights[cut:], chunk_weights[cut:]),
                    ]
                continue
            height = float(np.average(chunk_heights, weights=chunk_weights))
            levels.append(CapLevel(height, float(chunk_weights.sum() / self._point_area)))
        return levels

    def _slanted_points(self, axis: np.ndarray, angle_degrees: float) -> np.ndarray:
        return np.flatnonzero(~cap_or_wall(self._point_normals, axis, angle_degrees))

    def feature_levels(self, axis: np.ndarray, angle_degrees: float) -> np.ndarray:
        return np.unique(self._heights(axis)[self._slanted_points(axis, angle_degrees)])

    def slanted_spans(self, axis: np.ndarray, angle_degrees: float) -> np.ndarray:
        heights = self._heights(axis)[self._slanted_points(axis, angle_degrees)]
        return np.stack([heights, heights], axis=1)

    def sections(self, frame: np.ndarray, heights: np.ndarray, config: RefineConfig) -> list[MultiPolygon]:
        # The meshed surface follows the scan's noise: each outline is smoothed along its length over
        # the scan's resolution (which rounds a corner no more than the meshing did) before it is
        # simplified, so that a straight wall's outline is straight within the noise, not zigzag.
        # Its corners come out rounded over a few resolutions: they are made sharp again where the two
        # walls meeting there, extended, meet nearby.
        span = self.config.rounded_corner_span * self.resolution
        return [
            smooth_outline(region, self.resolution, config, span, self.config.sharp_corner_degrees)
            for region in self.raw_sections(frame, heights, config)
        ]

    def oriented_points(self) -> OrientedPoints | None:
        return OrientedPoints(self._measured, self._point_normals, self._noise)

    def surface_samples(self, count: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        chosen = rng.choice(len(self._points), count, p=self._point_areas / self._point_area)
        return self._points[chosen], self._point_normals[chosen]
