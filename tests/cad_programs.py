"""Small hand-made programs (program.json dicts) for the program.py and FreeCAD tests: lines, arcs,
circles, B-splines, holes, an island in a hole, a difference tree and a trim; with the area or
volume each should have where that is simple to say. And the empty proposal the refinement tests
start from."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from secad.cad.fitting import fit_open_bspline, fit_periodic_bspline
from secad.cad.program import load_program, round_program
from secad.cad.solid import BuiltSolid, build_solid

PROGRAMS = Path(__file__).parent / "data" / "programs"
# programs that the current converter wrote for the parts in examples/ (their loops are simple)
CONVERTED = sorted(PROGRAMS.glob("converted_*.json"))
# older programs whose loops cross themselves, valid only after ShapeFix
CROSSING = ["step_writer_inverts.json", "unmeshable_caps.json", "wall_on_plate.json"]

_BUILT: dict[str, BuiltSolid] = {}


def built_solid(name: str, program: dict[str, Any]) -> BuiltSolid:
    """build_solid(program), once per name and test session (a B-spline part's trim check takes
    seconds)."""
    if name not in _BUILT:
        _BUILT[name] = build_solid(program)
    return _BUILT[name]


def polyline(points: list[tuple[float, float]]) -> list[dict[str, Any]]:
    """Closed chain of lines through the points."""
    return [
        {"type": "line", "start": list(points[i]), "end": list(points[(i + 1) % len(points)])}
        for i in range(len(points))
    ]


def loop(curves: list[dict[str, Any]], depth: int = 0, parent: int | None = None) -> dict[str, Any]:
    return {"depth": depth, "operation": "add" if depth % 2 == 0 else "cut", "parent": parent, "curves": curves}


def circle(center: tuple[float, float], radius: float) -> list[dict[str, Any]]:
    return [{"type": "circle", "center": list(center), "radius": radius}]


def rotation(x_axis: tuple[float, float, float], normal: tuple[float, float, float]) -> list[list[float]]:
    """Rows: the sketch x axis, y axis and normal (orthonormalised)."""
    z = np.asarray(normal, dtype=float)
    z /= np.linalg.norm(z)
    x = np.asarray(x_axis, dtype=float)
    x -= (x @ z) * z
    x /= np.linalg.norm(x)
    return [x.tolist(), np.cross(z, x).tolist(), z.tolist()]


def cylinder(
    index: int,
    loops: list[dict[str, Any]],
    half_height: float,
    origin: tuple[float, float, float] = (0.0, 0.0, 0.0),
    rows: list[list[float]] | None = None,
) -> dict[str, Any]:
    return {
        "index": index,
        "origin": list(origin),
        "rotation": rows if rows is not None else np.eye(3).tolist(),
        "quaternion": [1.0, 0.0, 0.0, 0.0],  # not used by the builders
        "half_height": half_height,
        "loops": loops,
    }


def program(*cylinders: dict[str, Any], boolean: Any = "union", trim: dict | None = None) -> dict[str, Any]:
    made = {
        "format": "secad-program",
        "version": 1,
        "units": "input",
        "normalization": {"center": [0.0, 0.0, 0.0], "scale": 50.0},
        "cylinders": list(cylinders),
        "boolean": boolean,
    }
    if trim is not None:
        made["trim"] = trim
    return round_program(made)


# ------------------------------------------------------------------------------------------ the parts

L_PLATE_POINTS = [(0.0, 0.0), (40.0, 0.0), (40.0, 10.0), (10.0, 10.0), (10.0, 30.0), (0.0, 30.0)]
L_PLATE_AREA = 40.0 * 10.0 + 10.0 * 20.0  # 600


def l_plate(thickness: float = 4.0) -> dict[str, Any]:
    """An L-shaped plate: six lines, extruded `thickness` about z = 0."""
    return program(cylinder(0, [loop(polyline(L_PLATE_POINTS))], thickness / 2))


def plate_with_holes_and_boss() -> dict[str, Any]:
    """A 60 x 40 x 6 plate with two round holes of radius 4 and a round boss of radius 8 and height
    10 standing on it (two cylinders)."""
    plate = [
        loop(polyline([(-30.0, -20.0), (30.0, -20.0), (30.0, 20.0), (-30.0, 20.0)])),
        loop(circle((-20.0, 0.0), 4.0), 1, 0),
        loop(circle((20.0, 0.0), 4.0), 1, 0),
    ]
    boss = [loop(circle((0.0, 0.0), 8.0))]
    return program(cylinder(0, plate, 3.0), cylinder(1, boss, 5.0, origin=(0.0, 0.0, 8.0)))


PLATE_VOLUME = 60 * 40 * 6 - 2 * math.pi * 4**2 * 6 + math.pi * 8**2 * 10


def z_bracket(sheet: float = 2.0, width: float = 30.0) -> dict[str, Any]:
    """A Z profile of `sheet` thick sheet (flanges 20, web 25) in the xz plane, extruded `width`."""
    points = z_profile(sheet)
    rows = rotation((1.0, 0.0, 0.0), (0.0, -1.0, 0.0))  # sketch y = world z
    return program(cylinder(0, [loop(polyline(points))], width / 2, rows=rows))


def z_profile(s: float) -> list[tuple[float, float]]:
    """The Z profile of sheet thickness `s`: two flanges of 20 joined by a web of 25."""
    return [(0.0, 0.0), (20.0, 0.0), (20.0, 25.0 - s), (40.0 - s, 25.0 - s), (40.0 - s, 25.0), (20.0 - s, 25.0),
            (20.0 - s, s), (0.0, s)]  # fmt: skip


def polygon_area(points: list[tuple[float, float]]) -> float:
    """The shoelace area of a simple polygon."""
    x, y = np.asarray(points, dtype=float).T
    return float(abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))) / 2)


def slot_with_arcs() -> dict[str, Any]:
    """A slot (two lines, two half-circle arcs) around a round hole, on a tilted plane."""
    curves = [
        {"type": "line", "start": [-10.0, -5.0], "end": [10.0, -5.0]},
        {"type": "arc", "start": [10.0, -5.0], "mid": [15.0, 0.0], "end": [10.0, 5.0]},
        {"type": "line", "start": [10.0, 5.0], "end": [-10.0, 5.0]},
        {"type": "arc", "start": [-10.0, 5.0], "mid": [-15.0, 0.0], "end": [-10.0, -5.0]},
    ]
    loops = [loop(curves), loop(circle((0.0, 0.0), 2.5), 1, 0)]
    rows = rotation((1.0, 0.2, 0.0), (0.1, -0.2, 1.0))
    return program(cylinder(0, loops, 1.5, origin=(1.0, 2.0, 3.0), rows=rows))


SLOT_AREA = 20.0 * 10.0 + math.pi * 5.0**2 - math.pi * 2.5**2


def bspline_blob() -> dict[str, Any]:
    """A periodic B-spline outline (an ellipse-like fit) with a hole bounded by an open B-spline and a
    line, and an island (depth 2) in a round hole."""
    angles = np.linspace(0.0, 2 * math.pi, 80, endpoint=False)
    outline = np.stack([20.0 * np.cos(angles), 12.0 * np.sin(angles) + 1.5 * np.sin(3 * angles)], axis=1)
    periodic = fit_periodic_bspline(outline, 0.05)
    # counter-clockwise, as every loop of a program: along the line, back over the arch
    arch = np.stack([np.linspace(0.0, -6.0, 30), 3.0 + 3.0 * np.sin(np.linspace(0.0, math.pi, 30))], axis=1)
    start, end = np.array([0.0, 3.0]), np.array([-6.0, 3.0])
    open_curve = fit_open_bspline(arch, start, end, 0.01)
    d_hole = [{"type": "line", "start": [-6.0, 3.0], "end": [0.0, 3.0]}, open_curve]
    loops = [
        loop([periodic]),
        loop(d_hole, 1, 0),
        loop(circle((8.0, -2.0), 4.0), 1, 0),
        loop(circle((8.0, -2.0), 2.0), 2, 2),
    ]
    return program(cylinder(0, loops, 2.5, origin=(0.0, 0.0, 1.0)))


def difference_tree() -> dict[str, Any]:
    """A block with a boss, and a plate with a through-cut that must not cut the boss:
    union(block, difference(plate, cutter))."""
    block = cylinder(0, [loop(polyline([(-10.0, -10.0), (10.0, -10.0), (10.0, 10.0), (-10.0, 10.0)]))], 5.0)
    plate = cylinder(1, [loop(polyline([(0.0, -20.0), (40.0, -20.0), (40.0, 20.0), (0.0, 20.0)]))], 2.0)
    cutter = cylinder(2, [loop(circle((5.0, 0.0), 8.0))], 10.0)
    tree = {"operation": "union", "operands": [0, {"operation": "difference", "operands": [1, 2]}]}
    return program(block, plate, cutter, boolean=tree)


def trimmed_plate() -> dict[str, Any]:
    """The L plate and a tilted bar running past it, trimmed to a box."""
    plate = cylinder(0, [loop(polyline(L_PLATE_POINTS))], 2.0)
    rows = rotation((1.0, 1.0, 0.0), (0.0, 0.3, 1.0))
    bar = cylinder(1, [loop(polyline([(-30.0, -3.0), (60.0, -3.0), (60.0, 3.0), (-30.0, 3.0)]))], 3.0,
                   origin=(10.0, 5.0, 2.0), rows=rows)  # fmt: skip
    trim = {"min": [-1.0, -1.0, -6.0], "max": [38.0, 31.0, 4.0]}
    return program(plate, bar, trim=trim)


def flange() -> dict[str, Any]:
    """A disc of radius 25, 5 thick, with a centre bore of radius 8 and six holes of radius 3 on a bolt
    circle of radius 17, the first at 30 degrees."""
    holes = [
        loop(
            circle((17.0 * math.cos(math.radians(30 + 60 * k)), 17.0 * math.sin(math.radians(30 + 60 * k))), 3.0), 1, 0
        )
        for k in range(6)
    ]
    return program(cylinder(0, [loop(circle((0.0, 0.0), 25.0)), loop(circle((0.0, 0.0), 8.0), 1, 0), *holes], 2.5))


def grid_plate() -> dict[str, Any]:
    """A 60 x 40 x 4 plate with a 3 x 2 grid of holes of radius 2.5, 20 apart along x and 16 along y."""
    plate = loop(polyline([(-30.0, -20.0), (30.0, -20.0), (30.0, 20.0), (-30.0, 20.0)]))
    holes = [loop(circle((x, y), 2.5), 1, 0) for y in (-8.0, 8.0) for x in (-20.0, 0.0, 20.0)]
    return program(cylinder(0, [plate, *holes], 2.0))


def blended_plate() -> dict[str, Any]:
    """The plate with holes and boss, the boss's top edge chamfered by 1 and the plate's front top
    edge filleted with radius 2 (edge blends of the combined solid)."""
    made = plate_with_holes_and_boss()
    made["edge_blends"] = [
        {"operation": "chamfer", "size": 1.0, "edges": [[-8.0, 0.0, 13.0]]},
        {"operation": "fillet", "size": 2.0, "edges": [[0.0, -20.0, 3.0]]},
    ]
    return made


# the plate's volume less the chamfer's ring (a right triangle of legs 1 about the axis at 8 - 1/3)
# and the fillet's (1 - pi / 4) r^2 along the plate's 60
BLENDED_PLATE_VOLUME = PLATE_VOLUME - 0.5 * 2 * math.pi * (8 - 1 / 3) - (1 - math.pi / 4) * 2.0**2 * 60


PARTS = {
    "l-plate": l_plate,
    "plate-holes-boss": plate_with_holes_and_boss,
    "z-bracket": z_bracket,
    "slot-arcs": slot_with_arcs,
    "bspline-blob": bspline_blob,
    "difference-tree": difference_tree,
    "trimmed": trimmed_plate,
    "blended": blended_plate,
}
# parts whose circles program.py draws as patterns (the FreeCAD document draws them one by one, as
# any other circles)
PATTERN_PARTS = {"flange": flange, "grid-plate": grid_plate}


def all_programs() -> dict[str, dict[str, Any]]:
    """The hand-made parts and the converted programs, by name."""
    made = {name: make() for name, make in PARTS.items()}
    made.update({path.stem: load_program(path) for path in CONVERTED})
    return made


def tessellated(part: Any) -> Any:
    """A build123d part as a trimesh, tessellated as the data set's meshes are: to 0.1 % of its
    largest extent."""
    import trimesh

    box = part.bounding_box()
    size = max(box.size.X, box.size.Y, box.size.Z)
    vertices, triangles = part.tessellate(size * 1e-3, 0.5)
    return trimesh.Trimesh(np.array([[v.X, v.Y, v.Z] for v in vertices]), np.asarray(triangles))


def empty_program(mesh: Any) -> dict[str, Any]:
    """A proposal with no cylinders for a mesh (the refinement on its own), normalized as the pipeline
    normalizes the mesh."""
    from secad.data import geometry

    center, scale = geometry.normalization(mesh)
    return {
        "format": "secad-program",
        "version": 1,
        "units": "normalized",
        "normalization": {"center": center.tolist(), "scale": scale},
        "cylinders": [],
        "boolean": "union",
    }
