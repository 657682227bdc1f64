"""`secad bench quality`: reconstruct a set of shapes, evaluate each, and summarize beside the paper.

The run is resumable: each shape goes to DIR/shapes/<name>/ and a shape whose report.json exists
is read back, not redone. Aggregates (results.csv, summary.md, PNG plots, report.html) are
rewritten from all finished shapes at the end of every run.
"""

from __future__ import annotations

import csv
import datetime
import logging
import math
import os
import statistics
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from secad import layout
from secad.atomic import atomic_open, atomic_path, remove_stale_temporaries
from secad.eval.keys import METRIC_KEYS
from secad.pipeline.batch import reconstruct_job
from secad.pipeline.jobs import ShapeJob, ShapeOutcome, make_output_folder, run_benchmark_jobs
from secad.pipeline.jobs import collect_jobs as collect_shape_jobs
from secad.pipeline.options import RunOptions
from secad.pipeline.reconstruct import TIMED_STAGES

log = logging.getLogger(__name__)

NETWORK_KEYS = tuple(f"network_{key}" for key in METRIC_KEYS)  # the unrefined conversion's metrics
CSV_COLUMNS = (
    "name", "group", *METRIC_KEYS, *NETWORK_KEYS, *(f"{stage}_s" for stage in TIMED_STAGES), "network_s",
    "fine_tuned", "error",
)  # fmt: skip

# Paper, table 2 (Fusion 360 Gallery): CD x1000, ECD x100, NC, #P.
PAPER_FUSION360 = (
    {"method": "SECAD-Net (paper, Fusion 360)", "cd": 2.052, "ecd": 3.282, "nc": 0.803, "num_primitives": 5.44},
    {"method": "ExtrudeNet (paper, Fusion 360)", "cd": 2.263, "ecd": 3.558, "nc": 0.819, "num_primitives": 15.72},
)


@dataclass(frozen=True)
class QualityConfig:
    """A benchmark run: which shapes (the first `n`), how many in parallel, and the reconstruction's
    options, the same as `secad reconstruct` takes."""

    n: int = 50
    workers: int = 1
    options: RunOptions = field(default_factory=RunOptions)
    # a CSV with "name" and "group" columns (the Fusion 360 manifest's complexity groups); None: a
    # manifest.csv beside the data or in its parent folder, if there is one
    manifest: str | None = None


def collect_jobs(data: Sequence[str | os.PathLike[str]], n: int | None) -> list[ShapeJob]:
    """The benchmark's shapes (see `secad.pipeline.jobs.collect_jobs`): the first `n`, with unique names."""
    return collect_shape_jobs(data, n, reserved={layout.REPORT_ASSETS}, nothing="no shapes to benchmark")


def shape_dir(out_dir: Path, name: str) -> Path:
    """Where the benchmark reconstructs shape `name`."""
    return out_dir / layout.BENCH_SHAPES / name


def run_shape(job: ShapeJob, out_dir: Path, config: QualityConfig) -> dict[str, Any]:
    """Reconstruct one shape into its benchmark folder and return its report (with metrics, and the
    unrefined conversion's)."""
    return reconstruct_job(job, out_dir / layout.BENCH_SHAPES, config.options, compare_network=True)


def row_from_report(name: str, report: dict[str, Any] | None, error: str | None = None) -> dict[str, Any]:
    """One results.csv row: the metrics, then seconds per stage, then the error if the shape failed."""
    row: dict[str, Any] = dict.fromkeys(CSV_COLUMNS)
    row["name"] = name
    if report is not None:
        metrics = report.get("metrics") or {}
        for key in METRIC_KEYS:
            row[key] = metrics.get(key, report.get(key))
        network = report.get("network_metrics")
        if network is None and (report.get("refinement") or {}).get("applied") is False:
            network = metrics  # the refinement kept the network's program: the two are one model
        for key in METRIC_KEYS:
            row[f"network_{key}"] = (network or {}).get(key)
        timings = report.get("timings") or {}
        for stage in TIMED_STAGES:
            row[f"{stage}_s"] = timings.get(stage)
        row["network_s"] = report.get("network_metrics_seconds")
        row["fine_tuned"] = (report.get("finetune") or {}).get("fine_tuned")
    row["error"] = error
    return row


