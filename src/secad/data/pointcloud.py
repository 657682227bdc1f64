"""Reading and writing point clouds: PLY without faces, XYZ/PTS/TXT, NPY/NPZ and LAS/LAZ.

A scan arrives as points, with or without normals. Every reader returns a `PointCloud` of float64
coordinates and, where the file holds them, per-point normals; every failure is an `InputError` that
names the file and the problem. Checking the content (enough points, finite, not flat) is the job of
`secad.data.scan`, which also cleans and normalizes the points.
"""

from __future__ import annotations

import io
import os
import re
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from secad.atomic import atomic_path
from secad.errors import InputError

TEXT_SUFFIXES = (".xyz", ".pts", ".txt")
ARRAY_SUFFIXES = (".npy", ".npz")
LAS_SUFFIXES = (".las", ".laz")
POINT_CLOUD_SUFFIXES = TEXT_SUFFIXES + ARRAY_SUFFIXES + LAS_SUFFIXES
# Searched for in folders: .txt is left out there (a folder of scans often holds notes and licences);
# a .txt file named on the command line is read as points.
FOLDER_POINT_CLOUD_SUFFIXES = tuple(s for s in POINT_CLOUD_SUFFIXES if s != ".txt")

# Names under which an NPZ file holds its arrays, in order of preference.
POINT_KEYS = ("points", "xyz", "positions", "position", "pos", "vertices", "coords", "pc", "point_cloud", "arr_0")
NORMAL_KEYS = ("normals", "normal", "nxyz", "vertex_normals")
# A column triple counts as normals when this share of its rows are unit vectors to this tolerance.
_UNIT_TOLERANCE = 0.02
_UNIT_SHARE = 0.99


@dataclass
class PointCloud:
    """Points as read from a file, in its own units."""

    points: np.ndarray  # float64 (N, 3)
    normals: np.ndarray | None  # float64 (N, 3) as given in the file, or None
    source_format: str  # "ply", "xyz", "pts", "txt", "npy", "npz", "las", "laz"


def ply_holds_points_only(path: Path) -> bool:
    """Whether a PLY header is whole and declares vertices but no (or no non-empty) face element."""
    with open(path, "rb") as handle:
        head = handle.read(65536)
    end = head.find(b"end_header")
    if not head.startswith(b"ply") or end < 0:
        return False  # not a readable header: the mesh reader says what is wrong
    vertices = faces = False
    for line in head[:end].splitlines():
        words = line.split()
        if len(words) == 3 and words[0] == b"element":
            count = int(words[2]) if words[2].isdigit() else 1
            vertices |= words[1] == b"vertex" and count > 0
            faces |= words[1] in (b"face", b"tristrips") and count > 0
    return vertices and not faces


