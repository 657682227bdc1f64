"""The editable program: program.json (plain data), the solid it describes, and program.py.

program.json (version 1):
  {"format": "secad-program", "version": 1, "units": "input" | "normalized",
   "normalization": {"center": [3], "scale": s},
   "cylinders": [{"index": i, "origin": [3], "rotation": [[3], [3], [3]], "quaternion": [w, x, y, z],
                  "half_height": h,
                  "loops": [{"depth": d, "operation": "add" | "cut", "parent": j | null, "curves": [...]}],
                  "relations": [{"type": t, "curves": [[loop, curve], ...]}, ...]}],         (optional)
   "boolean": "union" | {"operation": "union" | "difference", "operands": [i | {...}, ...]},
   "trim": {"min": [3], "max": [3]}}                                                   (optional)
"boolean" is "union" (the union of every cylinder, what `secad convert` writes) or a tree whose leaves
are cylinder indices, each cylinder exactly once: a union fuses its operands, a difference cuts every
later operand from the first (`secad edit --difference`). The root of a tree is a union.
"trim", when present, is an axis-aligned box (world coordinates, in `units`) that the combined solid is
intersected with as the last operation: `secad convert` writes the input's bounding box grown by a
voxel, because the network only ever saw samples inside it and an extrusion is free to run on past it.
Every length (origins, curve coordinates, half heights) is in `units`. The rows of `rotation` are the
sketch plane's x axis, y axis and normal in world coordinates (the box -> world map is
x = origin + rotation^T (u, v, w)); `quaternion` is the same rotation in the ShapeField convention.
Loops of even depth add material and odd ones cut it; `parent` is the position of the enclosing loop
in the same list. Curve dicts are described in secad.cad.curves. #P is the total number of loops.
"relations", when present, are the sketch's design intent, each naming curves by [loop position,
curve position]: "horizontal" and "vertical" (one line, in sketch coordinates), "parallel",
"perpendicular" and "equal_length" (two lines), "tangent" (two curves meeting at a joint, not both
lines), "equal_radius" and "concentric" (two or more arcs or circles). Endpoint coincidence is implied
by loop order (a curve ends where the next starts, and the loop closes), so it is not listed.
"""

from __future__ import annotations

import ast
import json
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from secad.cad.curves import Curve

PROGRAM_FORMAT = "secad-program"
PROGRAM_VERSION = 1


def count_primitives(program: dict[str, Any]) -> int:
    """#P: extruded loops over all cylinders."""
    return sum(len(cylinder["loops"]) for cylinder in program["cylinders"])


def scale_curve(curve: Curve, factor: float) -> Curve:
    kind = curve["type"]
    scaled = dict(curve)
    if kind == "line":
        scaled["start"] = [c * factor for c in curve["start"]]
        scaled["end"] = [c * factor for c in curve["end"]]
    elif kind == "arc":
        for key in ("start", "mid", "end"):
            scaled[key] = [c * factor for c in curve[key]]
    elif kind == "circle":
        scaled["center"] = [c * factor for c in curve["center"]]
        scaled["radius"] = curve["radius"] * factor
    elif kind == "bspline":
        scaled["control_points"] = [[c * factor for c in point] for point in curve["control_points"]]
    else:
        raise ValueError(f"unknown curve type {kind!r}")
    return scaled


def length_decimals(scale: float) -> int:
    """Decimals that keep lengths to about a millionth of the shape's size."""
    return max(0, 6 - math.ceil(math.log10(max(scale, 1e-12))))


def _round(value: Any, decimals: int) -> Any:
    if isinstance(value, float):
        rounded = round(value, decimals)
        return 0.0 if rounded == 0 else rounded  # no "-0.0" in the program
    if isinstance(value, list):
        return [_round(item, decimals) for item in value]
    return value


