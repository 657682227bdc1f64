"""Outlier removal on synthetic scans: the k-th-neighbour radius test of `secad.data.scan` against the
usual statistical rule (mean distance to the k nearest neighbours above the mean + 2 sigma of it, as
Open3D's remove_statistical_outlier with 20 neighbours and std_ratio 2).

    python benchmarks/scan_outliers.py [--shapes 5]

For each shape (every STRIDE-th sorted train mesh) and variant, prints the surface points removed
(of them, those in the sparsest tenth along x, where an uneven scan is thinnest) and the stray points
removed, of how many.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from secad.data.mesh import load_mesh
from secad.data.scan import remove_outliers
from secad.data.scan_config import ScanConfig
from secad.data.synthetic import synthetic_scan

TRAIN = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "f360" / "train"
VARIANTS = {"outliers_1": {"noise": 0.0025, "outliers": 0.01},
            "uneven_density_10": {"noise": 0.0025, "density_ratio": 10.0},
            "uneven_10_outliers_1": {"noise": 0.0025, "density_ratio": 10.0, "outliers": 0.01}}


def statistical(points: np.ndarray, neighbours: int = 20, ratio: float = 2.0) -> np.ndarray:
    distance, _ = cKDTree(points).query(points, k=neighbours + 1)
    mean = distance[:, 1:].mean(axis=1)
    return mean <= mean.mean() + ratio * mean.std()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--shapes", type=int, default=5)
    parser.add_argument("--stride", type=int, default=486)
    parser.add_argument("--points", type=int, default=60_000)
    args = parser.parse_args()
    config = ScanConfig()
    totals: dict[tuple[str, str], np.ndarray] = {}
    for path in sorted(TRAIN.glob("*.ply"))[:: args.stride][: args.shapes]:
        mesh = load_mesh(path)
        for variant, options in VARIANTS.items():
            clean, _ = synthetic_scan(mesh, points=args.points, seed=1, normals=False, **{**options, "outliers": 0.0})
            points, _ = synthetic_scan(mesh, points=args.points, seed=1, normals=False, **options)
            # stray points are the ones farther than 5 noise deviations from every clean surface point
            distance, _ = cKDTree(clean).query(points)
            stray = distance > 5 * options["noise"] * float(np.ptp(mesh.vertices, axis=0).max())
            lower, upper = mesh.bounds[0][0], mesh.bounds[1][0]
            sparse = points[:, 0] > upper - 0.1 * (upper - lower)
            for method, keep in (("radius (secad)", remove_outliers(points, config.outlier_neighbours,
                                                                    config.outlier_distance,
                                                                    config.outlier_local_distance)),
                                 ("statistical 2 sigma", statistical(points))):
                row = np.array([np.sum(~keep & ~stray), np.sum(~keep & ~stray & sparse), np.sum(~stray & sparse),
                                np.sum(~keep & stray), np.sum(stray)])
                totals[(variant, method)] = totals.get((variant, method), 0) + row
    print("| variant | method | surface points removed | of them in the sparsest tenth (of its points) "
          "| stray points removed (of) |")
    print("|---|---|---|---|---|")
    for (variant, method), row in totals.items():
        print(f"| {variant} | {method} | {row[0]} | {row[1]} ({row[2]}) | {row[3]} ({row[4]}) |")


if __name__ == "__main__":
    main()
