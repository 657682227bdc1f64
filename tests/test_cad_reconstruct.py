"""`secad reconstruct` and `secad convert` end to end on a small mesh (slow: real fine-tuning)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

finetune = pytest.importorskip(
    "secad.train.finetune", reason="the fine-tune stage (secad.train.finetune) is not built yet"
)


@pytest.fixture(scope="module")
def box_mesh(tmp_path_factory: pytest.TempPathFactory) -> Path:
    import trimesh

    path = tmp_path_factory.mktemp("mesh") / "plate.ply"
    trimesh.creation.box((30.0, 20.0, 6.0)).export(path)
    return path


@pytest.mark.slow
def test_reconstruct_end_to_end(tmp_path: Path, box_mesh: Path) -> None:
    from secad.cli import main

    out = tmp_path / "out"
    code = main(
        ["reconstruct", str(box_mesh), "-o", str(out), "--steps", "30", "--mc-resolution", "32", "--grid", "96"]
    )
    report = json.loads((out / "report.json").read_text())
    assert code == (0 if report["valid"] else 1)
    assert report["name"] == "plate"
    assert set(report["timings"]) >= {"prepare", "finetune", "convert", "evaluate", "total"}
    program = json.loads((out / "program.json").read_text())
    assert report["num_primitives"] == sum(len(c["loops"]) for c in program["cylinders"])
    assert isinstance(report["failures"], list)
    if report["valid"]:
        assert (out / "model.step").is_file() and (out / "program.py").is_file()
        assert report["metrics"] is not None and report["metrics"]["num_primitives"] == report["num_primitives"]


@pytest.mark.slow
def test_convert_command_on_a_saved_state(tmp_path: Path, box_mesh: Path) -> None:
    from secad.data.prepare import prepare_shape
    from secad.train.config import FinetuneConfig

    state = finetune.finetune_shape(prepare_shape(box_mesh), None, FinetuneConfig(steps=5), progress=False)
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
    from secad.cad.reconstruct import reconstruct
    from secad.model.config import tiny_config
    from secad.model.network import SECADNet
    from secad.train.checkpoints import save_checkpoint
    from secad.train.weights import WEIGHTS_ENV, export_weights

    network = SECADNet(tiny_config())
    checkpoint = {"model_config": network.config.to_dict(), "model": network.state_dict(), "step": 3}
    save_checkpoint(tmp_path / "last.pt", checkpoint)
    export_weights(tmp_path / "last.pt", tmp_path / "tiny.pt")
    monkeypatch.setenv(WEIGHTS_ENV, str(tmp_path / "tiny.pt"))
    options = dict(steps=3, mc_resolution=24, grid=64)
    with_default = reconstruct(box_mesh, tmp_path / "default", **options)
    assert with_default["finetune"]["weights"] == str(tmp_path / "tiny.pt")
    without = reconstruct(box_mesh, tmp_path / "init", weights="none", **options)
    assert without["finetune"]["weights"] is None