def round_program(program: dict[str, Any]) -> dict[str, Any]:
    """The program with readable numbers: lengths to about 1e-6 of the shape's size, directions and
    knots to 1e-9. Shared vertices stay shared, since equal numbers round equally."""
    scale = float(program["normalization"]["scale"]) if program["units"] == "input" else 1.0
    decimals = length_decimals(scale)
    rounded = dict(program)
    rounded["cylinders"] = []
    for cylinder in program["cylinders"]:
        entry = dict(cylinder)
        entry["origin"] = _round([float(v) for v in cylinder["origin"]], decimals)
        entry["rotation"] = _round([[float(v) for v in row] for row in cylinder["rotation"]], 9)
        entry["quaternion"] = _round([float(v) for v in cylinder["quaternion"]], 9)
        entry["half_height"] = _round(float(cylinder["half_height"]), decimals)
        entry["loops"] = []
        for loop in cylinder["loops"]:
            curves = []
            for curve in loop["curves"]:
                rounded_curve = {key: _round(value, decimals) for key, value in curve.items()}
                if curve["type"] == "bspline":
                    rounded_curve["knots"] = _round([float(k) for k in curve["knots"]], 9)
                curves.append(rounded_curve)
            entry["loops"].append({**loop, "curves": curves})
        rounded["cylinders"].append(entry)
    if "trim" in program:
        rounded["trim"] = {key: _round([float(v) for v in program["trim"][key]], decimals) for key in ("min", "max")}
    return rounded


def validate_program(program: object, source: str = "program") -> dict[str, Any]:
    """Check the structure of a program dict; raise InputError naming what is wrong."""
    from secad.errors import InputError

    if not isinstance(program, dict) or program.get("format") != PROGRAM_FORMAT:
        raise InputError(source, f"not a {PROGRAM_FORMAT} document")
    if program.get("version") != PROGRAM_VERSION:
        raise InputError(source, f"program version {program.get('version')!r}, this secad reads {PROGRAM_VERSION}")
    cylinders = program.get("cylinders")
    if not isinstance(cylinders, list):
        raise InputError(source, "'cylinders' is missing or not a list")
    kinds = ("line", "arc", "circle", "bspline")  # a tuple: a hostile list-valued "type" is unhashable
    for position, cylinder in enumerate(cylinders):
        if not isinstance(cylinder, dict):
            raise InputError(source, f"cylinder {position} is not an object")
        index = cylinder.get("index", position)
        if not isinstance(index, int) or isinstance(index, bool):
            raise InputError(source, f"cylinder {position} 'index' must be a whole number, not {index!r}")
        for key in ("origin", "rotation", "half_height", "loops"):
            if key not in cylinder:
                raise InputError(source, f"cylinder {position} has no {key!r}")
        # Nothing non-finite may reach OpenCascade: NaN or inf placements crash or hang its checks.
        _require_finite(cylinder["origin"], (3,), f"cylinder {position} 'origin'", source)
        _require_finite(cylinder["rotation"], (3, 3), f"cylinder {position} 'rotation'", source)
        _require_finite(cylinder["half_height"], (), f"cylinder {position} 'half_height'", source)
        if "quaternion" in cylinder:
            _require_finite(cylinder["quaternion"], (4,), f"cylinder {position} 'quaternion'", source)
        loops = cylinder["loops"]
        if not isinstance(loops, list):
            raise InputError(source, f"cylinder {position} 'loops' is not a list")
        for loop_position, loop in enumerate(loops):
            where = f"cylinder {position} loop {loop_position}"
            if not isinstance(loop, dict):
                raise InputError(source, f"{where} is not an object")
            curves = loop.get("curves")
            if not isinstance(curves, list) or not curves or any(
                not isinstance(curve, dict) or curve.get("type") not in kinds for curve in curves
            ):
                raise InputError(source, f"{where}: missing or unknown curves")
            depth = loop.get("depth")
            if not isinstance(depth, int) or isinstance(depth, bool) or depth < 0:
                raise InputError(source, f"{where}: 'depth' must be a non-negative whole number")
            parent = loop.get("parent")
            if depth % 2 == 1 and (not isinstance(parent, int) or not 0 <= parent < len(loops)):
                raise InputError(source, f"{where}: a hole needs its parent loop")
        if "relations" in cylinder:
            _validate_relations(cylinder["relations"], loops, f"cylinder {position}", source)
    if "trim" in program:
        trim = program["trim"]
        if not isinstance(trim, dict) or "min" not in trim or "max" not in trim:
            raise InputError(source, "'trim' must be an object with 'min' and 'max' corners")
        _require_finite(trim["min"], (3,), "trim 'min'", source)
        _require_finite(trim["max"], (3,), "trim 'max'", source)
        if not all(low < high for low, high in zip(trim["min"], trim["max"], strict=True)):
            raise InputError(source, f"trim box {trim['min']} -> {trim['max']} is empty")
    if "boolean" in program:
        indices = [int(cylinder.get("index", position)) for position, cylinder in enumerate(cylinders)]
        if len(set(indices)) != len(indices):
            raise InputError(source, "two cylinders share an index")
        _validate_tree(program["boolean"], set(indices), source)
    return program


