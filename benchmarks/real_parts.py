"""Parts as other CAD programs draw and export them, for the real-parts bench.

    python benchmarks/real_parts.py -o DIR [--only NAME,...] [--tessellations fine,coarse,marching]
                                   [--designs DESIGN_DIR] [--grid 96] [--turn RX,RY,RZ --tag TAG]

Machined and moulded parts that Fusion 360's sketch-extrude designs rarely are: cylinders on several
axes, bands whose section is an arc, fillets and chamfers, holes drilled into curved walls, a gear
profile. Each is built with build123d (in millimetres, as its designer would type it) and written as
STL the way other CAD programs export meshes:

- ``fine``: chordal deviation 0.01 mm, 5 degrees between facet normals (a CAD program's "fine" STL);
- ``coarse``: chordal deviation 1 % of the part's largest extent, 0.5 rad (a quick, coarse STL);
- ``marching``: the marching-cubes surface of the part's occupancy on a grid of 1/96 of its largest
  extent, smoothed by nothing (a voxel model or a reconstruction from one).

DIR/<part>_<tessellation>.stl is what `secad bench quality DIR -o OUT` and
`python benchmarks/refine_quality.py DIR/*.stl [--floor]` read. With --designs, DESIGN_DIR/<part>.step
is each part's exact solid, for `python benchmarks/against_designs.py OUT DESIGN_DIR`: a marching-cubes
surface is the part only to within its grid, so a model of it is also scored against the design. The
fast version is tests/test_real_parts.py.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable
from pathlib import Path

import numpy as np
import trimesh
from build123d import (
    Align,
    Axis,
    Box,
    BuildLine,
    BuildPart,
    BuildSketch,
    Circle,
    Cylinder,
    GeomType,
    Locations,
    Mode,
    Plane,
    PolarLocations,
    Polyline,
    Rectangle,
    Rotation,
    chamfer,
    extrude,
    fillet,
    make_face,
)

TESSELLATIONS = ("fine", "coarse", "marching")


def pipe_tee():
    """A vertical pipe with a flange at each end and a horizontal branch with its own flange."""
    with BuildPart() as tee:
        Cylinder(12, 60)
        for z in (-27, 27):
            with Locations((0, 0, z)):
                Cylinder(20, 6)
        with Locations(Rotation(0, 90, 0)):
            Cylinder(9, 40, align=(Align.CENTER, Align.CENTER, Align.MIN))
        with Locations((37, 0, 0)):
            with Locations(Rotation(0, 90, 0)):
                Cylinder(15, 6)
        Cylinder(9, 60, mode=Mode.SUBTRACT)
        with Locations(Rotation(0, 90, 0)):
            Cylinder(6, 40, align=(Align.CENTER, Align.CENTER, Align.MIN), mode=Mode.SUBTRACT)
        for z in (-27, 27):
            with Locations((0, 0, z)):
                with PolarLocations(16, 4, start_angle=45):
                    Cylinder(2, 6, mode=Mode.SUBTRACT)
    return tee.part


def curved_strap():
    """A band whose section is an arc (radius 30 outside, 3 thick), extruded 16 across its width,
    with a flat lug at each end drilled for a bolt."""
    with BuildPart() as strap:
        with BuildSketch(Plane.XZ):
            Circle(30)
            Circle(27, mode=Mode.SUBTRACT)
            with Locations((0, -15)):
                Rectangle(70, 30, mode=Mode.SUBTRACT)
        extrude(amount=8, both=True)
        for side in (-1, 1):
            with Locations((side * 35, 0, 1.5)):
                Box(13, 16, 3)
        for side in (-1, 1):
            with Locations((side * 37.5, 0, 1.5)):
                Cylinder(3, 3, mode=Mode.SUBTRACT)
    return strap.part


def filleted_bracket():
    """An L bracket with a fillet inside the bend, rounded outer corners and two holes in each leg."""
    with BuildPart() as bracket:
        with BuildSketch(Plane.XZ):
            with BuildLine():
                Polyline((0, 0), (50, 0), (50, 6), (6, 6), (6, 40), (0, 40), (0, 0))
            make_face()
        extrude(amount=15, both=True)
        inner = bracket.edges().filter_by(Axis.Y).sort_by_distance((6, 0, 6))[0]
        fillet(inner, 5)
        corners = bracket.edges().filter_by(Axis.Z).group_by(Axis.X)[-1]
        fillet(corners, 4)
        with Locations((30, -7, 3), (30, 7, 3)):
            Cylinder(2.5, 6, mode=Mode.SUBTRACT)
        with Locations(Rotation(0, 90, 0)):
            with Locations((-28, -7, 3), (-28, 7, 3)):
                Cylinder(2.5, 6, mode=Mode.SUBTRACT)
    return bracket.part


def cross_hole_shaft():
    """A stepped shaft with a hole drilled across it and a chamfered end."""
    with BuildPart() as shaft:
        Cylinder(10, 50, align=(Align.CENTER, Align.CENTER, Align.MIN))
        with Locations((0, 0, 50)):
            Cylinder(7, 25, align=(Align.CENTER, Align.CENTER, Align.MIN))
        chamfer(shaft.edges().group_by(Axis.Z)[-1], 1.5)
        with Locations((0, 0, 20)):
            with Locations(Rotation(90, 0, 0)):
                Cylinder(3, 30, mode=Mode.SUBTRACT)
    return shaft.part


def chamfered_boss():
    """A rectangular plate with a round boss, the boss's top edge chamfered and a hole through both."""
    with BuildPart() as part:
        Box(60, 40, 8, align=(Align.CENTER, Align.CENTER, Align.MIN))
        with Locations((10, 0, 8)):
            Cylinder(12, 14, align=(Align.CENTER, Align.CENTER, Align.MIN))
        chamfer(part.edges().group_by(Axis.Z)[-1], 2)
        with Locations((10, 0, 0)):
            Cylinder(5, 22, align=(Align.CENTER, Align.CENTER, Align.MIN), mode=Mode.SUBTRACT)
        with Locations((-20, -12, 0), (-20, 12, 0)):
            Cylinder(3, 8, align=(Align.CENTER, Align.CENTER, Align.MIN), mode=Mode.SUBTRACT)
    return part.part


