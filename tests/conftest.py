"""Shared fixtures: small analytic shapes written to disk in the formats users bring."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
import trimesh


@pytest.fixture
def box_mesh() -> trimesh.Trimesh:
    """A 2 x 1 x 0.5 box away from the origin, in 'input units'."""
    mesh = trimesh.creation.box(extents=(2.0, 1.0, 0.5))
    mesh.apply_translation((10.0, -3.0, 1.0))
    return mesh


@pytest.fixture
def mesh_files(tmp_path: Path, box_mesh: trimesh.Trimesh) -> list[Path]:
    """The same few shapes as PLY, STL, OBJ and OFF files."""
    cylinder = trimesh.creation.cylinder(radius=0.3, height=0.8, sections=48)
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=0.7)
    folder = tmp_path / "meshes"
    folder.mkdir()
    paths = []
    for mesh, name in ((box_mesh, "box.ply"), (cylinder, "cylinder.stl"), (sphere, "sphere.obj"),
                       (box_mesh, "box_off.off")):
        path = folder / name
        mesh.export(path)
        paths.append(path)
    return paths


# CI runs the property-based tests on a fixed set of examples, so that a submission's result does not
# depend on the draw; locally each run explores new examples.
from hypothesis import settings  # noqa: E402

settings.register_profile("ci", derandomize=True)
if os.environ.get("CI"):
    settings.load_profile("ci")
