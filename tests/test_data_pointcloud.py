"""Point clouds in: the readers, normal estimation, the inside test, preparation and evaluation."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree

from secad.cli import main
from secad.data import geometry
from secad.data.pointcloud import PointCloud, is_point_cloud_file, read_point_cloud, write_ply, write_xyz
from secad.data.prepare import PrepareConfig, prepare_shape
from secad.data.scan import clean_scan, load_scan, scan_normalization
from secad.data.scan_config import ScanConfig
from secad.data.scan_sampling import (
    MAX_SCAN_SURFACE_RESOLUTION,
    escaping_rays,
    scan_surface_mesh,
    scan_surface_resolution,
    scan_voxels,
)
from secad.data.scan_walls import (
    enclosed_cells,
    enclosed_patches,
    patch_thickness,
    pooled_moments,
    wall_half_thickness,
    wall_moments,
    wall_planes,
)
from secad.data.shape import shape_seed
from secad.data.synthetic import synthetic_scan
from secad.errors import InputError, SecadError

SMALL = PrepareConfig(resolution=16, points=512, surface_points=256)
BOX = trimesh.creation.box(extents=(1.0, 0.6, 0.3))


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.count_nonzero(a & b) / np.count_nonzero(a | b))


@pytest.fixture(scope="module")
def box_scan() -> tuple[np.ndarray, np.ndarray]:
    return synthetic_scan(BOX, points=4000, noise=0.0, normals=True, seed=3)


# ------------------------------------------------------------------------------------- readers


def _same_points(cloud: PointCloud, points: np.ndarray, normals: np.ndarray | None) -> None:
    assert cloud.points.shape == points.shape
    np.testing.assert_allclose(cloud.points, points, atol=1e-5)
    if normals is None:
        assert cloud.normals is None
    else:
        assert cloud.normals is not None
        np.testing.assert_allclose(cloud.normals, normals, atol=1e-5)


@pytest.mark.parametrize("with_normals", [True, False], ids=["normals", "points"])
def test_ply_and_xyz_round_trip(tmp_path: Path, box_scan: tuple[np.ndarray, np.ndarray], with_normals: bool) -> None:
    points, normals = box_scan
    normals = normals if with_normals else None
    write_ply(tmp_path / "a.ply", points, normals)
    write_xyz(tmp_path / "a.xyz", points, normals)
    assert is_point_cloud_file(tmp_path / "a.ply")
    for name in ("a.ply", "a.xyz"):
        _same_points(read_point_cloud(tmp_path / name), points, normals)


def test_a_ply_with_faces_stays_a_mesh(tmp_path: Path) -> None:
    BOX.export(tmp_path / "box.ply")
    assert not is_point_cloud_file(tmp_path / "box.ply")


def test_ascii_ply_point_cloud(tmp_path: Path, box_scan: tuple[np.ndarray, np.ndarray]) -> None:
    points, normals = box_scan
    header = ("ply\nformat ascii 1.0\nelement vertex 4000\nproperty float x\nproperty float y\nproperty float z\n"
              "property float nx\nproperty float ny\nproperty float nz\nend_header\n")
    body = "".join(" ".join(f"{v:.6f}" for v in row) + "\n" for row in np.concatenate([points, normals], axis=1))
    (tmp_path / "ascii.ply").write_text(header + body)
    _same_points(read_point_cloud(tmp_path / "ascii.ply"), points, normals)


def test_pts_layouts(tmp_path: Path, box_scan: tuple[np.ndarray, np.ndarray]) -> None:
    """A count line, intensity and colours (x y z i r g b), normals after colours, commas, a header."""
    points, normals = box_scan
    count = len(points)
    rgb = np.tile([200, 10, 30], (count, 1))
    intensity = np.full((count, 1), -1200)
    table = np.concatenate([points, intensity, rgb], axis=1)
    (tmp_path / "leica.pts").write_text(f"{count}\n" + "\n".join(" ".join(f"{v:.6f}" for v in r) for r in table))
    _same_points(read_point_cloud(tmp_path / "leica.pts"), points, None)
    table = np.concatenate([points, rgb, normals], axis=1)
    text = "x,y,z,r,g,b,nx,ny,nz\n" + "\n".join(",".join(f"{v:.6f}" for v in r) for r in table)
    (tmp_path / "colours.txt").write_text(text)
    _same_points(read_point_cloud(tmp_path / "colours.txt"), points, normals)
    (tmp_path / "short.pts").write_text(f"{count + 5}\n" + "\n".join(" ".join(f"{v:.6f}" for v in r) for r in points))
    with pytest.raises(InputError, match="count line says"):
        read_point_cloud(tmp_path / "short.pts")


def test_npy_and_npz(tmp_path: Path, box_scan: tuple[np.ndarray, np.ndarray]) -> None:
    points, normals = box_scan
    np.save(tmp_path / "six.npy", np.concatenate([points, normals], axis=1))
    np.save(tmp_path / "three.npy", points.astype(np.float32))
    np.savez(tmp_path / "named.npz", points=points, normals=normals)
    np.savez(tmp_path / "single.npz", cloud=points)
    _same_points(read_point_cloud(tmp_path / "six.npy"), points, normals)
    _same_points(read_point_cloud(tmp_path / "three.npy"), points, None)
    _same_points(read_point_cloud(tmp_path / "named.npz"), points, normals)
    _same_points(read_point_cloud(tmp_path / "single.npz"), points, None)
    np.savez(tmp_path / "two.npz", a=points, b=points)
    with pytest.raises(InputError, match="no points array"):
        read_point_cloud(tmp_path / "two.npz")


@pytest.mark.parametrize("suffix", [".las", ".laz"])
def test_las_and_laz(tmp_path: Path, box_scan: tuple[np.ndarray, np.ndarray], suffix: str) -> None:
    laspy = pytest.importorskip("laspy")
    points, normals = box_scan
    header = laspy.LasHeader(point_format=3, version="1.2")
    header.scales = np.array([1e-6, 1e-6, 1e-6])
    header.offsets = np.zeros(3)
    header.add_extra_dims([laspy.ExtraBytesParams(name=name, type=np.float32) for name in ("nx", "ny", "nz")])
    data = laspy.LasData(header)
    data.x, data.y, data.z = points[:, 0], points[:, 1], points[:, 2]
    data.nx, data.ny, data.nz = normals[:, 0], normals[:, 1], normals[:, 2]
    data.write(tmp_path / f"scan{suffix}")
    _same_points(read_point_cloud(tmp_path / f"scan{suffix}"), points, normals)


# ------------------------------------------------------------------------- normals and inside


def _closest(mesh: trimesh.Trimesh, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    import igl

    squared, faces, _ = igl.point_mesh_squared_distance(points, np.asarray(mesh.vertices, dtype=np.float64),
                                                        np.asarray(mesh.faces, dtype=np.int64))
    return np.asarray(squared), np.asarray(faces)


def _squared_distance(mesh: trimesh.Trimesh, points: np.ndarray) -> np.ndarray:
    return _closest(mesh, points)[0]


def _true_normals(mesh: trimesh.Trimesh, points: np.ndarray) -> np.ndarray:
    return np.asarray(mesh.face_normals)[_closest(mesh, points)[1]]


@pytest.mark.parametrize("shape", ["box", "cylinder"])
def test_estimated_normals_point_outwards(shape: str) -> None:
    mesh = BOX if shape == "box" else trimesh.creation.cylinder(radius=0.3, height=0.8, sections=64)
    points, _ = synthetic_scan(mesh, points=5000, noise=0.001, normals=False, seed=1)
    scan = clean_scan(PointCloud(points, None, "xyz"), "scan")
    assert scan.report["normals"] == "estimated"
    # Away from the edges, where the true normal is clear, every estimated one agrees with it.
    dots = np.einsum("ij,ij->i", scan.normals, _true_normals(mesh, scan.points))
    assert np.mean(dots > 0) > 0.99
    assert np.median(dots) > 0.98


def test_normals_given_inwards_are_turned(box_scan: tuple[np.ndarray, np.ndarray]) -> None:
    points, normals = box_scan
    scan = clean_scan(PointCloud(points, -normals, "ply"), "scan")
    assert "turned outwards" in scan.report["normals_note"]
    assert np.mean(np.einsum("ij,ij->i", scan.normals, _true_normals(BOX, scan.points)) > 0.99) > 0.95


def test_inside_of_a_noisy_box_with_outliers_and_a_missing_side() -> None:
    points, _ = synthetic_scan(BOX, points=8000, noise=0.0025, outliers=0.01, missing_side="-z", normals=False,
                               seed=2)
    scan = clean_scan(PointCloud(points, None, "xyz"), "scan")
    # Of the 80 stray points, those left after cleaning lie close to the surface, where they do little harm.
    distance = np.sqrt(_squared_distance(BOX, scan.points))
    assert scan.report["outliers_removed"] >= 20 and distance.max() < 0.05 and np.sum(distance > 0.02) <= 10
    queries = np.random.default_rng(0).uniform(-0.6, 0.6, size=(20000, 3))
    assert _iou(scan.inside(queries), geometry.inside(BOX, queries)) > 0.9
    center, scale = scan_normalization(scan)
    voxels = scan_voxels(scan.normalized(center, scale), 16).astype(bool)
    normalized, _, _ = geometry.normalized_copy(BOX)
    assert _iou(voxels, geometry.conservative_voxels(normalized, 16).astype(bool)) > 0.85


def test_nothing_is_inside_beyond_the_points() -> None:
    # with the bottom unseen, the winding number stays high below the box; the scanner saw nothing there
    points, _ = synthetic_scan(BOX, points=8000, noise=0.0, missing_side="-z", normals=False, seed=2)
    scan = clean_scan(PointCloud(points, None, "xyz"), "scan")
    below = np.array([[0.0, 0.0, -0.15 - 0.05], [0.2, 0.1, -0.15 - 0.1]])
    within = np.array([[0.0, 0.0, -0.1], [0.2, 0.1, 0.1]])
    assert not scan.inside(below).any()
    assert scan.inside(within).all()


def _plate_with_a_hole() -> trimesh.Trimesh:
    """A plate 0.03 thick with a round through-hole, tessellated as the data set's meshes are."""
    from build123d import Box, Cylinder, Pos

    part = Box(1.0, 0.7, 0.03) - Pos(0.2, 0.0, 0.0) * Cylinder(0.12, 0.1)
    vertices, triangles = part.tessellate(1e-3, 0.5)
    return trimesh.Trimesh(np.array([[v.X, v.Y, v.Z] for v in vertices]), np.asarray(triangles))


