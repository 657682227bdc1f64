"""`secad bench scan`: reconstruct synthetic scans of meshes beside the meshes themselves.

For each of the first N meshes, every variant of `secad.data.synthetic.SCAN_VARIANTS` (noise, stray
points, a missing side, uneven density, with and without normals) is sampled into a point cloud
(DIR/scans/<shape>__<variant>.ply) and reconstructed as `secad reconstruct` would, and so is the mesh
itself (variant "mesh"). Every reconstruction is scored against the original mesh, not against the
scan it was made from, so the variants compare on one ground truth. results.csv has a row per shape
and variant; summary.md the means per variant beside the mesh input's. Resumable like the quality
benchmark: a reconstruction whose folder is complete and whose scores are written is not redone.
"""

from __future__ import annotations

import csv
import datetime
import logging
import statistics
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from secad import layout
from secad.atomic import atomic_open, remove_stale_temporaries
from secad.errors import SecadError
from secad.pipeline.batch import reconstruct_job
from secad.pipeline.jobs import ShapeJob, ShapeOutcome, collect_jobs, make_output_folder, run_benchmark_jobs
from secad.pipeline.options import RunOptions

log = logging.getLogger(__name__)

MESH_VARIANT = "mesh"
SCORES = ("cd", "ecd", "nc", "iou", "valid")
# closed: whether the original mesh is a closed solid. Where it is not (open edges, overlapping
# shells), its inside is its generalized winding number, which need not be any solid's, so an IoU
# against it says how well a model agrees with that number, not with a part.
CSV_COLUMNS = ("shape", "variant", *SCORES, "num_primitives", "total_s", "closed", "error")
# The bars: the mean IoU of these variants, and each shape's, within this much of the mesh input's.
# outliers_1 is the scan that scans are judged by: 0.25 % noise, 1 % outliers, no normals.
IOU_BARS = {"noise_0.25_no_normals": 0.05, "outliers_1": 0.05, "missing_side": 0.10}


@dataclass(frozen=True)
class ScanBenchConfig:
    """A scan benchmark run: the first `n` meshes, the variants, the points per scan, and the
    reconstruction's options (as `secad reconstruct`'s)."""

    n: int = 50
    workers: int = 1
    variants: tuple[str, ...] = ()  # empty: every variant of SCAN_VARIANTS
    points: int = 100_000
    options: RunOptions = field(default_factory=RunOptions)
    meshes: dict[str, str] = field(default_factory=dict)  # job name -> the original mesh (filled by the run)

    def chosen_variants(self) -> tuple[str, ...]:
        """The variants to run, checked against SCAN_VARIANTS."""
        from secad.data.synthetic import SCAN_VARIANTS

        unknown = [name for name in self.variants if name not in SCAN_VARIANTS]
        if unknown:
            raise SecadError(f"unknown scan variants {unknown}; choose from {', '.join(SCAN_VARIANTS)}")
        return self.variants or tuple(SCAN_VARIANTS)


def job_name(shape: str, variant: str) -> str:
    """A reconstruction's folder name: the shape and the variant."""
    return f"{shape}__{variant}"


def scores_path(out_dir: Path, name: str) -> Path:
    """Where a reconstruction's scores against the original mesh are kept."""
    return out_dir / "scores" / f"{name}.json"


def make_scans(meshes: Sequence[ShapeJob], out_dir: Path, config: ScanBenchConfig) -> list[ShapeJob]:
    """The scans of every mesh and variant (written unless there already), and the mesh inputs, as jobs."""
    import trimesh

    from secad.data.mesh import load_mesh
    from secad.data.pointcloud import write_ply
    from secad.data.shape import shape_seed
    from secad.data.synthetic import SCAN_VARIANTS, synthetic_scan

    scans = out_dir / "scans"
    scans.mkdir(parents=True, exist_ok=True)
    jobs = []
    for mesh_job in meshes:
        jobs.append(ShapeJob(job_name(mesh_job.name, MESH_VARIANT), mesh_job.input_path, None))
        mesh: trimesh.Trimesh | None = None
        for variant in config.chosen_variants():
            path = scans / f"{job_name(mesh_job.name, variant)}.ply"
            if not path.is_file():
                mesh = mesh if mesh is not None else load_mesh(mesh_job.input_path)
                points, normals = synthetic_scan(
                    mesh, points=config.points, seed=shape_seed(mesh_job.name, 0), **SCAN_VARIANTS[variant]
                )
                write_ply(path, points, normals)
            jobs.append(ShapeJob(job_name(mesh_job.name, variant), path, None))
    return jobs


