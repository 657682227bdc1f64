"""The refinement's curve fitting: section rings in, the lines, arcs and circles they were made of out."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
from shapely.geometry import LinearRing, Point

from secad.cad.curves import arc_angles
from secad.cad.refine.config import RefineConfig
from secad.cad.refine.fitting import clean_ring, fit_ring


def _tessellated_arc(radius: float, start_degrees: float, sweep_degrees: float, sagitta: float) -> np.ndarray:
    """Vertices along an arc whose chords lie at most `sagitta` from it, as a mesher places them."""
    step = 2 * np.degrees(np.arccos(1 - sagitta / radius))
    count = int(np.ceil(sweep_degrees / step))
    angles = np.radians(start_degrees + np.linspace(0, sweep_degrees, count + 1))
    return radius * np.stack([np.cos(angles), np.sin(angles)], axis=1)


def test_a_long_arc_comes_back_as_one_arc() -> None:
    """A disc with a quarter cut out (an arc of 270 degrees and two radii), tessellated to 0.1 % of its
    size: one arc of the disc's radius and two lines, not the tessellation's chords. Judged by a
    polyline of 16 points, such an arc strays from its own vertices by the polyline's chords alone."""
    radius = 0.3
    arc = _tessellated_arc(radius, 45.0, 270.0, 1e-3 * 2 * radius)
    ring = np.vstack([[0.0, 0.0], arc])  # counter-clockwise: the centre, then along the arc
    loop = fit_ring(ring, RefineConfig())
    kinds = sorted(curve["type"] for curve in loop.curves)
    assert kinds == ["arc", "line", "line"]
    (fitted,) = [curve for curve in loop.curves if curve["type"] == "arc"]
    center, fitted_radius, _, sweep = arc_angles(fitted)
    assert np.allclose(center, 0.0, atol=1e-3) and abs(fitted_radius - radius) < 1e-3
    assert abs(abs(np.degrees(sweep)) - 270.0) < 0.5


def test_a_tessellated_circle_is_a_circle_and_a_rectangle_four_lines() -> None:
    circle = _tessellated_arc(0.25, 0.0, 360.0, 5e-4)[:-1]
    (curve,) = fit_ring(circle, RefineConfig()).curves
    assert curve["type"] == "circle" and abs(curve["radius"] - 0.25) < 1e-3
    rectangle = np.array([[-0.4, -0.1], [0.4, -0.1], [0.4, 0.1], [-0.4, 0.1]])
    curves = fit_ring(rectangle, RefineConfig()).curves
    assert [curve["type"] for curve in curves] == ["line"] * 4
    assert sorted(map(tuple, (curve["start"] for curve in curves))) == sorted(map(tuple, rectangle.tolist()))


def test_cleaning_a_fine_circle_leaves_it_within_the_tolerance() -> None:
    """A circle of 90 vertices on a scan's coarse tolerances (resolution 0.01): the cleaned ring keeps
    every vertex it drops within the tolerance of the edge that replaces it, so it is still a
    circle's polygon and is fitted as one circle. Dropped one at a time against its two neighbours
    alone, such a ring loses vertex after vertex, down to a square at radius 0.1."""
    config = RefineConfig().for_resolution(0.01)
    for radius in (0.05, 0.1, 0.29, 0.34):
        angles = np.linspace(0.0, 2 * np.pi, 90, endpoint=False)
        ring = radius * np.stack([np.cos(angles), np.sin(angles)], axis=1)
        cleaned = clean_ring(ring, config.min_edge)
        assert len(cleaned) < len(ring)
        edges = LinearRing(cleaned)
        assert max(edges.distance(Point(point)) for point in ring) <= config.min_edge
        (curve,) = fit_ring(ring, config).curves
        assert curve["type"] == "circle" and abs(curve["radius"] - radius) < config.section_fit_tolerance
    # a rectangle's vertices, each edge split in three, are its four corners
    corners = np.array([[-0.4, -0.1], [0.4, -0.1], [0.4, 0.1], [-0.4, 0.1]])
    following = np.roll(corners, -1, axis=0)
    split = np.vstack([corner + t * (after - corner) for corner, after in zip(corners, following, strict=True)
                       for t in (0.0, 1 / 3, 2 / 3)])
    cleaned = clean_ring(np.roll(split, 2, axis=0), 1e-6)
    assert sorted(map(tuple, cleaned.tolist())) == sorted(map(tuple, corners.tolist()))


def test_the_ring_cleaning_benchmark_runs() -> None:
    """benchmarks/clean_ring_speed.py, on small squares: each comes down to its four corners and the
    circle keeps more than four vertices."""
    script = Path(__file__).resolve().parents[1] / "benchmarks" / "clean_ring_speed.py"
    run = subprocess.run([sys.executable, str(script), "--sides", "10,40", "--repeats", "1"],
                         capture_output=True, text=True, check=True)
    lines = run.stdout.splitlines()
    assert [line.split(": ")[0] for line in lines[:2]] == ["square of 40 vertices", "square of 160 vertices"]
    assert all(line.endswith(", 4 left") for line in lines[:2])
    assert lines[2].startswith("circle of 90 vertices") and int(lines[2].split(", ")[-1].split()[0]) > 4