def test_a_plate_scanned_from_above_is_closed_by_the_plane_of_its_rim() -> None:
    # Its bottom face unseen, the plate is an open sheet: the winding number is about 0.5 all through
    # it. Closed by the plane its walls end at, it has an inside again, and its hole stays open.
    plate = _plate_with_a_hole()
    points, _ = synthetic_scan(plate, points=30000, noise=0.0025, missing_side="-z", normals=False, seed=5)
    queries = np.random.default_rng(1).uniform(-0.5, 0.5, size=(40000, 3)) * [1.0, 0.7, 0.08]
    truth = geometry.inside(plate, queries)
    in_hole = np.array([[0.2, 0.0, 0.0], [0.25, 0.05, -0.01]])
    scan = clean_scan(PointCloud(points, None, "xyz"), "plate")
    closing = scan.report["unseen_side"]
    assert closing["closed"] and closing["direction"] == pytest.approx([0.0, 0.0, -1.0], abs=0.01)
    assert [level["level"] for level in closing["levels"]] == [pytest.approx(0.015, abs=0.003)]  # z = -0.015
    assert closing["plane_area_share"] == pytest.approx(1.0, abs=0.1)
    assert scan.closing_points == closing["points_added"] > 0
    assert _iou(scan.inside(queries), truth) > 0.9 and not scan.inside(in_hole).any()
    left_open = clean_scan(PointCloud(points, None, "xyz"), "plate", ScanConfig(unseen_side_share=1.0))
    assert left_open.report["unseen_side"] is False and _iou(left_open.inside(queries), truth) < 0.8


