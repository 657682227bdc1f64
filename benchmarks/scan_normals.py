"""How exact a scan's denoised points and estimated normals are, by the size of the neighbourhood.

    python benchmarks/scan_normals.py MESH... [--variant noise_0.25_no_normals] [--neighbours 24,48,96,192]

Each mesh is scanned as `secad bench scan` scans it (`secad.data.synthetic.synthetic_scan`, 100,000
points, the variant's noise), cleaned as preparation cleans it (thinned to `ScanConfig.max_points`,
stray points removed), and for each neighbourhood size k its points are moved onto the planes of
their k nearest neighbours and given the normals of their k nearest projected points, as
`secad.data.scan.clean_scan` does. One line per mesh and k: the points' median distance from their
planes in point spacings, and how much it grew from the k before (what the preparation doubles its
neighbourhood on: `ScanConfig.plane_noise_growth`), then against the mesh: the median and 90th
percentile of the normals' angle to the nearest face's (degrees, sign-free) and the projected
points' median distance from the surface (point spacings). Last, the k the preparation takes.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import igl
import numpy as np
from scipy.spatial import cKDTree

from secad.data.mesh import load_mesh
from secad.data.scan import clean_scan, remove_outliers
from secad.data.scan_config import ScanConfig
from secad.data.scan_normals import estimate_normals, point_areas, project_to_planes
from secad.data.shape import shape_seed
from secad.data.synthetic import SCAN_VARIANTS, synthetic_scan


def measure(path: Path, variant: str, sizes: list[int], config: ScanConfig) -> None:
    from secad.data.pointcloud import PointCloud

    mesh = load_mesh(path)
    points, normals = synthetic_scan(mesh, points=100_000, seed=shape_seed(path.stem, 0), **SCAN_VARIANTS[variant])
    measured = np.unique(points, axis=0)
    if len(measured) > config.max_points:
        chosen = np.random.default_rng(0).choice(len(measured), config.max_points, replace=False)
        measured = measured[np.sort(chosen)]
    measured = measured[remove_outliers(measured, config.outlier_neighbours, config.outlier_distance,
                                        config.outlier_local_distance)]
    spacing = math.sqrt(float(np.median(point_areas(measured, config.area_neighbours))))
    vertices, faces = np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int64)
    tree = cKDTree(measured)
    before = None
    for k in sizes:
        _, neighbours = tree.query(measured, k=k + 1)
        projected = project_to_planes(measured, neighbours)
        residual = float(np.median(np.linalg.norm(projected - measured, axis=1))) / spacing
        _, around = cKDTree(projected).query(projected, k=k + 1)
        estimated = estimate_normals(projected, around)
        squared, triangle, _ = igl.point_mesh_squared_distance(projected, vertices, faces)
        cosine = np.abs(np.einsum("ij,ij->i", estimated, mesh.face_normals[triangle]))
        error = np.degrees(np.arccos(np.clip(cosine, 0.0, 1.0)))
        growth = "" if before is None else f"{residual / before:.2f}"
        print(f"| {path.stem} | {k} | {residual:.3f} | {growth} | {np.median(error):.1f} | "
              f"{np.quantile(error, 0.9):.0f} | {np.median(np.sqrt(squared)) / spacing:.2f} |")
        before = residual
    report = clean_scan(PointCloud(points, None if not SCAN_VARIANTS[variant]["normals"] else normals, path.name),
                        path, config, seed=shape_seed(path.stem, 0)).report
    print(f"| {path.stem} | taken: {report['denoised']} | | | | | |")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("meshes", nargs="+", type=Path)
    parser.add_argument("--variant", default="noise_0.25_no_normals", choices=sorted(SCAN_VARIANTS))
    parser.add_argument("--neighbours", default="24,48,96,192")
    args = parser.parse_args(argv)
    sizes = [int(k) for k in args.neighbours.split(",")]
    print("| mesh | k | distance from planes | growth | normal error median | p90 | distance from surface |")
    print("|---|---|---|---|---|---|---|")
    for path in args.meshes:
        measure(path, args.variant, sizes, ScanConfig())
    return 0


if __name__ == "__main__":
    sys.exit(main())
