"""Write files whole or not at all: write to a temporary name in the same folder, then rename.

A rename within one file system is atomic on POSIX, so a reader (or a resumed run) sees either the
old file or the complete new one, never a half-written one. The temporary is flushed to disk before
the rename, so that a crash of the machine cannot leave a complete-looking name over missing data.

A process killed mid-write cannot delete its temporary; those keep the recognisable names
`.<name>.<8 random characters>.tmp[<suffix>]` (and `.<name>.old` for a folder being replaced), which
`stale_temporaries` finds so that a resumed run can remove them.

A write that fails (disk full, read-only or missing folder, file size limit, no permission) raises
`OutputError`, which names the file that was to be written, never the temporary.
"""

from __future__ import annotations

import contextlib
import errno
import os
import re
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

from secad.errors import OutputError

# errno values that only a write gives (disk full, quota, read-only file system, file size limit): when
# they occur the next write fails the same way, so a run over many shapes stops instead of going on.
# (EACCES can come from reading an input as well; it counts only when a writer here raised it.)
OUTPUT_ERRNOS = frozenset(
    code for code in (errno.ENOSPC, getattr(errno, "EDQUOT", None), errno.EROFS, errno.EFBIG) if code is not None
)

# tempfile's random part: 8 characters of this alphabet (tempfile._RandomNameSequence).
_TEMPORARY_NAME = re.compile(r"^\.(?P<name>.+)\.[a-z0-9_]{8}\.tmp(\..+)?$")


def is_output_failure(error: BaseException) -> bool:
    """True for a failed write that any further output would hit as well (disk full, read-only, ...)."""
    if isinstance(error, OutputError):
        return error.errno in OUTPUT_ERRNOS or error.errno in (errno.EACCES, errno.EPERM)
    return isinstance(error, OSError) and error.errno in OUTPUT_ERRNOS


def _reason(error: OSError) -> str:
    return error.strerror or str(error)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _temporary_sibling(path: Path, suffix: str = "") -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    handle, name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=f".tmp{suffix}", dir=path.parent)
    # mkstemp makes the file private (0600); give it the permissions a plain open() would have.
    os.fchmod(handle, 0o666 & ~_umask())
    os.close(handle)
    return Path(name)


def _flush_to_disk(path: Path) -> None:
    """fsync a file written by another library (it may buffer): a full disk often shows only here."""
    handle = os.open(path, os.O_RDONLY)
    try:
        os.fsync(handle)
    finally:
        os.close(handle)


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike[str], suffix: str = "") -> Iterator[Path]:
    """Yield a temporary path beside `path`; on success rename it onto `path`, on failure delete it.

    `suffix` is appended to the temporary name for writers that choose the format by extension
    (trimesh, OpenCascade's STEP writer).
    """
    target = Path(path)
    try:
        temporary = _temporary_sibling(target, suffix)
    except OSError as error:
        raise OutputError(target, f"cannot write here ({_reason(error)})", error.errno) from error
    try:
        yield temporary
        _flush_to_disk(temporary)
        os.replace(temporary, target)
    except OSError as error:
        temporary.unlink(missing_ok=True)
        raise OutputError(target, f"could not be written ({_reason(error)})", error.errno) from error
    except BaseException:
        temporary.unlink(missing_ok=True)
        raise


@contextlib.contextmanager
def atomic_open(path: str | os.PathLike[str], mode: str = "w", **kwargs: Any) -> Iterator[IO[Any]]:
    """`open()` for writing that leaves either the complete file or nothing."""
    with atomic_path(path) as temporary, open(temporary, mode, **kwargs) as handle:
        yield handle
        handle.flush()
        os.fsync(handle.fileno())


