"""The paper's reconstruction metrics (supplement, section 1), plus IoU and validity.

All distances are measured on shapes normalized with the ground truth's bounding box: its centre
moves to the origin and its largest extent becomes 1, and the prediction gets the same transform
(so a prediction in the wrong place or at the wrong size is penalized, not forgiven).

- CD: E_{x in P} min_{y in G} |x - y|^2 + E_{y in G} min_{x in P} |x - y|^2 over 8,192 area-uniform
  samples of each surface, x 1000.
- NC: mean |n_x . n_y| between each sample and its nearest neighbour, both directions, averaged.
- ECD: the same CD restricted to samples near sharp edges, x 100.
- #P: extruded loops in the program.
- IoU: occupancy IoU on 100,000 seeded points in the normalized cube, inside = winding number >= 0.5.
- valid: the prediction is a closed, valid solid.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import trimesh
from scipy.spatial import cKDTree

from secad import layout
from secad.cad.program import count_primitives as count_loops
from secad.cad.program import load_program, validate_program
from secad.cad.refine.occupancy import occupancy_iou
from secad.data import geometry
from secad.data.geometry import EXACT_WINDING_PAIRS  # noqa: F401 (re-exported for tests)
from secad.errors import InputError
from secad.eval import sampling
from secad.eval.keys import METRIC_KEYS


@dataclass(frozen=True)
class EvaluationConfig:
    """The paper's protocol. Edge thresholds are BSP-Net's (Chen et al. 2020, evaluation/edge_from_point.py
    in czq142857/BSP-NET-original): a sample is an edge point when some other sample closer than
    0.01 (squared distance < 0.0001) has a normal with |n . n'| < 0.1, on the unit-normalized shape."""

    surface_samples: int = 8192
    edge_samples: int = 12000
    edge_radius: float = 0.01
    edge_normal_dot: float = 0.1
    # The IoU's points are uniform in the box that holds both shapes, not in the normalized cube: the
    # IoU is the same over any region that holds them, and a slender part fills a far larger share of
    # that box (a bar 1 % by 3 % of its length holds about 30 of the cube's 100,000 points).
    occupancy_points: int = 100_000
    # the IoU's inside test sums the winding number exactly up to this many triangle-point pairs and uses
    # libigl's fast, tree-based sum above it, where the exact one takes seconds on the long thin
    # triangles of tessellated cylinders; on closed meshes both give the same IoU (secad.data.geometry)
    exact_winding_pairs: int = 200_000_000
    cd_scale: float = 1000.0
    ecd_scale: float = 100.0


STEP_SUFFIXES = (".step", ".stp")


# ---------------------------------------------------------------------------------------------
# Point-set metrics


def chamfer_distance(points_a: np.ndarray, points_b: np.ndarray) -> float:
    """Sum of the two directional means of squared nearest-neighbour distances (unscaled)."""
    distance_ab, _ = cKDTree(points_b).query(points_a)
    distance_ba, _ = cKDTree(points_a).query(points_b)
    return float(np.mean(distance_ab**2) + np.mean(distance_ba**2))


def chamfer_and_normal_consistency(
    points_a: np.ndarray, normals_a: np.ndarray, points_b: np.ndarray, normals_b: np.ndarray
) -> tuple[float, float]:
    """(CD unscaled, NC) from one nearest-neighbour query each way."""
    distance_ab, nearest_in_b = cKDTree(points_b).query(points_a)
    distance_ba, nearest_in_a = cKDTree(points_a).query(points_b)
    chamfer = float(np.mean(distance_ab**2) + np.mean(distance_ba**2))
    # Absolute value: orientation is not part of the comparison (as in BSP-Net and the paper's sources).
    dot_ab = np.abs(np.einsum("ij,ij->i", normals_a, normals_b[nearest_in_b]))
    dot_ba = np.abs(np.einsum("ij,ij->i", normals_b, normals_a[nearest_in_a]))
    return chamfer, float((np.mean(dot_ab) + np.mean(dot_ba)) / 2.0)


