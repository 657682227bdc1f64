"""The refinement stage alone on synthetic scans: how close it comes to the part, per scan variant.

    python benchmarks/scan_refine.py [--shapes 12] [--seed 7] [--variants noise_0.25_no_normals,missing_side]
    python benchmarks/scan_refine.py --names 131463_e4a55cfe_0004,87155_a31e9102_0000

For SHAPES train meshes (drawn with SEED from the sorted train split, so not the benchmark's val
shapes), or the train meshes NAMES, and each variant, a synthetic scan of 100,000 points is written as
PLY, read as `secad reconstruct` reads it (`load_input`, `refinement_surface`) and refined from an
empty network program, so the figure is the refinement's own, not the network's. Per shape and variant:

- refined IoU: the refined program's inside against the mesh's winding number at 100,000 points
  uniform in the normalized cube (as `secad evaluate`'s IoU);
- inside-test IoU: the scan's own inside test at the same points (what the refinement fits to);
- extrusions and seconds of the refinement (after the scan is read and its surface meshed).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import igl
import numpy as np

from secad.cad.refine.occupancy import program_inside
from secad.cad.refine.refine import refine_program
from secad.data.mesh import load_mesh
from secad.data.pointcloud import write_ply
from secad.data.synthetic import SCAN_VARIANTS, synthetic_scan
from secad.pipeline.reconstruct import load_input, refinement_surface

TRAIN = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "f360" / "train"
EMPTY_PROGRAM = {"cylinders": [], "normalization": {"center": [0.0, 0.0, 0.0], "scale": 1.0}}


def iou(a: np.ndarray, b: np.ndarray) -> float:
    union = np.count_nonzero(a | b)
    return 1.0 if union == 0 else float(np.count_nonzero(a & b) / union)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--shapes", type=int, default=12)
    parser.add_argument("--seed", type=int, default=7)
    parser.add_argument("--points", type=int, default=100_000)
    parser.add_argument("--variants", default="noise_0.25_no_normals,missing_side")
    parser.add_argument("--names", default="", help="comma-separated train shapes instead of a random draw")
    args = parser.parse_args()
    variants = args.variants.split(",")
    unknown = [v for v in variants if v not in SCAN_VARIANTS]
    if unknown:
        sys.exit(f"unknown variants {unknown}; choose from {', '.join(SCAN_VARIANTS)}")
    train = sorted(TRAIN.glob("*.ply"))
    if args.names:
        chosen = [TRAIN / f"{name}.ply" for name in args.names.split(",")]
        missing = [path.stem for path in chosen if not path.is_file()]
        if missing:
            sys.exit(f"not train shapes: {', '.join(missing)}")
    else:
        chosen = [train[i] for i in np.random.default_rng(args.seed).choice(len(train), args.shapes, replace=False)]
    queries = np.random.default_rng(0).uniform(-0.5, 0.5, (100_000, 3))
    results: dict[str, list[float]] = {variant: [] for variant in variants}
    print("| shape | variant | refined IoU | inside-test IoU | extrusions | refine s |")
    print("|---|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as folder:
        for path in sorted(chosen):
            mesh = load_mesh(path)
            for variant in variants:
                points, normals = synthetic_scan(mesh, points=args.points, seed=0, **SCAN_VARIANTS[variant])
                scan_path = Path(folder) / f"{path.stem}__{variant}.ply"
                write_ply(scan_path, points, normals)
                loaded = load_input(scan_path)
                surface = refinement_surface(loaded)
                started = time.perf_counter()
                refined = refine_program(EMPTY_PROGRAM, surface)
                seconds = time.perf_counter() - started
                center, scale = np.asarray(loaded.shape.center), float(loaded.shape.scale)
                vertices = (np.asarray(mesh.vertices) - center) / scale
                faces = np.asarray(mesh.faces, dtype=np.int64)
                truth = np.asarray(igl.winding_number(vertices, faces, queries)) >= 0.5
                applied = bool(refined.report.get("applied"))
                score = iou(program_inside(refined.program, queries), truth) if applied else 0.0
                inside = iou(loaded.scan.normalized(center, scale).inside(queries), truth)
                results[variant].append(score)
                count = len(refined.program["cylinders"]) if applied else 0
                print(f"| {path.stem} | {variant} | {score:.3f} | {inside:.3f} | {count} | {seconds:.1f} |", flush=True)
    print()
    print("| variant | shapes | mean refined IoU | median |")
    print("|---|---|---|---|")
    for variant, scores in results.items():
        print(f"| {variant} | {len(scores)} | {statistics.fmean(scores):.3f} | {statistics.median(scores):.3f} |")


if __name__ == "__main__":
    main()
