"""`secad bench image`: single-view reconstruction of held-apart views, beside the voxel input.

Each shape is rendered from viewpoints drawn with a seed the training renders did not use, each picture
is reconstructed as `secad reconstruct PICTURE` does, and the model is scored against the mesh by the
paper's protocol (both normalized by the mesh's bounding box). Beside it, the same shape's voxels through
the same network without refinement or fine-tune: how much of the network's own result the picture keeps.

Resumable as `secad bench quality`: each shape's folder (DIR/shapes/<name>/: views/, view_KK/, voxel/,
report.json) appears complete or not at all, and a rerun reads back the finished ones.
"""

from __future__ import annotations

import csv
import dataclasses
import datetime
import logging
import statistics
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from secad import layout
from secad.atomic import atomic_directory, atomic_open, remove_stale_temporaries
from secad.errors import InputError, SecadError
from secad.eval.keys import METRIC_KEYS
from secad.pipeline.jobs import ShapeJob, ShapeOutcome, make_output_folder, run_benchmark_jobs
from secad.pipeline.options import RunOptions
from secad.pipeline.quality import _cell, _metric_row, collect_jobs, shape_dir, summarize

log = logging.getLogger(__name__)

VOXEL_KEYS = tuple(f"network_{key}" for key in METRIC_KEYS)  # the voxel input's metrics, as quality's network_
CSV_COLUMNS = ("name", *METRIC_KEYS, "views", "views_valid", "views_moved", "worst_view_iou", *VOXEL_KEYS, "image_s",
               "voxel_s", "error")


@dataclass(frozen=True)
class ImageBenchConfig:
    """A single-view benchmark run: the first `n` shapes, `views` pictures of each, and the options."""

    n: int = 50
    views: int = 2
    # The viewpoints' seed: the training renders are drawn with RenderConfig's own (0), so any other draws
    # viewpoints the encoder has not seen.
    seed: int = 1000
    workers: int = 1
    options: RunOptions = field(default_factory=RunOptions)


def _normalized(options: RunOptions) -> RunOptions:
    """The run's options with models in the mesh's normalized frame, the protocol's."""
    return dataclasses.replace(options, convert=dataclasses.replace(options.convert, normalized=True))


def voxel_options(options: RunOptions) -> RunOptions:
    """The voxel input through the network alone: the pre-trained proposal, no fine-tune, no refinement."""
    normalized = _normalized(options)
    return dataclasses.replace(
        normalized,
        refine=dataclasses.replace(normalized.refine, mode="none"),
        finetune=dataclasses.replace(normalized.finetune, steps=0, weighting="balanced"),
    )


def run_image_shape(job: ShapeJob, out_dir: Path, config: ImageBenchConfig) -> dict[str, Any]:
    """Render, reconstruct and score one shape's views and its voxel input into its benchmark folder."""
    import json

    from PIL import Image

    from secad.data.render import CAMERAS_FILE, RenderConfig, render_shape
    from secad.eval.metrics import evaluate
    from secad.pipeline.reconstruct import reconstruct, reconstruct_image

    if not job.is_mesh:
        raise InputError(job.input_path, f"entry {job.index} of a prepared dataset has no mesh to render")
    options = _normalized(config.options)
    with atomic_directory(shape_dir(out_dir, job.name)) as folder:
        images, cameras = render_shape(job.input_path, RenderConfig(views=config.views, seed=config.seed))
        (folder / "views").mkdir()
        for view, image in zip(cameras["views"], images, strict=True):
            Image.fromarray(image, mode="L").save(folder / "views" / view["file"])
        (folder / "views" / CAMERAS_FILE).write_text(json.dumps(cameras, indent=1) + "\n")
        views = []
        for index, view in enumerate(cameras["views"]):
            started = time.perf_counter()
            target = folder / f"view_{index:02d}"
            report = reconstruct_image(folder / "views" / view["file"], target, options)
            metrics = evaluate(target / layout.MODEL_STEP, job.input_path, program=target / layout.PROGRAM_JSON,
                               pred_normalized=True) if report["valid"] else None
            views.append({"file": view["file"], "azimuth_degrees": view["azimuth_degrees"],
                          "elevation_degrees": view["elevation_degrees"], "valid": bool(report["valid"]),
                          "moved_to_training_shape": report["image_encoder"]["code"].get("training_shape"),
                          "metrics": metrics, "seconds": round(time.perf_counter() - started, 3)})
        started = time.perf_counter()
        voxel = reconstruct(job.input_path, folder / "voxel", voxel_options(config.options))
        summary = {
            "name": job.name,
            "input": str(job.input_path),
            "views": views,
            "voxel": {"valid": bool(voxel["valid"]), "metrics": voxel.get("metrics"),
                      "seconds": round(time.perf_counter() - started, 3)},
        }
        (folder / layout.REPORT_JSON).write_text(json.dumps(summary, indent=1) + "\n")
    return summary


def row_from_summary(name: str, summary: dict[str, Any] | None, error: str | None = None) -> dict[str, Any]:
    """One results.csv row: the views' mean metrics, their validity, the voxel input's metrics."""
    row: dict[str, Any] = dict.fromkeys(CSV_COLUMNS)
    row["name"], row["error"] = name, error
    if summary is None:
        return row
    views = summary["views"]
    scored = [view["metrics"] for view in views if view.get("metrics")]
    for key in METRIC_KEYS:
        values = [float(m[key]) for m in scored if m.get(key) is not None]
        row[key] = statistics.fmean(values) if values else None
    row["valid"] = all(view["valid"] for view in views)
    row["views"], row["views_valid"] = len(views), sum(view["valid"] for view in views)
    row["views_moved"] = sum(view.get("moved_to_training_shape") is not None for view in views)
    ious = [float(m["iou"]) for m in scored if m.get("iou") is not None]
    row["worst_view_iou"] = min(ious) if ious else None
    voxel = summary["voxel"]
    for key in METRIC_KEYS:
        row[f"network_{key}"] = (voxel.get("metrics") or {}).get(key)
    row["network_valid"] = voxel["valid"]
    row["image_s"] = statistics.fmean(view["seconds"] for view in views) if views else None
    row["voxel_s"] = voxel["seconds"]
    return row


