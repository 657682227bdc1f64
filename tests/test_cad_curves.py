"""Curve fitting and the B-rep helpers on their own."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.interpolate import BSpline

from secad.cad import brep, contours, curves, fitting


def stadium(points: np.ndarray) -> np.ndarray:
    clamped = points.copy()
    clamped[:, 0] = np.maximum(np.abs(clamped[:, 0]) - 0.2, 0.0)
    return np.linalg.norm(clamped, axis=1) - 0.1


def rounded_rectangle(points: np.ndarray) -> np.ndarray:
    d = np.abs(points) - np.array([0.2, 0.15])
    return np.linalg.norm(np.maximum(d, 0.0), axis=1) + np.minimum(d.max(axis=1), 0.0) - 0.05


def loops_of(sketch, resolution: int = 256) -> tuple[list[contours.Loop], contours.SketchGrid]:
    origin, side = contours.projected_square(np.array([1.0, 0, 0, 0]), np.zeros(3))
    grid = contours.sample_sketch(sketch, origin, side, resolution)
    return contours.extract_loops(sketch, grid, 1e-4), grid


def test_contour_points_lie_on_the_zero_level() -> None:
    (loop,), grid = loops_of(stadium)
    assert np.abs(stadium(loop.points)).max() < 1e-3 * grid.pixel
    assert loop.area == pytest.approx(0.4 * 0.2 + np.pi * 0.1**2, rel=1e-3)
    assert contours.signed_area(loop.points) > 0  # counter-clockwise


@pytest.mark.parametrize(
    ("sketch", "kinds", "deviation"),
    [(stadium, ["line", "arc"] * 2, 0.004), (rounded_rectangle, ["line", "arc"] * 4, 0.008)],
    ids=["slot", "rounded-rectangle"],
)
def test_tangent_lines_and_arcs_are_recovered(sketch, kinds: list[str], deviation: float) -> None:
    """Tangent junctions: the greedy cover finds the structure; on short fillets it lets a piece run
    past the tangent point, so the deviation there is up to twice the fit tolerance (known weakness)."""
    (loop,), grid = loops_of(sketch)
    fitted = fitting.fit_lines_arcs(loop.points, grid.pixel)
    types = [curve["type"] for curve in fitted]
    shift = types.index("line")
    assert types[shift:] + types[:shift] == kinds
    samples = curves.sample_loop(fitted)
    assert np.abs(sketch(samples)).max() < deviation


def test_periodic_bspline_matches_scipy_and_opencascade() -> None:
    t = np.linspace(0, 2 * np.pi, 300, endpoint=False)
    points = np.stack([0.3 * np.cos(t) + 0.05 * np.cos(3 * t), 0.2 * np.sin(t)], axis=1)
    curve = fitting.fit_periodic_bspline(points, 1e-4)
    knots, control, degree = curves.bspline_to_scipy(curve)
    spline = BSpline(knots, control, degree)
    edge = brep.bspline(curve["degree"], curve["knots"], curve["multiplicities"], curve["control_points"], True)
    from OCP.BRepAdaptor import BRepAdaptor_Curve

    adaptor = BRepAdaptor_Curve(edge)
    for parameter in np.linspace(curve["knots"][0], curve["knots"][-1], 17):
        point = adaptor.Value(float(parameter))
        assert np.allclose([point.X(), point.Y()], spline(parameter), atol=1e-9)
    face_solid = brep.cylinder((0, 0, 0), np.eye(3), 0.5, [brep.profile(brep.loop([edge]))])
    assert brep.volume(face_solid) == pytest.approx(0.06 * np.pi, rel=2e-3)


def test_arc_orientation_round_trip() -> None:
    arc = {"type": "arc", "start": [1.0, 0.0], "mid": [0.0, -1.0], "end": [-1.0, 0.0]}  # clockwise half
    center, radius, start, sweep = curves.arc_angles(arc)
    assert np.allclose(center, 0) and radius == pytest.approx(1.0)
    assert sweep == pytest.approx(-np.pi)
    assert curves.sample_curve(arc, 4)[2] == pytest.approx([0.0, -1.0], abs=1e-12)