def sharp_edge_mask(points: np.ndarray, normals: np.ndarray, radius: float, normal_dot: float) -> np.ndarray:
    """Samples that have a neighbour within `radius` whose normal is nearly perpendicular to theirs.

    BSP-Net's rule: |n_i . n_j| < normal_dot for some j with |p_i - p_j| < radius.
    """
    pairs = cKDTree(points).query_pairs(radius, output_type="ndarray")
    mask = np.zeros(len(points), dtype=bool)
    if len(pairs) == 0:
        return mask
    dots = np.abs(np.einsum("ij,ij->i", normals[pairs[:, 0]], normals[pairs[:, 1]]))
    sharp = pairs[dots < normal_dot]
    mask[sharp[:, 0]] = True
    mask[sharp[:, 1]] = True
    return mask


def edge_chamfer_distance(edges_a: np.ndarray, edges_b: np.ndarray) -> float:
    """CD between two edge point sets (unscaled).

    A shape without sharp edges (a sphere) has an empty set. Both empty: 0. One empty: BSP-Net's
    convention, which stands a single point at the origin in for the empty set, so that missing all
    edges costs about as much as the edges' distance from the centre.
    """
    if len(edges_a) == 0 and len(edges_b) == 0:
        return 0.0
    if len(edges_a) == 0:
        edges_a = np.zeros((1, 3))
    if len(edges_b) == 0:
        edges_b = np.zeros((1, 3))
    return chamfer_distance(edges_a, edges_b)


# ---------------------------------------------------------------------------------------------
# Inputs


def count_primitives(program: dict[str, Any] | str | os.PathLike[str]) -> int:
    """#P of a program (a dict or a program.json file), checked against the program schema."""
    if isinstance(program, dict):
        return count_loops(validate_program(program))
    return count_loops(load_program(program))


def resolve_prediction(pred: str | os.PathLike[str]) -> tuple[Path, Path | None]:
    """A prediction path as (shape file, program.json or None): a reconstruct folder gives its model."""
    path = Path(pred)
    if not path.exists():
        raise InputError(path, "prediction does not exist")
    if path.is_dir():
        model = path / layout.MODEL_STEP
        if not model.is_file():
            raise InputError(path, f"folder has no {layout.MODEL_STEP} (is it a `secad reconstruct` output?)")
        program = path / layout.PROGRAM_JSON
        return model, program if program.is_file() else None
    return path, None


def _load(shape: trimesh.Trimesh | str | os.PathLike[str], role: str) -> trimesh.Trimesh:
    from secad.data.mesh import check_mesh, load_mesh

    if isinstance(shape, trimesh.Trimesh):
        check_mesh(shape, f"{role} mesh")
        return shape
    # An inside-out prediction is the model's fault and must count as invalid, so only the ground
    # truth has its orientation fixed.
    return load_mesh(shape, fix_orientation=role != "prediction")


def mesh_is_valid_solid(mesh: trimesh.Trimesh) -> bool:
    """Watertight, consistently wound and enclosing a positive volume (outward normals)."""
    return bool(mesh.is_watertight and mesh.is_winding_consistent and float(mesh.volume) > 0)


def step_is_valid_solid(path: str | os.PathLike[str]) -> bool:
    """At least one solid; OpenCascade's BRepCheck_Analyzer passes; every shell is closed; volume > 0."""
    from secad.data.mesh import read_step

    return shape_is_valid_solid(read_step(path).wrapped)


def shape_is_valid_solid(shape: Any) -> bool:
    """`step_is_valid_solid` of an OpenCascade shape (a TopoDS_Shape) already read."""
    from OCP.BRep import BRep_Tool
    from OCP.BRepCheck import BRepCheck_Analyzer
    from OCP.BRepGProp import BRepGProp
    from OCP.GProp import GProp_GProps
    from OCP.TopAbs import TopAbs_SHELL, TopAbs_SOLID
    from OCP.TopExp import TopExp_Explorer

    solids = TopExp_Explorer(shape, TopAbs_SOLID)
    if not solids.More():
        return False
    if not BRepCheck_Analyzer(shape).IsValid():
        return False
    shells = TopExp_Explorer(shape, TopAbs_SHELL)
    while shells.More():
        if not BRep_Tool.IsClosed_s(shells.Current()):
            return False
        shells.Next()
    properties = GProp_GProps()
    BRepGProp.VolumeProperties_s(shape, properties)
    return bool(properties.Mass() > 0)


