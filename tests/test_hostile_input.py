"""Hostile and broken input: the corpus of tests/data/hostile/ and fuzzed checkpoints and programs.

Every file goes through its public reader and through the command line. Each gives a clear error
(`InputError` naming the file; exit 1 with one `secad: error:` line naming it) or a correct result; never
a raw exception, a hang, code run from a pickle, or partial output. tests/data/README.md says what is
wrong with each file; `python tests/data/make_corpus.py` rebuilds them.
"""

from __future__ import annotations

import builtins
import contextlib
import faulthandler
import io
import json
import logging
import os
import pickle
import resource
import signal
import subprocess
import sys
import tempfile
import zipfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
import trimesh
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mutations import BYTE_OPERATIONS, mutate_bytes
from secad.cli import main
from secad.data.dataset import OccupancyDataset, read_shape
from secad.data.mesh import load_mesh
from secad.data.prepare import PrepareConfig, prepare_shape
from secad.errors import InputError, SecadError
from secad.eval.metrics import count_primitives
from secad.model.network import SECADNet
from secad.train.checkpoints import checkpoint_model_config, load_module_state, read_checkpoint
from secad.train.finetune import load_finetuned, shape_field

CORPUS = Path(__file__).parent / "data" / "hostile"
README = Path(__file__).parent / "data" / "README.md"
CASE_TIMEOUT_S = 30  # the slowest correct case (a whole `secad convert`) takes about 5 s
OK = None  # expected outcome: a correct result rather than an error


@dataclass(frozen=True)
class Case:
    error: str | None  # a regex the reader's error must match, or OK
    cli_error: str | None = "same"  # the command line's, when it differs ("same": as the reader)
    at_risk: bool = False  # a header or size that could make a reader allocate without bound
    xfail: str | None = None  # a known bug of the reader, outside this suite's reach to fix

    @property
    def cli(self) -> str | None:
        return self.error if self.cli_error == "same" else self.cli_error