# Sketch relations among a cylinder's curves (the FreeCAD export turns them into constraints): the
# number of curves each takes (None: two or more) and the curve types it applies to.
RELATION_KINDS: dict[str, tuple[int | None, tuple[str, ...]]] = {
    "horizontal": (1, ("line",)),
    "vertical": (1, ("line",)),
    "parallel": (2, ("line",)),
    "perpendicular": (2, ("line",)),
    "equal_length": (2, ("line",)),
    "tangent": (2, ("line", "arc", "circle", "bspline")),
    "equal_radius": (None, ("arc", "circle")),
    "concentric": (None, ("arc", "circle")),
}


def _validate_relations(relations: object, loops: list[Any], where: str, source: str) -> None:
    """Each relation names a known type and [loop, curve] pairs of curves of the kinds it relates."""
    from secad.errors import InputError

    if not isinstance(relations, list):
        raise InputError(source, f"{where} 'relations' is not a list")
    for number, relation in enumerate(relations):
        label = f"{where} relation {number}"
        if not isinstance(relation, dict) or not isinstance(relation.get("type"), str):
            raise InputError(source, f"{label} is not an object with a 'type'")
        kind = relation["type"]
        if kind not in RELATION_KINDS:
            raise InputError(source, f"{label}: unknown type {kind!r} (one of {', '.join(RELATION_KINDS)})")
        members = relation.get("curves")
        count, types = RELATION_KINDS[kind]
        if not isinstance(members, list) or (len(members) != count if count else len(members) < 2):
            raise InputError(source, f"{label}: {kind} takes {count or 'two or more'} curves")
        for member in members:
            if not (
                isinstance(member, list)
                and len(member) == 2
                and all(isinstance(i, int) and not isinstance(i, bool) for i in member)
                and 0 <= member[0] < len(loops)
                and 0 <= member[1] < len(loops[member[0]]["curves"])
            ):
                raise InputError(source, f"{label}: {member!r} is not a [loop, curve] pair of this cylinder")
            curve_type = loops[member[0]]["curves"][member[1]]["type"]
            if curve_type not in types:
                raise InputError(source, f"{label}: {kind} does not apply to a {curve_type}")
        if kind == "tangent" and all(loops[m[0]]["curves"][m[1]]["type"] == "line" for m in members):
            raise InputError(source, f"{label}: two lines cannot be tangent")


def _require_finite(value: object, shape: tuple[int, ...], what: str, source: str) -> None:
    from secad.errors import InputError

    try:
        array = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(source, f"{what} is not a number array of shape {shape}") from None
    if array.shape != shape:
        raise InputError(source, f"{what} has shape {array.shape}, expected {shape}")
    if not np.isfinite(array).all():
        raise InputError(source, f"{what} holds NaN or infinite numbers")


BOOLEAN_OPERATIONS = ("union", "difference")


def boolean_tree(program: dict[str, Any]) -> dict[str, Any]:
    """The program's boolean structure as a tree: "union" (or none) is the union of every cylinder."""
    boolean = program.get("boolean", "union")
    if boolean == "union":
        return {
            "operation": "union",
            "operands": [int(c.get("index", position)) for position, c in enumerate(program["cylinders"])],
        }
    return boolean


def tree_leaves(node: int | dict[str, Any]) -> list[int]:
    """The cylinder indices in a boolean (sub)tree, in order."""
    if isinstance(node, int):
        return [node]
    return [leaf for operand in node["operands"] for leaf in tree_leaves(operand)]


