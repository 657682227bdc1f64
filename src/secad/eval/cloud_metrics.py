"""The paper's metrics where the ground truth is a point cloud (a scan) rather than a mesh.

The cloud is cleaned as `secad prepare` cleans it (`secad.data.scan`: outliers removed, normals given or
estimated) and both shapes are normalized with the bounding box of the cleaned points, the frame the
reconstruction was made in. Then:

- CD: as for meshes, between 8,192 area-uniform samples of the prediction and 8,192 of the cleaned
  points drawn with probability proportional to the area each stands for (so an unevenly dense scan
  is weighed as a surface, not by its point count), x 1000.
- NC: only where the file gives normals (estimated normals would measure the estimate); None otherwise.
- ECD: BSP-Net's sharp-edge rule needs normals that change abruptly at edges, which the file's normals
  can give and estimated ones (smoothed over their neighbours) cannot: computed on 12,000 drawn points
  where the file gives normals, None otherwise.
- IoU: the inside test of preparation (fast winding number of the oriented points) against the
  prediction's winding number, on the usual 100,000 fixed points.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
import trimesh

from secad.data.scan import Scan, load_scan, scan_normalization
from secad.errors import InputError
from secad.eval import sampling


def _draw(scan: Scan, count: int, rng: np.random.Generator) -> np.ndarray:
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
) -> dict[str, Any]:
    """As `secad.eval.metrics.evaluate`, with a point-cloud file as the ground truth.

    Returns the metrics dict (`METRIC_KEYS`, NC and ECD None where the cloud has no normals) with
    "ground_truth": "points" and a "note" on what was measured against what.
    """
    from secad.data.shape import shape_seed
    from secad.eval import metrics

    config = config or metrics.EvaluationConfig()
    cloud_path = Path(cloud)
    if not cloud_path.exists():
        raise InputError(cloud_path, "ground truth does not exist")
    if isinstance(pred, trimesh.Trimesh):
        pred_mesh = metrics._load(pred, "prediction")
        valid = metrics.mesh_is_valid_solid(pred_mesh)
    else:
        pred_path, folder_program = metrics.resolve_prediction(pred)
        if program is None:
            program = folder_program
        if pred_normalized is None and Path(pred).is_dir():
            pred_normalized = metrics.folder_is_normalized(Path(pred))
        pred_mesh, valid = metrics.load_prediction(pred_path)
    # The same cleaning (and, for a very dense cloud, the same thinning) as preparation gave this shape.
    scan = load_scan(cloud_path, seed=shape_seed(cloud_path.stem, 0))
    num_primitives = metrics.count_primitives(program) if program is not None else None

    center, scale = scan_normalization(scan)
    gt = scan.normalized(center, scale)
    pred_unit = pred_mesh if pred_normalized else metrics._transformed(pred_mesh, center, scale)

    gt_index = _draw(gt, config.surface_samples, sampling.generator(seed, sampling.SURFACE_STREAM))
    pred_points, pred_normals = sampling.sample_surface(
        pred_unit, config.surface_samples, sampling.generator(seed, sampling.SURFACE_STREAM)
    )
    if scan.normals_given:
        chamfer, normal_consistency = metrics.chamfer_and_normal_consistency(
            pred_points, pred_normals, gt.points[gt_index], gt.normals[gt_index]
        )
        points, normals = sampling.sample_surface(
            pred_unit, config.edge_samples, sampling.generator(seed, sampling.EDGE_STREAM)
        )
        pred_edges = points[metrics.sharp_edge_mask(points, normals, config.edge_radius, config.edge_normal_dot)]
        edge_index = _draw(gt, config.edge_samples, sampling.generator(seed, sampling.EDGE_STREAM))
        gt_mask = metrics.sharp_edge_mask(gt.points[edge_index], gt.normals[edge_index], config.edge_radius,
                                          config.edge_normal_dot)
        edge_chamfer: float | None = metrics.edge_chamfer_distance(pred_edges, gt.points[edge_index][gt_mask])
        note = "ground truth: the cleaned input points and their normals"
    else:
        chamfer = metrics.chamfer_distance(pred_points, gt.points[gt_index])
        normal_consistency = edge_chamfer = None
        note = "ground truth: the cleaned input points; they have no normals, so NC and ECD are not measured"

    queries = sampling.occupancy_points(config.occupancy_points, sampling.generator(seed, sampling.OCCUPANCY_STREAM))
    pred_inside = metrics.inside_by_winding_number(pred_unit, queries, config.exact_winding_pairs)
    iou = metrics.occupancy_iou(pred_inside, gt.inside(queries))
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
