"""Reading shape datasets: SECAD's own HDF5 layout and the IM-NET / CAPRI-Net layout of the ABC data.

SECAD layout (written by `secad prepare`): `names` (N), `voxels` (N, R, R, R) uint8, `points` (N, P, 3),
`occupancy` (N, P), `surface_points` / `surface_normals` (N, S, 3), `center` (N, 3), `scale` (N).

IM-NET layout: `voxels` (N, 64, 64, 64, 1) and either `points_64` (N, P, 3) with `values_64` (N, P, 1)
or 4-column `points` (N, P, 4) holding x, y, z and the occupancy. Integer point coordinates are voxel
units on the 64^3 grid and are mapped to voxel centres in [-0.5, 0.5]^3; float ones are taken as they are.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from secad.data.shape import PreparedShape
from secad.errors import InputError

# Far beyond any real dataset (the paper uses 64^3 voxels and 16,384 points per shape). An HDF5 dataset
# that is declared but never written takes no space on disk, so a file of a few KB can claim terabytes;
# these bounds refuse it before a read tries to allocate that much.
MAX_RESOLUTION = 512
MAX_POINTS_PER_SHAPE = 1 << 24


@dataclass(frozen=True)
class Layout:
    """Where a dataset file keeps its arrays: SECAD's own layout or the IM-NET one."""

    kind: str  # "secad" or "imnet"
    count: int
    resolution: int
    points_key: str
    values_key: str | None  # None: occupancy is the 4th column of points_key


def _open(path: Path):  # noqa: ANN202 (h5py.File)
    import h5py

    if not path.exists():
        raise InputError(path, "no such file")
    if path.is_dir():
        raise InputError(path, "is a folder, not an HDF5 file")
    if path.stat().st_size == 0:
        raise InputError(path, "file is empty")
    try:
        return h5py.File(path, "r")
    except OSError as error:
        raise InputError(path, f"not a readable HDF5 file ({error})") from error


def _require(file, path: Path, key: str, ndim: int, kinds: str) -> None:  # noqa: ANN001
    if key not in file:
        raise InputError(path, f"HDF5 file has no '{key}' dataset")
    dataset = file[key]
    if not hasattr(dataset, "shape"):
        raise InputError(path, f"'{key}' is a group, not a dataset")
    if dataset.ndim != ndim:
        raise InputError(path, f"'{key}' has {dataset.ndim} dimensions {dataset.shape}, expected {ndim}")
    if dataset.dtype.kind not in kinds:
        raise InputError(path, f"'{key}' has dtype {dataset.dtype}, expected a numeric type")


def inspect_layout(file, path: Path) -> Layout:  # noqa: ANN001
    """Recognize and check the layout of an open HDF5 file; `InputError` when it is neither."""
    if "voxels" not in file:
        raise InputError(path, "HDF5 file has no 'voxels' dataset (neither SECAD nor IM-NET layout)")
    voxels = file["voxels"]
    if "occupancy" in file and "names" in file:
        _require(file, path, "voxels", 4, "biuf")
        _require(file, path, "points", 3, "f")
        _require(file, path, "occupancy", 2, "biuf")
        kind, points_key, values_key = "secad", "points", "occupancy"
        for key, ndim in (("surface_points", 3), ("surface_normals", 3), ("center", 2), ("scale", 1)):
            _require(file, path, key, ndim, "biuf")
    else:
        _require(file, path, "voxels", 5, "biuf")
        kind = "imnet"
        if "points_64" in file and "values_64" in file:
            points_key, values_key = "points_64", "values_64"
            _require(file, path, points_key, 3, "biuf")
            _require(file, path, values_key, 3, "biuf")
        elif "points" in file:
            points_key, values_key = "points", None
            _require(file, path, points_key, 3, "biuf")
            if file[points_key].shape[2] != 4:
                raise InputError(path, f"'points' has shape {file[points_key].shape}, expected (N, P, 4)")
        else:
            raise InputError(path, "IM-NET layout needs 'points_64' with 'values_64', or 4-column 'points'")
    count = voxels.shape[0]
    resolution = voxels.shape[1]
    if voxels.shape[1:4] != (resolution,) * 3:
        raise InputError(path, f"'voxels' has shape {voxels.shape}, expected a cubic grid per shape")
    if count == 0:
        raise InputError(path, "dataset holds no shapes")
    if resolution > MAX_RESOLUTION:
        raise InputError(path, f"'voxels' has a {resolution}^3 grid per shape, more than {MAX_RESOLUTION}^3")
    points = file[points_key]
    if points.shape[1] > MAX_POINTS_PER_SHAPE:
        raise InputError(
            path, f"'{points_key}' has {points.shape[1]} points per shape, more than {MAX_POINTS_PER_SHAPE}"
        )
    if points.shape[0] != count or (kind == "secad" and points.shape[2] != 3):
        raise InputError(path, f"'{points_key}' has shape {points.shape}, expected ({count}, P, 3)")
    if values_key is not None:
        values = file[values_key]
        if values.shape[0] != count or values.shape[1] != points.shape[1]:
            raise InputError(path, f"'{values_key}' has shape {values.shape}, expected ({count}, {points.shape[1]})")
    if kind == "secad":
        for key, width in (("surface_points", 3), ("surface_normals", 3), ("center", 3)):
            shape = file[key].shape
            if shape[0] != count or shape[-1] != width or (key != "center" and shape[1] > MAX_POINTS_PER_SHAPE):
                raise InputError(path, f"'{key}' has shape {shape}, which does not match {count} shapes")
        if file["names"].shape != (count,) or file["scale"].shape != (count,):
            raise InputError(path, "'names' and 'scale' must hold one entry per shape")
    return Layout(kind, count, resolution, points_key, values_key)


