"""A scan's profile curves refitted to its own oriented points: a section meshed from a scan's inside
test lies off the part by a fraction of the scan's resolution and has its corners cut, while the
scan's points along each wall lie about it."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest
import shapely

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


SHEET_NOISE = 0.8 * RESOLUTION  # as a scan's: its noise a little under the resolution it resolves


def _sheet(rng: np.random.Generator, inside: Callable[[np.ndarray], np.ndarray], area: float, boundary: np.ndarray,
           box: np.ndarray, thickness: float = 1.8 * SHEET_NOISE,
           density: float = 200_000.0) -> tuple[np.ndarray, np.ndarray, float]:
    """A sheet's points as a scan's rebuilt thin wall gives them: both faces of the region (`inside`
    tells its points, `area` its area, within `box`) and its edge (`boundary`, points along it evenly
    spaced), sampled at one density per area and scattered by the noise in every direction, each
    facing up or down. Returns their sketch coordinates and their normals along the axis."""
    count = int(density * area)
    faces = []
    while sum(len(f) for f in faces) < 2 * count:
        candidates = rng.uniform(box[0], box[1], (4 * count, 2))
        faces.append(candidates[inside(candidates)])
    faces = np.vstack(faces)[: 2 * count]
    steps = np.linalg.norm(np.diff(boundary, axis=0), axis=1)
    edge_count = int(density * thickness * steps.sum())
    stations = rng.uniform(0.0, steps.sum(), edge_count)
    along = np.concatenate([[0.0], np.cumsum(steps)])
    edge = np.column_stack([np.interp(stations, along, boundary[:, k]) for k in range(2)])
    points = np.vstack([faces, edge]) + rng.normal(0.0, SHEET_NOISE, (len(faces) + len(edge), 2))
    facing = np.concatenate([np.repeat([1.0, -1.0], count), rng.choice([1.0, -1.0], edge_count)])
    return points, facing, thickness


def _sheet_walls(points: np.ndarray, facing: np.ndarray, thickness: float) -> WallPoints:
    from secad.cad.refine.fitting import SheetPoints

    # a sheet's edge is too low for points that face out of it: the wall points are none
    return WallPoints(np.zeros((0, 2)), np.zeros((0, 3)), noise=SHEET_NOISE,
                      sheet=SheetPoints(points, facing, thickness))


def test_a_sheets_lines_move_to_where_its_points_end() -> None:
    # A rectangular sheet 1.8 noise deviations thick. The inside test of its points reaches past its
    # edges by about their noise: a section grown by 1.5 deviations. Its outermost points lie farther
    # out still, and its edge's own points, one thickness of them, sit where it ends; the count of its
    # points across each line, less the edge's, puts the line where the sheet ends.
    from secad.cad.refine.assembly import sheet_fitting

    x, y = HALF
    boundary = np.array([(x, -y), (x, y), (-x, y), (-x, -y), (x, -y)])
    rng = np.random.default_rng(5)
    walls = _sheet_walls(*_sheet(rng, lambda p: np.all(np.abs(p) <= HALF, axis=1), 4 * x * y, boundary,
                                 np.array([-HALF, HALF])))
    config = sheet_fitting(_config(), walls)
    ring = _section_ring(bias=1.5 * SHEET_NOISE, cut=1.5 * RESOLUTION)
    refitted = fit_ring(ring, config, walls=walls).curves
    assert len(_long_lines(refitted)) == 4
    assert _offsets_from_sides(refitted).max() < 0.25 * SHEET_NOISE
    # with the thickness of its edge left in, each line lies half a thickness out
    thick = _sheet_walls(walls.sheet.points, walls.sheet.facing, 0.0)
    offsets = _offsets_from_sides(fit_ring(ring, config, walls=thick).curves)
    np.testing.assert_allclose(offsets, 0.9 * SHEET_NOISE, atol=0.2 * SHEET_NOISE)
    # and without the sheet's points the lines stay on the section
    plain = fit_ring(ring, config, walls=WallPoints(np.zeros((0, 2)), np.zeros((0, 3)), noise=SHEET_NOISE))
    assert _offsets_from_sides(plain.curves).min() > 1.2 * SHEET_NOISE


@pytest.mark.parametrize("hole", [True, False], ids=["hole", "disc"])
def test_a_sheets_circle_takes_the_radius_of_where_its_points_end(hole: bool) -> None:
    # a hole of radius 0.1 in a square sheet, or a disc of radius 0.25; either section reaches past
    # the sheet by 1.5 noise deviations
    from secad.cad.refine.assembly import sheet_fitting

    radius = 0.1 if hole else 0.25
    angles = np.linspace(0, 2 * np.pi, 400)
    circle = np.stack([np.cos(angles), np.sin(angles)], axis=1) * radius
    box = np.array([[-0.3, -0.3], [0.3, 0.3]])

    def inside(p: np.ndarray) -> np.ndarray:
        return (np.linalg.norm(p, axis=1) >= radius) == hole

    area = 0.36 - np.pi * radius**2 if hole else np.pi * radius**2
    walls = _sheet_walls(*_sheet(np.random.default_rng(6), inside, area, circle, box))
    if hole:
        walls = walls.flipped()  # a hole's ring runs counter-clockwise with the part outside it
    config = sheet_fitting(_config(), walls)
    section = np.linspace(0, 2 * np.pi, 90, endpoint=False)
    grown = radius - 1.5 * SHEET_NOISE if hole else radius + 1.5 * SHEET_NOISE
    ring = np.stack([np.cos(section), np.sin(section)], axis=1) * grown
    (fitted,) = fit_ring(ring, config, walls=walls).curves
    assert fitted["type"] == "circle" and fitted["radius"] == pytest.approx(radius, abs=0.15 * SHEET_NOISE)
    assert np.linalg.norm(fitted["center"]) < 0.25 * SHEET_NOISE


def test_only_thin_additions_are_sheets() -> None:
    from secad.cad.refine.assembly import Extrusion, wall_points
    from secad.cad.refine.fitting import OrientedPoints
    from secad.cad.refine.selection import ADD, CUT

    rng = np.random.default_rng(7)
    points = rng.uniform(-0.5, 0.5, (2000, 3))
    normals = np.tile([0.0, 0.0, 1.0], (2000, 1))
    oriented = OrientedPoints(points, normals, SHEET_NOISE)
    config = _config()
    band = WallPoints(points[:, :2], normals, noise=SHEET_NOISE).band(config)
    frame = np.eye(3)
    region = shapely.geometry.MultiPolygon([shapely.geometry.box(-0.4, -0.2, 0.4, 0.2)])

    def sheet(operation: str, height: float) -> bool:
        extrusion = Extrusion(operation, frame, -height / 2, height / 2, region, [], [])
        walls = wall_points(oriented, extrusion, config)
        return walls is not None and walls.sheet is not None

    assert sheet(ADD, config.sheet_bands * band)
    assert not sheet(ADD, 1.01 * config.sheet_bands * band)
    assert not sheet(CUT, band)
    # an exact mesh has no points to refit to
    assert wall_points(None, Extrusion(ADD, frame, -band / 2, band / 2, region, [], []), config) is None


@pytest.mark.parametrize("setting", [{"sheet_edge_depth": 0.0}, {"sheet_bands": -1.0}, {"sheet_smoothing": -0.5}])
def test_sheet_settings_are_checked(setting: dict) -> None:
    from secad.errors import ConfigError

    with pytest.raises(ConfigError, match=next(iter(setting))):
        RefineConfig(**setting)
