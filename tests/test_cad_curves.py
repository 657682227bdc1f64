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


def plate_with_hole_and_slot(points: np.ndarray) -> np.ndarray:
    """A rounded plate with a small hole and a slot three pixels wide (at 256 pixels a side): features
    smaller than the coarse step, which coarse sampling must not lose."""
    plate = rounded_rectangle(points)
    hole = 0.012 - np.linalg.norm(points - np.array([0.1, 0.05]), axis=1)
    slot_extent = np.abs(points - np.array([-0.1, 0.0])) - np.array([0.006, 0.1])
    slot = -(np.linalg.norm(np.maximum(slot_extent, 0.0), axis=1) + np.minimum(slot_extent.max(axis=1), 0.0))
    return np.maximum(plate, np.maximum(hole, slot))


class CountingSketch:
    """A sketch SDF that counts the points it is evaluated at."""

    def __init__(self, sketch) -> None:
        self.sketch, self.evaluated = sketch, 0

    def __call__(self, points: np.ndarray) -> np.ndarray:
        self.evaluated += len(points)
        return self.sketch(points)


@pytest.mark.parametrize("sketch", [stadium, rounded_rectangle, plate_with_hole_and_slot])
def test_coarse_sampling_keeps_the_sign_of_every_pixel(sketch) -> None:
    origin, side = contours.projected_square(np.array([1.0, 0, 0, 0]), np.zeros(3))
    full = contours.sample_sketch(sketch, origin, side, 256)
    counted = CountingSketch(sketch)
    coarse = contours.sample_sketch(counted, origin, side, 256, coarse_step=4, slope_factor=2.0)
    assert np.array_equal(coarse.values < 0, full.values < 0)
    assert counted.evaluated < 0.3 * 256**2
    # the network's values where it was evaluated, an interpolation of them elsewhere
    exact = np.isclose(coarse.values, full.values, rtol=0, atol=1e-12)
    assert exact[np.abs(full.values) < 2 * full.pixel].all()
    loops, references = (contours.extract_loops(sketch, grid, 1e-5) for grid in (coarse, full))
    assert len(loops) == len(references) == (3 if sketch is plate_with_hole_and_slot else 1)
    for loop, reference in zip(loops, references, strict=True):
        assert np.array_equal(loop.points, reference.points)


def test_coarse_sampling_needs_a_slope_factor() -> None:
    origin, side = contours.projected_square(np.array([1.0, 0, 0, 0]), np.zeros(3))
    with pytest.raises(ValueError, match="slope_factor"):
        contours.sample_sketch(stadium, origin, side, 64, coarse_step=4)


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
