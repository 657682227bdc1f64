"""What the kill scripts share: a `secad` command in its own process group, watched and SIGKILLed.

The command runs in a new session, so that SIGKILL reaches it and any worker processes it started,
as a machine that loses power or an out-of-memory killer would. Its stderr is read as it comes: tqdm
is told (through its TQDM_* environment variables) to print every step, so the last count it printed
is the work done when the kill landed.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path

SECAD = (sys.executable, "-m", "secad")
# tqdm's "12/40 [" : the count of finished units, then the total.
PROGRESS = re.compile(r"(\d+)/(\d+) \[")


def child_environment() -> dict[str, str]:
    """The environment of a watched command: every progress update printed, one thread unless set."""
    environment = dict(os.environ)
    environment.update(TQDM_MININTERVAL="0", TQDM_MINITERS="1", PYTHONUNBUFFERED="1")
    environment.setdefault("OMP_NUM_THREADS", "1")
    return environment


class Watched:
    """A running `secad` command whose output is collected by reader threads."""

    def __init__(self, arguments: Sequence[str], cwd: Path | None = None) -> None:
        self.arguments = [*SECAD, *arguments]
        self.started = time.perf_counter()
        self.process = subprocess.Popen(
            self.arguments,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            cwd=cwd,
            env=child_environment(),
            start_new_session=True,
        )
        self.progress: int | None = None  # the last tqdm count printed
        self.progress_seen: list[tuple[float, int]] = []  # (seconds since the start, count) as printed
        self._stdout: list[bytes] = []
        self._stderr: list[bytes] = []
        self._readers = [
            threading.Thread(target=self._read, args=(self.process.stdout, self._stdout, False), daemon=True),
            threading.Thread(target=self._read, args=(self.process.stderr, self._stderr, True), daemon=True),
        ]
        for reader in self._readers:
            reader.start()

    def _read(self, stream: object, into: list[bytes], parse: bool) -> None:
        pending = b""
        for chunk in iter(lambda: os.read(stream.fileno(), 65536), b""):  # type: ignore[attr-defined]
            into.append(chunk)
            if not parse:
                continue
            pending += chunk
            # tqdm starts each update with "\r" and ends it with nothing: the last update is the tail.
            *complete, pending = re.split(rb"[\r\n]", pending)
            for line in [*complete, pending]:
                found = PROGRESS.findall(line.decode("utf-8", "replace"))
                if found and int(found[-1][0]) != self.progress:
                    self.progress = int(found[-1][0])
                    self.progress_seen.append((time.perf_counter() - self.started, self.progress))

    def seconds_per_unit(self) -> float | None:
        """How long one step (shape, ...) took, from the counts printed so far."""
        if len(self.progress_seen) < 2:
            return None
        (first_time, first), (last_time, last) = self.progress_seen[0], self.progress_seen[-1]
        return (last_time - first_time) / (last - first) if last > first else None

    @property
    def running(self) -> bool:
        return self.process.poll() is None

    def wait_until(self, condition: Callable[[], bool], timeout: float, poll: float = 0.005) -> bool:
        """Poll `condition` while the command runs; False when it ended (or timed out) first."""
        deadline = time.perf_counter() + timeout
        while time.perf_counter() < deadline:
            if condition():
                return True
            if not self.running:
                return condition()
            time.sleep(poll)
        return False

    def wait_for_progress(self, count: int, timeout: float) -> bool:
        """Wait until tqdm has printed `count` (or more); False when the command ended first."""
        return self.wait_until(lambda: (self.progress or 0) >= count, timeout)

    def kill(self) -> None:
        """SIGKILL the whole process group, then collect what it printed before it died."""
        try:
            os.killpg(self.process.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        self.process.wait()
        self._join()

    def finish(self, timeout: float) -> int:
        """Wait for the command to end by itself; its exit status."""
        try:
            code = self.process.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.kill()
            raise RuntimeError(f"{' '.join(self.arguments)} did not finish in {timeout:.0f} s") from None
        self._join()
        return code

    def _join(self) -> None:
        for reader in self._readers:
            reader.join(timeout=10)
        for stream in (self.process.stdout, self.process.stderr):
            if stream is not None:
                stream.close()

    @property
    def stdout(self) -> str:
        return b"".join(self._stdout).decode("utf-8", "replace")

    @property
    def stderr(self) -> str:
        return b"".join(self._stderr).decode("utf-8", "replace")


def run_secad(arguments: Sequence[str], timeout: float) -> tuple[int, str, str]:
    """Run a `secad` command to its end: (exit status, stdout, stderr)."""
    watched = Watched(arguments)
    code = watched.finish(timeout)
    return code, watched.stdout, watched.stderr


def leftover_temporaries(root: Path) -> list[Path]:
    """Every temporary of an atomic writer under `root` (recursively)."""
    from secad.atomic import temporary_target

    found = []
    for folder, names, files in os.walk(root):
        for name in [*names, *files]:
            if temporary_target(name) is not None:
                found.append(Path(folder) / name)
    return sorted(found)


def format_table(header: Sequence[str], rows: Sequence[Sequence[object]]) -> str:
    """A Markdown table."""
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(cell) for cell in row) + " |" for row in rows]
    return "\n".join(lines)
