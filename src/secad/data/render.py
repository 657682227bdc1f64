"""Shaded grey renders of meshes, for training and testing the single-image encoder.

A small z-buffer rasterizer in numpy: the renders are flat-shaded CAD parts on a plain background, a few
thousand triangles each, and a scanline fill touches only the pixels a triangle covers (a long sliver of
a CAD tessellation spans a large bounding box but few pixels). It runs headless on any CPU and needs no
OpenGL. Each mesh is rendered in its normalized frame (`geometry.normalized_copy`, the frame of the
voxels `secad prepare` writes), from viewpoints drawn over the upper hemisphere with randomized light and
shading, so that the image encoder learns the shape code of that frame.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
from collections.abc import Iterable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from secad.atomic import atomic_directory
from secad.errors import ConfigError, InputError, OutputError, SecadError

FORMAT = "secad-renders"
FORMAT_VERSION = 1
CAMERAS_FILE = "cameras.json"
log = logging.getLogger(__name__)


@dataclass(frozen=True)
class RenderConfig:
    """How meshes are rendered: image size, viewpoints, camera and the ranges the shading is drawn from."""

    size: int = 128  # pixels per side
    views: int = 8  # viewpoints per mesh
    # Rendered at size * supersample and averaged down: edges are anti-aliased as a camera's are.
    supersample: int = 2
    fov_degrees: float = 30.0  # perspective camera's full field of view
    # Viewpoints are drawn uniformly over the band of the upper hemisphere between these elevations;
    # views from the horizon show no top, views from the zenith no sides.
    min_elevation_degrees: float = 10.0
    max_elevation_degrees: float = 80.0
    # ...and between these azimuths, counterclockwise from +x about +z: the front-right quadrant, from
    # which CAD programs draw their isometric view (front is -y, right is +x). The range is narrower than
    # a quarter turn because a part turned a quarter turn about z and seen from a quarter turn further
    # round makes the same picture but has another shape code: from all round, a picture could not tell
    # the part's x from its y.
    azimuth_degrees: tuple[float, float] = (-70.0, -20.0)
    albedo: tuple[float, float] = (0.45, 0.85)  # the part's grey, drawn per view
    ambient: tuple[float, float] = (0.15, 0.4)  # share of unlit brightness, drawn per view
    light_spread_degrees: float = 50.0  # the light comes from within this angle of the camera
    background: float = 1.0  # the plain background's grey (white)
    fill: float = 0.85  # the part's longer side spans this share of the image (`frame_image`'s framing)
    seed: int = 0

    def __post_init__(self) -> None:
        name = "RenderConfig"
        if self.size < 8:
            raise ConfigError(name, "size", f"{self.size} pixels is too small (at least 8)")
        if self.views < 1:
            raise ConfigError(name, "views", f"{self.views} is not positive")
        if self.supersample < 1:
            raise ConfigError(name, "supersample", f"{self.supersample} is not positive")
        if not 1.0 <= self.fov_degrees <= 120.0:
            raise ConfigError(name, "fov_degrees", f"{self.fov_degrees} is not within [1, 120]")
        if not 0.0 <= self.min_elevation_degrees <= self.max_elevation_degrees < 90.0:
            raise ConfigError(name, "max_elevation_degrees",
                              "elevations must satisfy 0 <= min <= max < 90 degrees")
        low, high = self.azimuth_degrees
        if not low <= high <= low + 360.0:
            raise ConfigError(name, "azimuth_degrees", f"({low}, {high}) is not a range of at most 360 degrees")
        for field in ("albedo", "ambient"):
            low, high = getattr(self, field)
            if not 0.0 <= low <= high <= 1.0:
                raise ConfigError(name, field, f"({low}, {high}) is not a range within [0, 1]")
        if not 0.1 <= self.fill <= 1.0:
            raise ConfigError(name, "fill", f"{self.fill} is not a share of the image in [0.1, 1]")
        if not 0.0 <= self.background <= 1.0:
            raise ConfigError(name, "background", f"{self.background} is not a grey in [0, 1]")

    def to_dict(self) -> dict[str, Any]:
        return {key: list(value) if isinstance(value, tuple) else value
                for key, value in dataclasses.asdict(self).items()}


@dataclass(frozen=True)
class Camera:
    """One viewpoint: a perspective camera looking at the origin with +z up, and its light and shading
    (its focal length and principal point follow from the part: `render` frames it)."""

    eye: tuple[float, float, float]
    fov_degrees: float
    light_direction: tuple[float, float, float]  # unit vector towards the light
    albedo: float
    ambient: float
    azimuth_degrees: float
    elevation_degrees: float

    def to_dict(self) -> dict[str, Any]:
        return {"eye": list(self.eye), "target": [0.0, 0.0, 0.0], "up": [0.0, 0.0, 1.0], **{
            key: list(value) if isinstance(value, tuple) else value
            for key, value in dataclasses.asdict(self).items() if key != "eye"}}


# The normalized part lies in [-0.5, 0.5]^3, inside the sphere of this radius about the origin.
BOUNDING_RADIUS = math.sqrt(3.0) / 2.0


def draw_cameras(seed: int, config: RenderConfig) -> list[Camera]:
    """`config.views` viewpoints from `seed`: uniform over the sphere's band of the config's elevations and
    azimuths, far enough that the part's bounding sphere fills the field of view."""
    rng = np.random.default_rng(seed)
    distance = BOUNDING_RADIUS / math.sin(math.radians(config.fov_degrees) / 2.0)
    low, high = (math.sin(math.radians(config.min_elevation_degrees)),
                 math.sin(math.radians(config.max_elevation_degrees)))
    cameras = []
    for _ in range(config.views):
        azimuth = math.radians(rng.uniform(*config.azimuth_degrees))
        elevation = math.asin(rng.uniform(low, high))
        towards_eye = np.array([math.cos(elevation) * math.cos(azimuth), math.cos(elevation) * math.sin(azimuth),
                                math.sin(elevation)])
        light = _tilted(towards_eye, math.radians(config.light_spread_degrees) * math.sqrt(rng.uniform()),
                        rng.uniform(0.0, 2.0 * math.pi))
        cameras.append(Camera(
            eye=tuple(float(v) for v in distance * towards_eye),
            fov_degrees=config.fov_degrees,
            light_direction=tuple(float(v) for v in light),
            albedo=float(rng.uniform(*config.albedo)),
            ambient=float(rng.uniform(*config.ambient)),
            azimuth_degrees=math.degrees(azimuth),
            elevation_degrees=math.degrees(elevation),
        ))
    return cameras


