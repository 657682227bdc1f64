"""The input surface as the refinement sees it: sections, inside tests and planar statistics.

`Surface` is what the refinement needs of the input; `MeshSurface` implements it for a closed (or
nearly closed) triangle mesh in normalized coordinates, and `ScanSurface` for a scan (its oriented
points, and a mesh of its inside test for the sections). Nothing outside this module knows which the
input is, except through `resolution`, the smallest length it resolves.

A frame is a (3, 3) array whose rows are the sketch x axis, the sketch y axis and the normal (a
proper rotation); a section at height t is the set {x : frame[2] . x = t}, described in the 2D
coordinates (frame[0] . x, frame[1] . x).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np
import scipy.sparse
import shapely
import trimesh
from scipy.spatial import cKDTree
from shapely.geometry import MultiPolygon, Polygon

from secad.cad.curves import line_intersection
from secad.cad.refine.config import ScanSurfaceConfig


@dataclass
class PlanarDirection:
    """A direction that planar faces of the input face (either way), and their total area."""

    direction: np.ndarray  # (3,) unit vector, its largest component positive
    area: float  # area of the planar faces with this normal, as a share of the whole surface


@dataclass
class RulingDirection:
    """A direction along which curved faces of the input run straight: the axis of a cylinder, the
    direction a band whose section is an arc, or a fillet between two walls, was extruded along."""

    direction: np.ndarray  # (3,) unit vector, its largest component positive
    turning: float  # length of the rulings times the angle they turn through (normalized units x radians)


@dataclass
class CapLevel:
    """A plane perpendicular to an axis that holds faces of the input."""

    height: float  # along the axis
    area: float  # area of the input's faces in that plane, as a share of the whole surface


class Surface(Protocol):
    """What the refinement asks of the input shape (normalized coordinates)."""

    bounds: np.ndarray  # (2, 3) lower and upper corner
    resolution: float  # the smallest length the input resolves: 0 for an exact mesh

    def inside(self, points: np.ndarray) -> np.ndarray:
        """Boolean (M,): which of the (M, 3) points lie inside the shape."""
        ...

    def planar_directions(self, cluster_degrees: float) -> list[PlanarDirection]:
        """Directions of the planar faces, largest area first."""
        ...

    def ruling_directions(self, cluster_degrees: float, corner_degrees: float, count: int) -> list[RulingDirection]:
        """Up to `count` directions of the straight lines that run along curved faces, most turning
        first (faces that meet at `corner_degrees` or more are not one curved face)."""
        ...

    def explained_area(self, axis: np.ndarray, angle_degrees: float, others: Sequence[np.ndarray] = ()) -> float:
        """Share of the surface area that is perpendicular (a cap) or parallel (a wall) to `axis` and
        to none of the `others`."""
        ...

    def cap_levels(self, axis: np.ndarray, angle_degrees: float, tolerance: float) -> list[CapLevel]:
        """The planes perpendicular to `axis` that hold faces of the input, in ascending height."""
        ...

    def feature_levels(self, axis: np.ndarray, angle_degrees: float) -> np.ndarray:
        """Heights along `axis` at which the sections can change other than at cap levels (where faces
        that are neither caps nor walls have corners)."""
        ...

    def extent(self, axis: np.ndarray) -> tuple[float, float]:
        """The lowest and highest height of the shape along `axis`."""
        ...

    def slanted_spans(self, axis: np.ndarray, angle_degrees: float) -> np.ndarray:
        """(K, 2) height ranges along `axis` of the faces that are neither caps nor walls to it."""
        ...

    def sections(
        self, frame: np.ndarray, heights: np.ndarray, grid: float, min_area: float, simplify: float = 0.0
    ) -> list[MultiPolygon]:
        """The shape's sections at the heights, each as polygons in the frame's 2D coordinates, their
        outlines simplified within `simplify` (0: as they are)."""
        ...

    def surface_samples(self, count: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """(points, unit normals) spread uniformly over the surface."""
        ...


def canonical(direction: np.ndarray) -> np.ndarray:
    """The unit direction with its largest component positive (a line's direction, sign-free)."""
    direction = np.asarray(direction, dtype=np.float64)
    direction = direction / np.linalg.norm(direction)
    return direction if direction[np.argmax(np.abs(direction))] > 0 else -direction


def axis_alignment(normals: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """|cos| of the angle between each unit normal (M, 3) and the axis."""
    return np.abs(normals @ (np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis)))


def cap_or_wall(normals: np.ndarray, axis: np.ndarray, angle_degrees: float) -> np.ndarray:
    """Whether each unit normal is within the angle of the axis (a cap) or of perpendicular to it (a wall)."""
    alignment = axis_alignment(normals, axis)
    return (alignment >= np.cos(np.radians(angle_degrees))) | (alignment <= np.sin(np.radians(angle_degrees)))


def explained_share(
    normals: np.ndarray, areas: np.ndarray, axis: np.ndarray, angle_degrees: float, others: Sequence[np.ndarray]
) -> float:
    """Share of the area whose normals are cap or wall to the axis and to none of the others."""
    explained = cap_or_wall(normals, axis, angle_degrees)
    for other in others:
        explained &= ~cap_or_wall(normals, other, angle_degrees)
    return float(areas[explained].sum() / areas.sum())


InsideTest = Callable[[np.ndarray], np.ndarray]
"""(M, 3) normalized points -> (M,) bool, True inside the input."""


def winding_inside(mesh: trimesh.Trimesh) -> InsideTest:
    """The inside test of a mesh: generalized winding number >= 0.5 (libigl's exact sum; robust to
    the small gaps and overlaps of real tessellations)."""
    import igl

    vertices = np.ascontiguousarray(mesh.vertices, dtype=np.float64)
    faces = np.ascontiguousarray(mesh.faces, dtype=np.int64)

    def inside(points: np.ndarray) -> np.ndarray:
        queries = np.ascontiguousarray(points, dtype=np.float64)
        return np.asarray(igl.winding_number(vertices, faces, queries)) >= 0.5

    return inside


class MeshSurface:
    """`Surface` of a triangle mesh that is already in normalized coordinates. `inside` decides inside
    and outside (by default the mesh's winding number; for a surface meshed from a scan, the scan's
    own test)."""

    def __init__(self, mesh: trimesh.Trimesh, inside: InsideTest | None = None) -> None:
        mesh = trimesh.Trimesh(np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces), process=True)
        mesh.remove_unreferenced_vertices()
        self.mesh = mesh
        self.bounds = np.asarray(mesh.bounds, dtype=np.float64)
        self._areas = np.asarray(mesh.area_faces, dtype=np.float64)
        self._total_area = float(self._areas.sum())
        with np.errstate(invalid="ignore", divide="ignore"):
            normals = np.asarray(mesh.face_normals, dtype=np.float64)
        self._normals = np.nan_to_num(normals)
        self._vertices = np.asarray(mesh.vertices, dtype=np.float64)
        self._faces = np.asarray(mesh.faces, dtype=np.int64)
        self._inside = inside or winding_inside(mesh)
        self.resolution = 0.0

    @classmethod
    def from_input(
        cls, mesh: trimesh.Trimesh, center: np.ndarray, scale: float, inside: InsideTest | None = None
    ) -> MeshSurface:
        """The surface of a mesh in the input's units, mapped by normalized = (x - center) / scale;
        `inside` (of normalized points) as in the constructor."""
        vertices = (np.asarray(mesh.vertices, dtype=np.float64) - np.asarray(center, dtype=np.float64)) / float(scale)
        return cls(trimesh.Trimesh(vertices, np.asarray(mesh.faces), process=False), inside)

    # ------------------------------------------------------------------------------ inside tests

    def inside(self, points: np.ndarray) -> np.ndarray:
        """Whether each (M, 3) normalized point is inside the input."""
        return np.asarray(self._inside(np.asarray(points, dtype=np.float64)), dtype=bool)

    # ------------------------------------------------------------------------ planar statistics

    def planar_directions(self, cluster_degrees: float) -> list[PlanarDirection]:
        # planar regions: groups of adjacent coplanar faces, and single faces outside any group
        facets = self.mesh.facets
        in_facet = np.zeros(len(self._faces), dtype=bool)
        normals, areas = [], []
        for group in facets:
            in_facet[group] = True
            weights = self._areas[group]
            normals.append(self._normals[group[np.argmax(weights)]])
            areas.append(weights.sum())
        single = np.flatnonzero(~in_facet)
        normals = np.vstack([np.asarray(normals).reshape(-1, 3), self._normals[single]])
        areas = np.concatenate([np.asarray(areas), self._areas[single]])
        keep = (areas > 0) & (np.linalg.norm(normals, axis=1) > 0.5)
        normals, areas = normals[keep], areas[keep]
        order = np.argsort(-areas)
        normals, areas = normals[order], areas[order]
        threshold = np.cos(np.radians(cluster_degrees))
        # Largest region first, each region joins the closest direction (by |cos|, within the cone) of
        # the regions before it that lead one, or else leads a new one. A finely tessellated or noisy
        # surface has nearly as many directions as faces, so the leaders are kept in a grid of cells one
        # cone wide: only those in the cells around the normal and around its opposite can be in reach.
        cell = 2.0 * np.sin(np.radians(cluster_degrees) / 2.0)
        keys = np.floor(normals / cell).astype(np.int64).tolist()
        opposite_keys = np.floor(-normals / cell).astype(np.int64).tolist()
        offsets = [(a, b, c) for a in (-1, 0, 1) for b in (-1, 0, 1) for c in (-1, 0, 1)]
        grid: dict[tuple[int, int, int], list[int]] = {}
        leaders: list[int] = []
        assigned = np.empty(len(normals), dtype=np.int64)
        signs = np.ones(len(normals))
        for index in range(len(normals)):
            normal = normals[index]
            near = sorted(
                {
                    leader
                    for key in (keys[index], opposite_keys[index])
                    for offset in offsets
                    for leader in grid.get((key[0] + offset[0], key[1] + offset[1], key[2] + offset[2]), ())
                }
            )
            if near:
                dots = normals[[leaders[i] for i in near]] @ normal
                best = int(np.argmax(np.abs(dots)))
                if abs(dots[best]) >= threshold:
                    assigned[index], signs[index] = near[best], np.sign(dots[best])
                    continue
            assigned[index] = len(leaders)
            grid.setdefault(tuple(keys[index]), []).append(len(leaders))
            leaders.append(index)
        sums = np.zeros((len(leaders), 3))
        np.add.at(sums, assigned, (signs * areas)[:, None] * normals)
        totals = np.bincount(assigned, weights=areas, minlength=len(leaders))
        found = [
            PlanarDirection(canonical(total_vector), total / self._total_area)
            for total_vector, total in zip(sums, totals, strict=True)
        ]
        return sorted(found, key=lambda d: -d.area)

    def ruling_directions(self, cluster_degrees: float, corner_degrees: float, count: int) -> list[RulingDirection]:
        # A curved face that is straight along some direction (a cylinder, a cone, an extruded arc or
        # fillet) is tessellated by every CAD program into strips whose shared edges are its rulings: an
        # edge between two faces that turn by less than a corner is a line on the surface. Each such
        # edge votes for its direction with its length times the angle its faces turn by, so that a
        # cylinder's vote is its length times the angle it spans however finely it was tessellated.
        # Votes are gathered greedily: the heaviest cell of directions first, then every edge within
        # the cone of its weighted mean.
        mesh = self.mesh
        if not len(mesh.face_adjacency):
            return []
        angles = np.asarray(mesh.face_adjacency_angles, dtype=np.float64)
        smooth = (angles > 1e-6) & (angles < np.radians(corner_degrees))
        edges = mesh.face_adjacency_edges[smooth]
        vectors = self._vertices[edges[:, 1]] - self._vertices[edges[:, 0]]
        lengths = np.linalg.norm(vectors, axis=1)
        keep = lengths > 0
        vectors, weights = vectors[keep] / lengths[keep, None], (lengths * angles[smooth])[keep]
        flip = vectors[np.arange(len(vectors)), np.argmax(np.abs(vectors), axis=1)] < 0
        vectors[flip] *= -1.0
        threshold = np.cos(np.radians(cluster_degrees))
        cell = 2.0 * np.sin(np.radians(cluster_degrees) / 2.0)
        found: list[RulingDirection] = []
        left = np.ones(len(vectors), dtype=bool)
        while left.any() and len(found) < count:
            keys = np.floor(vectors[left] / cell).astype(np.int64)
            _, inverse = np.unique(keys, axis=0, return_inverse=True)
            totals = np.bincount(inverse.ravel(), weights=weights[left])
            peak = np.flatnonzero(left)[inverse.ravel() == int(np.argmax(totals))]
            direction = canonical((weights[peak, None] * vectors[peak]).sum(axis=0))
            members = left & (np.abs(vectors @ direction) >= threshold)
            signs = np.sign(vectors[members] @ direction)
            direction = canonical((weights[members, None] * signs[:, None] * vectors[members]).sum(axis=0))
            found.append(RulingDirection(direction, float(weights[members].sum())))
            left &= ~members
            left[peak] = False
        return sorted(found, key=lambda d: -d.turning)

    def _alignment(self, axis: np.ndarray) -> np.ndarray:
        return axis_alignment(self._normals, axis)

    def explained_area(self, axis: np.ndarray, angle_degrees: float, others: Sequence[np.ndarray] = ()) -> float:
        return explained_share(self._normals, self._areas, axis, angle_degrees, others)

    def cap_levels(self, axis: np.ndarray, angle_degrees: float, tolerance: float) -> list[CapLevel]:
        axis = np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis)
        caps = np.flatnonzero(self._alignment(axis) >= np.cos(np.radians(angle_degrees)))
        if not len(caps):
            return []
        heights = self._vertices[self._faces[caps]].mean(axis=1) @ axis
        weights = self._areas[caps]
        order = np.argsort(heights)
        heights, weights = heights[order], weights[order]
        levels: list[CapLevel] = []
        start = 0
        for position in range(1, len(heights) + 1):
            if position == len(heights) or heights[position] - heights[position - 1] > tolerance:
                chunk = slice(start, position)
                area = float(weights[chunk].sum())
                if area > 0:
                    height = float(np.average(heights[chunk], weights=weights[chunk]))
                    levels.append(CapLevel(height, area / self._total_area))
                start = position
        return levels

    def feature_levels(self, axis: np.ndarray, angle_degrees: float) -> np.ndarray:
        slanted = self._slanted(axis, angle_degrees)
        if not len(slanted):
            return np.zeros(0)
        corners = np.unique(self._faces[slanted].ravel())
        return np.unique(self._vertices[corners] @ (np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis)))

    def extent(self, axis: np.ndarray) -> tuple[float, float]:
        heights = self._vertices @ (np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis))
        return float(heights.min()), float(heights.max())

    def _slanted(self, axis: np.ndarray, angle_degrees: float) -> np.ndarray:
        alignment = self._alignment(axis)
        slanted = (alignment < np.cos(np.radians(angle_degrees))) & (alignment > np.sin(np.radians(angle_degrees)))
        return np.flatnonzero(slanted & (self._areas > 0))

    def slanted_spans(self, axis: np.ndarray, angle_degrees: float) -> np.ndarray:
        faces = self._slanted(axis, angle_degrees)
        heights = self._vertices[self._faces[faces]] @ (np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis))
        return np.stack([heights.min(axis=1), heights.max(axis=1)], axis=1) if len(faces) else np.zeros((0, 2))

    # --------------------------------------------------------------------------------- sections

    def sections(
        self, frame: np.ndarray, heights: np.ndarray, grid: float, min_area: float, simplify: float = 0.0
    ) -> list[MultiPolygon]:
        frame = np.asarray(frame, dtype=np.float64)
        lifted = self._vertices @ frame.T  # (V, 3): sketch u, v and the height along the normal
        found = [self._section(lifted, float(height), grid, min_area) for height in np.atleast_1d(heights)]
        if simplify > 0:
            found = [clean_region(shapely.simplify(f, simplify, preserve_topology=True), grid, min_area) for f in found]
        return found

    def _section(self, lifted: np.ndarray, height: float, grid: float, min_area: float) -> MultiPolygon:
        levels = lifted[:, 2] - height
        # no vertex may lie exactly in the plane: that would make segments end on each other ambiguously
        exact = np.abs(levels) < 1e-12
        if exact.any():
            levels = np.where(exact, 1e-12, levels)
        corner_levels = levels[self._faces]  # (F, 3)
        above = corner_levels > 0
        count = above.sum(axis=1)
        crossing = np.flatnonzero((count == 1) | (count == 2))
        if not len(crossing):
            return MultiPolygon()
        faces = self._faces[crossing]
        side = above[crossing]
        # the lone corner: the one on its own side of the plane
        lone = np.where(count[crossing] == 1, np.argmax(side, axis=1), np.argmin(side, axis=1))
        rows = np.arange(len(faces))
        a = faces[rows, lone]
        b = faces[rows, (lone + 1) % 3]
        c = faces[rows, (lone + 2) % 3]
        points = []
        for other in (b, c):
            weight = (levels[a] / (levels[a] - levels[other]))[:, None]
            points.append(lifted[a, :2] + weight * (lifted[other, :2] - lifted[a, :2]))
        segments = np.stack(points, axis=1)  # (S, 2, 2)
        return rings_to_region(segments, grid, min_area)

    # ---------------------------------------------------------------------------------- samples

    def surface_samples(self, count: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        cumulative = np.cumsum(self._areas) / self._total_area
        face = np.minimum(np.searchsorted(cumulative, rng.random(count), side="right"), len(self._faces) - 1)
        corners = self._vertices[self._faces[face]]
        r1 = np.sqrt(rng.random(count))[:, None]
        r2 = rng.random(count)[:, None]
        points = (
            corners[:, 0] + r1 * (1 - r2) * (corners[:, 1] - corners[:, 0]) + r1 * r2 * (corners[:, 2] - corners[:, 0])
        )
        return points, self._normals[face]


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


def sharpen_corners(coordinates: np.ndarray, span: float) -> np.ndarray:
    """A closed ring with each rounded corner made sharp: a run of edges shorter than `span` between two
    longer ones, turning by more than 45 degrees in all, is replaced by the point where the two longer
    edges' lines meet, when that lies no farther from the run's ends than the run is long."""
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
                abs(turn) > np.radians(45.0)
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


def rings_to_region(segments: np.ndarray, grid: float, min_area: float) -> MultiPolygon:
    """The region that closed chains of 2D segments bound, by the even-odd rule (a section of a closed
    surface). Chains that do not close (a hole in the mesh) are closed when their ends are near."""
    snapped = np.round(segments / grid) * grid
    snapped = snapped[np.any(snapped[:, 0] != snapped[:, 1], axis=1)]
    if not len(snapped):
        return MultiPolygon()
    lines = shapely.line_merge(shapely.multilinestrings(shapely.linestrings(snapped)))
    parts = list(getattr(lines, "geoms", [lines]))
    rings: list[Polygon] = []
    gap = max(1e3 * grid, 1e-4)
    for part in parts:
        coordinates = np.asarray(part.coords)
        if len(coordinates) < 3:
            continue
        if not np.allclose(coordinates[0], coordinates[-1]) and np.linalg.norm(coordinates[0] - coordinates[-1]) > gap:
            continue
        polygon = Polygon(coordinates)
        if not polygon.is_valid:
            polygon = shapely.make_valid(polygon)
            polygon = shapely.union_all([g for g in getattr(polygon, "geoms", [polygon]) if g.geom_type == "Polygon"])
        if polygon.area > min_area * 1e-3:
            rings.extend(g for g in getattr(polygon, "geoms", [polygon]) if g.geom_type == "Polygon")
    if not rings:
        return MultiPolygon()
    # even-odd: a ring inside an odd number of others bounds a hole
    rings.sort(key=lambda p: -p.area)
    tree = shapely.STRtree(rings)
    depth = np.zeros(len(rings), dtype=int)
    probes = [shapely.Point(r.exterior.coords[0]) for r in rings]
    for index, probe in enumerate(probes):
        for other in tree.query(probe, predicate="within"):
            if other != index and rings[other].area > rings[index].area:
                depth[index] += 1
    # the rings at depth k enclose those at depth k + 1: material is (E0 - E1) + (E2 - E3) + ...
    layers = [
        shapely.union_all([r for r, d in zip(rings, depth, strict=True) if d == k]) for k in range(depth.max() + 1)
    ]
    layers.append(Polygon())
    pieces = [overlay("difference", layers[k], layers[k + 1], grid) for k in range(0, len(layers) - 1, 2)]
    return clean_region(overlay("union", pieces, None, grid), grid, min_area)


def overlay(operation: str, first: shapely.Geometry, second: shapely.Geometry | None, grid: float) -> shapely.Geometry:
    """A boolean of polygons ("intersection", "difference" or "union"; `first` a list for a union of
    many) in floating point, or snapped to the grid where floating point fails (GEOS raises)."""
    function = {"intersection": shapely.intersection, "difference": shapely.difference}.get(operation)
    try:
        return shapely.union_all(first) if function is None else function(first, second)
    except shapely.errors.GEOSException:
        if function is None:
            return shapely.union_all(first, grid_size=grid)
        return function(first, second, grid_size=grid)


def clean_region(region: shapely.Geometry, grid: float, min_area: float) -> MultiPolygon:
    """The polygons of a geometry, valid, without pieces or holes below `min_area`."""
    if region is None or region.is_empty:
        return MultiPolygon()
    if not region.is_valid:
        region = shapely.set_precision(shapely.make_valid(region), grid)
    polygons = [g for g in getattr(region, "geoms", [region]) if g.geom_type == "Polygon" and g.area >= min_area]
    kept = []
    for polygon in polygons:
        holes = [h for h in polygon.interiors if Polygon(h).area >= min_area]
        kept.append(Polygon(polygon.exterior, holes))
    return MultiPolygon(kept) if kept else MultiPolygon()


class ScanSurface(MeshSurface):
    """`Surface` of a scan (normalized coordinates): the planar statistics come from its oriented
    points, each standing for its area, because a surface meshed from a scan's inside test turns its
    planes into facets of the meshing grid; the sections and the extent come from that mesh.

    `resolution` is the smallest length the scan resolves (the larger of its point spacing and the
    meshing grid's pitch); the refinement's tolerances grow to it (`RefineConfig.for_resolution`).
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
    ) -> None:
        super().__init__(mesh, inside)
        self.resolution = float(resolution)
        self.config = config or ScanSurfaceConfig()
        self._points = np.asarray(points, dtype=np.float64)
        normals = np.asarray(normals, dtype=np.float64)
        self._point_normals = normals / np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-300)
        self._point_areas = np.asarray(areas, dtype=np.float64)
        self._point_area = float(self._point_areas.sum())

    def ruling_directions(self, cluster_degrees: float, corner_degrees: float, count: int) -> list[RulingDirection]:
        # the edges of a surface meshed from a scan's inside test follow the meshing grid, not the part:
        # they are no rulings (the scan's axes come from its points' planes)
        return []

    def planar_directions(self, cluster_degrees: float) -> list[PlanarDirection]:
        # Mean shift on the sphere of (sign-free) normals: from the densest normal still unassigned, the
        # area-weighted mean of the normals within the cone, until it settles; then its members leave.
        # The density is kept on a fine lattice of directions (a Fibonacci sphere): each normal adds its
        # area to its nearest lattice direction, and a direction's density is the area within its cone.
        normals, areas = self._point_normals, self._point_areas
        cosine = np.cos(np.radians(cluster_degrees))
        lattice = fibonacci_sphere(self.config.direction_lattice)
        both_ways = cKDTree(np.vstack([lattice, -lattice]))
        nearest = both_ways.query(normals)[1] % len(lattice)
        cones = both_ways.query_ball_point(lattice, 2.0 * np.sin(np.radians(cluster_degrees) / 2.0))
        rows = np.concatenate([np.full(len(c), i) for i, c in enumerate(cones)])
        columns = np.concatenate([np.asarray(c, dtype=np.int64) for c in cones]) % len(lattice)
        within = scipy.sparse.csr_matrix((np.ones(len(rows)), (rows, columns)), shape=(len(lattice),) * 2)
        remaining = np.ones(len(normals), dtype=bool)
        found: list[PlanarDirection] = []
        for _ in range(self.config.max_directions):
            held = np.bincount(nearest[remaining], weights=areas[remaining], minlength=len(lattice))
            if not held.any():
                break
            direction = lattice[int(np.argmax(within @ held))]
            for _ in range(self.config.mean_shift_steps):
                dots = normals @ direction
                members = remaining & (np.abs(dots) >= cosine)
                total = (np.sign(dots[members]) * areas[members]) @ normals[members]
                if np.linalg.norm(total) == 0:
                    break
                direction = total / np.linalg.norm(total)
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
            centred = points[group] - points[group].mean(axis=0)
            variances, vectors = np.linalg.eigh(centred.T @ centred / len(group))
            if np.sqrt(max(variances[1], 0.0)) < self.resolution:
                continue
            normal = vectors[:, 0] * np.sign(vectors[:, 0] @ direction)
            weight = float(areas[group].sum())
            total += weight * normal
            held += weight
        if held == 0.0:
            return None
        return PlanarDirection(canonical(total), held / self._point_area)

    def _heights(self, axis: np.ndarray) -> np.ndarray:
        return self._points @ (np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis))

    def explained_area(self, axis: np.ndarray, angle_degrees: float, others: Sequence[np.ndarray] = ()) -> float:
        return explained_share(self._point_normals, self._point_areas, axis, angle_degrees, others)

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

    def sections(
        self, frame: np.ndarray, heights: np.ndarray, grid: float, min_area: float, simplify: float = 0.0
    ) -> list[MultiPolygon]:
        # The meshed surface follows the scan's noise: each outline is smoothed along its length over
        # the scan's resolution (which rounds a corner no more than the meshing did) before it is
        # simplified, so that a straight wall's outline is straight within the noise, not zigzag.
        # Its corners come out rounded over a few resolutions: they are made sharp again where the two
        # walls meeting there, extended, meet nearby.
        found = super().sections(frame, heights, grid, min_area)
        smoothed = [smooth_region(region, self.resolution, grid, min_area) for region in found]
        if simplify > 0:
            smoothed = [
                clean_region(shapely.simplify(region, simplify, preserve_topology=True), grid, min_area)
                for region in smoothed
            ]
        span = self.config.rounded_corner_span * self.resolution
        return [map_rings(region, lambda ring: sharpen_corners(ring, span), grid, min_area) for region in smoothed]

    def surface_samples(self, count: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        chosen = rng.choice(len(self._points), count, p=self._point_areas / self._point_area)
        return self._points[chosen], self._point_normals[chosen]
