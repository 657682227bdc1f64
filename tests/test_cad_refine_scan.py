"""The refinement stage on a scan: a drawn part scanned with noise and no normals comes back as drawn."""

from __future__ import annotations

import itertools
from pathlib import Path
from typing import Any

import igl
import numpy as np
import pytest
import trimesh

from secad.cad.refine.axes import angle_between_lines, candidate_axes
from secad.cad.refine.config import RefineConfig
from secad.cad.refine.occupancy import program_inside
from secad.cad.refine.refine import refine_program
from secad.cad.refine.scan_surface import ScanSurface, sharpen_corners, smooth_ring
from secad.data.pointcloud import write_ply
from secad.data.scan import samples_its_surface
from secad.data.scan_config import ScanConfig
from secad.data.synthetic import synthetic_scan
from secad.pipeline.reconstruct import load_input, refinement_surface

# the part: an 80 x 50 x 8 plate with a hole of radius 7 at x = -22 and a boss of radius 10, 12 high, at x = 18
PLATE, HOLE, BOSS = (80.0, 50.0, 8.0), 7.0, (10.0, 12.0)


def _plate_mesh() -> trimesh.Trimesh:
    from build123d import Align, Box, BuildPart, Cylinder, Locations, Mode

    bottom = (Align.CENTER, Align.CENTER, Align.MIN)
    with BuildPart() as part:
        Box(*PLATE, align=bottom)
        with Locations((-22, 0, 0)):
            Cylinder(HOLE, PLATE[2], align=bottom, mode=Mode.SUBTRACT)
        with Locations((18, 0, PLATE[2])):
            Cylinder(*BOSS, align=bottom)
    vertices, triangles = part.part.tessellate(0.08, 0.5)
    return trimesh.Trimesh(np.array([[v.X, v.Y, v.Z] for v in vertices]), np.asarray(triangles))


