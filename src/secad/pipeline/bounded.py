"""Work that may run away, run where it can be stopped: worker processes with a time limit per task.

An OpenCascade boolean on an unlucky pair of solids can run for many minutes inside one C++ call, where
no Python signal handler runs and nothing in the process can interrupt it. The only sure stop is to
run the work in another process and kill that process. `BoundedWorkers` keeps a few worker processes
(spawned, or forked where that is safe), hands each one task at a time, and kills (SIGKILL) and
replaces a worker whose task runs past the limit; the task then ends as `TaskOutcome(timed_out=True)`
and the other tasks go on. A task's time counts from when its worker begins it: a new worker's
start-up (importing torch and OpenCascade takes seconds on a busy machine) is not the task's.

The limit is a guard, not a budget: the work itself is bounded by counts (builds, candidates,
iterations), so the same input gives the same result on any machine; the limit only stops what those
counts cannot bound, and is set well above the time any finished task was measured to take.
"""

from __future__ import annotations

import multiprocessing
import multiprocessing.connection
import pickle
import time
import traceback
import warnings
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any

from secad.errors import SecadError

# Whether a fork of this process is safe for a worker: set by the command line when it starts in a
# fresh process, before torch is imported. A process that has run torch's (OpenMP's) parallel work
# before holds a thread pool that a forked child would wait on forever.
fork_safe = False


@dataclass(frozen=True)
class TaskOutcome:
    """How one task ended: its value, or the reason it has none (it raised, ran past the limit, or its
    worker died)."""

    key: Any
    value: Any = None
    error: str | None = None
    exception: SecadError | None = None  # what the task raised, where it was a SecadError
    timed_out: bool = False
    seconds: float = 0.0


class TaskFailed(SecadError):
    """A task raised an error that is not a SecadError, or its worker process died."""


class TaskTimeout(TaskFailed):
    """A task ran past its time limit and its worker process was stopped."""


def _die_with_parent() -> None:
    """Ask Linux to kill this worker when the process that started it dies (a killed batch must not
    leave workers running on); elsewhere a worker ends when its task pipe closes."""
    try:
        import ctypes
        import signal

        libc = ctypes.CDLL(None, use_errno=True)
        pr_set_pdeathsig = 1
        libc.prctl(pr_set_pdeathsig, signal.SIGKILL)
    except (OSError, AttributeError):
        pass


def _worker_main(connection: Any, initializer: Callable[..., None] | None, initargs: tuple) -> None:
    _die_with_parent()
    if initializer is not None:
        initializer(*initargs)
    while True:
        try:
            task = connection.recv()
        except (EOFError, OSError):  # the parent is gone
            return
        if task is None:
            return
        function, arguments = task  # unpickling it imported what the task needs
        connection.send(("started", None))  # the task's time counts from here
        try:
            reply: tuple[str, Any] = ("value", function(*arguments))
        except BaseException as error:  # the task's failure is the parent's to report
            if not isinstance(error, (SecadError, KeyboardInterrupt)):
                traceback.print_exc()  # a bug: its traceback, as the command would have shown it
            reply = ("error", _portable(error))
        try:
            connection.send(reply)
        except Exception as error:  # a value that cannot be pickled
            connection.send(("error", f"the result could not be sent back ({type(error).__name__}: {error})"))


def _portable(error: BaseException) -> BaseException | str:
    """The error itself where it survives pickling (a SecadError keeps its type and message for the
    command line), else its type and message as text."""
    if isinstance(error, SecadError):
        try:
            copy = pickle.loads(pickle.dumps(error))
            if str(copy) == str(error):
                return error
        except Exception:  # an error type whose arguments do not round-trip
            pass
    return f"{type(error).__name__}: {error}"


@dataclass
class _Worker:
    process: Any
    connection: Any
    key: Any = None
    busy: bool = False
    started: float | None = None  # when the worker began its task (its start-up does not count)


