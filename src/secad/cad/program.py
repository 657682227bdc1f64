"""The editable program: program.json, its schema, validation, rounding and reading.

program.json (version 1):
  {"format": "secad-program", "version": 1, "units": "input" | "normalized",
   "normalization": {"center": [3], "scale": s},
   "cylinders": [{"index": i, "origin": [3], "rotation": [[3], [3], [3]], "quaternion": [w, x, y, z],
                  "half_height": h, "taper": degrees,                                    (optional)
                  "loops": [{"depth": d, "operation": "add" | "cut", "parent": j | null, "curves": [...]}],
                  "relations": [{"type": t, "curves": [[loop, curve], ...]}, ...]}],         (optional)
   "boolean": "union" | {"operation": "union" | "difference", "operands": [i | {...}, ...]},
   "trim": {"min": [3], "max": [3]},                                                   (optional)
   "edge_blends": [{"operation": "fillet" | "chamfer", "size": s, "edges": [[3], ...]}]}  (optional)
"boolean" is "union" (the union of every cylinder) or a tree whose leaves are cylinder indices, each
cylinder exactly once: a union fuses its operands, a difference cuts every later operand from the
first. The root of a tree is a union.
"trim", when present, is an axis-aligned box (world coordinates, in `units`) that the combined solid is
intersected with as the last operation: the conversion writes the input's bounding box grown by a
small margin, because the network only ever saw samples inside it and an extrusion is free to run on
past it.
Every length (origins, curve coordinates, half heights) is in `units`. The rows of `rotation` are the
sketch plane's x axis, y axis and normal in world coordinates (the box -> world map is
x = origin + rotation^T (u, v, w)); `quaternion` is the same rotation in the ShapeField convention.
Loops of even depth add material and odd ones cut it; `parent` is the position of the enclosing loop
in the same list. Curve dicts are described in secad.cad.curves. #P is the total number of loops.
"taper", when present and not 0, drafts the cylinder's walls by that many degrees: the sketch (at -h)
is extruded to +h while the outline of its material moves inward by tan(taper) per unit of height (a
positive taper shrinks the material, a negative one grows it: even-depth loops move inward and
odd-depth ones outward, corners stay sharp), as build123d's `extrude(taper=...)` and a tapered
FreeCAD Pad make it; |taper| < 90.
"edge_blends", when present, are fillets (radius `size`) and chamfers (`size` on both faces) of the
combined, trimmed solid's edges, made in order; each edge is named by a point on it ("edges", world
coordinates in `units`), and the edge nearest that point is blended.
"relations", when present, are the sketch's design intent, each naming curves by [loop position,
curve position]: "horizontal" and "vertical" (one line, in sketch coordinates), "parallel",
"perpendicular" and "equal_length" (two lines), "tangent" (two curves meeting at a joint, not both
lines), "equal_radius" and "concentric" (two or more arcs or circles). Endpoint coincidence is implied
by loop order (a curve ends where the next starts, and the loop closes), so it is not listed.
"""

from __future__ import annotations

import json
import math
import re
from pathlib import Path
from typing import Any

import numpy as np
from shapely.geometry import LinearRing

from secad.cad.circles import welded_circles
from secad.cad.curves import CURVE_KINDS, scale_curve
from secad.errors import InputError

PROGRAM_FORMAT = "secad-program"
PROGRAM_VERSION = 1


def count_primitives(program: dict[str, Any]) -> int:
    """#P: extruded loops over all cylinders."""
    return sum(len(cylinder["loops"]) for cylinder in program["cylinders"])


def length_decimals(scale: float) -> int:
    """Decimals that keep lengths to about a millionth of the shape's size."""
    return max(0, 6 - math.ceil(math.log10(max(scale, 1e-12))))


# A number that a few more decimals than length_decimals write exactly (to float noise) is written
# with them: a typed value such as 0.15875 (1/16 inch in cm) on a part of 91 keeps its last digits,
# while a fitted one is rounded as before (the rounding merges points that differ by float noise,
# which OpenCascade would otherwise have to mesh as slivers).
EXACT_EXTRA_DECIMALS = 3


