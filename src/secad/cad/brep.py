"""B-rep construction of sketch-extrude cylinders from plain curve data, on OpenCascade.

Sketch coordinates are 2D points in a cylinder's sketch plane. A plane is given by its origin and a
rotation whose rows are the plane's x axis, y axis and normal in world coordinates, so a sketch point
(u, v) at height w lies at  origin + u * rotation[0] + v * rotation[1] + w * rotation[2].
A loop is a closed chain of curves, counter-clockwise; a profile is an outer loop with hole loops.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from OCP.Bnd import Bnd_Box
from OCP.BOPAlgo import BOPAlgo_GlueEnum
from OCP.BRep import BRep_Tool
from OCP.BRepAdaptor import BRepAdaptor_Curve, BRepAdaptor_Surface
from OCP.BRepAlgoAPI import BRepAlgoAPI_Common, BRepAlgoAPI_Cut, BRepAlgoAPI_Fuse
from OCP.BRepBndLib import BRepBndLib
from OCP.BRepBuilderAPI import (
    BRepBuilderAPI_MakeEdge,
    BRepBuilderAPI_MakeFace,
    BRepBuilderAPI_MakePolygon,
    BRepBuilderAPI_MakeSolid,
    BRepBuilderAPI_MakeVertex,
    BRepBuilderAPI_MakeWire,
    BRepBuilderAPI_Sewing,
    BRepBuilderAPI_Transform,
)
from OCP.BRepCheck import BRepCheck_Analyzer
from OCP.BRepClass import BRepClass_FaceClassifier
from OCP.BRepClass3d import BRepClass3d_SolidClassifier
from OCP.BRepExtrema import BRepExtrema_DistShapeShape
from OCP.BRepFilletAPI import BRepFilletAPI_MakeChamfer, BRepFilletAPI_MakeFillet
from OCP.BRepGProp import BRepGProp
from OCP.BRepMesh import BRepMesh_IncrementalMesh
from OCP.BRepOffsetAPI import BRepOffsetAPI_ThruSections
from OCP.BRepPrimAPI import BRepPrimAPI_MakeBox, BRepPrimAPI_MakePrism
from OCP.BRepTools import BRepTools
from OCP.collections import (
    Array1_double,
    Array1_gp_Pnt,
    Array1_int,
    IndexedMap_TopoDS_Shape_TopTools_ShapeMapHasher,
    List_TopoDS_Shape,
)
from OCP.GC import GC_MakeArcOfCircle, GC_MakeSegment
from OCP.GCPnts import GCPnts_AbscissaPoint
from OCP.Geom import Geom_BSplineCurve
from OCP.GeomAbs import GeomAbs_Line
from OCP.gp import gp_Ax2, gp_Ax3, gp_Circ, gp_Dir, gp_Pln, gp_Pnt, gp_Pnt2d, gp_Trsf, gp_Vec
from OCP.GProp import GProp_GProps
from OCP.IFSelect import IFSelect_ReturnStatus
from OCP.ShapeFix import ShapeFix_Shape, ShapeFix_Solid
from OCP.ShapeUpgrade import ShapeUpgrade_UnifySameDomain
from OCP.STEPControl import STEPControl_Reader
from OCP.TopAbs import TopAbs_EDGE, TopAbs_FACE, TopAbs_SHELL, TopAbs_SOLID, TopAbs_State, TopAbs_VERTEX
from OCP.TopExp import TopExp, TopExp_Explorer
from OCP.TopLoc import TopLoc_Location
from OCP.TopoDS import TopoDS, TopoDS_Edge, TopoDS_Face, TopoDS_Shape, TopoDS_Wire

from secad.cad.triangulation import wound

Point2 = Sequence[float]


class BrepError(Exception):
    """OpenCascade could not build a curve, loop, face or solid from the given numbers."""


def _point(p: Point2) -> gp_Pnt:
    return gp_Pnt(float(p[0]), float(p[1]), 0.0)


def line(start: Point2, end: Point2) -> TopoDS_Edge:
    """A straight segment from `start` to `end`."""
    segment = GC_MakeSegment(_point(start), _point(end))
    if not segment.IsDone():
        raise BrepError(f"line {tuple(start)} -> {tuple(end)} is degenerate")
    return BRepBuilderAPI_MakeEdge(segment.Value()).Edge()


def arc(start: Point2, mid: Point2, end: Point2) -> TopoDS_Edge:
    """The circular arc from `start` through `mid` to `end`."""
    arc_curve = GC_MakeArcOfCircle(_point(start), _point(mid), _point(end))
    if not arc_curve.IsDone():
        raise BrepError(f"arc {tuple(start)} -> {tuple(mid)} -> {tuple(end)}: the points are collinear")
    return BRepBuilderAPI_MakeEdge(arc_curve.Value()).Edge()


def circle(center: Point2, radius: float) -> TopoDS_Edge:
    """A full circle, counter-clockwise."""
    if radius <= 0:
        raise BrepError(f"circle radius {radius} is not positive")
    axis = gp_Ax2(_point(center), gp_Dir(0.0, 0.0, 1.0))
    return BRepBuilderAPI_MakeEdge(gp_Circ(axis, float(radius))).Edge()


def bspline(
    degree: int,
    knots: Sequence[float],
    multiplicities: Sequence[int],
    control_points: Sequence[Point2],
    periodic: bool,
) -> TopoDS_Edge:
    """A B-spline curve in OpenCascade's form: distinct knots with their multiplicities.

    For a periodic curve the control points are not repeated and the first and last knot bound
    one period.
    """
    poles = Array1_gp_Pnt(1, len(control_points))
    for i, p in enumerate(control_points, start=1):
        poles.SetValue(i, _point(p))
    knot_values = Array1_double(1, len(knots))
    knot_multiplicities = Array1_int(1, len(knots))
    for i, (knot, multiplicity) in enumerate(zip(knots, multiplicities, strict=True), start=1):
        knot_values.SetValue(i, float(knot))
        knot_multiplicities.SetValue(i, int(multiplicity))
    try:
        curve = Geom_BSplineCurve(poles, knot_values, knot_multiplicities, int(degree), bool(periodic))
    except Exception as error:  # OCP raises Standard_ConstructionError for inconsistent data
        raise BrepError(f"B-spline of degree {degree} with {len(control_points)} poles: {error}") from error
    return BRepBuilderAPI_MakeEdge(curve).Edge()


def loop(edges: Sequence[TopoDS_Edge]) -> TopoDS_Wire:
    """A closed wire from edges given in order."""
    builder = BRepBuilderAPI_MakeWire()
    for edge in edges:
        builder.Add(edge)
        if not builder.IsDone():
            raise BrepError(f"the curves of a loop do not connect (wire error {builder.Error()})")
    wire = builder.Wire()
    if not wire.Closed():
        raise BrepError("a loop is not closed")
    return wire


def profile(outer: TopoDS_Wire, holes: Sequence[TopoDS_Wire] = ()) -> TopoDS_Face:
    """A planar face bounded by a counter-clockwise outer loop, minus counter-clockwise hole loops."""
    face_builder = BRepBuilderAPI_MakeFace(gp_Pln(gp_Ax3()), outer, True)
    if not face_builder.IsDone():
        raise BrepError(f"no face from the outer loop (face error {face_builder.Error()})")
    for hole in holes:
        # OpenCascade wants holes clockwise with respect to the face normal
        face_builder.Add(TopoDS.Wire(hole.Reversed()))
    return face_builder.Face()


def _placement(origin: Sequence[float], rotation: Sequence[Sequence[float]]) -> gp_Trsf:
    x_axis = gp_Dir(*map(float, rotation[0]))
    normal = gp_Dir(*map(float, rotation[2]))
    placement = gp_Trsf()
    placement.SetTransformation(gp_Ax3(gp_Pnt(*map(float, origin)), normal, x_axis), gp_Ax3())
    return placement


def cylinder(
    origin: Sequence[float],
    rotation: Sequence[Sequence[float]],
    half_height: float,
    profiles: Sequence[TopoDS_Face],
) -> TopoDS_Shape:
    """Extrude the profiles from -h to +h along the plane normal and place them; their union."""
    if half_height <= 0:
        raise BrepError(f"half height {half_height} is not positive")
    if not profiles:
        raise BrepError("no profile to extrude")
    lift = gp_Trsf()
    lift.SetTranslation(gp_Vec(0.0, 0.0, -float(half_height)))
    prisms = []
    for face in profiles:
        lowered = BRepBuilderAPI_Transform(face, lift, True).Shape()
        prism = BRepPrimAPI_MakePrism(lowered, gp_Vec(0.0, 0.0, 2.0 * float(half_height)), True)
        if not prism.IsDone():
            raise BrepError("the extrusion failed")
        prisms.append(prism.Shape())
    solid = prisms[0]
    for prism in prisms[1:]:
        solid = fuse(solid, prism)
    return BRepBuilderAPI_Transform(solid, _placement(origin, rotation), True).Shape()


def _lifted(shape: TopoDS_Shape, height: float) -> TopoDS_Shape:
    lift = gp_Trsf()
    lift.SetTranslation(gp_Vec(0.0, 0.0, float(height)))
    return BRepBuilderAPI_Transform(shape, lift, True).Shape()


def _explored(shape: TopoDS_Shape, kind: Any, cast: Any) -> list[Any]:
    """The sub-shapes of one kind (a TopAbs value) in a shape, in the explorer's order, each cast
    (TopoDS.Edge, TopoDS.Solid, ...)."""
    found = []
    explorer = TopExp_Explorer(shape, kind)
    while explorer.More():
        found.append(cast(explorer.Current()))
        explorer.Next()
    return found


def _edges_of(wire: TopoDS_Wire) -> list[TopoDS_Edge]:
    return _explored(wire, TopAbs_EDGE, TopoDS.Edge)


def solids_of(shape: TopoDS_Shape) -> list[Any]:
    """The TopoDS_Solids in a shape."""
    return _explored(shape, TopAbs_SOLID, TopoDS.Solid)


def _side(bottom: TopoDS_Edge, top: TopoDS_Edge) -> TopoDS_Face:
    """The face between an edge at -h and its drafted copy at +h: a plane between two lines (four
    corners), a cone between two arcs or circles of one axis."""
    curve = BRepAdaptor_Curve(bottom)
    if curve.GetType() == GeomAbs_Line:
        corners = []
        for edge in (bottom, top):
            ends = BRepAdaptor_Curve(edge)
            corners.append((ends.Value(ends.FirstParameter()), ends.Value(ends.LastParameter())))
        polygon = BRepBuilderAPI_MakePolygon(corners[0][0], corners[0][1], corners[1][1], corners[1][0], True)
        face = BRepBuilderAPI_MakeFace(polygon.Wire(), True)
        if not face.IsDone():
            raise BrepError("a drafted side of lines is not planar")
        return face.Face()
    # ThruSections rules two circles of one axis into a conical face
    loft = BRepOffsetAPI_ThruSections(False, True)
    loft.CheckCompatibility(False)
    for edge in (bottom, top):
        loft.AddWire(BRepBuilderAPI_MakeWire(edge).Wire())
    loft.Build()
    if not loft.IsDone():
        raise BrepError("a drafted side of arcs failed")
    explorer = TopExp_Explorer(loft.Shape(), TopAbs_FACE)
    return TopoDS.Face(explorer.Current())


def _ruled(bottom: TopoDS_Wire, top: TopoDS_Wire, half_height: float) -> TopoDS_Shape:
    """The solid between a wire at -h and a wire at +h (both drawn in the plane z = 0) whose edges
    correspond in order: the two planar faces they bound and between each pair of edges a plane
    (lines) or a cone (arcs of one axis), sewn into a closed shell. Analytic faces keep the booleans
    and the meshing of a drafted extrusion as cheap as an upright one's."""
    low, high = TopoDS.Wire(_lifted(bottom, -half_height)), TopoDS.Wire(_lifted(top, half_height))
    low_edges, high_edges = _edges_of(low), _edges_of(high)
    if len(low_edges) != len(high_edges):
        raise BrepError("a drafted loop's top has other edges than its bottom")
    sewing = BRepBuilderAPI_Sewing(1e-7 * max(1.0, diagonal(low)))
    for wire in (low, high):
        sewing.Add(BRepBuilderAPI_MakeFace(wire, True).Face())
    for a, b in zip(low_edges, high_edges, strict=True):
        sewing.Add(_side(a, b))
    sewing.Perform()
    shells = TopExp_Explorer(sewing.SewedShape(), TopAbs_SHELL)
    if not shells.More():
        raise BrepError("the drafted sides do not close")
    solid = BRepBuilderAPI_MakeSolid(TopoDS.Shell(shells.Current()))
    if not solid.IsDone():
        raise BrepError("the drafted sides make no solid")
    fixed = ShapeFix_Solid(solid.Solid())
    fixed.Perform()
    shape = fixed.Solid()
    if signed_volume(shape) < 0.0:
        shape = shape.Reversed()
    return shape


