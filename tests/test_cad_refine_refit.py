"""A scan's profile curves refitted to its own oriented points: a section meshed from a scan's inside
test lies off the part by a fraction of the scan's resolution and has its corners cut, while the
scan's points along each wall lie about it."""

from __future__ import annotations

import numpy as np
import pytest

from secad.cad.refine.config import RefineConfig, ScanTolerances
from secad.cad.refine.fitting import SketchRegistry, WallPoints, fit_ring

RESOLUTION = 0.01
HALF = np.array([0.4, 0.2])  # the rectangle's half sides


def _config(refit: bool = True) -> RefineConfig:
    scan = ScanTolerances() if refit else ScanTolerances(wall_refit_band=0.0, wall_refit_reach=0.0)
    return RefineConfig(scan=scan).for_resolution(RESOLUTION)


def _section_ring(bias: float, cut: float) -> np.ndarray:
    """The rectangle grown by `bias`, each corner cut off `cut` along both sides (counter-clockwise)."""
    x, y = HALF + bias
    return np.array([
        (x - cut, -y), (x, -y + cut), (x, y - cut), (x - cut, y),
        (-x + cut, y), (-x, y - cut), (-x, -y + cut), (-x + cut, -y),
    ])


def _rectangle_walls(rng: np.random.Generator, noise: float, inset: float = 0.0, facing: float = 1.0) -> WallPoints:
    """Points along the rectangle's sides (`inset` inside them), scattered across them by `noise`, with
    their normals facing out (`facing` 1) or in (-1)."""
    points, normals = [], []
    for axis, sign in ((0, 1.0), (0, -1.0), (1, 1.0), (1, -1.0)):
        other = 1 - axis
        along = rng.uniform(-HALF[other], HALF[other], 2000)
        across = sign * (HALF[axis] - inset) + rng.normal(0.0, noise, 2000)
        side = np.zeros((2000, 2))
        side[:, axis], side[:, other] = across, along
        normal = np.zeros((2000, 3))
        normal[:, axis] = facing * sign
        points.append(side)
        normals.append(normal)
    return WallPoints(np.vstack(points), np.vstack(normals))


def _long_lines(curves: list[dict]) -> list[tuple[np.ndarray, np.ndarray]]:
    return [(np.array(c["start"]), np.array(c["end"])) for c in curves
            if c["type"] == "line" and np.linalg.norm(np.subtract(c["end"], c["start"])) > 0.1]


def _offsets_from_sides(curves: list[dict]) -> np.ndarray:
    """How far each long line's ends lie from the rectangle side they run along."""
    offsets = []
    for start, end in _long_lines(curves):
        axis = 0 if abs(end[0] - start[0]) < abs(end[1] - start[1]) else 1  # a side at x = +-0.4 or y = +-0.2
        offsets += [abs(abs(start[axis]) - HALF[axis]), abs(abs(end[axis]) - HALF[axis])]
    return np.asarray(offsets)


def test_lines_move_onto_the_walls_the_points_lie_on() -> None:
    ring = _section_ring(bias=0.4 * RESOLUTION, cut=1.5 * RESOLUTION)
    walls = _rectangle_walls(np.random.default_rng(0), noise=0.25 * RESOLUTION)
    refitted = fit_ring(ring, _config(), walls=walls).curves
    assert len(_long_lines(refitted)) == 4
    assert _offsets_from_sides(refitted).max() < 0.05 * RESOLUTION
    # without the points the lines stay on the section, off the walls by its bias
    plain = fit_ring(ring, _config()).curves
    assert _offsets_from_sides(plain).min() > 0.3 * RESOLUTION
    # ... and so they do with refitting turned off
    np.testing.assert_array_equal(_offsets_from_sides(fit_ring(ring, _config(False), walls=walls).curves),
                                  _offsets_from_sides(plain))


def test_points_facing_the_other_way_are_not_this_wall() -> None:
    # the far face of a wall thinner than the band: its points lie 0.8 resolutions inside this one,
    # facing in; they would pull each line inwards by about half that
    rng = np.random.default_rng(1)
    near = _rectangle_walls(rng, noise=0.25 * RESOLUTION)
    far = _rectangle_walls(rng, noise=0.25 * RESOLUTION, inset=0.8 * RESOLUTION, facing=-1.0)
    both = WallPoints(np.vstack([near.points, far.points]), np.vstack([near.normals, far.normals]))
    ring = _section_ring(bias=0.4 * RESOLUTION, cut=1.5 * RESOLUTION)
    assert _offsets_from_sides(fit_ring(ring, _config(), walls=both).curves).max() < 0.05 * RESOLUTION
    # a cut's outline (the part's outside on the other side of it) takes the far face instead (a little
    # short of it: the band round the section leaves out the far face's farthest points)
    cut = fit_ring(ring, _config(), walls=both.flipped()).curves
    np.testing.assert_allclose(_offsets_from_sides(cut), 0.8 * RESOLUTION, atol=0.1 * RESOLUTION)