def run_scan_job(job: ShapeJob, out_dir: Path, config: ScanBenchConfig) -> dict[str, Any]:
    """Reconstruct one scan (or mesh) and score the result against the original mesh."""
    import json

    from secad.data.mesh import load_mesh
    from secad.eval.metrics import evaluate

    base = out_dir / layout.BENCH_SHAPES
    report = layout.read_report(base / job.name) or reconstruct_job(job, base, config.options)
    scores: dict[str, Any] = {"valid": bool(report.get("valid"))}
    scores["closed"] = bool(load_mesh(config.meshes[job.name]).is_watertight)
    if report.get("valid"):
        metrics = evaluate(base / job.name / layout.MODEL_STEP, config.meshes[job.name], program=None)
        scores.update({key: metrics[key] for key in SCORES})
    scores["num_primitives"] = report.get("num_primitives")
    scores["total_s"] = (report.get("timings") or {}).get("total")
    target = scores_path(out_dir, job.name)
    target.parent.mkdir(parents=True, exist_ok=True)
    with atomic_open(target, "w", encoding="utf-8") as handle:
        json.dump(scores, handle)
    return scores


def run_scan_benchmark(
    data: Sequence[str | Path],
    out_dir: str | Path,
    config: ScanBenchConfig | None = None,
    *,
    command: str | None = None,
) -> list[dict[str, Any]]:
    """Run (or resume) the scan benchmark; writes results.csv and summary.md, returns the rows."""
    import dataclasses

    config = config or ScanBenchConfig()
    out_dir = Path(out_dir)
    make_output_folder(out_dir, probe=layout.BENCH_RESULTS)
    meshes = [job for job in collect_jobs(data, config.n, nothing="no meshes to scan") if job.is_mesh]
    if not meshes:
        raise SecadError("the scan benchmark needs meshes (or STEP files), not prepared datasets")
    jobs = make_scans(meshes, out_dir, config)
    origin = {
        job_name(mesh.name, variant): str(mesh.input_path)
        for mesh in meshes
        for variant in (MESH_VARIANT, *config.chosen_variants())
    }
    config = dataclasses.replace(config, meshes=origin)
    remove_stale_temporaries(out_dir / layout.BENCH_SHAPES)
    results: dict[str, tuple[dict[str, Any] | None, str | None]] = {}
    pending = []
    for job in jobs:
        scores = layout.read_json_object(scores_path(out_dir, job.name))
        if scores is not None:
            results[job.name] = (scores, None)
        else:
            pending.append(job)
    log.info("%d reconstructions: %d done before, %d to run", len(jobs), len(results), len(pending))

    def record(outcome: ShapeOutcome) -> None:
        results[outcome.job.name] = (outcome.report, outcome.error)
        log.info("%s: %s", outcome.job.name, outcome.error or "done")

    run_benchmark_jobs(pending, run_scan_job, out_dir, config, record)
    rows = []
    for job in jobs:
        shape, variant = job.name.rsplit("__", 1)
        scores, error = results[job.name]
        rows.append({"shape": shape, "variant": variant, **(scores or {}), "error": error})
    write_scan_results(out_dir, rows, (MESH_VARIANT, *config.chosen_variants()), command)
    return rows


def variant_means(rows: Sequence[dict[str, Any]], variants: Sequence[str]) -> dict[str, dict[str, Any]]:
    """Per variant: the mean of each score over the shapes that gave a valid solid, the share valid,
    and the mean IoU's difference from the mesh input's on the same shapes."""
    by_variant: dict[str, dict[str, dict[str, Any]]] = {variant: {} for variant in variants}
    for row in rows:
        by_variant.setdefault(row["variant"], {})[row["shape"]] = row
    mesh_iou = {shape: row.get("iou") for shape, row in by_variant.get(MESH_VARIANT, {}).items()}
    means: dict[str, dict[str, Any]] = {}
    for variant, shapes in by_variant.items():
        finished = [row for row in shapes.values() if not row.get("error")]
        entry: dict[str, Any] = {"shapes": len(shapes), "failed": len(shapes) - len(finished)}
        entry["valid"] = statistics.fmean(bool(row.get("valid")) for row in finished) if finished else None
        for key in ("cd", "ecd", "nc", "iou", "total_s"):
            values = [float(row[key]) for row in finished if row.get(key) is not None]
            entry[key] = statistics.fmean(values) if values else None
        # the IoU difference over the shapes both inputs reconstructed, a missing solid counting as 0
        paired = {
            shape: (row.get("iou") or 0.0) - (mesh_iou[shape] or 0.0)
            for shape, row in shapes.items()
            if shape in mesh_iou
        }
        entry["iou_minus_mesh"] = statistics.fmean(paired.values()) if paired else None
        # a mean over many shapes hides the one that lost its thin walls: the worst shape beside it
        worst = min(paired, key=lambda shape: (paired[shape], shape)) if paired else None
        entry["worst_shape"] = worst
        entry["worst_iou_minus_mesh"] = paired[worst] if worst is not None else None
        entry["iou_minus_mesh_by_shape"] = paired
        means[variant] = entry
    return means


