"""The shapes of a run and the running of them, shared by `secad reconstruct` over several inputs
(`secad.pipeline.batch`) and by the benchmarks (`secad bench quality`, `secad bench scan`):

- `collect_jobs`: the shapes of mesh/STEP files, folders of them and prepared HDF5 files, each with a
  name that is unique in the run and safe as a folder name.
- `run_jobs`: a runner over the pending shapes, one after the other or in a pool of spawned worker
  processes that share the cores. A shape that fails is reported and the others go on; a failure to
  write the output (disk full, read-only folder) stops the run, since every other shape would hit it.
"""

from __future__ import annotations

import logging
import os
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from secad import layout
from secad.allocator import configure_allocator
from secad.atomic import check_writable, is_output_failure, remove_stale_temporaries
from secad.errors import InputError, OutputError, SecadError
from secad.pipeline.reconstruct import HDF5_SUFFIXES

log = logging.getLogger(__name__)

# how the reason of a shape stopped at its time limit names the limit
SHAPE_LIMIT = "the time limit per shape (--shape-timeout)"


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