def involute_points(module: float, teeth: int, pressure_degrees: float = 20.0, samples: int = 8) -> list:
    """The outline of a spur gear with involute flanks (a point list, closed by the first point)."""
    pitch = module * teeth / 2
    base = pitch * math.cos(math.radians(pressure_degrees))
    outside = pitch + module
    root = pitch - 1.25 * module

    def involute(radius: float) -> float:
        return math.tan(math.acos(base / radius)) - math.acos(base / radius)

    half_tooth = math.pi / (2 * teeth) + involute(pitch)
    points = []
    for tooth in range(teeth):
        centre = 2 * math.pi * tooth / teeth
        flank = [max(root, base) + (outside - max(root, base)) * i / samples for i in range(samples + 1)]
        rising = [(r, centre - half_tooth + involute(r)) for r in flank]
        falling = [(r, centre + half_tooth - involute(r)) for r in reversed(flank)]
        gap = centre + 2 * math.pi / teeth - half_tooth
        for r, angle in [(root, centre - half_tooth), *rising, *falling, (root, centre + half_tooth)]:
            points.append((r * math.cos(angle), r * math.sin(angle)))
        points.append((root * math.cos(gap - 0.25 * (2 * math.pi / teeth - 2 * half_tooth)),
                       root * math.sin(gap - 0.25 * (2 * math.pi / teeth - 2 * half_tooth))))
    return points


def spur_gear():
    """A 20-tooth spur gear of module 2 with involute flanks, 10 thick, with a bore and a keyway."""
    outline = involute_points(2.0, 20)
    with BuildPart() as gear:
        with BuildSketch():
            with BuildLine():
                Polyline(*outline, outline[0])
            make_face()
        extrude(amount=10)
        with Locations((0, 0, 0)):
            Cylinder(5, 10, align=(Align.CENTER, Align.CENTER, Align.MIN), mode=Mode.SUBTRACT)
        with Locations((5, 0, 5)):
            Box(3, 3, 10, mode=Mode.SUBTRACT)
    return gear.part