CASES: dict[str, Case] = {
    # Meshes
    "stl_truncated.stl": Case("truncated binary STL"),
    "stl_huge_count_2e31.stl": Case("header says 2147483648 triangles", at_risk=True),
    "stl_huge_count_max.stl": Case("header says 4294967295 triangles", at_risk=True),
    "stl_header_only.stl": Case("no faces"),
    "stl_ascii_garbage.stl": Case("no faces"),
    "stl_binary_nan.stl": Case("NaN or infinite"),
    "stl_degenerate.stl": Case("zero surface area"),
    "ply_ascii_huge_vertex_count.ply": Case("truncated ASCII PLY", at_risk=True),
    "ply_ascii_huge_face_count.ply": Case("truncated ASCII PLY", at_risk=True),
    "ply_binary_huge_vertex_count.ply": Case("not a readable PLY", at_risk=True),
    "ply_binary_truncated.ply": Case("not a readable PLY"),
    "ply_garbage.ply": Case("not a readable PLY"),
    "ply_face_index_out_of_range.ply": Case("vertices that do not exist"),
    "ply_negative_face_index.ply": Case("vertices that do not exist"),
    "obj_garbage.obj": Case("no faces"),
    "obj_inf.obj": Case("NaN or infinite"),
    "obj_face_index_out_of_range.obj": Case("not a readable OBJ"),
    "obj_only_comments.obj": Case("no faces"),
    "obj_degenerate_collinear.obj": Case("flat"),
    "obj_self_intersecting.obj": Case(OK),
    "obj_open.obj": Case(OK),
    "obj_inverted.obj": Case(OK),
    "off_huge_count.off": Case("not a readable OFF", at_risk=True),
    "off_truncated.off": Case("not a readable OFF"),
    "off_bad_header.off": Case("not a readable OFF"),
    "glb_truncated.glb": Case("not a readable GLB"),
    "glb_huge_chunk.glb": Case("not a readable GLB", at_risk=True),
    "gltf_bad_json.gltf": Case("not a readable GLTF"),
    "gltf_missing_buffer.gltf": Case("not a readable GLTF"),
    "gltf_no_meshes.gltf": Case("no faces"),
    # Point clouds: read by `secad prepare` and as the ground truth of `secad evaluate`
    "cloud_ok_box.xyz": Case(OK),
    "cloud_ok_box_normals.ply": Case(OK),
    "cloud_ok_box.las": Case(OK),
    "cloud_too_few.ply": Case("too few points to reconstruct: 50"),
    "cloud_duplicates.xyz": Case("too few points to reconstruct: 10 distinct"),
    "cloud_plane.xyz": Case("all points lie on a plane"),
    "cloud_line.xyz": Case("all points lie on a line"),
    "cloud_nan.xyz": Case("NaN or infinite coordinates"),
    "cloud_not_numbers.xyz": Case("not a point cloud"),
    "cloud_binary_garbage.xyz": Case("not a point-cloud text file"),
    "cloud_truncated.xyz": Case("truncated: the last line"),
    "cloud_pts_count_mismatch.pts": Case("count line says 1000 points"),
    "cloud_truncated.ply": Case("not a readable PLY"),
    "cloud_huge_count.ply": Case("not a readable PLY", at_risk=True),
    "cloud_npy_truncated.npy": Case("truncated NPY"),
    "cloud_npy_huge_header.npy": Case("truncated NPY", at_risk=True),
    "cloud_npy_two_columns.npy": Case("has shape \\(300, 2\\)"),
    "cloud_npy_object.npy": Case("Python objects"),
    "cloud_npz_no_points.npz": Case("no points array"),
    "cloud_npz_truncated.npz": Case("not a readable NPZ"),
    "cloud_las_truncated.las": Case("not a readable LAS"),
    # STEP
    "step_garbage.step": Case("STEP file holds no geometry|not a readable STEP"),
    "step_empty_data.step": Case("STEP file holds no geometry|not a readable STEP"),
    "step_header_only.stp": Case("STEP file holds no geometry|not a readable STEP"),
    "step_truncated.step": Case("STEP file holds no geometry|not a readable STEP"),
    "step_dangling_refs.step": Case("STEP file holds no geometry|not a readable STEP"),
    # HDF5 datasets
    "h5_ok_tiny.h5": Case(OK),
    "h5_missing_points.h5": Case("no 'points' dataset"),
    "h5_points_two_columns.h5": Case("'points' has shape"),
    "h5_string_voxels.h5": Case("'voxels' has dtype"),
    "h5_nan_points.h5": Case("NaN or infinite samples"),
    "h5_count_mismatch.h5": Case("one entry per shape"),
    "h5_voxels_group.h5": Case("'voxels' is a group"),
    "h5_zero_shapes.h5": Case("holds no shapes"),
    "h5_huge_voxel_grid.h5": Case("8192\\^3 grid", at_risk=True),
    "h5_huge_point_count.h5": Case("100000000000 points per shape", at_risk=True),
    "h5_scale_text.h5": Case("'scale' has dtype"),
    "h5_imnet_values_mismatch.h5": Case("'values_64' has shape"),
    "h5_truncated.h5": Case("not a readable HDF5"),
    # Pre-training checkpoints
    "ckpt_ok_tiny.pt": Case(OK),
    "ckpt_other_model_state_dict.pt": Case("not a secad-checkpoint"),
    "ckpt_weights_of_another_config.pt": Case("weight .* has shape"),
    "ckpt_truncated_zip.pt": Case("corrupt or truncated"),
    "ckpt_empty.pt": Case("corrupt or truncated"),
    "ckpt_pickle_exploit_zip.pt": Case("corrupt or truncated"),
    "ckpt_pickle_exploit_legacy.pt": Case("corrupt or truncated"),
    "ckpt_not_a_dict.pt": Case("not a secad-checkpoint"),
    "ckpt_format_version_99.pt": Case("unsupported format version 99"),
    "ckpt_huge_model_config.pt": Case("parameters, more than", at_risk=True),
    "ckpt_model_config_wrong_types.pt": Case("invalid model config"),
    # Fine-tuned states
    "state_ok_tiny.pt": Case(OK),
    "state_missing_keys.pt": Case("lacks 'latent'"),
    "state_latent_wrong_shape.pt": Case("latent code does not have shape"),
    "state_nan_latent.pt": Case("NaN or infinite"),
    "state_inf_box_head.pt": Case("NaN or infinite"),
    "state_wrong_types.pt": Case("wrong type"),
    "state_zero_scale.pt": Case("scale 0.0 is not a positive number"),
    "state_of_another_config.pt": Case("weight 'linear.weight' has shape"),
    # program.json: the reader is load_program + build_solid; the command line reads it for #P only.
    "program_ok_square.json": Case(OK),
    "program_200_curves.json": Case(OK),
    "program_missing_cylinders.json": Case("'cylinders' is missing"),
    "program_cylinder_missing_origin.json": Case("has no 'origin'"),
    "program_wrong_format.json": Case("not a secad-program"),
    "program_cylinders_not_list.json": Case("'cylinders' is missing"),
    "program_cylinder_not_object.json": Case("cylinder 0"),
    "program_loops_not_list.json": Case("cylinder 0"),
    "program_loop_not_object.json": Case("cylinder 0 loop 0"),
    "program_depth_is_text.json": Case("cylinder 0 loop 0"),
    "program_origin_is_text.json": Case("'origin' is not a number array"),
    "program_curve_points_missing.json": Case(OK),
    "program_absurd_1e300.json": Case(OK),
    "program_nan.json": Case("holds NaN or infinite"),
    "program_negative_radius.json": Case(OK),
    "program_bspline_huge_degree.json": Case(OK),
    "program_hole_without_parent.json": Case("a hole needs its parent"),
    "program_truncated.json": Case("not a readable JSON"),
    "program_not_utf8.json": Case("not a readable JSON"),
    "program_empty.json": Case("not a readable JSON"),
    "program_is_a_list.json": Case("not a secad-program"),
}
# Non-finite placements crash (NaN) or hang (inf) OpenCascade; the program check refuses them.
CASES["program_origin_nan.json"] = Case("'origin' holds NaN or infinite")
CASES["program_origin_inf.json"] = Case("'origin' holds NaN or infinite")
CASES["program_rotation_inf.json"] = Case("'rotation' holds NaN or infinite")
# Programs that load but do not build: build_solid reports the cylinder instead of raising.
UNBUILDABLE = {"program_curve_points_missing.json", "program_absurd_1e300.json", "program_negative_radius.json",
               "program_bspline_huge_degree.json"}