def run_quality_benchmark(
    data: Sequence[str | os.PathLike[str]],
    out_dir: str | os.PathLike[str],
    config: QualityConfig | None = None,
    *,
    command: str | None = None,
    shape_runner: Callable[[ShapeJob, Path, QualityConfig], dict[str, Any]] | None = None,
) -> list[dict[str, Any]]:
    """Run (or resume) the benchmark and write its aggregates; returns the results.csv rows.

    `shape_runner` replaces `run_shape` (another reconstruction method to compare, say).
    """
    config = config or QualityConfig()
    out_dir = Path(out_dir)
    make_output_folder(out_dir, probe=layout.BENCH_RESULTS)
    jobs = collect_jobs(data, config.n)
    # Shape folders are built under temporary names; a run that was killed leaves its half-built ones.
    remove_stale_temporaries(out_dir / layout.BENCH_SHAPES)
    results: dict[str, tuple[dict[str, Any] | None, str | None]] = {}
    pending = []
    for job in jobs:
        report = layout.read_report(shape_dir(out_dir, job.name))
        if report is not None:
            results[job.name] = (report, None)
        else:
            pending.append(job)
    log.info("%d shapes: %d done before, %d to run", len(jobs), len(results), len(pending))

    def record(outcome: ShapeOutcome) -> None:
        results[outcome.job.name] = (outcome.report, outcome.error)
        if outcome.error:
            log.warning("%s: %s", outcome.job.name, outcome.error)
        else:
            finished = sum(report is not None for report, _ in results.values())
            log.info("%s done (%d/%d)", outcome.job.name, finished, len(jobs))

    run_benchmark_jobs(pending, shape_runner or run_shape, out_dir, config, record)

    rows = [row_from_report(job.name, *results[job.name]) for job in jobs]
    groups = complexity_groups(config.manifest, data)
    for row in rows:
        row["group"] = groups.get(row["name"])
    write_aggregates(out_dir, rows, command=command)
    return rows


def complexity_groups(manifest: str | None, data: Sequence[str | os.PathLike[str]]) -> dict[str, str]:
    """Shape name -> its group in the manifest (given, or a manifest.csv beside or above the data)."""
    candidates = (
        [Path(manifest)]
        if manifest
        else [
            folder / "manifest.csv"
            for item in data
            for folder in (Path(item), Path(item).parent)
            if Path(item).is_dir()
        ]
    )
    for path in candidates:
        if path.is_file():
            with open(path, newline="", encoding="utf-8") as handle:
                return {row["name"]: row["group"] for row in csv.DictReader(handle) if "group" in row}
    return {}


# ---------------------------------------------------------------------------------------------
# Aggregates


def _numbers(rows: Sequence[dict[str, Any]], key: str) -> list[float]:
    values = []
    for row in rows:
        value = row.get(key)
        if value is None or value == "":
            continue
        number = float(value)
        if math.isfinite(number):
            values.append(number)
    return values


def summarize(rows: Sequence[dict[str, Any]], prefix: str = "", label: str = "ours") -> list[dict[str, Any]]:
    """Mean and median of each metric over the finished shapes (valid: the share of valid solids);
    `prefix` "network_" summarizes the unrefined conversion's columns instead."""
    finished = [row for row in rows if not row.get("error")]
    summary = []
    for statistic, reduce in (("mean", statistics.fmean), ("median", statistics.median)):
        entry: dict[str, Any] = {"method": f"{label}, {statistic} of {len(finished)}"}
        for key in METRIC_KEYS:
            values = _numbers(finished, prefix + key)
            entry[key] = reduce(values) if values else None
        valid = [row.get(prefix + "valid") in (True, "True") for row in finished]
        entry["valid"] = (sum(valid) / len(valid)) if valid else None
        for stage in TIMED_STAGES:
            values = _numbers(finished, f"{stage}_s")
            entry[f"{stage}_s"] = reduce(values) if values else None
        summary.append(entry)
    return summary


def _cell(value: Any, digits: int = 3) -> str:
    if value is None:
        return "–"
    if isinstance(value, float):
        return f"{value:.{digits}f}"
    return str(value)


