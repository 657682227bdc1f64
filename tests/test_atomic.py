"""Files and folders are written whole or not at all."""

from __future__ import annotations

from pathlib import Path

import pytest

from secad.atomic import atomic_directory, atomic_open, atomic_path
from secad.errors import SecadError
from secad.train.checkpoints import atomic_torch_save


def test_atomic_open_replaces_only_on_success(tmp_path: Path) -> None:
    target = tmp_path / "result.json"
    target.write_text("old")
    with pytest.raises(RuntimeError), atomic_open(target) as handle:
        handle.write("half")
        raise RuntimeError("killed")
    assert target.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["result.json"]
    with atomic_open(target) as handle:
        handle.write("new")
    assert target.read_text() == "new"


def test_atomic_path_keeps_the_suffix_for_writers_that_need_it(tmp_path: Path) -> None:
    with atomic_path(tmp_path / "mesh.stl", suffix=".stl") as temporary:
        assert temporary.name.endswith(".stl") and temporary.parent == tmp_path
        temporary.write_bytes(b"solid")
    assert (tmp_path / "mesh.stl").read_bytes() == b"solid"


def test_unwritable_place_is_a_clear_error(tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("")
    with pytest.raises(SecadError, match="cannot write here"), atomic_path(blocker / "x.txt"):
        pass


def test_atomic_directory_appears_complete_or_not_at_all(tmp_path: Path) -> None:
    target = tmp_path / "out"
    with pytest.raises(ValueError), atomic_directory(target) as folder:
        (folder / "a.txt").write_text("a")
        raise ValueError("failed half-way")
    assert list(tmp_path.iterdir()) == []
    with atomic_directory(target) as folder:
        (folder / "a.txt").write_text("a")
    with atomic_directory(target) as folder:
        (folder / "b.txt").write_text("b")
    assert sorted(p.name for p in target.iterdir()) == ["b.txt"]
    assert [p.name for p in tmp_path.iterdir()] == ["out"]


def test_atomic_torch_save_round_trip(tmp_path: Path) -> None:
    import torch

    path = tmp_path / "state.pt"
    atomic_torch_save({"weight": torch.arange(3.0)}, path)
    loaded = torch.load(path, weights_only=True)
    assert torch.equal(loaded["weight"], torch.arange(3.0))


def test_outputs_get_ordinary_permissions(tmp_path: Path) -> None:
    import os

    mask = os.umask(0o022)
    try:
        with atomic_open(tmp_path / "file.txt") as handle:
            handle.write("x")
        with atomic_directory(tmp_path / "folder"):
            pass
    finally:
        os.umask(mask)
    assert (tmp_path / "file.txt").stat().st_mode & 0o777 == 0o644
    assert (tmp_path / "folder").stat().st_mode & 0o777 == 0o755
