"""Editing a reconstruction: a Python API over program.json (`Program`) and the folder writer that
`secad edit` uses.

Every `Program` method returns a new Program and leaves the one it is called on unchanged, so a script
can derive a family of variants from one reconstruction:

    base = Program.load("out/chair")
    for k in range(3):
        base.set_height(2, 0.1 * (k + 1)).save(f"variants/chair_{k}", source="out/chair")

Cylinders are named by their "index" in program.json; lengths are in the program's units. A method
checks its arguments (unknown cylinder, non-positive height or factor, ...) and raises SecadError;
whether the edited solid is valid is known only once it is built, so `build()` (and `save()`)
refuse a program whose solid is invalid or leaves a cylinder out, with the reason.
"""

from __future__ import annotations

import copy
import json
import math
import shutil
import time
from pathlib import Path
from typing import Any

import numpy as np

from secad.atomic import atomic_directory, atomic_open
from secad.cad.curves import Curve, arc_angles, sample_loop
from secad.cad.program import (
    BOOLEAN_OPERATIONS,
    BuiltSolid,
    boolean_tree,
    build_solid,
    count_primitives,
    load_program,
    round_program,
    scale_curve,
    tree_leaves,
    trim_report,
    validate_program,
)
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


def _signed_area(points: np.ndarray) -> float:
    x, y = points[:, 0], points[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))


def _loop_centroid(curves: list[Curve]) -> np.ndarray:
    """Area centroid of the region a loop encloses (from a fine polygon of it)."""
    points = sample_loop(curves, 64)
    x, y = points[:, 0], points[:, 1]
    x_next, y_next = np.roll(x, -1), np.roll(y, -1)
    cross = x * y_next - x_next * y
    area = 0.5 * cross.sum()
    if abs(area) < 1e-15:
        return points.mean(axis=0)
    return np.array([((x + x_next) * cross).sum(), ((y + y_next) * cross).sum()]) / (6 * area)


def _line_intersection(p: np.ndarray, d: np.ndarray, q: np.ndarray, e: np.ndarray) -> np.ndarray | None:
    denominator = d[0] * e[1] - d[1] * e[0]
    if abs(denominator) < 1e-12 * np.linalg.norm(d) * np.linalg.norm(e):
        return None
    t = ((q[0] - p[0]) * e[1] - (q[1] - p[1]) * e[0]) / denominator
    return p + t * d


def _line_circle(p: np.ndarray, d: np.ndarray, center: np.ndarray, radius: float) -> list[np.ndarray]:
    d = d / np.linalg.norm(d)
    foot = p + np.dot(center - p, d) * d
    gap = radius**2 - float(np.dot(foot - center, foot - center))
    if gap < 0:
        return []
    reach = math.sqrt(gap)
    return [foot - reach * d, foot + reach * d]


def _circle_circle(c1: np.ndarray, r1: float, c2: np.ndarray, r2: float) -> list[np.ndarray]:
    distance = float(np.linalg.norm(c2 - c1))
    if distance < 1e-12 or distance > r1 + r2 or distance < abs(r1 - r2):
        return []
    along = (r1**2 - r2**2 + distance**2) / (2 * distance)
    across = math.sqrt(max(r1**2 - along**2, 0.0))
    unit = (c2 - c1) / distance
    base = c1 + along * unit
    normal = np.array([-unit[1], unit[0]])
    return [base - across * normal, base + across * normal]


