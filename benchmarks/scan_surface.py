"""Time and peak memory of meshing a scan's surface (`secad.data.scan_sampling.scan_surface_mesh`).

    python benchmarks/scan_surface.py SCAN.ply [--resolution R]

The scan is cleaned as `secad reconstruct` cleans it, then its surface is meshed on an R^3 grid (by
default the grid `scan_surface_resolution` picks). Printed: the grid, seconds, faces, the mesh's volume,
and the process's peak resident memory before and after meshing (Linux `ru_maxrss`); cleaning peaks
lower than meshing on fine grids, so the difference is the meshing's own peak.
"""

from __future__ import annotations

import argparse
import resource
import time
from pathlib import Path

from secad.data.prepare import PrepareConfig
from secad.data.scan import load_scan, scan_normalization
from secad.data.scan_sampling import scan_surface_mesh, scan_surface_resolution
from secad.data.shape import shape_seed


def peak_gib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("scan", type=Path)
    parser.add_argument("--resolution", type=int, default=0, help="grid per unit (default: the scan's own)")
    args = parser.parse_args()
    scan = load_scan(args.scan, seed=shape_seed(args.scan.stem, PrepareConfig().seed))
    unit = scan.normalized(*scan_normalization(scan))
    resolution = args.resolution or scan_surface_resolution(unit)
    before = peak_gib()
    started = time.perf_counter()
    mesh = scan_surface_mesh(unit, resolution)
    seconds = time.perf_counter() - started
    print(f"{args.scan.name}: grid {resolution}^3 (the scan's own {scan_surface_resolution(unit)}), {seconds:.1f} s, "
          f"{len(mesh.faces)} faces, volume {mesh.volume:.6f}; peak memory {before:.2f} GiB before meshing, "
          f"{peak_gib():.2f} GiB after")


if __name__ == "__main__":
    main()