def write_scan_results(
    out_dir: Path, rows: Sequence[dict[str, Any]], variants: Sequence[str], command: str | None
) -> None:
    """results.csv and summary.md of the scan benchmark."""
    with atomic_open(out_dir / layout.BENCH_RESULTS, "w", newline="", encoding="utf-8") as handle:
        writer = csv.DictWriter(handle, fieldnames=CSV_COLUMNS, extrasaction="ignore")
        writer.writeheader()
        for row in rows:
            writer.writerow({key: "" if row.get(key) is None else row[key] for key in CSV_COLUMNS})
    means = variant_means(rows, variants)

    def cell(value: Any, digits: int = 3) -> str:
        return "–" if value is None else f"{value:.{digits}f}" if isinstance(value, float) else str(value)

    lines = ["# SECAD scan benchmark", ""]
    if command:
        lines += [f"Command: `{command}`", ""]
    shapes = len({row["shape"] for row in rows})
    lines += [
        f"Date: {datetime.date.today().isoformat()}. {shapes} meshes, each reconstructed from itself and from "
        "synthetic scans; every result scored against the original mesh (CD ×1000, ECD ×100, NC, IoU, by the "
        "paper's protocol). Means over the valid results; `valid` is their share; `IoU − mesh` is the mean "
        "difference from the mesh input's IoU on the same shapes, a failed reconstruction counting as 0.",
        "",
        "| input | valid | CD | ECD | NC | IoU | IoU − mesh | worst IoU − mesh (shape) | s per shape | failed |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for variant in variants:
        entry = means.get(variant, {})
        worst = (
            "–"
            if variant == MESH_VARIANT or entry.get("worst_shape") is None
            else (f"{entry['worst_iou_minus_mesh']:+.3f} ({entry['worst_shape']})")
        )
        lines.append(
            f"| {variant} | {cell(entry.get('valid'), 2)} | {cell(entry.get('cd'))} | {cell(entry.get('ecd'))} | "
            f"{cell(entry.get('nc'))} | {cell(entry.get('iou'))} | {cell(entry.get('iou_minus_mesh'))} | {worst} | "
            f"{cell(entry.get('total_s'), 1)} | {entry.get('failed', 0)} |"
        )
    not_closed = {row["shape"] for row in rows if row.get("closed") is False}
    bars = ", ".join(f"{b} of the mesh input's for {v}" for v, b in IOU_BARS.items())
    lines += ["", f"Bars: 100 % valid; mean IoU within {bars}; the same for each shape.", ""]
    for variant, bar in IOU_BARS.items():
        entry = means.get(variant)
        if entry and entry.get("iou_minus_mesh") is not None:
            met = entry["iou_minus_mesh"] >= -bar and entry.get("valid") == 1.0
            difference, valid = entry["iou_minus_mesh"], cell(entry.get("valid"), 2)
            lines.append(f"- {variant}: IoU − mesh {difference:+.3f}, valid {valid}: " + ("met" if met else "NOT met"))
            by_shape = entry["iou_minus_mesh_by_shape"]
            beyond = sorted(shape for shape, value in by_shape.items() if value < -bar)
            lines.append(
                f"- {variant}, each shape: {len(by_shape) - len(beyond)} of {len(by_shape)} within {bar}"
                + (f"; beyond it: {', '.join(beyond)}" if beyond else "")
            )
            open_meshes = [shape for shape in beyond if shape in not_closed]
            if open_meshes:
                lines.append(
                    f"- {variant}, of those beyond it, ground truth not a closed solid (its inside is its "
                    f"generalized winding number): {', '.join(open_meshes)}"
                )
    failed = [row for row in rows if row.get("error")]
    if failed:
        lines += ["", "Failed:", ""] + [f"- {row['shape']} ({row['variant']}): {row['error']}" for row in failed]
    with atomic_open(out_dir / layout.BENCH_SUMMARY, "w", encoding="utf-8") as handle:
        handle.write("\n".join(lines) + "\n")