def _validate_tree(boolean: object, indices: set[int], source: str) -> None:
    from secad.errors import InputError

    if boolean == "union":
        return
    if not isinstance(boolean, dict) or boolean.get("operation") != "union":
        raise InputError(source, "'boolean' is neither \"union\" nor a tree whose root is a union")

    def check(node: object) -> None:
        if isinstance(node, bool) or not isinstance(node, int | dict):
            raise InputError(source, f"boolean tree: {node!r} is neither a cylinder index nor an operation")
        if isinstance(node, dict):
            operation, operands = node.get("operation"), node.get("operands")
            if operation not in BOOLEAN_OPERATIONS or not isinstance(operands, list):
                raise InputError(source, f"boolean tree: {node!r} is not a union or difference with operands")
            if not operands or (operation == "difference" and len(operands) < 2):
                raise InputError(source, f"boolean tree: a {operation} without enough operands")
            for operand in operands:
                check(operand)

    check(boolean)
    leaves = tree_leaves(boolean)  # type: ignore[arg-type]
    if sorted(leaves) != sorted(indices):
        raise InputError(source, "the boolean tree must name every cylinder index exactly once")


_NUMBER_LIST = re.compile(r"\[\s*([-+0-9.eE,\s]*?)\s*\]")


def program_json(program: dict[str, Any]) -> str:
    """program.json text: indented, with each list of numbers (a point, a row) on one line."""
    text = json.dumps(program, indent=1)
    return _NUMBER_LIST.sub(lambda match: "[" + " ".join(match.group(1).split()) + "]", text) + "\n"


def load_program(path: str | Path) -> dict[str, Any]:
    from secad.errors import InputError

    try:
        program = json.loads(Path(path).read_text())
    except FileNotFoundError as error:
        raise InputError(path, "no such file") from error
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
        raise InputError(path, f"not a readable JSON program ({error})") from error
    return validate_program(program, str(path))


# -------------------------------------------------------------------------------------------- building


@dataclass
class CylinderFailure:
    index: int  # the cylinder's "index" in the program (its position among the network's cylinders)
    stage: str  # "build", "check", "union" or "difference"
    reason: str

    def as_dict(self) -> dict[str, Any]:
        return {"index": self.index, "stage": self.stage, "reason": self.reason}


@dataclass
class BuiltSolid:
    """The union of the cylinders that built, and what happened to the others."""

    shape: Any  # TopoDS_Shape of the union, or None when no cylinder built
    cylinder_shapes: dict[int, Any] = field(default_factory=dict)  # cylinder index -> its TopoDS_Shape
    failures: list[CylinderFailure] = field(default_factory=list)
    valid: bool = False
    problems: list[str] = field(default_factory=list)  # what BRepCheck says about the union, if invalid
    trim_failure: str | None = None  # why the program's trim box was not applied (the solid is untrimmed)
    unmeshable: list[int] = field(default_factory=list)  # cylinders with faces the mesher cannot fill

    def volume(self) -> float:
        from secad.cad import brep

        return brep.volume(self.shape) if self.shape is not None else 0.0


def trim_report(program: dict[str, Any], built: BuiltSolid) -> dict[str, Any]:
    """report.json's "trim": the box (in the program's units, None without one), whether the solid was
    trimmed to it, and why not if it was not."""
    box = program.get("trim")
    return {"box": box, "applied": box is not None and built.trim_failure is None, "failure": built.trim_failure}


def make_curve(curve: Curve) -> Any:
    from secad.cad import brep

    kind = curve["type"]
    if kind == "line":
        return brep.line(curve["start"], curve["end"])
    if kind == "arc":
        return brep.arc(curve["start"], curve["mid"], curve["end"])
    if kind == "circle":
        return brep.circle(curve["center"], curve["radius"])
    if kind == "bspline":
        return brep.bspline(
            curve["degree"], curve["knots"], curve["multiplicities"], curve["control_points"], curve["periodic"]
        )
    raise brep.BrepError(f"unknown curve type {kind!r}")


