"""The FreeCAD macro that builds the parametric document of a secad program (FreeCAD 0.20 or later).

secad.cad.freecad writes it as model.FCMacro: this file with the block between BEGIN DATA and END DATA
replaced by the program's data. It runs inside FreeCAD (`freecadcmd model.FCMacro`, or FreeCAD's Macro
menu), which provides FreeCAD, Part and Sketcher; secad itself never imports it.
"""

import json
import os
import time

import FreeCAD as App
import Part
import Sketcher

from secad.cad.freecad_rank import rank_degrees_of_freedom  # the macro holds that module's code here

# BEGIN DATA
# the document to save (a relative path is taken beside the macro)
FCSTD = "model.FCStd"
# per cylinder: its sketch plane (origin; rows: sketch x axis, y axis, normal), the height it is
# extruded to (half to each side of the plane), where given its taper (degrees the material's
# outline moves inward from -h to +h), its loops (even depth adds, odd depth cuts) and
# the relations between its curves ([loop, curve] positions)
CYLINDERS: list = []
# how the cylinders combine: a cylinder index, or a union / difference (the first minus the rest)
TREE = None
# the box (lower and upper corner) the model is trimmed to, or None
TRIM = None
# fillets and chamfers of the model's edges, made in order: each edge the one nearest a point on it
EDGE_BLENDS: list = []
# END DATA

V = App.Vector
DIMENSIONED = ("DistanceX", "DistanceY", "Distance", "Radius", "Diameter")
# the vertices of each kind of sketch geometry: 1 start, 2 end, 3 centre
VERTICES = {"Part::GeomLineSegment": (1, 2), "Part::GeomArcOfCircle": (1, 2, 3), "Part::GeomCircle": (3,)}


# why a constraint was taken back: the status of sketch.solve() (0 when solved), or MOVED
REFUSED = {-1: "the solver failed", -2: "redundant", -3: "conflicting", -4: "over-constrained",
           -5: "malformed", -10: "it moves the sketch"}
MOVED = -10
# how far (a share of the sketch's size) a constraint may move the geometry to meet it: a relation
# that nearly holds moves it a little, one that does not (perpendicular lines that are parallel)
# would move or collapse it, which the solver can report as solved
MOVE_TOLERANCE = 1e-3


def vertices(sketch):
    """Every vertex of the sketch's geometry (ends, centres, B-spline control points)."""
    found = []
    for index, geometry in enumerate(sketch.Geometry):
        kind = geometry.TypeId
        numbers = VERTICES.get(kind, (1, 2) if kind == "Part::GeomBSplineCurve" and not geometry.isPeriodic() else ())
        found += [(index, vertex) for vertex in numbers]
    return found


def positions(sketch, points):
    return [sketch.getPoint(index, vertex) for index, vertex in points]


def attempt(sketch, constraint, size, name=None):
    """Add a constraint and keep it only if the sketch still solves cleanly without moving by more
    than MOVE_TOLERANCE of its `size`; its index, or why it was taken back (a key of REFUSED)."""
    saved, points = sketch.Geometry, vertices(sketch)
    before = positions(sketch, points)
    index = sketch.addConstraint(constraint)
    status = sketch.solve()
    after = positions(sketch, points)
    if status == 0 and any((a - b).Length > MOVE_TOLERANCE * size for a, b in zip(before, after, strict=True)):
        status = MOVED
    if status != 0:
        sketch.delConstraint(index)
        sketch.Geometry = saved  # a failed solve can leave the geometry moved
        sketch.solve()
        return status
    if name is not None:
        sketch.renameConstraint(index, name)
    return index


