"""The fast version of benchmarks/real_parts.py: parts as other CAD programs export them, with
cylinders on several axes, refined from an empty proposal (the refinement on its own)."""

from __future__ import annotations

import importlib
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import trimesh

from cad_programs import empty_program
from secad.cad.refine.axes import candidate_axes
from secad.cad.refine.config import RefineConfig
from secad.cad.refine.refine import refine_program
from secad.cad.refine.surface import MeshSurface
from secad.data import geometry

REPOSITORY = Path(__file__).resolve().parents[1]


def _real_parts() -> Any:
    folder = str(REPOSITORY / "benchmarks")
    if folder not in sys.path:
        sys.path.insert(0, folder)
    return importlib.import_module("real_parts")


def _surface(mesh: trimesh.Trimesh) -> MeshSurface:
    center, scale = geometry.normalization(mesh)
    return MeshSurface.from_input(mesh, center, scale)


@pytest.mark.parametrize("tessellation", ["fine", "coarse"])
def test_a_cross_hole_is_an_axis_of_its_own(tessellation: str) -> None:
    """A hole drilled across a shaft has no planar face: its axis comes from the rulings of its wall."""
    pytest.importorskip("build123d")
    mesh = _real_parts().triangles(_real_parts().cross_hole_shaft(), tessellation)
    normals = [axis.normal for axis in candidate_axes(_surface(mesh), RefineConfig())]
    assert any(np.allclose(normal, [0.0, 0.0, 1.0]) for normal in normals)
    assert any(np.allclose(normal, [0.0, 1.0, 0.0]) for normal in normals)  # exactly, not a facet's


def test_rulings_of_a_tilted_cylinder_are_its_axis() -> None:
    """Off the world axes, a tessellated cylinder's rulings give its axis to float precision, and a
    sphere, which has no straight line on it, gives none worth an axis."""
    direction = np.array([1.0, 2.0, 2.0]) / 3.0
    cylinder = trimesh.creation.cylinder(radius=0.2, height=0.9, sections=40)
    cylinder.apply_transform(trimesh.geometry.align_vectors([0, 0, 1], direction))
    rulings = _surface(cylinder).ruling_directions(0.5, 35.0, 4, 0.5, 3.0)
    assert np.degrees(np.arccos(min(1.0, abs(rulings[0].direction @ direction)))) < 1e-6
    assert rulings[0].turning == pytest.approx(2 * np.pi * 0.9 / cylinder.extents.max(), rel=1e-6)
    sphere = _surface(trimesh.creation.icosphere(subdivisions=3))
    config = RefineConfig()
    assert all(r.turning < config.ruling_min_turning for r in sphere.ruling_directions(0.5, 35.0, 4, 0.5, 3.0))


def test_chords_of_a_polygon_are_told_from_a_split_straight_line() -> None:
    """The edges of a 13-gon each go on into an equal edge turned by 27.7 degrees: chords of a
    circle. A straight line split in three and a chord that goes on into an edge ten times its
    length are not."""
    from secad.cad.refine.surface import chords_of_curves

    def edges_of(points: np.ndarray, closed: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        count = len(points)
        edges = np.array([(i, (i + 1) % count) for i in range(count if closed else count - 1)])
        vectors = points[edges[:, 1]] - points[edges[:, 0]]
        return edges, vectors, np.linalg.norm(vectors, axis=1)

    angles = np.linspace(0.0, 2 * np.pi, 13, endpoint=False)
    polygon = np.stack([np.cos(angles), np.sin(angles), np.zeros(13)], axis=1)
    assert chords_of_curves(*edges_of(polygon, True), 0.5, 35.0, 3.0).all()
    line = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [2.0, 0.0, 0.0], [3.0, 0.0, 0.0]])
    assert not chords_of_curves(*edges_of(line, False), 0.5, 35.0, 3.0).any()
    uneven = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [2.0, 0.1, 0.0], [12.0, 1.0, 0.0]])
    assert chords_of_curves(*edges_of(uneven, False), 0.5, 35.0, 3.0).tolist() == [False, False, False]


def _measured(surface: MeshSurface) -> RefineConfig:
    """The default settings grown to the surface's measured tessellation, as the refinement grows them."""
    config = RefineConfig()
    tessellation = surface.tessellation(config)
    return config.for_tessellation(tessellation.sagitta, tessellation.turn_degrees)