def test_a_stepped_underside_is_closed_on_each_level_its_walls_end_at() -> None:
    # A plate with a foot below one end: its underside, unseen, is two faces, the plate's at z = -0.03
    # and the foot's at z = -0.13, and the foot's inner wall goes on past the first.
    from build123d import Box, Pos

    part = Box(1.0, 0.7, 0.06) + Pos(0.3, 0.0, -0.08) * Box(0.4, 0.7, 0.1)
    vertices, triangles = part.tessellate(1e-3, 0.5)
    stepped = trimesh.Trimesh(np.array([[v.X, v.Y, v.Z] for v in vertices]), np.asarray(triangles))
    points, _ = synthetic_scan(stepped, points=30000, noise=0.0025, missing_side="-z", normals=False, seed=3)
    queries = np.random.default_rng(2).uniform(-0.5, 0.5, size=(40000, 3)) * [1.0, 0.7, 0.3] + [0.0, 0.0, -0.05]
    truth = geometry.inside(stepped, queries)
    scan = clean_scan(PointCloud(points, None, "xyz"), "stepped")
    closing = scan.report["unseen_side"]
    assert closing["closed"] and closing["direction"] == pytest.approx([0.0, 0.0, -1.0], abs=0.02)
    levels = sorted(level["level"] for level in closing["levels"])
    assert levels == [pytest.approx(0.03, abs=0.004), pytest.approx(0.13, abs=0.004)]
    assert _iou(scan.inside(queries), truth) > 0.95
    left_open = clean_scan(PointCloud(points, None, "xyz"), "stepped", ScanConfig(unseen_side_share=1.0))
    assert _iou(left_open.inside(queries), truth) < 0.9


