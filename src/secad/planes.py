"""Least-squares planes through groups of points: one fit for the scan's normals, its thin walls and
the refinement's cap planes, so that a scan's planes are read the same way in every stage."""

from __future__ import annotations

import numpy as np


def fit_planes(groups: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The planes of point groups (G, k, 3): their centroids (G, 3), unit normals (G, 3; the least
    principal direction of each group's scatter, its sign arbitrary) and the scatter's eigenvalues
    (G, 3), ascending: the sums of squared distances from the centroid along the three principal
    directions (divided by k, the variances)."""
    groups = np.asarray(groups, dtype=np.float64)
    centroids = groups.mean(axis=1)
    centred = groups - centroids[:, None, :]
    scatter = np.matmul(centred.transpose(0, 2, 1), centred)  # batched: far faster than the same einsum
    eigenvalues, vectors = np.linalg.eigh(scatter)
    return centroids, vectors[:, :, 0], eigenvalues


def fit_plane(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The plane of one group of points (k, 3): centroid, unit normal, the scatter's eigenvalues
    (`fit_planes`)."""
    centroids, normals, eigenvalues = fit_planes(np.asarray(points, dtype=np.float64)[None])
    return centroids[0], normals[0], eigenvalues[0]