def inside_by_winding_number(
    mesh: trimesh.Trimesh, points: np.ndarray, exact_pairs: int = geometry.EXACT_WINDING_PAIRS
) -> np.ndarray:
    """Generalized winding number >= 0.5 of each point: robust to the small gaps and overlaps of real
    tessellations (the exact sum up to `exact_pairs` triangle-point pairs, libigl's fast one above)."""
    return geometry.winding_numbers(mesh, points, exact_pairs) >= 0.5


def folder_is_normalized(folder: Path) -> bool:
    """Whether a `secad reconstruct` folder's model is in normalized units (its report.json says so)."""
    return bool((layout.read_report(folder) or {}).get("normalized", False))


def load_prediction(path: Path) -> tuple[trimesh.Trimesh, bool]:
    """The prediction's mesh and whether it is a valid solid; a STEP file is read once for both."""
    if path.suffix.lower() in STEP_SUFFIXES:
        from secad.data.mesh import load_mesh, read_step

        shape = read_step(path)
        # An inside-out prediction is the model's fault and must count as invalid: no orientation fix.
        mesh = load_mesh(path, fix_orientation=False, step_shape=shape)
        return mesh, shape_is_valid_solid(shape.wrapped)
    mesh = _load(path, "prediction")
    return mesh, mesh_is_valid_solid(mesh)


def _transformed(mesh: trimesh.Trimesh, center: np.ndarray, scale: float) -> trimesh.Trimesh:
    vertices = (np.asarray(mesh.vertices, dtype=np.float64) - center) / scale
    return trimesh.Trimesh(vertices, np.asarray(mesh.faces), process=False)


# ---------------------------------------------------------------------------------------------
# The evaluation


def _prediction(
    pred: trimesh.Trimesh | str | os.PathLike[str],
    program: dict[str, Any] | str | os.PathLike[str] | None,
    pred_normalized: bool | None,
) -> tuple[trimesh.Trimesh, bool, dict[str, Any] | str | os.PathLike[str] | None, bool | None]:
    """The prediction's mesh and validity, its program (a folder's own unless one is given) and whether
    it is in the ground truth's normalized frame (for a folder, what its report.json says unless given)."""
    if isinstance(pred, trimesh.Trimesh):
        pred_mesh = _load(pred, "prediction")
        return pred_mesh, mesh_is_valid_solid(pred_mesh), program, pred_normalized
    pred_path, folder_program = resolve_prediction(pred)
    if program is None:
        program = folder_program
    if pred_normalized is None and Path(pred).is_dir():
        pred_normalized = folder_is_normalized(Path(pred))
    pred_mesh, valid = load_prediction(pred_path)
    return pred_mesh, valid, program, pred_normalized