def tapered_cylinder(
    origin: Sequence[float],
    rotation: Sequence[Sequence[float]],
    half_height: float,
    regions: Sequence[tuple[tuple[TopoDS_Wire, TopoDS_Wire], Sequence[tuple[TopoDS_Wire, TopoDS_Wire]]]],
) -> TopoDS_Shape:
    """A drafted extrusion from -h to +h, placed: per region its outer loop's (bottom, top) wires and
    its holes' (bottom, top) wires, each drawn in the plane z = 0; the outer solid minus the holes',
    and the regions' union."""
    if half_height <= 0:
        raise BrepError(f"half height {half_height} is not positive")
    if not regions:
        raise BrepError("no profile to extrude")
    solids = []
    for outer, holes in regions:
        solid = _ruled(*outer, half_height)
        for hole in holes:
            solid = cut(solid, _ruled(*hole, half_height))
        solids.append(solid)
    shape = solids[0]
    for solid in solids[1:]:
        shape = fuse(shape, solid)
    return BRepBuilderAPI_Transform(shape, _placement(origin, rotation), True).Shape()


def signed_volume(shape: TopoDS_Shape) -> float:
    """OpenCascade's volume integral: negative for an inside-out solid."""
    properties = GProp_GProps()
    BRepGProp.VolumeProperties_s(shape, properties)
    return float(properties.Mass())


