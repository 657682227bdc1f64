"""How well point-cloud preparation recovers a mesh's inside, per synthetic-scan variant.

    python benchmarks/scan_inside.py [--shapes 15] [--points 100000] [--poisson] [--names A,B,...] > table.md

For each of SHAPES train meshes (every STRIDE-th of the sorted train split, so not the benchmark's val
shapes; or the train meshes named by --names) and each variant of `secad.data.synthetic.SCAN_VARIANTS`,
a synthetic scan is written as PLY and prepared as `secad.data.scan.prepare_point_cloud` (what `secad
prepare` runs) prepares it. Compared with the mesh's own preparation (generalized winding number of the mesh):

- occupancy IoU: the cloud's occupancy labels against the mesh's winding number at the same points
  (mapped through both normalizations into the mesh's frame);
- inside IoU: the cloud's inside test against the mesh's at 100,000 points uniform in the mesh's box;
- voxel IoU: the cloud's 64^3 conservative voxels against the mesh's, grid against grid;
- time: seconds of `prepare_shape` for the cloud (the mesh's for reference on the first line).

With --poisson (needs Open3D importable), the inside test of a screened-Poisson surface of the same
cleaned, oriented points (Open3D, depth 8, untrimmed, inside by its winding number) is measured too,
on the same uniform points, for the first --poisson-shapes shapes.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import trimesh

from secad.data import geometry
from secad.data.mesh import load_mesh
from secad.data.pointcloud import write_ply
from secad.data.prepare import PrepareConfig, prepare_mesh
from secad.data.scan import load_scan, scan_normalization
from secad.data.scan_sampling import scan_occupancy_samples, scan_surface_samples, scan_voxels
from secad.data.shape import shape_seed
from secad.data.synthetic import SCAN_VARIANTS, synthetic_scan

TRAIN = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "f360" / "train"


def iou(a: np.ndarray, b: np.ndarray) -> float:
    union = np.count_nonzero(a | b)
    return 1.0 if union == 0 else float(np.count_nonzero(a & b) / union)


def poisson_inside(scan, queries: np.ndarray) -> np.ndarray:  # noqa: ANN001
    import open3d as o3d

    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(scan.points))
    cloud.normals = o3d.utility.Vector3dVector(scan.normals)
    mesh, _ = o3d.geometry.TriangleMesh.create_from_point_cloud_poisson(cloud, depth=8)
    surface = trimesh.Trimesh(np.asarray(mesh.vertices), np.asarray(mesh.triangles), process=True)
    return geometry.inside(surface, queries)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--shapes", type=int, default=15)
    parser.add_argument("--stride", type=int, default=486)
    parser.add_argument("--points", type=int, default=100_000)
    parser.add_argument("--variants", nargs="*", default=list(SCAN_VARIANTS))
    parser.add_argument("--poisson", action="store_true")
    parser.add_argument("--poisson-shapes", type=int, default=4, help="the first N shapes get the Poisson test")
    parser.add_argument("--train", type=Path, default=TRAIN)
    parser.add_argument("--names", default="", help="comma-separated train shapes instead of every STRIDE-th")
    args = parser.parse_args()
    if args.names:
        files = [args.train / f"{name}.ply" for name in args.names.split(",")]
    else:
        files = sorted(args.train.glob("*.ply"))[:: args.stride][: args.shapes]
    config = PrepareConfig()
    rows: dict[str, list[tuple[float, ...]]] = {name: [] for name in args.variants}
    mesh_seconds = []
    rng = np.random.default_rng(0)
    with tempfile.TemporaryDirectory() as folder:
        for path in files:
            mesh = load_mesh(path)
            started = time.perf_counter()
            reference = prepare_mesh(mesh, path.stem, config)
            mesh_seconds.append(time.perf_counter() - started)
            normalized, center, scale = geometry.normalized_copy(mesh)
            queries = rng.uniform(-0.5, 0.5, size=(100_000, 3))
            truth = geometry.inside(normalized, queries)
            for variant in args.variants:
                points, normals = synthetic_scan(mesh, points=args.points, seed=1, **SCAN_VARIANTS[variant])
                cloud = Path(folder) / f"{path.stem}.ply"
                write_ply(cloud, points, normals)
                started = time.perf_counter()
                try:
                    # what prepare_point_cloud does, keeping the cleaned scan for the inside test below
                    scan = load_scan(cloud, seed=shape_seed(path.stem, config.seed))
                    cloud_center, cloud_scale = scan_normalization(scan)
                    unit = scan.normalized(cloud_center, cloud_scale)
                    rng_shape = np.random.default_rng(shape_seed(path.stem, config.seed))
                    voxels = scan_voxels(unit, config.resolution)
                    samples, occupancy = scan_occupancy_samples(unit, config.points, config.surface_noise, rng_shape)
                    scan_surface_samples(unit, config.surface_points, rng_shape)
                except Exception as error:  # a failed variant is a result too
                    print(f"{path.stem} {variant}: {error}", file=sys.stderr)
                    rows[variant].append((0.0, 0.0, 0.0, time.perf_counter() - started, float("nan")))
                    continue
                seconds = time.perf_counter() - started
                # cloud-normalized -> input units -> mesh-normalized
                mapped = (samples.astype(np.float64) * cloud_scale + cloud_center - center) / scale
                labels_iou = iou(occupancy.astype(bool), geometry.inside(normalized, mapped))
                world = queries * scale + center
                inside_iou = iou(scan.inside(world), truth)
                voxel_iou = iou(voxels.astype(bool), reference.voxels.astype(bool))
                with_poisson = args.poisson and files.index(path) < args.poisson_shapes
                poisson = iou(poisson_inside(scan, world), truth) if with_poisson else float("nan")
                rows[variant].append((labels_iou, inside_iou, voxel_iou, seconds, poisson))
                print(f"{path.stem} {variant}: occ {labels_iou:.3f} inside {inside_iou:.3f} vox {voxel_iou:.3f} "
                      f"{seconds:.1f}s poisson {poisson:.3f} {scan.report['outliers_removed']} outliers",
                      file=sys.stderr, flush=True)
    print(f"{len(files)} train shapes, {args.points} points per scan; mesh preparation "
          f"{statistics.mean(mesh_seconds):.2f} s per shape\n")
    header = "| variant | occupancy IoU mean (min) | inside IoU mean (min) | voxel IoU mean (min) | prepare s |"
    if args.poisson:
        header += " Poisson inside IoU mean (min) |"
    print(header)
    print("|" + "---|" * (header.count("|") - 1))
    for variant, values in rows.items():
        if not values:
            continue
        columns = list(zip(*values, strict=True))
        cells = [f"{statistics.mean(c):.3f} ({min(c):.3f})" for c in columns[:3]]
        cells.append(f"{statistics.mean(columns[3]):.1f}")
        if args.poisson:
            measured = [v for v in columns[4] if not np.isnan(v)]
            cells.append(f"{statistics.mean(measured):.3f} ({min(measured):.3f})" if measured else "")
        print(f"| {variant} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
