"""`secad interpolate` on two small hand-set states: the ends reproduce A and B, a flat cylinder
stays out, and the strip has one column per step and one row per cylinder under the solids."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from secad.cad.convert import ConvertConfig, convert_field
from secad.cad.solid import build_solid
from secad.cli import main
from secad.model.config import tiny_config
from secad.model.network import SECADNet
from secad.pipeline.field_mesh import FieldMeshConfig
from secad.pipeline.interpolate import PANEL_PIXELS, interpolate, load_or_finetune
from secad.pipeline.options import RunOptions
from secad.train.config import FinetuneConfig
from secad.train.finetune import FinetunedState, load_finetuned, save_finetuned, shape_field

FAST = ConvertConfig(grid=64, overlap_resolution=32)
FAST_OPTIONS = RunOptions(convert=FAST, field_mesh=FieldMeshConfig(resolution=0))


def state(centers: list[tuple[float, float, float]], half_heights: list[float], name: str) -> FinetunedState:
    """An initialized tiny network whose boxes are set through the box head's bias (the code is zero,
    so the boxes are the bias); the sketches are the geometric initialization's discs."""
    torch.manual_seed(0)
    network = SECADNet(tiny_config(num_cylinders=2))
    box_head = {key: value.clone() for key, value in network.box_head.state_dict().items()}
    bias = box_head["linear.bias"].view(2, 8)
    for index, (center, half_height) in enumerate(zip(centers, half_heights, strict=True)):
        bias[index, 4:7] = torch.tensor(center)
        bias[index, 7] = half_height
    return FinetunedState(
        model_config=network.config,
        latent=torch.zeros(32),
        box_head=box_head,
        sketch_heads={key: value.clone() for key, value in network.sketch_heads.state_dict().items()},
        name=name,
        center=np.zeros(3),
        scale=1.0,
    )


def test_interpolation_ends_reproduce_a_and_b(tmp_path: Path) -> None:
    a = state([(-0.1, 0.0, 0.0), (0.2, 0.0, 0.0)], [0.2, 0.15], "a")
    b = state([(0.1, 0.1, 0.0), (0.2, 0.0, 0.0)], [0.3, 0.0], "b")  # b's cylinder 1 is flat
    save_finetuned(a, tmp_path / "a.pt")
    save_finetuned(b, tmp_path / "b.pt")
    out = tmp_path / "strip"
    summary = interpolate(tmp_path / "a.pt", tmp_path / "b.pt", out, steps=3, options=FAST_OPTIONS)
    assert [step["t"] for step in summary["steps"]] == [0.0, 0.5, 1.0]
    for k, path in ((0, "a.pt"), (2, "b.pt")):
        own = convert_field(shape_field(load_finetuned(tmp_path / path)), FAST)
        step = json.loads((out / f"step_{k}" / "program.json").read_text())
        assert step["cylinders"] == own.program["cylinders"]  # the very same model, number for number
        assert build_solid(step).volume() == pytest.approx(own.built.volume(), rel=1e-9)
    assert summary["steps"][0]["cylinders"] == [0, 1]
    assert summary["steps"][2]["cylinders"] == [0]  # the flat cylinder is left out, not drawn
    assert all((out / f"step_{k}" / "model.step").is_file() for k in range(3))
    import matplotlib.image

    strip = matplotlib.image.imread(out / "strip.png")
    assert strip.shape[:2] == (3 * PANEL_PIXELS, 3 * PANEL_PIXELS)  # rows: solid + 2 sketches; 3 steps
    assert summary["strip"] == {"file": "strip.png", "columns": 3, "rows": 3}


def test_interpolate_command_refuses_one_step(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    a = state([(0.0, 0.0, 0.0), (0.2, 0.0, 0.0)], [0.2, 0.15], "a")
    save_finetuned(a, tmp_path / "a.pt")
    out = tmp_path / "out"
    assert main(["interpolate", str(tmp_path / "a.pt"), str(tmp_path / "a.pt"), "-o", str(out), "--steps", "1"]) == 1
    assert "at least 2" in capsys.readouterr().err
    assert not out.exists()


def test_mesh_inputs_are_fine_tuned_first(tmp_path: Path) -> None:
    import trimesh

    mesh_path = tmp_path / "block.stl"
    trimesh.creation.box(extents=(2.0, 1.0, 0.5)).export(mesh_path)
    fine_tuned = load_or_finetune(mesh_path, RunOptions(finetune=FinetuneConfig(steps=2)))
    assert fine_tuned.name == "block" and fine_tuned.steps == 2
    assert fine_tuned.scale == pytest.approx(2.0)
    save_finetuned(fine_tuned, tmp_path / "block.pt")
    assert torch.equal(load_or_finetune(tmp_path / "block.pt", RunOptions()).latent, fine_tuned.latent)