def step_signed_volume(path: str) -> float:
    """The signed volume of what a STEP file reads back as (0 for nothing readable)."""
    reader = STEPControl_Reader()
    if reader.ReadFile(str(path)) != IFSelect_ReturnStatus.IFSelect_RetDone:
        return 0.0
    reader.TransferRoots()
    return signed_volume(reader.OneShape())


def step_reads_inside_out(volume: float, read_back: float) -> bool:
    """Whether a STEP file written from a shape of signed `volume` reads back inside-out (its signed
    volume `read_back`, `step_signed_volume`) although the shape is not.

    Seen on fine-tuned models: a solid that BRepCheck passes, of positive volume, reads back from
    OpenCascade's own STEP writer with the same volume negated. Writing the reversed shape then reads
    back right, so the writers check and rewrite.
    """
    return volume > 0 and read_back < 0


def fuse(first: TopoDS_Shape, second: TopoDS_Shape) -> TopoDS_Shape:
    """Boolean union; raises BrepError when OpenCascade reports a failure."""
    operation = BRepAlgoAPI_Fuse(first, second)
    if not operation.IsDone():
        raise BrepError("the boolean union failed")
    return operation.Shape()


def cut(first: TopoDS_Shape, second: TopoDS_Shape) -> TopoDS_Shape:
    """Boolean difference, `first` minus `second`; raises BrepError when OpenCascade reports a failure."""
    operation = BRepAlgoAPI_Cut(first, second)
    if not operation.IsDone():
        raise BrepError("the boolean difference failed")
    return operation.Shape()


