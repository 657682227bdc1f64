"""What a sketch-extrude program says a designer typed: its dimensions (line lengths, arc and circle
radii, extrusion depths), its extrude operations, profiles, curves by kind and patterns, read from a
designer's build123d program or from one of our model folders (`secad bench intent` compares them).

The designer's programs are read with `ast` and never run: they were written for build123d < 0.11,
and reading is all a comparison needs.
"""

from __future__ import annotations

import ast
import math
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from secad import layout
from secad.cad.program import load_program
from secad.errors import InputError

# build123d's pattern locators; a plain Locations counts only with more than one position.
PATTERN_CALLS = frozenset({"PolarLocations", "GridLocations", "HexLocations"})
# A CenterArc that sweeps a full turn is a circle, as the designer's CAD program drew it.
FULL_TURN_DEGREES = 360.0 - 1e-6


@dataclass(frozen=True)
class Dimension:
    """A length a designer would type, and the values that count as typing it.

    A symmetric extrude (`both=True`) of amount a makes a solid 2a thick, and the designer may have
    typed either (Fusion's "each side" or "total"); a two-sided extrude is matched by either side or
    the total. Every other dimension accepts only its own value.
    """

    value: float
    accepted: tuple[float, ...]

    @staticmethod
    def plain(value: float) -> Dimension:
        """A dimension that only its own value matches."""
        return Dimension(value, (value,))


@dataclass
class ProgramSummary:
    """What the comparison reads from one program, whoever wrote it."""

    dimensions: list[Dimension] = field(default_factory=list)
    extrusions: int = 0
    profiles: int = 0
    curves: Counter[str] = field(default_factory=Counter)
    patterns: int | None = 0  # None: not known (a model folder without program.py)
    # the FreeCAD document's sketches and how many of them are fully constrained (0 degrees of
    # freedom); None where no document was made
    sketches: int | None = None
    constrained_sketches: int | None = None


def call_name(node: ast.Call) -> str:
    """The name a call is made by (`Line`, `Mode.ADD`, `sk.sketch`...), as written."""
    return ast.unparse(node.func)


def literal(node: ast.AST, source: Path) -> Any:
    """The constant an argument spells; the designer programs write every number as a literal."""
    try:
        return ast.literal_eval(node)
    except (ValueError, TypeError, SyntaxError) as error:
        raise InputError(source, f"line {getattr(node, 'lineno', '?')}: not a literal: {ast.unparse(node)}") from error


def argument(node: ast.Call, position: int, keyword: str) -> ast.AST | None:
    """A call's argument given by position or by keyword, or None where it is not given."""
    for item in node.keywords:
        if item.arg == keyword:
            return item.value
    return node.args[position] if len(node.args) > position else None


def distance(a: Sequence[float], b: Sequence[float]) -> float:
    """The Euclidean distance of two points (a line's length)."""
    return math.dist([float(v) for v in a], [float(v) for v in b])


def extrusion_span(amounts: Sequence[float]) -> float:
    """How thick extrudes of one sketch by these signed amounts are together: each covers 0..amount
    along the sketch's normal, so a two-sided extrude (along 6, against -0.5) spans 6.5."""
    return max(0.0, *amounts) - min(0.0, *amounts)


@dataclass
class _Extrusion:
    """One extrude operation of the designer: its signed amounts (two for a two-sided one)."""

    amounts: list[float] = field(default_factory=list)
    both: bool = False

    def dimensions(self) -> list[Dimension]:
        """Each amount's |value|, accepting twice it when symmetric and the total when two-sided."""
        total = extrusion_span(self.amounts)
        found = []
        for amount in self.amounts:
            value = abs(amount)
            accepted = {value}
            if self.both:
                accepted.add(2 * value)
            if len(self.amounts) > 1:
                accepted.add(total)
            found.append(Dimension(value, tuple(sorted(accepted))))
        return found