def evaluate(
    pred: trimesh.Trimesh | str | os.PathLike[str],
    gt: trimesh.Trimesh | str | os.PathLike[str],
    program: dict[str, Any] | str | os.PathLike[str] | None = None,
    *,
    seed: int = 0,
    pred_normalized: bool | None = None,
    config: EvaluationConfig | None = None,
    scan: Any = None,
) -> dict[str, Any]:
    """Compare a prediction with the ground truth; returns the JSON-ready dict of `METRIC_KEYS`.

    `pred` and `gt` are meshes or paths to mesh/STEP files (`gt` also a point cloud: see
    `evaluate_against_points`, which `scan` goes to); `pred` may also be a `secad reconstruct`
    output folder (its model.step, and its program.json unless `program` is given). `num_primitives`
    is None without a program. `pred_normalized`: the prediction is already in the ground truth's
    normalized frame (a reconstruction written with `normalized=True`), so only the ground truth
    is normalized; None means False, or for a folder what its report.json says. Raises
    `InputError` for a missing or unreadable input.
    """
    from secad.data.geometry import normalization
    from secad.data.pointcloud import is_point_cloud_file

    config = config or EvaluationConfig()
    if not isinstance(gt, trimesh.Trimesh) and is_point_cloud_file(gt):
        return evaluate_against_points(pred, gt, program, seed=seed, pred_normalized=pred_normalized, config=config,
                                       scan=scan)
    pred_mesh, valid, program, pred_normalized = _prediction(pred, program, pred_normalized)
    if not isinstance(gt, trimesh.Trimesh) and not Path(gt).exists():
        raise InputError(gt, "ground truth does not exist")
    gt_mesh = _load(gt, "ground truth")
    num_primitives = count_primitives(program) if program is not None else None

    center, scale = normalization(gt_mesh)
    gt_unit = _transformed(gt_mesh, center, scale)
    if pred_normalized:
        pred_unit = pred_mesh
    else:
        pred_unit = _transformed(pred_mesh, center, scale)

    # The same seed for both shapes: identical meshes get identical samples (CD 0, NC 1 exactly);
    # different meshes get unrelated samples.
    gt_points, gt_normals = sampling.sample_surface(
        gt_unit, config.surface_samples, sampling.generator(seed, sampling.SURFACE_STREAM)
    )
    pred_points, pred_normals = sampling.sample_surface(
        pred_unit, config.surface_samples, sampling.generator(seed, sampling.SURFACE_STREAM)
    )
    chamfer, normal_consistency = chamfer_and_normal_consistency(pred_points, pred_normals, gt_points, gt_normals)

    edge_sets = []
    for mesh in (pred_unit, gt_unit):
        points, normals = sampling.sample_surface(
            mesh, config.edge_samples, sampling.generator(seed, sampling.EDGE_STREAM)
        )
        edge_sets.append(points[sharp_edge_mask(points, normals, config.edge_radius, config.edge_normal_dot)])
    edge_chamfer = edge_chamfer_distance(edge_sets[0], edge_sets[1])

    queries = sampling.occupancy_points(config.occupancy_points, sampling.generator(seed, sampling.OCCUPANCY_STREAM),
                                        sampling.joint_bounds(pred_unit.bounds, gt_unit.bounds))
    pairs = config.exact_winding_pairs
    iou = occupancy_iou(
        inside_by_winding_number(pred_unit, queries, pairs), inside_by_winding_number(gt_unit, queries, pairs)
    )
    return {
        "cd": chamfer * config.cd_scale,
        "ecd": edge_chamfer * config.ecd_scale,
        "nc": normal_consistency,
        "num_primitives": num_primitives,
        "iou": iou,
        "valid": valid,
    }


def format_metrics(metrics: dict[str, Any]) -> str:
    """Human-readable lines for the terminal."""
    labels = {
        "cd": "CD (x1000)",
        "ecd": "ECD (x100)",
        "nc": "NC",
        "num_primitives": "#P",
        "iou": "IoU",
        "valid": "valid solid",
    }
    lines = []
    for key in METRIC_KEYS:
        value = metrics.get(key)
        if isinstance(value, bool) or value is None:
            text = "n/a" if value is None else ("yes" if value else "no")
        elif isinstance(value, int):
            text = str(value)
        else:
            text = f"{value:.4f}"
        lines.append(f"{labels[key]:<12} {text}")
    return "\n".join(lines)

# ---------------------------------------------------------------------------------------------
# The paper's metrics where the ground truth is a point cloud (a scan) rather than a mesh.
#
# The cloud is cleaned as `secad prepare` cleans it (`secad.data.scan`: outliers removed, normals given or
# estimated) and both shapes are normalized with the bounding box of the cleaned points, the frame the
# reconstruction was made in. Then:
#
# - CD: as for meshes, between 8,192 area-uniform samples of the prediction and 8,192 of the cleaned
#   points drawn with probability proportional to the area each stands for (so an unevenly dense scan
#   is weighed as a surface, not by its point count), x 1000.
# - NC: only where the file gives normals (estimated normals would measure the estimate); None otherwise.
# - ECD: BSP-Net's sharp-edge rule needs normals that change abruptly at edges, which the file's normals
#   can give and estimated ones (smoothed over their neighbours) cannot: computed on 12,000 drawn points
#   where the file gives normals, None otherwise.
# - IoU: the inside test of preparation (fast winding number of the oriented points) against the
#   prediction's winding number, on the usual 100,000 fixed points.