def common(first: TopoDS_Shape, second: TopoDS_Shape) -> TopoDS_Shape:
    """Boolean intersection; raises BrepError when OpenCascade reports a failure."""
    operation = BRepAlgoAPI_Common(first, second)
    if not operation.IsDone():
        raise BrepError("the boolean intersection failed")
    return operation.Shape()


def symmetric_difference_volume(first: TopoDS_Shape, second: TopoDS_Shape) -> float:
    """The volume of the material in one solid but not the other: vol(A) + vol(B) - 2 vol(A and B).
    Zero (to the mesh tolerance of `volume`) exactly when the two are the same solid, wherever they are."""
    return volume(first) + volume(second) - 2 * volume(common(first, second))


def box(lower: Sequence[float], upper: Sequence[float]) -> TopoDS_Shape:
    """The axis-aligned box between two opposite corners."""
    return BRepPrimAPI_MakeBox(gp_Pnt(*map(float, lower)), gp_Pnt(*map(float, upper))).Shape()


def trimmed(
    model: TopoDS_Shape, lower: Sequence[float], upper: Sequence[float], check: bool = True
) -> tuple[TopoDS_Shape, str | None]:
    """The part of `model` inside the axis-aligned box [lower, upper], or `model` itself and the reason
    when the intersection fails, is invalid, leaves nothing or (with `check`) disagrees with the
    model at sample points in the box."""
    try:
        inside = common(model, box(lower, upper))
    except BrepError as error:
        return model, str(error)
    if not TopExp_Explorer(inside, TopAbs_SOLID).More():
        return model, "nothing of the model lies inside the box"
    inside, found = checked(inside)
    if found:
        return model, "the trimmed solid is invalid: " + "; ".join(found)
    if not check:
        return inside, None
    disagree, occupied = disagreement(inside, [model], lower, upper, by_triangles=True)
    if disagree > max(3, DISAGREEMENT * occupied):
        return model, (
            f"the trimmed solid and the model disagree at {disagree} sample points in the box"
            f" (the model holds {occupied})"
        )
    return inside, None


# Share of the points in a solid at which the result of a boolean on it may classify otherwise
# (points on a face can fall either way) before the boolean counts as wrong.
DISAGREEMENT = 0.02