def _offset_curve(curve: Curve, distance: float, orientation: float) -> dict[str, Any]:
    """The carrier of one offset curve: ("line", point, direction) or ("circle", centre, radius), and
    its offset end points. `orientation` is +1 for a counter-clockwise loop: the outward normal of a
    curve with tangent t is then (t_y, -t_x)."""
    if curve["type"] == "line":
        start, end = np.asarray(curve["start"], float), np.asarray(curve["end"], float)
        direction = end - start
        normal = orientation * np.array([direction[1], -direction[0]]) / np.linalg.norm(direction)
        return {"kind": "line", "point": start + distance * normal, "direction": direction,
                "start": start + distance * normal, "end": end + distance * normal}
    center, radius, angle_start, sweep = arc_angles(curve)
    # for a counter-clockwise arc in a counter-clockwise loop the outward normal is radial
    new_radius = radius + orientation * math.copysign(1.0, sweep) * distance
    if new_radius <= 0:
        raise SecadError(f"offset {distance:g} collapses an arc of radius {radius:.4g}")
    angle_end = angle_start + sweep
    return {"kind": "circle", "center": center, "radius": new_radius, "sweep": sweep, "angle_start": angle_start,
            "start": center + new_radius * np.array([math.cos(angle_start), math.sin(angle_start)]),
            "end": center + new_radius * np.array([math.cos(angle_end), math.sin(angle_end)])}


def _corner(before: dict[str, Any], after: dict[str, Any]) -> np.ndarray:
    """Where two consecutive offset curves meet: their intersection nearest the offset corner, or (for
    tangent or parallel neighbours, whose offset ends coincide) the mean of the two offset ends."""
    guess = 0.5 * (before["end"] + after["start"])
    if before["kind"] == "line" and after["kind"] == "line":
        point = _line_intersection(before["point"], before["direction"], after["point"], after["direction"])
        candidates = [] if point is None else [point]
    elif before["kind"] == "line" or after["kind"] == "line":
        line, circle = (before, after) if before["kind"] == "line" else (after, before)
        candidates = _line_circle(line["point"], line["direction"], circle["center"], circle["radius"])
    else:
        candidates = _circle_circle(before["center"], before["radius"], after["center"], after["radius"])
    if not candidates:
        return guess
    return min(candidates, key=lambda point: float(np.linalg.norm(point - guess)))


def offset_curves(curves: list[Curve], distance: float) -> list[Curve]:
    """A loop of lines, arcs or one circle moved `distance` outward from the region it encloses (inward
    when negative); corners are re-intersected so the loop stays closed."""
    if len(curves) == 1 and curves[0]["type"] == "circle":
        radius = curves[0]["radius"] + distance
        if radius <= 0:
            raise SecadError(f"offset {distance:g} collapses a circle of radius {curves[0]['radius']:.4g}")
        return [{**curves[0], "radius": radius}]
    kinds = {curve["type"] for curve in curves}
    if not kinds <= {"line", "arc"}:
        raise SecadError(f"offset works on loops of lines and arcs or one circle, not {', '.join(sorted(kinds))}")
    orientation = 1.0 if _signed_area(sample_loop(curves, 16)) > 0 else -1.0
    carriers = [_offset_curve(curve, distance, orientation) for curve in curves]
    count = len(carriers)
    corners = [_corner(carriers[k - 1], carriers[k]) for k in range(count)]  # corners[k]: start of curve k
    result: list[Curve] = []
    for k, (curve, carrier) in enumerate(zip(curves, carriers, strict=True)):
        start, end = corners[k], corners[(k + 1) % count]
        if curve["type"] == "line":
            result.append({**curve, "start": start.tolist(), "end": end.tolist()})
            continue
        # the mid point: on the offset circle, halfway in angle between the new end points, on the
        # same side as the old arc's sweep
        center = carrier["center"]
        a0 = math.atan2(*(start - center)[::-1])
        a1 = math.atan2(*(end - center)[::-1])
        sweep = (a1 - a0) % (2 * math.pi) if carrier["sweep"] > 0 else -((a0 - a1) % (2 * math.pi))
        middle = a0 + sweep / 2
        mid = center + carrier["radius"] * np.array([math.cos(middle), math.sin(middle)])
        result.append({**curve, "start": start.tolist(), "mid": mid.tolist(), "end": end.tolist()})
    return result


