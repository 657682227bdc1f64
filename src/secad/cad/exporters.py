"""Files of a conversion: STEP, STL, per-primitive coloured GLB, and the marching-cubes mesh of the
learned field. Every file goes through secad.atomic, so it is whole or absent."""

from __future__ import annotations

import colorsys
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from secad.atomic import OutputError, atomic_path

OccupancyField = Callable[[np.ndarray], np.ndarray]


def primitive_colour(index: int) -> tuple[int, int, int, int]:
    """A distinct, stable RGBA colour per cylinder index (golden-angle hues)."""
    hue = (index * 0.618033988749895) % 1.0
    red, green, blue = colorsys.hsv_to_rgb(hue, 0.65, 0.92)
    return int(red * 255), int(green * 255), int(blue * 255), 255


# How far the volume of a written STEP file may differ from the solid's before the file counts as broken
# (both by OpenCascade's exact integration, which agrees with itself far closer than this).
STEP_VOLUME_TOLERANCE = 0.05


def write_step(shape: Any, path: str | os.PathLike[str]) -> None:
    """The TopoDS shape as STEP (AP214 through build123d)."""
    import build123d

    from secad.cad.brep import signed_volume, step_needs_reversing, step_signed_volume
    from secad.cad.program import as_build123d

    with atomic_path(path, suffix=".step") as temporary:
        for attempt in (shape, shape.Reversed()):
            try:
                written = build123d.export_step(as_build123d(attempt), str(temporary))
            except RuntimeError as error:  # OpenCascade's writer says only "Failed to write STEP file"
                raise OutputError(path, f"could not write the STEP file ({error})") from error
            if written is False:
                raise OutputError(path, "could not write the STEP file (OpenCascade's writer failed)")
            if not step_needs_reversing(shape, str(temporary)):
                break
        # OpenCascade's writer can also turn a solid that BRepCheck passes into one that reads back as
        # another (val 27682_04277f62_0011 from a wrongly glued union: 50.0 written, -3.8 read back);
        # such a file must not be handed out as the model.
        expected, read_back = signed_volume(shape), step_signed_volume(str(temporary))
        if abs(abs(read_back) - abs(expected)) > STEP_VOLUME_TOLERANCE * abs(expected):
            raise OutputError(
                path, f"the STEP file reads back as a different solid (volume {read_back:.4g}, written {expected:.4g})"
            )


def tessellate(shape: Any, tolerance: float, angular_tolerance: float = 0.2) -> Any:
    """A trimesh of the shape's triangulation."""
    import trimesh

    from secad.cad.program import as_build123d
    from secad.errors import SecadError

    try:
        vertices, triangles = as_build123d(shape).tessellate(tolerance, angular_tolerance)
    except AttributeError as error:
        # OpenCascade's mesher can leave a face without triangles, and build123d then fails on the
        # None triangulation (val 134027_a6a95d00_0004 from the step-3,333 weights; other deflections,
        # from a quarter to twice this one, did not mesh it either)
        # a SecadError so that `secad` reports it as a message and a non-zero exit, not a traceback
        raise SecadError(f"OpenCascade could not triangulate the solid for the STL ({error})") from error
    points = np.array([[v.X, v.Y, v.Z] for v in vertices], dtype=np.float64)
    return trimesh.Trimesh(points, np.asarray(triangles, dtype=np.int64), process=True)


def write_stl(shape: Any, path: str | os.PathLike[str], tolerance: float) -> None:
    mesh = tessellate(shape, tolerance)
    with atomic_path(path, suffix=".stl") as temporary:
        mesh.export(temporary, file_type="stl")


def write_glb(cylinder_shapes: dict[int, Any], path: str | os.PathLike[str], tolerance: float) -> None:
    """One node per cylinder, named `cylinder_<index>`, each in its own colour, so a viewer can show,
    hide and tell apart the primitives."""
    import trimesh

    scene = trimesh.Scene()
    for index, shape in sorted(cylinder_shapes.items()):
        mesh = tessellate(shape, tolerance)
        colour = primitive_colour(index)
        mesh.visual = trimesh.visual.ColorVisuals(mesh, face_colors=np.tile(colour, (len(mesh.faces), 1)))
        scene.add_geometry(mesh, node_name=f"cylinder_{index}", geom_name=f"cylinder_{index}")
    with atomic_path(path, suffix=".glb") as temporary:
        scene.export(temporary, file_type="glb")


