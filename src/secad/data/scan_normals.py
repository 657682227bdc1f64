"""A scan's normals and its inside test: local planes of the nearest neighbours, normals oriented
along a minimum spanning tree and turned outwards by the winding number, the area each point stands
for, and the fast winding number of the oriented points (steps 4, 5 and 8 of secad.data.scan).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial import cKDTree

from secad.data.scan_config import ScanConfig
from secad.planes import fit_planes


def local_planes(points: np.ndarray, neighbours: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each point's neighbourhood (N, k) as a plane: its centroid and unoriented unit normal (the least
    principal direction)."""
    centroids, normals, _ = fit_planes(points[neighbours])
    return centroids, normals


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