def is_point_cloud_file(path: str | os.PathLike[str]) -> bool:
    """A file that holds points rather than a surface: a point-cloud suffix, or a PLY without faces."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix in POINT_CLOUD_SUFFIXES:
        return True
    return suffix == ".ply" and path.is_file() and ply_holds_points_only(path)


def read_point_cloud(path: str | os.PathLike[str]) -> PointCloud:
    """Read the points (and normals, where the file holds them) of a point-cloud file.

    Raises `InputError` for a missing, empty, truncated or unreadable file and for one whose layout
    is not points.
    """
    path = Path(path)
    if not path.exists():
        raise InputError(path, "no such file")
    if not path.is_file():
        raise InputError(path, "not a file")
    if path.stat().st_size == 0:
        raise InputError(path, "file is empty")
    suffix = path.suffix.lower()
    if suffix == ".ply":
        points, normals = _read_ply(path)
    elif suffix in TEXT_SUFFIXES:
        points, normals = _read_text(path)
    elif suffix == ".npy":
        points, normals = _split_columns(_read_npy(path), path, "the array")
    elif suffix == ".npz":
        points, normals = _read_npz(path)
    elif suffix in LAS_SUFFIXES:
        points, normals = _read_las(path)
    else:
        raise InputError(path, f"unsupported point-cloud type '{suffix}' (use .ply, {', '.join(POINT_CLOUD_SUFFIXES)})")
    normals = None if normals is None else np.asarray(normals, dtype=np.float64)
    return PointCloud(np.asarray(points, dtype=np.float64), normals, suffix[1:])


# ---------------------------------------------------------------------------------------------
# PLY


def check_ascii_ply_length(path: Path) -> None:
    """An ASCII PLY header counts its elements, one per line; trimesh reads fewer lines without a word.

    A header whose counts the file cannot hold (a transfer cut off, or a hostile 10^12) is refused here,
    before any reader sizes an array by it.
    """
    with open(path, "rb") as handle:
        head = handle.read(65536)
    end = head.find(b"end_header")
    if not head.startswith(b"ply") or end < 0 or b"format ascii" not in head[:end]:
        return  # binary PLY: trimesh checks the length itself
    claimed = 0
    for line in head[:end].splitlines():
        words = line.split()
        if len(words) == 3 and words[0] == b"element" and words[2].isdigit():
            claimed += int(words[2])
    with open(path, "rb") as handle:
        handle.seek(head.index(b"\n", end) + 1 if b"\n" in head[end:] else len(head))
        lines = sum(1 for line in handle if line.strip())
    if lines < claimed:
        raise InputError(path, f"truncated ASCII PLY (header says {claimed} elements, file holds {lines} lines)")


def _read_ply(path: Path) -> tuple[np.ndarray, np.ndarray | None]:
    import trimesh

    check_ascii_ply_length(path)
    try:
        loaded = trimesh.load(path, file_type="ply", process=False)
    except Exception as error:  # trimesh raises many types for corrupt files
        raise InputError(path, f"not a readable PLY point cloud ({error})") from error
    raw = getattr(loaded, "metadata", {}).get("_ply_raw", {}).get("vertex", {}).get("data")
    # trimesh keeps a binary PLY's vertices as a structured array, an ASCII one's as a dict of columns
    names = set(raw) if isinstance(raw, dict) else set(getattr(getattr(raw, "dtype", None), "names", None) or ())
    if not {"x", "y", "z"} <= names:
        raise InputError(path, "PLY file has no vertex element with x, y and z")
    points = np.stack([np.asarray(raw[name]).reshape(-1) for name in ("x", "y", "z")], axis=1)
    normals = None
    for triple in (("nx", "ny", "nz"), ("normal_x", "normal_y", "normal_z")):
        if set(triple) <= names:
            normals = np.stack([np.asarray(raw[name]).reshape(-1) for name in triple], axis=1)
            break
    return points, normals


# ---------------------------------------------------------------------------------------------
# Text: x y z [more columns] per line


_COMMENT = re.compile(rb"^\s*(#|//|%|;)")


def _read_text(path: Path) -> tuple[np.ndarray, np.ndarray | None]:
    """x y z per line, then optional columns: normals, intensity, colours (spaces, tabs or commas).

    A first line holding one integer is a PTS point count and must match the lines that follow; a
    first line of words is a column header and is skipped. Normals are the first column triple
    after x y z whose rows are unit vectors (so x y z nx ny nz, x y z i r g b nx ny nz and the like
    are read; x y z r g b are colours, not normals).
    """
    data = path.read_bytes()
    if b"\x00" in data[:4096]:
        raise InputError(path, "not a point-cloud text file (binary data)")
    lines = [line for line in data.splitlines() if line.strip() and not _COMMENT.match(line)]
    if not lines:
        raise InputError(path, "text file holds no points")
    claimed = None
    first = lines[0].replace(b",", b" ").split()
    if len(first) == 1 and first[0].isdigit():
        claimed = int(first[0])
        lines = lines[1:]
    elif lines and not _is_number(first[0]):
        lines = lines[1:]  # a column header such as "x y z nx ny nz"
    if not lines:
        raise InputError(path, "text file holds no points")
    for number, line in enumerate(lines[:5]):
        if not all(_is_number(word) for word in line.replace(b",", b" ").split()):
            text = line[:40].decode("utf-8", "replace")
            raise InputError(path, f"not a point cloud: data line {number + 1} ({text!r}) is not numbers")
    widths = [len(line.replace(b",", b" ").split()) for line in lines]
    width = max(set(widths), key=widths.count)
    bad = [index for index, count in enumerate(widths) if count != width]
    if width < 3:
        raise InputError(path, f"not a point cloud: lines hold {width} numbers, x y z needs 3")
    if bad == [len(lines) - 1]:
        raise InputError(path, f"truncated: the last line holds {widths[-1]} of the {width} values of the others")
    if bad:
        raise InputError(path, f"malformed: {len(bad)} lines do not hold {width} values like the others "
                               f"(the first is data line {bad[0] + 1})")
    try:
        table = np.loadtxt(io.BytesIO(b"\n".join(lines).replace(b",", b" ")), dtype=np.float64, ndmin=2)
    except ValueError as error:
        raise InputError(path, f"not a point cloud: a line is not numbers ({error})") from error
    if claimed is not None and claimed != len(table):
        raise InputError(path, f"truncated or malformed: the count line says {claimed} points, "
                               f"the file holds {len(table)}")
    return table[:, :3], _normal_columns(table)


def _is_number(word: bytes) -> bool:
    try:
        float(word)
    except ValueError:
        return False
    return True


def _normal_columns(table: np.ndarray) -> np.ndarray | None:
    for start in range(3, table.shape[1] - 2):
        triple = table[:, start:start + 3]
        lengths = np.linalg.norm(triple, axis=1)
        if np.mean(np.abs(lengths - 1.0) <= _UNIT_TOLERANCE) >= _UNIT_SHARE:
            return triple
    return None


# ---------------------------------------------------------------------------------------------
# NumPy arrays


def _check_array(array: np.ndarray, path: Path, what: str) -> np.ndarray:
    if array.dtype.kind not in "biuf":
        raise InputError(path, f"{what} has dtype {array.dtype}, expected numbers")
    if array.ndim != 2 or array.shape[1] not in (3, 6):
        raise InputError(path, f"{what} has shape {array.shape}, expected (N, 3) points or (N, 6) points and normals")
    return array


def _split_columns(array: np.ndarray, path: Path, what: str) -> tuple[np.ndarray, np.ndarray | None]:
    array = _check_array(array, path, what).astype(np.float64)
    return array[:, :3], (array[:, 3:6] if array.shape[1] == 6 else None)


def _npy_header(handle) -> tuple[tuple[int, ...], np.dtype]:  # noqa: ANN001 (a binary file object)
    """Shape and dtype from an .npy header, leaving the handle at the start of the data."""
    version = np.lib.format.read_magic(handle)
    if version == (1, 0):
        shape, _, dtype = np.lib.format.read_array_header_1_0(handle)
    else:
        shape, _, dtype = np.lib.format.read_array_header_2_0(handle)
    return shape, dtype


def _read_npy(path: Path) -> np.ndarray:
    """An .npy array, its header checked against the file size before anything is allocated."""
    size = path.stat().st_size
    try:
        with open(path, "rb") as handle:
            shape, dtype = _npy_header(handle)
            offset = handle.tell()
    except Exception as error:  # numpy raises ValueError and others for a bad header
        raise InputError(path, f"not a readable NPY file ({error})") from error
    if dtype.hasobject:
        raise InputError(path, "NPY file holds Python objects, not numbers")
    needed = int(np.prod(shape, dtype=np.float64) * dtype.itemsize)
    if size - offset < needed:
        raise InputError(path, f"truncated NPY file (header says shape {shape}, {needed} bytes of data; "
                               f"the file holds {size - offset})")
    try:
        return np.load(path, allow_pickle=False)
    except Exception as error:
        raise InputError(path, f"not a readable NPY file ({error})") from error


def _read_npz(path: Path) -> tuple[np.ndarray, np.ndarray | None]:
    try:
        archive = zipfile.ZipFile(path)
        members = {Path(info.filename).stem: info for info in archive.infolist() if info.filename.endswith(".npy")}
    except (zipfile.BadZipFile, OSError) as error:
        raise InputError(path, f"not a readable NPZ file ({error})") from error
    with archive:
        if not members:
            raise InputError(path, "NPZ file holds no arrays")
        point_key = next((key for key in POINT_KEYS if key in members), None)
        if point_key is None:
            if len(members) != 1:
                raise InputError(path, f"NPZ file has no points array (named one of {', '.join(POINT_KEYS[:4])}; "
                                       f"it holds {', '.join(sorted(members))})")
            point_key = next(iter(members))
        normal_key = next((key for key in NORMAL_KEYS if key in members), None)
        points = _npz_member(archive, members[point_key], path)
        if normal_key is None:
            return _split_columns(points, path, f"array '{point_key}'")
        normals = _npz_member(archive, members[normal_key], path)
        points = _check_array(points, path, f"array '{point_key}'")[:, :3]
        normals = _check_array(normals, path, f"array '{normal_key}'")[:, :3]
        if len(normals) != len(points):
            raise InputError(path, f"'{normal_key}' holds {len(normals)} rows for {len(points)} points")
        return points.astype(np.float64), normals.astype(np.float64)


def _npz_member(archive: zipfile.ZipFile, info: zipfile.ZipInfo, path: Path) -> np.ndarray:
    try:
        with archive.open(info) as handle:
            shape, dtype = _npy_header(handle)
            if dtype.hasobject:
                raise InputError(path, f"'{info.filename}' holds Python objects, not numbers")
            needed = int(np.prod(shape, dtype=np.float64) * dtype.itemsize)
            if info.file_size < needed:
                raise InputError(path, f"truncated NPZ file ('{info.filename}' says shape {shape}, "
                                       f"{needed} bytes; it holds {info.file_size})")
        with archive.open(info) as handle:
            return np.lib.format.read_array(handle, allow_pickle=False)
    except InputError:
        raise
    except Exception as error:  # zlib, zipfile and numpy errors of a damaged member
        raise InputError(path, f"not a readable NPZ file ({type(error).__name__}: {error})") from error


# ---------------------------------------------------------------------------------------------
# LAS / LAZ


def _read_las(path: Path) -> tuple[np.ndarray, np.ndarray | None]:
    try:
        import laspy
    except ImportError as error:
        raise InputError(path, "reading LAS/LAZ needs the laspy package (pip install 'laspy[lazrs]')") from error
    try:
        data = laspy.read(path)
    except Exception as error:  # laspy raises its own and OS errors for damaged files
        message = str(error)
        if "backend" in message.lower() or "lazrs" in message.lower() or "laszip" in message.lower():
            problem = f"reading LAZ needs a LAZ backend (pip install 'laspy[lazrs]'): {message}"
        else:
            problem = f"not a readable {path.suffix[1:].upper()} file ({type(error).__name__}: {message})"
        raise InputError(path, problem) from error
    claimed = int(data.header.point_count)
    points = np.stack([np.asarray(data.x), np.asarray(data.y), np.asarray(data.z)], axis=1).astype(np.float64)
    if len(points) < claimed:
        raise InputError(path, f"truncated {path.suffix[1:].upper()} file (header says {claimed} points, "
                               f"it holds {len(points)})")
    names = set(data.point_format.dimension_names)
    normals = None
    for triple in (("nx", "ny", "nz"), ("normal_x", "normal_y", "normal_z"), ("NormalX", "NormalY", "NormalZ")):
        if set(triple) <= names:
            normals = np.stack([np.asarray(data[name], dtype=np.float64) for name in triple], axis=1)
            break
    return points, normals


# ---------------------------------------------------------------------------------------------
# Writers


def write_ply(path: str | os.PathLike[str], points: np.ndarray, normals: np.ndarray | None = None) -> None:
    """A binary little-endian PLY of float32 vertices (with nx ny nz when normals are given), atomically."""
    points = np.asarray(points, dtype=np.float64)
    fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
    if normals is not None:
        fields += [("nx", "<f4"), ("ny", "<f4"), ("nz", "<f4")]
    table = np.empty(len(points), dtype=fields)
    for axis, name in enumerate("xyz"):
        table[name] = points[:, axis]
        if normals is not None:
            table[f"n{name}"] = np.asarray(normals)[:, axis]
    header = ["ply", "format binary_little_endian 1.0", f"element vertex {len(points)}"]
    header += [f"property float {name}" for name, _ in fields]
    header.append("end_header")
    with atomic_path(path, suffix=".ply") as temporary, open(temporary, "wb") as handle:
        handle.write(("\n".join(header) + "\n").encode("ascii"))
        handle.write(table.tobytes())


def write_xyz(path: str | os.PathLike[str], points: np.ndarray, normals: np.ndarray | None = None) -> None:
    """x y z [nx ny nz] per line, atomically."""
    table = np.asarray(points, dtype=np.float64)
    if normals is not None:
        table = np.concatenate([table, np.asarray(normals, dtype=np.float64)], axis=1)
    with atomic_path(path, suffix=Path(path).suffix) as temporary:
        np.savetxt(temporary, table, fmt="%.7g")