def test_a_lying_cylinder_scanned_from_above_is_not_cut_by_the_plane_of_its_rim() -> None:
    # Its unseen underside is curved: the rim, where the scan's faces turn 60 degrees from the hole,
    # faces partly into it, and a plane across it would cut off the cylinder's bottom.
    from build123d import Cylinder, Rot

    vertices, triangles = (Rot(0, 90, 0) * Cylinder(0.1, 1.0)).tessellate(1e-3, 0.5)
    lying = trimesh.Trimesh(np.array([[v.X, v.Y, v.Z] for v in vertices]), np.asarray(triangles))
    points, _ = synthetic_scan(lying, points=30000, noise=0.0025, missing_side="-z", normals=False, seed=4)
    queries = np.random.default_rng(0).uniform(-0.55, 0.55, size=(40000, 3)) * [1.0, 0.25, 0.25]
    truth = geometry.inside(lying, queries)
    scan = clean_scan(PointCloud(points, None, "xyz"), "lying")
    closing = scan.report["unseen_side"]
    assert closing["direction"] == pytest.approx([0.0, 0.0, -1.0], abs=0.02) and not closing["closed"]
    assert max(closing["rim_wall_cosines"]) > 0.2
    cut = clean_scan(PointCloud(points, None, "xyz"), "lying", ScanConfig(rim_wall_cosine=1.0))
    assert cut.report["unseen_side"]["closed"] and cut.report["unseen_side"]["levels"][0]["level"] < 0.08
    assert _iou(cut.inside(queries), truth) < _iou(scan.inside(queries), truth)


def test_closed_scans_are_not_closed_again() -> None:
    points, _ = synthetic_scan(BOX, points=8000, noise=0.0025, normals=False, seed=2)
    scan = clean_scan(PointCloud(points, None, "xyz"), "scan")
    assert scan.report["unseen_side"] is False and scan.closing_points == 0


def test_a_patch_taken_into_a_wall_is_as_thick_as_the_wall_beside_it() -> None:
    # two walls, 0.02 and 0.05 thick; a point of each reads no thickness (moments of one layer), and
    # would put its two faces' points on one spot; a third reads one layer but some thickness, and keeps it
    positions = np.array([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [0.2, 0.0, 0.0], [0.3, 0.0, 0.0], [5.0, 0.0, 0.0],
                          [5.1, 0.0, 0.0]])
    half = np.array([0.01, 0.0, 0.01, 0.008, 0.025, 0.0])
    two_layered = np.array([True, False, True, False, True, False])
    assert patch_thickness(half, two_layered, positions) == pytest.approx([0.01, 0.01, 0.01, 0.008, 0.025, 0.025])
    assert patch_thickness(half, np.ones(6, dtype=bool), positions) is half


def test_enclosed_cells_count_the_loops_around_them() -> None:
    # a square loop holding a smaller one: inside the first once, inside the second twice
    outline = np.zeros((40, 40), dtype=bool)
    for low, high in ((4, 35), (14, 25)):
        outline[low:high + 1, [low, high]] = True
        outline[[low, high], low:high + 1] = True
    enclosed = enclosed_cells(outline)
    assert enclosed[8, 8] and enclosed[30, 20] and not enclosed[20, 20] and not enclosed[1, 1]
    assert not enclosed[outline].any()
    assert enclosed.sum() == (35 - 4 - 1) ** 2 - (25 - 14 + 1) ** 2


def test_two_layers_give_the_wall_thickness_whatever_the_noise() -> None:
    rng = np.random.default_rng(0)
    for half, noise in [(0.01, 0.0), (0.01, 0.005), (0.009, 0.01)]:
        offsets = rng.choice([-half, half], 200_000) + rng.normal(scale=noise, size=200_000) if noise else \
            rng.choice([-half, half], 200_000)
        estimate, two_layers = wall_half_thickness(np.array([[np.mean(offsets**2), np.mean(offsets**4)]]))
        assert estimate[0] == pytest.approx(half, rel=0.1) and two_layers[0] > 0.1
    one_face = rng.normal(scale=0.01, size=200_000)
    estimate, two_layers = wall_half_thickness(np.array([[np.mean(one_face**2), np.mean(one_face**4)]]))
    assert abs(two_layers[0]) < 0.02


@pytest.mark.parametrize(("thickness", "with_normals", "inside_iou"),
                         [(0.012, False, 0.75), (0.012, True, 0.75), (0.005, False, 0.6)],
                         ids=["points", "normals", "two-noise-deviations"])
def test_a_noisy_thin_plate_keeps_its_inside(thickness: float, with_normals: bool, inside_iou: float) -> None:
    # Noise 0.25 %: denoising puts both faces on the mid-plane, which the winding number alone reads as
    # empty; the wall is rebuilt as two faces from the measured points. At 0.5 % the faces are two noise
    # deviations apart, which only the two-layer measure pooled along the wall tells from one face.
    plate = trimesh.creation.box(extents=(1.0, 0.7, thickness))
    points, normals = synthetic_scan(plate, points=30000, noise=0.0025, normals=with_normals, seed=5)
    scan = clean_scan(PointCloud(points, normals, "xyz"), "plate")
    walls = scan.report["thin_walls"]
    assert walls and walls["share"] > 0.8
    assert walls["median_thickness"] == pytest.approx(thickness, rel=0.3)
    queries = np.random.default_rng(1).uniform(-0.5, 0.5, size=(40000, 3)) * [1.0, 0.7, 2.5 * thickness]
    assert _iou(scan.inside(queries), geometry.inside(plate, queries)) > inside_iou
    if not with_normals:
        # the surface that the refinement takes sections of: a grid with cells thinner than the wall
        unit = scan.normalized(*scan_normalization(scan))
        assert scan_surface_resolution(unit) >= min(2 / thickness, MAX_SCAN_SURFACE_RESOLUTION)
        if thickness > 2 / MAX_SCAN_SURFACE_RESOLUTION:
            assert scan_surface_mesh(unit).volume == pytest.approx(plate.volume, rel=0.3)