def test_a_coarse_rounds_chords_are_no_rulings() -> None:
    """The knob's coarse STL (0.5 rad): the round on its top edge is tessellated into quads whose
    edges along the ring are straight, each going on into the next one, turned by a step: chords of a
    circle, no rulings. The knob's only axis is its own."""
    pytest.importorskip("build123d")
    surface = _surface(_real_parts().triangles(_real_parts().rounded_knob(), "coarse"))
    config = _measured(surface)
    rulings = surface.ruling_directions(config.direction_cluster_degrees, config.corner_degrees,
                                        config.ruling_directions, config.bent_edge_degrees, config.arc_chord_ratio)
    strong = [r.direction for r in rulings if r.turning >= config.ruling_min_turning]
    assert len(strong) == 1 and np.allclose(strong[0], [0.0, 0.0, 1.0])
    assert [tuple(axis.normal) for axis in candidate_axes(surface, config)] == [(0.0, 0.0, 1.0)]


@pytest.mark.slow
def test_a_shaft_with_a_cross_hole_is_refined_exactly() -> None:
    """The stepped shaft with its chamfer and its cross hole, from an empty proposal: a valid model
    with the hole cut along its own axis, close to the part."""
    pytest.importorskip("build123d")
    from secad.cad.refine.occupancy import program_inside
    from secad.cad.solid import build_solid
    from secad.eval.metrics import occupancy_iou

    parts = _real_parts()
    mesh = parts.triangles(parts.cross_hole_shaft(), "fine")
    surface = _surface(mesh)
    result = refine_program(empty_program(mesh), surface, RefineConfig())
    assert result.report["applied"]
    normals = [np.asarray(c["rotation"])[2] for c in result.program["cylinders"]]
    assert any(np.allclose(np.abs(n), [0.0, 1.0, 0.0]) for n in normals)
    assert build_solid(result.program).valid
    points = np.random.default_rng(0).uniform(surface.bounds[0], surface.bounds[1], size=(20_000, 3))
    assert occupancy_iou(program_inside(result.program, points), surface.inside(points)) > 0.97


def test_the_axes_and_evaluation_scripts_run_on_a_small_folder(tmp_path: Path) -> None:
    """benchmarks/refine_axes.py and evaluate_speed.py, on a box and a reconstruction folder of it."""
    import json
    import subprocess

    pytest.importorskip("build123d")
    from build123d import Box, export_step

    box = trimesh.creation.box(extents=(2.0, 1.0, 0.5))
    mesh = tmp_path / "box.stl"
    box.export(mesh)
    run = subprocess.run(
        [sys.executable, str(REPOSITORY / "benchmarks" / "refine_axes.py"), str(mesh), "--rulings"],
        capture_output=True,
        text=True,
        check=True,
    )
    # a box: its three face directions, each explaining the whole surface; no curved face, no ruling
    axes = "[([0.0, 0.0, 1.0], 1.0), ([0.0, 1.0, 0.0], 1.0), ([1.0, 0.0, 0.0], 1.0)]"
    assert run.stdout == f"box.stl {axes}\n  rulings []\n"
    folder = tmp_path / "out" / "shapes" / "box"
    folder.mkdir(parents=True)
    export_step(Box(2.0, 1.0, 0.5), str(folder / "model.step"))
    (folder / "report.json").write_text(json.dumps({"name": "box", "input": str(mesh)}))
    results = tmp_path / "results.json"
    script = str(REPOSITORY / "benchmarks" / "evaluate_speed.py")
    subprocess.run(
        [sys.executable, script, str(tmp_path / "out"), "-o", str(results)], capture_output=True, text=True, check=True
    )
    (row,) = json.loads(results.read_text())
    assert row["name"] == "box" and row["valid"] is True and row["iou"] > 0.99 and row["seconds"] > 0


