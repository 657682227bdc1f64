"""The input surface as the refinement sees it: sections, inside tests and planar statistics.

`Surface` is what the refinement needs of the input; `MeshSurface` implements it for a closed (or
nearly closed) triangle mesh in normalized coordinates, and `scan_surface.ScanSurface` for a scan (its
oriented points, and a mesh of its inside test for the sections). Nothing outside these modules knows
which the input is, except through `resolution`, the smallest length it resolves.

A frame is a (3, 3) array whose rows are the sketch x axis, the sketch y axis and the normal (a
proper rotation); a section at height t is the set {x : frame[2] . x = t}, described in the 2D
coordinates (frame[0] . x, frame[1] . x).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np
import shapely
import trimesh
from shapely.geometry import MultiPolygon

from secad.cad.refine.config import RefineConfig
from secad.cad.refine.curved_faces import curved_facets, cylindrical_regions
from secad.cad.refine.fitting import OrientedPoints
from secad.cad.refine.regions import clean_region, rings_to_region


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
    area: float  # share of the surface in smooth regions whose normals all lie perpendicular to it


@dataclass
class CapLevel:
    """A plane perpendicular to an axis that holds faces of the input."""

    height: float  # along the axis
    area: float  # area of the input's faces in that plane, as a share of the whole surface


@dataclass(frozen=True)
class Tessellation:
    """How finely the input's curved faces were tessellated (`Surface.tessellation`)."""

    sagitta: float  # how far a chord of a tessellated arc lies from the arc (normalized units)
    turn_degrees: float  # the angle between consecutive chords


