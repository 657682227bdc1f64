"""The sketch relations of fitted loops: horizontal, vertical, parallel and perpendicular lines (their
vertices snapped so that the relations hold exactly), equal lengths, tangent joints, and equal radius
and concentric circles and arcs. Curves are program.json records."""

from __future__ import annotations

import numpy as np

from secad.cad.curves import Curve, arc_angles
from secad.cad.refine.config import RefineConfig


def line_direction(curve: Curve) -> np.ndarray:
    vector = np.subtract(curve["end"], curve["start"])
    return vector / max(np.linalg.norm(vector), 1e-300)


def line_angle_degrees(a: np.ndarray, b: np.ndarray) -> float:
    """Angle between two lines (sign-free), in [0, 90]."""
    return float(np.degrees(np.arccos(min(1.0, abs(float(np.dot(a, b)))))))


def snap_lines(
    vertices: np.ndarray, lines: list[int], config: RefineConfig
) -> tuple[np.ndarray, list[tuple[str, list[int]]]]:
    """A loop's vertices (K, 2; edge i runs from vertex i to vertex i + 1) with the edges that are
    lines (`lines`) snapped horizontal, vertical, parallel and perpendicular, and the relations so
    made."""
    count = len(vertices)
    directions = {i: vertices[(i + 1) % count] - vertices[i] for i in lines}
    lengths = {i: float(np.linalg.norm(d)) for i, d in directions.items()}
    directions = {i: d / max(lengths[i], 1e-300) for i, d in directions.items()}
    relations: list[tuple[str, list[int]]] = []
    target: dict[int, np.ndarray] = {}
    for i in lines:
        d = directions[i]
        if line_angle_degrees(d, np.array([1.0, 0.0])) <= config.snap_degrees:
            target[i] = np.array([np.sign(d[0]) or 1.0, 0.0])
            relations.append(("horizontal", [i]))
        elif line_angle_degrees(d, np.array([0.0, 1.0])) <= config.snap_degrees:
            target[i] = np.array([0.0, np.sign(d[1]) or 1.0])
            relations.append(("vertical", [i]))
    # the other lines: parallel to or perpendicular to the longest line of their direction class
    free = sorted((i for i in lines if i not in target), key=lambda i: -lengths[i])
    references: list[int] = []
    for i in free:
        d = directions[i]
        for reference in references:
            r = target[reference]
            if line_angle_degrees(d, r) <= config.snap_degrees:
                target[i] = r * np.sign(np.dot(d, r))
                relations.append(("parallel", [reference, i]))
                break
            normal = np.array([-r[1], r[0]])
            if line_angle_degrees(d, normal) <= config.snap_degrees:
                target[i] = normal * np.sign(np.dot(d, normal))
                relations.append(("perpendicular", [reference, i]))
                break
        else:
            target[i] = d
            references.append(i)
    # each line keeps its direction and passes through its vertices' mean; line-line vertices are
    # where neighbouring lines meet, others move onto the line
    offsets = {}
    for i in lines:
        normal = np.array([-target[i][1], target[i][0]])
        offsets[i] = 0.5 * (vertices[i] + vertices[(i + 1) % count]) @ normal
    snapped = vertices.copy()
    for k in range(count):
        before, after = (k - 1) % count, k
        line_before = before in target
        line_after = after in target
        if line_before and line_after:
            meet = _meet(target[before], offsets[before], target[after], offsets[after], config.meet_degrees)
            if meet is not None:
                snapped[k] = meet
                continue
        for i in (before, after):
            if i in target:
                normal = np.array([-target[i][1], target[i][0]])
                snapped[k] = snapped[k] + (offsets[i] - snapped[k] @ normal) * normal
                _exact_axis(snapped, k, target[i], offsets[i])
                break
    return snapped, relations


def _exact_axis(vertices: np.ndarray, k: int, direction: np.ndarray, offset: float) -> None:
    """Put a vertex exactly on a horizontal (y = offset) or vertical (x = -offset) line."""
    if direction[1] == 0.0:
        vertices[k, 1] = offset * (1.0 if direction[0] > 0 else -1.0)
    elif direction[0] == 0.0:
        vertices[k, 0] = -offset * (1.0 if direction[1] > 0 else -1.0)


