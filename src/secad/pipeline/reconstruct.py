"""One shape end to end: prepare -> fine-tune -> convert -> evaluate, into one model folder."""

from __future__ import annotations

import dataclasses
import logging
import time
from pathlib import Path
from typing import Any

import numpy as np

from secad import layout
from secad.errors import InputError
from secad.pipeline.options import RunOptions

log = logging.getLogger(__name__)

HDF5_SUFFIXES = (".h5", ".hdf5")
# The stages report.json times, and the columns of the batch and benchmark summaries.
TIMED_STAGES = ("prepare", "finetune", "convert", "evaluate", "total")


def voxel_surface(shape: Any, normalized: bool) -> Any:
    """The ground truth of a dataset entry, which has no mesh: the surface of its voxels (a trimesh),
    in the input's units unless `normalized`."""
    import trimesh
    from skimage.measure import marching_cubes

    resolution = shape.voxels.shape[0]
    padded = np.pad(shape.voxels.astype(np.float32), 1)
    vertices, faces, _, _ = marching_cubes(padded, level=0.5)
    vertices = (vertices - 1 + 0.5) / resolution - 0.5
    if not normalized:
        vertices = vertices * float(shape.scale) + np.asarray(shape.center)
    return trimesh.Trimesh(vertices, faces[:, ::-1], process=True)


def load_input(input_path: Path, index: int | None = None, name: str | None = None) -> Any:
    """The PreparedShape of a mesh, STEP or point-cloud file, or of one entry of a prepared .h5 file
    (by `index` or `name`)."""
    if input_path.suffix.lower() in HDF5_SUFFIXES:
        from secad.data.dataset import read_shape

        return read_shape(input_path, index=index, name=name)
    if index is not None or name is not None:
        raise InputError(input_path, "--index and --name select an entry of a prepared .h5 file, not of a mesh")
    from secad.data.prepare import prepare_shape

    return prepare_shape(input_path)


def convert_state(state: Any, options: RunOptions) -> Any:
    """The CAD conversion of a fine-tuned state (a ConversionResult)."""
    from secad.cad.convert import convert_field
    from secad.train.finetune import shape_field

    return convert_field(shape_field(state), options.convert)


def write_conversion(
    result: Any,
    out_dir: str | Path,
    options: RunOptions,
    *,
    state: Any,
    report_extra: dict[str, Any] | None = None,
    before_commit: Any = None,
) -> dict[str, Any]:
    """The model folder of a conversion: the CAD files (secad.cad.outputs), mc.obj of the learned field,
    and the fine-tuned state it came from (so that the folder can be converted, edited or interpolated
    again without fine-tuning); returns the report."""
    from secad.cad.convert import write_outputs
    from secad.pipeline.field_mesh import write_field_mesh
    from secad.train.finetune import save_finetuned

    normalized = options.convert.normalized
    units_factor = 1.0 if normalized else float(result.field.scale)
    units_shift = np.zeros(3) if normalized else np.asarray(result.field.center, dtype=np.float64)

    def add_field_files(folder: Path, report: dict[str, Any]) -> None:
        started = time.perf_counter()
        report["marching_cubes"] = None
        if options.field_mesh.resolution > 0 and result.field.occupancy is not None:
            report["marching_cubes"] = write_field_mesh(
                result,
                folder / layout.FIELD_MESH,
                options.field_mesh,
                eta=state.model_config.eta,
                phi=state.model_config.phi,
                units_factor=units_factor,
                units_shift=units_shift,
            )
            if "faces" in report["marching_cubes"]:
                report["files"].append(layout.FIELD_MESH)
        report["convert_stages"]["marching_cubes"] = round(time.perf_counter() - started, 4)
        save_finetuned(state, folder / layout.STATE)
        report["files"].append(layout.STATE)
        if before_commit is not None:
            before_commit(folder, report)

    extra = {"field_mesh_config": dataclasses.asdict(options.field_mesh), **(report_extra or {})}
    return write_outputs(result, out_dir, report_extra=extra, before_commit=add_field_files)


def reconstruct(
    input_path: str | Path,
    out_dir: str | Path,
    options: RunOptions | None = None,
    *,
    index: int | None = None,
    name: str | None = None,
    progress: bool = False,
    report_assets: Path | None = None,
) -> dict[str, Any]:
    """Reconstruct one mesh (or one entry of a prepared .h5 file, by `index` or `name`) as a CAD
    model in `out_dir`, with report.html; returns the report, which is also out_dir/report.json.
    `report_assets`: a folder whose copy of the viewer's scripts the page shares (a batch's) instead
    of holding its own."""
    from secad.atomic import check_writable
    from secad.eval.metrics import evaluate
    from secad.eval.report import write_report
    from secad.train.finetune import finetune_shape
    from secad.train.weights import resolve_weights

    options = options or RunOptions()
    weights = resolve_weights(options.weights)
    input_path = Path(input_path)
    if not input_path.exists():
        raise InputError(input_path, "no such file")
    # Before minutes of fine-tuning, not after: an output folder that cannot be written (read-only, not
    # a folder) is an error now. A disk that fills up meanwhile still fails the write, leaving nothing.
    check_writable(out_dir)

    timings: dict[str, float] = {}
    total_started = time.perf_counter()
    started = time.perf_counter()
    is_dataset = input_path.suffix.lower() in HDF5_SUFFIXES
    shape = load_input(input_path, index, name)
    timings["prepare"] = time.perf_counter() - started

    started = time.perf_counter()
    state = finetune_shape(shape, weights, options.finetune, progress=progress)
    timings["finetune"] = time.perf_counter() - started

    started = time.perf_counter()
    result = convert_state(state, options)
    timings["convert"] = time.perf_counter() - started

    def evaluate_and_time(folder: Path, report: dict[str, Any]) -> None:
        evaluate_started = time.perf_counter()
        report["metrics"] = None
        if result.valid:
            ground_truth = voxel_surface(shape, options.convert.normalized) if is_dataset else input_path
            report["metrics"] = evaluate(
                folder / layout.MODEL_STEP,
                ground_truth,
                program=result.program,
                pred_normalized=options.convert.normalized,
            )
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
            "weighting": options.finetune.weighting_for(pretrained=weights is not None),
            **state.metrics,
        }

    report_extra: dict[str, Any] = {"name": shape.name, "input": str(input_path.resolve())}
    if is_dataset:
        report_extra["input_entry"] = shape.name
    if shape.preparation is not None:
        report_extra["preparation"] = shape.preparation
    report = write_conversion(
        result, out_dir, options, state=state, report_extra=report_extra, before_commit=evaluate_and_time
    )
    write_report(out_dir, input_mesh=None if is_dataset else input_path, shared_assets=report_assets)
    return report