class Surface(Protocol):
    """What the refinement asks of the input shape (normalized coordinates)."""

    bounds: np.ndarray  # (2, 3) lower and upper corner
    resolution: float  # the smallest length the input resolves: 0 for an exact mesh

    def inside(self, points: np.ndarray) -> np.ndarray:
        """Boolean (M,): which of the (M, 3) points lie inside the shape."""
        ...

    def planar_directions(
        self, cluster_degrees: float, bent_degrees: float, corner_degrees: float, chord_ratio: float
    ) -> list[PlanarDirection]:
        """Directions of the planar faces, largest area first, without the facets of tessellated
        curved faces (`curved_faces.curved_facets` with the other arguments)."""
        ...

    def tessellation(self, config: RefineConfig) -> Tessellation:
        """How coarsely the input's curved faces were tessellated, measured on its bent edges (those whose
        faces meet at more than `config.bent_edge_degrees` and less than `config.corner_degrees`): the
        `config.tessellation_quantile` of their chords' sagitta and of their turn. Zero for an input with
        fewer than `config.tessellation_min_edges` bent edges, or one that is not a tessellation (a scan)."""
        ...

    def ruling_directions(
        self, cluster_degrees: float, corner_degrees: float, count: int, bent_degrees: float, chord_ratio: float
    ) -> list[RulingDirection]:
        """Up to `count` directions of the straight lines that run along curved faces, most turning
        first (faces that meet at `corner_degrees` or more are not one curved face). An edge that
        goes on at both ends into an edge of about its length (within `chord_ratio`) turning by
        more than `bent_degrees` and less than a corner is a chord of a curve, no straight line.
        Then the cylindrical regions (`curved_faces.cylindrical_regions`, their normals within
        `cluster_degrees` of a plane): each adds its area to the first of those within
        `cluster_degrees` of its axis, which then takes their area-weighted axis, or is a ruling of
        its own."""
        ...

    def cap_degrees(self, angle_degrees: float) -> float:
        """The cone (degrees) round an axis within which `explained_area` counts a normal as a cap, where
        walls are counted within `angle_degrees` of square to it: wider where the input's normals tilt
        by more (a noisy scan's), since a cone holds fewer of a face's tilted normals than a band as
        wide round a great circle does. Axes closer than it share their caps."""
        ...

    def explained_area(self, axis: np.ndarray, angle_degrees: float, others: Sequence[np.ndarray] = ()) -> float:
        """Share of the surface area that is perpendicular (a cap, within `cap_degrees(angle_degrees)`)
        or parallel (a wall, within `angle_degrees`) to `axis` and to none of the `others`."""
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

    def sections(self, frame: np.ndarray, heights: np.ndarray, config: RefineConfig) -> list[MultiPolygon]:
        """The shape's sections at the heights, each as polygons in the frame's 2D coordinates, snapped to
        `config.coordinate_grid`, without pieces below `config.min_region_area`, their outlines
        simplified within `config.section_simplify` (0: as they are)."""
        ...

    def surface_samples(self, count: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """(points, unit normals) spread uniformly over the surface."""
        ...

    def distances(self, points: np.ndarray) -> np.ndarray:
        """How far each of the (M, 3) points lies from the surface, (M,)."""
        ...

    def oriented_points(self) -> OrientedPoints | None:
        """The input's own points and unit outward normals where its sections only approximate it (a
        scan: they come from a mesh of its inside test), for refitting the curves drawn on them; None
        where the sections lie on the input's faces (a mesh)."""
        ...


def canonical(direction: np.ndarray) -> np.ndarray:
    """The unit direction with its largest component positive (a line's direction, sign-free)."""
    direction = np.asarray(direction, dtype=np.float64)
    direction = direction / np.linalg.norm(direction)
    return direction if direction[np.argmax(np.abs(direction))] > 0 else -direction


def axis_alignment(normals: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """|cos| of the angle between each unit normal (M, 3) and the axis."""
    return np.abs(normals @ (np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis)))


def cap_or_wall(
    normals: np.ndarray, axis: np.ndarray, angle_degrees: float, cap_degrees: float | None = None
) -> np.ndarray:
    """Whether each unit normal is within `cap_degrees` (by default the angle) of the axis (a cap) or
    within the angle of perpendicular to it (a wall)."""
    alignment = axis_alignment(normals, axis)
    cap = angle_degrees if cap_degrees is None else cap_degrees
    return (alignment >= np.cos(np.radians(cap))) | (alignment <= np.sin(np.radians(angle_degrees)))


def explained_share(
    normals: np.ndarray,
    areas: np.ndarray,
    axis: np.ndarray,
    angle_degrees: float,
    others: Sequence[np.ndarray],
    cap_degrees: float | None = None,
) -> float:
    """Share of the area whose normals are cap or wall to the axis and to none of the others."""
    explained = cap_or_wall(normals, axis, angle_degrees, cap_degrees)
    for other in others:
        explained &= ~cap_or_wall(normals, other, angle_degrees, cap_degrees)
    return float(areas[explained].sum() / areas.sum())


InsideTest = Callable[[np.ndarray], np.ndarray]
"""(M, 3) normalized points -> (M,) bool, True inside the input."""


def chords_of_curves(
    edges: np.ndarray, vectors: np.ndarray, lengths: np.ndarray, bent_degrees: float, corner_degrees: float,
    chord_ratio: float,
) -> np.ndarray:
    """Which of the (E, 2) edges (vectors from their first vertex to their second, and lengths) go on
    at both ends into another of them that turns from it by more than `bent_degrees` and less than
    `corner_degrees` and whose length is within `chord_ratio` of its own: the chords of a tessellated
    curve. (E,) bool."""
    count = len(edges)
    if not count:
        return np.zeros(0, dtype=bool)
    units = vectors / np.maximum(lengths, 1e-300)[:, None]
    # each edge at each of its vertices, pointing away from the vertex
    vertex = np.concatenate([edges[:, 0], edges[:, 1]])
    edge = np.tile(np.arange(count), 2)
    away = np.concatenate([units, -units])
    order = np.argsort(vertex, kind="stable")
    vertex, edge, away = vertex[order], edge[order], away[order]
    starts = np.flatnonzero(np.r_[True, vertex[1:] != vertex[:-1]])
    sizes = np.diff(np.r_[starts, len(vertex)])
    # every ordered pair of edges at one vertex
    block = np.repeat(sizes, sizes)
    first = np.repeat(np.arange(len(vertex)), block)
    offsets = np.arange(len(first)) - np.repeat(np.cumsum(block) - block, block)
    second = np.repeat(starts, sizes * sizes) + offsets % np.repeat(block, block)
    distinct = edge[first] != edge[second]
    first, second = first[distinct], second[distinct]
    # going on through the vertex: the other edge leaves it nearly opposite to the way this one does
    turn = np.degrees(np.arccos(np.clip(-np.einsum("ij,ij->i", away[first], away[second]), -1.0, 1.0)))
    ratio = lengths[edge[first]] / lengths[edge[second]]
    goes_on = (turn > bent_degrees) & (turn < corner_degrees) & (ratio <= chord_ratio) & (ratio >= 1 / chord_ratio)
    ends = np.zeros(len(vertex), dtype=bool)
    ends[first[goes_on]] = True
    return np.bincount(edge[ends], minlength=count) == 2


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

    def planar_directions(
        self, cluster_degrees: float, bent_degrees: float, corner_degrees: float, chord_ratio: float
    ) -> list[PlanarDirection]:
        # planar regions: groups of adjacent coplanar faces, and single faces outside any group; a
        # facet of a tessellated cylinder or round faces a direction no designer drew a plane in
        facets = self.mesh.facets
        in_facet = curved_facets(self.mesh, bent_degrees, corner_degrees, chord_ratio)
        normals, areas = [], []
        for group in facets:
            if in_facet[group[0]]:
                continue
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

    def tessellation(self, config: RefineConfig) -> Tessellation:
        # Consecutive chords of an arc of radius r, each spanning an angle t, meet at a bent edge whose
        # faces turn by t; each chord c = 2 r sin(t / 2) lies s = r (1 - cos(t / 2)) = c tan(t / 4) / 2
        # from the arc at most. A face's chord across a bent edge is its height over that edge (a strip
        # of a cylinder is a run of triangles, each spanning one chord between two rulings); the
        # narrower face of the two is taken, so that a flat face that a fillet joins at a shallow angle
        # does not count its own width.
        mesh = self.mesh
        if not len(mesh.face_adjacency):
            return Tessellation(0.0, 0.0)
        angles = np.asarray(mesh.face_adjacency_angles, dtype=np.float64)
        bent = (angles > np.radians(config.bent_edge_degrees)) & (angles < np.radians(config.corner_degrees))
        if np.count_nonzero(bent) < config.tessellation_min_edges:
            return Tessellation(0.0, 0.0)
        edges = mesh.face_adjacency_edges[bent]
        lengths = np.linalg.norm(self._vertices[edges[:, 1]] - self._vertices[edges[:, 0]], axis=1)
        heights = 2.0 * self._areas[mesh.face_adjacency[bent]].min(axis=1) / np.maximum(lengths, 1e-300)
        sagitta = heights * np.tan(angles[bent] / 4.0) / 2.0
        quantile = config.tessellation_quantile
        return Tessellation(
            float(np.quantile(sagitta, quantile)), float(np.degrees(np.quantile(angles[bent], quantile)))
        )

    def ruling_directions(
        self, cluster_degrees: float, corner_degrees: float, count: int, bent_degrees: float, chord_ratio: float
    ) -> list[RulingDirection]:
        # A curved face that is straight along some direction (a cylinder, a cone, an extruded arc or
        # fillet) is tessellated by every CAD program into strips whose shared edges are its rulings: an
        # edge between two faces that turn by less than a corner is a line on the surface. Each such
        # edge votes for its direction with its length times the angle its faces turn by, so that a
        # cylinder's vote is its length times the angle it spans however finely it was tessellated.
        # Votes are gathered greedily: the heaviest cell of directions first, then every edge within
        # the cone of its weighted mean. A doubly curved face (a round on a circular edge, a sphere)
        # has no rulings, yet its tessellation has smooth edges too: chords of its curves, each going
        # on into the next chord, which turns a little and is about as long; those do not vote.
        mesh = self.mesh
        if not len(mesh.face_adjacency):
            return []
        angles = np.asarray(mesh.face_adjacency_angles, dtype=np.float64)
        smooth = (angles > 1e-6) & (angles < np.radians(corner_degrees))
        edges = mesh.face_adjacency_edges[smooth]
        vectors = self._vertices[edges[:, 1]] - self._vertices[edges[:, 0]]
        lengths = np.linalg.norm(vectors, axis=1)
        keep = (lengths > 0) & ~chords_of_curves(edges, vectors, lengths, bent_degrees, corner_degrees, chord_ratio)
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
            found.append(RulingDirection(direction, float(weights[members].sum()), 0.0))
            left &= ~members
            left[peak] = False
        found.sort(key=lambda d: -d.turning)
        # A smooth region whose normals all lie in one plane runs straight along its normal, however
        # few or short its rulings: a shallow arc band of large radius turns little, yet holds much of
        # the surface. Its normals fix that direction better than its edges do (some of which are
        # chords), so a ruling that such regions join takes their area-weighted axis.
        region_of = np.full(len(self._faces), -1)
        regions = cylindrical_regions(mesh, self._normals, self._areas, corner_degrees, cluster_degrees)
        for index, region in enumerate(regions):
            region_of[region.faces] = index
        owners = region_of[mesh.face_adjacency[smooth][:, 0]]
        owned = owners >= 0
        turning = np.bincount(owners[owned], weights=(lengths * angles[smooth])[owned], minlength=len(regions))
        sums = [np.zeros(3) for _ in found]
        for index, region in enumerate(regions):
            near = [i for i, ruling in enumerate(found) if abs(float(ruling.direction @ region.axis)) >= threshold]
            if not near:
                found.append(RulingDirection(region.axis, float(turning[index]), 0.0))
                sums.append(np.zeros(3))
                near = [len(found) - 1]
            ruling = found[near[0]]
            ruling.area += region.area
            sums[near[0]] += region.area * np.sign(float(ruling.direction @ region.axis)) * region.axis
        for ruling, total in zip(found, sums, strict=True):
            if ruling.area > 0:
                ruling.direction = canonical(total)
        return found

    def _alignment(self, axis: np.ndarray) -> np.ndarray:
        return axis_alignment(self._normals, axis)

    def cap_degrees(self, angle_degrees: float) -> float:
        return angle_degrees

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

    def sections(self, frame: np.ndarray, heights: np.ndarray, config: RefineConfig) -> list[MultiPolygon]:
        found = self.raw_sections(frame, heights, config)
        if config.section_simplify > 0:
            grid, min_area, simplify = config.coordinate_grid, config.min_region_area, config.section_simplify
            found = [clean_region(shapely.simplify(f, simplify, preserve_topology=True), grid, min_area) for f in found]
        return found

    def raw_sections(self, frame: np.ndarray, heights: np.ndarray, config: RefineConfig) -> list[MultiPolygon]:
        """The sections as the mesh's facets cut them, before any simplification."""
        frame = np.asarray(frame, dtype=np.float64)
        lifted = self._vertices @ frame.T  # (V, 3): sketch u, v and the height along the normal
        return [self._section(lifted, float(height), config) for height in np.atleast_1d(heights)]

    def _section(self, lifted: np.ndarray, height: float, config: RefineConfig) -> MultiPolygon:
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
        return rings_to_region(
            segments,
            config.coordinate_grid,
            config.min_region_area,
            config.section_closing_gap,
            config.section_speck_share,
        )

    # ---------------------------------------------------------------------------------- samples

    def distances(self, points: np.ndarray) -> np.ndarray:
        import igl

        squared = igl.point_mesh_squared_distance(
            np.ascontiguousarray(points, dtype=np.float64), self._vertices, np.ascontiguousarray(self._faces))[0]
        return np.sqrt(np.asarray(squared, dtype=np.float64))

    def oriented_points(self) -> OrientedPoints | None:
        return None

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