def _draw(scan: Any, count: int, rng: np.random.Generator) -> np.ndarray:
    """Indices of `count` measured points (not those closing an unseen side) drawn with probability
    proportional to their areas."""
    areas = scan.areas[:len(scan.points) - scan.closing_points]
    return rng.choice(len(areas), count, p=areas / areas.sum())


def evaluate_against_points(
    pred: trimesh.Trimesh | str | os.PathLike[str],
    cloud: str | os.PathLike[str],
    program: dict[str, Any] | str | os.PathLike[str] | None = None,
    *,
    seed: int = 0,
    pred_normalized: bool | None = None,
    config: Any = None,
    scan: Any = None,
) -> dict[str, Any]:
    """As `secad.eval.evaluate`, with a point-cloud file as the ground truth.

    Returns the metrics dict (`METRIC_KEYS`, NC and ECD None where the cloud has no normals) with
    "ground_truth": "points" and a "note" on what was measured against what. `scan`: the cloud as
    `secad.data.scan.load_scan` cleaned it for its reconstruction (a `Scan`), so that it is not cleaned
    again; None: cleaned here the same way.
    """
    from secad.data.scan import load_scan, scan_normalization
    from secad.data.shape import shape_seed

    config = config or EvaluationConfig()
    cloud_path = Path(cloud)
    if not cloud_path.exists():
        raise InputError(cloud_path, "ground truth does not exist")
    pred_mesh, valid, program, pred_normalized = _prediction(pred, program, pred_normalized)
    # The same cleaning (and, for a very dense cloud, the same thinning) as preparation gave this shape.
    if scan is None:
        scan = load_scan(cloud_path, seed=shape_seed(cloud_path.stem, 0))
    num_primitives = count_primitives(program) if program is not None else None

    center, scale = scan_normalization(scan)
    gt = scan.normalized(center, scale)
    pred_unit = pred_mesh if pred_normalized else _transformed(pred_mesh, center, scale)

    gt_index = _draw(gt, config.surface_samples, sampling.generator(seed, sampling.SURFACE_STREAM))
    pred_points, pred_normals = sampling.sample_surface(
        pred_unit, config.surface_samples, sampling.generator(seed, sampling.SURFACE_STREAM)
    )
    if scan.normals_given:
        chamfer, normal_consistency = chamfer_and_normal_consistency(
            pred_points, pred_normals, gt.points[gt_index], gt.normals[gt_index]
        )
        points, normals = sampling.sample_surface(
            pred_unit, config.edge_samples, sampling.generator(seed, sampling.EDGE_STREAM)
        )
        pred_edges = points[sharp_edge_mask(points, normals, config.edge_radius, config.edge_normal_dot)]
        edge_index = _draw(gt, config.edge_samples, sampling.generator(seed, sampling.EDGE_STREAM))
        gt_mask = sharp_edge_mask(gt.points[edge_index], gt.normals[edge_index], config.edge_radius,
                                          config.edge_normal_dot)
        edge_chamfer: float | None = edge_chamfer_distance(pred_edges, gt.points[edge_index][gt_mask])
        note = "ground truth: the cleaned input points and their normals"
    else:
        chamfer = chamfer_distance(pred_points, gt.points[gt_index])
        normal_consistency = edge_chamfer = None
        note = "ground truth: the cleaned input points; they have no normals, so NC and ECD are not measured"

    gt_bounds = np.stack([gt.points.min(axis=0), gt.points.max(axis=0)])
    queries = sampling.occupancy_points(config.occupancy_points, sampling.generator(seed, sampling.OCCUPANCY_STREAM),
                                        sampling.joint_bounds(pred_unit.bounds, gt_bounds))
    pred_inside = inside_by_winding_number(pred_unit, queries, config.exact_winding_pairs)
    iou = occupancy_iou(pred_inside, gt.inside(queries))
    return {
        "cd": chamfer * config.cd_scale,
        "ecd": None if edge_chamfer is None else edge_chamfer * config.ecd_scale,
        "nc": normal_consistency,
        "num_primitives": num_primitives,
        "iou": iou,
        "valid": valid,
        "ground_truth": "points",
        "note": note,
    }