def build_cylinder(cylinder: dict[str, Any]) -> Any:
    """The TopoDS_Shape of one cylinder: each even-depth loop a face with its odd-depth children as
    holes, extruded from -h to +h and placed on the cylinder's plane."""
    from secad.cad import brep

    loops = cylinder["loops"]
    wires = [brep.loop([make_curve(curve) for curve in loop["curves"]]) for loop in loops]
    faces = []
    for position, loop in enumerate(loops):
        if loop["depth"] % 2 == 0:
            holes = [wires[j] for j, other in enumerate(loops) if other.get("parent") == position]
            faces.append(brep.profile(wires[position], holes))
    return brep.cylinder(cylinder["origin"], cylinder["rotation"], cylinder["half_height"], faces)


def build_solid(program: dict[str, Any]) -> BuiltSolid:
    """Build a program's solid: its cylinders combined by its boolean tree (by default their union).
    A cylinder that cannot be built, is invalid after one ShapeFix pass, or whose union (or, as a
    tool, difference) with the others fails, is left out and reported; this never raises for bad
    geometry."""
    from secad.cad import brep

    built = BuiltSolid(shape=None)
    built_shapes: dict[int, Any] = {}
    for position, cylinder in enumerate(program["cylinders"]):
        index = int(cylinder.get("index", position))
        try:
            shape = build_cylinder(cylinder)
        except Exception as error:  # OpenCascade raises its own exception types for bad geometry
            built.failures.append(CylinderFailure(index, "build", _describe(error)))
            continue
        shape, found = brep.checked(shape)
        if found:
            built.failures.append(CylinderFailure(index, "check", "; ".join(found)))
            continue
        built_shapes[index] = shape
    built.shape, parts = _evaluate(boolean_tree(program), built_shapes, built)
    if built.shape is not None and "trim" in program:
        lower, upper = program["trim"]["min"], program["trim"]["max"]
        built.shape, built.trim_failure = brep.trimmed(built.shape, lower, upper)
        if built.trim_failure is None:  # the per-cylinder parts (the GLB's) are shown trimmed as well
            # (unchecked: they are only shown, and the check costs a second per part on large models)
            parts = {index: brep.trimmed(part, lower, upper, check=False)[0] for index, part in parts.items()}
    built.cylinder_shapes = parts
    if built.shape is not None:
        built.problems = brep.problems(built.shape)
        if not built.problems:
            # a face the mesher cannot fill leaves no STL (and a hole in any viewer's mesh); then say
            # which cylinders hold such faces of their own, so the converter can refit their curves
            size = brep.diagonal(built.shape)
            unmeshed = brep.untriangulated_faces(built.shape, size)
            if unmeshed:
                built.problems = [f"OpenCascade cannot triangulate {unmeshed} face{'s' if unmeshed > 1 else ''}"]
                built.unmeshable = [i for i, shape in built_shapes.items() if brep.untriangulated_faces(shape, size)]
        built.valid = not built.problems
    else:
        built.problems = ["no cylinder could be built"]
    return built


def _evaluate(
    node: int | dict[str, Any], shapes: dict[int, Any], built: BuiltSolid
) -> tuple[Any, dict[int, Any]]:
    """The shape of a boolean (sub)tree and, per cylinder in it, the part of the cylinder that the
    result keeps (the GLB shows those, so a cut cylinder shows cut and a tool does not show)."""
    from secad.cad import brep

    if isinstance(node, int):
        shape = shapes.get(node)
        return shape, ({node: shape} if shape is not None else {})
    results = [_evaluate(operand, shapes, built) for operand in node["operands"]]
    if node["operation"] == "union":
        try:
            union, skipped = brep.union([shape for shape, _ in results])
        except Exception as error:  # OpenCascade's own exception types
            first = next((position for position, (shape, _) in enumerate(results) if shape is not None), 0)
            union = results[first][0] if results else None
            skipped = {position: _describe(error) for position in range(first + 1, len(results))}
        parts: dict[int, Any] = {}
        for position, (_, operand_parts) in enumerate(results):
            if position in skipped:
                built.failures += [CylinderFailure(index, "union", skipped[position]) for index in operand_parts]
            else:
                parts.update(operand_parts)
        return union, parts
    model, parts = results[0]
    for tool, tool_parts in results[1:]:
        if model is None or tool is None:
            continue  # a missing base or tool is already reported as a failure of its cylinder
        try:
            difference, found = brep.checked(brep.cut(model, tool))
        except Exception as error:
            found = [_describe(error)]
        if found:
            built.failures += [
                CylinderFailure(index, "difference", "; ".join(found)) for index in tool_parts
            ]
            continue
        model = difference
        kept = {}
        for index, part in parts.items():
            try:
                remainder = brep.cut(part, tool)
            except Exception:  # only the per-cylinder display suffers: show the part uncut
                remainder = part
            if solids_of(remainder):  # a part wholly inside the tool is gone from the model
                kept[index] = remainder
        parts = kept
    return model, parts