def disagreement(
    shape: TopoDS_Shape,
    reference: Sequence[TopoDS_Shape],
    lower: Sequence[float],
    upper: Sequence[float],
    count: int = 8,
    by_triangles: bool = False,
) -> tuple[int, int]:
    """At a count^3 grid of points in the box [lower, upper], how many `shape` holds otherwise than
    the union of the `reference` solids would, and how many lie in that union.

    OpenCascade's booleans can come back valid but wrong, and the points are the check. By default
    OpenCascade's point classifier decides them: it reads each solid's faces as OpenCascade's later
    operations on it will, so a glued union it finds wrong is refused even where the union's
    triangles enclose the right volume. `by_triangles`: the winding number of each solid's
    triangulation decides them, which sees missing material (a trim that drops most of a plate) at
    the same cost on any surface, where the classifier takes tens of milliseconds a point on a
    trimmed B-spline face. A point on a face, or within the triangulation's deflection of one, can
    fall either way, which the callers' allowance covers.
    """
    steps = (np.arange(count) + 0.5) / count
    u, v, w = np.meshgrid(steps, steps, steps, indexing="ij")
    low, high = np.asarray(lower, dtype=np.float64), np.asarray(upper, dtype=np.float64)
    points = low + (high - low) * np.stack([u, v, w], axis=-1).reshape(-1, 3)
    held = [(wound if by_triangles else _classified)(solid, points) for solid in (shape, *reference)]
    inside = np.logical_or.reduce(held[1:]) if reference else np.zeros(len(points), dtype=bool)
    return int(np.count_nonzero(held[0] != inside)), int(np.count_nonzero(inside))


def _classified(solid: TopoDS_Shape, points: np.ndarray) -> np.ndarray:
    """Which points OpenCascade's classifier finds inside the solid or on its boundary."""
    classifier = BRepClass3d_SolidClassifier(solid)
    held = np.zeros(len(points), dtype=bool)
    for index, point in enumerate(points.tolist()):
        classifier.Perform(gp_Pnt(*point), 1e-7)
        held[index] = classifier.State() != TopAbs_State.TopAbs_OUT
    return held


def bounds(shape: TopoDS_Shape) -> tuple[list[float], list[float]]:
    """The lower and upper corner of the shape's bounding box."""
    box = Bnd_Box()
    BRepBndLib.Add_s(shape, box)
    low, high = box.CornerMin(), box.CornerMax()
    return [low.X(), low.Y(), low.Z()], [high.X(), high.Y(), high.Z()]


def problems(shape: TopoDS_Shape) -> list[str]:
    """What BRepCheck finds wrong with a shape; empty when it is a valid solid."""
    if shape is None or shape.IsNull():
        return ["the shape is empty"]
    analyzer = BRepCheck_Analyzer(shape)
    found: list[str] = []
    if not analyzer.IsValid():
        found.append("BRepCheck found defects: " + ", ".join(_defects(analyzer, shape)))
    explorer = TopExp_Explorer(shape, TopAbs_SOLID)
    if not explorer.More():
        found.append("the shape holds no solid")
    else:
        # the exact integration is imprecise (see volume) but its sign is right, and it is fast
        properties = GProp_GProps()
        BRepGProp.VolumeProperties_s(shape, properties)
        size = diagonal(shape)
        if properties.Mass() <= 1e-9 * size**3:
            found.append(f"the solid is degenerate (volume {properties.Mass():.3g})")
    return found


def diagonal(shape: TopoDS_Shape) -> float:
    """The length of the diagonal of the shape's bounding box (0 for an empty shape)."""
    box = Bnd_Box()
    BRepBndLib.Add_s(shape, box)
    return 0.0 if box.IsVoid() else box.CornerMin().Distance(box.CornerMax())


def untriangulated_faces(shape: TopoDS_Shape, size: float) -> int:
    """How many faces OpenCascade's mesher leaves without triangles at a coarse deflection.

    BRepCheck passes some faces that no mesher can fill, e.g. a lens-shaped sliver where two fitted
    loops of one sketch cross, whose wire runs back over itself; a STEP with such a face opens, but
    its STL has a hole and some CAD programs reject the face, so it counts as a defect.
    """
    return len(untriangulated_face_points(shape, size))


