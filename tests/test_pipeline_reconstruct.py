"""`secad reconstruct` and `secad convert` end to end on a small mesh (slow: real fine-tuning)."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import pytest

from secad.cad.convert import ConvertConfig, convert_field
from secad.cad.refine.config import RefineConfig
from secad.pipeline.field_mesh import FieldMeshConfig
from secad.pipeline.options import RunOptions
from secad.pipeline.reconstruct import reconstruct, settled_without_finetune
from secad.train import finetune
from secad.train.config import FinetuneConfig


@pytest.fixture(scope="module")
def box_mesh(tmp_path_factory: pytest.TempPathFactory) -> Path:
    import trimesh

    path = tmp_path_factory.mktemp("mesh") / "plate.ply"
    trimesh.creation.box((30.0, 20.0, 6.0)).export(path)
    return path


@pytest.mark.slow
def test_reconstruct_with_the_shipped_weights_gives_the_plate(tmp_path: Path, box_mesh: Path) -> None:
    """A plate, from the shipped weights with a short fine-tune: a valid solid close to the input."""
    from secad.cli import main

    out = tmp_path / "out"
    code = main(["reconstruct", str(box_mesh), "-o", str(out), "--steps", "8", "--mc-resolution", "32"])
    report = json.loads((out / "report.json").read_text())
    assert code == 0 and report["valid"] is True
    assert report["name"] == "plate"
    assert set(report["timings"]) == {"prepare", "finetune", "convert", "refine", "freecad", "evaluate", "total"}
    assert report["timings"]["freecad"] == pytest.approx(report["convert_stages"].get("freecad", 0.0), abs=1e-3)
    metrics = report["metrics"]
    assert metrics["valid"] is True and metrics["iou"] > 0.8 and metrics["cd"] < 2.0
    program = json.loads((out / "program.json").read_text())
    assert report["num_primitives"] == metrics["num_primitives"] == sum(len(c["loops"]) for c in program["cylinders"])
    for name in ("model.step", "program.py", "state.pt", "mc.obj", "report.html"):
        assert (out / name).is_file(), name
    # the folder keeps its fine-tuned state: converting it again gives the same program
    again = tmp_path / "again"
    assert main(["convert", str(out), "-o", str(again), "--mc-resolution", "0"]) == 0
    assert json.loads((again / "program.json").read_text()) == program


@pytest.fixture(scope="module")
def l_plate_mesh(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """An L plate 60 x 50 x 4 drawn in build123d (one sketch of six lines, one extrusion), meshed."""
    import numpy as np
    import trimesh
    from build123d import BuildLine, BuildPart, BuildSketch, Polyline, extrude, make_face

    with BuildPart() as part:
        with BuildSketch():
            with BuildLine():
                Polyline((0, 0), (60, 0), (60, 20), (25, 20), (25, 50), (0, 50), (0, 0))
            make_face()
        extrude(amount=4)
    vertices, triangles = part.part.tessellate(0.06, 0.5)
    path = tmp_path_factory.mktemp("l_plate") / "l_plate.stl"
    trimesh.Trimesh(np.array([[v.X, v.Y, v.Z] for v in vertices]), np.asarray(triangles)).export(path)
    return path


@pytest.mark.slow
def test_reconstruct_refines_the_network_into_the_part_the_designer_drew(tmp_path: Path, l_plate_mesh: Path) -> None:
    """From a short fine-tune, the refined model is the L plate itself: one extrusion of six exactly
    horizontal and vertical lines, on an axis-aligned frame, with the network's own conversion
    (`--refine none`) scored beside it."""
    options = RunOptions(finetune=FinetuneConfig(steps=10), convert=ConvertConfig(freecad=False))
    report = reconstruct(l_plate_mesh, tmp_path / "refined", options, compare_network=True)
    assert report["valid"] and report["refinement"]["applied"] is True
    metrics = report["metrics"]
    assert metrics["iou"] > 0.99 and metrics["cd"] < 0.3  # the protocol's floor for this plate is ~0.15
    program = json.loads((tmp_path / "refined" / "program.json").read_text())
    (cylinder,) = program["cylinders"]
    assert all(value in (-1.0, 0.0, 1.0) for row in cylinder["rotation"] for value in row)
    (loop,) = cylinder["loops"]
    assert len(loop["curves"]) == 6 and all(curve["type"] == "line" for curve in loop["curves"])
    for curve in loop["curves"]:
        dx, dy = (curve["end"][k] - curve["start"][k] for k in (0, 1))
        assert dx == 0.0 or dy == 0.0  # exactly horizontal or vertical
    assert {"horizontal", "vertical"} <= {relation["type"] for relation in cylinder["relations"]}
    assert (report["network_metrics"] or {"iou": 0.0})["iou"] < metrics["iou"]  # None: no valid solid
    assert report["finetune"]["fine_tuned"] is True
    assert report["finetune"]["because"] == "10 fine-tune steps were asked for"

    # by default the refined proposal of the pre-trained network settles this plate: no fine-tune, the
    # same model
    needed = reconstruct(l_plate_mesh, tmp_path / "needed", RunOptions(convert=options.convert))
    assert needed["finetune"]["fine_tuned"] is False and needed["finetune"]["steps"] == 0
    assert "keeps no network cylinder" in needed["finetune"]["because"]
    assert json.loads((tmp_path / "needed" / "program.json").read_text()) == program
    # the folder keeps the state its model came from: converting it again (refined against its input)
    # gives the same model
    from secad.cli import main

    assert main(["convert", str(tmp_path / "needed"), "-o", str(tmp_path / "again"), "--no-freecad"]) == 0
    assert json.loads((tmp_path / "again" / "program.json").read_text()) == program

    # --refine none writes the network's conversion: the same program as converting the state unrefined
    unrefined_options = dataclasses.replace(options, refine=RefineConfig(mode="none"))
    unrefined = reconstruct(l_plate_mesh, tmp_path / "unrefined", unrefined_options)
    assert unrefined["refinement"] == {"mode": "none"}
    state = finetune.load_finetuned(tmp_path / "unrefined" / "state.pt")
    own = convert_field(finetune.shape_field(state), options.convert)
    assert json.loads((tmp_path / "unrefined" / "program.json").read_text()) == own.program


def _refinement(
    applied: bool = True,
    kept: tuple[bool, ...] = (False,),
    fit: float = 0.99,
    scan_fit: float = 0.99,
    profile: str = "network",
) -> dict:
    cylinders = [{"index": i, "kept": k, "profile_source": profile} for i, k in enumerate(kept)]
    report: dict = {"applied": applied, "cylinders": cylinders}
    report["fit_after"] = {"iou": scan_fit, "uniform_iou": fit}
    if not applied:
        report["kept_network_because"] = "the network's program fits better"
    return report


@pytest.mark.parametrize(
    ("refinement", "scan", "settled", "because"),
    [
        (_refinement(), False, True, "no network cylinder and fits uniform samples with IoU 0.9900 >= 0.85"),
        (_refinement(fit=0.85), False, True, "IoU 0.8500 >= 0.85"),
        (_refinement(fit=0.8499), False, False, "fits uniform samples with IoU 0.8499 < 0.85"),
        # a mesh's near-surface samples do not decide; a scan's occupancy samples do
        (_refinement(scan_fit=0.5), False, True, "IoU 0.9900 >= 0.85"),
        (_refinement(scan_fit=0.4999), True, False, "fits the scan's occupancy samples with IoU 0.4999 < 0.5"),
        (_refinement(scan_fit=0.5, fit=0.3), True, True, "the scan's occupancy samples with IoU 0.5000 >= 0.5"),
        (_refinement(kept=(False, True)), False, False, "keeps the network's own sketch of cylinder 1"),
        (_refinement(kept=(True, True)), False, False, "own sketches of cylinders 0, 1"),
        # a kept cylinder profiled by the input's section is judged by the fit alone
        (_refinement(kept=(False, True), profile="section"), False, True, "keeps network cylinder 1 only with"),
        (_refinement(kept=(True,), profile="section", fit=0.8), False, False, "IoU 0.8000 < 0.85"),
        (_refinement(applied=False), False, False, "not applied: the network's program fits better"),
    ],
)
def test_the_refined_proposal_settles_the_model_only_without_network_cylinders_and_above_the_fit(
    refinement: dict, scan: bool, settled: bool, because: str
) -> None:
    decision = settled_without_finetune(refinement, FinetuneConfig(), scan=scan)
    assert decision[0] is settled and because in decision[1]


@pytest.mark.slow
def test_convert_command_on_a_saved_state(tmp_path: Path, box_mesh: Path) -> None:
    from secad.data.prepare import prepare_shape

    state = finetune.finetune_shape(prepare_shape(box_mesh), None, FinetuneConfig(steps=2), progress=False)
    state_path = tmp_path / "state.pt"
    finetune.save_finetuned(state, state_path)
    out = tmp_path / "converted"
    run = subprocess.run(
        [
            sys.executable,
            "-m",
            "secad",
            "convert",
            str(state_path),
            "-o",
            str(out),
            "--grid",
            "64",
            "--mc-resolution",
            "0",
            "--curves",
            "bspline",
            "--normalized",
            "--no-freecad",
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    report = json.loads((out / "report.json").read_text())
    assert run.returncode == (0 if report["valid"] else 1), run.stderr
    assert report["units"] == "normalized" and report["curves"] == "bspline"

    missing = subprocess.run(
        [sys.executable, "-m", "secad", "convert", str(tmp_path / "nope.pt"), "-o", str(tmp_path / "x")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert missing.returncode == 1 and "nope.pt" in missing.stderr and "Traceback" not in missing.stderr


@pytest.mark.slow
def test_reconstruct_uses_the_default_weights_unless_told_none(
    tmp_path: Path, box_mesh: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from secad.model.config import tiny_config
    from secad.model.network import SECADNet
    from secad.train.checkpoints import save_checkpoint
    from secad.train.weights import WEIGHTS_ENV, export_weights

    network = SECADNet(tiny_config())
    checkpoint = {"model_config": network.config.to_dict(), "model": network.state_dict(), "step": 3}
    save_checkpoint(tmp_path / "last.pt", checkpoint)
    export_weights(tmp_path / "last.pt", tmp_path / "tiny.pt")
    monkeypatch.setenv(WEIGHTS_ENV, str(tmp_path / "tiny.pt"))
    options = RunOptions(
        finetune=FinetuneConfig(steps=3),
        field_mesh=FieldMeshConfig(resolution=24),
        convert=ConvertConfig(freecad=False),
    )
    with_default = reconstruct(box_mesh, tmp_path / "default", options)
    assert with_default["finetune"]["weights"] == str(tmp_path / "tiny.pt")
    without = reconstruct(box_mesh, tmp_path / "init", dataclasses.replace(options, weights="none"))
    assert without["finetune"]["weights"] is None


@pytest.mark.slow
def test_normalized_output_is_evaluated_in_the_normalized_frame(tmp_path: Path, box_mesh: Path) -> None:
    """The same fit written in normalized units scores as in the input's units."""
    options = RunOptions(
        finetune=FinetuneConfig(steps=2), field_mesh=FieldMeshConfig(resolution=0), convert=ConvertConfig(freecad=False)
    )
    in_units = reconstruct(box_mesh, tmp_path / "units", options)
    normalized = reconstruct(
        box_mesh,
        tmp_path / "normalized",
        dataclasses.replace(options, convert=dataclasses.replace(options.convert, normalized=True)),
    )
    assert normalized["units"] == "normalized" and in_units["units"] == "input"
    for key in ("cd", "iou"):
        assert normalized["metrics"][key] == pytest.approx(in_units["metrics"][key], rel=0.05, abs=1e-3)


@pytest.mark.slow
def test_the_model_is_the_same_beside_a_busy_process(tmp_path: Path, l_plate_mesh: Path) -> None:
    """Every budget of the reconstruction is a count, so a loaded machine gives the same program."""
    options = RunOptions(finetune=FinetuneConfig(steps=2), convert=ConvertConfig(freecad=False))
    reconstruct(l_plate_mesh, tmp_path / "quiet", options)
    hog = subprocess.Popen(
        [sys.executable, "-c", "import time\nend = time.monotonic() + 600\nwhile time.monotonic() < end: pass"]
    )
    try:
        reconstruct(l_plate_mesh, tmp_path / "busy", options)
    finally:
        hog.kill()
        hog.wait()
    quiet = (tmp_path / "quiet" / "program.json").read_bytes()
    assert (tmp_path / "busy" / "program.json").read_bytes() == quiet