@pytest.fixture(scope="module")
def scanned(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    mesh = _plate_mesh()
    points, _ = synthetic_scan(mesh, points=30_000, noise=0.0025, normals=False, seed=1)
    path = tmp_path_factory.mktemp("scan") / "plate.ply"
    write_ply(path, points)
    loaded = load_input(path)
    surface = refinement_surface(loaded)
    center, scale = np.asarray(loaded.shape.center), float(loaded.shape.scale)
    empty = {"cylinders": [], "normalization": {"center": [0.0, 0.0, 0.0], "scale": 1.0}}
    return {
        "mesh": mesh,
        "surface": surface,
        "center": center,
        "scale": scale,
        "refined": refine_program(empty, surface),
        "normalized": lambda z: (z - center[2]) / scale,
    }


def test_a_scan_is_read_by_its_points(scanned: dict[str, Any]) -> None:
    surface = scanned["surface"]
    assert isinstance(surface, ScanSurface)
    assert 0 < surface.resolution < 0.02
    config = RefineConfig().for_resolution(surface.resolution)
    axes = candidate_axes(surface, config)
    # the three walls' directions, exactly the world axes (within a degree, they are snapped)
    assert sorted(tuple(np.abs(axis.normal)) for axis in axes[:3]) == [(0, 0, 1), (0, 1, 0), (1, 0, 0)]
    heights = [level.height for level in surface.cap_levels(np.array([0.0, 0.0, 1.0]), 8.0, config.level_tolerance)]
    truth = [scanned["normalized"](z) for z in (0.0, PLATE[2], PLATE[2] + BOSS[1])]
    assert len(heights) == 3
    np.testing.assert_allclose(heights, truth, atol=0.25 * surface.resolution)


def test_the_refined_scan_is_the_drawn_part(scanned: dict[str, Any]) -> None:
    refined, surface, scale = scanned["refined"], scanned["surface"], scanned["scale"]
    report = refined.report
    assert report["applied"] and report["valid"]
    assert report["input_resolution"] == surface.resolution
    assert report["cap_degrees"] == pytest.approx(max(8.0, 3 * surface.normal_tilt_degrees), abs=1e-4)
    assert report["fit_against"].startswith("the scan's inside test")
    cylinders = refined.program["cylinders"]
    assert len(cylinders) == 2
    # both extrusions along z, with exact frames, and their caps where the part's are
    for cylinder in cylinders:
        rotation = np.asarray(cylinder["rotation"])
        assert set(np.abs(rotation).ravel().tolist()) <= {0.0, 1.0}
        assert abs(rotation[2, 2]) == 1.0
    spans = sorted((e["low"], e["high"]) for e in report["extrusions"])
    truth = [(0.0, PLATE[2]), (PLATE[2], PLATE[2] + BOSS[1])]
    for (low, high), (true_low, true_high) in zip(spans, truth, strict=True):
        assert abs(low - scanned["normalized"](true_low)) < 0.5 * surface.resolution
        assert abs(high - scanned["normalized"](true_high)) < 0.5 * surface.resolution
    # the plate is drawn with lines and a circle for the hole; the boss is a circle
    kinds = [[curve["type"] for curve in loop["curves"]] for c in cylinders for loop in c["loops"]]
    circles = sorted(
        curve["radius"] * scale for c in cylinders for loop in c["loops"] for curve in loop["curves"]
        if curve["type"] == "circle"
    )
    assert ["circle"] in kinds and sum(kind == ["circle"] for kind in kinds) == 2
    outline = next(kind for kind in kinds if kind != ["circle"])
    assert set(outline) == {"line"} and 4 <= len(outline) <= 6
    np.testing.assert_allclose(circles, [HOLE, BOSS[0]], rtol=0.03)


def test_the_refined_scan_fills_the_part(scanned: dict[str, Any]) -> None:
    mesh, center, scale = scanned["mesh"], scanned["center"], scanned["scale"]
    queries = np.random.default_rng(0).uniform(-0.5, 0.5, (60_000, 3))
    vertices = (np.asarray(mesh.vertices) - center) / scale
    truth = np.asarray(igl.winding_number(vertices, np.asarray(mesh.faces, dtype=np.int64), queries)) >= 0.5
    model = program_inside(scanned["refined"].program, queries)
    assert np.count_nonzero(truth & model) / np.count_nonzero(truth | model) > 0.95


def test_tolerances_grow_to_the_resolution() -> None:
    config = RefineConfig()
    assert config.for_resolution(0.0) is config
    grown = config.for_resolution(0.01)
    scan = config.scan
    assert grown.section_fit_tolerance == pytest.approx(scan.section_fit_tolerance * 0.01)
    assert grown.section_simplify == pytest.approx(scan.section_simplify * 0.01)
    assert grown.min_region_area == pytest.approx(scan.min_region_area * 1e-4)
    assert grown.face_axis_degrees == scan.normal_degrees
    # a tolerance already larger than the scan asks for stays
    assert grown.cap_snap_distance == config.cap_snap_distance
    assert config.for_resolution(1e-9).section_fit_tolerance == config.section_fit_tolerance


def _sampled_surface(mesh: trimesh.Trimesh, noise_degrees: float, count: int = 20_000) -> ScanSurface:
    """A ScanSurface of points on a mesh whose normals are turned at random by about `noise_degrees`."""
    rng = np.random.default_rng(3)
    points, sampled = trimesh.sample.sample_surface(mesh, count, seed=3)
    normals = mesh.face_normals[sampled] + rng.normal(0.0, np.radians(noise_degrees), (count, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    areas = np.full(count, mesh.area / count)
    vertices, faces = np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int64)
    return ScanSurface(mesh, points, normals, areas, lambda q: igl.winding_number(vertices, faces, q) > 0.5, 0.005)


def test_a_scan_has_the_rulings_of_its_curved_faces() -> None:
    # A cylinder's normals run all the way round its axis; a box's four side faces are square to its z
    # axis too, but as four sectors apart, which is no curved face; a plate's hole is one.
    config = RefineConfig().for_resolution(0.005)
    arguments = (config.direction_cluster_degrees, config.corner_degrees, config.ruling_directions,
                 config.bent_edge_degrees, config.arc_chord_ratio)
    tilted = trimesh.creation.cylinder(radius=0.1, height=0.8, sections=256)
    turn = trimesh.transformations.rotation_matrix(np.radians(30.0), [1.0, 0.0, 0.0])
    tilted.apply_transform(turn)
    rulings = _sampled_surface(tilted, noise_degrees=4.0).ruling_directions(*arguments)
    assert len(rulings) == 1
    axis = turn[:3, 2]
    assert abs(float(rulings[0].direction @ axis)) > np.cos(np.radians(0.5))
    assert rulings[0].area > 0.7 and rulings[0].turning == pytest.approx(0.9 * 0.8 * 2 * np.pi, rel=0.1)
    box = _sampled_surface(trimesh.creation.box((0.8, 0.5, 0.3)), noise_degrees=4.0)
    assert box.ruling_directions(*arguments) == []
    from build123d import Box, BuildPart, Cylinder, Mode

    with BuildPart() as plate:
        Box(0.8, 0.6, 0.1)
        Cylinder(0.15, 0.1, mode=Mode.SUBTRACT)
    vertices, triangles = plate.part.tessellate(0.001, 0.1)
    mesh = trimesh.Trimesh(np.array([[v.X, v.Y, v.Z] for v in vertices]), np.asarray(triangles))
    rulings = _sampled_surface(mesh, noise_degrees=4.0).ruling_directions(*arguments)
    assert len(rulings) == 1 and abs(rulings[0].direction[2]) > np.cos(np.radians(0.5))


def test_a_noisy_thin_disc_is_drawn_along_its_axis() -> None:
    """A disc 0.8 across and 0.05 thick whose normals tilt by 6 degrees, as a noisy scan's do. The
    tilt is read back from the normals. Within a fixed 8-degree angle, 41 % of the disc's faces would
    fall outside the cone round its axis but only 18 % outside the band square to an axis in its
    plane, so the in-plane axis would explain more; with the caps counted within three tilts, the
    disc's axis explains nearly all of it and comes first."""
    config = RefineConfig().for_resolution(0.005)
    disc = trimesh.creation.cylinder(radius=0.4, height=0.05, sections=256)
    surface = _sampled_surface(disc, noise_degrees=6.0)
    assert surface.normal_tilt_degrees == pytest.approx(6.0, rel=0.1)
    z, x = np.array([0.0, 0.0, 1.0]), np.array([1.0, 0.0, 0.0])
    assert surface.explained_area(z, config.face_axis_degrees) > 0.95
    assert surface.explained_area(z, config.face_axis_degrees) > surface.explained_area(x, config.face_axis_degrees)
    axes = candidate_axes(surface, config)
    assert abs(float(axes[0].normal @ z)) > np.cos(np.radians(1.0))
    # axes nearer each other than that cone have the same caps: one of them is offered
    apart = surface.cap_degrees(config.face_axis_degrees)
    assert apart == pytest.approx(3 * surface.normal_tilt_degrees)
    assert all(angle_between_lines(a.normal, b.normal) >= apart for a, b in itertools.combinations(axes, 2))


def test_tilt_settings_out_of_range_are_refused() -> None:
    from secad.cad.refine.config import ScanSurfaceConfig
    from secad.errors import ConfigError

    for settings in ({"tilt_cone_degrees": 0.0}, {"tilt_seed_degrees": 120.0}, {"cap_tilts": -1.0}):
        with pytest.raises(ConfigError, match=next(iter(settings))):
            ScanSurfaceConfig(**settings)


def test_a_scanned_rod_is_one_slab_of_its_circle(tmp_path: Path) -> None:
    # A rod 13 times as long as it is wide: its points lie closer than the cells of a grid of 128 per
    # length, and the surface meshed on such a grid wobbles by a cell, which reads as cap planes across
    # the rod and sections that differ along it. Meshed as fine as the points lie, the rod is one slab
    # whose section is its circle.
    from secad.cad.refine import sections
    from secad.data.scan_sampling import SCAN_SURFACE_RESOLUTION

    rod = trimesh.creation.cylinder(radius=0.5, height=6.5, sections=256)
    points, _ = synthetic_scan(rod, points=100_000, noise=0.0025, outliers=0.01, normals=False, seed=5)
    path = tmp_path / "rod.ply"
    write_ply(path, points)
    surface = refinement_surface(load_input(path))
    assert surface.resolution < 1.0 / SCAN_SURFACE_RESOLUTION
    config = RefineConfig().for_resolution(surface.resolution)
    along = next(axis for axis in candidate_axes(surface, config) if abs(axis.normal[2]) > 0.999)
    decomposition = sections.decompose(surface, along, config)
    assert decomposition is not None and len(decomposition.slabs) == 1
    circle = np.pi * (0.5 / 6.5) ** 2
    assert decomposition.slabs[0].union.area == pytest.approx(circle, rel=0.05)
    assert decomposition.slabs[0].intersection.area == pytest.approx(circle, rel=0.05)


def _scanned_faces(heights_and_signs: list[tuple[float, float]], noise: float) -> ScanSurface:
    """A ScanSurface of square faces across z, each at a height with its normal facing +z or -z."""
    rng = np.random.default_rng(0)
    points, normals = [], []
    for height, sign in heights_and_signs:
        face = np.column_stack([rng.uniform(-0.4, 0.4, (5000, 2)), height + rng.normal(0, noise, 5000)])
        points.append(face)
        normals.append(np.tile([0.0, 0.0, sign], (5000, 1)))
    points, normals = np.vstack(points), np.vstack(normals)
    return ScanSurface(trimesh.creation.box(), points, normals, np.full(len(points), 1e-4), lambda q: q[:, 0] > 0, 0.01)


def test_a_wall_thinner_than_the_noise_keeps_its_two_caps() -> None:
    # the two faces of a plate 0.008 thick, each scanned with a noise of 0.005: their heights overlap,
    # but the points of one face up and those of the other face down
    tolerance = 0.006
    plate = _scanned_faces([(-0.004, -1.0), (0.004, 1.0)], noise=0.005)
    levels = plate.cap_levels(np.array([0.0, 0.0, 1.0]), 10.0, tolerance)
    assert [round(level.height, 3) for level in levels] == [-0.004, 0.004]
    assert sum(level.area for level in levels) == pytest.approx(1.0)
    # faces of either way closer than the tolerance are one plane (a step whose faces are flush)
    flush = _scanned_faces([(0.1, -1.0), (0.1 + 0.5 * tolerance, 1.0)], noise=0.0005)
    levels = flush.cap_levels(np.array([0.0, 0.0, 1.0]), 10.0, tolerance)
    assert len(levels) == 1 and levels[0].height == pytest.approx(0.1 + 0.25 * tolerance, abs=1e-4)


def test_rounded_corners_are_made_sharp() -> None:
    # a square of side 1 with corners rounded to radius 0.05, as a scan's section comes out
    angles = np.linspace(0, np.pi / 2, 6)
    ring = []
    for cx, cy, start in ((0.95, 0.95, 0), (0.05, 0.95, np.pi / 2), (0.05, 0.05, np.pi), (0.95, 0.05, 1.5 * np.pi)):
        ring += [(cx + 0.05 * np.cos(start + a), cy + 0.05 * np.sin(start + a)) for a in angles]
    sharp = sharpen_corners(np.asarray(ring), span=0.05, turn_degrees=45.0)
    assert len(sharp) == 4
    np.testing.assert_allclose(sorted(map(tuple, sharp)), [(0, 0), (0, 1), (1, 0), (1, 1)], atol=1e-9)
    # without longer edges there are no walls to extend, so nothing is sharpened
    circle = np.stack([np.cos(np.linspace(0, 2 * np.pi, 24, endpoint=False)), np.sin(np.linspace(0, 2 * np.pi, 24,
                       endpoint=False))], axis=1) * 0.05
    assert len(sharpen_corners(circle, span=0.05, turn_degrees=45.0)) == 24
    # a run longer than `longest_run` is a round of the part's own: each quarter circle is 0.079 long
    assert len(sharpen_corners(np.asarray(ring), span=0.05, turn_degrees=45.0, longest_run=0.07)) == len(ring)
    assert len(sharpen_corners(np.asarray(ring), span=0.05, turn_degrees=45.0, longest_run=0.08)) == 4


def test_smoothing_keeps_a_circle() -> None:
    rng = np.random.default_rng(0)
    angles = np.linspace(0, 2 * np.pi, 400, endpoint=False)
    noisy = np.stack([np.cos(angles), np.sin(angles)], axis=1) * (0.3 + rng.normal(0, 0.003, (400, 1)))
    smoothed = smooth_ring(noisy, 0.01)
    radii = np.linalg.norm(smoothed, axis=1)
    assert abs(radii.mean() - 0.3) < 1e-3
    assert radii.std() < 0.5 * np.linalg.norm(noisy, axis=1).std()


def test_a_mesh_is_read_exactly(tmp_path: Path) -> None:
    """A mesh input is still read as a mesh: exact, with no resolution."""
    mesh = _plate_mesh()
    path = tmp_path / "plate.stl"
    mesh.export(path)
    surface = refinement_surface(load_input(path))
    assert not isinstance(surface, ScanSurface) and surface.resolution == 0.0


def _marching_cubes(mesh: trimesh.Trimesh, pitch: float) -> trimesh.Trimesh:
    """The surface of a mesh's occupancy on a grid of `pitch`: a staircase of facets a voxel model gives."""
    from skimage.measure import marching_cubes

    low = mesh.bounds[0] - 2 * pitch
    counts = np.ceil((mesh.bounds[1] + 2 * pitch - low) / pitch).astype(int) + 1
    axes = [low[i] + pitch * np.arange(counts[i]) for i in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    inside = igl.winding_number(np.asarray(mesh.vertices), np.asarray(mesh.faces, dtype=np.int64), grid) >= 0.5
    vertices, faces, _, _ = marching_cubes(inside.reshape(tuple(counts)).astype(np.float32), 0.5,
                                           spacing=(pitch,) * 3)
    return trimesh.Trimesh(vertices + low, faces[:, ::-1])


def test_a_marching_cubes_mesh_is_read_as_the_points_of_its_surface(tmp_path: Path) -> None:
    """A staircase of facets (marching cubes of the plate's voxels, 64 across) has no planar face of the
    part's own: it is read as a scan of its surface, and refined into the plate's two extrusions with
    their caps within the grid's pitch, where the facets alone would give steps."""
    exact = _plate_mesh()
    pitch = PLATE[0] / 64
    staircase = _marching_cubes(exact, pitch)
    assert samples_its_surface(staircase) and not samples_its_surface(exact)
    assert not samples_its_surface(staircase, ScanConfig(sampled_mesh_edge=0.0))
    path = tmp_path / "plate_voxels.stl"
    staircase.export(path)
    loaded = load_input(path)
    assert loaded.mesh is not None and loaded.scan is not None
    assert loaded.shape.preparation["input"] == "mesh surface points"
    assert "read as" in loaded.shape.preparation["mesh_as_points"]
    surface = refinement_surface(loaded)
    assert isinstance(surface, ScanSurface) and surface.resolution > 0
    center, scale = np.asarray(loaded.shape.center), float(loaded.shape.scale)
    empty = {"cylinders": [], "normalization": {"center": [0.0, 0.0, 0.0], "scale": 1.0}}
    refined = refine_program(empty, surface)
    assert refined.report["applied"] and refined.report["valid"]
    spans = sorted((e["low"], e["high"]) for e in refined.report["extrusions"])
    assert len(spans) == 2
    truth = [(0.0, PLATE[2]), (PLATE[2], PLATE[2] + BOSS[1])]
    for (low, high), (true_low, true_high) in zip(spans, truth, strict=True):
        assert abs(low * scale + center[2] - true_low) < pitch
        assert abs(high * scale + center[2] - true_high) < pitch
