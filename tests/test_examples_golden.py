"""Golden tests on the parts in examples/: each one reconstructed with the defaults of `secad
reconstruct` (and `make demo`), less the FreeCAD document, stays a valid solid that scores within a
margin of the figures recorded here, and the Z-bracket turned off the world axes is reconstructed as
well as upright, on its own turned directions.

The recorded figures are those of

    secad reconstruct examples/NAME.ply -o out/NAME
    secad evaluate out/129414_61c80644_0000_scan examples/129414_61c80644_0000.ply --json

(report.json's "metrics" and program.json's cylinders; the second command scores the scan's model against
the mesh it was scanned from, which report.json does not hold). The picture's are those of

    secad reconstruct examples/134027_a6a95d00_0004_picture.png -o out/picture
    secad evaluate out/picture examples/134027_a6a95d00_0004.ply --json

(a picture has no 3D input to score against: its model, in normalized units, against the mesh it was
rendered from, as `secad bench image` scores it).
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import trimesh

from secad.cad.convert_config import ConvertConfig
from secad.eval.metrics import evaluate
from secad.pipeline.options import RunOptions
from secad.pipeline.reconstruct import reconstruct

pytestmark = pytest.mark.slow

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


@dataclass(frozen=True)
class Golden:
    """An example's recorded figures: CD (x1000) and IoU of the model against its input, the number of
    extrusions in program.json, and for a scan the same two metrics against the mesh it was made from."""

    cd: float
    iou: float
    cylinders: int
    truth: str | None = None
    truth_cd: float | None = None
    truth_iou: float | None = None


GOLDEN: dict[str, Golden] = {
    "118269_fa4b08d7_0000": Golden(cd=0.14057, iou=1.0, cylinders=2),
    "129414_61c80644_0000": Golden(cd=0.06834, iou=1.0, cylinders=2),
    "134027_a6a95d00_0004": Golden(cd=0.18265, iou=1.0, cylinders=1),
    # The scan's underside is missing, on three levels, each closed by a plane (report.json's
    # preparation.unseen_side). Its CD is to the cleaned points and its IoU against the scan's own
    # inside test; against the mesh it was scanned from it scores as a mesh input nearly does.
    "129414_61c80644_0000_scan": Golden(
        cd=0.31710, iou=0.96499, cylinders=5, truth="129414_61c80644_0000", truth_cd=0.06618, truth_iou=0.98563
    ),
}

# The reconstruction is seeded and every budget in it is a count, so its metrics and program.json were
# identical run to run, at one thread and two, and with the network in bf16 or fp32, fast path or the
# authors' computation; the margins only absorb floating-point differences between machines and
# libraries, and a missing or misplaced extrusion exceeds them.
CD_FACTOR = 1.10
CD_SLACK = 0.01
IOU_DROP = 0.005
MORE_CYLINDERS = 1
# The default options but the FreeCAD document, which tests/test_cad_freecad.py checks on these
# examples' converted programs: the metrics and program.json do not depend on it.
OPTIONS = RunOptions(convert=ConvertConfig(freecad=False))

# The picture, read by the shipped image encoder (secad-f360-image.pt): no refinement makes its model exact,
# so the figures are the network's own; the margins are the same.
PICTURE = "134027_a6a95d00_0004_picture"
PICTURE_GOLDEN = Golden(cd=2.05518, iou=0.65559, cylinders=3, truth="134027_a6a95d00_0004")

# The Z-bracket turned 23 degrees about x, then 37 degrees about y: off every world axis.
TURNED = "129414_61c80644_0000"
TURN_DEGREES = ((23.0, (1.0, 0.0, 0.0)), (37.0, (0.0, 1.0, 0.0)))
AXIS_TOLERANCE = 1e-3  # radians between a cylinder's frame axis and the nearest turned world axis


@pytest.fixture(scope="module")
def reconstructed(tmp_path_factory: pytest.TempPathFactory) -> Callable[[str], Path]:
    """The output folder of an example reconstructed with OPTIONS (the shipped weights), made once per
    module."""
    folders: dict[str, Path] = {}

    def folder(name: str) -> Path:
        if name not in folders:
            out = tmp_path_factory.mktemp(name) / "out"
            reconstruct(EXAMPLES / f"{name}.ply", out, OPTIONS)
            folders[name] = out
        return folders[name]

    return folder


def _assert_within(metrics: dict[str, Any], cd: float, iou: float, what: str) -> None:
    assert metrics["cd"] <= cd * CD_FACTOR + CD_SLACK, f"{what}: CD {metrics['cd']:.5f}, recorded {cd:.5f}"
    assert metrics["iou"] >= iou - IOU_DROP, f"{what}: IoU {metrics['iou']:.5f}, recorded {iou:.5f}"


def _cylinders(folder: Path) -> list[dict[str, Any]]:
    return json.loads((folder / "program.json").read_text())["cylinders"]


@pytest.mark.parametrize("name", sorted(GOLDEN))
def test_an_example_is_reconstructed_as_well_as_recorded(name: str, reconstructed: Callable[[str], Path]) -> None:
    """A valid solid, CD and IoU against the input (and a scan's against its true mesh) within the
    margins of the recorded figures, and at most one extrusion more than recorded."""
    golden = GOLDEN[name]
    folder = reconstructed(name)
    report = json.loads((folder / "report.json").read_text())
    assert report["valid"] is True and report["metrics"]["valid"] is True
    assert (folder / "model.step").is_file()
    _assert_within(report["metrics"], golden.cd, golden.iou, f"{name} against its input")
    assert len(_cylinders(folder)) <= golden.cylinders + MORE_CYLINDERS
    if golden.truth is not None:
        assert golden.truth_cd is not None and golden.truth_iou is not None
        truth = evaluate(folder, EXAMPLES / f"{golden.truth}.ply")
        assert truth["valid"] is True
        _assert_within(truth, golden.truth_cd, golden.truth_iou, f"{name} against {golden.truth}")


def test_a_second_reconstruction_writes_the_same_program(tmp_path: Path, reconstructed: Callable[[str], Path]) -> None:
    """The smallest example reconstructed again: program.json byte for byte, and the same metrics."""
    name = "134027_a6a95d00_0004"
    first = reconstructed(name)
    again = reconstruct(EXAMPLES / f"{name}.ply", tmp_path / "again", OPTIONS)
    assert (tmp_path / "again" / "program.json").read_bytes() == (first / "program.json").read_bytes()
    assert again["metrics"] == json.loads((first / "report.json").read_text())["metrics"]


def _turn() -> np.ndarray:
    """The 4x4 transform of TURN_DEGREES, applied in order."""
    transform = np.eye(4)
    for degrees, axis in TURN_DEGREES:
        transform = trimesh.transformations.rotation_matrix(np.radians(degrees), axis) @ transform
    return transform


def test_a_part_turned_off_the_world_axes_is_reconstructed_on_its_own_directions(tmp_path: Path) -> None:
    """The turned Z-bracket: a valid solid that scores within the margins of the upright part's recorded
    figures, with no more extrusions, each on a frame whose axes are the turned world axes."""
    transform = _turn()
    mesh = trimesh.load(EXAMPLES / f"{TURNED}.ply", process=False)
    mesh.apply_transform(transform)
    path = tmp_path / f"{TURNED}_turned.ply"
    mesh.export(path)
    report = reconstruct(path, tmp_path / "out", OPTIONS)
    assert report["valid"] is True and report["metrics"]["valid"] is True
    golden = GOLDEN[TURNED]
    _assert_within(report["metrics"], golden.cd, golden.iou, "the turned part against its input")
    cylinders = _cylinders(tmp_path / "out")
    assert 0 < len(cylinders) <= golden.cylinders + MORE_CYLINDERS
    turned_axes = transform[:3, :3]  # columns: the world axes, turned
    for cylinder in cylinders:
        # rows of a cylinder's rotation: its sketch plane's x axis, y axis and normal (the extrusion axis)
        for row in np.asarray(cylinder["rotation"], dtype=np.float64):
            alignment = np.abs(turned_axes.T @ row).max() / np.linalg.norm(row)
            angle = float(np.arccos(min(1.0, alignment)))
            assert angle < AXIS_TOLERANCE, f"cylinder {cylinder['index']}: {row} is {angle:.2e} rad off"


def test_the_example_picture_is_reconstructed_as_well_as_recorded_and_the_same_again(tmp_path: Path) -> None:
    """The picture through the shipped image encoder: a valid solid from the picture's own code, scored
    against the mesh it was rendered from within the margins, and program.json byte for byte again."""
    picture = EXAMPLES / f"{PICTURE}.png"
    report = reconstruct(picture, tmp_path / "out", OPTIONS)
    assert report["valid"] is True and report["input_kind"] == "image"
    assert report["image_encoder"]["code"] == {"source": "picture"}
    assert len(_cylinders(tmp_path / "out")) <= PICTURE_GOLDEN.cylinders + MORE_CYLINDERS
    assert PICTURE_GOLDEN.truth is not None
    truth = evaluate(tmp_path / "out", EXAMPLES / f"{PICTURE_GOLDEN.truth}.ply")
    assert truth["valid"] is True
    _assert_within(truth, PICTURE_GOLDEN.cd, PICTURE_GOLDEN.iou, f"{PICTURE} against {PICTURE_GOLDEN.truth}")
    reconstruct(picture, tmp_path / "again", OPTIONS)
    assert (tmp_path / "again" / "program.json").read_bytes() == (tmp_path / "out" / "program.json").read_bytes()