class _DesignerReader(ast.NodeVisitor):
    """Walks a designer program in order, collecting curves, profiles and extrude operations.

    A profile is a `BuildLine` block (closed by `make_face`) or a `Circle` placed in a sketch. An
    extrude that names a sketch already extruded (`extrude(sk.sketch, amount=-0.5)` after
    `extrude(amount=6)`) is the other side of one two-sided operation, not an operation of its own.
    """

    def __init__(self, source: Path) -> None:
        self.source = source
        self.summary = ProgramSummary()
        self.extrusions: list[_Extrusion] = []
        self.in_line = False
        self.sketches = 0
        self.current_sketch: str | None = None
        self.extruded: dict[str, _Extrusion] = {}

    def visit_With(self, node: ast.With) -> None:
        opens_line = False
        for item in node.items:
            expression = item.context_expr
            if not isinstance(expression, ast.Call):
                continue
            name = call_name(expression)
            if name == "BuildLine":
                opens_line = True
            elif name == "BuildSketch":
                self.sketches += 1
                alias = item.optional_vars
                self.current_sketch = alias.id if isinstance(alias, ast.Name) else f"#sketch{self.sketches}"
        for item in node.items:
            self.visit(item.context_expr)
        outer, self.in_line = self.in_line, self.in_line or opens_line
        before = sum(self.summary.curves.values())
        for statement in node.body:
            self.visit(statement)
        self.in_line = outer
        if opens_line and not outer and sum(self.summary.curves.values()) > before:
            self.summary.profiles += 1

    def visit_Call(self, node: ast.Call) -> None:
        name = call_name(node)
        handler = {
            "Line": self._line,
            "CenterArc": self._center_arc,
            "Circle": self._circle,
            "_nurbs_edge": self._spline,
            "extrude": self._extrude,
        }.get(name)
        if handler is not None:
            handler(node)
        self.generic_visit(node)

    def _required(self, node: ast.Call, position: int, keyword: str) -> Any:
        value = argument(node, position, keyword)
        if value is None:
            raise InputError(self.source, f"line {node.lineno}: {call_name(node)} without {keyword!r}")
        return literal(value, self.source)

    def _line(self, node: ast.Call) -> None:
        start, end = self._required(node, 0, "start_point"), self._required(node, 1, "end_point")
        self.summary.curves["line"] += 1
        self.summary.dimensions.append(Dimension.plain(distance(start, end)))

    def _center_arc(self, node: ast.Call) -> None:
        radius = float(self._required(node, 1, "radius"))
        sweep = float(self._required(node, 3, "arc_size"))
        self.summary.curves["circle" if abs(sweep) >= FULL_TURN_DEGREES else "arc"] += 1
        self.summary.dimensions.append(Dimension.plain(abs(radius)))

    def _circle(self, node: ast.Call) -> None:
        radius = float(self._required(node, 0, "radius"))
        self.summary.curves["circle"] += 1
        self.summary.dimensions.append(Dimension.plain(abs(radius)))
        if not self.in_line:
            self.summary.profiles += 1

    def _spline(self, node: ast.Call) -> None:
        self.summary.curves["spline"] += 1

    def _extrude(self, node: ast.Call) -> None:
        target = argument(node, 0, "to_extrude")
        named = isinstance(target, ast.Attribute) and target.attr == "sketch" and isinstance(target.value, ast.Name)
        sketch = target.value.id if named else self.current_sketch  # type: ignore[union-attr]
        amount_node = argument(node, 1, "amount")
        both_node = argument(node, 4, "both")
        amount = None if amount_node is None else float(literal(amount_node, self.source))
        both = bool(literal(both_node, self.source)) if both_node is not None else False
        # Without a named sketch, extrude takes the latest sketch's faces, which the first extrude of
        # them used up: only a named sketch can be extruded a second time.
        operation = self.extruded.get(sketch) if named and sketch is not None else None
        if operation is None:
            operation = _Extrusion()
            self.extrusions.append(operation)
            if sketch is not None:
                self.extruded[sketch] = operation
        if amount is not None:
            operation.amounts.append(amount)
        operation.both = operation.both or both

    def finish(self) -> ProgramSummary:
        """The summary, with the extrude operations' depths among the dimensions."""
        self.summary.extrusions = len(self.extrusions)
        for operation in self.extrusions:
            self.summary.dimensions.extend(operation.dimensions())
        return self.summary


def location_count(node: ast.Call) -> int:
    """How many positions a `Locations(...)` call places: its arguments, or the items of one list."""
    if len(node.args) == 1 and isinstance(node.args[0], (ast.List, ast.Tuple)):
        items = node.args[0].elts
        if items and all(isinstance(item, (ast.List, ast.Tuple, ast.Call)) for item in items):
            return len(items)
    return len(node.args)


def parse_python(path: Path) -> ast.Module:
    """A Python file's syntax tree; a missing or broken file is an InputError naming it."""
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError as error:
        raise InputError(path, "no such file") from error
    except (OSError, UnicodeDecodeError) as error:
        raise InputError(path, f"cannot be read ({error})") from error
    try:
        return ast.parse(text, filename=str(path))
    except SyntaxError as error:
        raise InputError(path, f"not Python: line {error.lineno}: {error.msg}") from error