def add_curve(sketch, curve):
    """Add one curve; its geometry index and the vertex numbers of the curve's start and end
    (None for a closed curve). FreeCAD keeps arcs counter-clockwise, so a clockwise arc starts at
    FreeCAD's end vertex."""
    kind = curve["type"]
    if kind == "line":
        geometry = Part.LineSegment(V(*curve["start"], 0), V(*curve["end"], 0))
    elif kind == "arc":
        geometry = Part.ArcOfCircle(V(*curve["start"], 0), V(*curve["mid"], 0), V(*curve["end"], 0))
    elif kind == "circle":
        geometry = Part.Circle(V(*curve["center"], 0), V(0, 0, 1), curve["radius"])
    else:
        geometry = Part.BSplineCurve()
        poles = [V(x, y, 0) for x, y in curve["control_points"]]
        geometry.buildFromPolesMultsKnots(
            poles, curve["multiplicities"], curve["knots"], curve["periodic"], curve["degree"]
        )
    index = sketch.addGeometry(geometry, False)
    if kind == "bspline":
        # its control points (construction circles), as FreeCAD's own B-spline tool shows them;
        # not its knots, points that would be part of the sketch's shape, which Part Extrusion refuses
        count = len(sketch.Geometry)
        sketch.exposeInternalGeometry(index)
        knots = [i for i in range(count, len(sketch.Geometry)) if sketch.Geometry[i].TypeId == "Part::GeomPoint"]
        sketch.delGeometries(knots)
    if kind == "circle" or (kind == "bspline" and curve["periodic"]):
        return index, None, None
    start = V(*curve["start"], 0) if kind != "bspline" else V(*curve["control_points"][0], 0)
    first = 1 if (sketch.getPoint(index, 1) - start).Length <= (sketch.getPoint(index, 2) - start).Length else 2
    return index, first, 3 - first


def placement(cylinder):
    """The sketch's placement: the cylinder's plane, or for a tapered cylinder its bottom plane (moved
    by half the height against the normal), where the drafted extrusion starts."""
    x, y, z = cylinder["rotation"]  # the columns of the placement's rotation
    matrix = App.Matrix(x[0], y[0], z[0], 0, x[1], y[1], z[1], 0, x[2], y[2], z[2], 0, 0, 0, 0, 1)
    origin = V(*cylinder["origin"])
    if cylinder.get("taper", 0.0) != 0.0:
        origin -= V(*z) * (cylinder["height"] / 2)
    return App.Placement(origin, App.Rotation(matrix))


# Above this many curves a sketch (a polygon left where no lines and arcs fitted) is constrained in one
# pass instead of one solve per constraint, and its degrees of freedom are not counted: both cost a
# solve per constraint, and on such sketches minutes.
LARGE_SKETCH = 40


def constrain_large(sketch, cylinder, curves, report):
    """Coincident joints and exactly horizontal or vertical lines, added at once; what the solver then
    finds conflicting or redundant is taken out again."""
    loops = cylinder["loops"]
    constraints = []
    for l, loop in enumerate(loops):
        count = len(loop["curves"])
        for c in range(count if count > 1 else 0):
            first, second = curves[l, c], curves[l, (c + 1) % count]
            constraints.append(Sketcher.Constraint("Coincident", first[0], first[2], second[0], second[1]))
    for (l, c), (index, _, _) in curves.items():
        curve = loops[l]["curves"][c]
        for kind, axis in (("Horizontal", 1), ("Vertical", 0)):
            if curve["type"] == "line" and curve["start"][axis] == curve["end"][axis]:
                constraints.append(Sketcher.Constraint(kind, index))
    # as one list: the sketch solves once per call to addConstraint, so once instead of per constraint
    if constraints:
        sketch.addConstraint(constraints)
    sketch.solve()
    conflicting, redundant = solver_lists(sketch)
    for number in sorted(set(conflicting) | set(redundant), reverse=True):
        sketch.delConstraint(number - 1)
        report["skipped"].append(f"constraint {number}: conflicting or redundant")
    report["skipped"].append(f"{len(curves)} curves: no relations, dimensions or degrees of freedom counted")


