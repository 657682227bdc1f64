"""program.py: a program written as the build123d script a designer would write.

Each cylinder is a `BuildSketch` on the plane of its lower face, its loops drawn in a `BuildLine`
(`Line`, `ThreePointArc`, `BSpline`) and made a face, or drawn as a `Circle`; even-depth loops add
and odd-depth ones subtract (`Mode.SUBTRACT`). `extrude(amount=HEIGHT)` makes the cylinder
(`extrude(amount=HEIGHT, taper=TAPER)` a drafted one, its walls TAPER degrees off upright). A
boolean tree nests `BuildPart`s (a difference subtracts its later operands from the first) and the
trim is `Box(..., mode=Mode.INTERSECT)`; edge blends are `fillet()` and `chamfer()` of the edges
nearest their points (`model.edges().sort_by_distance(POINT)[0]`). The script imports build123d and
the standard library only; `python program.py [OUT.step]` writes the STEP and prints the volume (of
a fine triangulation, since build123d's `Part.volume`, OpenCascade's exact integration, is off by
percents on B-spline faces), and `import program; program.build()` returns the build123d Part.

secad's own builder (secad.cad.solid.build_solid) makes the same solid: one prism per cylinder
from its lower face (an extrusion from the mid plane to both sides would split every B-spline side
face in two, as OpenCascade does not unify B-spline surfaces), the same booleans, and faces on one
surface unified as build123d does after every boolean. The checks that make conversion robust stay
in the package. A cylinder whose loops OpenCascade had to repair (secad.cad.solid.BuiltSolid's
`repaired`: a loop that crosses itself, say) may be one that this script, drawing the loops as they
are, cannot build.
"""

from __future__ import annotations

from typing import Any

from secad.cad.curves import Curve
from secad.cad.patterns import GridPattern, Pattern, PolarPattern, circle_loops, pattern_groups
from secad.cad.program import boolean_tree, length_decimals

_IDENTITY = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
_CURVE_CLASSES = {"line": "Line", "arc": "ThreePointArc", "bspline": "BSpline"}
_INDENT = "    "


def number(value: float) -> str:
    """A float written short: Python's shortest repr that reads back the same, and no "-0.0"."""
    value = float(value)
    return "0.0" if value == 0.0 else repr(value)


def point(values: Any) -> str:
    """A tuple of numbers, e.g. "(1.5, -2.0)"."""
    return "(" + ", ".join(number(v) for v in values) + ")"


def bspline_knots(curve: Curve) -> list[float]:
    """The knot sequence that build123d's BSpline takes: each distinct knot repeated as often as its
    multiplicity (for a periodic curve, as in OpenCascade, the knots bound one period)."""
    return [float(k) for k, m in zip(curve["knots"], curve["multiplicities"], strict=True) for _ in range(int(m))]


def sketch_order(loops: list[dict[str, Any]]) -> list[int]:
    """The order in which a cylinder's loops are drawn: the loops that add material, outermost first,
    each followed by the holes cut from it, so that a hole cuts its own parent's face and no island
    drawn after it."""
    order = []
    adding = [position for position, loop in enumerate(loops) if loop["depth"] % 2 == 0]
    for position in sorted(adding, key=lambda position: loops[position]["depth"]):
        order.append(position)
        order += [j for j, hole in enumerate(loops) if hole["depth"] % 2 == 1 and hole.get("parent") == position]
    return order