def _tilted(direction: np.ndarray, angle: float, around: float) -> np.ndarray:
    """`direction` turned by `angle` towards the side given by the angle `around` it."""
    helper = np.array([0.0, 0.0, 1.0]) if abs(direction[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    first = np.cross(direction, helper)
    first /= np.linalg.norm(first)
    second = np.cross(direction, first)
    side = math.cos(around) * first + math.sin(around) * second
    return math.cos(angle) * direction + math.sin(angle) * side


def camera_frame(camera: Camera) -> np.ndarray:
    """(3, 3) rows: the camera's right, up and forward unit vectors in world coordinates."""
    eye = np.asarray(camera.eye, dtype=np.float64)
    forward = -eye / np.linalg.norm(eye)
    right = np.cross(forward, np.array([0.0, 0.0, 1.0]))
    right /= np.linalg.norm(right)
    return np.stack([right, np.cross(right, forward), forward])


def render(
    vertices: np.ndarray, faces: np.ndarray, camera: Camera, config: RenderConfig
) -> tuple[np.ndarray, dict[str, Any]]:
    """The (size, size) uint8 grey render of a triangle mesh in normalized units from `camera`, and the
    camera's intrinsics (focal length and principal point in pixels).

    The view is framed as `frame_image` frames an input picture: the focal length and principal point
    put the part's projected box in the middle with its longer side at `config.fill` of the image.
    Faces are flat-shaded (Lambert with ambient light, lit from either side, so that a mesh wound the
    wrong way renders the same) and depth-tested per pixel on perspective-correct depth.
    """
    side = config.size * config.supersample
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    frame = camera_frame(camera)
    eye = np.asarray(camera.eye, dtype=np.float64)
    local = (vertices - eye) @ frame.T  # camera coordinates: x right, y up, z depth
    depth = local[:, 2]
    if np.any(depth <= 1e-9):
        raise SecadError("the mesh reaches the camera: it is not normalized to the unit cube")
    u, v = local[:, 0] / depth, -local[:, 1] / depth  # image-plane coordinates, v downwards
    used = np.unique(faces) if len(faces) else np.arange(len(vertices))
    lower = np.array([u[used].min(), v[used].min()])
    upper = np.array([u[used].max(), v[used].max()])
    focal = config.fill * side / max(float((upper - lower).max()), 1e-12)
    principal = side / 2.0 - focal * (lower + upper) / 2.0
    screen_x, screen_y = principal[0] + focal * u, principal[1] + focal * v
    inverse_depth = 1.0 / depth

    image = np.full(side * side, config.background, dtype=np.float64)
    if len(faces):
        shade = _face_shades(vertices, faces, camera)
        pixel, face, nearness = _rasterize(screen_x, screen_y, inverse_depth, faces, side)
        if len(pixel):
            # nearest face per pixel: sort by pixel, then by nearness, and keep each pixel's last entry
            order = np.lexsort((nearness, pixel))
            pixel, face = pixel[order], face[order]
            last = np.r_[pixel[1:] != pixel[:-1], True]
            image[pixel[last]] = shade[face[last]]
    image = image.reshape(config.size, config.supersample, config.size, config.supersample).mean(axis=(1, 3))
    # pixel centres of the supersampled grid average to the centres of the output grid
    intrinsics = {"focal_pixels": focal / config.supersample,
                  "principal_point": [float(c) / config.supersample for c in principal]}
    return np.clip(np.rint(image * 255.0), 0, 255).astype(np.uint8), intrinsics


def _face_shades(vertices: np.ndarray, faces: np.ndarray, camera: Camera) -> np.ndarray:
    corners = vertices[faces]
    normals = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    lengths = np.linalg.norm(normals, axis=1)
    normals = normals / np.maximum(lengths, 1e-300)[:, None]
    towards_eye = np.asarray(camera.eye) - corners.mean(axis=1)
    normals *= np.where(np.einsum("ij,ij->i", normals, towards_eye) < 0.0, -1.0, 1.0)[:, None]
    lit = np.clip(normals @ np.asarray(camera.light_direction), 0.0, 1.0)
    return camera.albedo * (camera.ambient + (1.0 - camera.ambient) * lit)


def _rasterize(
    x: np.ndarray, y: np.ndarray, inverse_depth: np.ndarray, faces: np.ndarray, side: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every (pixel, face) pair whose pixel centre lies in the face's screen triangle, with the face's
    inverse depth there (larger is nearer). Rows first: each face spans a run of pixel rows, and on each
    row the edges bound a run of columns, so the work is the faces' covered pixels, not their boxes."""
    fx, fy, fw = x[faces], y[faces], inverse_depth[faces]
    # 1/z is affine in screen coordinates for a perspective camera: w = a x + b y + c per face
    ex1, ey1 = fx[:, 1] - fx[:, 0], fy[:, 1] - fy[:, 0]
    ex2, ey2 = fx[:, 2] - fx[:, 0], fy[:, 2] - fy[:, 0]
    determinant = ex1 * ey2 - ex2 * ey1
    keep = np.abs(determinant) > 1e-12
    if not keep.any():
        empty = np.zeros(0, dtype=np.int64)
        return empty, empty, np.zeros(0)
    fx, fy, fw, determinant = fx[keep], fy[keep], fw[keep], determinant[keep]
    face_ids = np.flatnonzero(keep)
    ex1, ey1, ex2, ey2 = ex1[keep], ey1[keep], ex2[keep], ey2[keep]
    dw1, dw2 = fw[:, 1] - fw[:, 0], fw[:, 2] - fw[:, 0]
    slope_x = (dw1 * ey2 - dw2 * ey1) / determinant
    slope_y = (ex1 * dw2 - ex2 * dw1) / determinant
    offset = fw[:, 0] - slope_x * fx[:, 0] - slope_y * fy[:, 0]

    # rows whose centre (r + 0.5) lies within the face's y range
    first_row = np.clip(np.ceil(fy.min(axis=1) - 0.5), 0, side).astype(np.int64)
    last_row = np.clip(np.floor(fy.max(axis=1) - 0.5), -1, side - 1).astype(np.int64)
    rows_per_face = np.maximum(last_row - first_row + 1, 0)
    row_face = np.repeat(np.arange(len(fx)), rows_per_face)
    starts = np.repeat(np.cumsum(rows_per_face) - rows_per_face, rows_per_face)
    row = first_row[row_face] + np.arange(len(row_face)) - starts
    centre_y = row + 0.5

    # the columns where the row's centre line crosses the face's three edges
    left = np.full(len(row_face), np.inf)
    right = np.full(len(row_face), -np.inf)
    for a, b in ((0, 1), (1, 2), (2, 0)):
        ya, yb = fy[row_face, a], fy[row_face, b]
        xa, xb = fx[row_face, a], fx[row_face, b]
        crosses = (np.minimum(ya, yb) <= centre_y) & (centre_y <= np.maximum(ya, yb)) & (ya != yb)
        t = np.where(crosses, (centre_y - ya) / np.where(ya != yb, yb - ya, 1.0), 0.0)
        crossing = xa + t * (xb - xa)
        left = np.where(crosses, np.minimum(left, crossing), left)
        right = np.where(crosses, np.maximum(right, crossing), right)
    first_column = np.clip(np.ceil(left - 0.5), 0, side).astype(np.int64)
    last_column = np.clip(np.floor(right - 0.5), -1, side - 1).astype(np.int64)
    columns_per_row = np.maximum(last_column - first_column + 1, 0)
    pixel_row = np.repeat(np.arange(len(row_face)), columns_per_row)
    starts = np.repeat(np.cumsum(columns_per_row) - columns_per_row, columns_per_row)
    column = first_column[pixel_row] + np.arange(len(pixel_row)) - starts
    face = row_face[pixel_row]
    nearness = slope_x[face] * (column + 0.5) + slope_y[face] * centre_y[pixel_row] + offset[face]
    return row[pixel_row] * side + column, face_ids[face], nearness


# --- many meshes into a folder of renders ---------------------------------------------------------------


@dataclass
class RenderSummary:
    """What `render_meshes` did: shapes rendered now, skipped as already rendered, and failed (name, reason)."""

    output: Path
    done: int
    skipped: int
    failed: list[tuple[str, str]]


def view_file(index: int) -> str:
    """The file name of a shape's view `index`."""
    return f"view_{index:02d}.png"


def render_shape(path: Path, config: RenderConfig) -> tuple[list[np.ndarray], dict[str, Any]]:
    """All views of one mesh file and its cameras.json (the normalization relates them to the mesh)."""
    from secad.data import geometry
    from secad.data.mesh import load_mesh
    from secad.data.shape import shape_seed

    mesh = load_mesh(path, warn_open=False)
    normalized, center, scale = geometry.normalized_copy(mesh)
    cameras = draw_cameras(shape_seed(path.stem, config.seed), config)
    rendered = [render(normalized.vertices, normalized.faces, camera, config) for camera in cameras]
    sidecar = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "name": path.stem,
        "mesh": str(path),
        "normalization": {"center": [float(v) for v in center], "scale": float(scale)},
        "config": config.to_dict(),
        "views": [{"file": view_file(index), **camera.to_dict(), **intrinsics}
                  for index, (camera, (_, intrinsics)) in enumerate(zip(cameras, rendered, strict=True))],
    }
    return [image for image, _ in rendered], sidecar


def _render_into(path: Path, folder: Path, config: RenderConfig) -> None:
    from PIL import Image

    images, sidecar = render_shape(path, config)
    with atomic_directory(folder) as temporary:
        for index, image in enumerate(images):
            Image.fromarray(image, mode="L").save(temporary / view_file(index))
        (temporary / CAMERAS_FILE).write_text(json.dumps(sidecar, indent=1) + "\n")


def read_cameras(folder: str | Path) -> dict[str, Any]:
    """A shape's cameras.json, checked; InputError naming it otherwise."""
    path = Path(folder) / CAMERAS_FILE
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError as error:
        raise InputError(path, "no such file: not a folder of renders") from error
    except (OSError, ValueError) as error:
        raise InputError(path, f"unreadable ({error})") from error
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise InputError(path, f"not a {FORMAT} file")
    if data.get("format_version") != FORMAT_VERSION:
        raise InputError(path, f"unsupported format version {data.get('format_version')!r}")
    views = data.get("views")
    if not isinstance(views, list) or not views or not all(isinstance(view, dict) and "file" in view
                                                           for view in views):
        raise InputError(path, "lists no views")
    return data


def render_meshes(
    inputs: Iterable[str | Path],
    output: str | Path,
    config: RenderConfig | None = None,
    *,
    workers: int = 1,
    resume: bool = False,
    progress: bool = True,
) -> RenderSummary:
    """Render every mesh of `inputs` (files or folders) into `output/<name>/` (view_KK.png and
    cameras.json). Each shape's folder appears complete or not at all; with `resume`, shapes already
    rendered with the same config are skipped. Meshes that cannot be read are listed and the run goes on."""
    from tqdm import tqdm

    from secad.data.mesh import find_shape_files

    config = config or RenderConfig()
    output = Path(output)
    files, problems = find_shape_files(list(inputs))
    if not files:
        reasons = "; ".join(f"{path}: {reason}" for path, reason in problems) or "no inputs"
        raise InputError(output, f"nothing to render ({reasons})")
    stems: dict[str, Path] = {}
    for path in files:
        if path.stem in stems:
            raise InputError(path, f"has the same name as {stems[path.stem]}; renders are kept by name")
        stems[path.stem] = path
    if output.exists() and not output.is_dir():
        raise OutputError(output, "is a file, not a folder")
    existing = sorted(p for p in output.iterdir() if (p / CAMERAS_FILE).is_file()) if output.is_dir() else []
    if existing and not resume:
        raise OutputError(output, f"already holds renders of {len(existing)} shapes; --resume continues them")
    todo, skipped = [], 0
    for path in files:
        folder = output / path.stem
        if resume and (folder / CAMERAS_FILE).is_file():
            if read_cameras(folder).get("config") != config.to_dict():
                raise InputError(folder, "was rendered with other settings than this run's")
            skipped += 1
        else:
            todo.append(path)
    failed = [(str(path), reason) for path, reason in problems]
    unreadable = len(failed)
    bar = tqdm(total=len(todo), desc="render", unit="shape", disable=not progress)
    try:
        if workers <= 1:
            for path in todo:
                failed.extend(_attempt(path, output, config))
                bar.update(1)
        else:
            with ProcessPoolExecutor(max_workers=workers) as pool:
                futures = [pool.submit(_attempt, path, output, config) for path in todo]
                for future in as_completed(futures):
                    failed.extend(future.result())
                    bar.update(1)
    finally:
        bar.close()
    return RenderSummary(output, len(todo) - (len(failed) - unreadable), skipped, failed)


def _attempt(path: Path, output: Path, config: RenderConfig) -> list[tuple[str, str]]:
    try:
        _render_into(path, output / path.stem, config)
    except InputError as error:
        return [(str(path), error.problem)]
    return []
