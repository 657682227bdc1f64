"""Normalization, inside tests, conservative voxels and samples: small functions on arrays."""

from __future__ import annotations

import numpy as np
import trimesh


def normalization(mesh: trimesh.Trimesh) -> tuple[np.ndarray, float]:
    """Centre of the bounding box and its largest extent: normalized = (x - center) / scale."""
    lower, upper = np.asarray(mesh.bounds, dtype=np.float64)
    center = (lower + upper) / 2.0
    scale = float((upper - lower).max())
    return center, scale


def normalized_copy(mesh: trimesh.Trimesh) -> tuple[trimesh.Trimesh, np.ndarray, float]:
    """The mesh moved and scaled into [-0.5, 0.5]^3 (largest extent exactly 1)."""
    center, scale = normalization(mesh)
    vertices = (np.asarray(mesh.vertices, dtype=np.float64) - center) / scale
    return trimesh.Trimesh(vertices, np.asarray(mesh.faces), process=False), center, scale


# Exact winding numbers cost about 1e-9 s per (query, triangle) pair here, while libigl's fast
# (Barnes-Hut) ones degrade badly on CAD tessellations, whose long thin triangles put most queries in
# the near field (a 1,024-face Fusion 360 mesh: 0.6 s exact, 6 s fast, for 100k points). Up to this
# many pairs the exact sum is used; above it the mesh is first split into triangles no longer than
# FAST_WINDING_EDGE, which keeps the fast method fast, and the fast method is used.
EXACT_WINDING_PAIRS = 1_000_000_000
FAST_WINDING_EDGE = 0.05


def winding_numbers(
    mesh: trimesh.Trimesh, points: np.ndarray, exact_pairs: int = EXACT_WINDING_PAIRS
) -> np.ndarray:
    """Generalized winding number of each point (libigl).

    About 1 inside a closed surface and 0 outside; on meshes with small holes it degrades gracefully,
    which is why inside/outside is decided by it rather than by ray parity. Up to `exact_pairs`
    triangle-point pairs it is libigl's exact sum, above that its fast (tree-based) one.
    """
    import igl

    vertices = np.ascontiguousarray(mesh.vertices, dtype=np.float64)
    faces = np.ascontiguousarray(mesh.faces, dtype=np.int64)
    queries = np.ascontiguousarray(points, dtype=np.float64)
    if len(faces) * len(queries) <= exact_pairs:
        return np.asarray(igl.winding_number(vertices, faces, queries))
    vertices, faces = trimesh.remesh.subdivide_to_size(vertices, faces, FAST_WINDING_EDGE)
    return np.asarray(igl.fast_winding_number(
        np.ascontiguousarray(vertices, dtype=np.float64), np.ascontiguousarray(faces, dtype=np.int64), queries
    ))


def inside(mesh: trimesh.Trimesh, points: np.ndarray) -> np.ndarray:
    """Boolean inside test: winding number >= 0.5."""
    return winding_numbers(mesh, points) >= 0.5


def voxel_centers(resolution: int) -> np.ndarray:
    """(R^3, 3) centres (i + 0.5) / R - 0.5 in C order, so reshape(R, R, R) is indexed [x, y, z]."""
    axis = (np.arange(resolution) + 0.5) / resolution - 0.5
    grid = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), axis=-1)
    return grid.reshape(-1, 3)


def _triangles_overlap_boxes(triangles: np.ndarray, centers: np.ndarray, half: float) -> np.ndarray:
    """Separating-axis test of triangle i against the cube (centers[i], half) for each row i.

    triangles (M, 3, 3), centers (M, 3). The 13 candidate axes are the 3 box normals, the triangle
    normal and the 9 cross products of triangle edges with box normals; the cheap tests run first
    and the nine cross-product axes only on what is left.
    """
    v = triangles - centers[:, None, :]
    overlap = (v.min(axis=1) <= half).all(axis=1) & (v.max(axis=1) >= -half).all(axis=1)
    normal = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
    distance = np.einsum("ij,ij->i", normal, v[:, 0])
    overlap &= np.abs(distance) <= half * np.abs(normal).sum(axis=1) + 1e-12
    rest = np.flatnonzero(overlap)
    if not len(rest):
        return overlap
    w = v[rest]
    edges = np.stack([w[:, 1] - w[:, 0], w[:, 2] - w[:, 1], w[:, 0] - w[:, 2]], axis=1)
    axes = np.cross(edges[:, :, None, :], np.eye(3)[None, None, :, :])  # (K, 3 edges, 3 units, 3)
    projections = np.einsum("keua,kva->keuv", axes, w)  # each vertex projected on each axis
    radius = half * np.abs(axes).sum(axis=-1)
    separated = (projections.min(axis=-1) > radius + 1e-12) | (projections.max(axis=-1) < -radius - 1e-12)
    overlap[rest] = ~separated.reshape(len(rest), -1).any(axis=1)
    return overlap


def _split_triangles(triangles: np.ndarray) -> np.ndarray:
    """Each triangle (M, 3, 3) into two by the midpoint of its longest edge.

    Bisecting only the longest edge keeps a long sliver at about (length / voxel) children rather
    than the square of it that splitting all three edges gives.
    """
    lengths = np.linalg.norm(triangles - np.roll(triangles, -1, axis=1), axis=2)  # edge i: vertex i -> i+1
    first = lengths.argmax(axis=1)
    rows = np.arange(len(triangles))
    a = triangles[rows, first]
    b = triangles[rows, (first + 1) % 3]
    c = triangles[rows, (first + 2) % 3]
    middle = (a + b) / 2
    return np.concatenate([np.stack([a, middle, c], axis=1), np.stack([middle, b, c], axis=1)])


