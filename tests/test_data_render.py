"""Renders for the image encoder: the rasterizer against ray casting, the framing, the cameras, the folder."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import trimesh

from secad.data import geometry
from secad.data.render import (
    CAMERAS_FILE,
    Camera,
    RenderConfig,
    _face_shades,
    camera_frame,
    draw_cameras,
    read_cameras,
    render,
    render_meshes,
)
from secad.errors import ConfigError, InputError, OutputError


def _plate_with_hole() -> trimesh.Trimesh:
    """A square frame of four bars with a post on it: faces in front of others, background seen through."""
    parts = []
    for extents, centre in (((1.0, 0.2, 0.15), (0.0, 0.4, 0.0)), ((1.0, 0.2, 0.15), (0.0, -0.4, 0.0)),
                            ((0.2, 0.6, 0.15), (0.4, 0.0, 0.0)), ((0.2, 0.6, 0.15), (-0.4, 0.0, 0.0)),
                            ((0.15, 0.15, 0.5), (-0.4, 0.4, 0.3))):
        part = trimesh.creation.box(extents=extents)
        part.apply_translation(centre)
        parts.append(part)
    return geometry.normalized_copy(trimesh.util.concatenate(parts))[0]


def _camera(azimuth: float, elevation: float) -> Camera:
    a, e = math.radians(azimuth), math.radians(elevation)
    distance = 3.3
    eye = (distance * math.cos(e) * math.cos(a), distance * math.cos(e) * math.sin(a), distance * math.sin(e))
    light = tuple(np.array(eye) / np.linalg.norm(eye))
    return Camera(eye, 30.0, light, albedo=0.8, ambient=0.2, azimuth_degrees=azimuth, elevation_degrees=elevation)


def _first_hits(origin: np.ndarray, directions: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """(rays, faces) distance along each ray to each triangle (Moeller-Trumbore), inf where it misses."""
    a, b, c = triangles[:, 0], triangles[:, 1], triangles[:, 2]
    e1, e2 = b - a, c - a
    p = np.cross(directions[:, None], e2[None])
    det = np.einsum("rfk,fk->rf", p, e1)
    with np.errstate(divide="ignore", invalid="ignore"):
        inverse = 1.0 / det
        t_vec = origin - a
        u = np.einsum("rfk,fk->rf", p, t_vec) * inverse
        q = np.cross(t_vec, e1)
        v = np.einsum("rk,fk->rf", directions, q) * inverse
        t = np.einsum("fk,fk->f", e2, q)[None] * inverse
    hit = (np.abs(det) > 1e-12) & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0)
    return np.where(hit, t, np.inf)


def test_every_pixel_shows_the_face_a_ray_through_it_hits_first() -> None:
    mesh = _plate_with_hole()
    camera = _camera(35.0, 40.0)
    config = RenderConfig(size=48, supersample=1)
    image, intrinsics = render(mesh.vertices, mesh.faces, camera, config)

    frame = camera_frame(camera)
    focal, (cx, cy) = intrinsics["focal_pixels"], intrinsics["principal_point"]
    columns, rows = np.meshgrid(np.arange(48) + 0.5, np.arange(48) + 0.5)
    directions = np.stack([(columns - cx) / focal, -(rows - cy) / focal, np.ones_like(rows)], axis=-1) @ frame
    directions /= np.linalg.norm(directions, axis=-1, keepdims=True)
    distances = _first_hits(np.asarray(camera.eye), directions.reshape(-1, 3), mesh.vertices[mesh.faces])
    rays = np.flatnonzero(np.isfinite(distances.min(axis=1)))
    hits = distances[rays].argmin(axis=1)
    expected = np.full(48 * 48, config.background)
    expected[rays] = _face_shades(mesh.vertices, mesh.faces, camera)[hits]
    expected = np.rint(expected * 255).reshape(48, 48)
    agree = np.abs(image.astype(float) - expected) <= 1
    # pixels whose centre lies within float noise of a silhouette edge may go either way
    assert agree.mean() > 0.99
    assert (image < 250).any() and (image == 255).any()
    assert len(np.unique(image[image < 255])) >= 3  # several faces, each its own shade


def test_the_part_is_framed_centred_at_the_configured_share_of_the_image() -> None:
    mesh = _plate_with_hole()
    for fill in (0.5, 0.85):
        image, _ = render(mesh.vertices, mesh.faces, _camera(120.0, 25.0), RenderConfig(size=64, fill=fill))
        rows, columns = np.flatnonzero((image < 250).any(axis=1)), np.flatnonzero((image < 250).any(axis=0))
        longer = max(rows[-1] - rows[0] + 1, columns[-1] - columns[0] + 1)
        assert abs(longer - fill * 64) <= 2
        assert abs((rows[0] + rows[-1]) / 2 - 31.5) <= 1.5 and abs((columns[0] + columns[-1]) / 2 - 31.5) <= 1.5


def test_cameras_cover_the_front_right_band_and_follow_the_seed() -> None:
    config = RenderConfig(views=400)
    cameras = draw_cameras(7, config)
    elevations = np.array([c.elevation_degrees for c in cameras])
    azimuths = np.array([c.azimuth_degrees for c in cameras])
    assert elevations.min() >= 10.0 and elevations.max() <= 80.0
    assert np.histogram(azimuths, bins=5, range=(-70, -20))[0].min() > 50  # over the whole range
    for camera in cameras[:20]:
        assert camera.eye[0] > 0.0 and camera.eye[1] < 0.0 and camera.eye[2] > 0.0  # front, right, above
        assert np.dot(camera.light_direction, np.asarray(camera.eye)) > 0.0  # lit from the camera's side
        assert 0.45 <= camera.albedo <= 0.85
    assert draw_cameras(7, config)[:3] == cameras[:3]
    assert draw_cameras(8, config)[0] != cameras[0]


def test_render_config_refuses_what_it_cannot_draw() -> None:
    with pytest.raises(ConfigError, match="max_elevation_degrees"):
        RenderConfig(min_elevation_degrees=50.0, max_elevation_degrees=40.0)
    with pytest.raises(ConfigError, match="views"):
        RenderConfig(views=0)
    with pytest.raises(ConfigError, match="azimuth_degrees"):
        RenderConfig(azimuth_degrees=(30.0, 10.0))
    around = draw_cameras(0, RenderConfig(views=200, azimuth_degrees=(0.0, 360.0)))
    assert np.histogram([c.azimuth_degrees for c in around], bins=4, range=(0, 360))[0].min() > 30


def test_a_folder_of_renders_is_complete_resumable_and_lists_what_failed(tmp_path: Path) -> None:
    inputs = tmp_path / "meshes"
    inputs.mkdir()
    trimesh.creation.box(extents=(3.0, 1.0, 1.0)).export(inputs / "bar.stl")
    trimesh.creation.cylinder(radius=1.0, height=0.5).export(inputs / "disc.ply")
    (tmp_path / "broken.stl").write_bytes(b"solid nothing")
    config = RenderConfig(size=24, views=2)
    out = tmp_path / "renders"

    summary = render_meshes([inputs, tmp_path / "broken.stl"], out, config, progress=False)
    assert (summary.done, summary.skipped) == (2, 0)
    assert [Path(name).name for name, _ in summary.failed] == ["broken.stl"]
    assert sorted(p.name for p in out.iterdir()) == ["bar", "disc"]
    cameras = read_cameras(out / "bar")
    assert [view["file"] for view in cameras["views"]] == ["view_00.png", "view_01.png"]
    assert cameras["normalization"]["scale"] == pytest.approx(3.0)
    assert cameras["config"] == config.to_dict()
    assert all((out / "bar" / view["file"]).is_file() for view in cameras["views"])

    with pytest.raises(OutputError, match="--resume"):
        render_meshes([inputs], out, config, progress=False)
    resumed = render_meshes([inputs], out, config, resume=True, progress=False)
    assert (resumed.done, resumed.skipped) == (0, 2)
    with pytest.raises(InputError, match="other settings"):
        render_meshes([inputs], out, RenderConfig(size=24, views=3), resume=True, progress=False)

    (out / "bar" / CAMERAS_FILE).write_text(json.dumps({"format": "something-else"}))
    with pytest.raises(InputError, match="not a secad-renders file"):
        read_cameras(out / "bar")