def untriangulated_face_points(shape: TopoDS_Shape, size: float) -> list[list[tuple[float, float, float]]]:
    """For each face that OpenCascade's mesher leaves without triangles (see `untriangulated_faces`),
    points of it: its vertices, and a point inside it where the face classifier finds one (a face the
    mesher cannot fill may be one it cannot classify either). Where the face lies, to tell which of
    the shapes combined into it brought the face."""
    BRepMesh_IncrementalMesh(shape, max(size * 1e-3, 1e-9), False, 0.2, True)
    faces = []
    explorer = TopExp_Explorer(shape, TopAbs_FACE)
    while explorer.More():
        face = TopoDS.Face(explorer.Current())
        if BRep_Tool.Triangulation_s(face, TopLoc_Location()) is None:
            found = IndexedMap_TopoDS_Shape_TopTools_ShapeMapHasher()
            TopExp.MapShapes_s(face, TopAbs_VERTEX, found)
            points = [BRep_Tool.Pnt_s(TopoDS.Vertex(found.FindKey(k))) for k in range(1, found.Extent() + 1)]
            corners = [(point.X(), point.Y(), point.Z()) for point in points]
            inside = _point_inside_face(face)
            faces.append(corners + ([inside] if inside is not None else []))
        explorer.Next()
    BRepTools.Clean_s(shape)  # so the export meshes afresh at its own tolerance
    return faces


def _point_inside_face(face: TopoDS_Face, steps: int = 16) -> tuple[float, float, float] | None:
    """A point inside a face: the middle of its parameter range or the first point of a grid over it
    that the face classifier puts inside (an annulus's or a sliver's centre of mass lies off it);
    None where it puts none there."""
    surface = BRepAdaptor_Surface(face)
    u_low, u_high, v_low, v_high = BRepTools.UVBounds_s(face)
    tolerance = BRep_Tool.Tolerance_s(face)
    middle = ((u_low + u_high) / 2, (v_low + v_high) / 2)
    grid = [(u_low + (u_high - u_low) * (i + 0.5) / steps, v_low + (v_high - v_low) * (j + 0.5) / steps)
            for i in range(steps) for j in range(steps)]
    for u, v in [middle, *grid]:
        if BRepClass_FaceClassifier(face, gp_Pnt2d(u, v), tolerance).State() == TopAbs_State.TopAbs_IN:
            point = surface.Value(u, v)
            return (point.X(), point.Y(), point.Z())
    return None


class BoundaryFaces:
    """The faces of a shape, each with its bounding box grown by `tolerance`, to ask of many points
    whether they lie on the shape's boundary: a point outside a face's box is farther than `tolerance`
    from that face, so only the faces whose boxes hold it are measured."""

    def __init__(self, shape: TopoDS_Shape, tolerance: float) -> None:
        self.tolerance = tolerance
        self.faces: list[tuple[TopoDS_Shape, Bnd_Box]] = []
        explorer = TopExp_Explorer(shape, TopAbs_FACE)
        while explorer.More():
            box = Bnd_Box()
            BRepBndLib.Add_s(explorer.Current(), box, False)  # the geometry's: a triangulation's may fall short
            box.Enlarge(tolerance)
            self.faces.append((explorer.Current(), box))
            explorer.Next()

    def holds(self, point: Sequence[float]) -> bool:
        """Whether the point lies within the tolerance of one of the faces (inside a solid too: of its
        boundary, not of the solid)."""
        place = gp_Pnt(*(float(v) for v in point))
        vertex = None
        for face, box in self.faces:
            if box.IsOut(place):
                continue
            if vertex is None:
                vertex = BRepBuilderAPI_MakeVertex(place).Vertex()
            measure = BRepExtrema_DistShapeShape(vertex, face)
            if measure.IsDone() and measure.Value() <= self.tolerance:
                return True
        return False


def _defects(analyzer: BRepCheck_Analyzer, shape: TopoDS_Shape) -> list[str]:
    """Which kinds of sub-shape BRepCheck rejects, e.g. ["face", "wire"]."""
    from OCP.TopAbs import TopAbs_FACE, TopAbs_SHELL, TopAbs_VERTEX, TopAbs_WIRE

    kinds = {
        "vertex": TopAbs_VERTEX,
        "edge": TopAbs_EDGE,
        "wire": TopAbs_WIRE,
        "face": TopAbs_FACE,
        "shell": TopAbs_SHELL,
        "solid": TopAbs_SOLID,
    }
    defects = []
    for name, kind in kinds.items():
        explorer = TopExp_Explorer(shape, kind)
        invalid = 0
        while explorer.More():
            invalid += not analyzer.IsValid(explorer.Current())
            explorer.Next()
        if invalid:
            defects.append(f"{invalid} invalid {name}{'s' if invalid > 1 else ''}")
    return defects or ["an invalid shape"]


