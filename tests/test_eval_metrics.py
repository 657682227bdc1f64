"""The evaluation metrics against cases with known answers."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import trimesh

from secad.cli import main
from secad.errors import InputError
from secad.eval import sampling
from secad.eval.metrics import (
    EXACT_WINDING_PAIRS,
    EvaluationConfig,
    count_primitives,
    evaluate,
    inside_by_winding_number,
    sharp_edge_mask,
    step_is_valid_solid,
)


def _square(half: float) -> list[dict]:
    corners = [(-half, -half), (half, -half), (half, half), (-half, half)]
    return [{"type": "line", "start": list(corners[k]), "end": list(corners[(k + 1) % 4])} for k in range(4)]


def _cylinder(index: int, loops: list[dict]) -> dict:
    identity = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
    return {"index": index, "origin": [0.0, 0.0, 0.0], "rotation": identity, "half_height": 0.1, "loops": loops}


# Three cylinders of 2, 1 and 0 loops (a square with a round hole, a square, an empty sketch): #P = 3.
PROGRAM = {
    "format": "secad-program",
    "version": 1,
    "units": "input",
    "normalization": {"center": [0.0, 0.0, 0.0], "scale": 1.0},
    "cylinders": [
        _cylinder(0, [
            {"depth": 0, "operation": "add", "parent": None, "curves": _square(0.4)},
            {"depth": 1, "operation": "cut", "parent": 0, "curves": [
                {"type": "circle", "center": [0.0, 0.0], "radius": 0.1}
            ]},
        ]),
        _cylinder(1, [{"depth": 0, "operation": "add", "parent": None, "curves": _square(0.2)}]),
        _cylinder(2, []),
    ],
}


def _bevelled_cube(bevel: float) -> trimesh.Trimesh:
    """The unit cube with the edge along x at y = z = 0.5 cut by a 45° chamfer of leg `bevel`."""
    corners = []
    for x in (-0.5, 0.5):
        for y in (-0.5, 0.5):
            for z in (-0.5, 0.5):
                if y == 0.5 and z == 0.5:
                    corners += [(x, 0.5 - bevel, 0.5), (x, 0.5, 0.5 - bevel)]
                else:
                    corners.append((x, y, z))
    return trimesh.convex.convex_hull(np.array(corners))


def test_identical_meshes_agree_exactly() -> None:
    mesh = trimesh.creation.icosphere(subdivisions=3)
    metrics = evaluate(mesh, mesh.copy())
    assert metrics["cd"] == 0.0
    assert metrics["nc"] == pytest.approx(1.0, abs=1e-12)
    assert metrics["iou"] == 1.0
    assert metrics["ecd"] == 0.0
    assert metrics["valid"] is True
    assert metrics["num_primitives"] is None
    assert set(metrics) == {"cd", "ecd", "nc", "num_primitives", "iou", "valid"}


def test_concentric_spheres_give_the_analytic_chamfer_distance() -> None:
    # Both are normalized by the ground truth, so its radius R is ~0.5; the prediction's is R' = (1+eps)R
    # with eps < 0 so that it stays inside the evaluation cube. Each sample of one sphere is
    # d = |eps| R from the other surface; the nearest *sample* on a sphere of radius S seen from radius
    # rho adds (rho / S) times the squared distance to the nearest of N uniform samples along the
    # surface, E = 4 S^2 / N. Both directions give d^2 + 4 R R' / N, so CD = 2 eps^2 R^2 + 8 R R' / N.
    eps = -0.1
    gt = trimesh.creation.icosphere(subdivisions=4)
    pred = trimesh.creation.icosphere(subdivisions=4)
    pred.apply_scale(1.0 + eps)
    # A rotation makes the prediction's samples independent of the ground truth's.
    pred.apply_transform(trimesh.transformations.random_rotation_matrix(np.random.default_rng(7).random(3)))
    lower, upper = gt.bounds
    radius = float(np.linalg.norm(gt.vertices - (lower + upper) / 2, axis=1).mean() / (upper - lower).max())
    samples = EvaluationConfig().surface_samples
    expected = (2 * eps**2 * radius**2 + 8 * (1 + eps) * radius**2 / samples) * 1000
    metrics = evaluate(pred, gt)
    assert metrics["cd"] == pytest.approx(expected, rel=0.05)
    # Occupancy: the prediction's ball lies inside the ground truth's, IoU = (1+eps)^3.
    assert metrics["iou"] == pytest.approx((1 + eps) ** 3, abs=0.01)
    assert metrics["nc"] > 0.99


def test_bevelled_edge_is_seen_by_ecd_not_by_cd() -> None:
    cube = trimesh.creation.box()
    bevelled = _bevelled_cube(0.1)
    metrics = evaluate(bevelled, cube)
    assert metrics["ecd"] > 0.0
    assert evaluate(cube, cube.copy())["ecd"] == 0.0
    # CD stays at the sampling floor of two unrelated sample sets on a unit cube (~0.47), far below
    # the paper's mean of 2.05; the chamfer only removes 0.5 % of the volume.
    assert metrics["cd"] < 1.0
    assert metrics["iou"] == pytest.approx(1 - 0.1**2 / 2, abs=0.003)

    # The edge detector finds the cube's edge along y = z = 0.5 and nothing there on the bevelled cube,
    # whose 135° chamfer edges are not sharp by BSP-Net's |n.n'| < 0.1.
    config = EvaluationConfig()

    def edge_points_on_removed_edge(mesh: trimesh.Trimesh) -> int:
        points, normals = sampling.sample_surface(
            mesh, config.edge_samples, sampling.generator(0, sampling.EDGE_STREAM)
        )
        edges = points[sharp_edge_mask(points, normals, config.edge_radius, config.edge_normal_dot)]
        near = (np.abs(edges[:, 0]) < 0.45) & (np.hypot(edges[:, 1] - 0.5, edges[:, 2] - 0.5) < 0.05)
        return int(near.sum())

    assert edge_points_on_removed_edge(cube) > 0
    assert edge_points_on_removed_edge(bevelled) == 0


def test_known_program_gives_its_primitive_count(tmp_path: Path) -> None:
    assert count_primitives(PROGRAM) == 3
    program_path = tmp_path / "program.json"
    program_path.write_text(json.dumps(PROGRAM))
    assert count_primitives(program_path) == 3
    mesh = trimesh.creation.box()
    assert evaluate(mesh, mesh, PROGRAM)["num_primitives"] == 3
    assert count_primitives({**PROGRAM, "cylinders": []}) == 0
    with pytest.raises(InputError, match="cylinders"):
        count_primitives({**PROGRAM, "cylinders": None})
    with pytest.raises(InputError, match="cylinder 0"):
        count_primitives({**PROGRAM, "cylinders": [{"profile": []}]})
    with pytest.raises(InputError, match="not a secad-program"):
        count_primitives({"cylinders": []})
    broken = tmp_path / "broken.json"
    broken.write_text("{not json")
    with pytest.raises(InputError, match="broken.json"):
        count_primitives(broken)


def test_rerun_gives_identical_numbers_and_the_seed_matters() -> None:
    gt = trimesh.creation.box([1.0, 0.6, 0.4])
    pred = trimesh.creation.cylinder(radius=0.3, height=0.5, sections=48)
    first = evaluate(pred, gt)
    second = evaluate(pred.copy(), gt.copy())
    assert first == second
    other_seed = evaluate(pred, gt, seed=1)
    assert other_seed["cd"] != first["cd"]
    assert other_seed["cd"] == pytest.approx(first["cd"], rel=0.1)


def test_missing_or_invalid_prediction_is_a_clear_error(tmp_path: Path) -> None:
    gt = tmp_path / "gt.ply"
    trimesh.creation.box().export(gt)
    with pytest.raises(InputError, match="missing.stl.*does not exist"):
        evaluate(tmp_path / "missing.stl", gt)
    garbage = tmp_path / "garbage.stl"
    garbage.write_bytes(b"\x00 this is not a mesh \x01" * 10)
    with pytest.raises(InputError, match="garbage.stl"):
        evaluate(garbage, gt)
    empty = tmp_path / "empty_folder"
    empty.mkdir()
    with pytest.raises(InputError, match="model.step"):
        evaluate(empty, gt)
    with pytest.raises(InputError, match="ground truth does not exist"):
        evaluate(gt, tmp_path / "nowhere.ply")
    with pytest.raises(InputError, match="no faces"):
        evaluate(trimesh.Trimesh(np.zeros((3, 3)), np.zeros((0, 3), dtype=np.int64)), gt)


def test_open_mesh_is_evaluated_but_not_valid() -> None:
    box = trimesh.creation.box()
    open_box = trimesh.Trimesh(box.vertices, box.faces[:-2], process=False)
    metrics = evaluate(open_box, box)
    assert metrics["valid"] is False
    # The winding number still calls the inside of a box with one open side inside (about 5/6).
    assert metrics["iou"] > 0.99
    inverted = trimesh.Trimesh(box.vertices, box.faces[:, ::-1], process=False)
    assert evaluate(inverted, box)["valid"] is False  # negative volume: inside out


def test_step_reconstruct_folder_and_cli(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from build123d import Box, export_step

    folder = tmp_path / "reconstruction"
    folder.mkdir()
    export_step(Box(2.0, 1.0, 0.5), str(folder / "model.step"))
    (folder / "program.json").write_text(json.dumps(PROGRAM))
    gt = tmp_path / "gt.stl"
    trimesh.creation.box([2.0, 1.0, 0.5]).export(gt)
    assert step_is_valid_solid(folder / "model.step") is True

    metrics = evaluate(folder, gt)
    assert metrics["valid"] is True
    assert metrics["num_primitives"] == 3
    assert metrics["iou"] > 0.99
    assert metrics["cd"] < 1.0

    assert main(["evaluate", str(folder), str(gt), "--json"]) == 0
    assert json.loads(capsys.readouterr().out) == metrics
    assert main(["evaluate", str(folder / "model.step"), str(gt), "--program", str(folder / "program.json")]) == 0
    assert "#P           3" in capsys.readouterr().out
    assert main(["evaluate", str(tmp_path / "nothing.step"), str(gt)]) == 1
    assert "nothing.step: prediction does not exist" in capsys.readouterr().err


def test_inside_test_agrees_on_both_winding_number_paths() -> None:
    # 20,480 faces x 100,000 points is past the exact path's limit, so this takes the fast one.
    ball = trimesh.creation.icosphere(subdivisions=5, radius=0.4)
    assert len(ball.faces) * EvaluationConfig().occupancy_points > EXACT_WINDING_PAIRS
    points = sampling.occupancy_points(100_000, sampling.generator(0, sampling.OCCUPANCY_STREAM))
    distance = np.linalg.norm(points, axis=1)
    clear = np.abs(distance - 0.4) > 0.002  # the tessellation is within 0.001 of the sphere
    fast = inside_by_winding_number(ball, points)
    exact = inside_by_winding_number(ball, points[:5000])
    assert np.array_equal(fast[clear], distance[clear] < 0.4)
    assert np.array_equal(exact, fast[:5000])


def test_prediction_in_normalized_coordinates(tmp_path: Path) -> None:
    gt = trimesh.creation.box([4.0, 2.0, 1.0])
    gt.apply_translation([10.0, -5.0, 3.0])
    normalized = trimesh.creation.box([1.0, 0.5, 0.25])  # the same box in the normalized frame
    assert evaluate(normalized, gt, pred_normalized=True)["iou"] == pytest.approx(1.0, abs=1e-3)
    assert evaluate(normalized, gt)["iou"] == 0.0  # read as input units it is far away

    folder = tmp_path / "normalized_run"
    folder.mkdir()
    from build123d import Box, export_step

    export_step(Box(1.0, 0.5, 0.25), str(folder / "model.step"))
    (folder / "report.json").write_text(json.dumps({"name": "box", "normalized": True}))
    gt_path = tmp_path / "gt.ply"
    gt.export(gt_path)
    metrics = evaluate(folder, gt_path)
    assert metrics["iou"] > 0.99 and metrics["cd"] < 1.0


def test_iou_of_a_slender_bar_is_measured_finely() -> None:
    # A bar 2 % by 2 % of its length holds about 40 of 100,000 points of the normalized cube, so the
    # cube's IoU moves by several per cent with one point; in the box holding both bars it is exact
    # to a few thousandths. Shifted by a tenth of its width, the IoU is 0.18 / 0.22.
    gt = trimesh.creation.box([0.2, 0.2, 10.0])
    shifted = trimesh.creation.box([0.2, 0.2, 10.0])
    shifted.apply_translation([0.02, 0.0, 0.0])
    assert evaluate(shifted, gt)["iou"] == pytest.approx(0.18 / 0.22, abs=0.005)
    assert evaluate(gt, gt)["iou"] == 1.0
