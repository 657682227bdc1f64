"""program.py: the program as a Python script that rebuilds its solid with OpenCascade.

The script holds the B-rep helpers of secad.cad.brep (verbatim) and one function per cylinder with its
numbers written out, so that it runs without secad installed.
"""

from __future__ import annotations

import ast
from pathlib import Path
from typing import Any

from secad.cad.curves import Curve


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
    brep_source = Path(__file__).with_name("brep.py").read_text()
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
        "import sys  # noqa: E402 (after the helpers' own imports, which open with a __future__ import)",
        "from pathlib import Path  # noqa: E402",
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
    sys.exit(main(sys.argv))
'''


