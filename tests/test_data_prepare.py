"""`secad prepare`: the HDF5 file, resume, workers, the IM-NET layout and every kind of bad input."""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np
import pytest
import trimesh

from secad.cli import main
from secad.data.dataset import OccupancyDataset, ShapeFile, read_failed, read_shape
from secad.data.mesh import load_mesh
from secad.data.prepare import PrepareConfig, _part_stem, _prepare_to_part, prepare_dataset, prepare_shape
from secad.errors import InputError, SecadError

SMALL = PrepareConfig(resolution=16, points=512, surface_points=256)


def _leftovers(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if p.name.startswith(".") or p.name.endswith(".parts"))


def test_hdf5_round_trip(tmp_path: Path, mesh_files: list[Path]) -> None:
    output = tmp_path / "shapes.h5"
    summary = prepare_dataset(mesh_files, output, SMALL, progress=False)
    assert summary.done == len(mesh_files) and not summary.failed
    with h5py.File(output) as file:
        assert file.attrs["format_version"] == 1 and file.attrs["resolution"] == 16
        assert file["voxels"].shape == (4, 16, 16, 16) and file["voxels"].dtype == np.uint8
        assert file["points"].shape == (4, 512, 3) and file["points"].dtype == np.float32
        assert file["occupancy"].shape == (4, 512) and file["occupancy"].dtype == np.uint8
        assert file["surface_points"].shape == (4, 256, 3)
        assert file["surface_normals"].shape == (4, 256, 3)
        assert file["center"].shape == (4, 3) and file["scale"].shape == (4,)
        assert file["failed"].shape == (0, 2)
    for path in mesh_files:
        expected = prepare_shape(path, SMALL)
        stored = read_shape(output, name=path.stem)
        for key in ("voxels", "points", "occupancy", "surface_points", "surface_normals", "center"):
            np.testing.assert_array_equal(getattr(stored, key), getattr(expected, key))
        assert stored.scale == expected.scale
    box = read_shape(output, name="box")
    np.testing.assert_allclose(box.center, (10.0, -3.0, 1.0))
    assert box.scale == pytest.approx(2.0)
    assert _leftovers(tmp_path) == []


def test_dataset_items_for_training(tmp_path: Path, mesh_files: list[Path]) -> None:
    output = tmp_path / "shapes.h5"
    prepare_dataset(mesh_files[:2], output, SMALL, progress=False)
    dataset = OccupancyDataset(output, points_per_shape=100)
    assert len(dataset) == 2
    item = dataset[1]
    assert item["voxels"].shape == (1, 16, 16, 16) and str(item["voxels"].dtype) == "torch.float32"
    assert item["points"].shape == (100, 3) and item["occupancy"].shape == (100,)
    assert item["index"] == 1


def test_workers_give_the_same_file_as_one_process(tmp_path: Path, mesh_files: list[Path]) -> None:
    prepare_dataset(mesh_files, tmp_path / "one.h5", SMALL, progress=False)
    prepare_dataset(mesh_files, tmp_path / "two.h5", SMALL, workers=2, progress=False)
    with h5py.File(tmp_path / "one.h5") as one, h5py.File(tmp_path / "two.h5") as two:
        for key in ("names", "voxels", "points", "occupancy", "surface_points", "scale"):
            np.testing.assert_array_equal(one[key][:], two[key][:])


def test_resume_skips_finished_shapes(tmp_path: Path, mesh_files: list[Path], monkeypatch) -> None:
    output = tmp_path / "resumed.h5"
    # An interrupted run: the work folder holds the settings and two finished shapes.
    parts = tmp_path / "resumed.h5.parts"
    parts.mkdir()
    (parts / "config.json").write_text(json.dumps({"resolution": 16, "points": 512, "surface_points": 256,
                                                   "noise": None, "seed": 0}))
    for path in mesh_files[:2]:
        _prepare_to_part(path, parts, SMALL)
    done_before = {p.name for p in parts.glob("*.npz")}
    prepared = []
    import secad.data.prepare as prepare_module

    real = prepare_module._prepare_to_part

    def counting(path, part_dir, config):  # noqa: ANN001, ANN202
        prepared.append(path.name)
        return real(path, part_dir, config)

    monkeypatch.setattr(prepare_module, "_prepare_to_part", counting)
    summary = prepare_dataset(mesh_files, output, SMALL, resume=True, progress=False)
    assert summary.skipped == 2 and summary.done == 4
    assert sorted(prepared) == sorted(p.name for p in mesh_files[2:])
    assert {f"{_part_stem(p)}.npz" for p in mesh_files[:2]} == done_before
    prepare_dataset(mesh_files, tmp_path / "straight.h5", SMALL, progress=False)
    with h5py.File(output) as resumed, h5py.File(tmp_path / "straight.h5") as straight:
        for key in ("names", "voxels", "points", "occupancy", "surface_normals"):
            np.testing.assert_array_equal(resumed[key][:], straight[key][:])
    assert not parts.exists()


