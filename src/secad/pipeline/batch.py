"""`secad reconstruct` over many shapes, each into its own folder: resumable, in a process pool
(`secad.pipeline.jobs`), under torchrun.

`reconstruct_batch` writes OUT_DIR/<name>/ per shape, with OUT_DIR/summary.csv rewritten after every
finished shape, resumable, and the shapes split over torchrun ranks.

State on disk, so that a killed run (or a dead rank) loses only the shapes in flight:

- OUT_DIR/<name>/ is written whole or not at all (`secad.cad.outputs.write_model_folder`); it holds
  report.json when complete, and a shape with a readable report.json is not redone.
- OUT_DIR/<name>.failed.json records a shape that raised (a bad mesh, an exception), with the reason;
  such a shape is tried again by the next run, as its cause (a file, memory) may be gone by then.
- OUT_DIR/batch.json holds the settings; a run with other settings refuses to mix into the folder.
- Temporaries of writers killed mid-way are removed when the next run starts.
"""

from __future__ import annotations

import csv
import datetime
import json
import logging
import os
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from secad import layout
from secad.atomic import (
    atomic_open,
    remove_stale_temporaries,
    stale_temporaries,
    temporary_target,
)
from secad.errors import OutputError, SecadError
from secad.eval.keys import METRIC_KEYS
from secad.pipeline.jobs import ShapeJob, ShapeOutcome, ShapeRunner, collect_jobs, make_output_folder, run_jobs
from secad.pipeline.options import RunOptions
from secad.pipeline.reconstruct import TIMED_STAGES

log = logging.getLogger(__name__)

SUMMARY_COLUMNS = ("shape", "status", "reason", *METRIC_KEYS, *(f"{stage}_s" for stage in TIMED_STAGES))
# The gloo group only synchronizes the end of a run; ranks may finish hours apart on uneven shapes, and a
# rank that dies is ended by torchrun, so the barrier's wait may be long.
BARRIER_TIMEOUT = datetime.timedelta(days=7)


# ---------------------------------------------------------------------------------------------
# `secad reconstruct` over many shapes


def reconstruct_job(job: ShapeJob, base: Path, options: RunOptions, compare_network: bool = False) -> dict[str, Any]:
    """The runner of a batch and of the benchmarks: `secad reconstruct` of one shape into base/<name>/
    (`compare_network` as reconstruct's)."""
    from secad.pipeline.reconstruct import reconstruct

    # index picks an entry of a prepared file; a mesh file is one shape
    return reconstruct(
        job.input_path,
        base / job.name,
        options,
        index=job.index,
        progress=False,
        report_assets=base / layout.REPORT_ASSETS,
        compare_network=compare_network,
    )


def failure_path(out_dir: Path, name: str) -> Path:
    """Where a batch records why a shape failed."""
    return out_dir / f"{name}{layout.FAILED_SUFFIX}"


def summary_row(job: ShapeJob, out_dir: Path) -> dict[str, Any] | None:
    """The shape's summary.csv row, from what is on disk; None while it has not finished."""
    report = layout.read_report(out_dir / job.name)
    row: dict[str, Any] = dict.fromkeys(SUMMARY_COLUMNS)
    row["shape"] = job.name
    if report is not None:
        valid = bool(report.get("valid"))
        row["status"] = "ok" if valid else "failed"
        problems = "; ".join(str(problem) for problem in report.get("problems") or [])
        row["reason"] = None if valid else "no valid solid" + (f" ({problems})" if problems else "")
        metrics = report.get("metrics") or {}
        for key in METRIC_KEYS:
            row[key] = metrics.get(key, report.get(key) if key in ("num_primitives", "valid") else None)
        timings = report.get("timings") or {}
        for stage in TIMED_STAGES:
            row[f"{stage}_s"] = timings.get(stage)
        return row
    failure = layout.read_json_object(failure_path(out_dir, job.name))
    if failure is not None:
        row["status"] = "failed"
        row["reason"] = str(failure.get("reason") or "failed")
        row["total_s"] = failure.get("seconds")
        return row
    return None


def write_summary(out_dir: Path, rows: Sequence[dict[str, Any]]) -> None:
    """summary.csv: one row per finished shape."""
    with atomic_open(out_dir / layout.BATCH_SUMMARY, "w", newline="", encoding="utf-8") as handle:
        writer = csv.DictWriter(handle, fieldnames=SUMMARY_COLUMNS)
        writer.writeheader()
        for row in rows:
            writer.writerow({key: "" if row.get(key) is None else row[key] for key in SUMMARY_COLUMNS})


def finished_rows(
    jobs: Sequence[ShapeJob], out_dir: Path, known: dict[str, dict[str, Any]] | None = None
) -> list[dict[str, Any]]:
    """The summary rows of the jobs that have finished, in the jobs' order.

    `known` caches the rows read from a report.json, which no longer change during a run, so that
    rewriting the summary after every shape does not read every report again.
    """
    rows = []
    for job in jobs:
        row = known.get(job.name) if known is not None else None
        if row is None:
            row = summary_row(job, out_dir)
            if row is not None and known is not None and (out_dir / job.name / layout.REPORT_JSON).is_file():
                known[job.name] = row
        if row is not None:
            rows.append(row)
    return rows