def _describe(error: BaseException) -> str:
    message = str(error).strip()
    return f"{type(error).__name__}: {message}" if message else type(error).__name__


# ---------------------------------------------------------------------------------------- program.py


def _number(value: float) -> str:
    text = repr(float(value))
    return "0.0" if text == "-0.0" else text


def _point(point: Any) -> str:
    return "(" + ", ".join(_number(v) for v in point) + ")"


def _curve_call(curve: Curve) -> str:
    kind = curve["type"]
    if kind == "line":
        return f"line({_point(curve['start'])}, {_point(curve['end'])})"
    if kind == "arc":
        return f"arc({_point(curve['start'])}, {_point(curve['mid'])}, {_point(curve['end'])})"
    if kind == "circle":
        return f"circle({_point(curve['center'])}, {_number(curve['radius'])})"
    knots = ", ".join(_number(k) for k in curve["knots"])
    multiplicities = ", ".join(str(int(m)) for m in curve["multiplicities"])
    poles = ",\n                ".join(_point(p) for p in curve["control_points"])
    return (
        f"bspline(\n            degree={int(curve['degree'])},\n            knots=[{knots}],\n"
        f"            multiplicities=[{multiplicities}],\n            control_points=[\n"
        f"                {poles},\n            ],\n            periodic={bool(curve['periodic'])},\n        )"
    )