def circles_of_radius(edges, radius: float):
    """The circular edges of a radius."""
    return edges.filter_by(GeomType.CIRCLE).filter_by(lambda edge: abs(edge.radius - radius) < 1e-6)


def chamfered_bushing():
    """A bushing of radius 10, 20 long, with a bore of radius 5 whose rim is chamfered by 1 at both
    ends, and its outer top edge chamfered by 1.5."""
    with BuildPart() as bushing:
        Cylinder(10, 20, align=(Align.CENTER, Align.CENTER, Align.MIN))
        Cylinder(5, 20, align=(Align.CENTER, Align.CENTER, Align.MIN), mode=Mode.SUBTRACT)
        chamfer(circles_of_radius(bushing.edges(), 5), 1)
        chamfer(circles_of_radius(bushing.edges(), 10).group_by(Axis.Z)[-1], 1.5)
    return bushing.part


def rounded_knob():
    """A knob: a disc of radius 12, 15 high, its top edge rounded with radius 4, and a stem of
    radius 5, 8 long, below it."""
    with BuildPart() as knob:
        Cylinder(12, 15, align=(Align.CENTER, Align.CENTER, Align.MIN))
        fillet(knob.edges().group_by(Axis.Z)[-1], 4)
        with Locations((0, 0, 0)):
            Cylinder(5, 8, align=(Align.CENTER, Align.CENTER, Align.MAX))
    return knob.part


def boss_base_fillet():
    """A 60 x 40 x 6 plate with a boss of radius 8, 10 high, filleted into the plate with radius 2,
    and a hole of radius 4 through both."""
    with BuildPart() as part:
        Box(60, 40, 6, align=(Align.CENTER, Align.CENTER, Align.MIN))
        with Locations((5, 0, 6)):
            Cylinder(8, 10, align=(Align.CENTER, Align.CENTER, Align.MIN))
        fillet(circles_of_radius(part.edges(), 8).group_by(Axis.Z)[0], 2)
        with Locations((5, 0, 0)):
            Cylinder(4, 16, align=(Align.CENTER, Align.CENTER, Align.MIN), mode=Mode.SUBTRACT)
    return part.part


def countersunk_plate():
    """A 50 x 30 x 8 plate with two holes of radius 3, 30 apart, each countersunk by a 2 mm chamfer."""
    with BuildPart() as plate:
        Box(50, 30, 8, align=(Align.CENTER, Align.CENTER, Align.MIN))
        with Locations((-15, 0, 0), (15, 0, 0)):
            Cylinder(3, 8, align=(Align.CENTER, Align.CENTER, Align.MIN), mode=Mode.SUBTRACT)
        chamfer(circles_of_radius(plate.edges(), 3).group_by(Axis.Z)[-1], 2)
    return plate.part


PARTS: dict[str, Callable] = {
    "pipe_tee": pipe_tee,
    "curved_strap": curved_strap,
    "filleted_bracket": filleted_bracket,
    "cross_hole_shaft": cross_hole_shaft,
    "chamfered_boss": chamfered_boss,
    "spur_gear": spur_gear,
    "chamfered_bushing": chamfered_bushing,
    "rounded_knob": rounded_knob,
    "boss_base_fillet": boss_base_fillet,
    "countersunk_plate": countersunk_plate,
}


def triangles(part, tessellation: str, grid: int = 96) -> trimesh.Trimesh:
    """The part's surface as another CAD program would export it (see the module docstring); a
    marching-cubes surface on `grid` cells across the part's largest extent."""
    box = part.bounding_box()
    extent = max(box.size.X, box.size.Y, box.size.Z)
    if tessellation == "marching":
        return marching_cubes(part, extent / grid)
    chordal, angular = (0.01, math.radians(5)) if tessellation == "fine" else (0.01 * extent, 0.5)
    # a fresh copy: OpenCascade keeps a shape's finest triangulation and would reuse it
    vertices, faces = part.__copy__().tessellate(chordal, angular)
    points = np.array([[v.X, v.Y, v.Z] for v in vertices], dtype=np.float64)
    return trimesh.Trimesh(points, np.asarray(faces, dtype=np.int64), process=True)


