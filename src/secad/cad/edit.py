"""Editing a reconstruction: a Python API over program.json (`Program`).

Every `Program` method returns a new Program and leaves the one it is called on unchanged, so a script
can derive a family of variants from one reconstruction:

    base = Program.load("out/chair")
    for k in range(3):
        base.set_height(2, 0.1 * (k + 1)).save(f"variants/chair_{k}", source="out/chair")

Cylinders are named by their "index" in program.json; lengths are in the program's units. A method
checks its arguments (unknown cylinder, non-positive height or factor, ...) and raises SecadError;
whether the edited solid is valid is known only once it is built, so `build()` (and `save()`)
refuse a program whose solid is invalid or leaves a cylinder out, with the reason. `save()` writes a
whole model folder through the writer that `secad edit` uses (secad.pipeline.edit).
"""

from __future__ import annotations

import copy
import math
import shutil
import time
from pathlib import Path
from typing import Any

import numpy as np

from secad import layout
from secad.cad.curves import loop_centroid, offset_curves, scale_about, scale_curve
from secad.cad.outputs import write_model_folder
from secad.cad.program import (
    BOOLEAN_OPERATIONS,
    boolean_tree,
    count_primitives,
    load_program,
    round_program,
    tree_leaves,
    validate_program,
)
from secad.cad.solid import BuiltSolid, build_solid, trim_report
from secad.errors import SecadError

AXES = {"x": (1.0, 0.0, 0.0), "y": (0.0, 1.0, 0.0), "z": (0.0, 0.0, 1.0)}
CURVE_PARAMETERS = {
    "line": ("start", "end"),
    "arc": ("start", "mid", "end"),
    "circle": ("center", "radius"),
    "bspline": ("degree", "knots", "multiplicities", "control_points", "periodic"),
}


def axis_rotation(axis: str, degrees: float) -> np.ndarray:
    """The world rotation matrix by `degrees` about the x, y or z axis (right-handed)."""
    if axis not in AXES:
        raise SecadError(f"rotation axis must be x, y or z, not {axis!r}")
    angle = math.radians(degrees)
    u = np.asarray(AXES[axis])
    cross = np.array([[0.0, -u[2], u[1]], [u[2], 0.0, -u[0]], [-u[1], u[0], 0.0]])
    return np.cos(angle) * np.eye(3) + np.sin(angle) * cross + (1 - np.cos(angle)) * np.outer(u, u)