def test_resume_refuses_other_settings(tmp_path: Path, mesh_files: list[Path]) -> None:
    parts = tmp_path / "out.h5.parts"
    parts.mkdir()
    (parts / "config.json").write_text(json.dumps({"resolution": 64}))
    with pytest.raises(SecadError, match="other settings"):
        prepare_dataset(mesh_files, tmp_path / "out.h5", SMALL, resume=True, progress=False)


def test_manifest_selects_a_split(tmp_path: Path, mesh_files: list[Path]) -> None:
    manifest = tmp_path / "manifest.csv"
    manifest.write_text("name,split\nbox,train\ncylinder,val\nsphere,val\n")
    summary = prepare_dataset([mesh_files[0].parent], tmp_path / "val.h5", SMALL, manifest=manifest,
                              split="val", progress=False)
    assert summary.done == 2
    assert ShapeFile(tmp_path / "val.h5").names == ["cylinder", "sphere"]


def test_step_input_is_tessellated(tmp_path: Path) -> None:
    from build123d import Box, export_step

    path = tmp_path / "block.step"
    export_step(Box(4, 2, 1), str(path))
    mesh = load_mesh(path)
    assert mesh.is_watertight
    assert mesh.volume == pytest.approx(8.0, rel=1e-6)
    shape = prepare_shape(path, SMALL)
    assert shape.scale == pytest.approx(4.0)