def constrain(sketch, cylinder, curves, size, report):
    """The constraints a designer would set (see secad.cad.freecad); what the solver refused goes to
    the report."""
    loops = cylinder["loops"]
    joints = []  # (curve, next curve) for consecutive curves of each loop
    for l, loop in enumerate(loops):
        count = len(loop["curves"])
        joints += [((l, c), (l, (c + 1) % count)) for c in range(count if count > 1 else 0)]
    meeting = {frozenset(joint) for joint in joints}
    tangent_joints = set()
    for relation in cylinder["relations"]:
        pairs = [frozenset((tuple(relation["curves"][0]), tuple(other))) for other in relation["curves"][1:]]
        if relation["type"] == "tangent":
            tangent_joints |= {pair for pair in pairs if pair in meeting}
    # where consecutive curves of a loop meet; a tangency named there says coincidence too
    for a, b in joints:
        kind = "Tangent" if frozenset((a, b)) in tangent_joints else "Coincident"
        first, second = curves[a], curves[b]
        status = attempt(sketch, Sketcher.Constraint(kind, first[0], first[2], second[0], second[1]), size)
        if status < 0 and kind == "Tangent":
            # the joint must stay closed even where the tangency does not hold closely enough
            report["skipped"].append(f"Tangent of curves {a} and {b}: {REFUSED[status]}")
            kind = "Coincident"
            status = attempt(sketch, Sketcher.Constraint(kind, first[0], first[2], second[0], second[1]), size)
        if status < 0:
            report["skipped"].append(f"{kind} of curves {a} and {b}: {REFUSED[status]}")
    # lines that are exactly horizontal or vertical
    for (l, c), (index, _, _) in curves.items():
        curve = loops[l]["curves"][c]
        for kind, axis in (("Horizontal", 1), ("Vertical", 0)):
            if curve["type"] == "line" and curve["start"][axis] == curve["end"][axis]:
                status = attempt(sketch, Sketcher.Constraint(kind, index), size)
                if status < 0:
                    report["skipped"].append(f"{kind} of curve {(l, c)}: {REFUSED[status]}")
    # the program's relations; curves made equal share one dimension (the solver can take a second
    # length of an equal pair, and then finds the sketch redundant at the next dimension)
    equal_to = {}  # curve -> the first curve of its equality
    for relation in cylinder["relations"]:
        named = [tuple(pair) for pair in relation["curves"]]
        if any(pair not in curves for pair in named):
            report["skipped"].append(f"{relation['type']} {relation['curves']}: no such curve")
            continue
        for other, constraint in relation_constraints(relation["type"], named, curves, tangent_joints):
            status = attempt(sketch, constraint, size)
            if status < 0:
                report["skipped"].append(f"{relation['type']} {relation['curves']}: {REFUSED[status]}")
            elif relation["type"] in ("equal_length", "equal_radius"):
                equal_to.setdefault(other, equal_to.get(named[0], named[0]))
    # dimensions, from the solved geometry
    dimensioned = set()
    for l, loop in enumerate(loops):
        index, start, _ = curves[l, 0]
        vertex = start if start is not None else (3 if loop["curves"][0]["type"] == "circle" else None)
        if vertex is not None:
            where = sketch.getPoint(index, vertex)
            attempt(sketch, Sketcher.Constraint("DistanceX", index, vertex, where.x), size, f"x_{l}")
            attempt(sketch, Sketcher.Constraint("DistanceY", index, vertex, where.y), size, f"y_{l}")
        for c, curve in enumerate(loop["curves"]):
            group = equal_to.get((l, c), (l, c))
            if group in dimensioned:
                continue
            dimension = curve_dimension(sketch, curve, curves[l, c])
            if dimension is not None and attempt(sketch, dimension[1], size, f"{dimension[0]}_{l}_{c}") >= 0:
                dimensioned.add(group)


def dimension_free_parameters(sketch, cylinder, curves, size, report):
    """Dimensions, one at a time, for the curves the solver still finds free (FreeCAD 0.20's dependent
    parameters), until none is or none is taken; what stays free goes to the report. Not in sketches
    with B-splines, whose poles are no designer's dimensions."""
    splines = any(curve["type"] == "bspline" for loop in cylinder["loops"] for curve in loop["curves"])
    if splines or not hasattr(sketch, "getGeometryWithDependentParameters"):
        return
    where = {placed[0]: (key, placed) for key, placed in curves.items()}
    refused = set()  # (geometry, vertex, dimension) the solver did not take: not tried again
    for _ in range(3 * len(sketch.Geometry) + 1):  # each round fixes at least one parameter
        sketch.solve()
        free = sorted({index for index, _ in sketch.getGeometryWithDependentParameters() if index in where})
        if not free or not any(_dimension_one(sketch, cylinder, where[index], size, refused) for index in free):
            break
    if free:
        report["free"] = free


def _dimension_one(sketch, cylinder, found, size, refused):
    """Whether one dimension of a curve (its own, else a vertex's x or y) was taken."""
    (l, c), placed = found
    index = placed[0]
    dimension = curve_dimension(sketch, cylinder["loops"][l]["curves"][c], placed)
    candidates = [] if dimension is None else [((index, 0), dimension[0], f"{dimension[0]}_{l}_{c}")]
    candidates += [((index, vertex), axis, f"{axis}_{l}_{c}_{vertex}")
                   for vertex in VERTICES.get(sketch.Geometry[index].TypeId, ()) for axis in ("x", "y")]
    for (_, vertex), kind, name in candidates:
        if (index, vertex, kind) in refused:
            continue
        if vertex == 0:
            constraint = dimension[1]
        else:
            point = sketch.getPoint(index, vertex)
            constraint = Sketcher.Constraint(f"Distance{kind.upper()}", index, vertex, getattr(point, kind))
        if attempt(sketch, constraint, size, name) >= 0:
            return True
        refused.add((index, vertex, kind))
    return False