def fix(shape: TopoDS_Shape) -> TopoDS_Shape:
    """One pass of ShapeFix over the shape."""
    fixer = ShapeFix_Shape(shape)
    fixer.Perform()
    return fixer.Shape()


def checked(shape: TopoDS_Shape) -> tuple[TopoDS_Shape, list[str]]:
    """The shape if valid, else its ShapeFix repair if that is valid; and the problems left (empty if none)."""
    found = problems(shape)
    if not found:
        return shape, []
    repaired = fix(shape)
    if not problems(repaired):
        return repaired, []
    return shape, found


def unified(shape: TopoDS_Shape) -> TopoDS_Shape:
    """The shape with the faces and edges that lie on one surface or curve merged, as build123d
    leaves the result of every boolean (the shape itself if OpenCascade fails at it)."""
    upgrader = ShapeUpgrade_UnifySameDomain(shape, True, True, True)
    upgrader.AllowInternalEdges(False)
    try:
        upgrader.Build()
    except Exception:  # OCP raises OpenCascade's own exception types
        return shape
    return upgrader.Shape()


def volume(shape: TopoDS_Shape, relative_deflection: float = 1e-4) -> float:
    """Volume from a fine triangulation of the shape.

    OpenCascade's exact integration (BRepGProp without triangulation) comes out percent-level wrong
    on extruded B-spline faces, while a triangulation this fine is good to a few 1e-4.
    """
    size = diagonal(shape)
    if size == 0.0:
        return 0.0
    BRepMesh_IncrementalMesh(shape, max(size * relative_deflection, 1e-9), False, 0.05, True)
    properties = GProp_GProps()
    BRepGProp.VolumeProperties_s(shape, properties, False, False, True)
    return float(properties.Mass())


def fuse_glued(first: TopoDS_Shape, second: TopoDS_Shape) -> TopoDS_Shape:
    """Boolean union with OpenCascade's "glue" option, meant for shapes that touch on coincident
    faces; raises BrepError when OpenCascade reports a failure."""
    operation = BRepAlgoAPI_Fuse()
    arguments, tools = List_TopoDS_Shape(), List_TopoDS_Shape()
    arguments.Append(first)
    tools.Append(second)
    operation.SetArguments(arguments)
    operation.SetTools(tools)
    operation.SetGlue(BOPAlgo_GlueEnum.BOPAlgo_GlueShift)
    operation.Build()
    if not operation.IsDone():
        raise BrepError("the glued boolean union failed")
    return operation.Shape()


# How far a union's volume may stray outside [larger operand, sum of both] before it counts as wrong;
# the exact integration behind signed_volume is percent-level off on extruded B-spline faces.
UNION_VOLUME_SLACK = 0.05


def fused_checked(first: TopoDS_Shape, second: TopoDS_Shape) -> TopoDS_Shape:
    """The union of two valid solids, checked; raises BrepError with the reason when none is valid.
    (See `_fused_checked`.)"""
    return _fused_checked(first, second, (signed_volume(first), signed_volume(second)))[0]


def _fused_checked(
    first: TopoDS_Shape, second: TopoDS_Shape, volumes: tuple[float, float]
) -> tuple[TopoDS_Shape, float]:
    """The union of two valid solids of signed `volumes`, checked, and its volume; raises BrepError
    with the reason when none is valid.

    Extrusions that share a face or an edge (a wall standing on a plate) can make OpenCascade's
    fuse return a solid that is inside out in part (a negative volume from operands of positive
    volume). The fuse is then retried with the glue option, which treats such
    coincident faces. Either result counts only if it is valid and its volume lies between the
    larger operand's and the sum of both; the glued one must also classify sample points as its
    operands do, since gluing shapes that cross can go wrong quietly.
    """
    slack = UNION_VOLUME_SLACK * sum(volumes)
    reasons = []
    for name, operation in (("union", fuse), ("glued union", fuse_glued)):
        try:
            fused, found = checked(operation(first, second))
        except BrepError as error:
            reasons.append(str(error))
            continue
        if found:
            reasons.append(f"the {name} with it is invalid: " + "; ".join(found))
            continue
        united = signed_volume(fused)
        if not max(volumes) - slack <= united <= sum(volumes) + slack:
            reasons.append(
                f"the {name} has volume {united:.4g}, outside {volumes[0]:.4g} and {volumes[1]:.4g} combined"
            )
            continue
        if operation is fuse_glued:
            # Glued, shapes that cross can come back wrong but valid (a union whose STEP reads back with
            # a volume of the other sign), so the points of the result must be those of the operands.
            disagree, occupied = disagreement(fused, [first, second], *bounds(fused))
            if disagree > max(3, DISAGREEMENT * occupied):
                reasons.append(f"the {name} disagrees with its operands at {disagree} of {occupied} sample points")
                continue
        return fused, united
    raise BrepError("; ".join(reasons))


