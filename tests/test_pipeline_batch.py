"""`secad reconstruct` over many shapes: torchrun split, shared summary, resume, kills, failures.

The real reconstruction runs on one small mesh and one broken file (2 fine-tune steps, coarse grids);
the bookkeeping around it (names, resume, settings, failures, workers) is tested with a cheap
stand-in runner that writes its folder as reconstruct does. Heavy modules are imported inside the
tests: the worker processes of the `--workers` test import this module to find the stand-in.
"""

from __future__ import annotations

import csv
import importlib
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from secad.atomic import atomic_directory, atomic_open
from secad.cli import main
from secad.errors import InputError, SecadError
from secad.pipeline.batch import SUMMARY_COLUMNS, reconstruct_batch
from secad.pipeline.commands import run_options
from secad.pipeline.jobs import ShapeJob, collect_jobs
from secad.pipeline.options import RunOptions

REPOSITORY = Path(__file__).resolve().parents[1]
FAST = ["--steps", "2", "--grid", "32", "--mc-resolution", "0"]


def _load_benchmark(name: str) -> Any:
    """A script of benchmarks/ as a module (they are not a package, and import each other by name)."""
    folder = str(REPOSITORY / "benchmarks")
    if folder not in sys.path:
        sys.path.insert(0, folder)
    return importlib.import_module(name)


def _read_csv(path: Path) -> list[dict[str, str]]:
    with open(path, newline="", encoding="utf-8") as handle:
        return list(csv.DictReader(handle))


def _hidden(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if p.name.startswith("."))


@pytest.fixture(scope="module")
def meshes(tmp_path_factory: pytest.TempPathFactory) -> Path:
    import trimesh

    folder = tmp_path_factory.mktemp("meshes")
    trimesh.creation.box((30.0, 20.0, 6.0)).export(folder / "a_plate.ply")
    (folder / "b_broken.stl").write_bytes(b"not a mesh at all")
    return folder


def _environment() -> dict[str, str]:
    # One thread, as torchrun gives each of its processes: the same arithmetic in every run compared.
    return {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(REPOSITORY / "src")}


@pytest.fixture(scope="module")
def torchrun_batch(meshes: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, str]:
    """The two shapes over two CPU processes under torchrun: rank 0 gets a_plate, rank 1 b_broken."""
    out = tmp_path_factory.mktemp("torchrun") / "out"
    command = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node", "2"]
    command += ["-m", "secad", "reconstruct", str(meshes), "-o", str(out), *FAST]
    run = subprocess.run(command, capture_output=True, text=True, timeout=600, env=_environment())
    assert run.returncode == 0, run.stdout + run.stderr
    return out, run.stdout


def test_torchrun_splits_the_shapes_and_rank_zero_writes_one_summary(torchrun_batch: tuple[Path, str]) -> None:
    out, stdout = torchrun_batch
    assert "[rank 0] a_plate:" in stdout and "[rank 1] b_broken: failed" in stdout
    rows = _read_csv(out / "summary.csv")
    assert list(rows[0]) == list(SUMMARY_COLUMNS)
    assert [row["shape"] for row in rows] == ["a_plate", "b_broken"]
    plate, broken = rows
    report = json.loads((out / "a_plate" / "report.json").read_text())
    assert report["valid"] is True and plate["status"] == "ok" and plate["reason"] == ""
    assert float(plate["total_s"]) == report["timings"]["total"] and float(plate["finetune_s"]) > 0
    assert float(plate["cd"]) == report["metrics"]["cd"] and float(plate["iou"]) == report["metrics"]["iou"]
    assert (out / "a_plate" / "program.json").is_file() and (out / "a_plate" / "report.html").is_file()
    assert broken["status"] == "failed" and "b_broken.stl" in broken["reason"] and broken["cd"] == ""
    assert json.loads((out / "b_broken.failed.json").read_text())["reason"] == broken["reason"]
    assert f"{out}: 2 shapes: 1 ok, 1 failed" in stdout.splitlines()
    assert _hidden(out) == []