def _meet(d1: np.ndarray, o1: float, d2: np.ndarray, o2: float, degrees: float) -> np.ndarray | None:
    """Where the lines {p : n_i . p = o_i} with n_i = perp(d_i) cross; None when they are within
    `degrees` of parallel."""
    n1 = np.array([-d1[1], d1[0]])
    n2 = np.array([-d2[1], d2[0]])
    det = n1[0] * n2[1] - n1[1] * n2[0]
    if abs(det) < np.sin(np.radians(degrees)):
        return None
    x = (o1 * n2[1] - n1[1] * o2) / det
    y = (n1[0] * o2 - o1 * n2[0]) / det
    point = np.array([x, y])
    # exact coordinates for axis-parallel lines
    for d, o in ((d1, o1), (d2, o2)):
        if d[1] == 0.0:
            point[1] = o * (1.0 if d[0] > 0 else -1.0)
        elif d[0] == 0.0:
            point[0] = -o * (1.0 if d[1] > 0 else -1.0)
    return point


def tangent_relations(curves: list[Curve], degrees: float) -> list[tuple[str, list[int]]]:
    """Tangent relations between consecutive curves of a loop, one of them an arc, whose directions
    where they meet differ by at most `degrees`."""
    found = []
    count = len(curves)
    for k in range(count):
        a, b = curves[k], curves[(k + 1) % count]
        if a["type"] == "line" and b["type"] == "line":
            continue
        ta, tb = end_tangent(a, end=True), end_tangent(b, end=False)
        if ta is not None and tb is not None and float(np.degrees(np.arccos(np.clip(ta @ tb, -1, 1)))) <= degrees:
            found.append(("tangent", [k, (k + 1) % count]))
    return found


def end_tangent(curve: Curve, end: bool) -> np.ndarray | None:
    """The unit direction of travel of a line or an arc at its end (`end`) or start; None for others."""
    if curve["type"] == "line":
        return line_direction(curve)
    if curve["type"] != "arc":
        return None
    _, _, angle_start, sweep = arc_angles(curve)
    angle = angle_start + (sweep if end else 0.0)
    return np.array([-np.sin(angle), np.cos(angle)]) * np.sign(sweep)


def equal_lengths(lengths: dict[int, float], config: RefineConfig) -> list[tuple[str, list[int]]]:
    """Equal-length relations between lines of a loop (index -> length) whose lengths agree."""
    tolerance = config.snap_distance
    found = []
    order = sorted(lengths, key=lambda i: lengths[i])
    for a, b in zip(order[:-1], order[1:], strict=True):
        if abs(lengths[a] - lengths[b]) <= tolerance * config.equal_length_share and (
            lengths[a] > config.equal_length_min * tolerance
        ):
            found.append(("equal_length", [a, b]))
    return found


def circle_relations(loops: list[dict], config: RefineConfig) -> list[dict]:
    """Equal radius and concentric among the circles and arcs of all loops; circles are snapped."""
    round_curves = []
    for position, loop in enumerate(loops):
        for index, curve in enumerate(loop["curves"]):
            if curve["type"] == "circle":
                round_curves.append((position, index, np.asarray(curve["center"]), float(curve["radius"])))
            elif curve["type"] == "arc":
                center, radius, _, _ = arc_angles(curve)
                round_curves.append((position, index, center, radius))
    relations: list[dict] = []
    tolerance = config.snap_distance
    for kind, key in (("equal_radius", 3), ("concentric", 2)):
        groups: list[list[int]] = []
        for i, entry in enumerate(round_curves):
            for group in groups:
                first = round_curves[group[0]]
                if np.linalg.norm(np.subtract(first[key], entry[key])) <= tolerance:
                    group.append(i)
                    break
            else:
                groups.append([i])
        for group in groups:
            if len(group) < 2:
                continue
            members = [[round_curves[i][0], round_curves[i][1]] for i in group]
            # arcs of one loop about one centre (a split arc) are concentric too
            relations.append({"type": kind, "curves": members})
            circles = [i for i in group if loops[round_curves[i][0]]["curves"][round_curves[i][1]]["type"] == "circle"]
            if len(circles) > 1:
                mean = np.mean([np.atleast_1d(round_curves[i][key]) for i in circles], axis=0)
                for i in circles:
                    curve = loops[round_curves[i][0]]["curves"][round_curves[i][1]]
                    if kind == "equal_radius":
                        curve["radius"] = float(mean[0])
                    else:
                        curve["center"] = mean.tolist()
    return relations