def summary_markdown(rows: Sequence[dict[str, Any]], summary: Sequence[dict[str, Any]], command: str | None) -> str:
    """summary.md: the means and medians beside the paper's table, seconds per stage, the failures."""
    failed = [row for row in rows if row.get("error")]
    evaluated = sum(1 for row in rows if not row.get("error") and row.get("cd") not in (None, ""))
    lines = ["# SECAD quality benchmark", ""]
    if command:
        lines += [f"Command: `{command}`", ""]
    lines += [
        f"Date: {datetime.date.today().isoformat()}. Shapes: {len(rows)} ({len(rows) - len(failed)} finished, "
        f"{len(failed)} failed); {evaluated} evaluated (a shape without a valid solid has no CD, ECD, NC or "
        "IoU, so those means are over the evaluated ones). Metrics by the paper's protocol (supplement, "
        "section 1) on shapes normalized with the ground truth's bounding box; `valid` is the share of "
        "closed valid solids among the finished shapes.",
        "",
        "| method | CD ×1000 ↓ | ECD ×100 ↓ | NC ↑ | #P ↓ | IoU ↑ | valid ↑ |",
        "|---|---|---|---|---|---|---|",
    ]
    network = summarize(rows, "network_", "network only (--refine none)")
    for entry in [*summary, *network, *PAPER_FUSION360]:
        lines.append(_metric_row(entry))
    groups = sorted({row.get("group") for row in rows if row.get("group")})
    if groups:
        lines += ["", "By complexity group (means; CD also as a median):", ""]
        lines += ["| group | shapes | CD | median CD | ECD | NC | #P | IoU | valid |", "|---" * 9 + "|"]
        for group in groups:
            members = [row for row in rows if row.get("group") == group]
            mean, median = summarize(members)
            lines.append(
                f"| {group} | {len(members)} | {_cell(mean.get('cd'))} | {_cell(median.get('cd'))} | "
                f"{_cell(mean.get('ecd'))} | {_cell(mean.get('nc'))} | {_cell(mean.get('num_primitives'), 2)} | "
                f"{_cell(mean.get('iou'))} | {_cell(mean.get('valid'), 2)} |"
            )
    stage_header = "| | " + " | ".join(TIMED_STAGES) + " |"
    lines += ["", "Seconds per shape:", "", stage_header, "|---|" + "---|" * len(TIMED_STAGES)]
    for entry in summary:
        lines.append(f"| {entry['method']} | " + " | ".join(_cell(entry.get(f"{s}_s"), 1) for s in TIMED_STAGES) + " |")
    mean_total = summary[0].get("total_s") if summary else None
    if mean_total:
        shares = [_cell(100 * (summary[0].get(f"{s}_s") or 0.0) / mean_total, 0) + " %" for s in TIMED_STAGES]
        lines.append("| share of the mean total | " + " | ".join(shares) + " |")
    totals = sorted((float(row["total_s"]), row["name"]) for row in rows if row.get("total_s") is not None)
    if totals:
        slowest = totals[-1]
        seconds = [t for t, _ in totals]
        # linear between the closest ranks, as numpy's percentile; one shape is its own p90
        p90 = statistics.quantiles(seconds, n=10, method="inclusive")[-1] if len(seconds) > 1 else seconds[0]
        compared = [float(row["network_s"]) for row in rows if row.get("network_s") is not None]
        lines += [
            "",
            f"Total seconds per shape: median {_cell(statistics.median(seconds), 1)}, p90 "
            f"{_cell(p90, 1)}, max {_cell(slowest[0], 1)} ({slowest[1]}). "
            "The total is what `secad reconstruct` spends; scoring the network's own conversion for the table "
            "above is the benchmark's work and not in it"
            + (f" (mean {_cell(statistics.mean(compared), 1)} s per shape)." if compared else "."),
        ]
    decided = [row["fine_tuned"] for row in rows if row.get("fine_tuned") in (True, False)]
    if decided:
        lines += [
            "",
            f"Fine-tuned: {sum(decided)} of {len(decided)} shapes; the others kept the refined model of the "
            "pre-trained network's proposal (report.json's `finetune` says why for each).",
        ]
    if failed:
        lines += ["", "Failed shapes:", ""]
        lines += [f"- {row['name']}: {row['error']}" for row in failed]
    return "\n".join(lines) + "\n"


def _metric_row(entry: dict[str, Any]) -> str:
    cells = [_cell(entry.get(key)) for key in ("cd", "ecd", "nc")]
    cells.append(_cell(entry.get("num_primitives"), 2))
    cells += [_cell(entry.get("iou")), _cell(entry.get("valid"), 2)]
    return f"| {entry['method']} | " + " | ".join(cells) + " |"