def test_a_rerun_skips_finished_shapes(torchrun_batch: tuple[Path, str], meshes: Path, tmp_path: Path) -> None:
    out = tmp_path / "out"
    shutil.copytree(torchrun_batch[0], out)
    stamps = {"a_plate": (out / "a_plate" / "report.json").stat().st_mtime_ns}
    (out / "a_plate" / "report.html").unlink()  # stopped between the folder and its page: the page is redone
    before = _read_csv(out / "summary.csv")
    assert main(["reconstruct", str(meshes), "-o", str(out), *FAST]) == 0
    assert {name: (out / name / "report.json").stat().st_mtime_ns for name in stamps} == stamps
    assert (out / "a_plate" / "report.html").is_file()
    after = _read_csv(out / "summary.csv")
    assert [{k: v for k, v in row.items() if k != "total_s"} for row in after] == [
        {k: v for k, v in row.items() if k != "total_s"} for row in before
    ]

    # Other settings would mix two kinds of results in one folder: refused, nothing changed.
    with pytest.raises(SecadError, match=r"other settings \(finetune.steps 2 here, 3 now\)"):
        reconstruct_batch([meshes], out, options_from(["--steps", "3", "--grid", "32", "--mc-resolution", "0"]))
    # The weighting is recorded as resolved (the default from the shipped weights is "balanced"), so a
    # folder made with the default refuses a run that asks for another one.
    settings = json.loads((out / "batch.json").read_text())
    assert settings["finetune"]["weighting"] == "balanced"
    assert json.loads((out / "a_plate" / "report.json").read_text())["finetune"]["weighting"] == "balanced"
    # trimmed by default, which a resumed run must share too (an untrimmed run is another experiment);
    # the refined plate lies inside the input's box, so it needed no trim
    assert settings["convert"]["trim"] is True
    report = json.loads((out / "a_plate" / "report.json").read_text())
    assert report["refinement"]["applied"] is True and report["trim"]["applied"] is False


def options_from(flags: list[str]) -> Any:
    """The RunOptions that `secad reconstruct` builds from these flags."""
    from secad.cli import build_parser

    return run_options(build_parser().parse_args(["reconstruct", "in.ply", "-o", "out", *flags]))


@pytest.mark.parametrize(
    ("flag", "setting"),
    [
        (["--steps", "7"], "finetune.steps"),
        (["--weighting", "guarded"], "finetune.weighting"),
        (["--finetune", "always"], "finetune.when"),
        (["--weights", "none"], "weights"),
        (["--curves", "bspline"], "convert.curves"),
        (["--normalized"], "convert.normalized"),
        (["--grid", "48"], "convert.grid"),
        (["--grid-coarse-step", "1"], "convert.grid_coarse_step"),
        (["--no-trim"], "convert.trim"),
        (["--no-freecad"], "convert.freecad"),
        (["--mc-resolution", "16"], "field_mesh.resolution"),
        (["--refine", "none"], "refine.mode"),
    ],
)
def test_a_rerun_with_any_other_setting_is_refused(tmp_path: Path, flag: list[str], setting: str) -> None:
    data = _inputs(tmp_path / "data", ["a"])
    out = tmp_path / "out"
    reconstruct_batch([data], out, options_from([]), runner=stand_in_reconstruction, echo=False)
    before = (out / "batch.json").read_text()
    with pytest.raises(SecadError, match=rf"other settings \((.*, )?{setting} "):
        reconstruct_batch([data], out, options_from(flag), runner=stand_in_reconstruction, echo=False)
    assert (out / "batch.json").read_text() == before
    # the same settings resume
    assert reconstruct_batch([data], out, options_from([]), runner=stand_in_reconstruction, echo=False).ok == 1


def test_a_bad_conversion_flag_is_named() -> None:
    with pytest.raises(SecadError, match="--grid-coarse-step: 0 is not a step of at least 1"):
        options_from(["--grid-coarse-step", "0"])


def test_a_killed_batch_resumes_to_the_outputs_of_an_uninterrupted_one(
    torchrun_batch: tuple[Path, str], meshes: Path, tmp_path: Path
) -> None:
    """SIGKILL (of the whole process group) while the first shape is in flight, resume, and compare with
    the uninterrupted torchrun batch by the kill benchmark's rules."""
    import torch

    kill_common = _load_benchmark("kill_common")
    kill_resume = _load_benchmark("kill_resume")
    out = tmp_path / "killed"
    watched = kill_common.Watched(["reconstruct", str(meshes), "-o", str(out), *FAST])
    # Killed while the shape's folder is being written: what that leaves is its half-built folder under
    # a temporary name, which the resumed run must remove and redo.
    building = lambda: any(path.is_dir() for path in out.glob(".a_plate.*.tmp"))  # noqa: E731 (not the write probe)
    assert watched.wait_until(building, timeout=300), watched.stderr
    watched.kill()
    assert not (out / "a_plate").exists(), "the kill came too late to interrupt anything"
    (half_written,) = out.glob(".a_plate.*.tmp")

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        assert main(["reconstruct", str(meshes), "-o", str(out), *FAST]) == 0
    finally:
        torch.set_num_threads(threads)
    assert not half_written.exists()
    assert kill_resume.compare_batches(torchrun_batch[0], out) == []


# ---------------------------------------------------------------------------------------------
# The bookkeeping, with a stand-in for reconstruct