@dataclass
class BatchResult:
    """A batch run's rows (every shape finished so far, over all ranks) and where it ran."""

    out_dir: Path
    rows: list[dict[str, Any]]  # summary.csv: every shape of the run, over all ranks
    done_before: int  # shapes of this rank finished by an earlier run
    rank: int = 0
    world_size: int = 1

    @property
    def ok(self) -> int:
        """Shapes reconstructed into a valid solid."""
        return sum(row["status"] == "ok" for row in self.rows)

    @property
    def failed(self) -> int:
        """Shapes that failed or gave no valid solid."""
        return sum(row["status"] != "ok" for row in self.rows)


@dataclass(frozen=True)
class Ranks:
    """This process's place under torchrun (WORLD_SIZE, RANK, LOCAL_WORLD_SIZE), or a lone process."""

    rank: int = 0
    world_size: int = 1
    local_world_size: int = 1

    @classmethod
    def from_environment(cls) -> Ranks:
        """From torchrun's variables; a lone process without them."""
        world_size = int(os.environ.get("WORLD_SIZE", "1"))
        if world_size <= 1:
            return cls()
        local = int(os.environ.get("LOCAL_WORLD_SIZE", str(world_size)))
        return cls(int(os.environ.get("RANK", "0")), world_size, local)


def _start_group(ranks: Ranks) -> bool:
    """Join the torchrun group (gloo: it is only used to synchronize, never for tensors on a GPU);
    True when this call started it, so it is also the one to end it."""
    if ranks.world_size <= 1:
        return False
    import torch
    import torch.distributed as dist

    if torch.cuda.is_available():  # each rank fine-tunes on its own GPU
        torch.cuda.set_device(int(os.environ.get("LOCAL_RANK", "0")) % torch.cuda.device_count())
    if dist.is_initialized():
        return False
    dist.init_process_group("gloo", timeout=BARRIER_TIMEOUT)
    return True


def _from_rank_zero(ranks: Ranks, value: str | None) -> str | None:
    """Rank 0's `value` on every rank."""
    if ranks.world_size <= 1:
        return value
    import torch.distributed as dist

    holder = [value]
    dist.broadcast_object_list(holder, src=0)
    return holder[0]


def _barrier(ranks: Ranks) -> None:
    if ranks.world_size > 1:
        import torch.distributed as dist

        dist.barrier()


def _prepare_folder(out_dir: Path, jobs: Sequence[ShapeJob], options: RunOptions) -> None:
    """Rank 0, before any shape runs: the folder, its settings, and what killed writers left in it."""
    make_output_folder(out_dir)
    settings_path = out_dir / layout.BATCH_SETTINGS
    wanted = options.settings()
    found = layout.read_json_object(settings_path)
    if found is not None and found != wanted:
        differences = ", ".join(setting_differences(found, wanted))
        raise SecadError(
            f"{out_dir}: holds a batch made with other settings ({differences}); "
            "rerun with the same settings or choose another output folder"
        )
    ours = (
        {layout.BATCH_SUMMARY, layout.BATCH_SETTINGS}
        | {job.name for job in jobs}
        | {f"{job.name}{layout.FAILED_SUFFIX}" for job in jobs}
    )
    for entry in stale_temporaries(out_dir):
        if temporary_target(entry.name) in ours:
            log.info("removing %s, left by a run that was stopped", entry)
            remove_stale_temporaries(out_dir, temporary_target(entry.name))
    if found is None:
        with atomic_open(settings_path, "w", encoding="utf-8") as handle:
            json.dump(wanted, handle, indent=1)


def setting_differences(found: dict[str, Any], wanted: dict[str, Any], prefix: str = "") -> list[str]:
    """Each setting in which two runs' settings differ, as "name X here, Y now" (nested configs as
    config.field)."""
    differences = []
    for key in sorted(set(found) | set(wanted)):
        here, now = found.get(key), wanted.get(key)
        if isinstance(here, dict) and isinstance(now, dict):
            differences += setting_differences(here, now, f"{prefix}{key}.")
        elif here != now:
            differences.append(f"{prefix}{key} {here!r} here, {now!r} now")
    return differences


def _finish_report_page(job: ShapeJob, out_dir: Path) -> None:
    """A complete folder without report.html (the run was stopped between the two): write the page
    rather than redo the shape."""
    folder = out_dir / job.name
    if (folder / layout.REPORT_HTML).is_file():
        return
    from secad.eval.report import write_report

    remove_stale_temporaries(folder)
    try:
        write_report(
            folder, input_mesh=job.input_path if job.is_mesh else None, shared_assets=out_dir / layout.REPORT_ASSETS
        )
    except OutputError:
        raise
    except Exception as error:  # the page is a view of the results, which are complete without it
        log.warning("%s: report.html not written (%s)", folder, error)