_MAX_SPAN = 4  # triangles whose bounding box spans more voxels per axis are split first


def surface_voxels(mesh: trimesh.Trimesh, resolution: int) -> np.ndarray:
    """Boolean (R, R, R) grid of the voxels over [-0.5, 0.5]^3 that the surface passes through.

    Each voxel of a triangle's bounding box is a candidate, kept by an exact triangle-box overlap
    test. Triangles whose bounding box spans more than a few voxels are split by their midpoints
    first, so that long slivers do not test whole slabs of the grid.
    """
    pitch = 1.0 / resolution
    grid = np.zeros((resolution,) * 3, dtype=bool)
    pending = np.asarray(mesh.vertices, dtype=np.float64)[np.asarray(mesh.faces)]
    while len(pending):
        lower = np.clip(np.floor((pending.min(axis=1) + 0.5) / pitch).astype(np.int64), 0, resolution - 1)
        upper = np.clip(np.floor((pending.max(axis=1) + 0.5) / pitch).astype(np.int64), 0, resolution - 1)
        span = upper - lower + 1
        small = (span <= _MAX_SPAN).all(axis=1)
        triangles, lower, span = pending[small], lower[small], span[small]
        # Enumerate exactly the voxels of each bounding box: candidate k of triangle t.
        counts = span.prod(axis=1)
        owner = np.repeat(np.arange(len(triangles)), counts)
        local = np.arange(int(counts.sum())) - np.repeat(np.cumsum(counts) - counts, counts)
        sx, sy = span[owner, 0], span[owner, 1]
        offset = np.stack([local % sx, (local // sx) % sy, local // (sx * sy)], axis=1)
        candidates = lower[owner] + offset
        centers = (candidates + 0.5) * pitch - 0.5
        hit = _triangles_overlap_boxes(triangles[owner], centers, pitch / 2.0)
        kept = candidates[hit]
        grid[kept[:, 0], kept[:, 1], kept[:, 2]] = True
        pending = _split_triangles(pending[~small])
    return grid


_PROBES_PER_REGION = 5


def interior_voxels(mesh: trimesh.Trimesh, surface: np.ndarray) -> np.ndarray:
    """Boolean grid of voxels whose centre is inside, given the voxels the surface crosses.

    Face-adjacent voxels that the surface does not touch lie on the same side of it, so each
    connected region of untouched voxels is inside or outside as a whole: the winding number is
    evaluated at a few voxel centres per region instead of at every one of the R^3 centres.
    """
    from scipy import ndimage

    resolution = surface.shape[0]
    labels, count = ndimage.label(~surface)
    if count == 0:
        return np.zeros_like(surface)
    flat = labels.ravel()
    order = np.argsort(flat, kind="stable")
    starts = np.searchsorted(flat[order], np.arange(1, count + 1))
    ends = np.append(starts[1:], len(flat))
    probes, owners = [], []
    for region, (start, end) in enumerate(zip(starts, ends, strict=True)):
        members = order[start:end]
        picks = members[np.linspace(0, len(members) - 1, min(_PROBES_PER_REGION, len(members))).astype(int)]
        probes.append(picks)
        owners.append(np.full(len(picks), region))
    probe_index = np.concatenate(probes)
    owner = np.concatenate(owners)
    centers = voxel_centers(resolution)[probe_index]
    mean_winding = np.bincount(owner, weights=winding_numbers(mesh, centers), minlength=count)
    mean_winding /= np.bincount(owner, minlength=count)
    region_inside = np.concatenate([[False], mean_winding >= 0.5])
    return region_inside[labels]


def conservative_voxels(mesh: trimesh.Trimesh, resolution: int) -> np.ndarray:
    """uint8 (R, R, R): voxel centre inside (winding number) or the surface crosses the voxel."""
    surface = surface_voxels(mesh, resolution)
    return (surface | interior_voxels(mesh, surface)).astype(np.uint8)


def occupancy_samples(
    mesh: trimesh.Trimesh, count: int, noise: float, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """`count` points, about half near the surface (surface + Gaussian noise), half uniform in the cube.

    Labels are 1 inside (winding number >= 0.5) and 0 outside. Near-surface points that the noise
    pushed out of the cube are clipped back onto it.
    """
    near_count = count // 2
    surface, _ = trimesh.sample.sample_surface(mesh, near_count, seed=rng)
    near = surface + rng.normal(scale=noise, size=surface.shape)
    uniform = rng.uniform(-0.5, 0.5, size=(count - near_count, 3))
    points = np.clip(np.concatenate([near, uniform]), -0.5, 0.5)
    labels = inside(mesh, points).astype(np.uint8)
    return points.astype(np.float32), labels


def surface_samples(mesh: trimesh.Trimesh, count: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Area-uniform surface points with their face normals, reproducible for a given seed."""
    points, face_index = trimesh.sample.sample_surface(mesh, count, seed=np.random.default_rng(seed))
    normals = np.asarray(mesh.face_normals)[face_index]
    return points.astype(np.float32), normals.astype(np.float32)
