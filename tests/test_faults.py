"""Faults: processes killed mid-way, a full disk, a read-only output folder.

- Kills: the fast versions of benchmarks/kill_train.py (2 SIGKILLs of `secad train`) and of
  benchmarks/kill_resume.py for `secad prepare --resume` (the batch `secad reconstruct` one is in
  tests/test_cad_batch.py).
- A full disk, for real: the commands run in a subprocess under a file size limit (RLIMIT_FSIZE, with
  SIGXFSZ ignored, so that a write past it fails with EFBIG as a full disk fails with ENOSPC).
- A read-only folder, for real: a read-only bind mount in a private mount namespace (`unshare`), where
  the machine allows it (the tests run as root, so chmod would not stop a write).
- ENOSPC itself, in this process: fsync (where a full disk often shows) made to fail for chosen files.

Every case must end with `secad: error: <the output>: <why>`, exit status 1, and no temporary or
half-written file left behind.
"""

from __future__ import annotations

import errno
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from secad.errors import OutputError, SecadError
from secad.pipeline.options import RunOptions

REPOSITORY = Path(__file__).resolve().parents[1]
MODEL = {"latent_dim": 16, "sketch_width": 32, "encoder_channels": [4, 4, 8, 8, 16]}


def _benchmark(name: str) -> Any:
    import importlib

    folder = str(REPOSITORY / "benchmarks")
    if folder not in sys.path:
        sys.path.insert(0, folder)
    return importlib.import_module(name)


def _leftovers(root: Path) -> list[Path]:
    return _benchmark("kill_common").leftover_temporaries(root)


# ---------------------------------------------------------------------------------------------
# Kills


def test_kill_train_twice_resumes_to_the_uninterrupted_run(tmp_path: Path) -> None:
    result = _benchmark("kill_train").run_kill_test(tmp_path, kills=2, checkpoint_every=5, compare=True)
    print(result.table())
    assert result.passed, result.problems
    assert result.identical is True  # the resumed run's parameters equal an uninterrupted run's, bit for bit
    assert len(result.rounds) == 2 and result.final_step == result.total_steps
    assert all(round_.lost <= 5 and round_.last_step >= round_.start_step for round_ in result.rounds)


def test_killed_prepare_resumes_to_the_same_dataset(tmp_path: Path) -> None:
    result = _benchmark("kill_resume").run_prepare_kill(tmp_path, kills=2, shapes=5, seed=1)
    print(result.table())
    assert result.passed, result.problems + result.differences
    assert result.kills, "no kill landed before the run completed"


# ---------------------------------------------------------------------------------------------
# A full disk and a read-only folder, in a subprocess

# Runs `secad` commands in one process, each under its own file size limit, and prints what each
# returned and wrote to stderr as JSON. Everything heavy is imported before any limit applies.
DRIVER = r"""
import contextlib, io, json, logging, resource, signal, sys, traceback
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write past the limit then fails with EFBIG
logging.basicConfig(stream=sys.__stderr__, level=logging.WARNING)
import secad.cli
if len(sys.argv) > 2:  # the limits apply: import what the commands need before they do
    import build123d, cv2, ezdxf, h5py, matplotlib.font_manager, skimage.measure, torch, trimesh
    import torch.utils.tensorboard
    import secad.cad.convert, secad.cad.exporters, secad.cad.outputs, secad.cad.sketches
    import secad.data.prepare, secad.eval.metrics, secad.eval.report, secad.train.pretrain
    import secad.pipeline.field_mesh, secad.pipeline.quality, secad.pipeline.reconstruct
soft, hard = resource.getrlimit(resource.RLIMIT_FSIZE)
results = {}
for name, (limit, argv) in json.loads(sys.argv[1]).items():
    stderr, stdout = io.StringIO(), io.StringIO()
    if limit:
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, hard))
    try:
        with contextlib.redirect_stderr(stderr), contextlib.redirect_stdout(stdout):
            try:
                code = secad.cli.main(argv)
            except BaseException:
                code = "exception"
                traceback.print_exc(file=stderr)
    finally:
        resource.setrlimit(resource.RLIMIT_FSIZE, (soft, hard))
    results[name] = {"code": code, "stderr": stderr.getvalue()}
sys.__stdout__.write(json.dumps(results))
"""