def curve_dimension(sketch, curve, placed):
    """A curve's dimension and its name: a line's length (along x or y if it is horizontal or
    vertical), an arc's radius, a circle's diameter; None for a B-spline."""
    index, start, end = placed
    kind = curve["type"]
    if kind == "arc":
        return "radius", Sketcher.Constraint("Radius", index, sketch.Geometry[index].Radius)
    if kind == "circle":
        return "diameter", Sketcher.Constraint("Diameter", index, 2 * sketch.Geometry[index].Radius)
    if kind != "line":
        return None
    a, b = sketch.getPoint(index, start), sketch.getPoint(index, end)
    for axis, kind in ((1, "DistanceX"), (0, "DistanceY")):
        if curve["start"][axis] == curve["end"][axis]:  # horizontal (axis 1) or vertical (axis 0)
            along = b.x - a.x if axis == 1 else b.y - a.y
            ends = (start, end) if along >= 0 else (end, start)
            return "length", Sketcher.Constraint(kind, index, ends[0], index, ends[1], abs(along))
    return "length", Sketcher.Constraint("Distance", index, (b - a).Length)


def relation_constraints(kind, named, curves, tangent_joints):
    """Sketcher constraints for a relation, each with the curve it constrains: between its first curve
    and each other one (on each curve for horizontal and vertical); tangent joints of consecutive
    curves are set in place of their coincidence instead."""
    if kind in ("horizontal", "vertical"):
        return [(pair, Sketcher.Constraint(kind.capitalize(), curves[pair][0])) for pair in named]
    first = curves[named[0]][0]
    made = []
    for pair in named[1:]:
        other = curves[pair][0]
        if kind == "tangent" and frozenset((named[0], pair)) in tangent_joints:
            continue
        if kind == "concentric":
            made.append((pair, Sketcher.Constraint("Coincident", first, 3, other, 3)))
        else:
            sketcher_kind = {"parallel": "Parallel", "perpendicular": "Perpendicular", "equal_length": "Equal",
                             "equal_radius": "Equal", "tangent": "Tangent"}[kind]
            made.append((pair, Sketcher.Constraint(sketcher_kind, first, other)))
    return made


def degrees_of_freedom(sketch, size):
    """The degrees of freedom the sketch has left and how they were counted: from the rank of its
    constraints ("rank") where they are all of the kinds modelled here, else ("locks") by locking
    every vertex's x and y and every radius in turn and counting the locks that the solver takes
    without redundancy."""
    counted = rank_degrees_of_freedom(sketch)
    if counted is not None:
        return counted, "rank"
    locks = []
    for index, vertex in vertices(sketch):
        where = sketch.getPoint(index, vertex)
        locks += [Sketcher.Constraint("DistanceX", index, vertex, where.x),
                  Sketcher.Constraint("DistanceY", index, vertex, where.y)]
    for index, geometry in enumerate(sketch.Geometry):
        if geometry.TypeId in ("Part::GeomArcOfCircle", "Part::GeomCircle"):
            locks.append(Sketcher.Constraint("Radius", index, geometry.Radius))
    count = len(sketch.Constraints)
    taken = sum(attempt(sketch, lock, size) >= 0 for lock in locks)
    for index in reversed(range(count, len(sketch.Constraints))):
        sketch.delConstraint(index)
    sketch.solve()
    return taken, "locks"


def solver_lists(sketch):
    """The conflicting and redundant constraints (1-based) that FreeCAD's solver finds on the sketch."""
    solver = Sketcher.Sketch()
    for geometry in sketch.Geometry:
        solver.addGeometry(geometry)
    for constraint in sketch.Constraints:
        solver.addConstraint(constraint)
    solver.solve()
    return list(solver.Conflicts), list(solver.Redundancies)


