"""Whether report.json's `preparation.inside_check` says when a scan's inside test is wrong.

    python benchmarks/scan_inside_check.py MESH... [--channels] [--points 100000] [--seed 1]

Each mesh (and with --channels, two thin-walled U channels built with build123d: 30 x 10 x 8, walls
0.3 and 0.15 thick) is scanned by `secad.data.synthetic.synthetic_scan` (0.25 % noise, 1 % outliers, no
normals) and read as `secad reconstruct` reads a point cloud (`load_input`). One line per shape: the
share of inside samples that see out (`inside_check.seeing_out_share`), whether it says "filled",
and the occupancy samples' IoU against the mesh's own winding number at the same points (how wrong the
inside test really is), and the share of the samples called inside that the mesh has outside.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import igl
import numpy as np
import trimesh

from secad.data.pointcloud import write_ply
from secad.data.synthetic import synthetic_scan
from secad.pipeline.reconstruct import load_input


def channel(wall: float) -> trimesh.Trimesh:
    """A U channel 30 long, 10 wide and 8 high, open on top and at both ends, with walls `wall` thick."""
    from build123d import Align, Box, BuildPart, Locations, Mode

    bottom = (Align.CENTER, Align.CENTER, Align.MIN)
    with BuildPart() as part:
        Box(30, 10, 8, align=bottom)
        with Locations((0, 0, wall)):
            Box(30, 10 - 2 * wall, 8, align=bottom, mode=Mode.SUBTRACT)
    vertices, faces = part.part.tessellate(0.01, 0.2)
    return trimesh.Trimesh(np.array([[v.X, v.Y, v.Z] for v in vertices]), np.asarray(faces))


def check(name: str, mesh: trimesh.Trimesh, path: Path, points: int, seed: int) -> str:
    """The table row of one shape, its scan written to `path`."""
    cloud, _ = synthetic_scan(mesh, points=points, noise=0.0025, outliers=0.01, normals=False, seed=seed)
    write_ply(path, cloud)
    shape = load_input(path).shape
    found = shape.preparation["inside_check"]
    queries = shape.points.astype(np.float64)
    called = shape.occupancy.astype(bool)
    vertices = (np.asarray(mesh.vertices) - np.asarray(shape.center)) / float(shape.scale)
    truth = np.asarray(igl.winding_number(vertices, np.asarray(mesh.faces, dtype=np.int64), queries)) >= 0.5
    iou = np.count_nonzero(truth & called) / max(np.count_nonzero(truth | called), 1)
    wrong = np.count_nonzero(called & ~truth) / max(np.count_nonzero(called), 1)
    return (f"| {name} | {found['seeing_out_share']:.4f} | {'yes' if found['filled'] else 'no'} | {iou:.3f} | "
            f"{wrong:.3f} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("meshes", nargs="*", type=Path)
    parser.add_argument("--channels", action="store_true", help="also the two thin-walled channels")
    parser.add_argument("--points", type=int, default=100_000)
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args()
    shapes = [(f"channel, walls {wall}", channel(wall)) for wall in ((0.3, 0.15) if args.channels else ())]
    shapes += [(path.stem, trimesh.load(path, force="mesh")) for path in args.meshes]
    if not shapes:
        parser.error("no meshes (and no --channels)")
    header = ("shape", "inside samples seeing out", "filled", "occupancy IoU vs the mesh",
              "called inside, outside the mesh")
    print("| " + " | ".join(header) + " |")
    print("|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as folder:
        for position, (name, mesh) in enumerate(shapes):
            print(check(name, mesh, Path(folder) / f"scan_{position}.ply", args.points, args.seed), flush=True)


if __name__ == "__main__":
    main()