def test_pooling_along_a_wall_narrows_the_two_layer_measure() -> None:
    # 2,500 neighbourhoods on a grid, each of 256 distances from one noisy face or from two faces 1.8
    # noise deviations apart: one neighbourhood's measures overlap; pooled, they part.
    rng = np.random.default_rng(0)
    side = 50
    grid = np.stack(np.meshgrid(np.arange(side), np.arange(side), indexing="ij"), axis=-1).reshape(-1, 2)
    _, near = cKDTree(grid).query(grid, k=25)
    for half, expected in [(0.0, 0.0), (0.9, 2 * 0.9**4 / (3 * (1 + 0.9**2) ** 2))]:
        offsets = rng.choice([-half, half], (len(grid), 256)) + rng.normal(size=(len(grid), 256))
        moments = np.stack([np.mean(offsets**2, axis=1), np.mean(offsets**4, axis=1)], axis=1)
        _, single = wall_half_thickness(moments)
        _, pooled = wall_half_thickness(pooled_moments(moments, near, 128))
        assert np.std(single) > 0.05 and np.std(pooled) < 0.02
        assert np.mean(pooled) == pytest.approx(expected, abs=0.02)


def test_a_patch_that_reads_as_one_layer_inside_a_wall_is_the_wall() -> None:
    # A 30 x 30 grid of points: the first 24 columns a wall, the rest off it (the part's seen
    # surface). Two patches of the wall read as one layer: one inside it, one against the seen
    # surface, as the rim of a side never scanned is. The first is the wall; the second stays.
    side = 30
    grid = np.stack(np.meshgrid(np.arange(side), np.arange(side), indexing="ij"), axis=-1).reshape(-1, 2)
    _, neighbours = cKDTree(grid).query(grid, k=9)
    wall = grid[:, 0] < 24
    candidates = np.flatnonzero(wall)
    inner = (np.abs(grid[:, 0] - 10) <= 2) & (np.abs(grid[:, 1] - 15) <= 2)
    rim = (grid[:, 0] >= 21) & (grid[:, 0] < 24) & (np.abs(grid[:, 1] - 5) <= 2)
    layered = ~(inner | rim)[candidates]
    found = np.zeros(len(grid), dtype=bool)
    found[candidates] = enclosed_patches(layered, candidates, neighbours)
    assert found[inner].all() and not found[rim].any()
    assert np.array_equal(found[wall & ~inner], ~rim[wall & ~inner])
    # with every wall point layered nothing changes
    assert enclosed_patches(np.ones(len(candidates), dtype=bool), candidates, neighbours).all()


def test_the_points_across_a_wall_are_taken_in_a_cylinder() -> None:
    # Two faces 2.5 noise deviations apart, their points two noise deviations apart along them (a plate
    # 1.25 % of its size with 0.25 % noise, 60,000 points), measured from points on the mid-plane. The
    # nearest points in space would be a sphere around each, which holds more of each face's inner
    # noise than of its outer: the moments then read the wall a few percent thin.
    rng = np.random.default_rng(0)
    half, noise = 0.16, 0.064
    face = rng.choice([-half, half], 60000)
    measured = np.column_stack([rng.uniform(-11.0, 11.0, (60000, 2)), face]) + rng.normal(scale=noise, size=(60000, 3))
    centres = np.column_stack([rng.uniform(-5.0, 5.0, (400, 2)), np.zeros(400)])
    _, normals, offsets = wall_planes(measured, centres, 256)
    assert offsets.shape == (400, 256) and np.all(np.abs(normals[:, 2]) > 0.995)
    distances = offsets.astype(np.float64)
    estimate, _ = wall_half_thickness(np.array([[np.mean(distances**2), np.mean(distances**4)]]))
    assert estimate[0] == pytest.approx(half, rel=0.01)


def test_stray_points_are_left_out_of_a_walls_thickness() -> None:
    # 256 distances per neighbourhood from two faces 2.5 noise deviations apart, and about two of them
    # stray points 3 to 7 noise deviations beyond a face (nearer, the outlier test does not see them).
    rng = np.random.default_rng(0)
    side = 40
    grid = np.stack(np.meshgrid(np.arange(side), np.arange(side), indexing="ij"), axis=-1).reshape(-1, 2)
    _, near = cKDTree(grid).query(grid, k=25)
    half = 2.5
    offsets = rng.choice([-half, half], (len(grid), 256)) + rng.normal(size=(len(grid), 256))
    strays = rng.random(offsets.shape) < 1 / 128
    count = int(strays.sum())
    offsets[strays] = rng.choice([-1.0, 1.0], count) * rng.uniform(half + 3.0, half + 7.0, count)
    kept = wall_moments(offsets, near, ScanConfig())
    plain = wall_moments(offsets, near, ScanConfig(sheet_trim_passes=0))
    assert np.median(wall_half_thickness(plain)[0]) < 0.97 * half
    assert np.median(wall_half_thickness(kept)[0]) == pytest.approx(half, rel=0.005)