def cylinder_feature(doc, cylinder, report):
    """The sketch and its extrusion, symmetric about the sketch's plane: a PartDesign Body and Pad when
    the sketch is one region (one outer loop, no islands), else a Part Extrusion. A tapered cylinder's
    sketch is on its bottom plane and extruded by the whole height along the normal, drafted by
    TaperAngle (a Part Extrusion where a hole is a circle, see below): FreeCAD's positive angle moves
    the material's outline outward (outer loops grow, holes shrink, corners stay sharp), the
    program's taper inward, so the angle is the taper's negative."""
    i = cylinder["index"]
    taper = cylinder.get("taper", 0.0)
    one_region = sum(loop["depth"] == 0 for loop in cylinder["loops"]) == 1 and all(
        loop["depth"] <= 1 for loop in cylinder["loops"])
    if taper != 0.0 and any(loop["depth"] == 1 and len(loop["curves"]) == 1 for loop in cylinder["loops"]):
        # FreeCAD 0.20's tapered Pad offsets a hole of one edge (a circle) without negating the offset,
        # which drafts it the right way only inside an outer circle: inside a polygon or a slot the
        # hole grows with the material. Part Extrusion drafts every hole against its outer loop.
        one_region = False
    if one_region:
        body = doc.addObject("PartDesign::Body", f"Body{i}")
        sketch = body.newObject("Sketcher::SketchObject", f"Sketch{i}")
    else:
        sketch = doc.addObject("Sketcher::SketchObject", f"Sketch{i}")
    sketch.MapMode = "Deactivated"
    sketch.Placement = placement(cylinder)
    curves = {}
    for l, loop in enumerate(cylinder["loops"]):
        for c, curve in enumerate(loop["curves"]):
            curves[l, c] = add_curve(sketch, curve)
    entry = {"sketch": sketch.Name, "cylinder": i, "skipped": []}
    size = Part.Compound([sketch.Geometry[index].toShape() for index, _, _ in curves.values()]).BoundBox.DiagonalLength
    started = time.perf_counter()
    large = len(curves) > LARGE_SKETCH
    if large:
        constrain_large(sketch, cylinder, curves, entry)
    else:
        constrain(sketch, cylinder, curves, size, entry)
        dimension_free_parameters(sketch, cylinder, curves, size, entry)
    entry["status"] = sketch.solve()
    counted = time.perf_counter()
    entry["dof"], entry["dof_from"] = (None, None) if large else degrees_of_freedom(sketch, size)
    report["seconds"]["constraints"] += counted - started
    report["seconds"]["dof"] += time.perf_counter() - counted
    entry["constraints"] = len(sketch.Constraints)
    entry["dimensions"] = sum(c.Type in DIMENSIONED for c in sketch.Constraints)
    entry["conflicting"], entry["redundant"] = solver_lists(sketch)
    report["sketches"].append(entry)
    if one_region:
        pad = body.newObject("PartDesign::Pad", f"Pad{i}")
        pad.Profile = sketch
        if taper != 0.0:
            pad.Length = cylinder["height"]
            pad.TaperAngle = -taper
            return body
        pad.Midplane = True
        pad.Length = cylinder["height"]
        return body
    extrusion = doc.addObject("Part::Extrusion", f"Extrusion{i}")
    extrusion.Base = sketch
    extrusion.DirMode = "Normal"
    extrusion.Solid = True
    if taper != 0.0:
        extrusion.LengthFwd = cylinder["height"]
        extrusion.TaperAngle = -taper
    else:
        extrusion.Symmetric = True
        extrusion.LengthFwd = cylinder["height"]
    extrusion.FaceMakerClass = "Part::FaceMakerBullseye"
    return extrusion


def combined(doc, node, features, counter):
    """The feature of a boolean (sub)tree."""
    if isinstance(node, int):
        return features[node]
    operands = [combined(doc, operand, features, counter) for operand in node["operands"]]
    counter[0] += 1
    if node["operation"] == "union" or len(operands) == 1:
        if len(operands) == 1:
            return operands[0]
        fusion = doc.addObject("Part::MultiFuse", f"Union{counter[0]}")
        fusion.Shapes = operands
        fusion.Refine = True
        return fusion
    tool = operands[1]
    if len(operands) > 2:
        tool = doc.addObject("Part::MultiFuse", f"Tools{counter[0]}")
        tool.Shapes = operands[1:]
    cut = doc.addObject("Part::Cut", f"Difference{counter[0]}")
    cut.Base, cut.Tool = operands[0], tool
    cut.Refine = True
    return cut


