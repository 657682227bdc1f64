"""The solid's files: STEP, STL, a per-primitive coloured GLB, and any trimesh mesh. Every file goes
through secad.atomic, so it is whole or absent."""

from __future__ import annotations

import colorsys
import errno
import os
from pathlib import Path
from typing import Any

import numpy as np

from secad.atomic import atomic_path
from secad.errors import OutputError, SecadError


def primitive_colour(index: int) -> tuple[int, int, int, int]:
    """A distinct, stable RGBA colour per cylinder index (golden-angle hues)."""
    hue = (index * 0.618033988749895) % 1.0
    red, green, blue = colorsys.hsv_to_rgb(hue, 0.65, 0.92)
    return int(red * 255), int(green * 255), int(blue * 255), 255


# How far the volume of a written STEP file may differ from the solid's before the file counts as broken
# (both by OpenCascade's exact integration, which agrees with itself far closer than this).
STEP_VOLUME_TOLERANCE = 0.05


def _write_failure(written: Path, error: Exception | None) -> str:
    """Why OpenCascade's STEP writer failed on `written`: it reports only that it did, so the reasons
    an operating system gives for a short write are checked here (the process's file size limit, a
    full file system)."""
    import resource

    size = written.stat().st_size if written.exists() else 0
    limit = resource.getrlimit(resource.RLIMIT_FSIZE)[0]
    if limit != resource.RLIM_INFINITY and size >= limit:
        return f"{os.strerror(errno.EFBIG)}: the file size limit is {limit} bytes"
    if os.statvfs(written.parent).f_bavail == 0:
        return os.strerror(errno.ENOSPC)
    return str(error) if error is not None else "OpenCascade's writer failed"


def write_step(shape: Any, path: str | os.PathLike[str]) -> None:
    """The TopoDS shape as STEP (AP214 through build123d)."""
    import build123d

    from secad.cad.brep import signed_volume, step_reads_inside_out, step_signed_volume
    from secad.cad.solid import as_build123d

    expected = signed_volume(shape)
    with atomic_path(path, suffix=".step") as temporary:
        for attempt in (shape, shape.Reversed()):
            try:
                written = build123d.export_step(as_build123d(attempt), str(temporary))
            except RuntimeError as error:
                reason = _write_failure(temporary, error)
                raise OutputError(path, f"could not write the STEP file ({reason})") from error
            if written is False:
                raise OutputError(path, f"could not write the STEP file ({_write_failure(temporary, None)})")
            # read back once, for both checks (a large part's STEP takes seconds to read)
            read_back = step_signed_volume(str(temporary))
            if not step_reads_inside_out(expected, read_back):
                break
        # OpenCascade's writer can also turn a solid that BRepCheck passes into one that reads back as
        # another (a wrongly glued union can read back with a volume of the other sign); such a file
        # must not be handed out as the model.
        if abs(abs(read_back) - abs(expected)) > STEP_VOLUME_TOLERANCE * abs(expected):
            raise OutputError(
                path, f"the STEP file reads back as a different solid (volume {read_back:.4g}, written {expected:.4g})"
            )


_FINER_DEFLECTIONS = 4  # halvings of the chordal tolerance tried where a face or an edge is left open


def tessellate(shape: Any, tolerance: float, angular_tolerance: float = 0.2) -> Any:
    """A trimesh of the shape's triangulation, at the chordal `tolerance` or, where OpenCascade's mesher
    leaves a face without triangles or two faces' triangles apart along an edge they share (small
    faces between nearly coincident walls), at the first of a few finer ones that fills every face and
    closes every edge; where none closes every edge, the one with the fewest open edges."""
    import trimesh
    from OCP.BRepMesh import BRepMesh_IncrementalMesh
    from OCP.BRepTools import BRepTools
    from trimesh.grouping import group_rows

    from secad.cad.solid import as_build123d

    deflections = [tolerance / 2**halving for halving in range(_FINER_DEFLECTIONS + 1)]
    failure: AttributeError | None = None
    best: tuple[int, Any] | None = None
    for deflection in deflections:
        try:
            # meshed first with an absolute deflection, as the solid's meshability check meshes it:
            # build123d's own meshing is relative to each edge and can leave a face without triangles
            BRepTools.Clean_s(shape)
            BRepMesh_IncrementalMesh(shape, deflection, False, angular_tolerance, True)
            vertices, triangles = as_build123d(shape).tessellate(deflection, angular_tolerance)
        except AttributeError as error:
            # build123d fails on the None triangulation of a face the mesher left empty; a face that
            # one deflection leaves empty, a finer one can fill
            failure = error
            continue
        points = np.array([[v.X, v.Y, v.Z] for v in vertices], dtype=np.float64)
        mesh = trimesh.Trimesh(points, np.asarray(triangles, dtype=np.int64), process=True)
        open_edges = len(group_rows(mesh.edges_sorted, require_count=1))
        if best is None or open_edges < best[0]:
            best = (open_edges, mesh)
        if open_edges == 0:
            break
    if best is None:
        # A SecadError, so that `secad` reports it as a message and a non-zero exit, not a traceback.
        raise SecadError(f"OpenCascade could not triangulate the solid for the STL at chordal tolerances "
                         f"{deflections[-1]:.3g} to {tolerance:.3g} ({failure})") from failure
    return best[1]


def write_stl(shape: Any, path: str | os.PathLike[str], tolerance: float) -> None:
    """The shape's triangulation (chordal `tolerance`) as a binary STL."""
    mesh = tessellate(shape, tolerance)
    with atomic_path(path, suffix=".stl") as temporary:
        mesh.export(temporary, file_type="stl")


def write_glb(
    cylinder_shapes: dict[int, Any], path: str | os.PathLike[str], tolerance: float, solid: Any = None
) -> list[int]:
    """One node per cylinder, named `cylinder_<index>`, each in its own colour, so a viewer can show,
    hide and tell apart the primitives. Returns the cylinders left out: those whose part (cut by the
    tools as the solid is, but not checked as the solid is) OpenCascade cannot triangulate. Where no
    part is left to show, the `solid` is shown whole, as one node named `model`."""
    import trimesh

    scene = trimesh.Scene()
    left_out = []
    for index, shape in sorted(cylinder_shapes.items()):
        try:
            mesh = tessellate(shape, tolerance)
        except SecadError:
            left_out.append(index)
            continue
        colour = primitive_colour(index)
        mesh.visual = trimesh.visual.ColorVisuals(mesh, face_colors=np.tile(colour, (len(mesh.faces), 1)))
        scene.add_geometry(mesh, node_name=f"cylinder_{index}", geom_name=f"cylinder_{index}")
    if scene.is_empty and solid is not None:  # a GLB holds at least one mesh
        scene.add_geometry(tessellate(solid, tolerance), node_name="model", geom_name="model")
    with atomic_path(path, suffix=".glb") as temporary:
        scene.export(temporary, file_type="glb")
    return left_out


def write_mesh(mesh: Any, path: str | os.PathLike[str]) -> None:
    """A trimesh mesh in the format its suffix names (OBJ, STL, PLY, GLB, ...)."""
    suffix = Path(path).suffix
    with atomic_path(path, suffix=suffix) as temporary:
        mesh.export(temporary, file_type=suffix.lstrip("."))
