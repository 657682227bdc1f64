"""The solid a program describes: each cylinder built and checked, combined by the program's boolean
tree and trimmed to its box, its edge blends (fillets, chamfers) made last, through OpenCascade
(secad.cad.brep).

A cylinder that cannot be built, or that is invalid after one ShapeFix pass, is left out and reported,
as is an operand whose union or difference with the others fails; building never raises for bad
geometry, so a caller always learns which cylinders made it into the solid.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from shapely.geometry import LinearRing

from secad.cad import brep
from secad.cad.curves import Curve, offset_curves, sample_loop
from secad.cad.program import boolean_tree, taper_offset
from secad.errors import SecadError

# how far (a share of the solid's diagonal) an edge blend's point may lie from the edge it names: the
# program's points are rounded to about 1e-6 of the part's size
EDGE_POINT_TOLERANCE = 1e-4
# how near (a share of the solid's diagonal) a face the mesher cannot fill lies to a cylinder's boundary
# for the cylinder to be the one that brought it
UNMESHED_FACE_TOLERANCE = 1e-6


@dataclass
class CylinderFailure:
    """A cylinder left out of the solid: where it failed ("build", "check", "union" or "difference")
    and OpenCascade's reason."""

    index: int  # the cylinder's "index" in the program (its position among the network's cylinders)
    stage: str  # "build", "check", "union" or "difference"
    reason: str

    def as_dict(self) -> dict[str, Any]:
        """As report.json lists it."""
        return {"index": self.index, "stage": self.stage, "reason": self.reason}


@dataclass
class ShownParts:
    """The recipe of the per-cylinder parts: the cylinders as built, the tools cut from the model in
    the order the boolean tree cut them (each with the cylinders the model held then), the cylinders
    the solid keeps, and the trim box and blended solid the parts are shown within."""

    cylinders: dict[int, Any]
    cuts: list[tuple[Any, list[int]]] = field(default_factory=list)
    kept: list[int] = field(default_factory=list)
    trim: tuple[Any, Any] | None = None
    blended: Any = None

    def parts(self) -> dict[int, Any]:
        """Per cylinder the solid keeps, its part: cut by each tool that cut the model while it held
        the cylinder, trimmed, and as the blended solid keeps it."""
        kept = set(self.kept)
        parts = {index: shape for index, shape in self.cylinders.items() if index in kept}
        for tool, indices in self.cuts:
            for index in indices:
                if index not in parts:
                    continue  # a tool's own cylinder, or one a former tool took whole
                try:
                    remainder = brep.cut(parts[index], tool)
                except Exception:  # only the per-cylinder display suffers: show the part uncut
                    remainder = parts[index]
                if brep.solids_of(remainder):
                    parts[index] = remainder
                else:  # a part wholly inside the tool is gone from the model
                    del parts[index]
        if self.trim is not None:
            # unchecked: they are only shown, and the check costs a second per part on large models
            parts = {index: brep.trimmed(part, *self.trim, check=False)[0] for index, part in parts.items()}
        if self.blended is not None:
            parts = _shown_blended(parts, self.blended)
        return parts


@dataclass
class BuiltSolid:
    """The union of the cylinders that built, and what happened to the others."""

    shape: Any  # TopoDS_Shape of the union, or None when no cylinder built
    failures: list[CylinderFailure] = field(default_factory=list)
    valid: bool = False
    problems: list[str] = field(default_factory=list)  # what BRepCheck says about the union, if invalid
    trim_failure: str | None = None  # why the program's trim box was not applied (the solid is untrimmed)
    unmeshable: list[int] = field(default_factory=list)  # cylinders bringing faces the mesher cannot fill
    # per face of the solid that the mesher cannot fill, the cylinders on whose boundary it lies (a
    # sliver the booleans made lies on two or more: changing any one of them may do)
    unmeshed_face_owners: list[list[int]] = field(default_factory=list)
    # cylinders valid only after ShapeFix (e.g. loops that cross themselves): program.py, which draws the
    # loops as they are, cannot build them
    repaired: list[int] = field(default_factory=list)

    # how the per-cylinder parts are made from the cylinders when they are first asked for
    # (`cylinder_shapes`): only the written model shows them, and cutting every part by every tool
    # costs more than the solid's own booleans, so the refinement's trial builds skip it
    shown: ShownParts | None = field(default=None, repr=False)
    _shown_parts: dict[int, Any] | None = field(default=None, init=False, repr=False)

    @property
    def cylinder_shapes(self) -> dict[int, Any]:
        """Per cylinder index, the part of it that the solid keeps (a cut cylinder shows cut, a tool
        does not show), as the GLB shows them."""
        if self._shown_parts is None:
            self._shown_parts = self.shown.parts() if self.shown is not None else {}
        return self._shown_parts

    def volume(self) -> float:
        """The solid's volume (0 without one)."""
        return brep.volume(self.shape) if self.shape is not None else 0.0