def edge_blend(doc, model, blend, number):
    """A Part Fillet (radius `size`) or Part Chamfer (`size` on both faces) of the model's edges
    nearest the blend's points."""
    doc.recompute()
    edges = model.Shape.Edges
    nearest = [min(range(len(edges)), key=lambda i: edges[i].distToShape(Part.Vertex(V(*point)))[0])
               for point in blend["edges"]]
    kind = blend["operation"].capitalize()
    feature = doc.addObject(f"Part::{kind}", f"{kind}{number}")
    feature.Base = model
    feature.Edges = [(i + 1, blend["size"], blend["size"]) for i in nearest]
    return feature


def mesh_volume(shape):
    """The volume of a triangulation within 1e-3 of the shape's size and 0.1 rad of its curves, good
    to about 5e-4: Shape.Volume, OpenCascade's exact integration, is percent-level off on extruded
    B-spline faces, and Shape.tessellate meshes such a face with a hundred times the triangles its
    deflection needs (minutes where MeshPart's mesher takes a fraction of a second)."""
    import MeshPart

    return MeshPart.meshFromShape(Shape=shape, LinearDeflection=1e-3 * shape.BoundBox.DiagonalLength,
                                  AngularDeflection=0.1, Relative=False).Volume


def show_only(path, model, features):
    """Make the saved document open with only the model shown. Without its GUI, FreeCAD saves no
    GuiDocument.xml (where the GUI keeps what it shows), and the GUI then shows nothing at all.
    (FreeCAD 0.20 reads this file only with its <Expand /> element.)"""
    import zipfile

    entries = "".join(
        f'<ViewProvider name="{feature.Name}" expanded="0"><Properties Count="1" TransientCount="0">'
        f'<Property name="Visibility" type="App::PropertyBool" status="1">'
        f'<Bool value="{str(feature is model).lower()}"/></Property></Properties></ViewProvider>\n'
        for feature in features
    )
    xml = (f'<?xml version="1.0" encoding="utf-8"?>\n<Document SchemaVersion="1" HasExpansion="1">\n<Expand />\n'
           f'<ViewProviderData Count="{len(features)}">\n{entries}</ViewProviderData>\n<Camera settings=""/>\n'
           "</Document>\n")
    with zipfile.ZipFile(path, "a") as archive:
        if "GuiDocument.xml" not in archive.namelist():
            archive.writestr("GuiDocument.xml", xml, compress_type=zipfile.ZIP_DEFLATED)


def build():
    report = {"sketches": [], "errors": [], "seconds": {"constraints": 0.0, "dof": 0.0}}
    doc = App.newDocument("model")
    features = {cylinder["index"]: cylinder_feature(doc, cylinder, report) for cylinder in CYLINDERS}
    model = combined(doc, TREE, features, [0])
    if TRIM is not None:
        box = doc.addObject("Part::Box", "TrimBox")
        box.Length, box.Width, box.Height = (TRIM[1][k] - TRIM[0][k] for k in range(3))
        box.Placement = App.Placement(V(*TRIM[0]), App.Rotation())
        trim = doc.addObject("Part::Common", "Trim")
        trim.Base, trim.Tool = model, box
        trim.Refine = True
        model = trim
    for number, blend in enumerate(EDGE_BLENDS, start=1):
        model = edge_blend(doc, model, blend, number)
    model.Label = "Model"
    started = time.perf_counter()
    doc.recompute()
    report["seconds"]["recompute"] = time.perf_counter() - started
    for feature in doc.Objects:
        if "Invalid" in feature.State or "Error" in feature.State:
            report["errors"].append(f"{feature.Name}: {', '.join(feature.State)}")
    shape = model.Shape
    report["model"] = model.Name
    report["solids"] = len(shape.Solids) if not shape.isNull() else 0
    report["valid"] = report["solids"] > 0 and shape.isValid()
    started = time.perf_counter()
    report["volume"] = mesh_volume(shape) if report["valid"] else 0.0
    report["seconds"]["volume"] = time.perf_counter() - started
    path = FCSTD if os.path.isabs(FCSTD) else os.path.join(os.path.dirname(os.path.abspath(__file__)), FCSTD)
    if App.GuiUp:
        for feature in doc.Objects:
            feature.ViewObject.Visibility = feature is model
    doc.saveAs(path)
    if not App.GuiUp:
        show_only(path, model, doc.Objects)
    report["fcstd"] = path
    print("SECAD-FREECAD-REPORT " + json.dumps(report))


build()
