"""Reading shapes from disk into a checked triangle mesh.

Every failure names the file and the problem, so that a batch over thousands of real-world files can
list what went wrong with each one and go on.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path
from typing import Any

import numpy as np
import trimesh

from secad.data.pointcloud import (
    FOLDER_POINT_CLOUD_SUFFIXES,
    POINT_CLOUD_SUFFIXES,
    check_ascii_ply_length,
    is_point_cloud_file,
)
from secad.errors import InputError

log = logging.getLogger(__name__)

MESH_SUFFIXES = (".obj", ".stl", ".ply", ".off", ".glb", ".gltf")
STEP_SUFFIXES = (".step", ".stp")
SUPPORTED_SUFFIXES = MESH_SUFFIXES + STEP_SUFFIXES + POINT_CLOUD_SUFFIXES
# What a folder is searched for (point clouds' .txt is read only when named: folders hold notes too).
FOLDER_SUFFIXES = MESH_SUFFIXES + STEP_SUFFIXES + FOLDER_POINT_CLOUD_SUFFIXES

# Relative to the largest extent: below these a mesh is flat or has no volume to reconstruct.
_MIN_RELATIVE_EXTENT = 1e-6
_MIN_RELATIVE_VOLUME = 1e-9


def is_shape_file(path: Path) -> bool:
    """Whether the file's suffix is one `load_mesh` reads."""
    return path.is_file() and path.suffix.lower() in FOLDER_SUFFIXES


def find_shape_files(inputs: list[str | os.PathLike[str]]) -> tuple[list[Path], list[tuple[Path, str]]]:
    """Expand files and folders (searched recursively) into shape files, and the inputs that are not.

    A named file is kept whatever its suffix, so that a wrong file gets a clear error from the reader
    rather than being skipped in silence. Returns (files, problems) where each problem is a missing
    path or a folder without any shape file, with the reason.
    """
    found: list[Path] = []
    problems: list[tuple[Path, str]] = []
    for item in inputs:
        path = Path(item)
        if path.is_dir():
            inside = sorted(p for p in path.rglob("*") if is_shape_file(p))
            if inside:
                found.extend(inside)
            else:
                problems.append((path, f"folder holds no shape files ({', '.join(FOLDER_SUFFIXES)})"))
        elif path.exists():
            found.append(path)
        else:
            problems.append((path, "no such file or folder"))
    return found, problems


def read_step(path: str | os.PathLike[str]) -> Any:
    """The shape of a STEP file (a build123d Shape), or InputError when it cannot be read."""
    from build123d import import_step

    try:
        return import_step(str(path))
    except Exception as error:  # OCP raises a variety of types for unreadable files
        raise InputError(path, f"not a readable STEP file ({error})") from error


# halvings of the chordal tolerance tried where OpenCascade's mesher leaves a face of the solid empty
_STEP_FINER_DEFLECTIONS = 4


def _load_step(path: Path, tolerance: float, shape: Any = None) -> trimesh.Trimesh:
    """Tessellate a STEP file (or its shape, where the caller has read it already) through OpenCascade."""
    from OCP.BRepMesh import BRepMesh_IncrementalMesh
    from OCP.BRepTools import BRepTools

    if shape is None:
        shape = read_step(path)
    bounding_box = shape.bounding_box()
    extent = max(bounding_box.size.X, bounding_box.size.Y, bounding_box.size.Z)
    if not extent > 0:
        raise InputError(path, "STEP file holds no geometry")
    failure: AttributeError | None = None
    for halving in range(_STEP_FINER_DEFLECTIONS + 1):
        deflection = tolerance * extent / 2**halving
        try:
            # meshed first with an absolute deflection: build123d's own meshing is relative to each
            # edge, which can leave a face of a valid solid without triangles
            BRepTools.Clean_s(shape.wrapped)
            BRepMesh_IncrementalMesh(shape.wrapped, deflection, False, 0.2, True)
            vertices, triangles = shape.tessellate(deflection, 0.2)
            break
        except AttributeError as error:
            # OpenCascade's mesher can leave a face without triangles at one deflection and fill it at
            # a finer one; build123d fails on the None triangulation ('NoneType' object has no
            # attribute 'NbNodes')
            failure = error
    else:
        raise InputError(
            path, f"OpenCascade could not triangulate every face of the STEP solid ({failure})"
        ) from failure
    if not triangles:
        raise InputError(path, "STEP file holds no faces to tessellate")
    vertex_array = np.array([[v.X, v.Y, v.Z] for v in vertices], dtype=np.float64)
    return trimesh.Trimesh(vertex_array, np.asarray(triangles, dtype=np.int64), process=True)