@pytest.fixture(scope="module")
def inputs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    import trimesh

    folder = tmp_path_factory.mktemp("inputs")
    meshes = folder / "meshes"
    meshes.mkdir()
    trimesh.creation.box((30.0, 20.0, 6.0)).export(meshes / "plate.ply")
    broken = folder / "broken"
    broken.mkdir()
    (broken / "junk.stl").write_bytes(b"not a mesh")
    kill_train = _benchmark("kill_train")
    dataset = kill_train.write_dataset(folder / "train.h5", shapes=4, points=512)
    config = kill_train.write_config(folder / "config.json", checkpoint_every=1)
    return {"mesh": meshes / "plate.ply", "meshes": meshes, "broken": broken, "dataset": dataset, "config": config}


def _scenarios(inputs: dict[str, Path], out: Path, limits: dict[str, int]) -> dict[str, tuple[int, list[str]]]:
    fast = ["--steps", "1", "--grid", "32", "--mc-resolution", "0"]
    commands = {
        "prepare": ["prepare", str(inputs["mesh"]), "-o", str(out / "data.h5"), "--no-progress"],
        "train": ["train", "--data", str(inputs["dataset"]), "-o", str(out / "run"), "--steps", "2"]
        + ["--config", str(inputs["config"]), "--no-progress"],
        "reconstruct": ["reconstruct", str(inputs["mesh"]), "-o", str(out / "single"), *fast],
        "batch": ["reconstruct", str(inputs["meshes"]), "-o", str(out / "batch"), *fast],
        "quality": ["bench", "quality", str(inputs["broken"]), "-o", str(out / "quality"), "--steps", "1"],
    }
    return {name: (limit, commands[name]) for name, limit in limits.items()}


def _run_driver(scenarios: dict[str, tuple[int, list[str]]], prefix: list[str] | None = None) -> dict[str, Any]:
    limited = any(limit for limit, _ in scenarios.values())
    command = [*(prefix or []), sys.executable, "-c", DRIVER, json.dumps(scenarios), *(["limits"] if limited else [])]
    environment = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(REPOSITORY / "src")}
    run = subprocess.run(command, capture_output=True, text=True, timeout=600, env=environment)
    assert run.returncode == 0, run.stderr[-3000:]
    return json.loads(run.stdout)


def _assert_clear_error(result: dict[str, Any], names: str, reason: str) -> None:
    """Exit 1 with one `secad: error:` line that names the output (`names`) and the reason."""
    lines = [line for line in result["stderr"].splitlines() if line.startswith("secad: error: ")]
    assert result["code"] == 1 and "Traceback" not in result["stderr"], result["stderr"][-3000:]
    assert len(lines) == 1 and lines[0].startswith(f"secad: error: {names}") and reason in lines[0], lines


@pytest.fixture(scope="module")
def size_limited(inputs: dict[str, Path], tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Any]]:
    """Each command with a file size limit below its first large output: a disk that fills up."""
    out = tmp_path_factory.mktemp("full")
    # prepare: a part file holds 64^3 voxels; train: a checkpoint is over 300 kB; reconstruct: model.step
    # and the sketches are beyond 8 kB; quality (of a broken mesh only): its PNG plots are.
    limits = {"prepare": 16_000, "train": 64_000, "reconstruct": 8_000, "quality": 8_000}
    return out, _run_driver(_scenarios(inputs, out, limits))


def test_full_disk_prepare(size_limited: tuple[Path, dict[str, Any]]) -> None:
    out, results = size_limited
    _assert_clear_error(results["prepare"], str(out / "data.h5.parts"), "File too large")
    assert not (out / "data.h5").exists() and _leftovers(out) == []
    # The work folder stays for `--resume` once there is room; it holds no part of a shape.
    assert not list((out / "data.h5.parts").glob("*.npz"))


