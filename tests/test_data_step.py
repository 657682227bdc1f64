"""STEP input that OpenCascade reads but cannot mesh: a clear error naming the file."""

from __future__ import annotations

from pathlib import Path

import pytest

from secad.cli import main
from secad.data.mesh import load_mesh
from secad.errors import InputError

PROGRAMS = Path(__file__).parent / "data" / "programs"


@pytest.fixture(scope="module")
def unmeshable_step(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A STEP solid with two cap faces that BRepCheck passes and OpenCascade's mesher leaves empty."""
    import build123d

    from secad.cad.program import load_program
    from secad.cad.solid import as_build123d, build_solid

    built = build_solid(load_program(PROGRAMS / "unmeshable_caps.json"))
    assert built.unmeshable == [0]
    path = tmp_path_factory.mktemp("step") / "unmeshable.step"
    build123d.export_step(as_build123d(built.shape), str(path))
    return path


def test_a_step_face_the_mesher_leaves_empty_is_an_input_error(unmeshable_step: Path) -> None:
    with pytest.raises(InputError, match="could not triangulate every face") as caught:
        load_mesh(unmeshable_step)
    assert str(unmeshable_step) in str(caught.value)


def test_secad_prepare_reports_the_unmeshable_step_in_one_line(
    unmeshable_step: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "out"
    code = main(["prepare", str(unmeshable_step), "-o", str(out / "shapes.h5"), "--resolution", "8",
                 "--points", "64", "--surface-points", "16", "--no-progress"])
    errors = [line for line in capsys.readouterr().err.splitlines() if line.startswith("secad: error:")]
    assert code == 1 and len(errors) == 1
    assert "unmeshable" in errors[0] and "could not triangulate every face" in errors[0]
    assert not out.exists() or not any(out.iterdir())


def test_a_step_face_left_empty_at_the_tolerance_is_meshed_finer(tmp_path: Path) -> None:
    """A real fixture: the model reconstructed from a marching-cubes surface of a chamfered bushing. At
    1e-3 of its extent OpenCascade's mesher leaves one of its faces empty; at a finer deflection it
    fills every face, and the mesh holds the solid's volume."""
    import gzip

    from OCP.BRepMesh import BRepMesh_IncrementalMesh

    from secad.cad import brep
    from secad.data.mesh import read_step

    path = tmp_path / "model.step"
    packed = Path(__file__).parent / "data" / "breps" / "face_empty_at_first.step.gz"
    path.write_bytes(gzip.decompress(packed.read_bytes()))
    shape = read_step(path)
    extent = max(shape.bounding_box().size.X, shape.bounding_box().size.Y, shape.bounding_box().size.Z)
    BRepMesh_IncrementalMesh(shape.wrapped, 1e-3 * extent, False, 0.2, True)
    with pytest.raises(AttributeError):  # the case this test is about
        shape.tessellate(1e-3 * extent, 0.2)
    mesh = load_mesh(path)
    assert abs(mesh.volume - brep.volume(shape.wrapped)) < 1e-3 * brep.volume(shape.wrapped)