def _scale_about(curve: Curve, factor: float, center: np.ndarray) -> Curve:
    """A curve scaled by `factor` about a sketch point."""
    shifted = _translate_curve(curve, -center)
    return _translate_curve(scale_curve(shifted, factor), center)


def _translate_curve(curve: Curve, shift: np.ndarray) -> Curve:
    moved = dict(curve)
    for key in ("start", "mid", "end", "center"):
        if key in curve:
            moved[key] = (np.asarray(curve[key], float) + shift).tolist()
    if "control_points" in curve:
        moved["control_points"] = (np.asarray(curve["control_points"], float) + shift).tolist()
    return moved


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
        center = _loop_centroid(self._loop(cylinder, loop)["curves"])
        for position in _nested(cylinder["loops"], loop):
            target = cylinder["loops"][position]
            target["curves"] = [_scale_about(curve, factor, center) for curve in target["curves"]]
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
        self, out_dir: str | Path, *, source: str | Path | None = None, edits: list[str] | None = None
    ) -> dict[str, Any]:
        """Write a complete model folder (see `write_edited`); returns its report."""
        return write_edited(self, out_dir, source=source, edits=edits)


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


# ------------------------------------------------------------------------------------ the folder


def sketch_sdf(loops: list[dict[str, Any]], size: int = 160) -> tuple[np.ndarray, tuple[float, float, float, float]]:
    """A signed distance image of a sketch computed from its curves (negative in material), and its
    extent (x0, x1, y0, y1): an edited program has no learned SDF to show under its curves."""
    from matplotlib.path import Path as PolygonPath

    polygons = [sample_loop(loop["curves"], 48) for loop in loops]
    points = np.vstack(polygons)
    low, high = points.min(axis=0), points.max(axis=0)
    margin = 0.1 * float((high - low).max() or 1.0)
    low, side = low - margin, float((high - low).max()) + 2 * margin
    pixel = side / size
    steps = (np.arange(size) + 0.5) * pixel
    grid_x, grid_y = np.meshgrid(low[0] + steps, low[1] + steps)  # [row, col] = (y, x)
    queries = np.stack([grid_x.ravel(), grid_y.ravel()], axis=1)
    distance = np.full(len(queries), np.inf)
    containing = np.zeros(len(queries), dtype=np.int64)
    for polygon in polygons:
        starts, ends = polygon, np.roll(polygon, -1, axis=0)
        for begin in range(0, len(starts), 64):  # bounded memory: 64 segments at a time
            a, b = starts[begin : begin + 64], ends[begin : begin + 64]
            edge = b - a
            length2 = np.maximum((edge**2).sum(axis=1), 1e-30)
            t = np.clip(((queries[:, None, :] - a) * edge).sum(axis=2) / length2, 0.0, 1.0)
            nearest = a + t[..., None] * edge
            distance = np.minimum(distance, np.linalg.norm(queries[:, None, :] - nearest, axis=2).min(axis=1))
        containing += PolygonPath(polygon).contains_points(queries)
    # nested loops alternate material and hole, so a point is in material inside an odd number of loops
    sign = np.where(containing % 2 == 1, -1.0, 1.0)
    values = (sign * distance).reshape(size, size)
    return values, (float(low[0]), float(low[0] + side), float(low[1]), float(low[1] + side))


def _read_json(path: Path) -> dict[str, Any]:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return {}
    return data if isinstance(data, dict) else {}