def stand_in_reconstruction(job: ShapeJob, out_dir: Path, options: Any) -> dict[str, Any]:
    """Writes the shape's folder as reconstruct does (atomically, report.json last); fails on "broken"."""
    if "broken" in job.name:
        raise InputError(job.input_path, "not a mesh")
    report = {
        "name": job.name,
        "valid": "flat" not in job.name,
        "problems": [] if "flat" not in job.name else ["the solid is empty"],
        "num_primitives": 2,
        "metrics": {"cd": 1.5, "ecd": 2.5, "nc": 0.75, "num_primitives": 2, "iou": 0.5, "valid": True},
        "timings": {"prepare": 0.1, "finetune": 1.0, "convert": 0.2, "evaluate": 0.3, "total": 1.6},
    }
    with atomic_directory(out_dir / job.name) as folder:
        written = {"name": job.name, "steps": options.finetune.steps, "process": os.getpid()}
        for name, text in (("program.json", json.dumps(written)), ("report.html", "<html></html>")):
            with atomic_open(folder / name, "w") as handle:
                handle.write(text)
        with atomic_open(folder / "report.json", "w") as handle:
            json.dump(report, handle)
    return report


def _inputs(folder: Path, names: list[str]) -> Path:
    folder.mkdir()
    for name in names:
        (folder / f"{name}.ply").write_text("ply")  # read only by the stand-in, which never opens it
    return folder


def test_failures_are_recorded_and_retried_and_the_others_go_on(tmp_path: Path) -> None:
    data = _inputs(tmp_path / "data", ["a", "b_broken", "c_flat", "d"])
    out = tmp_path / "out"
    result = reconstruct_batch([data], out, options_from(["--steps", "1"]), runner=stand_in_reconstruction, echo=False)
    assert (result.ok, result.failed) == (2, 2)
    rows = {row["shape"]: row for row in _read_csv(out / "summary.csv")}
    assert rows["a"]["status"] == "ok" and rows["a"]["cd"] == "1.5" and rows["a"]["total_s"] == "1.6"
    assert rows["b_broken"]["status"] == "failed" and "not a mesh" in rows["b_broken"]["reason"]
    assert rows["c_flat"]["reason"] == "no valid solid (the solid is empty)"
    assert (out / "b_broken.failed.json").is_file() and not (out / "c_flat.failed.json").exists()

    # The next run retries the shape that raised (its cause may be gone) and skips the rest.
    (data / "b_broken.ply").rename(data / "b.ply")
    stamp = (out / "a" / "report.json").stat().st_mtime_ns
    again = reconstruct_batch([data], out, options_from(["--steps", "1"]), runner=stand_in_reconstruction, echo=False)
    assert [row["shape"] for row in again.rows] == ["a", "b", "c_flat", "d"] and again.done_before == 3
    assert (out / "a" / "report.json").stat().st_mtime_ns == stamp


def test_workers_give_the_same_summary(tmp_path: Path) -> None:
    data = _inputs(tmp_path / "data", ["a", "b_broken", "c", "d"])
    in_process = RunOptions(shape_timeout=None)
    serial = reconstruct_batch([data], tmp_path / "serial", in_process, runner=stand_in_reconstruction, echo=False)
    parallel = reconstruct_batch([data], tmp_path / "parallel", runner=stand_in_reconstruction, workers=2, echo=False)

    # A failed shape's total_s is the wall time it took to fail (ms, more on a loaded machine): not compared.
    def same_in_both(rows: list[dict]) -> list[dict]:
        return [{**row, "total_s": None} if row["status"] == "failed" else row for row in rows]

    assert same_in_both(serial.rows) == same_in_both(parallel.rows) and len(serial.rows) == 4
    processes = {json.loads((tmp_path / "parallel" / n / "program.json").read_text())["process"] for n in "acd"}
    assert os.getpid() not in processes  # made by the pool's workers


def test_every_shape_failing_exits_1(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    data = tmp_path / "data"
    data.mkdir()
    (data / "a.stl").write_bytes(b"junk")
    (data / "b.stl").write_bytes(b"junk")
    assert main(["reconstruct", str(data), "-o", str(tmp_path / "out"), *FAST]) == 1
    captured = capsys.readouterr()
    assert "2 shapes: 0 ok, 2 failed" in captured.out and "no shape was reconstructed" in captured.err
    assert main(["reconstruct", str(tmp_path / "none"), str(data), "-o", str(tmp_path / "x")]) == 1
    assert "none: no such file or folder" in capsys.readouterr().err


def test_job_names_are_unique_safe_folder_names(tmp_path: Path) -> None:
    import h5py
    import numpy as np

    dataset = tmp_path / "set.h5"
    names = ["../escape", ".hidden", "summary.csv", "x", "x", "x_1"]
    with h5py.File(dataset, "w") as handle:
        handle.create_dataset("names", data=np.array(names, dtype=h5py.string_dtype()))
    jobs = collect_jobs([dataset], reserved={"summary.csv"})
    assert [job.name for job in jobs] == ["_._escape", "_hidden", "summary.csv_1", "x", "x_1", "x_1_1"]
    assert [job.index for job in jobs] == list(range(6))