def write_plots(out_dir: Path, rows: Sequence[dict[str, Any]]) -> list[Path]:
    """CD histogram, stacked seconds per stage for each shape, #P histogram (PNG, Agg-free Figure API)."""
    from matplotlib.figure import Figure

    finished = [row for row in rows if not row.get("error")]
    paths = []

    def save(figure: Figure, name: str) -> None:
        target = out_dir / name
        figure.tight_layout()
        with atomic_path(target, suffix=".png") as temporary:
            figure.savefig(temporary, dpi=110, format="png")
        paths.append(target)

    cd = _numbers(finished, "cd")
    figure = Figure(figsize=(6.4, 3.6))
    axes = figure.add_subplot()
    if cd:
        axes.hist(cd, bins=min(30, max(5, len(cd))), color="#4e79a7")
    _paper_means(axes, "cd")
    axes.set_xlabel("CD ×1000")
    axes.set_ylabel("shapes")
    axes.set_title("Chamfer distance per shape")
    axes.legend(fontsize=8)
    save(figure, "cd_histogram.png")

    figure = Figure(figsize=(max(6.4, 0.18 * len(finished) + 2), 3.6))
    axes = figure.add_subplot()
    names = [row["name"] for row in finished]
    bottom = [0.0] * len(finished)
    colours = ("#76b7b2", "#4e79a7", "#f28e2b", "#edc948", "#b07aa1", "#59a14f")
    for stage, colour in zip(TIMED_STAGES[:-1], colours, strict=True):
        heights = [float(row.get(f"{stage}_s") or 0.0) for row in finished]
        axes.bar(range(len(finished)), heights, bottom=bottom, color=colour, label=stage)
        bottom = [b + h for b, h in zip(bottom, heights, strict=True)]
    axes.set_xticks(range(len(finished)), names, rotation=90, fontsize=6)
    axes.set_ylabel("seconds")
    axes.set_title("Time per shape, by stage")
    axes.legend(fontsize=8)
    save(figure, "time_per_shape.png")

    primitives = _numbers(finished, "num_primitives")
    figure = Figure(figsize=(6.4, 3.6))
    axes = figure.add_subplot()
    if primitives:
        top = int(max(primitives))
        axes.hist(primitives, bins=[b - 0.5 for b in range(0, top + 2)], color="#f28e2b")
    _paper_means(axes, "num_primitives")
    axes.set_xlabel("#P (extruded loops)")
    axes.set_ylabel("shapes")
    axes.set_title("Primitives per shape")
    axes.legend(fontsize=8)
    save(figure, "num_primitives.png")
    return paths


def _paper_means(axes: Any, key: str) -> None:
    """The paper's Fusion 360 means of `key` as dashed vertical lines, for comparison."""
    for paper in PAPER_FUSION360:
        axes.axvline(
            paper[key],
            linestyle="--",
            color="#e15759" if "SECAD" in paper["method"] else "#59a14f",
            label=f"{paper['method'].split(' (')[0]} mean {paper[key]}",
        )


def write_aggregates(out_dir: Path, rows: Sequence[dict[str, Any]], *, command: str | None = None) -> None:
    """results.csv, summary.md, the plots and report.html, from the rows of all shapes."""
    from secad.eval.report import write_bench_report

    with atomic_open(out_dir / layout.BENCH_RESULTS, "w", newline="", encoding="utf-8") as handle:
        writer = csv.DictWriter(handle, fieldnames=CSV_COLUMNS)
        writer.writeheader()
        for row in rows:
            writer.writerow({key: "" if row.get(key) is None else row[key] for key in CSV_COLUMNS})
    summary = summarize(rows)
    with atomic_open(out_dir / layout.BENCH_SUMMARY, "w", encoding="utf-8") as handle:
        handle.write(summary_markdown(rows, summary, command))
    plots = write_plots(out_dir, rows)
    links = {
        row["name"]: f"{layout.BENCH_SHAPES}/{row['name']}/{layout.REPORT_HTML}"
        for row in rows
        if (shape_dir(out_dir, row["name"]) / layout.REPORT_HTML).is_file()
    }
    write_bench_report(out_dir, rows, [*summary, *PAPER_FUSION360], plots, shape_reports=links)