def test_models_of_the_real_parts_are_scored_against_their_designs(tmp_path: Path) -> None:
    """real_parts.py --designs writes each part's exact solid, and against_designs.py scores a bench
    folder's model (here the design itself) against it, beside the input's own score."""
    import json
    import subprocess

    pytest.importorskip("build123d")
    from build123d import export_step

    parts, designs = tmp_path / "parts", tmp_path / "designs"
    subprocess.run(
        [
            sys.executable,
            str(REPOSITORY / "benchmarks" / "real_parts.py"),
            "-o",
            str(parts),
            "--designs",
            str(designs),
            "--only",
            "cross_hole_shaft",
            "--tessellations",
            "coarse",
        ],
        capture_output=True,
        text=True,
        check=True,
    )
    assert (designs / "cross_hole_shaft.step").is_file() and (parts / "cross_hole_shaft_coarse.stl").is_file()
    folder = tmp_path / "bench" / "shapes" / "cross_hole_shaft_coarse"
    folder.mkdir(parents=True)
    export_step(_real_parts().cross_hole_shaft(), str(folder / "model.step"))
    metrics = {"iou": 0.5, "cd": 9.0}
    report = {"input": str(parts / "cross_hole_shaft_coarse.stl"), "metrics": metrics}
    (folder / "report.json").write_text(json.dumps(report))
    scores = tmp_path / "scores.json"
    run = subprocess.run(
        [
            sys.executable,
            str(REPOSITORY / "benchmarks" / "against_designs.py"),
            str(tmp_path / "bench"),
            str(designs),
            "--json",
            str(scores),
        ],
        capture_output=True,
        text=True,
        check=True,
    )
    (row,) = json.loads(scores.read_text())
    assert row["model_vs_input"] == metrics and row["read_as"] == "mesh"
    assert row["model_vs_design"]["iou"] > 0.999
    # a coarse STL is its design to within its chordal deviation
    assert 0.98 < row["input_vs_design"]["iou"] < 1.0
    assert "| cross_hole_shaft_coarse | mesh | 0.500, 9.000 |" in run.stdout


def test_the_sketch_sampling_script_compares_the_grids_of_a_box(tmp_path: Path) -> None:
    """benchmarks/sketch_sampling.py on a box, with the shipped weights' proposal: every pixel of the
    coarse grid has the full grid's sign, at fewer network points."""
    import json
    import subprocess

    mesh = tmp_path / "box.stl"
    trimesh.creation.box(extents=(2.0, 1.0, 0.5)).export(mesh)
    out = tmp_path / "sampling.json"
    script = str(REPOSITORY / "benchmarks" / "sketch_sampling.py")
    subprocess.run([sys.executable, script, str(mesh), "--json", str(out)], capture_output=True, text=True, check=True)
    total = json.loads(out.read_text())["total"]
    assert total["sketches"] > 0 and total["differing_pixels"] == 0
    assert total["coarse_points"] < 0.5 * total["full_points"]


def test_a_scanned_band_keeps_its_radii(tmp_path: Path) -> None:
    """The curved strap's band is fitted to the scan's points, not only to the mesh of its inside test,
    whose section lies off the band (a wall 4 % of the part thick, 17 noise deviations) by a fraction of
    the scan's resolution and has its corners cut: fitted to that section alone, the outer arc comes
    back too wide, beyond the tolerance below."""
    pytest.importorskip("build123d")
    import igl

    from secad.cad.curves import arc_circle
    from secad.cad.refine.occupancy import program_inside
    from secad.data.pointcloud import write_ply
    from secad.data.synthetic import synthetic_scan
    from secad.pipeline.reconstruct import load_input, refinement_surface

    mesh = _real_parts().triangles(_real_parts().curved_strap(), "fine")
    points, _ = synthetic_scan(mesh, points=40_000, noise=0.0025, normals=False, seed=1)
    path = tmp_path / "strap.ply"
    write_ply(path, points)
    loaded = load_input(path)
    center, scale = np.asarray(loaded.shape.center), float(loaded.shape.scale)
    empty = {"cylinders": [], "normalization": {"center": [0.0, 0.0, 0.0], "scale": 1.0}}
    refined = refine_program(empty, refinement_surface(loaded))
    assert refined.report["valid"]
    # the radii of the arcs drawn round the band's axis (y), in millimetres
    radii = []
    for cylinder in refined.program["cylinders"]:
        if abs(np.asarray(cylinder["rotation"])[2, 1]) != 1.0:
            continue
        for curve in (curve for loop in cylinder["loops"] for curve in loop["curves"] if curve["type"] == "arc"):
            _, radius = arc_circle(*(np.asarray(curve[key]) for key in ("start", "mid", "end")))
            radii.append(float(radius) * scale)
    inner, outer = [r for r in radii if r < 28.5], [r for r in radii if r >= 28.5]
    assert inner and outer
    np.testing.assert_allclose(inner, 27.0, atol=0.15)
    np.testing.assert_allclose(outer, 30.0, atol=0.15)
    vertices = (np.asarray(mesh.vertices) - center) / scale
    queries = np.random.default_rng(0).uniform(vertices.min(axis=0), vertices.max(axis=0), (60_000, 3))
    truth = np.asarray(igl.winding_number(vertices, np.asarray(mesh.faces, dtype=np.int64), queries)) >= 0.5
    model = program_inside(refined.program, queries)
    assert np.count_nonzero(truth & model) / np.count_nonzero(truth | model) > 0.96