def occupancy_grid(occupancy: OccupancyField, resolution: int, chunk: int = 1 << 18) -> np.ndarray:
    """The field at the centres of a resolution^3 grid over [-0.5, 0.5]^3, indexed [i, j, k] = x, y, z,
    evaluated `chunk` points at a time so memory stays bounded."""
    steps = (np.arange(resolution) + 0.5) / resolution - 0.5
    values = np.empty(resolution**3, dtype=np.float32)
    flat_index = np.arange(resolution**3)
    for begin in range(0, resolution**3, chunk):
        index = flat_index[begin : begin + chunk]
        i, rest = np.divmod(index, resolution * resolution)
        j, k = np.divmod(rest, resolution)
        points = np.stack([steps[i], steps[j], steps[k]], axis=1)
        values[begin : begin + chunk] = np.asarray(occupancy(points), dtype=np.float32).reshape(-1)
    return values.reshape(resolution, resolution, resolution)


def sketch_grid_occupancy(
    boxes: list[tuple[np.ndarray, np.ndarray, float, Any]], eta: float, phi: float
) -> OccupancyField:
    """The network's union occupancy (paper eqs. 3-5) computed from each cylinder's sampled sketch
    grid instead of its MLP: the sketch SDF is bilinearly interpolated from the grid, which costs no
    network evaluation, so a 256^3 marching-cubes grid takes seconds instead of an hour on a CPU.
    `boxes` holds per cylinder (quaternion, centre, half height, SketchGrid)."""
    import torch
    from scipy.ndimage import map_coordinates

    # The model's own formulas, so that mc.obj cannot drift from what the network computes.
    from secad.model.extrusion import extrusion_sdf, occupancy_from_sdf, union_occupancy
    from secad.shape_field import world_to_box

    def occupancy(points: np.ndarray) -> np.ndarray:
        per_cylinder = []
        for quaternion, center, half_height, grid in boxes:
            local = world_to_box(points, quaternion, center)
            cols_rows = (local[:, :2] - grid.origin) / grid.pixel - 0.5
            sketch = map_coordinates(grid.values, [cols_rows[:, 1], cols_rows[:, 0]], order=1, mode="nearest")
            sdf = extrusion_sdf(
                torch.from_numpy(sketch), torch.from_numpy(local[:, 2]), torch.tensor(float(half_height))
            )
            per_cylinder.append(occupancy_from_sdf(sdf, eta))
        with torch.no_grad():
            return union_occupancy(torch.stack(per_cylinder)[None], phi)[0].numpy()

    return occupancy


def marching_cubes_mesh(
    occupancy: OccupancyField | np.ndarray, resolution: int, level: float = 0.5, chunk: int = 1 << 18
) -> Any | None:
    """The level-0.5 surface of the occupancy (a field, or its `occupancy_grid`) in normalized
    coordinates (closed at the cube's faces), or None if the field never crosses the level."""
    import trimesh
    from skimage.measure import marching_cubes

    grid = occupancy if isinstance(occupancy, np.ndarray) else occupancy_grid(occupancy, resolution, chunk)
    if not (grid.min() < level < grid.max()):
        return None
    padded = np.pad(grid, 1, constant_values=0.0)  # closes the surface where the shape meets the cube
    vertices, faces, _, _ = marching_cubes(padded, level=level)
    vertices = (vertices - 1 + 0.5) / resolution - 0.5
    # marching cubes orients faces towards increasing values (inside); flip to point outward
    return trimesh.Trimesh(vertices, faces[:, ::-1], process=True)


def checked_occupancy_grid(
    fast: OccupancyField, exact: OccupancyField, resolution: int, samples: int = 2048, seed: int = 0
) -> tuple[np.ndarray, float]:
    """The fast field on the marching-cubes grid, and its largest deviation from the exact field on
    grid points near its level set and random ones (the check that the fast path is faithful)."""
    grid = occupancy_grid(fast, resolution)
    flat = grid.reshape(-1)
    generator = np.random.default_rng(seed)
    near = np.flatnonzero((flat > 0.05) & (flat < 0.95))
    chosen = np.concatenate(
        [
            generator.choice(near, min(samples, len(near)), replace=False) if len(near) else near,
            generator.choice(len(flat), samples // 2, replace=False),
        ]
    )
    i, rest = np.divmod(chosen, resolution * resolution)
    j, k = np.divmod(rest, resolution)
    steps = (np.arange(resolution) + 0.5) / resolution - 0.5
    points = np.stack([steps[i], steps[j], steps[k]], axis=1)
    deviation = float(np.abs(np.asarray(exact(points), dtype=np.float64).reshape(-1) - flat[chosen]).max())
    return grid, deviation


def write_mesh(mesh: Any, path: str | os.PathLike[str]) -> None:
    suffix = Path(path).suffix
    with atomic_path(path, suffix=suffix) as temporary:
        mesh.export(temporary, file_type=suffix.lstrip("."))
