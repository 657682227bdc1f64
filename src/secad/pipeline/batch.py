"""Many shapes, each reconstructed into its own folder: resumable, in a process pool, under torchrun.

Shared by `secad reconstruct` over several inputs (a folder, a prepared .h5 file, a list) and by
the benchmarks (`secad bench quality`, `secad bench scan`):

- `collect_jobs`: the shapes of mesh/STEP files, folders of them and prepared HDF5 files, each with a
  name that is unique in the run and safe as a folder name.
- `run_jobs`: a runner over the pending shapes, one after the other or in a pool of spawned worker
  processes that share the cores. A shape that fails is reported and the others go on; a failure to
  write the output (disk full, read-only folder) stops the run, since every other shape would hit it.
- `reconstruct_batch`: `secad reconstruct` over many shapes into OUT_DIR/<name>/, with
  OUT_DIR/summary.csv rewritten after every finished shape, resumable, and split over torchrun ranks.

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
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from secad import layout
from secad.allocator import configure_allocator
from secad.atomic import (
    atomic_open,
    check_writable,
    is_output_failure,
    remove_stale_temporaries,
    stale_temporaries,
    temporary_target,
)
from secad.errors import InputError, OutputError, SecadError
from secad.eval.keys import METRIC_KEYS
from secad.pipeline.options import RunOptions
from secad.pipeline.reconstruct import HDF5_SUFFIXES, TIMED_STAGES

log = logging.getLogger(__name__)

SUMMARY_COLUMNS = ("shape", "status", "reason", *METRIC_KEYS, *(f"{stage}_s" for stage in TIMED_STAGES))
# how the reason of a shape stopped at its time limit names the limit
SHAPE_LIMIT = "the time limit per shape (--shape-timeout)"
# The gloo group only synchronizes the end of a run; ranks may finish hours apart on uneven shapes, and a
# rank that dies is ended by torchrun, so the barrier's wait may be long.
BARRIER_TIMEOUT = datetime.timedelta(days=7)


# ---------------------------------------------------------------------------------------------
# Jobs


@dataclass(frozen=True)
class ShapeJob:
    """One shape of a run: where it comes from and the name of its output folder."""

    name: str  # unique in the run: the name of the shape's output folder
    input_path: Path
    index: int | None  # shape index inside an HDF5 file; None for a mesh file

    @property
    def is_mesh(self) -> bool:
        """A mesh (or STEP) file rather than an entry of a prepared dataset."""
        return self.index is None


def hdf5_names(path: Path) -> list[str]:
    """The entry names of a prepared HDF5 file."""
    import h5py

    try:
        with h5py.File(path, "r") as handle:
            names = handle["names"][()]
    except (OSError, KeyError) as error:
        raise InputError(path, f"not a prepared SECAD HDF5 file ({error})") from error
    return [name.decode("utf-8") if isinstance(name, bytes) else str(name) for name in names]


def folder_name(name: str) -> str:
    """`name` as one folder name: no path separators, and not hidden (a leading dot is how the atomic
    writers name their temporaries)."""
    safe = "".join("_" if character in "/\\\0" else character for character in name)
    if safe.startswith("."):
        safe = "_" + safe[1:]
    return safe or "shape"


def collect_jobs(
    data: Sequence[str | os.PathLike[str]],
    n: int | None = None,
    *,
    reserved: Iterable[str] = (),
    nothing: str = "no shapes to reconstruct",
) -> list[ShapeJob]:
    """Shapes from mesh/STEP files, folders of them and prepared HDF5 files, in the given order (folders
    sorted), the first `n` of them. Names are made unique (`name_1`, ...) so that each shape gets its
    own output folder, and differ from the `reserved` names of the run's own files."""
    from secad.data.mesh import find_shape_files

    jobs: list[ShapeJob] = []
    mesh_inputs: list[str | os.PathLike[str]] = []

    def flush_meshes() -> None:
        if mesh_inputs:
            files, problems = find_shape_files(list(mesh_inputs))
            if problems:
                raise InputError(*problems[0])
            jobs.extend(ShapeJob(path.stem, path, None) for path in files)
            mesh_inputs.clear()

    for item in data:
        path = Path(item)
        if path.is_file() and path.suffix.lower() in HDF5_SUFFIXES:
            flush_meshes()
            jobs.extend(ShapeJob(name, path, index) for index, name in enumerate(hdf5_names(path)))
        else:
            mesh_inputs.append(path)
    flush_meshes()
    if not jobs:
        raise SecadError(nothing)
    if n is not None:
        jobs = jobs[:n]
    taken = set(reserved)
    unique = []
    for job in jobs:
        base = folder_name(job.name)
        name, count = base, 0
        while name in taken:
            count += 1
            name = f"{base}_{count}"
        taken.add(name)
        unique.append(job if name == job.name else ShapeJob(name, job.input_path, job.index))
    return unique