def union(shapes: Sequence[TopoDS_Shape | None]) -> tuple[TopoDS_Shape | None, dict[int, str]]:
    """Fuse shapes one at a time, leaving out what cannot be fused into a valid solid.

    When a shape does not fuse with the union so far, the smaller of the two (by volume) is left out,
    so that a sliver fused early cannot push the body of the part out of the model.
    Returns the union (None if nothing is left) and, per position left out, the reason.
    """
    result: TopoDS_Shape | None = None
    result_volume = 0.0  # the union so far's, kept rather than integrated again at every step
    included: list[int] = []
    failures: dict[int, str] = {}
    for position, shape in enumerate(shapes):
        if shape is None:
            continue
        volume = signed_volume(shape)
        if result is None:
            result, result_volume, included = shape, volume, [position]
            continue
        try:
            result, result_volume = _fused_checked(result, shape, (result_volume, volume))
            included.append(position)
        except BrepError as error:
            if volume <= result_volume:
                failures[position] = str(error)
                continue
            for earlier in included:
                failures[earlier] = f"left out for the larger shape at position {position}, as {error}"
            result, result_volume, included = shape, volume, [position]
    return result, failures


def edges(shape: TopoDS_Shape) -> list[TopoDS_Edge]:
    """The shape's distinct edges (each once, though two faces share it), in OpenCascade's order."""
    found = IndexedMap_TopoDS_Shape_TopTools_ShapeMapHasher()
    TopExp.MapShapes_s(shape, TopAbs_EDGE, found)
    return [TopoDS.Edge(found.FindKey(position)) for position in range(1, found.Extent() + 1)]


def edge_points(edge: TopoDS_Edge, spacing: float) -> list[tuple[float, float, float]]:
    """Points along an edge, its ends included, at most about `spacing` apart."""
    curve = BRepAdaptor_Curve(edge)
    first, last = curve.FirstParameter(), curve.LastParameter()
    length = GCPnts_AbscissaPoint.Length_s(curve)
    count = max(2, int(length / max(spacing, 1e-12)) + 2)
    points = []
    for step in range(count):
        point = curve.Value(first + (last - first) * step / (count - 1))
        points.append((point.X(), point.Y(), point.Z()))
    return points


def nearest_edge(shape: TopoDS_Shape, point: Sequence[float]) -> tuple[TopoDS_Edge | None, float]:
    """The shape's edge nearest to a point, and its distance (None and inf for a shape without edges).
    A point at a vertex is as near to every edge that ends there: name an edge by a point inside it
    (its middle), never by an end."""
    vertex = BRepBuilderAPI_MakeVertex(gp_Pnt(*(float(v) for v in point))).Vertex()
    best: tuple[TopoDS_Edge | None, float] = (None, float("inf"))
    for edge in edges(shape):
        measure = BRepExtrema_DistShapeShape(vertex, edge)
        if measure.IsDone() and measure.Value() < best[1]:
            best = (edge, measure.Value())
    return best


def edge_blended(
    shape: TopoDS_Shape, operation: str, size: float, points: Sequence[Sequence[float]], tolerance: float
) -> TopoDS_Shape:
    """The shape with the edge through each point filleted (`operation` "fillet", radius `size`) or
    chamfered ("chamfer", `size` on both faces), as build123d's fillet() and chamfer() make them.
    An edge is the one nearest its point, which must lie within `tolerance` of it; raises BrepError
    when a point is on no edge or OpenCascade cannot make the blend."""
    if operation not in ("fillet", "chamfer"):
        raise BrepError(f"unknown edge blend {operation!r}")
    maker = BRepFilletAPI_MakeFillet(shape) if operation == "fillet" else BRepFilletAPI_MakeChamfer(shape)
    for point in points:
        edge, distance = nearest_edge(shape, point)
        if edge is None or distance > tolerance:
            raise BrepError(f"no edge of the solid through {list(point)} (nearest {distance:.3g} away)")
        maker.Add(float(size), edge)
    try:
        maker.Build()
    except Exception as error:  # OpenCascade's own exception types
        raise BrepError(f"OpenCascade could not make the {operation} ({type(error).__name__})") from error
    if not maker.IsDone():
        raise BrepError(f"OpenCascade could not make the {operation} of {size:.6g}")
    return maker.Shape()