def test_full_disk_train_checkpoint(size_limited: tuple[Path, dict[str, Any]]) -> None:
    out, results = size_limited
    _assert_clear_error(results["train"], str(out / "run" / "last.pt"), "File too large")
    assert not list((out / "run").glob("*.pt")) and _leftovers(out / "run") == []


def test_full_disk_reconstruct(size_limited: tuple[Path, dict[str, Any]]) -> None:
    out, results = size_limited
    _assert_clear_error(results["reconstruct"], str(out / "single"), "File too large")
    assert not (out / "single").exists() and _leftovers(out) == []


def test_full_disk_quality_aggregates(size_limited: tuple[Path, dict[str, Any]]) -> None:
    out, results = size_limited
    _assert_clear_error(results["quality"], str(out / "quality"), "File too large")
    assert _leftovers(out / "quality") == [] and not list((out / "quality").glob("*.png"))
    # What was written before the disk filled is whole: results.csv lists the (failed) shape.
    assert "junk" in (out / "quality" / "results.csv").read_text()


def _read_only_mount_works(folder: Path) -> bool:
    probe = 'mount --bind "$1" "$1" && mount -o remount,bind,ro "$1" && ! touch "$1/probe" 2>/dev/null'
    if shutil.which("unshare") is None or shutil.which("mount") is None:
        return False
    run = subprocess.run(["unshare", "--mount", "sh", "-c", probe, "sh", str(folder)], capture_output=True)
    return run.returncode == 0 and not (folder / "probe").exists()


@pytest.fixture(scope="module")
def read_only(inputs: dict[str, Path], tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Any]]:
    """Each command with its output under a read-only bind mount (private to the subprocess)."""
    out = tmp_path_factory.mktemp("read_only")
    if not _read_only_mount_works(out):
        pytest.skip("no read-only bind mounts here (needs unshare and mount privileges)")
    mount = 'mount --bind "$1" "$1" && mount -o remount,bind,ro "$1" && shift && exec "$@"'
    limits = dict.fromkeys(("prepare", "train", "reconstruct", "batch", "quality"), 0)
    return out, _run_driver(_scenarios(inputs, out, limits), ["unshare", "--mount", "sh", "-c", mount, "sh", str(out)])


@pytest.mark.parametrize(
    ("command", "names", "reason"),
    [
        ("prepare", "data.h5", "is not writable"),
        ("reconstruct", "single", "Read-only file system"),
        ("batch", "batch", "Read-only file system"),
        ("quality", "quality", "Read-only file system"),
        ("train", "run", "Read-only file system"),
    ],
)
def test_read_only_output_folder(read_only: tuple[Path, dict[str, Any]], command: str, names: str, reason: str) -> None:
    out, results = read_only
    _assert_clear_error(results[command], str(out / names), reason)
    assert list(out.iterdir()) == []


# ---------------------------------------------------------------------------------------------
# ENOSPC in this process


@pytest.fixture
def disk_full_for(monkeypatch: pytest.MonkeyPatch) -> Any:
    """`disk_full_for(fragment)`: from then on, fsync of a file whose path holds `fragment` fails with
    ENOSPC, as on a full disk."""
    if not Path("/proc/self/fd").is_dir():
        pytest.skip("needs /proc to name the file behind a descriptor")
    real_fsync = os.fsync

    def arm(fragment: str) -> None:
        def fsync(descriptor: int) -> None:
            if fragment in os.readlink(f"/proc/self/fd/{descriptor}"):
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
            real_fsync(descriptor)

        monkeypatch.setattr(os, "fsync", fsync)

    return arm


# The batch runs its shapes here, not in workers: the full disk is a patch of this process.
IN_PROCESS = RunOptions(shape_timeout=None)


def _stand_in_inputs(folder: Path, names: list[str]) -> Path:
    folder.mkdir()
    for name in names:
        (folder / f"{name}.ply").write_text("ply")
    return folder