@pytest.mark.parametrize("outliers", [0.0, 0.01], ids=["noise", "outliers"])
def test_a_thin_plates_thickness_is_read_through_noise_and_strays(outliers: float) -> None:
    # 2.4 noise deviations thick, as a plate 1.2 % of its size scanned with 0.25 % noise
    plate = trimesh.creation.box(extents=(1.0, 0.75, 0.012))
    points, _ = synthetic_scan(plate, points=30000, noise=0.0025, outliers=outliers, normals=False, seed=5)
    walls = clean_scan(PointCloud(points, None, "xyz"), "plate").report["thin_walls"]
    assert walls and walls["median_thickness"] == pytest.approx(0.012, rel=0.02)


def test_thick_parts_and_unseen_sides_are_no_walls() -> None:
    for missing_side in (None, "-z"):
        points, _ = synthetic_scan(BOX, points=8000, noise=0.0025, missing_side=missing_side, normals=False, seed=2)
        assert clean_scan(PointCloud(points, None, "xyz"), "scan").report["thin_walls"] is False


@pytest.mark.parametrize("setting", [{"sheet_inside": 0.5}, {"sheet_two_layers": 0.7}, {"sheet_min_share": 1.5},
                                     {"sheet_neighbours": 4}, {"sheet_pooling": -1}, {"sheet_trim": 0.0},
                                     {"sheet_trim_passes": -1}, {"unseen_side_share": 0.0},
                                     {"rim_shift": 1.0}, {"rim_window": 0.0}, {"unseen_side_area_tolerance": -0.1},
                                     {"rim_peak_prominence": 0.0}, {"rim_wall_cosine": 1.5}])
def test_wall_settings_are_checked(setting: dict) -> None:
    with pytest.raises(SecadError, match=next(iter(setting))):
        ScanConfig(**setting)


def test_outlier_removal_keeps_the_sparse_side_of_an_uneven_scan() -> None:
    points, _ = synthetic_scan(BOX, points=8000, noise=0.0, density_ratio=10.0, normals=False, seed=4)
    scan = clean_scan(PointCloud(points, None, "xyz"), "scan")
    assert scan.report["outliers_removed"] <= 8
    assert scan.points[:, 0].max() > 0.49  # the sparse end is still there


# --------------------------------------------------------------------------------- preparation


def test_prepare_gives_a_prepared_shape_for_a_point_cloud(tmp_path: Path) -> None:
    points, normals = synthetic_scan(BOX, points=6000, noise=0.0025, normals=True, seed=5)
    path = tmp_path / "scan.ply"
    write_ply(path, points, normals)
    shape = prepare_shape(path, SMALL)
    assert shape.name == "scan" and shape.voxels.shape == (16, 16, 16) and shape.voxels.dtype == np.uint8
    assert shape.points.shape == (512, 3) and shape.occupancy.shape == (512,)
    assert shape.surface_points.shape == (256, 3) and shape.surface_normals.shape == (256, 3)
    assert np.abs(shape.points).max() <= 0.5
    # normalized by the cleaned points' box: its largest extent is the scale
    assert shape.scale == pytest.approx(1.0, abs=0.03) and np.abs(shape.center).max() < 0.02
    normalized, _, _ = geometry.normalized_copy(BOX)
    assert np.mean(shape.occupancy.astype(bool) == geometry.inside(normalized, shape.points)) > 0.93
    assert shape.preparation["input"] == "points" and shape.preparation["normals"] == "given"
    json.dumps(shape.preparation)
    mesh_shape = prepare_shape(tmp_path / "scan.ply", SMALL)
    np.testing.assert_array_equal(mesh_shape.voxels, shape.voxels)  # reproducible


def test_secad_prepare_takes_point_clouds_and_folders_of_them(tmp_path: Path) -> None:
    import h5py

    folder = tmp_path / "scans"
    folder.mkdir()
    points, _ = synthetic_scan(BOX, points=3000, noise=0.0025, normals=False, seed=6)
    write_xyz(folder / "box.xyz", points)
    np.save(folder / "box_array.npy", points)
    (folder / "notes.txt").write_text("not a scan\n")  # folders are not searched for .txt
    code = main(["prepare", str(folder), "-o", str(tmp_path / "out.h5"), "--resolution", "16", "--points", "256",
                 "--surface-points", "64", "--no-progress"])
    assert code == 0
    with h5py.File(tmp_path / "out.h5") as file:
        assert sorted(n.decode() for n in file["names"][:]) == ["box", "box_array"]