def read_designer_program(path: str | Path) -> ProgramSummary:
    """The dimensions, extrusions, curves and patterns of a designer's build123d program."""
    source = Path(path)
    tree = parse_python(source)
    reader = _DesignerReader(source)
    reader.visit(tree)
    summary = reader.finish()
    summary.patterns = count_patterns(tree)
    if summary.extrusions == 0:
        raise InputError(source, "no extrude operation: not a sketch-extrude program")
    return summary


def circumradius(a: Sequence[float], b: Sequence[float], c: Sequence[float]) -> float:
    """The radius of the circle through three points (an arc stored as start, mid and end)."""
    ab, bc, ca = distance(a, b), distance(b, c), distance(c, a)
    cross = (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])
    if cross == 0:
        return math.inf  # three points on a line: no finite radius, so no dimension to match
    return ab * bc * ca / (2 * abs(cross))


def our_length_factor(program: dict[str, Any]) -> float:
    """What turns the program's lengths into input units: 1, or the scale for a normalized program."""
    if program.get("units") == "normalized":
        return float(program["normalization"]["scale"])
    return 1.0


def curve_dimension(curve: dict[str, Any]) -> tuple[str, float | None]:
    """A program.json curve's kind (in CURVE_KINDS) and its dimension (None for a B-spline)."""
    kind = curve.get("type")
    if kind == "line":
        return "line", distance(curve["start"], curve["end"])
    if kind == "arc":
        return "arc", circumradius(curve["start"], curve["mid"], curve["end"])
    if kind == "circle":
        return "circle", abs(float(curve["radius"]))
    return "spline", None


def summarize_our_program(program: dict[str, Any], source: Path) -> ProgramSummary:
    """The dimensions (in input units), extrusions, profiles and curves of a program.json document."""
    factor = our_length_factor(program)
    summary = ProgramSummary(patterns=None)
    try:
        for cylinder in program["cylinders"]:
            summary.extrusions += 1
            summary.dimensions.append(Dimension.plain(2 * float(cylinder["half_height"]) * factor))
            for loop in cylinder["loops"]:
                summary.profiles += 1
                for curve in loop["curves"]:
                    kind, value = curve_dimension(curve)
                    summary.curves[kind] += 1
                    if value is not None and math.isfinite(value):
                        summary.dimensions.append(Dimension.plain(value * factor))
    except (KeyError, TypeError, ValueError, IndexError) as error:
        raise InputError(source, f"malformed cylinder or curve ({error!r})") from error
    return summary


def count_patterns(tree: ast.AST) -> int:
    """Pattern locators in a build123d program: PATTERN_CALLS, and Locations of several positions."""
    count = 0
    for node in ast.walk(tree):
        if isinstance(node, ast.Call):
            name = call_name(node)
            if name in PATTERN_CALLS or (name == "Locations" and location_count(node) > 1):
                count += 1
    return count


def read_our_program(folder: Path) -> tuple[ProgramSummary, float]:
    """A model folder's program and the input's largest extent: program.json for the geometry,
    program.py for the patterns (which only the script can carry); without program.py the patterns
    are unknown (None)."""
    source = folder / layout.PROGRAM_JSON
    program = load_program(source)
    summary = summarize_our_program(program, source)
    script = folder / layout.PROGRAM_PY
    if script.exists():
        summary.patterns = count_patterns(parse_python(script))
    summary.sketches, summary.constrained_sketches = sketch_freedom(layout.read_report(folder) or {})
    return summary, largest_extent(program, folder)


def sketch_freedom(report: dict[str, Any]) -> tuple[int | None, int | None]:
    """The FreeCAD sketches report.json lists and how many have no degree of freedom left; (None, None)
    where the report records no document."""
    freecad = report.get("freecad")
    sketches = freecad.get("sketches") if isinstance(freecad, dict) else None
    if not isinstance(sketches, list):
        return None, None
    return len(sketches), sum(1 for sketch in sketches if isinstance(sketch, dict) and sketch.get("dof") == 0)


def largest_extent(program: dict[str, Any], folder: Path) -> float:
    """The input's largest bounding-box side, in input units: program.json's normalization scale,
    or, for a program without one, the input mesh that report.json names, read with trimesh."""
    normalization = program.get("normalization")
    scale = normalization.get("scale") if isinstance(normalization, dict) else None
    if isinstance(scale, (int, float)) and math.isfinite(scale) and scale > 0:
        return float(scale)
    report = layout.read_report(folder) or {}
    mesh_path = report.get("input")
    if isinstance(mesh_path, str) and Path(mesh_path).is_file():
        import trimesh

        lower, upper = trimesh.load(mesh_path, force="mesh").bounds
        return float(max(upper - lower))
    raise InputError(folder / layout.PROGRAM_JSON, "no normalization scale, and no input mesh to measure")