def test_full_disk_stops_a_batch_and_keeps_what_was_done(tmp_path: Path, disk_full_for: Any) -> None:
    from tests.test_pipeline_batch import stand_in_reconstruction

    from secad.pipeline.batch import reconstruct_batch

    data = _stand_in_inputs(tmp_path / "data", ["a", "b", "c"])
    out = tmp_path / "out"
    disk_full_for("/.b.")  # the temporary folder of shape b's outputs
    with pytest.raises(OutputError, match=rf"^{out / 'b'}/.*: could not be written \(No space left on device\)"):
        reconstruct_batch([data], out, IN_PROCESS, runner=stand_in_reconstruction, echo=False)
    # Not a failure of shape b (the next run redoes it), and c was not started: it would fail the same way.
    assert sorted(p.name for p in out.iterdir()) == ["a", "batch.json", "summary.csv"]
    assert [line.split(",")[0] for line in (out / "summary.csv").read_text().splitlines()] == ["shape", "a"]
    assert _leftovers(out) == []

    disk_full_for("/.summary.csv.")
    with pytest.raises(OutputError, match=rf"^{out / 'summary.csv'}: could not be written"):
        reconstruct_batch([data], out, IN_PROCESS, runner=stand_in_reconstruction, echo=False)
    assert [line.split(",")[0] for line in (out / "summary.csv").read_text().splitlines()] == ["shape", "a"]
    assert _leftovers(out) == []

    disk_full_for("no file has this name")  # room again: the run completes
    assert reconstruct_batch([data], out, IN_PROCESS, runner=stand_in_reconstruction, echo=False).ok == 3


def test_full_disk_quality_results(tmp_path: Path, disk_full_for: Any) -> None:
    from secad.pipeline.quality import QualityConfig, ShapeJob, run_quality_benchmark, shape_dir

    def stand_in(job: ShapeJob, out_dir: Path, config: QualityConfig) -> dict[str, Any]:
        folder = shape_dir(out_dir, job.name)
        folder.mkdir(parents=True)
        report = {"name": job.name, "num_primitives": 1, "valid": True, "metrics": None, "timings": {}}
        (folder / "report.json").write_text(json.dumps(report))
        return report

    data = _stand_in_inputs(tmp_path / "data", ["a"])
    disk_full_for("/.results.csv.")
    with pytest.raises(SecadError, match=rf"^{tmp_path / 'out' / 'results.csv'}: could not be written"):
        run_quality_benchmark([data], tmp_path / "out", QualityConfig(n=1, options=IN_PROCESS), shape_runner=stand_in)
    assert not (tmp_path / "out" / "results.csv").exists() and _leftovers(tmp_path / "out") == []


def test_full_disk_train_checkpoint_in_process(inputs: dict[str, Path], tmp_path: Path, disk_full_for: Any) -> None:
    from secad.model.config import ModelConfig
    from secad.train.config import TrainConfig
    from secad.train.pretrain import train

    config = TrainConfig(steps=2, batch_size=2, points_per_shape=128, checkpoint_every=1, log_every=1)
    run_dir = tmp_path / "run"
    disk_full_for("/.last.pt.")
    with pytest.raises(OutputError, match=rf"^{run_dir / 'last.pt'}: could not be written \(No space left"):
        train(inputs["dataset"], run_dir, config, ModelConfig.from_dict(MODEL), progress=False)
    assert not list(run_dir.glob("*.pt")) and _leftovers(run_dir) == []


def test_full_disk_prepare_in_process(inputs: dict[str, Path], tmp_path: Path, disk_full_for: Any) -> None:
    from secad.data.prepare import PrepareConfig, prepare_dataset

    output = tmp_path / "out.h5"
    config = PrepareConfig(resolution=16, points=256, surface_points=128)
    disk_full_for(f"/.{output.name}.")  # the HDF5 file itself, once every part is done
    with pytest.raises(OutputError, match=rf"^{output}: could not be written \(No space left on device\)"):
        prepare_dataset([inputs["mesh"]], output, config, progress=False)
    assert not output.exists() and _leftovers(tmp_path) == []
    assert len(list(output.with_name("out.h5.parts").glob("*.npz"))) == 1  # kept for --resume

    disk_full_for("no file has this name")
    assert prepare_dataset([inputs["mesh"]], output, config, resume=True, progress=False).skipped == 1
    assert output.is_file() and not output.with_name("out.h5.parts").exists()