@contextlib.contextmanager
def atomic_directory(path: str | os.PathLike[str]) -> Iterator[Path]:
    """Build a folder under a temporary name and rename it into place when complete.

    An existing folder at `path` is replaced only once the new one is complete. A write that fails
    inside raises `OutputError` naming the file under `path`, not under the temporary name.
    """
    target = Path(path)
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        temporary = Path(tempfile.mkdtemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent))
    except OSError as error:
        raise OutputError(target, f"cannot write here ({_reason(error)})", error.errno) from error
    try:
        temporary.chmod(0o777 & ~_umask())  # mkdtemp makes it private (0700), unlike mkdir
        yield temporary
    except OutputError as error:
        shutil.rmtree(temporary, ignore_errors=True)
        raise OutputError(_outside(error.path, temporary, target), error.problem, error.errno) from error
    except OSError as error:
        shutil.rmtree(temporary, ignore_errors=True)
        inside = error.filename is not None and _outside(error.filename, temporary, target) != str(error.filename)
        if not inside and error.errno not in OUTPUT_ERRNOS:
            raise  # about something else (an input that vanished, say): not a write of this folder
        where = _outside(error.filename, temporary, target) if error.filename is not None else str(target)
        raise OutputError(where, f"could not be written ({_reason(error)})", error.errno) from error
    except BaseException:
        shutil.rmtree(temporary, ignore_errors=True)
        raise
    try:
        if target.exists():
            old = target.with_name(f".{target.name}.old")
            shutil.rmtree(old, ignore_errors=True)
            os.replace(target, old)
            os.replace(temporary, target)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(temporary, target)
    except OSError as error:
        shutil.rmtree(temporary, ignore_errors=True)
        raise OutputError(target, f"could not be put in place ({_reason(error)})", error.errno) from error


def _outside(path: object, temporary: Path, target: Path) -> str:
    """`path` inside the temporary folder, named as it would have been inside the target folder."""
    try:
        return str(target / Path(str(path)).relative_to(temporary))
    except ValueError:
        return str(path)


def check_writable(path: str | os.PathLike[str]) -> None:
    """Fail early, before the work that leads to it, when the file or folder `path` could not be
    written: its folder is missing and cannot be made, is on a read-only file system, or is not ours.

    Probes with a temporary named like `atomic_path`'s, so a kill at that moment leaves nothing that
    a resumed run would not recognise and remove.
    """
    target = Path(path)
    try:
        probe = _temporary_sibling(target)
    except OSError as error:
        raise OutputError(target, f"cannot write here ({_reason(error)})", error.errno) from error
    probe.unlink(missing_ok=True)


def temporary_target(entry_name: str) -> str | None:
    """The name of the file or folder whose temporary (or replaced old folder) `entry_name` is, or None
    when it is not one of ours."""
    match = _TEMPORARY_NAME.match(entry_name)
    if match:
        return match.group("name")
    if entry_name.startswith(".") and entry_name.endswith(".old") and len(entry_name) > len("..old"):
        return entry_name[1 : -len(".old")]
    return None


def stale_temporaries(folder: str | os.PathLike[str], name: str | None = None) -> list[Path]:
    """What killed writers left in `folder` (only for target `name`, if given): temporary files and
    folders of `atomic_path` / `atomic_directory` and the old folder of an interrupted replacement.

    Only safe to remove while nothing else writes to those targets: a live writer's temporary looks
    the same.
    """
    folder = Path(folder)
    if not folder.is_dir():
        return []
    found = []
    for entry in folder.iterdir():
        target = temporary_target(entry.name)
        if target is not None and (name is None or target == name):
            found.append(entry)
    return sorted(found)


def remove_stale_temporaries(folder: str | os.PathLike[str], name: str | None = None) -> list[Path]:
    """Delete `stale_temporaries(folder, name)`; returns what was removed."""
    removed = stale_temporaries(folder, name)
    for entry in removed:
        if entry.is_dir() and not entry.is_symlink():
            shutil.rmtree(entry, ignore_errors=True)
        else:
            entry.unlink(missing_ok=True)
    return removed