MESH_PREFIXES = ("stl", "ply", "obj", "off", "glb", "gltf", "step")


def _params(check: str) -> list[Any]:
    params = []
    for name, case in CASES.items():
        marks = []
        if case.xfail and check == "reader":
            marks.append(pytest.mark.xfail(strict=True, raises=XFAIL_RAISES, reason=case.xfail))
        params.append(pytest.param(name, marks=marks, id=name))
    return params


class CaseTimeout(Exception):
    """A case ran past its time limit."""


@contextlib.contextmanager
def time_limit(seconds: int = CASE_TIMEOUT_S) -> Iterator[None]:
    """Fail a case that runs too long: SIGALRM for Python code, and a hard exit with every thread's
    stack if a C library does not come back to Python at all."""

    def expire(signum: int, frame: object) -> None:
        raise CaseTimeout(f"no result within {seconds} s")

    previous = signal.signal(signal.SIGALRM, expire)
    signal.alarm(seconds)
    faulthandler.dump_traceback_later(seconds * 2, exit=True, file=sys.__stderr__)
    try:
        yield
    finally:
        faulthandler.cancel_dump_traceback_later()
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)


class ChildCrashed(Exception):
    """The reader killed its process (a segmentation fault in a C library, for one)."""


XFAIL_RAISES = (TypeError, AttributeError, ChildCrashed, CaseTimeout)
BUILD_TIMEOUT_S = 4  # a program of the corpus builds in well under a second; one that hangs is cut off

# Builds programs, one JSON path per line in, one JSON outcome per line out. OpenCascade runs in this
# separate process because hostile numbers can make it crash or hang, which would end the whole test
# run. It is a fresh interpreter rather than a fork of this one: once OpenCascade has started its thread
# pool here, a forked child gets the pool without its threads and waits on them for ever.
_BUILDER = """
import json, sys
from secad.cad.program import load_program
from secad.cad.solid import build_solid
from secad.errors import InputError
print("ready", flush=True)
for line in sys.stdin:
    try:
        built = build_solid(load_program(json.loads(line)))
        outcome = {"ok": [built.valid, [f.as_dict() for f in built.failures], built.volume(), built.problems]}
    except InputError as error:
        outcome = {"input_error": [error.path, error.problem]}
    except Exception as error:
        outcome = {"error": [type(error).__name__, str(error)]}
    print(json.dumps(outcome), flush=True)
"""