class _ScriptWriter:
    """The constants and the body of build(), written while walking the boolean tree."""

    def __init__(self, program: dict[str, Any]) -> None:
        self.cylinders = {int(c.get("index", i)): c for i, c in enumerate(program["cylinders"])}
        # equal circles form a pattern when they lie where it puts them to within the rounding of
        # the numbers written (a unit or two of the last decimal)
        scale = float(program["normalization"]["scale"]) if program.get("units") == "input" else 1.0
        self.decimals = length_decimals(scale)
        self.pattern_tolerance = 2.0 * 10.0**-self.decimals
        self.constants: list[str] = []
        self.body: list[str] = []
        self.imports = {"BuildPart", "export_step"}

    def constant(self, name: str, value: float) -> str:
        self.constants.append(f"{name} = {number(value)}")
        return name

    def node(self, node: int | dict[str, Any], indent: str, mode: str) -> None:
        if isinstance(node, int):
            self.cylinder(self.cylinders[node], indent, mode)
            return
        operation = node["operation"]
        self.body.append(f"{indent}with BuildPart({self.mode(mode)}):  # {_describe(node)}")
        for position, operand in enumerate(node["operands"]):
            subtract = operation == "difference" and position > 0
            self.node(operand, indent + _INDENT, "SUBTRACT" if subtract else "ADD")

    def mode(self, mode: str, separator: str = "") -> str:
        if mode == "ADD":
            return ""
        self.imports.add("Mode")
        return f"{separator}mode=Mode.{mode}"

    def cylinder(self, cylinder: dict[str, Any], indent: str, mode: str) -> None:
        index = int(cylinder["index"])
        height = self.constant(f"HEIGHT_{index}", 2.0 * float(cylinder["half_height"]))
        rows = tuple(tuple(float(v) for v in row) for row in cylinder["rotation"])
        origin = [float(v) for v in cylinder["origin"]]
        if rows != _IDENTITY:
            plane = f"Plane(origin={point(origin)}, x_dir={point(rows[0])}, z_dir={point(rows[2])})"
        else:
            plane = "Plane.XY" if not any(origin) else f"Plane(origin={point(origin)})"
        self.imports |= {"BuildSketch", "Plane", "extrude"}
        self.body.append(f"{indent}with BuildSketch({plane}.offset(-{height} / 2)):  # cylinder {index}")
        inner = indent + _INDENT
        loops = cylinder["loops"]
        patterned = self.patterns(loops)
        for position in sketch_order(loops):
            curves = loops[position]["curves"]
            subtract = self.mode("SUBTRACT" if loops[position]["depth"] % 2 == 1 else "ADD", ", ")
            if position in patterned:
                pattern = patterned[position]
                if pattern is not None:
                    radius = self.constant(f"RADIUS_{index}_{position}", curves[0]["radius"])
                    self.body += self.pattern_lines(pattern, f"Circle({radius}{subtract})", inner)
                continue
            if len(curves) == 1 and curves[0]["type"] == "circle":
                radius = self.constant(f"RADIUS_{index}_{position}", curves[0]["radius"])
                self.imports |= {"Locations", "Circle"}
                self.body.append(f"{inner}with Locations({point(curves[0]['center'])}):")
                self.body.append(f"{inner}{_INDENT}Circle({radius}{subtract})")
                continue
            self.imports |= {"BuildLine", "make_face"}
            self.body.append(f"{inner}with BuildLine():")
            for curve in curves:
                self.body += _curve_lines(curve, inner + _INDENT)
                self.imports.add(_CURVE_CLASSES[curve["type"]])
            self.body.append(f"{inner}make_face({subtract.removeprefix(', ')})")
        taper = float(cylinder.get("taper", 0.0))
        drafted = f", taper={self.constant(f'TAPER_{index}', taper)}" if taper != 0.0 else ""
        self.body.append(f"{indent}extrude(amount={height}{drafted}{self.mode(mode, ', ')})")

    def edge_blend(self, blend: dict[str, Any], position: int) -> None:
        """A fillet (radius) or chamfer (length) of the model's edges, each the one nearest a point on it."""
        operation = blend["operation"]
        self.imports.add(operation)
        size = self.constant(f"{'RADIUS' if operation == 'fillet' else 'CHAMFER'}_E{position}", float(blend["size"]))
        picks = [f"model.edges().sort_by_distance({point(p)})[0]" for p in blend["edges"]]
        keyword = "radius" if operation == "fillet" else "length"
        indent = 2 * _INDENT
        if len(picks) == 1:
            self.body.append(f"{indent}{operation}({picks[0]}, {keyword}={size})")
            return
        self.body.append(f"{indent}{operation}(")
        self.body.append(f"{indent}{_INDENT}[")
        self.body += [f"{indent}{2 * _INDENT}{pick}," for pick in picks]
        self.body.append(f"{indent}{_INDENT}],")
        self.body.append(f"{indent}{_INDENT}{keyword}={size},")
        self.body.append(f"{indent})")

    def patterns(self, loops: list[dict[str, Any]]) -> dict[int, Pattern | None]:
        """The loops drawn as patterns: the first of each pattern's circles (in drawing order) maps to
        its pattern, the others to None (drawn by the first)."""
        circles = circle_loops(loops)
        order = {position: rank for rank, position in enumerate(sketch_order(loops))}
        patterned: dict[int, Pattern | None] = {}
        for members, pattern in pattern_groups(circles, self.pattern_tolerance):
            first = min(members, key=lambda position: order[position])
            patterned.update(dict.fromkeys(members))
            patterned[first] = pattern
        return patterned

    def pattern_lines(self, pattern: Pattern, shape: str, indent: str) -> list[str]:
        """`shape` placed by a pattern: PolarLocations about its centre, or GridLocations."""
        inner = indent + _INDENT
        self.imports.add("Locations")
        lines = [f"{indent}with Locations({point(round(v, self.decimals) for v in pattern.center)}):"]
        if isinstance(pattern, PolarPattern):
            self.imports.add("PolarLocations")
            radius, start = number(round(pattern.radius, self.decimals)), number(pattern.start_degrees)
            lines.append(f"{inner}with PolarLocations({radius}, {pattern.count}, start_angle={start}, rotate=False):")
        else:
            assert isinstance(pattern, GridPattern)
            self.imports.add("GridLocations")
            x, y = (number(round(v, self.decimals)) for v in (pattern.x_spacing, pattern.y_spacing))
            lines.append(f"{inner}with GridLocations({x}, {y}, {pattern.columns}, {pattern.rows}):")
        self.imports.add("Circle")
        return [*lines, f"{inner}{_INDENT}{shape}"]


