"""Degrees of freedom of a FreeCAD sketch by the rank of its constraints, for the FreeCAD macro.

secad.cad.freecad writes this module's code into model.FCMacro in place of the macro's import of it
(the macro runs inside FreeCAD, where secad cannot be imported). It reads a Sketcher sketch (its
Geometry, getPoint and Constraints) and nothing else of FreeCAD, so it runs outside FreeCAD too, on
any object with those.
"""

import math

import numpy


def geometry_parameters(sketch):
    """Per geometry, its parameters: a line's ends (x1, y1, x2, y2), a circle's (cx, cy, r), an arc's
    (cx, cy, r, start angle, end angle); None when the sketch holds anything else."""
    parameters = []
    for index, geometry in enumerate(sketch.Geometry):
        kind = geometry.TypeId
        if kind == "Part::GeomLineSegment":
            a, b = sketch.getPoint(index, 1), sketch.getPoint(index, 2)
            parameters.append([a.x, a.y, b.x, b.y])
        elif kind in ("Part::GeomCircle", "Part::GeomArcOfCircle"):
            centre = geometry.Center
            values = [centre.x, centre.y, geometry.Radius]
            if kind == "Part::GeomArcOfCircle":
                for vertex in (1, 2):
                    point = sketch.getPoint(index, vertex) - centre
                    values.append(math.atan2(point.y, point.x))
            parameters.append(values)
        else:
            return None
    return parameters


def point_of(values, vertex):
    """A vertex (1 start, 2 end, 3 centre) of a geometry from its parameters."""
    if len(values) == 4:
        return (values[0], values[1]) if vertex == 1 else (values[2], values[3])
    if vertex == 3:
        return values[0], values[1]
    angle = values[3] if vertex == 1 else values[4]
    return values[0] + values[2] * math.cos(angle), values[1] + values[2] * math.sin(angle)


def direction_at(values, vertex):
    """The unit direction of a geometry at one of its ends (a line's own direction)."""
    if len(values) == 4:
        dx, dy = values[2] - values[0], values[3] - values[1]
    else:
        angle = values[3] if vertex == 1 else values[4]
        dx, dy = -math.sin(angle), math.cos(angle)
    length = math.hypot(dx, dy) or 1.0
    return dx / length, dy / length


def constraint_residuals(constraint, geometry):
    """The equations (values that are zero when it holds) of one constraint, or None for a kind or
    reference (an axis, an external geometry) that is not modelled here."""
    kind, first, second = constraint.Type, constraint.First, constraint.Second
    undefined = -2000
    if first < 0 or (second != undefined and second < 0) or constraint.Third != undefined:
        return None
    one = geometry[first]
    two = geometry[second] if second != undefined else None
    if kind == "Coincident":
        (ax, ay), (bx, by) = point_of(one, constraint.FirstPos), point_of(two, constraint.SecondPos)
        return [ax - bx, ay - by]
    if kind == "Tangent" and constraint.FirstPos and constraint.SecondPos:
        (ax, ay), (bx, by) = point_of(one, constraint.FirstPos), point_of(two, constraint.SecondPos)
        (ux, uy), (vx, vy) = direction_at(one, constraint.FirstPos), direction_at(two, constraint.SecondPos)
        return [ax - bx, ay - by, ux * vy - uy * vx]
    if kind == "Tangent" and two is not None:
        if len(one) == 4 and len(two) == 4:
            return None
        if len(one) == 4 or len(two) == 4:
            line, circle = (one, two) if len(one) == 4 else (two, one)
            (ux, uy) = direction_at(line, 1)
            return [abs((circle[0] - line[0]) * uy - (circle[1] - line[1]) * ux) - circle[2]]
        gap = math.hypot(one[0] - two[0], one[1] - two[1])
        return [min(gap - (one[2] + two[2]), gap - abs(one[2] - two[2]), key=abs)]
    if kind in ("Horizontal", "Vertical") and two is None and len(one) == 4:
        return [one[3] - one[1]] if kind == "Horizontal" else [one[2] - one[0]]
    if kind in ("Parallel", "Perpendicular") and len(one) == 4 and len(two) == 4:
        (ux, uy), (vx, vy) = direction_at(one, 1), direction_at(two, 1)
        return [ux * vy - uy * vx] if kind == "Parallel" else [ux * vx + uy * vy]
    if kind == "Equal":
        if len(one) == 4 and len(two) == 4:
            return [math.hypot(one[2] - one[0], one[3] - one[1]) - math.hypot(two[2] - two[0], two[3] - two[1])]
        if len(one) != 4 and len(two) != 4:
            return [one[2] - two[2]]
        return None
    if kind in ("DistanceX", "DistanceY"):
        axis = 0 if kind == "DistanceX" else 1
        if two is None and constraint.FirstPos:
            return [point_of(one, constraint.FirstPos)[axis] - constraint.Value]
        if two is not None:
            start, end = point_of(one, constraint.FirstPos), point_of(two, constraint.SecondPos)
            return [end[axis] - start[axis] - constraint.Value]
        return None
    if kind == "Distance" and two is None and not constraint.FirstPos and len(one) == 4:
        return [math.hypot(one[2] - one[0], one[3] - one[1]) - constraint.Value]
    if kind in ("Radius", "Diameter") and two is None and len(one) != 4:
        return [one[2] * (2 if kind == "Diameter" else 1) - constraint.Value]
    return None


def rank_degrees_of_freedom(sketch):
    """The degrees of freedom the sketch has left: its geometry's parameters less the rank of its
    constraints' Jacobian at the solved geometry (central differences); None when a geometry or
    constraint is of a kind not modelled here."""
    geometry = geometry_parameters(sketch)
    if geometry is None:
        return None
    constraints = list(sketch.Constraints)
    if any(constraint_residuals(c, geometry) is None for c in constraints):
        return None
    flat = [(g, k) for g, values in enumerate(geometry) for k in range(len(values))]
    if not constraints:
        return len(flat)
    scale = max((abs(v) for values in geometry for v in values), default=1.0) or 1.0
    columns = []
    for g, k in flat:
        step = 1e-6 * (1.0 if len(geometry[g]) == 5 and k >= 3 else scale)
        moved = [list(values) for values in geometry]
        moved[g][k] += step
        plus = [r for c in constraints for r in constraint_residuals(c, moved)]
        moved[g][k] -= 2 * step
        minus = [r for c in constraints for r in constraint_residuals(c, moved)]
        columns.append([(p - m) / (2 * step) for p, m in zip(plus, minus, strict=True)])
    jacobian = numpy.array(columns).T
    norms = numpy.linalg.norm(jacobian, axis=1)
    jacobian = jacobian[norms > 1e-9] / norms[norms > 1e-9, None]
    if not len(jacobian):
        return len(flat)
    singular = numpy.linalg.svd(jacobian, compute_uv=False)
    return len(flat) - int((singular > 1e-6 * singular[0]).sum())
