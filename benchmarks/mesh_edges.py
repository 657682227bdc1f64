"""The longest edge of each mesh as a share of its largest extent: what `ScanConfig.sampled_mesh_edge`
(3 %) tells apart. A mesh below it samples its surface (marching cubes, a remeshed scan) and is read as
the points of a scan; a CAD tessellation has long edges on its planar faces and rulings.

    python benchmarks/mesh_edges.py MESH... [--every K] [--lowest 8]

Prints the meshes with the lowest share (the ones nearest the threshold), how many meshes were read,
the lowest share, and how many would be read as points.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from secad.data.mesh import load_mesh
from secad.data.scan import samples_its_surface
from secad.errors import InputError


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("meshes", nargs="+", type=Path)
    parser.add_argument("--every", type=int, default=1, help="read every K-th mesh of the sorted list")
    parser.add_argument("--lowest", type=int, default=8, help="how many of the lowest shares to list")
    args = parser.parse_args()
    rows = []
    for path in sorted(args.meshes)[:: args.every]:
        try:
            mesh = load_mesh(path)
        except InputError as error:
            print(f"skipped: {error}")
            continue
        share = float(np.max(mesh.edges_unique_length)) / float(np.max(mesh.extents))
        rows.append((share, path.name, len(mesh.faces), samples_its_surface(mesh)))
    rows.sort()
    print("| mesh | longest edge / largest extent | faces | read as points |")
    print("|---|---|---|---|")
    for share, name, faces, sampled in rows[: args.lowest]:
        print(f"| {name} | {share:.4f} | {faces} | {'yes' if sampled else 'no'} |")
    if rows:
        print(f"\n{len(rows)} meshes; lowest share {rows[0][0]:.4f}; read as points: {sum(r[3] for r in rows)}")


if __name__ == "__main__":
    main()