def trim_report(program: dict[str, Any], built: BuiltSolid) -> dict[str, Any]:
    """report.json's "trim": the box (in the program's units, None without one), whether the solid was
    trimmed to it, and why not if it was not."""
    box = program.get("trim")
    return {"box": box, "applied": box is not None and built.trim_failure is None, "failure": built.trim_failure}


def make_curve(curve: Curve) -> Any:
    """The OpenCascade edge of a curve dict."""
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


def tapered_loops(cylinder: dict[str, Any]) -> list[list[Curve]]:
    """The curves of a tapered cylinder's loops at its top: each loop offset as `taper_offset` moves
    the material's outline. Raises BrepError where the offset folds a curve over (a taper too steep
    for a short edge or a notch) or a loop cannot be offset (a B-spline)."""
    offset = taper_offset(cylinder)
    tops = []
    for position, loop in enumerate(cylinder["loops"]):
        try:
            top = offset_curves(loop["curves"], offset if loop["depth"] % 2 == 0 else -offset)
        except SecadError as error:
            raise brep.BrepError(f"loop {position} cannot be tapered: {error}") from None
        for before, after in zip(loop["curves"], top, strict=True):
            if before["type"] == "line":
                turned = np.subtract(after["end"], after["start"]) @ np.subtract(before["end"], before["start"])
                if turned <= 0.0:
                    raise brep.BrepError(f"the taper folds a line of loop {position} over")
        ring = sample_loop(top, 16)
        if len(top) > 1 and not LinearRing(ring).is_simple:
            raise brep.BrepError(f"the taper makes loop {position} cross itself")
        tops.append(top)
    return tops


def build_cylinder(cylinder: dict[str, Any]) -> Any:
    """The TopoDS_Shape of one cylinder: each even-depth loop a face with its odd-depth children as
    holes, extruded from -h to +h (drafted by its taper) and placed on the cylinder's plane."""
    loops = cylinder["loops"]
    wires = [brep.loop([make_curve(curve) for curve in loop["curves"]]) for loop in loops]
    if float(cylinder.get("taper", 0.0)) != 0.0:
        tops = [brep.loop([make_curve(curve) for curve in top]) for top in tapered_loops(cylinder)]
        regions = []
        for position, loop in enumerate(loops):
            if loop["depth"] % 2 == 0:
                holes = [(wires[j], tops[j]) for j, other in enumerate(loops) if other.get("parent") == position]
                regions.append(((wires[position], tops[position]), holes))
        return brep.tapered_cylinder(cylinder["origin"], cylinder["rotation"], cylinder["half_height"], regions)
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
    built = BuiltSolid(shape=None)
    built_shapes: dict[int, Any] = {}
    for position, cylinder in enumerate(program["cylinders"]):
        index = int(cylinder.get("index", position))
        try:
            shape = build_cylinder(cylinder)
        except Exception as error:  # OpenCascade raises its own exception types for bad geometry
            built.failures.append(CylinderFailure(index, "build", _describe(error)))
            continue
        checked, found = brep.checked(shape)
        if found:
            built.failures.append(CylinderFailure(index, "check", "; ".join(found)))
            continue
        if checked is not shape:
            built.repaired.append(index)
        built_shapes[index] = checked
    built.shown = ShownParts(built_shapes)
    built.shape, built.shown.kept = _evaluate(boolean_tree(program), built_shapes, built)
    if built.shape is not None and "trim" in program:
        lower, upper = program["trim"]["min"], program["trim"]["max"]
        built.shape, built.trim_failure = brep.trimmed(built.shape, lower, upper)
        if built.trim_failure is None:  # the per-cylinder parts (the GLB's) are shown trimmed as well
            built.shown.trim = (lower, upper)
    if built.shape is not None:
        # faces on one surface merged, as build123d does after every boolean, so that program.py
        # rebuilds this solid face for face (kept unmerged should merging break it)
        merged = brep.unified(built.shape)
        built.problems = brep.problems(merged)
        if built.problems and merged is not built.shape:
            built.problems = brep.problems(built.shape)
        else:
            built.shape = merged
        if not built.problems and program.get("edge_blends"):
            built.shape, built.problems = _edge_blended(built.shape, program["edge_blends"])
            if not built.problems:
                built.shown.blended = built.shape
        if not built.problems:
            # a face the mesher cannot fill leaves no STL (and a hole in any viewer's mesh); then say
            # which cylinders bring such faces, so that the converter can refit their curves
            size = brep.diagonal(built.shape)
            unmeshed = brep.untriangulated_face_points(built.shape, size)
            if unmeshed:
                built.problems = [unmeshed_problem(len(unmeshed))]
                own = [i for i, shape in built_shapes.items() if brep.untriangulated_faces(shape, size)]
                built.unmeshed_face_owners = [o for o in _face_owners(built_shapes, unmeshed, size) if o]
                built.unmeshable = sorted(set(own).union(*built.unmeshed_face_owners))
        built.valid = not built.problems
    else:
        built.problems = ["no cylinder could be built"]
    return built