def _describe(node: int | dict[str, Any]) -> str:
    if isinstance(node, int):
        return f"cylinder {node}"
    operands = [_describe(operand) for operand in node["operands"]]
    if node["operation"] == "union":
        return "the union of " + ", ".join(operands)
    return f"{operands[0]} minus {', '.join(operands[1:])}"


def _curve_lines(curve: Curve, indent: str) -> list[str]:
    kind = curve["type"]
    if kind == "line":
        return [f"{indent}Line({point(curve['start'])}, {point(curve['end'])})"]
    if kind == "arc":
        return [f"{indent}ThreePointArc({point(curve['start'])}, {point(curve['mid'])}, {point(curve['end'])})"]
    if kind == "bspline":
        poles = ", ".join(point(p) for p in curve["control_points"])
        knots = ", ".join(number(k) for k in bspline_knots(curve))
        periodic = ", periodic=True" if curve["periodic"] else ""
        degree = int(curve["degree"])
        return [f"{indent}BSpline([{poles}],", f"{indent}        knots=[{knots}], degree={degree}{periodic})"]
    # a circle within a loop of several curves cannot close with them, so no program holds one
    raise ValueError(f"a {kind!r} curve cannot be drawn as part of a loop")


def render_script(program: dict[str, Any], title: str = "") -> str:
    """The source of program.py for a (validated) program: see the module docstring."""
    writer = _ScriptWriter(program)
    for operand in boolean_tree(program)["operands"]:
        writer.node(operand, 2 * _INDENT, "ADD")
    trim = program.get("trim")
    if trim is not None:
        scale = float(program["normalization"]["scale"]) if program["units"] == "input" else 1.0
        size = [round(high - low, length_decimals(scale)) for low, high in zip(trim["min"], trim["max"], strict=True)]
        writer.constants += [f"TRIM_CORNER = {point(trim['min'])}", f"TRIM_SIZE = {point(size)}"]
        writer.imports |= {"Align", "Box", "Locations", "Mode"}
        writer.body += [
            f"{2 * _INDENT}with Locations(TRIM_CORNER):  # keep what lies in the box",
            f"{3 * _INDENT}Box(*TRIM_SIZE, align=Align.MIN, mode=Mode.INTERSECT)",
        ]
    for position, blend in enumerate(program.get("edge_blends", []), start=1):
        writer.edge_blend(blend, position)
    combined = "union" if program.get("boolean", "union") == "union" else "boolean tree"
    trimmed = ", trimmed to a box" if trim is not None else ""
    if program.get("edge_blends"):
        trimmed += ", its edges then filleted and chamfered"
    name = f"{title}: " if title else ""
    lines = [
        f'"""{name}a sketch-extrude model written by `secad convert` ({program["units"]} units).',
        "",
        "Each sketch lies HEIGHT / 2 below its cylinder's mid plane and is extruded HEIGHT; the model is",
        f"their {combined}{trimmed}.",
        "Edit a number and run `python program.py [OUT.step]`: it writes the STEP (by default beside",
        'this file) and prints the volume."""',
        "",
        "import sys",
        "from pathlib import Path",
        "",
        f"from build123d import {', '.join(sorted(writer.imports, key=str.lower))}",
        "",
        *writer.constants,
        "",
        "",
        "def build():",
        '    """The model, a build123d Part."""',
        "    with BuildPart() as model:",
        *writer.body,
        "    return model.part",
        "",
        "",
        "def volume(part):",
        '    """The volume of a fine triangulation (part.volume integrates B-spline faces percent-level off)."""',
        "    points, triangles = part.tessellate(1e-4 * part.bounding_box().diagonal)",
        "    return sum(points[a].dot(points[b].cross(points[c])) for a, b, c in triangles) / 6",
        "",
        "",
        'if __name__ == "__main__":',
        "    part = build()",
        '    export_step(part, sys.argv[1] if len(sys.argv) > 1 else str(Path(__file__).with_suffix(".step")))',
        '    print(f"volume {volume(part):.6g}")',
    ]
    return "\n".join(lines) + "\n"
