"""Work that can run away is stopped at its limit: secad.pipeline.bounded, the batch around it, and
`secad reconstruct --shape-timeout`."""

from __future__ import annotations

import ctypes
import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from secad.errors import InputError, SecadError
from secad.pipeline.bounded import BoundedWorkers, TaskFailed, TaskTimeout

REPOSITORY = Path(__file__).resolve().parents[1]


def hang_in_c(seconds: float) -> str:
    """Block inside one C call, as an OpenCascade boolean does: no Python signal handler runs there."""
    ctypes.CDLL(None).sleep(int(seconds))
    return "woke"


def echo(value: Any) -> Any:
    return value


def refuse(path: str) -> None:
    raise InputError(path, "is not a mesh")


def die(code: int) -> None:
    os._exit(code)


def test_a_task_past_its_limit_is_stopped_and_the_others_finish() -> None:
    tasks = [("hang", hang_in_c, (120,)), ("a", echo, ("a",)), ("b", echo, ("b",))]
    outcomes = {o.key: o for o in BoundedWorkers(2, timeout=8).run(tasks)}
    # stopped, not woken after its 120 s
    assert outcomes["hang"].timed_out and "8 s" in outcomes["hang"].error and outcomes["hang"].value is None
    assert outcomes["a"].value == "a" and outcomes["b"].value == "b"
    assert not outcomes["a"].timed_out and outcomes["a"].error is None


def test_what_a_task_raises_and_a_dead_worker_are_reasons() -> None:
    tasks = [("bad", refuse, ("part.stl",)), ("dead", die, (3,)), ("after", echo, (1,))]
    outcomes = {o.key: o for o in BoundedWorkers(1, timeout=None).run(tasks)}
    assert isinstance(outcomes["bad"].exception, InputError)
    assert outcomes["bad"].error == "part.stl: is not a mesh"
    assert outcomes["dead"].error == "its worker process died (exit code 3)"
    assert outcomes["after"].value == 1  # a new worker took the next task


def test_call_raises_the_tasks_error_with_its_type_the_timeout_or_the_failure() -> None:
    with pytest.raises(InputError, match="part.stl: is not a mesh"):
        BoundedWorkers(1, timeout=None).call(refuse, "part.stl")
    with pytest.raises(TaskTimeout, match="the time limit per task"):
        BoundedWorkers(1, timeout=5).call(hang_in_c, 120)
    with pytest.raises(TaskFailed, match=r"its worker process died \(exit code 4\)"):
        BoundedWorkers(1, timeout=None).call(die, 4)
    with pytest.raises(TaskFailed, match="ZeroDivisionError"):
        BoundedWorkers(1, timeout=None).call(divmod, 1, 0)
    assert BoundedWorkers(1, timeout=60).call(echo, [1, 2]) == [1, 2]


def hanging_reconstruction(job: Any, base: Path, options: Any) -> dict[str, Any]:
    """A batch runner: the plate reconstructs (a stand-in folder), the other shape hangs in C."""
    if "hang" in job.name:
        hang_in_c(120)
    from secad import layout
    from secad.atomic import atomic_directory

    with atomic_directory(base / job.name) as folder:
        report = {"name": job.name, "valid": True, "metrics": {"cd": 0.1, "iou": 1.0, "valid": True}}
        (folder / layout.REPORT_JSON).write_text(json.dumps(report))
        (folder / layout.REPORT_HTML).write_text("<html></html>")
    return report


def test_a_shape_that_hangs_fails_at_the_limit_and_the_batch_finishes(tmp_path: Path) -> None:
    import trimesh

    from secad.pipeline.batch import reconstruct_batch
    from secad.pipeline.options import RunOptions

    meshes = tmp_path / "meshes"
    meshes.mkdir()
    for name in ("a_plate", "b_hang"):
        trimesh.creation.box(extents=(2.0, 1.0, 0.2)).export(meshes / f"{name}.stl")
    out = tmp_path / "out"
    result = reconstruct_batch(
        [meshes], out, RunOptions(shape_timeout=8), runner=hanging_reconstruction, echo=False
    )
    rows = {row["shape"]: row for row in result.rows}
    assert rows["a_plate"]["status"] == "ok"
    assert rows["b_hang"]["status"] == "failed" and "time limit per shape" in rows["b_hang"]["reason"]
    failure = json.loads((out / "b_hang.failed.json").read_text())
    assert "--shape-timeout" in failure["reason"] and failure["seconds"] >= 8
    assert not [entry for entry in out.iterdir() if entry.name.startswith(".")]


def test_reconstruct_past_its_limit_exits_with_the_reason_and_writes_nothing(tmp_path: Path, box_mesh) -> None:
    mesh = tmp_path / "plate.stl"
    box_mesh.export(mesh)
    out = tmp_path / "out"
    run = subprocess.run(
        [sys.executable, "-m", "secad", "reconstruct", str(mesh), "-o", str(out), "--shape-timeout", "1"],
        capture_output=True,
        text=True,
        timeout=300,
        env={**os.environ, "PYTHONPATH": str(REPOSITORY / "src")},
    )
    assert run.returncode == 1
    assert f"secad: error: {mesh}: stopped after 1 s, the time limit per shape (--shape-timeout)" in run.stderr
    assert not out.exists() and sorted(p.name for p in tmp_path.iterdir()) == ["plate.stl"]


def test_the_shape_timeout_is_checked_and_zero_is_no_limit() -> None:
    from secad.cli import build_parser
    from secad.pipeline.commands import run_options
    from secad.pipeline.options import RunOptions

    def options(*flags: str) -> RunOptions:
        return run_options(build_parser().parse_args(["reconstruct", "in.ply", "-o", "out", *flags]))

    assert options().shape_timeout == RunOptions().shape_timeout > 0
    assert options("--shape-timeout", "0").shape_timeout is None
    with pytest.raises(SecadError, match="--shape-timeout: must be positive"):
        options("--shape-timeout", "-1")
    # it changes no model, so a resumed batch may use another limit
    assert "shape_timeout" not in json.dumps(RunOptions(shape_timeout=5).settings())