def unmeshed_problem(count: int) -> str:
    """The problem a solid has where the mesher leaves `count` of its faces empty."""
    return f"OpenCascade cannot triangulate {count} face{'s' if count > 1 else ''}"


def _face_owners(
    shapes: dict[int, Any], faces: list[list[tuple[float, float, float]]], size: float
) -> list[list[int]]:
    """For each face of the solid (as points of it), the cylinders on whose boundary all of it lies."""
    boundaries = {index: brep.BoundaryFaces(shape, UNMESHED_FACE_TOLERANCE * size) for index, shape in shapes.items()}
    return [[index for index, boundary in boundaries.items() if all(boundary.holds(point) for point in points)]
            for points in faces]


def _edge_blended(shape: Any, blends: list[dict[str, Any]]) -> tuple[Any, list[str]]:
    """The solid with its fillets and chamfers made in order, and what went wrong (the unblended
    solid and the first failure when one cannot be made or leaves the solid invalid)."""
    tolerance = EDGE_POINT_TOLERANCE * brep.diagonal(shape)
    blended = shape
    for position, blend in enumerate(blends):
        try:
            blended, found = brep.checked(
                brep.edge_blended(blended, blend["operation"], blend["size"], blend["edges"], tolerance)
            )
        except brep.BrepError as error:
            found = [str(error)]
        if found:
            return shape, [f"edge blend {position} ({blend['operation']} {blend['size']:.6g}): {'; '.join(found)}"]
    return blended, []


def _shown_blended(parts: dict[int, Any], blended: Any) -> dict[int, Any]:
    """The per-cylinder parts (the GLB's) as the blended solid keeps them, so that a chamfered edge
    shows chamfered (a part the common with it fails for is shown as it was)."""
    shown = {}
    for index, part in parts.items():
        try:
            shown[index] = brep.common(part, blended)
        except Exception:  # OpenCascade's own exception types; only the display suffers
            shown[index] = part
    return shown


def _evaluate(node: int | dict[str, Any], shapes: dict[int, Any], built: BuiltSolid) -> tuple[Any, list[int]]:
    """The shape of a boolean (sub)tree and the cylinders in it that the result keeps; each tool it
    cuts is recorded in `built.shown` with the cylinders of the model it cut (their parts are cut
    by it when the per-cylinder parts are asked for)."""
    assert built.shown is not None
    if isinstance(node, int):
        shape = shapes.get(node)
        return shape, ([node] if shape is not None else [])
    results = [_evaluate(operand, shapes, built) for operand in node["operands"]]
    if node["operation"] == "union":
        try:
            union, skipped = brep.union([shape for shape, _ in results])
        except Exception as error:  # OpenCascade's own exception types
            first = next((position for position, (shape, _) in enumerate(results) if shape is not None), 0)
            union = results[first][0] if results else None
            skipped = {position: _describe(error) for position in range(first + 1, len(results))}
        kept: list[int] = []
        for position, (_, operand_kept) in enumerate(results):
            if position in skipped:
                built.failures += [CylinderFailure(index, "union", skipped[position]) for index in operand_kept]
            else:
                kept += operand_kept
        return union, kept
    model, kept = results[0]
    for tool, tool_kept in results[1:]:
        if model is None or tool is None:
            continue  # a missing base or tool is already reported as a failure of its cylinder
        try:
            difference, found = brep.checked(brep.cut(model, tool))
        except Exception as error:
            found = [_describe(error)]


        if found:
            built.failures += [
                CylinderFailure(index, "difference", "; ".join(found)) for index in tool_kept
            ]
            continue
        model = difference
        built.shown.cuts.append((tool, list(kept)))
    return model, kept


def _describe(error: BaseException) -> str:
    message = str(error).strip()
    return f"{type(error).__name__}: {message}" if message else type(error).__name__


def as_build123d(shape: Any) -> Any:
    """A build123d Solid (or Compound of Solids) for a TopoDS shape, for the exporters."""
    import build123d

    solids = [build123d.Solid(solid) for solid in brep.solids_of(shape)]
    return solids[0] if len(solids) == 1 else build123d.Compound(solids)