class ShapeFile:
    """Random access to the shapes of one dataset file, in either layout.

    The HDF5 handle is opened lazily and per process, so the object can be handed to DataLoader
    workers (h5py handles do not survive a fork).
    """

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        with _open(self.path) as file:
            self.layout = inspect_layout(file, self.path)
            if self.layout.kind == "secad":
                self.names = [_text(n) for n in file["names"][:]]
            else:
                self.names = [f"{self.path.stem}_{i:05d}" for i in range(self.layout.count)]
        self._file = None
        self._pid: int | None = None

    def __len__(self) -> int:
        return self.layout.count

    @property
    def file(self):  # noqa: ANN201
        """The open HDF5 file."""
        if self._file is None or self._pid != os.getpid():
            self._file = _open(self.path)
            self._pid = os.getpid()
        return self._file

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        state["_file"] = None
        return state

    def index_of(self, name: str) -> int:
        """The position of the entry named `name`."""
        try:
            return self.names.index(name)
        except ValueError:
            raise InputError(self.path, f"no shape named '{name}'") from None

    def voxels(self, index: int) -> np.ndarray:
        """Entry `index`'s voxel grid."""
        grid = self.file["voxels"][index]
        if grid.ndim == 4:
            grid = grid[..., 0]
        return (grid > 0.5).astype(np.uint8) if grid.dtype.kind == "f" else (grid > 0).astype(np.uint8)

    def samples(self, index: int) -> tuple[np.ndarray, np.ndarray]:
        """(P, 3) float32 normalized points and (P,) float32 occupancy."""
        points = self.file[self.layout.points_key][index]
        if self.layout.values_key is None:
            points, values = points[:, :3], points[:, 3]
        else:
            values = self.file[self.layout.values_key][index].reshape(-1)
        if points.dtype.kind in "biu" or (self.layout.kind == "imnet" and np.abs(points).max() > 1.0):
            points = (points.astype(np.float64) + 0.5) / self.layout.resolution - 0.5
        values = values.astype(np.float32)
        if not (np.isfinite(points).all() and np.isfinite(values).all()):
            raise InputError(self.path, f"shape {index} has NaN or infinite samples")
        return points.astype(np.float32), (values > 0.5).astype(np.float32)

    def shape(self, index: int) -> PreparedShape:
        """Entry `index` as a PreparedShape."""
        if not 0 <= index < len(self):
            raise InputError(self.path, f"index {index} is out of range (the file holds {len(self)} shapes)")
        points, occupancy = self.samples(index)
        if self.layout.kind == "secad":
            file = self.file
            surface_points = file["surface_points"][index].astype(np.float32)
            surface_normals = file["surface_normals"][index].astype(np.float32)
            center = file["center"][index].astype(np.float64)
            scale = float(file["scale"][index])
            if not (np.isfinite(center).all() and math.isfinite(scale) and scale > 0):
                raise InputError(self.path, f"shape {index} has a NaN, infinite or non-positive normalization")
        else:
            surface_points = surface_normals = np.zeros((0, 3), dtype=np.float32)
            center, scale = np.zeros(3), 1.0
        return PreparedShape(
            name=self.names[index],
            voxels=self.voxels(index),
            points=points,
            occupancy=occupancy.astype(np.uint8),
            surface_points=surface_points,
            surface_normals=surface_normals,
            center=center,
            scale=scale,
        )


def _text(value: object) -> str:
    return value.decode("utf-8") if isinstance(value, bytes) else str(value)


def read_shape(
    h5_path: str | os.PathLike[str], index: int | None = None, name: str | None = None
) -> PreparedShape:
    """One shape of a dataset file by index or by name (the first shape when neither is given)."""
    shapes = ShapeFile(h5_path)
    if name is not None:
        index = shapes.index_of(name)
    return shapes.shape(0 if index is None else index)


def read_failed(h5_path: str | os.PathLike[str]) -> list[tuple[str, str]]:
    """The (name, reason) pairs of shapes `secad prepare` could not prepare."""
    with _open(Path(h5_path)) as file:
        if "failed" not in file:
            return []
        return [(_text(name), _text(reason)) for name, reason in file["failed"][:]]


class OccupancyDataset:
    """A torch-style dataset of (voxels, points, occupancy) per shape.

    With `points_per_shape`, each item draws that many of the shape's samples at random (from torch's
    generator, so a resumed run that restores the RNG state draws the same points).
    """

    def __init__(self, h5_path: str | os.PathLike[str], points_per_shape: int | None = None) -> None:
        self.shapes = ShapeFile(h5_path)
        self.points_per_shape = points_per_shape

    def __len__(self) -> int:
        return len(self.shapes)

    def __getitem__(self, index: int) -> dict:
        import torch

        points, occupancy = self.shapes.samples(index)
        if self.points_per_shape is not None and self.points_per_shape < len(points):
            chosen = torch.randperm(len(points))[: self.points_per_shape].numpy()
            points, occupancy = points[chosen], occupancy[chosen]
        voxels = self.shapes.voxels(index).astype(np.float32)[None]
        return {
            "voxels": torch.from_numpy(voxels),
            "points": torch.from_numpy(np.ascontiguousarray(points)),
            "occupancy": torch.from_numpy(np.ascontiguousarray(occupancy)),
            "index": index,
        }