def test_a_ring_that_steps_back_by_a_hair_is_a_circle() -> None:
    """The envelope of a slab across a coarse cylinder whose triangles fan differently at each height
    joins its sections' outlines, vertex of one beside vertex of the other: every few vertices it
    steps back round the centre by a hair (here 3e-6 of the part, inside the circle by 5e-5). Still
    one circle; a step back as long as the fit tolerance is not."""
    radius, config = 0.15, RefineConfig()
    circle = _tessellated_arc(radius, 0.0, 360.0, 1e-4)[:-1]

    def stepping_back(arc_length: float) -> np.ndarray:
        points = []
        for index, point in enumerate(circle):
            points.append(point)
            if index % 5 == 2:
                angle = np.arctan2(point[1], point[0]) - arc_length / radius
                points.append((radius - 5e-5) * np.array([np.cos(angle), np.sin(angle)]))
        return np.array(points)

    (curve,) = fit_ring(stepping_back(3e-6), config).curves
    assert curve["type"] == "circle" and abs(curve["radius"] - radius) < 1e-4
    too_far = config.section_fit_tolerance + config.tessellation_sagitta
    assert all(curve["type"] != "circle" for curve in fit_ring(stepping_back(too_far), config).curves)


def test_a_fitted_loop_whose_arc_hooks_back_against_its_neighbour_is_not_accepted() -> None:
    """At a corner, a tiny arc that turns nearly a full turn (radius 0.046 in a loop 5 wide) comes
    back against the next arc: sampled with 16 points each they miss each other, OpenCascade finds
    the wire invalid and the cylinder does not build. Such a fit is not accepted,
    so that the ring falls back before the model is built; the loop without the hook is."""
    from secad.cad import brep
    from secad.cad.curves import sample_curve
    from secad.cad.refine.fitting import SIMPLE_LOOP_SAMPLES, _acceptable
    from secad.cad.solid import build_cylinder

    hook = {"type": "arc", "start": [0.0, 0.0], "mid": [-0.07257, -0.05153], "end": [0.01493, -0.02063]}
    down = {"type": "arc", "start": [0.01493, -0.02063], "mid": [0.06245, -0.30963], "end": [0.01409, -0.648]}
    frame = [[0.01409, -0.648], [0.01409, -5.0], [5.0, -5.0], [5.0, 4.0], [0.0, 4.0], [0.0, 0.0]]
    sides = [{"type": "line", "start": a, "end": b} for a, b in zip(frame[:-1], frame[1:], strict=True)]

    def accepted(curves: list[dict]) -> bool:
        points = np.vstack([sample_curve(curve, 256)[:-1] for curve in curves])  # the ring it was fitted to
        return _acceptable(curves, points, RefineConfig())

    def problems(curves: list[dict]) -> list[str]:
        return brep.problems(build_cylinder({
            "index": 0, "origin": [0.0, 0.0, 0.0], "rotation": np.eye(3).tolist(), "quaternion": [1.0, 0.0, 0.0, 0.0],
            "half_height": 1.0, "loops": [{"depth": 0, "operation": "add", "parent": None, "curves": curves}]}))

    hooked = [hook, down, *sides]
    coarse = np.vstack([sample_curve(curve, 16)[:-1] for curve in hooked])
    assert LinearRing(coarse).is_simple and SIMPLE_LOOP_SAMPLES > 16  # what 16 points each cannot see
    assert problems(hooked) and not accepted(hooked)
    straight = [{**down, "start": [0.0, 0.0]}, *sides]
    assert not problems(straight) and accepted(straight)


def test_the_vector_test_for_near_circles_keeps_every_circle_the_exact_test_keeps() -> None:
    """`circles_within` only narrows down the circles the exact scalar tests look at: every circle that
    passes those (also at the boundary, within rounding) is among the ones it returns, in order."""
    from secad.cad.refine.fitting import circles_within

    rng = np.random.default_rng(3)
    centers = rng.uniform(-1.0, 1.0, (400, 2))
    radii = rng.uniform(0.01, 0.5, 400)
    point = np.array([0.1, -0.2])
    tolerance = 1e-3
    distances = [float(np.linalg.norm(point - center)) for center in centers]
    radii[:20] = np.array(distances[:20]) + tolerance  # on the boundary of the curve test
    circles = [(center, float(radius)) for center, radius in zip(centers, radii, strict=True)]
    on_curve = [i for i, (c, r) in enumerate(circles) if abs(np.linalg.norm(point - c) - r) <= tolerance]
    found = circles_within(point, circles, tolerance).tolist()
    assert found == sorted(found) and set(on_curve) <= set(found) and len(found) < 60
    centers[:5] = point + tolerance / np.sqrt(2.0)  # centers on the boundary of the concentric test
    circles = [(center, float(radius)) for center, radius in zip(centers, radii, strict=True)]
    same = [i for i, (c, r) in enumerate(circles)
            if np.linalg.norm(c - point) <= tolerance and abs(r - radii[0]) <= tolerance]
    assert same and set(same) <= set(circles_within(point, circles, tolerance, float(radii[0])).tolist())
    assert circles_within(point, [], tolerance).tolist() == []