def _circle_walls(rng: np.random.Generator, radius: float, noise: float) -> WallPoints:
    angles = rng.uniform(0, 2 * np.pi, 4000)
    directions = np.stack([np.cos(angles), np.sin(angles)], axis=1)
    points = directions * (radius + rng.normal(0.0, noise, (4000, 1)))
    return WallPoints(points, np.column_stack([directions, np.zeros(4000)]))


def test_a_circle_takes_the_radius_of_its_points() -> None:
    angles = np.linspace(0, 2 * np.pi, 90, endpoint=False)
    ring = np.stack([np.cos(angles), np.sin(angles)], axis=1) * (0.3 + 0.5 * RESOLUTION)
    walls = _circle_walls(np.random.default_rng(2), 0.3, noise=0.25 * RESOLUTION)
    (plain,) = fit_ring(ring, _config()).curves
    assert plain["radius"] == pytest.approx(0.3 + 0.5 * RESOLUTION, abs=1e-6)
    (refitted,) = fit_ring(ring, _config(), walls=walls).curves
    assert refitted["type"] == "circle" and refitted["radius"] == pytest.approx(0.3, abs=0.05 * RESOLUTION)
    # a circle another sketch of the plane has already (refitted there) is kept as it is, so that both
    # sketches draw their shared wall alike
    registry = SketchRegistry(RESOLUTION, RESOLUTION)
    registry.known_circles = [(np.array(plain["center"]), float(plain["radius"]))]
    (kept,) = fit_ring(ring, _config(), registry, walls).curves
    assert kept["radius"] == plain["radius"] and kept["center"] == plain["center"]


def test_an_arc_follows_the_points() -> None:
    # a half disc of radius 0.3 (an arc and its diameter), its section grown by half a resolution and
    # its two corners cut: the arc and the diameter come back on the points' circle and line
    grown = 0.3 + 0.5 * RESOLUTION
    angles = np.linspace(0.05, np.pi - 0.05, 40)
    ring = np.vstack([np.stack([np.cos(angles), np.sin(angles)], axis=1) * grown,
                      [(-grown + 0.01, -0.5 * RESOLUTION), (grown - 0.01, -0.5 * RESOLUTION)]])
    rng = np.random.default_rng(3)
    arc = _circle_walls(rng, 0.3, noise=0.25 * RESOLUTION)
    upper = arc.points[:, 1] > 0
    diameter = np.column_stack([rng.uniform(-0.3, 0.3, 2000), rng.normal(0.0, 0.25 * RESOLUTION, 2000)])
    walls = WallPoints(np.vstack([arc.points[upper], diameter]),
                       np.vstack([arc.normals[upper], np.tile([0.0, -1.0, 0.0], (2000, 1))]))
    curves = fit_ring(ring, _config(), walls=walls).curves
    arcs = [c for c in curves if c["type"] == "arc"]
    assert len(arcs) == 1
    for point in (arcs[0]["start"], arcs[0]["mid"], arcs[0]["end"]):
        assert np.linalg.norm(point) == pytest.approx(0.3, abs=0.1 * RESOLUTION)
    (diameter_line,) = _long_lines(curves)
    np.testing.assert_allclose([diameter_line[0][1], diameter_line[1][1]], 0.0, atol=0.1 * RESOLUTION)
    # without the points the arc is the section's, half a resolution out
    (plain_arc,) = [c for c in fit_ring(ring, _config()).curves if c["type"] == "arc"]
    assert np.linalg.norm(plain_arc["mid"]) == pytest.approx(grown, abs=0.1 * RESOLUTION)


def test_a_noisy_circle_is_read_from_its_measured_points() -> None:
    # A rod scanned with noise an eighth of its radius (five resolutions). Its denoised points lie inside
    # it (each moved onto its neighbours' plane, which cuts the circle as a chord does), and so does the
    # section, here 3 % small. The positions as measured lie about the rod, but a band of 1.5
    # resolutions round the section holds only the noise nearest it, and noise along the circle carries
    # each point out by its square over twice the radius. Read with the noise (3 deviations each side,
    # the radius corrected), the circle is the rod's.
    radius, noise = 0.4, 0.05
    rng = np.random.default_rng(4)
    angles = rng.uniform(0, 2 * np.pi, 6000)
    directions = np.stack([np.cos(angles), np.sin(angles)], axis=1)
    points = directions * radius + rng.normal(0.0, noise, (6000, 2))
    normals = np.column_stack([directions, np.zeros(6000)])
    section = np.linspace(0, 2 * np.pi, 90, endpoint=False)
    ring = np.stack([np.cos(section), np.sin(section)], axis=1) * 0.97 * radius
    (measured,) = fit_ring(ring, _config(), walls=WallPoints(points, normals, noise=noise)).curves
    assert measured["type"] == "circle" and measured["radius"] == pytest.approx(radius, rel=0.005)
    (plain,) = fit_ring(ring, _config(), walls=WallPoints(points, normals)).curves
    assert plain["radius"] < 0.98 * radius


def test_a_negative_noise_band_is_refused() -> None:
    from secad.errors import ConfigError

    with pytest.raises(ConfigError, match="wall_refit_noise"):
        RefineConfig(wall_refit_noise=-1.0)