def test_imnet_layout_loads(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    voxels = np.zeros((2, 64, 64, 64, 1), dtype=np.uint8)
    voxels[:, 16:48, 16:48, 16:48] = 1
    grid_points = rng.integers(0, 64, size=(2, 300, 3)).astype(np.uint8)
    values = ((grid_points >= 16) & (grid_points < 48)).all(axis=2, keepdims=True).astype(np.uint8)
    path = tmp_path / "abc_imnet.hdf5"
    with h5py.File(path, "w") as file:
        file["voxels"] = voxels
        file["points_64"] = grid_points
        file["values_64"] = values
    dataset = OccupancyDataset(path)
    item = dataset[1]
    assert item["voxels"].shape == (1, 64, 64, 64)
    points = item["points"].numpy()
    np.testing.assert_allclose(points, (grid_points[1] + 0.5) / 64 - 0.5, atol=1e-7)
    inside = (np.abs(points) < 0.25).all(axis=1)
    np.testing.assert_array_equal(item["occupancy"].numpy(), inside.astype(np.float32))

    four_column = tmp_path / "capri.hdf5"
    with h5py.File(four_column, "w") as file:
        file["voxels"] = voxels
        float_points = rng.uniform(-0.5, 0.5, size=(2, 300, 3)).astype(np.float32)
        occupancy = (np.abs(float_points) < 0.25).all(axis=2, keepdims=True).astype(np.float32)
        file["points"] = np.concatenate([float_points, occupancy], axis=2)
    shape = read_shape(four_column, index=0)
    np.testing.assert_array_equal(shape.points, float_points[0])
    np.testing.assert_array_equal(shape.occupancy, occupancy[0, :, 0].astype(np.uint8))


# ---------------------------------------------------------------------------------------------
# Bad input: a one-line message naming the input, a non-zero exit, nothing left behind.


def _bad_files(folder: Path) -> dict[str, Path]:
    folder.mkdir(exist_ok=True)
    files = {}
    files["empty"] = folder / "empty.stl"
    files["empty"].write_bytes(b"")
    binary = trimesh.creation.box().export(file_type="stl")
    files["truncated"] = folder / "truncated.stl"
    files["truncated"].write_bytes(binary[: len(binary) // 2])
    files["garbage"] = folder / "garbage.ply"
    files["garbage"].write_bytes(bytes(range(256)) * 8)
    files["nan"] = folder / "nan.obj"
    files["nan"].write_text("v 0 0 0\nv 1 0 0\nv nan 1 0\nv 0 0 1\nf 1 2 3\nf 1 2 4\nf 1 3 4\nf 2 3 4\n")
    files["no_faces"] = folder / "points.obj"
    files["no_faces"].write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\n")
    files["flat"] = folder / "flat.obj"
    files["flat"].write_text("v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf 1 2 3\nf 1 3 4\n")
    files["point"] = folder / "point.obj"
    files["point"].write_text("v 1 1 1\nv 1 1 1\nv 1 1 1\nf 1 2 3\n")
    files["unsupported"] = folder / "notes.txt"
    files["unsupported"].write_text("not a mesh")
    return files


@pytest.mark.parametrize(
    ("kind", "message"),
    [
        ("empty", "file is empty"),
        ("truncated", "truncated binary STL"),
        ("garbage", "not a readable PLY"),
        ("nan", "NaN or infinite"),
        ("no_faces", "no faces"),
        ("flat", "flat"),
        ("point", "zero extent"),
        ("unsupported", "unsupported file type"),
    ],
)
def test_bad_mesh_gives_clear_error(tmp_path: Path, kind: str, message: str, capsys) -> None:
    path = _bad_files(tmp_path / "bad")[kind]
    with pytest.raises(InputError, match=message) as caught:
        load_mesh(path)
    assert str(path) in str(caught.value)
    output = tmp_path / "out" / "bad.h5"
    assert main(["prepare", str(path), "-o", str(output), "--no-progress"]) != 0
    error = capsys.readouterr().err.strip().splitlines()
    assert error[-1].startswith("secad: error:") and path.stem in error[-1]
    assert not output.exists()
    assert not (tmp_path / "out").exists() or _leftovers(tmp_path / "out") == []


def test_missing_file_and_empty_folder(tmp_path: Path, capsys) -> None:
    assert main(["prepare", str(tmp_path / "nope.ply"), "-o", str(tmp_path / "o.h5")]) == 1
    assert "nope.ply: no such file or folder" in capsys.readouterr().err
    empty = tmp_path / "empty_folder"
    empty.mkdir()
    assert main(["prepare", str(empty), "-o", str(tmp_path / "o.h5")]) == 1
    assert "holds no shape files" in capsys.readouterr().err
    assert not (tmp_path / "o.h5").exists()


def test_some_failures_are_listed_and_the_run_goes_on(tmp_path: Path, mesh_files: list[Path], capsys) -> None:
    bad = _bad_files(tmp_path / "bad")
    output = tmp_path / "mixed.h5"
    arguments = [str(mesh_files[0]), str(bad["garbage"]), str(bad["nan"]), str(tmp_path / "missing.obj")]
    code = main(["prepare", *arguments, "-o", str(output), "--resolution", "16", "--points", "256",
                 "--surface-points", "64", "--no-progress"])
    assert code == 0
    assert "1 shapes, 3 failed" in capsys.readouterr().out
    failed = dict(read_failed(output))
    assert set(failed) == {"garbage", "nan", str(tmp_path / "missing.obj")}
    assert "NaN" in failed["nan"]
    assert ShapeFile(output).names == ["box"]


def test_unwritable_output_path(tmp_path: Path, mesh_files: list[Path], capsys) -> None:
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    assert main(["prepare", str(mesh_files[0]), "-o", str(blocker / "out.h5")]) == 1
    assert "cannot create its folder" in capsys.readouterr().err
    assert main(["prepare", str(mesh_files[0]), "-o", str(tmp_path)]) == 1
    assert "is a folder" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("build", "message"),
    [
        (lambda f: f.create_dataset("points", data=np.zeros((1, 4, 3))), "no 'voxels'"),
        (lambda f: (f.create_dataset("voxels", data=np.zeros((1, 4, 4, 4, 1))),), "needs 'points_64'"),
        (lambda f: (f.create_dataset("voxels", data=np.zeros((1, 4, 4, 4, 1))),
                    f.create_dataset("points", data=np.zeros((1, 10, 3)))), "expected \\(N, P, 4\\)"),
        (lambda f: (f.create_dataset("voxels", data=np.zeros((2, 4, 4, 4, 1))),
                    f.create_dataset("points_64", data=np.zeros((2, 10, 3))),
                    f.create_dataset("values_64", data=np.zeros((2, 9, 1)))), "values_64"),
        (lambda f: (f.create_dataset("voxels", data=np.zeros((1, 4, 4, 5, 1))),
                    f.create_dataset("points_64", data=np.zeros((1, 10, 3))),
                    f.create_dataset("values_64", data=np.zeros((1, 10, 1)))), "cubic grid"),
        (lambda f: (f.create_dataset("voxels", data=np.zeros((1, 4, 4, 4))),
                    f.create_dataset("names", data=["a"]),
                    f.create_dataset("points", data=np.array([[["x", "y", "z"]]], dtype="S1")),
                    f.create_dataset("occupancy", data=np.zeros((1, 1)))), "dtype"),
    ],
)
def test_wrong_hdf5_layout_gives_clear_error(tmp_path: Path, build, message: str) -> None:  # noqa: ANN001
    path = tmp_path / "wrong.h5"
    with h5py.File(path, "w") as file:
        build(file)
    with pytest.raises(InputError, match=message) as caught:
        OccupancyDataset(path)
    assert str(path) in str(caught.value)


def test_not_an_hdf5_file(tmp_path: Path) -> None:
    path = tmp_path / "fake.h5"
    path.write_bytes(b"\x00" * 100)
    with pytest.raises(InputError, match="not a readable HDF5"):
        read_shape(path)
    with pytest.raises(InputError, match="no such file"):
        read_shape(tmp_path / "absent.h5")