class ProgramBuilder:
    """The builder process, started on first use and again after a case crashed or hung it."""

    def __init__(self) -> None:
        self.process: subprocess.Popen[str] | None = None

    def build(
        self, path: Path, timeout: int = BUILD_TIMEOUT_S
    ) -> tuple[bool, list[dict[str, Any]], float, list[str]]:
        if self.process is None or self.process.poll() is not None:
            self.process = subprocess.Popen([sys.executable, "-c", _BUILDER], stdin=subprocess.PIPE,
                                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
            # Importing OpenCascade is not part of a case's time.
            assert self._wait_for_line(60) == "ready\n", "the builder process did not start"
        assert self.process.stdin is not None and self.process.stdout is not None
        self.process.stdin.write(json.dumps(str(path)) + "\n")
        self.process.stdin.flush()
        line = self._wait_for_line(timeout)
        if line is None:
            self.close()
            raise CaseTimeout(f"no result within {timeout} s")
        if not line:
            code = self.process.wait()
            raise ChildCrashed(f"the builder process died with exit code {code}")
        outcome = json.loads(line)
        if "ok" in outcome:
            return tuple(outcome["ok"])  # type: ignore[return-value]
        if "input_error" in outcome:
            raise InputError(*outcome["input_error"])
        kind, message = outcome["error"]
        error_type = getattr(builtins, kind, None)
        raise (error_type if isinstance(error_type, type) and issubclass(error_type, Exception) else RuntimeError)(
            f"{kind}: {message}"
        )

    def _wait_for_line(self, timeout: float) -> str | None:
        """The builder's next line ("" when it died), or None after `timeout` seconds."""
        import select

        assert self.process is not None and self.process.stdout is not None
        if not select.select([self.process.stdout], [], [], timeout)[0]:
            return None
        return self.process.stdout.readline()

    def close(self) -> None:
        if self.process is not None:
            self.process.kill()
            self.process.wait()
            self.process = None


@pytest.fixture(scope="module", autouse=True)
def builder() -> Iterator[ProgramBuilder]:
    BUILDER.close()
    yield BUILDER
    BUILDER.close()


BUILDER = ProgramBuilder()


@pytest.fixture
def marker(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[Path]:
    """The file the corpus' hostile pickles create when they are run; it must never appear."""
    path = tmp_path / "pickle-ran"
    monkeypatch.setenv("SECAD_PICKLE_MARKER", str(path))
    yield path
    assert not path.exists(), "a pickle in the corpus ran code"


def test_every_corpus_file_has_a_case_and_a_readme_entry() -> None:
    files = {p.name for p in CORPUS.iterdir()}
    assert files == set(CASES), f"without a case: {files - set(CASES)}, without a file: {set(CASES) - files}"
    readme = README.read_text(encoding="utf-8")
    assert not [name for name in files if f"`{name}`" not in readme]
    assert all(p.stat().st_size <= 16_000 for p in CORPUS.iterdir())
    assert len(CASES) >= 25


def _read(path: Path) -> Any:
    """The public reader of the file's kind, with what it gives checked for being a correct result."""
    name = path.name
    if name.startswith(MESH_PREFIXES):
        mesh = load_mesh(path)
        assert len(mesh.faces) > 0 and np.isfinite(mesh.vertices).all()
        assert float(mesh.volume) > 0  # an inside-out input comes back the right way round
        return mesh
    if name.startswith("cloud"):
        shape = prepare_shape(path, PrepareConfig(resolution=8, points=128, surface_points=32))
        assert shape.preparation["input"] == "points" and shape.voxels.any()
        assert np.isfinite(shape.points).all() and np.isfinite(shape.surface_normals).all()
        return shape
    if name.startswith("h5"):
        shape = read_shape(path)
        dataset = OccupancyDataset(path, points_per_shape=16)
        items = [dataset[index] for index in range(len(dataset))]
        assert shape.points.shape[1] == 3 and np.isfinite(shape.points).all()
        assert all(item["points"].shape == (16, 3) for item in items)
        return shape
    if name.startswith("ckpt"):
        data = read_checkpoint(path)
        network = SECADNet(checkpoint_model_config(path, data))
        load_module_state(network, data["model"], path, "model")
        return network
    if name.startswith("state"):
        state = load_finetuned(path)
        occupancy = shape_field(state).occupancy(np.zeros((5, 3)))
        assert occupancy.shape == (5,) and np.isfinite(occupancy).all()
        return state
    if name.startswith("program"):
        valid, failures, volume, _ = BUILDER.build(path)
        if name in UNBUILDABLE:
            assert not valid and failures and failures[0]["stage"] == "build"
        else:
            assert valid and not failures and volume > 0
        return valid
    raise AssertionError(f"no reader for {name}")


@pytest.mark.parametrize("name", _params("reader"))
def test_reader_gives_a_clear_error_or_a_correct_result(
    name: str, marker: Path, caplog: pytest.LogCaptureFixture
) -> None:
    path = CORPUS / name
    case = CASES[name]
    with time_limit(), caplog.at_level(logging.WARNING):
        if case.error is OK:
            _read(path)
        else:
            with pytest.raises(InputError, match=case.error) as caught:
                _read(path)
            assert str(path) in str(caught.value)
    if name in ("obj_open.obj", "obj_inverted.obj"):
        # A correct result, but not the input as given: the user is told.
        expected = "not watertight" if name == "obj_open.obj" else "normals point inwards"
        assert any(expected in record.getMessage() and name in record.getMessage() for record in caplog.records)


@pytest.fixture(scope="module")
def reference_box(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("reference") / "box.obj"
    trimesh.creation.box(extents=(1.0, 0.5, 0.25)).export(path)
    return path


def _commands(path: Path, out: Path, box: Path) -> list[list[str]]:
    """The commands that read the file, each writing under `out`."""
    name = path.name
    small = ["--resolution", "8", "--points", "128", "--surface-points", "32", "--no-progress"]
    if name.startswith((*MESH_PREFIXES, "cloud")):
        return [["prepare", str(path), "-o", str(out / "shapes.h5"), *small],
                ["evaluate", str(box), str(path), "--json"]]
    if name.startswith("h5"):
        return [["finetune", str(path), "--index", "0", "--weights", str(CORPUS / "ckpt_ok_tiny.pt"),
                 "-o", str(out / "state.pt"), "--steps", "1", "--points-per-step", "16", "--no-progress"]]
    if name.startswith("ckpt"):
        return [["finetune", str(CORPUS / "h5_ok_tiny.h5"), "--index", "0", "--weights", str(path),
                 "-o", str(out / "state.pt"), "--steps", "1", "--points-per-step", "16", "--no-progress"]]
    if name.startswith("state"):
        return [["convert", str(path), "-o", str(out / "model"), "--grid", "32", "--mc-resolution", "0"]]
    return [["evaluate", str(box), str(box), "--program", str(path), "--json"]]


def _check_command(argv: list[str], code: int, stdout: str, stderr: str, path: Path, expected: str | None,
                   out: Path) -> None:
    assert "Traceback" not in stderr
    if expected is OK:
        assert code == 0, stderr
        if argv[0] == "evaluate":
            metrics = json.loads(stdout.strip().splitlines()[-1])
            assert 0.0 <= metrics["iou"] <= 1.0
        else:
            assert any(out.iterdir())
        return
    assert code == 1
    errors = [line for line in stderr.splitlines() if line.startswith("secad: error:")]
    assert len(errors) == 1 and stderr.strip().splitlines()[-1] == errors[0], stderr
    # prepare names a failed shape by its file stem, the other commands by its path.
    assert path.stem in errors[0] and _matches(expected, errors[0]), errors[0]
    leftovers = sorted(str(p.relative_to(out)) for p in out.rglob("*")) if out.exists() else []
    assert leftovers == [], f"partial output left behind: {leftovers}"


def _matches(pattern: str, text: str) -> bool:
    import re

    return re.search(pattern, text) is not None


@pytest.mark.parametrize("name", _params("cli"))
def test_command_line_gives_one_error_line_or_a_result(
    name: str, tmp_path: Path, marker: Path, reference_box: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = CORPUS / name
    expected = CASES[name].cli
    for argv in _commands(path, tmp_path / "out", reference_box):
        with time_limit():
            code = main(argv)
        captured = capsys.readouterr()
        _check_command(argv, code, captured.out, captured.err, path, expected, tmp_path / "out")


def _limit_memory() -> None:
    limit = 6 << 30  # enough for torch's import, far too little for an array sized by a hostile header
    resource.setrlimit(resource.RLIMIT_AS, (limit, limit))


@pytest.mark.parametrize("name", [name for name, case in CASES.items() if case.at_risk])
def test_huge_headers_fail_fast_in_a_real_process(name: str, tmp_path: Path, reference_box: Path) -> None:
    """A separate `secad` process under a memory limit and a timeout: a reader that sizes arrays by a
    lying header is killed here rather than taking the machine's memory or hanging the suite."""
    path = CORPUS / name
    argv = _commands(path, tmp_path / "out", reference_box)[0]
    result = subprocess.run([sys.executable, "-m", "secad", *argv], capture_output=True, text=True, timeout=60,
                            preexec_fn=_limit_memory, check=False)
    _check_command(argv, result.returncode, result.stdout, result.stderr, path, CASES[name].cli, tmp_path / "out")


def _run_pickle(data: bytes, marker: Path) -> None:
    """Unpickle with plain pickle, in a child process, as an unsafe loader would."""
    code = "import pickle, sys; pickle.loads(sys.stdin.buffer.read())"
    subprocess.run([sys.executable, "-c", code], input=data, env={**os.environ, "SECAD_PICKLE_MARKER": str(marker)},
                   capture_output=True, timeout=60, check=False)


def test_the_hostile_pickles_do_run_code_when_loaded_unsafely(tmp_path: Path) -> None:
    """The marker checks above mean something only if the payloads work: plain pickle runs them."""
    legacy, zipped = tmp_path / "legacy", tmp_path / "zipped"
    _run_pickle((CORPUS / "ckpt_pickle_exploit_legacy.pt").read_bytes(), legacy)
    with zipfile.ZipFile(CORPUS / "ckpt_pickle_exploit_zip.pt") as archive:
        _run_pickle(archive.read("archive/data.pkl"), zipped)
    assert legacy.exists() and zipped.exists()


def test_a_hostile_pickle_is_refused_by_every_loader(tmp_path: Path, marker: Path) -> None:
    for name in ("ckpt_pickle_exploit_zip.pt", "ckpt_pickle_exploit_legacy.pt"):
        for load in (read_checkpoint, load_finetuned):
            with pytest.raises(InputError, match="corrupt or truncated"):
                load(CORPUS / name)
        # Torch's own default is safe too (weights_only=True since 2.6): no other path runs it.
        with pytest.raises(pickle.UnpicklingError):
            torch.load(CORPUS / name)


# ---------------------------------------------------------------------------------------------
# Fuzzing: mutated checkpoint files and mutated programs.

SEED_FILES = {"checkpoint": CORPUS / "ckpt_ok_tiny.pt", "state": CORPUS / "state_ok_tiny.pt"}
HOSTILE_VALUES = [None, True, -1, 0, 10**12, 1e300, float("nan"), float("-inf"), "x", [], {}, [1.0, 2.0],
                  {"a": 1}]
TOKENS = [b"\x00" * 8, b"\xff" * 8, pickle.dumps(os.getcwd), b"PK\x03\x04", b"\x80\x02"]


@st.composite
def mutated_checkpoint(draw: st.DrawFn) -> tuple[str, bytes]:
    kind = draw(st.sampled_from(sorted(SEED_FILES)))
    operation = draw(st.sampled_from([*BYTE_OPERATIONS, "payload"]))
    if operation != "payload":
        return kind, mutate_bytes(draw, SEED_FILES[kind].read_bytes(), operation, TOKENS)
    # Otherwise a well-formed file whose payload has one entry replaced or removed.
    payload = torch.load(SEED_FILES[kind], weights_only=True)
    key = draw(st.sampled_from(sorted(payload)))
    if draw(st.booleans()):
        del payload[key]
    elif isinstance(payload[key], dict) and payload[key] and draw(st.booleans()):
        inner = draw(st.sampled_from(sorted(payload[key])))
        payload[key] = {**payload[key], inner: draw(st.sampled_from(HOSTILE_VALUES))}
    else:
        payload[key] = draw(st.sampled_from([*HOSTILE_VALUES, torch.zeros(2, 2), torch.full((8,), 1e38)]))
    buffer = io.BytesIO()
    torch.save(payload, buffer)
    return kind, buffer.getvalue()


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(mutated_checkpoint())
def test_mutated_checkpoints_load_or_fail_clearly(case: tuple[str, bytes]) -> None:
    kind, data = case
    with tempfile.TemporaryDirectory() as folder, time_limit():
        # `_read` picks the reader by the file name's prefix.
        path = Path(folder) / ("ckpt_fuzz.pt" if kind == "checkpoint" else "state_fuzz.pt")
        path.write_bytes(data)
        try:
            _read(path)
        except InputError as error:
            assert str(path) in str(error)


PROGRAM = json.loads((CORPUS / "program_ok_square.json").read_text(encoding="utf-8"))


def _places(value: Any, prefix: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
    """Every path into a JSON value, to choose a spot to mutate."""
    found = [prefix]
    if isinstance(value, dict):
        for key, inner in value.items():
            found += _places(inner, (*prefix, key))
    elif isinstance(value, list):
        for index, inner in enumerate(value):
            found += _places(inner, (*prefix, index))
    return found


def _replace(value: Any, place: tuple[Any, ...], new: Any) -> Any:
    if not place:
        return new
    copy = dict(value) if isinstance(value, dict) else list(value)
    copy[place[0]] = _replace(value[place[0]], place[1:], new)
    return copy


PLACES = _places(PROGRAM)
def _get(value: Any, place: tuple[Any, ...]) -> Any:
    for key in place:
        value = value[key]
    return value


def _number_places() -> list[tuple[Any, ...]]:
    return [p for p in PLACES if isinstance(_get(PROGRAM, p), (int, float)) and not isinstance(_get(PROGRAM, p), bool)
            and p[-1] not in ("version", "depth", "index")]


@st.composite
def program_with_absurd_numbers(draw: st.DrawFn) -> dict[str, Any]:
    """Finite but absurd numbers anywhere a length or direction goes (the non-finite ones crash
    OpenCascade; the corpus holds those as known failures)."""
    program = PROGRAM
    for _ in range(draw(st.integers(1, 4))):
        place = draw(st.sampled_from(_number_places()))
        number = draw(st.one_of(st.sampled_from([0.0, -0.0, 1e300, -1e300, 1e-300, 1e154, -1e-30]),
                                st.floats(allow_nan=False, allow_infinity=False)))
        program = _replace(program, place, number)
    return program


@st.composite
def program_with_wrong_types(draw: st.DrawFn) -> dict[str, Any]:
    place = draw(st.sampled_from(PLACES))
    return _replace(PROGRAM, place, draw(st.sampled_from(HOSTILE_VALUES)))


def _load_and_build(program: Any) -> None:
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "program.json"
        path.write_text(json.dumps(program, allow_nan=True), encoding="utf-8")
        try:
            valid, failures, _, problems = BUILDER.build(path)
        except InputError as error:
            assert str(path) in str(error)
        else:
            assert valid or failures or problems  # an invalid solid says why (a program without cylinders)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(program_with_absurd_numbers())
def test_programs_with_absurd_numbers_build_or_report_failures(program: dict[str, Any]) -> None:
    _load_and_build(program)
    assert count_primitives(program) == 1


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(program_with_wrong_types())
def test_programs_with_wrong_types_load_or_fail_clearly(program: dict[str, Any]) -> None:
    _load_and_build(program)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(program_with_wrong_types())
def test_primitive_count_of_mutated_programs_is_a_count_or_a_clear_error(program: dict[str, Any]) -> None:
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "program.json"
        path.write_text(json.dumps(program, allow_nan=True), encoding="utf-8")
        try:
            counted = count_primitives(path)
        except SecadError as error:
            assert str(path) in str(error)
        else:  # a program that passes the schema check: its loops, counted
            assert counted == sum(len(cylinder["loops"]) for cylinder in program["cylinders"])