def load_mesh(
    path: str | os.PathLike[str],
    step_tolerance: float = 1e-3,
    *,
    fix_orientation: bool = True,
    step_shape: Any = None,
    warn_open: bool = True,
) -> trimesh.Trimesh:
    """Load a mesh (OBJ, STL, PLY, OFF, GLB/GLTF) or a STEP solid as one checked triangle mesh.

    Raises `InputError` for a missing, empty, corrupt or degenerate input. `step_tolerance` is the
    chordal deviation of STEP tessellation relative to the largest extent (the shared data uses 0.1 %).
    An open mesh is kept with a warning (inside is then decided by the generalized winding number), unless
    `warn_open` is false: a caller that never asks what is inside (a renderer) has nothing to be warned of.
    With `fix_orientation`, a consistently wound mesh with inward normals (negative volume) is turned
    inside out with a warning; otherwise its winding number would be -1 inside and it would read as empty.
    `step_shape`: the STEP file's shape as `read_step` gave it, so that a caller who needs both reads the
    file once.
    """
    path = Path(path)
    if not path.exists():
        raise InputError(path, "no such file")
    if not path.is_file():
        raise InputError(path, "not a file")
    if path.stat().st_size == 0:
        raise InputError(path, "file is empty")
    suffix = path.suffix.lower()
    if suffix == ".stl":
        _check_binary_stl_length(path)
    elif suffix == ".ply":
        check_ascii_ply_length(path)
    if suffix in POINT_CLOUD_SUFFIXES:
        raise InputError(path, f"unsupported file type '{suffix}' for a mesh (it is read as a point cloud)")
    if suffix == ".ply" and is_point_cloud_file(path):
        raise InputError(path, "PLY file holds points without faces (a point cloud), not a mesh")
    if suffix in STEP_SUFFIXES:
        mesh = _load_step(path, step_tolerance, step_shape)
    elif suffix in MESH_SUFFIXES:
        try:
            # Unprocessed first: trimesh's clean-up would silently drop NaN vertices.
            loaded = trimesh.load(path, force="mesh", process=False)
        except Exception as error:  # trimesh raises many types for corrupt files
            raise InputError(path, f"not a readable {suffix[1:].upper()} mesh ({error})") from error
        if not isinstance(loaded, trimesh.Trimesh):
            raise InputError(path, "holds no triangle mesh")
        vertices, faces = np.asarray(loaded.vertices), np.asarray(loaded.faces)
        if len(vertices) and (vertices.ndim != 2 or vertices.shape[1] != 3):
            # a vertex line split in two reads as vertices of two coordinates
            count = vertices.shape[1] if vertices.ndim == 2 else "no row of"
            raise InputError(path, f"mesh vertices have {count} coordinates, not 3")
        if len(vertices) and not np.isfinite(vertices).all():
            raise InputError(path, "mesh has NaN or infinite vertex coordinates")
        if len(faces) and (faces.min() < 0 or faces.max() >= len(vertices)):
            raise InputError(path, "mesh faces refer to vertices that do not exist")
        try:
            mesh = loaded.process()
        except Exception as error:  # trimesh's clean-up can fail on broken connectivity
            raise InputError(path, f"mesh cannot be cleaned up ({type(error).__name__}: {error})") from error
    else:
        known = ", ".join(MESH_SUFFIXES + STEP_SUFFIXES)
        raise InputError(path, f"unsupported file type '{suffix}' (use one of {known}, or a point cloud)")
    check_mesh(mesh, path)
    if warn_open and not mesh.is_watertight:
        log.warning("%s: mesh is not watertight; inside and outside follow its generalized winding number", path)
    if fix_orientation and mesh.is_winding_consistent and float(mesh.volume) < 0:
        log.warning("%s: mesh normals point inwards; turned it inside out", path)
        mesh.invert()
    return mesh


def _check_binary_stl_length(path: Path) -> None:
    """A binary STL says how many triangles it holds; a shorter file was cut off in transfer."""
    size = path.stat().st_size
    with open(path, "rb") as handle:
        header = handle.read(84)
    if header[:5].lower() == b"solid" and b"facet" in path.read_bytes()[:4096].lower():
        return  # ASCII STL
    if len(header) < 84:
        raise InputError(path, f"truncated STL ({size} bytes, shorter than a binary STL header)")
    count = int.from_bytes(header[80:84], "little")
    expected = 84 + 50 * count
    if size < expected:
        raise InputError(path, f"truncated binary STL (header says {count} triangles, "
                               f"file holds {(size - 84) // 50})")


def check_mesh(mesh: trimesh.Trimesh, path: str | os.PathLike[str]) -> None:
    """Raise `InputError` unless the mesh has finite vertices, faces, extent and volume."""
    vertices = np.asarray(mesh.vertices)
    faces = np.asarray(mesh.faces)
    if len(faces) == 0 or len(vertices) == 0:
        raise InputError(path, "mesh has no faces")
    if not np.isfinite(vertices).all():
        raise InputError(path, "mesh has NaN or infinite vertex coordinates")
    if faces.min() < 0 or faces.max() >= len(vertices):
        raise InputError(path, "mesh faces refer to vertices that do not exist")
    extents = vertices.max(axis=0) - vertices.min(axis=0)
    largest = float(extents.max())
    if not largest > 0:
        raise InputError(path, "mesh has zero extent (all vertices coincide)")
    if float(extents.min()) <= _MIN_RELATIVE_EXTENT * largest:
        raise InputError(path, "mesh is flat (zero extent along one axis), so it encloses no volume")
    if float(mesh.area) <= 0:
        raise InputError(path, "mesh has zero surface area (degenerate triangles only)")
    if mesh.is_watertight and abs(float(mesh.volume)) <= _MIN_RELATIVE_VOLUME * largest**3:
        raise InputError(path, "mesh encloses zero volume")
