"""One shape end to end: prepare -> fine-tune -> convert -> evaluate, into one output folder."""

from __future__ import annotations

import dataclasses
import logging
import time
from pathlib import Path
from typing import Any

import numpy as np

from secad.errors import InputError

log = logging.getLogger(__name__)

H5_SUFFIXES = (".h5", ".hdf5")


def _voxel_surface(shape: Any, normalized: bool) -> Any:
    """The ground truth of a dataset entry, which has no mesh: the surface of its voxels."""
    import trimesh
    from skimage.measure import marching_cubes

    resolution = shape.voxels.shape[0]
    padded = np.pad(shape.voxels.astype(np.float32), 1)
    vertices, faces, _, _ = marching_cubes(padded, level=0.5)
    vertices = (vertices - 1 + 0.5) / resolution - 0.5
    if not normalized:
        vertices = vertices * float(shape.scale) + np.asarray(shape.center)
    return trimesh.Trimesh(vertices, faces[:, ::-1], process=True)


def reconstruct(
    input_path: str | Path,
    out_dir: str | Path,
    *,
    weights: str | Path | None = None,
    steps: int | None = None,
    weighting: str | None = None,
    curves: str = "lines-arcs",
    normalized: bool = False,
    index: int | None = None,
    name: str | None = None,
    mc_resolution: int = 256,
    grid: int = 256,
    trim: bool = True,
    progress: bool = False,
) -> dict[str, Any]:
    """Reconstruct one mesh (or one entry of a prepared .h5 file, by `index` or `name`) as a CAD
    model in `out_dir`; returns the report, which is also out_dir/report.json.

    `weights` None fine-tunes from the default weights (`secad.train.weights.default_weights`), "none"
    from the initialization."""
    from secad.atomic import check_writable
    from secad.train.weights import resolve_weights

    weights = resolve_weights(weights)  # None: the shipped weights (or $SECAD_WEIGHTS); "none": initialization
    input_path = Path(input_path)
    if not input_path.exists():
        raise InputError(input_path, "no such file")
    # Before minutes of fine-tuning, not after: an output folder that cannot be written (read-only, not
    # a folder) is an error now. A disk that fills up meanwhile still fails the write, leaving nothing.
    check_writable(out_dir)

    from secad.cad.convert import ConvertConfig, convert_field, write_outputs
    from secad.train.config import FinetuneConfig
    from secad.train.finetune import finetune_shape, shape_field

    config = ConvertConfig(grid=grid, curves=curves, normalized=normalized, mc_resolution=mc_resolution, trim=trim)
    timings: dict[str, float] = {}
    total_started = time.perf_counter()

    started = time.perf_counter()
    is_dataset = input_path.suffix.lower() in H5_SUFFIXES
    if is_dataset:
        from secad.data.dataset import read_shape

        shape = read_shape(input_path, index=index, name=name)
    else:
        if index is not None or name is not None:
            raise InputError(input_path, "--index and --name select an entry of a prepared .h5 file, not of a mesh")
        from secad.data.prepare import prepare_shape

        shape = prepare_shape(input_path)
    timings["prepare"] = time.perf_counter() - started

    started = time.perf_counter()
    finetune_config = FinetuneConfig(steps=steps, weighting=weighting)
    finetune_config.weighting_for(pretrained=weights is not None)  # an unknown weighting fails before any work
    state = finetune_shape(shape, weights, finetune_config, progress=progress)
    timings["finetune"] = time.perf_counter() - started

    started = time.perf_counter()
    field = shape_field(state)
    config = dataclasses.replace(config, eta=state.model_config.eta, phi=state.model_config.phi)
    result = convert_field(field, config)
    timings["convert"] = time.perf_counter() - started
    program = result.program

    def evaluate_and_time(folder: Path, report: dict[str, Any]) -> None:
        evaluate_started = time.perf_counter()
        report["metrics"] = None
        try:
            from secad.eval.metrics import evaluate
        except ImportError as error:
            report["metrics_note"] = f"not evaluated: the evaluation module is missing ({error})"
            log.warning(report["metrics_note"])
        else:
            if result.valid:
                ground_truth = _voxel_surface(shape, normalized) if is_dataset else input_path
                report["metrics"] = evaluate(folder / "model.step", ground_truth, program=program)
                if is_dataset:
                    report["metrics_note"] = "ground truth: the surface of the entry's voxels"
            else:
                report["metrics_note"] = "not evaluated: no valid solid"
        timings["evaluate"] = time.perf_counter() - evaluate_started
        writing = ("export", "sketch_files", "marching_cubes")
        timings["convert"] += sum(report["convert_stages"].get(stage, 0.0) for stage in writing)
        timings["total"] = time.perf_counter() - total_started
        report["timings"] = {key: round(value, 3) for key, value in timings.items()}
        report["finetune"] = {
            "steps": state.steps,
            "weights": str(weights) if weights else None,
            "weighting": finetune_config.weighting_for(pretrained=weights is not None),
            **state.metrics,
        }

    report_extra: dict[str, Any] = {"name": shape.name, "input": str(input_path.resolve())}
    if is_dataset:
        report_extra["input_entry"] = shape.name
    if shape.preparation is not None:
        report_extra["preparation"] = shape.preparation
    report = write_outputs(result, out_dir, report_extra=report_extra, before_commit=evaluate_and_time)

    try:
        from secad.eval.report import write_report
    except ImportError:
        log.info("no secad.eval.report: report.html not written")
    else:
        write_report(out_dir, input_mesh=None if is_dataset else input_path)
    return report