class BoundedWorkers:
    """`workers` processes running tasks with a limit of `timeout` seconds each (None: no limit), which
    the reason of a stopped task calls `limit`. Spawned by default: a fork of a process that has
    started torch's or OpenMP's threads can hang, and a spawned worker imports torch afresh, after its
    `initializer(*initargs)` has set its threads. `start_method="fork"` starts a worker warm, with what
    this process has imported: for a process that has imported its modules but run no parallel work
    yet (the thread pools that numpy's and scipy's BLAS start at import handle a fork, as PyTorch's
    own data-loader workers rely on)."""

    def __init__(
        self,
        workers: int,
        timeout: float | None,
        initializer: Callable[..., None] | None = None,
        initargs: tuple = (),
        limit: str = "the time limit per task",
        start_method: str = "spawn",
    ) -> None:
        if workers < 1:
            raise ValueError(f"workers must be at least 1, not {workers}")
        if timeout is not None and not timeout > 0:
            raise ValueError(f"timeout must be positive, not {timeout}")
        self.size = workers
        self.timeout = timeout
        self.initializer = initializer
        self.initargs = initargs
        self.limit = limit
        self.context = multiprocessing.get_context(start_method)
        self.workers: list[_Worker] = []

    def _start(self) -> _Worker:
        parent_end, child_end = self.context.Pipe()
        process = self.context.Process(
            target=_worker_main, args=(child_end, self.initializer, self.initargs), daemon=True
        )
        with warnings.catch_warnings():
            # Python 3.12+ warns of any fork of a process with threads; the caller chose it knowingly
            warnings.filterwarnings("ignore", message=".*fork.*", category=DeprecationWarning)
            process.start()
        child_end.close()
        return _Worker(process, parent_end)

    def _stop(self, worker: _Worker) -> None:
        if worker.process.is_alive():
            worker.process.kill()
        worker.process.join()
        worker.connection.close()

    def run(self, tasks: Sequence[tuple[Any, Callable[..., Any], tuple]]) -> Iterator[TaskOutcome]:
        """Run `(key, function, arguments)` tasks (function and arguments picklable, the function at
        module level), yielding each one's outcome as it ends, in the order they end."""
        queue = list(reversed(tasks))
        try:
            while queue or any(w.busy for w in self.workers):
                while queue and (len(self.workers) < self.size or any(not w.busy for w in self.workers)):
                    idle = next((w for w in self.workers if not w.busy), None)
                    if idle is None:
                        idle = self._start()
                        self.workers.append(idle)
                    key, function, arguments = queue.pop()
                    idle.connection.send((function, arguments))
                    idle.key, idle.busy, idle.started = key, True, None
                yield from self._wait()
        finally:
            self.close()

    def _wait(self) -> Iterator[TaskOutcome]:
        """Wait until a task ends or the first deadline passes; yield what ended."""
        busy = [w for w in self.workers if w.busy]
        deadlines = [w.started + self.timeout for w in busy if w.started is not None and self.timeout is not None]
        wait = max(0.0, min(deadlines) - time.monotonic()) if deadlines else None
        ready = multiprocessing.connection.wait(
            [w.connection for w in busy] + [w.process.sentinel for w in busy], timeout=wait
        )
        now = time.monotonic()
        for worker in busy:
            seconds = 0.0 if worker.started is None else now - worker.started
            if worker.connection in ready:
                try:
                    kind, payload = worker.connection.recv()
                except (EOFError, OSError):
                    kind, payload = None, None
                if kind == "started":
                    worker.started = now
                    continue
                if kind is not None:
                    key = worker.key
                    worker.key, worker.busy, worker.started = None, False, None
                    if kind == "value":
                        yield TaskOutcome(key, value=payload, seconds=seconds)
                    elif isinstance(payload, SecadError):
                        yield TaskOutcome(key, error=str(payload), exception=payload, seconds=seconds)
                    else:
                        yield TaskOutcome(key, error=str(payload), seconds=seconds)
                    continue
            if worker.connection in ready or worker.process.sentinel in ready:
                key = worker.key
                self._replace(worker)
                code = worker.process.exitcode
                yield TaskOutcome(key, error=f"its worker process died (exit code {code})", seconds=seconds)
            elif self.timeout is not None and worker.started is not None and seconds >= self.timeout:
                key = worker.key
                self._replace(worker)
                reason = f"stopped after {self.timeout:g} s, {self.limit}"
                yield TaskOutcome(key, error=reason, timed_out=True, seconds=seconds)

    def _replace(self, worker: _Worker) -> None:
        self._stop(worker)
        self.workers.remove(worker)

    def call(self, function: Callable[..., Any], *arguments: Any) -> Any:
        """`function(*arguments)` as one task: its value, or what it raised raised here (a SecadError
        with its type); TaskTimeout when it was stopped at the limit, TaskFailed when it raised
        anything else or its worker died."""
        (outcome,) = list(self.run([(None, function, arguments)]))
        if outcome.timed_out:
            raise TaskTimeout(str(outcome.error))
        if outcome.exception is not None:
            raise outcome.exception
        if outcome.error is not None:
            raise TaskFailed(outcome.error)
        return outcome.value

    def close(self) -> None:
        """End every worker: idle ones are asked to leave, busy ones are killed."""
        for worker in self.workers:
            if not worker.busy and worker.process.is_alive():
                try:
                    worker.connection.send(None)
                    worker.process.join(timeout=5)
                except OSError:
                    pass
            self._stop(worker)
        self.workers = []