def _round(value: Any, decimals: int) -> Any:
    if isinstance(value, float):
        finer = round(value, decimals + EXACT_EXTRA_DECIMALS)
        rounded = finer if abs(finer - value) <= 1e-12 * max(1.0, abs(value)) else round(value, decimals)
        return 0.0 if rounded == 0 else rounded  # no "-0.0" in the program
    if isinstance(value, list):
        return [_round(item, decimals) for item in value]
    return value


def _flat(arc: dict[str, Any], step: float) -> bool:
    """Whether the arc's middle lies within `step` (the rounding's) of its chord: the rounding then
    sets which way and how far it bends (OpenCascade finds three points that lie on one line to about
    1e-10 no arc at all), so it is written as its chord."""
    start, mid, end = (np.asarray(arc[key], dtype=np.float64) for key in ("start", "mid", "end"))
    chord = end - start
    length = float(np.linalg.norm(chord))
    if length == 0.0:
        return False  # a closed arc is no chord
    offset = mid - start
    along = float(offset @ chord) / length**2
    return 0.0 < along < 1.0 and abs(float(chord[0] * offset[1] - chord[1] * offset[0])) / length <= step


def _crossed_by_rounding(curves: list[dict[str, Any]], rounded: list[dict[str, Any]]) -> bool:
    """Whether a loop of lines that is a simple ring crosses or touches itself once rounded."""
    if len(curves) < 3 or any(curve["type"] != "line" for curve in curves):
        return False
    ring = LinearRing([curve["start"] for curve in rounded])
    return not ring.is_simple and LinearRing([curve["start"] for curve in curves]).is_simple


# Circles of one plane direction whose centres and radii agree within this share of the shape's
# size are one circle (secad.cad.circles): rounding an arc's three points moves its circle by many
# times the rounding, and cylinders that nearly coincide leave faces no mesher can fill.
SHARED_CIRCLE_SHARE = 1e-4


# a taper angle is written to a millionth of a degree: its walls then move less than 1e-8 of the
# height against the unrounded angle
TAPER_DECIMALS = 6


def taper_offset(cylinder: dict[str, Any]) -> float:
    """How far the outline of the cylinder's material moves outward from its sketch (at -h) to its top
    (at +h): -2 h tan(taper); 0 for an upright cylinder."""
    return -2.0 * float(cylinder["half_height"]) * math.tan(math.radians(float(cylinder.get("taper", 0.0))))


def round_program(program: dict[str, Any]) -> dict[str, Any]:
    """The program with readable numbers: lengths to about 1e-6 of the shape's size (length_decimals;
    half heights so that the full height is so rounded; exact short numbers kept), directions and
    knots to 1e-9. Shared vertices stay shared, since equal numbers round equally; arcs and circles
    of one circle stay on one circle (their ends moved onto it, unrounded)."""
    scale = float(program["normalization"]["scale"]) if program["units"] == "input" else 1.0
    decimals = length_decimals(scale)
    rounded = dict(program)
    rounded["cylinders"] = []
    for cylinder in program["cylinders"]:
        entry = dict(cylinder)
        entry["origin"] = _round([float(v) for v in cylinder["origin"]], decimals)
        entry["rotation"] = _round([[float(v) for v in row] for row in cylinder["rotation"]], 9)
        entry["quaternion"] = _round([float(v) for v in cylinder["quaternion"]], 9)
        # the height is what a designer types: rounded whole and halved, so that 2 * half_height is
        # the rounded height (0.3175 stays 0.3175, not 2 * 0.1587)
        entry["half_height"] = _round(float(cylinder["half_height"]) * 2.0, decimals) / 2.0
        if "taper" in cylinder:
            entry["taper"] = round(float(cylinder["taper"]), TAPER_DECIMALS)
        entry["loops"] = []
        straightened = []
        for loop_position, loop in enumerate(cylinder["loops"]):
            curves = []
            for curve in loop["curves"]:
                rounded_curve = {key: _round(value, decimals) for key, value in curve.items()}
                if curve["type"] == "bspline":
                    rounded_curve["knots"] = _round([float(k) for k in curve["knots"]], 9)
                if curve["type"] == "arc" and _flat(rounded_curve, 10.0**-decimals):
                    rounded_curve = {"type": "line", "start": rounded_curve["start"], "end": rounded_curve["end"]}
                    straightened.append([loop_position, len(curves)])
                curves.append(rounded_curve)
            if _crossed_by_rounding(loop["curves"], curves):
                # a polygon passing within the rounding of itself (a section's narrow neck) would cross
                # itself: its vertices keep more decimals, or all of theirs
                finer = [{key: _round(value, decimals + EXACT_EXTRA_DECIMALS) for key, value in curve.items()}
                         for curve in loop["curves"]]
                curves = finer if not _crossed_by_rounding(loop["curves"], finer) else [dict(c) for c in loop["curves"]]
            entry["loops"].append({**loop, "curves": curves})
        if straightened and "relations" in cylinder:
            # a relation of an arc (its radius, its centre) names no line
            entry["relations"] = [relation for relation in cylinder["relations"]
                                  if not any(list(named) in straightened for named in relation["curves"])]
        rounded["cylinders"].append(entry)
    if "trim" in program:
        rounded["trim"] = {key: _round([float(v) for v in program["trim"][key]], decimals) for key in ("min", "max")}
    if "edge_blends" in program:
        rounded["edge_blends"] = [
            {**blend, "size": _round(float(blend["size"]), decimals),
             "edges": _round([[float(v) for v in point] for point in blend["edges"]], decimals)}
            for blend in program["edge_blends"]
        ]
    return welded_circles(rounded, SHARED_CIRCLE_SHARE * scale)