def make_output_folder(folder: Path, probe: str = layout.BATCH_SUMMARY) -> None:
    """Create `folder` (and its parents) and check that the file `probe` could be written in it, before
    any work that would be lost, with a clear error if not."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise OutputError(folder, f"cannot create the folder ({error.strerror or error})", error.errno) from error
    if not folder.is_dir():
        raise OutputError(folder, "is not a folder")
    check_writable(folder / probe)


# ---------------------------------------------------------------------------------------------
# Running the shapes


def available_cores() -> int:
    """The cores this process may run on (its affinity, which a container or taskset may narrow)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def limit_threads(threads: int) -> None:
    """Share the cores between the workers. Set before torch is first imported in the fresh (spawned)
    worker, which reads them then; importing torch here would cost every worker seconds. The worker
    tunes malloc as the parent command does (``$SECAD_MALLOC``, else ``reuse``)."""
    for variable in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        os.environ[variable] = str(threads)
    configure_allocator()


ShapeRunner = Callable[[ShapeJob, Path, Any], dict[str, Any]]


@dataclass(frozen=True)
class ShapeOutcome:
    """How one shape's run ended: its report, or why it failed."""

    job: ShapeJob
    report: dict[str, Any] | None  # the runner's report; None when the shape failed
    error: str | None  # why the shape failed
    seconds: float
    # (path, problem, errno) of an output that could not be written: the run stops with that error
    output_failure: tuple[str, str, int | None] | None = None

    def raise_output_failure(self) -> None:
        """Raise the OutputError of a write that failed, if one did."""
        if self.output_failure is not None:
            raise OutputError(*self.output_failure)


def run_shape_safely(runner: ShapeRunner, job: ShapeJob, out_dir: Path, options: Any) -> ShapeOutcome:
    """Run one shape and turn what it raises into a reason, so that one broken shape cannot end a long
    run (and so that no exception object has to be pickled back from a worker)."""
    started = time.perf_counter()
    try:
        report = runner(job, out_dir, options)
    except Exception as error:
        seconds = time.perf_counter() - started
        if is_output_failure(error):
            if isinstance(error, OutputError):
                failure = (error.path, error.problem, error.errno)
            else:
                assert isinstance(error, OSError)
                failure = (str(error.filename or out_dir), f"could not be written ({error.strerror})", error.errno)
            return ShapeOutcome(job, None, f"{failure[0]}: {failure[1]}", seconds, output_failure=failure)
        if isinstance(error, SecadError):
            return ShapeOutcome(job, None, str(error), seconds)
        log.exception("%s failed", job.name)
        return ShapeOutcome(job, None, f"{type(error).__name__}: {error}", seconds)
    return ShapeOutcome(job, report, None, time.perf_counter() - started)


def run_jobs(
    jobs: Sequence[ShapeJob],
    runner: ShapeRunner,
    out_dir: Path,
    options: Any,
    *,
    on_outcome: Callable[[ShapeOutcome], None],
    workers: int = 1,
    processes_per_machine: int = 1,
    timeout: float | None = None,
    shapes_folder: Path | None = None,
) -> None:
    """Run `runner(job, out_dir, options)` on every job, calling `on_outcome` here, in this process, as
    each one finishes. With `workers` > 1 or a `timeout` the jobs run in spawned worker processes (the
    runner must then be a module-level function), each limited to its share of the cores, which
    `processes_per_machine` such runs (torchrun ranks) split first; a job that runs past `timeout`
    seconds is stopped with its worker (secad.pipeline.bounded) and fails with that reason, and the
    others go on; what a stopped worker was writing into `shapes_folder`/<name> (default `out_dir`) is
    removed. Without either they run here, one after the other.

    Raises `OutputError` when a shape's output could not be written (disk full, read-only folder); the
    shapes finished before are kept, the queued ones are not started.
    """
    if timeout is None and (workers <= 1 or len(jobs) <= 1):
        for job in jobs:
            outcome = run_shape_safely(runner, job, out_dir, options)
            outcome.raise_output_failure()
            on_outcome(outcome)
        return

    from secad.pipeline.bounded import BoundedWorkers

    workers = max(1, min(workers, len(jobs)))
    threads = max(1, available_cores() // (workers * max(1, processes_per_machine)))
    pool = BoundedWorkers(workers, timeout, limit_threads, (threads,), limit=SHAPE_LIMIT)
    tasks = [(job, run_shape_safely, (runner, job, out_dir, options)) for job in jobs]
    for task in pool.run(tasks):
        job = task.key
        if task.error is None:
            outcome = task.value
        else:  # stopped at the time limit, or the worker died (out of memory, killed)
            outcome = ShapeOutcome(job, None, task.error, task.seconds)
            # what the stopped worker was writing is a temporary that no finished shape owns
            remove_stale_temporaries(shapes_folder or out_dir, job.name)
        outcome.raise_output_failure()
        on_outcome(outcome)


def run_benchmark_jobs(
    jobs: Sequence[ShapeJob],
    runner: ShapeRunner,
    out_dir: Path,
    config: Any,
    on_outcome: Callable[[ShapeOutcome], None],
) -> None:
    """`run_jobs` for a benchmark whose `config` has `workers` and `options` (RunOptions) and whose shapes
    are reconstructed in out_dir/shapes/<name>/."""
    run_jobs(
        jobs,
        runner,
        out_dir,
        config,
        on_outcome=on_outcome,
        workers=config.workers,
        timeout=config.options.shape_timeout,
        shapes_folder=out_dir / layout.BENCH_SHAPES,
    )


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
