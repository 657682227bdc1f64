"""OpenCascade's own sample parts as STL, for the quality bench on parts that no one drew in Fusion 360.

    python benchmarks/occt_samples.py -o DIR [--source /usr/share/opencascade/data] [--only NAME,...]
                                      [--tessellations fine,coarse]
    secad bench quality DIR -o OUT --no-freecad --shape-timeout 300

The sample solids that OpenCascade ships beside its libraries (Debian's `occt-misc`, which FreeCAD
brings along: BREP and STEP files under /usr/share/opencascade/data) are machined and cast parts drawn
in other CAD programs: a bar with rounded ends and two holes, a disc, a bolt with a rounded head, a
pump's nut, cover and body, a crank arm, a screw, a link rod, the OpenCascade tutorial's bottle and a
wedge. Each named file's solids are fused into
one part and written as DIR/<name>_<tessellation>.stl, tessellated as `real_parts.py` does: ``fine``
at a chordal deviation of 0.1 % of the part's largest extent and 5 degrees between facet normals (the
parts come in several units, so the deviation is relative), ``coarse`` at 1 % and 0.5 rad. The files
stay where they are installed (their licence is OpenCascade's, LGPL 2.1 with its exception); nothing
of them is copied into the repository.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np
import trimesh

from secad.atomic import atomic_path

# file under the data folder: the single solids among the samples (assemblies, surfaces and furniture
# left out)
SAMPLES = {
    "bar_with_holes": "occ/mal_tige.brep",
    "disc": "occ/mal_ecrou.brep",
    "bolt": "occ/mal_vis.brep",
    "pump_nut": "occ/Pump_Nut.brep",
    "pump_top_cover": "occ/Pump_TopCover.brep",
    "pump_bottom": "occ/Bottom.brep",
    "crank_arm": "occ/CrankArm.brep",
    "bottle": "occ/bottle.brep",
    "wedge": "occ/wedge_ok.brep",
    "screw": "step/screw.step",
    "link_rods": "step/linkrods.step",
}

TESSELLATIONS = {"fine": (1e-3, math.radians(5)), "coarse": (1e-2, 0.5)}


def read_part(path: Path):  # noqa: ANN201 (build123d Shape)
    """The file's solids fused into one part, read afresh (OpenCascade keeps a shape's finest
    triangulation and would reuse it for a coarser one)."""
    from build123d import import_brep, import_step

    try:
        shape = import_step(str(path)) if path.suffix.lower() in (".step", ".stp") else import_brep(str(path))
    except Exception as error:  # OpenCascade's readers raise their own types
        raise SystemExit(f"{path}: cannot be read ({error})") from error
    solids = shape.solids()
    if not solids:
        raise SystemExit(f"{path}: no solid in the file")
    part = solids[0]
    for solid in solids[1:]:
        part = part.fuse(solid)
    return part.clean()


def triangles(path: Path, tessellation: str) -> trimesh.Trimesh:
    """The part's surface at one of TESSELLATIONS, its deviation relative to the part's largest extent."""
    part = read_part(path)
    box = part.bounding_box()
    extent = max(box.size.X, box.size.Y, box.size.Z)
    relative, angular = TESSELLATIONS[tessellation]
    vertices, faces = part.tessellate(relative * extent, angular)
    points = np.array([[v.X, v.Y, v.Z] for v in vertices], dtype=np.float64)
    return trimesh.Trimesh(points, np.asarray(faces, dtype=np.int64), process=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("-o", "--out", type=Path, required=True)
    parser.add_argument("--source", type=Path, default=Path("/usr/share/opencascade/data"),
                        help="OpenCascade's data folder (default: where Debian's occt-misc installs it)")
    parser.add_argument("--only", default="", help="comma-separated sample names (default: all)")
    parser.add_argument("--tessellations", default=",".join(TESSELLATIONS))
    args = parser.parse_args()
    names = [n for n in args.only.split(",") if n] or list(SAMPLES)
    unknown = [n for n in names if n not in SAMPLES]
    if unknown:
        parser.error(f"unknown samples {', '.join(unknown)}; known: {', '.join(SAMPLES)}")
    tessellations = [t for t in args.tessellations.split(",") if t]
    bad = [t for t in tessellations if t not in TESSELLATIONS]
    if bad:
        parser.error(f"unknown tessellations {', '.join(bad)}; known: {', '.join(TESSELLATIONS)}")
    missing = [str(args.source / SAMPLES[n]) for n in names if not (args.source / SAMPLES[n]).is_file()]
    if missing:
        parser.error(f"not found: {', '.join(missing)} (install OpenCascade's samples: apt-get install occt-misc)")
    args.out.mkdir(parents=True, exist_ok=True)
    for name in names:
        for tessellation in tessellations:
            mesh = triangles(args.source / SAMPLES[name], tessellation)
            path = args.out / f"{name}_{tessellation}.stl"
            with atomic_path(path, ".stl") as temporary:  # an interrupted run leaves no half-written STL
                mesh.export(temporary)
            print(f"{path}: {len(mesh.faces)} triangles, watertight {mesh.is_watertight}, volume {mesh.volume:.6g}")


if __name__ == "__main__":
    main()