def run_image_benchmark(
    data: Sequence[str | Path], out_dir: str | Path, config: ImageBenchConfig | None = None, *,
    command: str | None = None,
) -> list[dict[str, Any]]:
    """Run (or resume) the benchmark and write results.csv and summary.md; returns the rows."""
    from secad.train.image_encoder import file_sha256, read_image_weights
    from secad.train.weights import resolve_image_weights, resolve_weights

    config = config or ImageBenchConfig()
    # before any shape runs: weights to read pictures with, and the voxel network their codes came from
    image_weights = read_image_weights(resolve_image_weights(config.options.image_weights))
    voxel_weights = resolve_weights(config.options.weights)
    if voxel_weights is None or file_sha256(voxel_weights) != image_weights.voxel_weights_sha256:
        raise SecadError(f"{image_weights.path}: learned the codes of the voxel weights {image_weights.voxel_weights} "
                         f"(sha256 {image_weights.voxel_weights_sha256[:12]}...), not of {voxel_weights}; name "
                         "those with --weights, so that both inputs go through one network")
    out_dir = Path(out_dir)
    make_output_folder(out_dir, probe=layout.BENCH_RESULTS)
    jobs = collect_jobs(data, config.n)
    remove_stale_temporaries(out_dir / layout.BENCH_SHAPES)
    results: dict[str, tuple[dict[str, Any] | None, str | None]] = {}
    pending = []
    for job in jobs:
        summary = layout.read_report(shape_dir(out_dir, job.name))
        if summary is not None and len(summary.get("views", ())) == config.views:
            results[job.name] = (summary, None)
        else:
            pending.append(job)
    log.info("%d shapes: %d done before, %d to run", len(jobs), len(results), len(pending))

    def record(outcome: ShapeOutcome) -> None:
        results[outcome.job.name] = (outcome.report, outcome.error)
        if outcome.error:
            log.warning("%s: %s", outcome.job.name, outcome.error)
        else:
            log.info("%s done (%d/%d)", outcome.job.name, sum(r is not None for r, _ in results.values()), len(jobs))

    run_benchmark_jobs(pending, run_image_shape, out_dir, config, record)
    rows = [row_from_summary(job.name, *results[job.name]) for job in jobs]
    with atomic_open(out_dir / layout.BENCH_RESULTS, "w", newline="", encoding="utf-8") as handle:
        writer = csv.DictWriter(handle, fieldnames=CSV_COLUMNS, extrasaction="ignore")
        writer.writeheader()
        for row in rows:
            writer.writerow({key: "" if row.get(key) is None else row[key] for key in CSV_COLUMNS})
    with atomic_open(out_dir / layout.BENCH_SUMMARY, "w", encoding="utf-8") as handle:
        handle.write(summary_markdown(rows, config, command))
    return rows


def summary_markdown(rows: Sequence[dict[str, Any]], config: ImageBenchConfig, command: str | None) -> str:
    """summary.md: the picture input's means and medians beside the voxel input's, the worst shapes."""
    finished = [row for row in rows if not row.get("error")]
    failed = [row for row in rows if row.get("error")]
    views = sum(int(row["views"] or 0) for row in finished)
    valid_views = sum(int(row["views_valid"] or 0) for row in finished)
    moved_views = sum(int(row["views_moved"] or 0) for row in finished)
    lines = ["# SECAD single-view benchmark", ""]
    if command:
        lines += [f"Command: `{command}`", ""]
    lines += [
        f"Date: {datetime.date.today().isoformat()}. Shapes: {len(rows)} ({len(finished)} finished, {len(failed)} "
        f"failed), {config.views} views of each drawn with seed {config.seed} (viewpoints the training renders did "
        f"not use): {valid_views} of {views} pictures gave a valid solid, {moved_views} of them from a code moved "
        "towards a training shape's because the picture's own decoded to no solid. Each shape's metrics are the "
        "mean over its views; models and meshes are normalized by the mesh's bounding box (the paper's protocol). The "
        "voxel input is the same network on the shape's 64^3 voxels, without fine-tune or refinement.",
        "",
        "| input | CD ×1000 ↓ | ECD ×100 ↓ | NC ↑ | #P ↓ | IoU ↑ | valid ↑ |",
        "|---|---|---|---|---|---|---|",
    ]
    for entry in [*summarize(rows, "", "picture"), *summarize(rows, "network_", "voxels, network only")]:
        lines.append(_metric_row(entry))
    worst = sorted((float(row["worst_view_iou"]), row["name"]) for row in finished
                   if row.get("worst_view_iou") not in (None, ""))
    if worst:
        lines += ["", "Worst views by IoU: " + ", ".join(f"{name} {iou:.3f}" for iou, name in worst[:5]) + "."]
    seconds = [float(row["image_s"]) for row in finished if row.get("image_s") not in (None, "")]
    if seconds:
        lines += ["", f"Seconds per picture (render excluded): mean {_cell(statistics.fmean(seconds), 1)}, "
                      f"max {_cell(max(seconds), 1)}."]
    if failed:
        lines += ["", "Failed shapes:", ""] + [f"- {row['name']}: {row['error']}" for row in failed]
    return "\n".join(lines) + "\n"