def _quaternion_product(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array(
        [
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ]
    )


def _finite(value: float, what: str) -> float:
    number = float(value)
    if not math.isfinite(number):
        raise SecadError(f"{what} must be a finite number, not {value!r}")
    return number


def _positive(value: float, what: str) -> float:
    number = _finite(value, what)
    if number <= 0:
        raise SecadError(f"{what} must be positive, not {value!r}")
    return number


# ------------------------------------------------------------------------------------ loop geometry


# ---------------------------------------------------------------------------------------- Program


class Program:
    """An editable program.json. Methods return a new Program; the receiver is never changed."""

    def __init__(self, data: dict[str, Any], source: str = "program") -> None:
        self._data = validate_program(copy.deepcopy(data), source)

    @classmethod
    def load(cls, path: str | Path) -> Program:
        """From a program.json file or a folder holding one (a `secad reconstruct` output)."""
        path = Path(path)
        if path.is_dir():
            path = path / "program.json"
        return cls(load_program(path), str(path))

    def to_dict(self) -> dict[str, Any]:
        """The program as plain data (a copy), with the numbers rounded as program.json writes them."""
        return round_program(copy.deepcopy(self._data))

    @property
    def indices(self) -> list[int]:
        """The cylinders' indices, in program order."""
        return [int(cylinder["index"]) for cylinder in self._data["cylinders"]]

    def cylinder(self, index: int) -> dict[str, Any]:
        """A copy of cylinder `index`'s entry."""
        return copy.deepcopy(self._cylinder(self._data, index))

    @staticmethod
    def _cylinder(data: dict[str, Any], index: int) -> dict[str, Any]:
        for cylinder in data["cylinders"]:
            if int(cylinder["index"]) == index:
                return cylinder
        known = ", ".join(str(int(c["index"])) for c in data["cylinders"]) or "none"
        raise SecadError(f"no cylinder {index} in the program (its cylinders: {known})")

    def _edited(self, index: int) -> tuple[dict[str, Any], dict[str, Any]]:
        data = copy.deepcopy(self._data)
        return data, self._cylinder(data, int(index))

    @staticmethod
    def _loop(cylinder: dict[str, Any], loop: int) -> dict[str, Any]:
        loops = cylinder["loops"]
        if not 0 <= loop < len(loops):
            raise SecadError(f"cylinder {cylinder['index']} has no loop {loop} (it has {len(loops)})")
        return loops[loop]

    # -- whole cylinders

    def move(self, index: int, dx: float, dy: float, dz: float) -> Program:
        """Translate cylinder `index` by (dx, dy, dz) in world coordinates."""
        shift = np.array([_finite(v, "a move") for v in (dx, dy, dz)])
        data, cylinder = self._edited(index)
        cylinder["origin"] = (np.asarray(cylinder["origin"], float) + shift).tolist()
        return Program(data)

    def rotate(self, index: int, axis: str, degrees: float) -> Program:
        """Rotate cylinder `index` by `degrees` about the world `axis` (x, y or z) through its own origin."""
        turn = axis_rotation(axis, _finite(degrees, "a rotation angle"))
        data, cylinder = self._edited(index)
        # rows are the sketch axes in world coordinates, so each row turns by `turn`
        cylinder["rotation"] = (np.asarray(cylinder["rotation"], float) @ turn.T).tolist()
        # rotation = R(q) and R(q * conj(q_turn)) = R(q) @ turn^T, where q_turn is turn's quaternion
        half = math.radians(float(degrees)) / 2
        conjugate_turn = np.concatenate([[math.cos(half)], -math.sin(half) * np.asarray(AXES[axis])])
        quaternion = _quaternion_product(np.asarray(cylinder["quaternion"], float), conjugate_turn)
        cylinder["quaternion"] = (quaternion / np.linalg.norm(quaternion)).tolist()
        return Program(data)

    def scale(self, index: int, factor: float) -> Program:
        """Scale cylinder `index` uniformly by `factor` about its origin: its sketch and its height."""
        factor = _positive(factor, "a scale factor")
        data, cylinder = self._edited(index)
        cylinder["half_height"] = float(cylinder["half_height"]) * factor
        for loop in cylinder["loops"]:
            loop["curves"] = [scale_curve(curve, factor) for curve in loop["curves"]]
        return Program(data)

    def set_height(self, index: int, height: float) -> Program:
        """Set cylinder `index`'s full extrusion height (twice program.json's half_height), keeping it
        centred on its sketch plane."""
        height = _positive(height, f"the height of cylinder {index}")
        data, cylinder = self._edited(index)
        cylinder["half_height"] = height / 2
        return Program(data)

    def set_taper(self, index: int, degrees: float) -> Program:
        """Draft cylinder `index`'s walls by `degrees` (program.json's "taper": positive shrinks its
        material from its sketch upward, negative grows it); 0 makes it upright again."""
        degrees = _finite(degrees, f"the taper of cylinder {index}")
        if not abs(degrees) < 90.0:
            raise SecadError(f"the taper of cylinder {index} must lie between -90 and 90 degrees, not {degrees!r}")
        data, cylinder = self._edited(index)
        if degrees == 0.0:
            cylinder.pop("taper", None)
        else:
            cylinder["taper"] = degrees
        return Program(data)

    def delete(self, index: int) -> Program:
        """Remove cylinder `index`. Deleting the base (first operand) of a difference removes the whole
        difference, tools included: without a base the tools cut nothing, so the solid is the same."""
        data, _ = self._edited(index)
        tree = boolean_tree(data)
        removed = set(_remove_from_tree(tree, int(index)))
        if len(removed) == len(data["cylinders"]):
            raise SecadError(f"deleting cylinder {index} would leave no cylinder")
        data["cylinders"] = [c for c in data["cylinders"] if int(c["index"]) not in removed]
        data["boolean"] = "union" if data.get("boolean", "union") == "union" else tree
        return Program(data)

    def untrimmed(self) -> Program:
        """The program without its trim box: the cylinders' whole combination, as the paper builds it.
        (A cylinder moved past the trim box of a reconstruction is otherwise cut back to the box.)"""
        data = copy.deepcopy(self._data)
        data.pop("trim", None)
        return Program(data)

    def combine(self, first: int, second: int, operation: str) -> Program:
        """Group the parts of the model holding cylinders `first` and `second` into one `operation`:
        "union" fuses them, "difference" cuts the second's part from the first's."""
        if operation not in BOOLEAN_OPERATIONS:
            raise SecadError(f"a combination is one of {', '.join(BOOLEAN_OPERATIONS)}, not {operation!r}")
        data, _ = self._edited(first)
        self._cylinder(data, int(second))
        tree = copy.deepcopy(boolean_tree(data))
        # the top-level operands holding each cylinder: a cylinder already combined brings its group
        positions = [
            next(p for p, operand in enumerate(tree["operands"]) if index in tree_leaves(operand))
            for index in (int(first), int(second))
        ]
        if positions[0] == positions[1]:
            raise SecadError(f"cylinders {first} and {second} are already combined with each other")
        node = {"operation": operation, "operands": [tree["operands"][p] for p in positions]}
        tree["operands"][positions[0]] = node
        del tree["operands"][positions[1]]
        data["boolean"] = tree
        return Program(data)

    # -- loops

    def scale_loop(self, index: int, loop: int, factor: float) -> Program:
        """Scale loop `loop` of cylinder `index` by `factor` about the centroid of the region it encloses,
        together with the loops nested in it (so holes stay inside)."""
        factor = _positive(factor, "a loop scale factor")
        data, cylinder = self._edited(index)
        center = loop_centroid(self._loop(cylinder, loop)["curves"])
        for position in _nested(cylinder["loops"], loop):
            target = cylinder["loops"][position]
            target["curves"] = [scale_about(curve, factor, center) for curve in target["curves"]]
        return Program(data)

    def offset_loop(self, index: int, loop: int, distance: float) -> Program:
        """Move loop `loop` of cylinder `index` `distance` outward from the region it encloses (inward
        when negative): more material for an outer loop, a bigger hole for a hole loop."""
        distance = _finite(distance, "an offset distance")
        data, cylinder = self._edited(index)
        target = self._loop(cylinder, loop)
        target["curves"] = offset_curves(target["curves"], distance)
        return Program(data)

    def set_curve(self, index: int, loop: int, curve: int, **parameters: Any) -> Program:
        """Replace parameters of one curve (e.g. `radius=0.1`, or `start=(x, y)` of a line). The loop must
        stay closed: set both ends of a shared corner."""
        data, cylinder = self._edited(index)
        curves = self._loop(cylinder, loop)["curves"]
        if not 0 <= curve < len(curves):
            raise SecadError(f"loop {loop} of cylinder {index} has no curve {curve} (it has {len(curves)})")
        target = curves[curve]
        allowed = CURVE_PARAMETERS[target["type"]]
        for key, value in parameters.items():
            if key not in allowed:
                raise SecadError(f"a {target['type']} has no parameter {key!r} (it has {', '.join(allowed)})")
            if key == "radius":
                value = _positive(value, "a radius")
            elif key in ("start", "mid", "end", "center"):
                point = [_finite(v, key) for v in value]
                if len(point) != 2:
                    raise SecadError(f"{key} is a sketch point (x, y), not {value!r}")
                value = point
            target[key] = value
        return Program(data)

    # -- the solid

    def build(self, strict: bool = True) -> BuiltSolid:
        """The solid. With `strict`, raise SecadError unless it is valid with every cylinder in it."""
        built = build_solid(self._data)
        if strict:
            reasons = [f"cylinder {f.index} fails ({f.stage}): {f.reason}" for f in built.failures]
            if not built.valid:
                reasons.append("the solid is invalid: " + ("; ".join(built.problems) or "no solid"))
            if reasons:
                raise SecadError("the edit is refused: " + "; ".join(reasons))
        return built

    def save(
        self,
        out_dir: str | Path,
        *,
        source: str | Path | None = None,
        edits: list[str] | None = None,
        mesh_tolerance: float = 1e-3,
        freecad: bool = True,
    ) -> dict[str, Any]:
        """Build the program and write a complete model folder at `out_dir`, as a reconstruction's:
        program.json, program.py, model.step/.stl/.glb, sketches/ (PNG, SVG, DXF per cylinder) and
        report.json (`secad edit` adds report.html; `secad report` writes it for any folder). The
        solid is built first, so a refused edit (SecadError) writes nothing; the folder appears whole
        or not at all. `source` (the folder edited) is only read: its report gives the model's name
        and its input.glb, if any, is copied so the edit shows beside what was reconstructed.
        `mesh_tolerance` is the STL/GLB chordal tolerance relative to the part's size; `freecad`
        writes the FreeCAD document too. Returns the report."""
        started = time.perf_counter()
        target = Path(out_dir).resolve()
        source_dir = Path(source).resolve() if source is not None else None
        if source_dir is not None and (target == source_dir or source_dir in target.parents):
            raise SecadError(f"{out_dir}: the edited model must go outside the input folder {source}")
        # build what program.json will say, rounded numbers included, so the two cannot disagree
        program = Program(self.to_dict())
        built = program.build()
        data = program.to_dict()
        source_report = (layout.read_report(source_dir) or {}) if source_dir is not None else {}
        name = str(source_report.get("name") or (source_dir.name if source_dir is not None else "model"))
        report: dict[str, Any] = {
            "name": name,
            "edited_from": str(source_dir) if source_dir is not None else None,
            "edits": list(edits or []),
            "num_primitives": count_primitives(data),
            "valid": built.valid,
            "units": data["units"],
            "normalized": data["units"] == "normalized",
            "cylinders": [int(c["index"]) for c in data["cylinders"]],
            "boolean": data.get("boolean", "union"),
            "trim": trim_report(data, built),
            "failures": [],
            "problems": [],
            "volume": built.volume(),
            "metrics": None,
            "metrics_note": "not evaluated: an edited model has no ground truth",
        }

        def copy_input(folder: Path, report: dict[str, Any]) -> None:
            if source_dir is not None and (source_dir / layout.INPUT_GLB).is_file():
                shutil.copyfile(source_dir / layout.INPUT_GLB, folder / layout.INPUT_GLB)
                report["files"].append(layout.INPUT_GLB)
            report["timings"] = {"edit": round(time.perf_counter() - started, 3)}

        return write_model_folder(
            target,
            data,
            built,
            report,
            name=name,
            mesh_tolerance=mesh_tolerance,
            freecad=freecad,
            before_commit=copy_input,
        )


def _nested(loops: list[dict[str, Any]], root: int) -> list[int]:
    """`root` and every loop whose chain of parents reaches it."""
    found = [root]
    for position in range(len(loops)):
        ancestor = loops[position].get("parent")
        seen = 0
        while ancestor is not None and seen <= len(loops):
            if ancestor == root:
                found.append(position)
                break
            ancestor, seen = loops[ancestor].get("parent"), seen + 1
    return found


def _remove_from_tree(tree: dict[str, Any], index: int) -> list[int]:
    """Remove cylinder `index` from a boolean tree in place; return the cylinders that leave the model
    (more than one when it is the base of a difference). An operation left with one operand becomes
    that operand."""

    def remove(node: int | dict[str, Any]) -> tuple[list[int], bool]:  # (removed, the node is gone)
        if isinstance(node, int):
            return ([node], True) if node == index else ([], False)
        for position, operand in enumerate(node["operands"]):
            if index not in tree_leaves(operand):
                continue
            removed, gone = remove(operand)
            if gone:
                if node["operation"] == "difference" and position == 0:
                    return sorted(set(removed) | set(tree_leaves(node))), True
                del node["operands"][position]
                if not node["operands"]:
                    return removed, True
            elif isinstance(operand, dict) and len(operand["operands"]) == 1:
                node["operands"][position] = operand["operands"][0]
            return removed, False
        return [], False

    return remove(tree)[0]
