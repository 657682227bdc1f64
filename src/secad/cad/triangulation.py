"""A solid's triangulation as arrays, and which points it winds around.

OpenCascade's point classifier intersects rays with the solid's faces, which on a trimmed B-spline
face costs tens of milliseconds a point; the generalized winding number of the solid's triangles
(libigl's exact sum) costs the same on any surface and stays defined where the triangulation has a
gap.
"""

from __future__ import annotations

import numpy as np
from OCP.Bnd import Bnd_Box
from OCP.BRep import BRep_Tool
from OCP.BRepBndLib import BRepBndLib
from OCP.BRepMesh import BRepMesh_IncrementalMesh
from OCP.BRepTools import BRepTools
from OCP.TopAbs import TopAbs_FACE, TopAbs_REVERSED
from OCP.TopExp import TopExp_Explorer
from OCP.TopLoc import TopLoc_Location
from OCP.TopoDS import TopoDS, TopoDS_Shape


def triangles(shape: TopoDS_Shape, deflection: float) -> tuple[np.ndarray, np.ndarray]:
    """The shape's triangulation at the chordal `deflection`: (V, 3) vertices and (T, 3) triangles
    wound outward. A face the mesher leaves empty is left out. The triangulation is removed from the
    shape again, so that a later meshing at another tolerance (the meshability check, the STL) starts
    afresh rather than from this one."""
    BRepMesh_IncrementalMesh(shape, deflection, False, 0.2, True)
    vertices: list[tuple[float, float, float]] = []
    corners: list[tuple[int, int, int]] = []
    explorer = TopExp_Explorer(shape, TopAbs_FACE)
    while explorer.More():
        face = TopoDS.Face(explorer.Current())
        location = TopLoc_Location()
        mesh = BRep_Tool.Triangulation_s(face, location)
        if mesh is not None:
            transform, offset = location.Transformation(), len(vertices) - 1  # nodes count from 1
            for node in range(1, mesh.NbNodes() + 1):
                point = mesh.Node(node).Transformed(transform)
                vertices.append((point.X(), point.Y(), point.Z()))
            # a reversed face's triangles are wound against its surface's normal
            reversed_face = face.Orientation() == TopAbs_REVERSED
            for index in range(1, mesh.NbTriangles() + 1):
                a, b, c = (offset + node for node in mesh.Triangle(index).Get())
                corners.append((a, c, b) if reversed_face else (a, b, c))
        explorer.Next()
    BRepTools.Clean_s(shape)
    return np.asarray(vertices, dtype=np.float64).reshape(-1, 3), np.asarray(corners, dtype=np.int64).reshape(-1, 3)


def wound(shape: TopoDS_Shape, points: np.ndarray, relative_deflection: float = 1e-3) -> np.ndarray:
    """Which of the (M, 3) points the shape's triangulation (at `relative_deflection` of its bounding
    box's diagonal) winds around: winding number at least one half. A point within the deflection of
    a face can fall either way."""
    import igl

    box = Bnd_Box()
    BRepBndLib.Add_s(shape, box)
    if box.IsVoid():
        return np.zeros(len(points), dtype=bool)
    size = box.CornerMin().Distance(box.CornerMax())
    vertices, corners = triangles(shape, max(size * relative_deflection, 1e-9))
    if not len(corners):
        return np.zeros(len(points), dtype=bool)
    queries = np.ascontiguousarray(points, dtype=np.float64)
    return np.asarray(igl.winding_number(vertices, corners, queries)) >= 0.5