def validate_program(program: object, source: str = "program") -> dict[str, Any]:
    """Check the structure of a program dict; raise InputError naming what is wrong."""
    if not isinstance(program, dict) or program.get("format") != PROGRAM_FORMAT:
        raise InputError(source, f"not a {PROGRAM_FORMAT} document")
    if program.get("version") != PROGRAM_VERSION:
        raise InputError(source, f"program version {program.get('version')!r}, this secad reads {PROGRAM_VERSION}")
    cylinders = program.get("cylinders")
    if not isinstance(cylinders, list):
        raise InputError(source, "'cylinders' is missing or not a list")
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
        if "taper" in cylinder:
            _require_finite(cylinder["taper"], (), f"cylinder {position} 'taper'", source)
            if not abs(float(cylinder["taper"])) < 90.0:
                raise InputError(source, f"cylinder {position} 'taper' {cylinder['taper']!r} is not between -90 and 90")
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
                not isinstance(curve, dict) or curve.get("type") not in CURVE_KINDS for curve in curves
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
    if "edge_blends" in program:
        _validate_edge_blends(program["edge_blends"], source)
    if "boolean" in program:
        indices = [int(cylinder.get("index", position)) for position, cylinder in enumerate(cylinders)]
        if len(set(indices)) != len(indices):
            raise InputError(source, "two cylinders share an index")
        _validate_tree(program["boolean"], set(indices), source)
    return program


def _validate_edge_blends(blends: object, source: str) -> None:
    if not isinstance(blends, list):
        raise InputError(source, "'edge_blends' is not a list")
    for position, blend in enumerate(blends):
        where = f"edge blend {position}"
        if not isinstance(blend, dict) or blend.get("operation") not in ("fillet", "chamfer"):
            raise InputError(source, f"{where}: 'operation' must be 'fillet' or 'chamfer'")
        _require_finite(blend.get("size"), (), f"{where} 'size'", source)
        if not float(blend["size"]) > 0.0:
            raise InputError(source, f"{where}: 'size' must be positive, not {blend['size']!r}")
        edges = blend.get("edges")
        if not isinstance(edges, list) or not edges:
            raise InputError(source, f"{where}: 'edges' must name at least one edge")
        for point in edges:
            _require_finite(point, (3,), f"{where} edge point", source)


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
    """A program.json file, read and validated; InputError naming the file when it is not one."""
    try:
        program = json.loads(Path(path).read_text())
    except FileNotFoundError as error:
        raise InputError(path, "no such file") from error
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
        raise InputError(path, f"not a readable JSON program ({error})") from error
    return validate_program(program, str(path))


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
                **({"relations": cylinder["relations"]} if cylinder.get("relations") else {}),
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