def marching_cubes(part, pitch: float) -> trimesh.Trimesh:
    """The surface of the part's occupancy (inside by winding number of a fine triangulation) on a grid
    of `pitch`, by marching cubes."""
    from skimage.measure import marching_cubes as skimage_marching_cubes

    from secad.data.geometry import inside as winding_inside
    from secad.data.geometry import normalized_copy

    # the inside test works on the part normalized (its largest extent 1), as `secad prepare` does
    exact, center, scale = normalized_copy(triangles(part, "fine"))
    low, high = exact.bounds[0] - 2 * pitch / scale, exact.bounds[1] + 2 * pitch / scale
    counts = np.ceil((high - low) / (pitch / scale)).astype(int) + 1
    axes = [low[i] + pitch / scale * np.arange(counts[i]) for i in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    inside = winding_inside(exact, grid).reshape(tuple(counts)).astype(np.float32)
    low = low * scale + center
    vertices, faces, _, _ = skimage_marching_cubes(inside, 0.5, spacing=(pitch, pitch, pitch))
    mesh = trimesh.Trimesh(vertices + low, faces[:, ::-1], process=True)
    if mesh.volume < 0:
        mesh.invert()
    return mesh


def write_parts(
    out: Path,
    names: list[str] | None = None,
    tessellations: tuple[str, ...] = TESSELLATIONS,
    designs: Path | None = None,
    grid: int = 96,
    turn: tuple[float, float, float] | None = None,
    tag: str = "",
) -> list[Path]:
    """Every part (or those named) in every tessellation as out/<part>_<tessellation>.stl, and its exact
    solid as designs/<part>.step when `designs` is given. `grid`: marching-cubes cells across the part;
    `turn`: the part rotated by these angles (degrees, build123d's Rotation) first; `tag`: appended to
    the part's name as <part>-<tag>, so that variants sit beside the defaults."""
    from build123d import export_step

    out.mkdir(parents=True, exist_ok=True)
    if designs is not None:
        designs.mkdir(parents=True, exist_ok=True)
    written = []
    for name in names or list(PARTS):
        part = PARTS[name]()
        if turn is not None:
            part = Rotation(*turn) * part
        stem = f"{name}-{tag}" if tag else name
        if designs is not None:
            export_step(part, str(designs / f"{stem}.step"))
        for tessellation in tessellations:
            path = out / f"{stem}_{tessellation}.stl"
            triangles(part, tessellation, grid).export(path)
            written.append(path)
    return written


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("-o", "--out", type=Path, required=True)
    parser.add_argument("--only", default="", help="comma-separated part names (default: all)")
    parser.add_argument("--tessellations", default=",".join(TESSELLATIONS))
    parser.add_argument("--designs", type=Path, default=None, help="also write each part's exact solid here")
    parser.add_argument("--grid", type=int, default=96, help="marching-cubes cells across the part (default 96)")
    parser.add_argument("--turn", default="", help="RX,RY,RZ: turn each part by these angles (degrees) first")
    parser.add_argument("--tag", default="", help="name the files <part>-TAG_<tessellation>.stl")
    args = parser.parse_args()
    if args.grid < 8:
        parser.error(f"--grid must be at least 8, not {args.grid}")
    try:
        turn = tuple(float(v) for v in args.turn.split(",")) if args.turn else None
    except ValueError:
        parser.error(f"--turn takes three angles RX,RY,RZ, not {args.turn!r}")
    if turn is not None and len(turn) != 3:
        parser.error(f"--turn takes three angles RX,RY,RZ, not {args.turn!r}")
    names = [n for n in args.only.split(",") if n] or None
    unknown = [n for n in names or [] if n not in PARTS]
    if unknown:
        parser.error(f"unknown parts {', '.join(unknown)}; known: {', '.join(PARTS)}")
    tessellations = tuple(t for t in args.tessellations.split(",") if t)
    for path in write_parts(args.out, names, tessellations, args.designs, args.grid, turn, args.tag):
        mesh = trimesh.load(path)
        print(f"{path}: {len(mesh.faces)} triangles, watertight {mesh.is_watertight}, volume {mesh.volume:.6g}")


if __name__ == "__main__":
    main()