def write_edited(
    program: Program,
    out_dir: str | Path,
    *,
    source: str | Path | None = None,
    edits: list[str] | None = None,
    mesh_tolerance: float = 1e-3,
) -> dict[str, Any]:
    """Build the program and write a complete model folder at `out_dir`, as `secad convert` does:
    program.json, program.py, model.step/.stl/.glb, sketches/ (PNG, SVG, DXF per cylinder),
    report.json and report.html. The solid is built first, so a refused edit (SecadError) writes
    nothing; the folder appears whole or not at all. `source` (the folder edited) is only read:
    its report gives the model's name and its input.glb, if any, is shown beside the model.
    `mesh_tolerance` is the STL/GLB chordal tolerance relative to the shape's size."""
    from secad.cad import sketches
    from secad.cad.convert import write_model_files
    from secad.eval.report import INPUT_GLB, write_report

    started = time.perf_counter()
    target = Path(out_dir).resolve()
    source_dir = Path(source).resolve() if source is not None else None
    if source_dir is not None and (target == source_dir or source_dir in target.parents):
        raise SecadError(f"{out_dir}: the edited model must go outside the input folder {source}")
    # build what program.json will say, rounded numbers included, so the two cannot disagree
    program = Program(program.to_dict())
    built = program.build()
    data = program.to_dict()
    source_report = _read_json(source_dir / "report.json") if source_dir is not None else {}
    name = str(source_report.get("name") or (source_dir.name if source_dir is not None else "model"))
    size = float(data["normalization"]["scale"]) if data["units"] == "input" else 1.0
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
    with atomic_directory(target) as folder:
        files = write_model_files(folder, data, built, name, mesh_tolerance * size)
        sketch_folder = folder / "sketches"
        sketch_folder.mkdir()
        for cylinder in data["cylinders"]:
            stem = f"cylinder_{int(cylinder['index'])}"
            loops = cylinder["loops"]
            values, extent = sketch_sdf(loops)
            title = f"{name} (edited): cylinder {cylinder['index']}, {len(loops)} loops ({data['units']} units)"
            sketches.write_png(sketch_folder / f"{stem}.png", values, extent, loops, title)
            sketches.write_svg(sketch_folder / f"{stem}.svg", loops)
            sketches.write_dxf(sketch_folder / f"{stem}.dxf", loops)
            files += [f"sketches/{stem}.{suffix}" for suffix in ("png", "svg", "dxf")]
        if source_dir is not None and (source_dir / INPUT_GLB).is_file():
            # the same input in the same frame: the report shows the edit beside what was reconstructed
            shutil.copyfile(source_dir / INPUT_GLB, folder / INPUT_GLB)
            files.append(INPUT_GLB)
        report["files"] = files + ["report.json", "report.html"]
        report["timings"] = {"edit": round(time.perf_counter() - started, 3)}
        with atomic_open(folder / "report.json", "w", encoding="utf-8") as handle:
            json.dump(report, handle, indent=1)
            handle.write("\n")
        write_report(folder)
    return report


def apply_edit(program: Program, operation: str, values: list[str]) -> Program:
    """One `secad edit` option (its name without dashes and its words) applied to a program."""

    def cylinder(word: str) -> int:
        try:
            return int(word)
        except ValueError:
            raise SecadError(f"--{operation}: cylinder index must be an integer, not {word!r}") from None

    def number(word: str) -> float:
        try:
            return float(word)
        except ValueError:
            raise SecadError(f"--{operation}: {word!r} is not a number") from None

    if operation == "move":
        return program.move(cylinder(values[0]), *(number(v) for v in values[1:4]))
    if operation == "rotate":
        return program.rotate(cylinder(values[0]), values[1].lower(), number(values[2]))
    if operation == "scale":
        return program.scale(cylinder(values[0]), number(values[1]))
    if operation == "height":
        return program.set_height(cylinder(values[0]), number(values[1]))
    if operation == "delete":
        return program.delete(cylinder(values[0]))
    if operation in ("union", "difference"):
        return program.combine(cylinder(values[0]), cylinder(values[1]), operation)
    if operation == "scale-loop":
        return program.scale_loop(cylinder(values[0]), cylinder(values[1]), number(values[2]))
    if operation == "offset-loop":
        return program.offset_loop(cylinder(values[0]), cylinder(values[1]), number(values[2]))
    if operation == "untrim":
        return program.untrimmed()
    raise SecadError(f"unknown edit --{operation}")