def test_load_scan_refuses_a_flat_cloud_with_the_file_named(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    flat = np.concatenate([rng.uniform(-1, 1, (500, 2)), np.zeros((500, 1))], axis=1)
    write_xyz(tmp_path / "flat.xyz", flat)
    with pytest.raises(InputError, match="on a plane") as caught:
        load_scan(tmp_path / "flat.xyz")
    assert str(tmp_path / "flat.xyz") in str(caught.value)
    with pytest.raises(InputError, match="too few points"):
        clean_scan(PointCloud(flat[:50], None, "xyz"), "few", ScanConfig())


# ---------------------------------------------------------------------------------- evaluation


def test_evaluate_against_a_point_cloud(tmp_path: Path) -> None:
    from secad.eval.metrics import evaluate

    points, normals = synthetic_scan(BOX, points=20000, noise=0.0, normals=True, seed=7)
    write_ply(tmp_path / "given.ply", points, normals)
    write_ply(tmp_path / "bare.ply", points)
    same = evaluate(BOX, tmp_path / "given.ply")
    assert same["ground_truth"] == "points"
    # CD between two independent draws of 8,192 samples of one surface (the floor of the mesh metric too)
    assert same["cd"] < 0.3 and same["nc"] > 0.95 and same["iou"] > 0.97 and same["ecd"] is not None
    bare = evaluate(BOX, tmp_path / "bare.ply")
    assert bare["nc"] is None and bare["ecd"] is None and "no normals" in bare["note"]
    other = trimesh.creation.box(extents=(1.0, 0.6, 0.15))
    worse = evaluate(other, tmp_path / "bare.ply")
    assert worse["iou"] < 0.6 and worse["cd"] > 10 * bare["cd"]

    # a reconstruction folder (its model.step, read once for the mesh and the validity)
    from build123d import Box, export_step

    folder = tmp_path / "reconstruction"
    folder.mkdir()
    extents = BOX.extents
    export_step(Box(*extents).translate(tuple(BOX.bounds.mean(axis=0))), str(folder / "model.step"))
    (folder / "report.json").write_text('{"name": "box", "normalized": false}')
    from_folder = evaluate(folder, tmp_path / "given.ply")
    assert from_folder["valid"] is True and from_folder["iou"] > 0.97 and from_folder["cd"] < 0.3
    # the cloud as a reconstruction cleaned it, not cleaned again: the same figures
    cleaned = load_scan(tmp_path / "bare.ply", seed=shape_seed("bare", 0))
    assert evaluate(BOX, tmp_path / "bare.ply", scan=cleaned) == bare


def test_report_shows_a_point_cloud_input(tmp_path: Path) -> None:
    from secad.eval.report import write_input_glb
    from secad.layout import INPUT_GLB

    points, _ = synthetic_scan(BOX, points=3000, noise=0.0, normals=False, seed=8)
    write_ply(tmp_path / "scan.ply", points)
    write_input_glb(tmp_path / "scan.ply", tmp_path, normalized=True)
    loaded = trimesh.load(tmp_path / INPUT_GLB)
    geometry_list = list(loaded.geometry.values())
    assert len(geometry_list) == 1 and isinstance(geometry_list[0], trimesh.PointCloud)
    assert np.abs(np.asarray(geometry_list[0].vertices)).max() == pytest.approx(0.5, abs=1e-3)


def _box_surface_points(open_top: bool, spacing: float = 0.01) -> np.ndarray:
    """Points on the faces of the unit cube [-0.4, 0.4]^3 every `spacing`, its top left out or not."""
    grid = np.arange(-0.4, 0.4 + 1e-9, spacing)
    u, v = (a.ravel() for a in np.meshgrid(grid, grid))
    faces = []
    for axis in range(3):
        for side in (-0.4, 0.4):
            if open_top and axis == 2 and side > 0:
                continue
            face = np.zeros((len(u), 3))
            face[:, axis] = side
            face[:, [a for a in range(3) if a != axis]] = np.stack([u, v], axis=1)
            faces.append(face)
    return np.vstack(faces)


def test_rays_see_out_of_an_open_box_and_not_out_of_a_closed_one() -> None:
    """From inside a closed box no ray leaves it; from inside a box without a top the rays up and up
    the diagonals that miss the walls do: the evidence that an inside test which fills it is wrong."""
    queries = np.array([[0.0, 0.0, 0.3], [0.0, 0.0, -0.3]])
    assert escaping_rays(_box_surface_points(open_top=False), queries, 0.02).tolist() == [0, 0]
    # near the open top it sees out straight up and along the four upward diagonals; deep down, only up
    assert escaping_rays(_box_surface_points(open_top=True), queries, 0.02).tolist() == [5, 1]


def test_report_says_whether_the_inside_test_filled_what_the_scan_sees_through(tmp_path: Path) -> None:
    """A closed box's scan: no inside sample sees out, and report.json's preparation says so."""
    points, _ = synthetic_scan(BOX, points=20_000, noise=0.0025, normals=False, seed=2)
    path = tmp_path / "box.ply"
    write_ply(path, points)
    check = prepare_shape(path, SMALL).preparation["inside_check"]
    assert 0 < check["samples"] <= ScanConfig().escape_samples
    assert check["seeing_out_share"] == 0 and check["filled"] is False and "rays" in check["rule"]


def test_the_plane_neighbourhood_grows_wider_than_the_noise() -> None:
    # A rod 40 times as long as it is wide, scanned with a noise of 0.25 % of its size: its points lie
    # closer together than the noise is wide, and 24 neighbours fit the noise. The neighbourhood grows
    # until it is wider; a compact box keeps 24, and so does a thin plate, whose points a wider
    # neighbourhood finds farther from its plane too, but in two layers: its two faces.
    rod = trimesh.creation.cylinder(radius=0.25, height=20.0, sections=128)
    points, _ = synthetic_scan(rod, points=60_000, noise=0.0025, normals=False, seed=2)
    errors = {}
    for widest in (24, 96):
        scan = clean_scan(PointCloud(points, None, "xyz"), "rod", ScanConfig(max_plane_neighbours=widest))
        assert f"their {widest} nearest" in scan.report["denoised"]
        side = np.abs(scan.points[:, 2]) < 9.0
        radial = scan.points[side, :2] / np.linalg.norm(scan.points[side, :2], axis=1, keepdims=True)
        cosine = np.abs(np.einsum("ij,ij->i", scan.normals[side, :2], radial))
        errors[widest] = float(np.degrees(np.median(np.arccos(np.clip(cosine, 0.0, 1.0)))))
    assert errors[96] < 10.0 < errors[24]
    box = trimesh.creation.box((1.0, 0.8, 0.6))
    points, _ = synthetic_scan(box, points=60_000, noise=0.0025, normals=False, seed=2)
    assert "their 24 nearest" in clean_scan(PointCloud(points, None, "xyz"), "box").report["denoised"]
    plate = trimesh.creation.box((1.0, 0.7, 0.012))
    points, _ = synthetic_scan(plate, points=60_000, noise=0.0025, normals=False, seed=2)
    assert "their 24 nearest" in clean_scan(PointCloud(points, None, "xyz"), "plate").report["denoised"]


def test_stray_points_do_not_hide_a_plates_two_faces_from_the_plane_neighbourhood() -> None:
    # A plate six noise deviations thick: 48 neighbours reach its far face. The stray points that the
    # outlier test leaves near it lie far off every plane; counted in the two-layer measure they hide
    # the two faces, the neighbourhood doubles, the faces are averaged into one and the noise reads
    # twice as wide.
    plate = trimesh.creation.box((1.0, 0.7, 0.015))
    noise = {}
    for outliers in (0.0, 0.01):
        points, _ = synthetic_scan(plate, points=60_000, noise=0.0025, outliers=outliers, normals=False, seed=2)
        report = clean_scan(PointCloud(points, None, "xyz"), "plate").report
        assert "their 24 nearest" in report["denoised"]
        noise[outliers] = report["noise"]["deviation"]
    assert noise[0.01] == pytest.approx(noise[0.0], rel=0.05)


def test_a_slender_scan_keeps_its_measured_positions_and_noise() -> None:
    # A rod a quarter of whose radius is noise, wider than its points' spacing: denoised over a wider
    # neighbourhood, whose planes cut its circle as chords do, so the refinement refits its curves to
    # the positions as measured. The noise is read from the points' distances from their planes.
    rod = trimesh.creation.cylinder(radius=0.01, height=1.0, sections=64)
    points, _ = synthetic_scan(rod, points=15000, noise=0.0025, normals=False, seed=7)
    scan = clean_scan(PointCloud(points, None, "xyz"), "rod")
    assert scan.measured is not None and scan.measured.shape == scan.points.shape
    assert scan.noise == pytest.approx(0.0025, rel=0.3) and scan.report["noise"]["measured_positions_kept"]
    raw = {tuple(p) for p in points}
    assert all(tuple(p) in raw for p in scan.measured[:100]) and not np.array_equal(scan.measured, scan.points)
    unit = scan.normalized(*scan_normalization(scan))
    assert unit.noise == pytest.approx(scan.noise / scan_normalization(scan)[1])
    # a compact part's noise is narrower than a neighbourhood: its denoised points are the ones fitted
    box, _ = synthetic_scan(BOX, points=20000, noise=0.0025, normals=False, seed=6)
    compact = clean_scan(PointCloud(box, None, "xyz"), "box")
    assert compact.report["denoised"] and compact.measured is None and compact.noise == 0.0
    assert not compact.report["noise"]["measured_positions_kept"]
