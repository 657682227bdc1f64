"""Mutated mesh and HDF5 files: every reader gives a correct result or an `InputError`, nothing else."""

from __future__ import annotations

import tempfile
from pathlib import Path

import h5py
import numpy as np
import trimesh
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from mutations import BYTE_OPERATIONS, mutate_bytes
from secad.data.dataset import OccupancyDataset
from secad.data.mesh import load_mesh
from secad.errors import InputError

_BOX = trimesh.creation.box(extents=(1.0, 0.5, 0.25))
SEEDS = {
    "stl": _BOX.export(file_type="stl"),
    "ply": _BOX.export(file_type="ply"),
    "obj": _BOX.export(file_type="obj").encode(),
    "off": _BOX.export(file_type="off").encode(),
    "glb": _BOX.export(file_type="glb"),
}
TOKENS = [b"nan", b"inf", b"-1e308", b"4294967295", b"\x00" * 8, b"\xff" * 8, b"\n", b" "]


@st.composite
def mutated_mesh(draw: st.DrawFn) -> tuple[str, bytes]:
    suffix = draw(st.sampled_from(sorted(SEEDS)))
    operation = draw(st.sampled_from([*BYTE_OPERATIONS, "random"]))
    if operation == "random":
        return suffix, draw(st.binary(min_size=0, max_size=512))
    return suffix, mutate_bytes(draw, SEEDS[suffix], operation, TOKENS)


def _split_vertex_line(obj: bytes) -> bytes:
    """The OBJ with its fourth vertex line broken in two inside a number: trimesh then reads vertices
    of two coordinates."""
    lines = obj.split(b"\n")
    index = [i for i, line in enumerate(lines) if line.startswith(b"v ")][3]
    middle = lines[index].rindex(b" ") - 6
    lines[index] = lines[index][:middle] + b"\n" + lines[index][middle:]
    return b"\n".join(lines)


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(mutated_mesh())
@example(("obj", _split_vertex_line(SEEDS["obj"])))
def test_mutated_mesh_files_load_or_fail_clearly(case: tuple[str, bytes]) -> None:
    suffix, data = case
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / f"fuzz.{suffix}"
        path.write_bytes(data)
        try:
            mesh = load_mesh(path)
        except InputError as error:
            assert str(path) in str(error)
        else:
            assert len(mesh.faces) > 0 and np.isfinite(mesh.vertices).all()


KEYS = ["voxels", "points", "occupancy", "names", "surface_points", "surface_normals", "center", "scale",
        "points_64", "values_64"]


@st.composite
def hdf5_contents(draw: st.DrawFn) -> dict[str, np.ndarray]:
    contents: dict[str, np.ndarray] = {}
    for key in draw(st.lists(st.sampled_from(KEYS), unique=True, max_size=len(KEYS))):
        shape = tuple(draw(st.lists(st.integers(0, 5), min_size=0, max_size=5)))
        dtype = draw(st.sampled_from([np.uint8, np.float32, np.float64, np.int64]))
        contents[key] = np.zeros(shape, dtype=dtype) + draw(st.sampled_from([0, 1, np.nan, 100]))
    return contents


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(hdf5_contents())
def test_arbitrary_hdf5_layouts_open_or_fail_clearly(contents: dict[str, np.ndarray]) -> None:
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "fuzz.h5"
        with h5py.File(path, "w") as file:
            for key, value in contents.items():
                if value.dtype.kind == "f" or value.dtype.kind in "iu":
                    file.create_dataset(key, data=value)
        try:
            dataset = OccupancyDataset(path)
            for index in range(len(dataset)):
                item = dataset[index]
                assert item["points"].shape[-1] == 3
        except InputError as error:
            assert str(path) in str(error)