def render_script(program: dict[str, Any], title: str = "") -> str:
    """The source of program.py: the B-rep helpers (secad.cad.brep, verbatim) and one function per
    cylinder with its numbers written out."""
    brep_source = (Path(__file__).with_name("brep.py")).read_text()
    brep_docstring = ast.parse(brep_source).body[0]
    brep_body = "\n".join(brep_source.splitlines()[brep_docstring.end_lineno :]).strip()
    units = program["units"]
    normalization = program["normalization"]
    lines = [
        "#!/usr/bin/env python3",
        f"# program.py: the sketch-extrude model{f' of {title}' if title else ''}, written by `secad convert`.",
        "# Edit any number below and run:  python program.py [OUT.step]",
        "# It rebuilds the solid with build123d's OpenCascade, writes OUT.step (default: program.step",
        "# beside this file) and prints the volume.",
        f"# Units: {units}"
        + (
            f" (normalized = (input - {normalization['center']}) / {normalization['scale']})"
            if units == "input"
            else f" (input = normalized * {normalization['scale']} + {normalization['center']})"
        ),
        "# Each cylinder: a sketch on a plane (origin; rows of `rotation` = sketch x axis, sketch y",
        "# axis, extrusion direction), extruded from -half_height to +half_height. Even-depth loops add,",
        "# odd-depth loops cut holes; the model is the union of the cylinders, trimmed to TRIM if set.",
        '"""A sketch-extrude CAD model; rebuild it with `python program.py [OUT.step]`."""',
        "",
        brep_body,
        "",
        "",
        "# " + "-" * 90 + " the model",
        "",
    ]
    function_names = []
    for cylinder in program["cylinders"]:
        index = int(cylinder["index"])
        name = f"cylinder_{index}"
        function_names.append(name)
        loops = cylinder["loops"]
        lines.append("")
        lines.append(f"def {name}() -> TopoDS_Shape:")
        lines.append(f'    """Cylinder {index}: {len(loops)} loop{"s" if len(loops) != 1 else ""}."""')
        lines.append(f"    origin = {_point(cylinder['origin'])}")
        rows = [_point(row) for row in cylinder["rotation"]]
        lines.append("    rotation = (")
        lines.append(f"        {rows[0]},  # sketch x axis")
        lines.append(f"        {rows[1]},  # sketch y axis")
        lines.append(f"        {rows[2]},  # extrusion direction")
        lines.append("    )")
        lines.append(f"    half_height = {_number(cylinder['half_height'])}")
        for position, loop in enumerate(loops):
            role = "add" if loop["depth"] % 2 == 0 else f"cut from loop_{loop.get('parent')}"
            lines.append(f"    # loop {position}: depth {loop['depth']}, {role}")
            lines.append(f"    loop_{position} = loop([")
            for curve in loop["curves"]:
                lines.append(f"        {_curve_call(curve)},")
            lines.append("    ])")
        profiles = []
        for position, loop in enumerate(loops):
            if loop["depth"] % 2 == 0:
                holes = [f"loop_{j}" for j, other in enumerate(loops) if other.get("parent") == position]
                profiles.append(f"profile(loop_{position}, [{', '.join(holes)}])")
        lines.append(f"    profiles = [{', '.join(profiles)}]")
        lines.append("    return cylinder(origin, rotation, half_height, profiles)")
        lines.append("")
    lines.append("")
    lines.append(f"CYLINDERS = [{', '.join(function_names)}]")
    if program.get("boolean", "union") == "union":
        lines.append("MODEL = (\"union\", CYLINDERS)  # the union of every cylinder")
    else:
        lines.append("# how the cylinders combine: (\"union\", [...]) fuses them,")
        lines.append("# (\"difference\", [a, b, ...]) cuts b, ... from a")
        lines.append(f"MODEL = {_tree_source(program['boolean'])}")
    if "trim" in program:
        lines.append("# the box the model is trimmed to, (lower corner, upper corner): the input's bounding box")
        lines.append(f"TRIM = ({_point(program['trim']['min'])}, {_point(program['trim']['max'])})")
    else:
        lines.append("TRIM = None  # or ((x0, y0, z0), (x1, y1, z1)): keep only what lies inside that box")
    lines.append("")
    lines.append(_SCRIPT_MAIN)
    return "\n".join(lines) + "\n"


def _tree_source(node: int | dict[str, Any]) -> str:
    if isinstance(node, int):
        return f"cylinder_{node}"
    operands = ", ".join(_tree_source(operand) for operand in node["operands"])
    return f'("{node["operation"]}", [{operands}])'


_SCRIPT_MAIN = '''
def evaluate(node) -> TopoDS_Shape | None:
    """A cylinder function: build and check it (one ShapeFix pass if needed). ("union", operands):
    fuse them. ("difference", operands): cut the later ones from the first. Says what is left out."""
    if callable(node):
        try:
            shape, found = checked(node())
        except Exception as error:
            print(f"{node.__name__}: could not be built ({error})", file=sys.stderr)
            return None
        if found:
            print(f"{node.__name__}: left out, " + "; ".join(found), file=sys.stderr)
            return None
        return shape
    operation, operands = node
    shapes = [evaluate(operand) for operand in operands]
    if operation == "union":
        model, skipped = union(shapes)
        for position, reason in skipped.items():
            print(f"operand at position {position}: left out of the union, {reason}", file=sys.stderr)
        return model
    model = shapes[0]
    for position, tool in enumerate(shapes[1:], start=1):
        if model is None or tool is None:
            continue
        try:
            difference, found = checked(cut(model, tool))
        except Exception as error:
            found = [str(error)]
        if found:
            print(f"operand at position {position}: not cut, " + "; ".join(found), file=sys.stderr)
            continue
        model = difference
    return model


def build_model() -> TopoDS_Shape:
    """Build the cylinders, combine them as MODEL says and trim to TRIM; fail unless that is a valid solid."""
    model = evaluate(MODEL)
    if model is None:
        raise SystemExit("no cylinder could be built")
    if TRIM is not None:
        model, reason = trimmed(model, *TRIM)
        if reason is not None:
            print(f"not trimmed: {reason}", file=sys.stderr)
    found = problems(model)
    if found:
        raise SystemExit("the model is not a valid solid: " + "; ".join(found))
    return model


def main(argv: list[str]) -> int:
    import build123d
    from OCP.TopoDS import TopoDS

    target = Path(argv[1]) if len(argv) > 1 else Path(__file__).with_name("program.step")
    model = build_model()
    solids = []
    explorer = TopExp_Explorer(model, TopAbs_SOLID)
    while explorer.More():
        solids.append(build123d.Solid(TopoDS.Solid(explorer.Current())))
        explorer.Next()
    part = solids[0] if len(solids) == 1 else build123d.Compound(solids)
    build123d.export_step(part, str(target))
    if step_needs_reversing(part.wrapped, str(target)):  # OpenCascade's writer came out inside-out
        build123d.export_step(type(part)(part.wrapped.Reversed()), str(target))
    print(f"wrote {target}")
    print(f"volume {volume(model):.9g}")
    return 0


if __name__ == "__main__":
    import sys
    from pathlib import Path

    sys.exit(main(sys.argv))
'''