def _result_line(outcome: ShapeOutcome, row: dict[str, Any] | None) -> str:
    if outcome.error is not None or row is None:
        return f"{outcome.job.name}: failed: {outcome.error}"
    parts = [f"{key.upper()} {float(row[key]):.4g}" for key in ("cd", "ecd", "nc", "iou") if row.get(key) is not None]
    if row.get("num_primitives") is not None:
        parts.append(f"#P {row['num_primitives']}")
    status = "ok" if row["status"] == "ok" else f"failed: {row['reason']}"
    return f"{outcome.job.name}: {status}" + (", " + ", ".join(parts) if parts else "") + f", {outcome.seconds:.0f} s"


def reconstruct_batch(
    data: Sequence[str | os.PathLike[str]],
    out_dir: str | os.PathLike[str],
    options: RunOptions | None = None,
    *,
    workers: int = 1,
    progress: bool = False,
    echo: bool = True,
    runner: ShapeRunner | None = None,
) -> BatchResult:
    """Reconstruct every shape of `data` into OUT_DIR/<name>/ and write OUT_DIR/summary.csv; see the
    module docstring for what is kept on disk and how a run resumes.

    Under torchrun (WORLD_SIZE > 1) rank r takes the shapes i with i % WORLD_SIZE == r and rank 0 writes
    summary.csv, after each of its shapes and, over all shapes, once every rank is done. `progress`
    shows a progress bar with the time left; `echo` prints a line per finished shape (and, without the
    bar, the time left). `runner` replaces `reconstruct_job` (tests, other methods).
    """
    options = options or RunOptions()
    out_dir = Path(out_dir)
    runner = runner or reconstruct_job
    ranks = Ranks.from_environment()
    started_group = _start_group(ranks)
    try:
        jobs = collect_jobs(data, reserved={layout.BATCH_SUMMARY, layout.BATCH_SETTINGS, layout.REPORT_ASSETS})
        problem = None
        if ranks.rank == 0:
            try:
                _prepare_folder(out_dir, jobs, options)
            except SecadError as error:
                problem = str(error)
                if ranks.world_size <= 1:
                    raise
        problem = _from_rank_zero(ranks, problem)
        if problem is not None:
            raise SecadError(problem)

        mine = list(jobs[ranks.rank :: ranks.world_size])
        pending = []
        for job in mine:
            if layout.read_report(out_dir / job.name) is not None:
                _finish_report_page(job, out_dir)
            else:
                pending.append(job)
        done_before = len(mine) - len(pending)
        prefix = f"[rank {ranks.rank}] " if ranks.world_size > 1 else ""
        log.info("%s%d shapes: %d done before, %d to run", prefix, len(mine), done_before, len(pending))

        from tqdm import tqdm

        bar = tqdm(
            total=len(mine),
            initial=done_before,
            unit="shape",
            desc=f"{prefix}reconstruct",
            disable=not progress,
            dynamic_ncols=True,
        )
        run_started = time.perf_counter()
        finished_now = 0
        known_rows: dict[str, dict[str, Any]] = {}

        def record(outcome: ShapeOutcome) -> None:
            nonlocal finished_now
            failure = failure_path(out_dir, outcome.job.name)
            if outcome.error is not None:
                record_file = {
                    "shape": outcome.job.name,
                    "input": str(outcome.job.input_path),
                    "index": outcome.job.index,
                    "reason": outcome.error,
                    "seconds": round(outcome.seconds, 3),
                }
                with atomic_open(failure, "w", encoding="utf-8") as handle:
                    json.dump(record_file, handle, indent=1)
            else:
                failure.unlink(missing_ok=True)
            if ranks.rank == 0:  # from disk, so that it holds what the other ranks finished as well
                write_summary(out_dir, finished_rows(jobs, out_dir, known_rows))
            finished_now += 1
            bar.update(1)
            if echo:
                line = prefix + _result_line(outcome, summary_row(outcome.job, out_dir))
                left = len(pending) - finished_now
                if not progress:
                    eta = (time.perf_counter() - run_started) / finished_now * left
                    line += f" [{done_before + finished_now}/{len(mine)}"
                    line += f", {datetime.timedelta(seconds=round(eta))} left]" if left else "]"
                tqdm.write(line, file=sys.stdout)

        try:
            run_jobs(
                pending,
                runner,
                out_dir,
                options,
                on_outcome=record,
                workers=workers,
                processes_per_machine=ranks.local_world_size,
                timeout=options.shape_timeout,
            )
        finally:
            bar.close()
        _barrier(ranks)
        rows = finished_rows(jobs, out_dir)
        if ranks.rank == 0:
            write_summary(out_dir, rows)
        return BatchResult(out_dir, rows, done_before, ranks.rank, ranks.world_size)
    finally:
        if started_group:
            import torch.distributed as dist

            dist.destroy_process_group()
