"""Triangulations of solids: the trim check counts its points by them, and the STL is meshed finer
where OpenCascade's mesher leaves a face empty or an edge open."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from secad.cad import brep
from secad.cad.solid import build_solid


@pytest.mark.parametrize("name", ["bspline-blob", "plate-holes-boss"])
def test_the_trim_check_by_triangles_counts_as_the_classifier_does(name: str) -> None:
    """The trim's check counts points by each solid's triangulation: on a B-spline part and on lines
    and circles, as many points held and as many disagreeing as OpenCascade's classifier counts, up to
    the points within the triangulation's deflection of a face; and material the trim lost shows."""
    from cad_programs import all_programs

    model = build_solid({k: v for k, v in all_programs()[name].items() if k != "trim"}).shape
    lower, upper = brep.bounds(model)
    middle = [(low + high) / 2 for low, high in zip(lower, upper, strict=True)]
    half, _ = brep.trimmed(model, [*lower[:2], middle[2]], upper, check=False)  # the upper half only
    for shape, expected_loss in ((model, False), (half, True)):
        # 4^3 points: the classifier takes tens of milliseconds a point on the trimmed B-spline face
        by_classifier = brep.disagreement(shape, [model], lower, upper, count=4)
        by_triangles = brep.disagreement(shape, [model], lower, upper, count=4, by_triangles=True)
        assert abs(by_triangles[0] - by_classifier[0]) <= 2 and abs(by_triangles[1] - by_classifier[1]) <= 2
        assert (by_triangles[0] > max(3, brep.DISAGREEMENT * by_triangles[1])) is expected_loss


def _fixture_solid(tmp_path: Path, name: str) -> Any:
    """The solid of tests/data/breps/<name>.brep.gz."""
    import gzip

    from OCP.BRep import BRep_Builder
    from OCP.BRepTools import BRepTools
    from OCP.TopoDS import TopoDS_Shape

    unpacked = tmp_path / "solid.brep"
    unpacked.write_bytes(gzip.decompress((Path(__file__).parent / "data" / "breps" / f"{name}.brep.gz").read_bytes()))
    shape = TopoDS_Shape()
    assert BRepTools.Read_s(shape, str(unpacked), BRep_Builder())
    return shape


def _assert_the_stl_is_closed(shape: Any, tolerance: float, tmp_path: Path) -> None:
    import trimesh

    from secad.cad import exporters

    exporters.write_stl(shape, tmp_path / "model.stl", tolerance)
    mesh = trimesh.load(tmp_path / "model.stl")
    assert mesh.is_watertight
    assert abs(mesh.volume - brep.volume(shape)) < 1e-3 * abs(brep.volume(shape))


def test_a_face_the_mesher_leaves_empty_at_the_stl_tolerance_is_meshed_finer(tmp_path: Path) -> None:
    """A real fixture: the solid reconstructed from a scan of val 147082 with a side missing, as the
    pipeline handed it to the STL writer (a BREP). At the STL's chordal tolerance OpenCascade's mesher
    leaves one of its faces without triangles; at half of it, the face is filled."""
    shape = _fixture_solid(tmp_path, "face_left_empty")
    tolerance = 0.018137  # what the pipeline asked for: 1e-3 of the input's size
    assert brep.untriangulated_faces(shape, tolerance / 1e-3) == 1  # the case this test is about (at 1e-3 of size)
    _assert_the_stl_is_closed(shape, tolerance, tmp_path)


def test_edges_the_mesher_leaves_open_at_the_stl_tolerance_are_meshed_finer(tmp_path: Path) -> None:
    """A real fixture: the solid reconstructed from a coarse STL of a pipe tee (small step faces
    where stacked extrusions' walls nearly meet), as a BREP. At the STL's chordal tolerance the
    triangles of two faces stay apart along an edge they share; the STL is meshed finer, closed."""
    import trimesh
    from OCP.BRepMesh import BRepMesh_IncrementalMesh
    from trimesh.grouping import group_rows

    from secad.cad.solid import as_build123d

    shape = _fixture_solid(tmp_path, "edges_left_open")
    tolerance = 0.06  # what the pipeline asked for: 1e-3 of the input's size
    BRepMesh_IncrementalMesh(shape, tolerance, False, 0.2, True)
    vertices, triangles = as_build123d(shape).tessellate(tolerance, 0.2)
    at_tolerance = trimesh.Trimesh([[vertex.X, vertex.Y, vertex.Z] for vertex in vertices], triangles)
    assert len(group_rows(at_tolerance.edges_sorted, require_count=1)) > 0  # the case this test is about
    _assert_the_stl_is_closed(shape, tolerance, tmp_path)
