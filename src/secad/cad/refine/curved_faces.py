"""The curved faces of a tessellated surface: the axes of the cylindrical ones, and which planar
facets only tessellate a curved face.

A smooth region is a set of triangles joined by edges whose faces turn by less than a corner: one
curved face of the part, with the planar faces it blends into tangentially. Its normals tell its
kind however it was tessellated: those of a cylinder, an arc band, a fillet or a slot (and of the
flat faces tangent to them) lie in the plane perpendicular to one axis; those of a round on a
circular edge or a sphere do not lie in any plane; those of a single planar face are one direction.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse
import trimesh
from scipy.sparse.csgraph import connected_components


@dataclass
class CylindricalRegion:
    """A smooth region whose normals lie in one plane: its faces run straight along the plane's normal."""

    axis: np.ndarray  # (3,) unit vector, its largest component positive
    area: float  # the region's area, as a share of the whole surface
    faces: np.ndarray  # indices of its triangles


def smooth_regions(mesh: trimesh.Trimesh, corner_degrees: float) -> np.ndarray:
    """(F,) label of each triangle's smooth region: triangles joined by edges whose faces turn by less
    than `corner_degrees` share one."""
    count = len(mesh.faces)
    joined = mesh.face_adjacency[np.asarray(mesh.face_adjacency_angles) < np.radians(corner_degrees)]
    graph = scipy.sparse.coo_matrix((np.ones(len(joined)), (joined[:, 0], joined[:, 1])), shape=(count, count))
    return connected_components(graph, directed=False)[1]


def cylindrical_regions(
    mesh: trimesh.Trimesh, normals: np.ndarray, areas: np.ndarray, corner_degrees: float, plane_degrees: float
) -> list[CylindricalRegion]:
    """The smooth regions whose (F, 3) face `normals`, weighted by their `areas`, stray from one plane
    by less than `plane_degrees` (root mean square) and spread within it by more than twice that:
    the axis is then the plane's normal, the least principal direction of the normals. A planar
    face's normals do not spread, and a doubly curved face's leave every plane."""
    labels = smooth_regions(mesh, corner_degrees)
    total = float(areas.sum())
    found: list[CylindricalRegion] = []
    if total <= 0:
        return found
    order = np.argsort(labels, kind="stable")
    starts = np.flatnonzero(np.r_[True, np.diff(labels[order]) != 0])
    bound = np.sin(np.radians(plane_degrees)) ** 2
    for faces in np.split(order, starts[1:]):
        weights = areas[faces]
        held = float(weights.sum())
        if len(faces) < 2 or held <= 0:
            continue
        scatter = (normals[faces] * weights[:, None]).T @ normals[faces] / held
        values, vectors = np.linalg.eigh(scatter)
        if values[0] <= bound and values[1] > 4.0 * bound:
            axis = vectors[:, 0]
            axis = axis if axis[np.argmax(np.abs(axis))] > 0 else -axis
            found.append(CylindricalRegion(axis, held / total, np.sort(faces)))
    return sorted(found, key=lambda region: -region.area)


def curved_facets(mesh: trimesh.Trimesh, bent_degrees: float, corner_degrees: float, chord_ratio: float) -> np.ndarray:
    """Which triangles are facets of a tessellated curved face, (F,) bool: planar regions (groups of
    coplanar triangles, and single triangles) whose boundary runs mostly along bent edges (faces
    turning by more than `bent_degrees` and less than `corner_degrees`) and which are about as wide
    (within `chord_ratio`) across their longest bent edge as the region beyond it: the strips of a
    coarse cylinder and the quads of a coarse round, whose normals are no designer's planes. A flat
    face that a fillet joins is bent along one side only, and a face that fillets ring is far wider
    than their facets."""
    facets = list(mesh.facets)
    face_count = len(mesh.faces)
    curved = np.zeros(face_count, dtype=bool)
    if not len(mesh.face_adjacency):
        return curved
    vertices, triangles = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    areas, normals = np.asarray(mesh.area_faces), np.nan_to_num(np.asarray(mesh.face_normals))
    # regions 0 .. len(facets) - 1 are the coplanar groups, the others single triangles
    region = np.arange(face_count) + len(facets)
    for index, group in enumerate(facets):
        region[group] = index
    count = face_count + len(facets)
    pairs, edges = mesh.face_adjacency, mesh.face_adjacency_edges
    angles = np.asarray(mesh.face_adjacency_angles, dtype=np.float64)
    lengths = np.linalg.norm(vertices[edges[:, 1]] - vertices[edges[:, 0]], axis=1)
    boundary = region[pairs[:, 0]] != region[pairs[:, 1]]
    bent = boundary & (angles > np.radians(bent_degrees)) & (angles < np.radians(corner_degrees))

    def per_region(mask: np.ndarray) -> np.ndarray:
        sides = np.concatenate([region[pairs[mask, 0]], region[pairs[mask, 1]]])
        return np.bincount(sides, weights=np.tile(lengths[mask], 2), minlength=count)

    mostly_bent = np.flatnonzero(per_region(bent) > 0.5 * np.maximum(per_region(boundary), 1e-300))
    if not len(mostly_bent):
        return curved
    # each region's longest bent edge, and the region beyond it
    bent_edges = np.tile(np.flatnonzero(bent), 2)
    owner = np.concatenate([region[pairs[bent, 0]], region[pairs[bent, 1]]])
    beyond = np.concatenate([region[pairs[bent, 1]], region[pairs[bent, 0]]])
    order = np.lexsort((lengths[bent_edges], owner))
    last = np.flatnonzero(np.append(np.diff(owner[order]) != 0, True))
    longest, other = np.full(count, -1), np.full(count, -1)
    longest[owner[order][last]] = bent_edges[order][last]
    other[owner[order][last]] = beyond[order][last]

    def widths(regions: np.ndarray, across_edges: np.ndarray) -> np.ndarray:
        """Each region's extent across the edge in its plane (a single triangle's: its height over it)."""
        found = np.empty(len(regions))
        single = regions >= len(facets)
        found[single] = 2.0 * areas[regions[single] - len(facets)] / np.maximum(lengths[across_edges[single]], 1e-300)
        for position in np.flatnonzero(~single):
            group, (a, b) = facets[regions[position]], vertices[edges[across_edges[position]]]
            across = np.cross(normals[group[0]], (b - a) / max(float(np.linalg.norm(b - a)), 1e-300))
            found[position] = np.ptp((vertices[np.unique(triangles[group])] - a) @ across)
        return found

    edge = longest[mostly_bent]
    own, next_to = widths(mostly_bent, edge), widths(other[mostly_bent], edge)
    for index in mostly_bent[(own <= chord_ratio * next_to) & (next_to <= chord_ratio * own)]:
        if index < len(facets):
            curved[facets[index]] = True
        else:
            curved[index - len(facets)] = True
    return curved
