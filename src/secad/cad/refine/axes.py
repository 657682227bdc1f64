"""True axes: the input's dominant planar directions, extrusion frames on them, and snapping to them."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from secad.cad.refine.config import RefineConfig
from secad.cad.refine.surface import PlanarDirection, RulingDirection, Surface, canonical

WORLD_AXES = np.eye(3)


@dataclass
class Axis:
    """A candidate extrusion direction with its sketch frame (rows: sketch x, sketch y, normal)."""

    frame: np.ndarray
    explained: float  # share of the surface that is cap or wall to it
    cap_area: float  # share of the surface in planes perpendicular to it

    @property
    def normal(self) -> np.ndarray:
        return self.frame[2]


def snap_to_world(direction: np.ndarray, degrees: float) -> np.ndarray:
    """The world axis (with the direction's sign) within `degrees` of the direction, else the direction."""
    direction = np.asarray(direction, dtype=np.float64)
    direction = direction / np.linalg.norm(direction)
    nearest = int(np.argmax(np.abs(direction)))
    if abs(direction[nearest]) >= np.cos(np.radians(degrees)):
        exact = np.zeros(3)
        exact[nearest] = np.sign(direction[nearest])
        return exact
    return direction


def angle_between_lines(a: np.ndarray, b: np.ndarray) -> float:
    """Angle in degrees between two lines (sign-free), in [0, 90]."""
    cosine = abs(float(np.dot(a, b) / (np.linalg.norm(a) * np.linalg.norm(b))))
    return float(np.degrees(np.arccos(min(1.0, cosine))))


def dominant_directions(surface: Surface, config: RefineConfig) -> list[PlanarDirection]:
    """The planar directions holding at least `direction_min_area` of the surface, snapped to the
    world axes where they are within float noise of one, largest first."""
    found = []
    for planar in surface.planar_directions(
        config.direction_cluster_degrees, config.bent_edge_degrees, config.corner_degrees, config.arc_chord_ratio
    ):
        if planar.area < config.direction_min_area:
            break
        found.append(
            PlanarDirection(canonical(snap_to_world(planar.direction, config.world_axis_degrees)), planar.area)
        )
    return found


def frame_for(normal: np.ndarray, directions: list[np.ndarray], config: RefineConfig) -> np.ndarray:
    """A proper rotation whose third row is `normal` and whose first row (the sketch x axis) is the
    first of `directions` lying in the plane (else the world axis closest to it), projected into it."""
    normal = np.asarray(normal, dtype=np.float64)
    normal = normal / np.linalg.norm(normal)
    in_plane = None
    for direction in directions:
        if angle_between_lines(direction, normal) >= 90.0 - config.direction_cluster_degrees:
            in_plane = np.asarray(direction, dtype=np.float64)
            break
    if in_plane is None:
        in_plane = WORLD_AXES[int(np.argmin(np.abs(normal)))]
    x_axis = in_plane - np.dot(in_plane, normal) * normal
    x_axis = snap_to_world(x_axis / np.linalg.norm(x_axis), config.world_axis_degrees)
    if abs(np.dot(x_axis, normal)) > 1e-12:  # a snapped x axis must stay exactly in the plane
        x_axis = in_plane - np.dot(in_plane, normal) * normal
        x_axis = x_axis / np.linalg.norm(x_axis)
    y_axis = np.cross(normal, x_axis)
    y_axis = y_axis / np.linalg.norm(y_axis)
    frame = np.array([x_axis, y_axis, normal])
    frame[np.abs(frame) < 1e-15] = 0.0
    return frame


def ruling_axes(surface: Surface, config: RefineConfig) -> list[RulingDirection]:
    """The directions along which the input's curved faces run straight (cylinder axes, arc bands,
    fillets) with at least `ruling_min_turning`, or whose cylindrical regions hold at least
    `direction_min_area` of the surface, snapped to the world axes within float noise."""
    rulings = surface.ruling_directions(
        config.direction_cluster_degrees, config.corner_degrees, config.ruling_directions, config.bent_edge_degrees,
        config.arc_chord_ratio,
    )
    return [
        RulingDirection(
            canonical(snap_to_world(ruling.direction, config.world_axis_degrees)), ruling.turning, ruling.area
        )
        for ruling in rulings
        if ruling.turning >= config.ruling_min_turning or ruling.area >= config.direction_min_area
    ]


def candidate_axes(surface: Surface, config: RefineConfig) -> list[Axis]:
    """Extrusion axes worth a decomposition: the dominant planar directions and the rulings of curved
    faces that are not near one, ranked by how much of the surface they explain. (The network's own
    axes are not among them: a network cylinder is snapped to one of these, or offered as it is.)"""
    directions = dominant_directions(surface, config)
    vectors = [d.direction for d in directions]
    pool = list(vectors)
    # A ruling is the exact axis of its curved faces, while the planar directions near it may be the
    # facets of those faces: it joins unless it is one of the directions already there, and takes the
    # place of one that its cylindrical faces outweigh and that strays from it by more than float
    # noise (a cap plane of a cylinder is square to its axis: its normal stays, as exact as the axis).
    areas = [d.area for d in directions]
    cone, noise = config.direction_cluster_degrees, config.world_axis_degrees
    for ruling in ruling_axes(surface, config):
        angles = [angle_between_lines(ruling.direction, vector) for vector in pool]
        near = [i for i, angle in enumerate(angles) if angle <= cone]
        if not near:
            pool.append(ruling.direction)
            areas.append(ruling.area)
        elif areas[near[0]] < ruling.area and angles[near[0]] > noise:
            pool[near[0]], areas[near[0]] = ruling.direction, ruling.area
    if not pool:
        pool = [WORLD_AXES[i] for i in range(3)]
    axes = []
    for normal in pool:
        explained = surface.explained_area(normal, config.face_axis_degrees)
        caps = sum(level.area for level in surface.cap_levels(normal, config.face_axis_degrees, config.level_tolerance))
        axes.append(Axis(frame_for(normal, vectors, config), explained, caps))
    # The best explaining axis first; then those that explain nearly as much (another way to draw the
    # part) or explain faces that the ones before do not (a feature along another axis). A facet of a
    # tessellated curved wall has a planar normal too, but explains little of the rest. An axis
    # closer to one kept than the cone its caps are counted within has the same caps: the normals
    # cannot tell the two apart.
    axes.sort(key=lambda a: -a.explained)
    apart = surface.cap_degrees(config.face_axis_degrees)
    kept: list[Axis] = []
    for axis in axes:
        if len(kept) == config.max_axes:
            break
        if any(angle_between_lines(axis.normal, k.normal) < apart for k in kept):
            continue
        if not kept or axis.explained >= config.axis_explained_share * kept[0].explained:
            kept.append(axis)
            continue
        others = [k.normal for k in kept]
        if surface.explained_area(axis.normal, config.face_axis_degrees, others) >= config.axis_min_new_area:
            kept.append(axis)
    return kept


def snap_axis(normal: np.ndarray, axes: list[Axis], config: RefineConfig) -> tuple[Axis | None, float]:
    """The candidate axis nearest to a normal if within `axis_snap_degrees`, and the angle to it."""
    best, best_angle = None, 180.0
    for axis in axes:
        angle = angle_between_lines(normal, axis.normal)
        if angle < best_angle:
            best, best_angle = axis, angle
    if best is None or best_angle > config.axis_snap_degrees:
        return None, best_angle
    return best, best_angle


def matrix_to_quaternion(rotation: np.ndarray) -> np.ndarray:
    """The (w, x, y, z) unit quaternion q with secad.shape_field.quaternion_to_matrix(q) == rotation."""
    m = np.asarray(rotation, dtype=np.float64)
    trace = np.trace(m)
    if trace > 0:
        s = 2.0 * np.sqrt(trace + 1.0)
        q = np.array([0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s])
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = np.array([(m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s])
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = np.array([(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s])
    else:
        s = 2.0 * np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = np.array([(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s])
    q = q / np.linalg.norm(q)
    return q if q[0] >= 0 else -q