def solids_of(shape: Any) -> list[Any]:
    """The TopoDS_Solids in a shape."""
    from OCP.TopAbs import TopAbs_SOLID
    from OCP.TopExp import TopExp_Explorer
    from OCP.TopoDS import TopoDS

    found = []
    explorer = TopExp_Explorer(shape, TopAbs_SOLID)
    while explorer.More():
        found.append(TopoDS.Solid(explorer.Current()))
        explorer.Next()
    return found


def as_build123d(shape: Any) -> Any:
    """A build123d Solid (or Compound of Solids) for a TopoDS shape, for the exporters."""
    import build123d

    solids = [build123d.Solid(solid) for solid in solids_of(shape)]
    return solids[0] if len(solids) == 1 else build123d.Compound(solids)


def program_from_arrays(
    cylinders: list[dict[str, Any]],
    center: np.ndarray,
    scale: float,
    normalized: bool,
    trim: np.ndarray | None = None,
) -> dict[str, Any]:
    """Assemble a program from cylinders in normalized units (origin, rotation, quaternion,
    half_height, loops with curves in normalized sketch coordinates) and an optional (2, 3) trim box
    (lower and upper corner, normalized), mapped to input units unless `normalized`, with rounded
    numbers."""
    entries = []
    for cylinder in cylinders:
        factor = 1.0 if normalized else float(scale)
        shift = np.zeros(3) if normalized else np.asarray(center, dtype=np.float64)
        entries.append(
            {
                "index": int(cylinder["index"]),
                "origin": (np.asarray(cylinder["origin"], dtype=np.float64) * factor + shift).tolist(),
                "rotation": np.asarray(cylinder["rotation"], dtype=np.float64).tolist(),
                "quaternion": np.asarray(cylinder["quaternion"], dtype=np.float64).tolist(),
                "half_height": float(cylinder["half_height"]) * factor,
                "loops": [
                    {
                        "depth": int(loop["depth"]),
                        "operation": "add" if loop["depth"] % 2 == 0 else "cut",
                        "parent": loop["parent"],
                        "curves": [scale_curve(curve, factor) for curve in loop["curves"]],
                    }
                    for loop in cylinder["loops"]
                ],
            }
        )
    program = {
        "format": PROGRAM_FORMAT,
        "version": PROGRAM_VERSION,
        "units": "normalized" if normalized else "input",
        "normalization": {"center": np.asarray(center, dtype=np.float64).tolist(), "scale": float(scale)},
        "cylinders": entries,
        "boolean": "union",
    }
    if trim is not None:
        factor = 1.0 if normalized else float(scale)
        shift = np.zeros(3) if normalized else np.asarray(center, dtype=np.float64)
        corners = np.asarray(trim, dtype=np.float64) * factor + shift
        program["trim"] = {"min": corners[0].tolist(), "max": corners[1].tolist()}
    return round_program(program)
