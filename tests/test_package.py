"""The package as a user installs it: a wheel, outside the checkout, carries its weights and its viewer."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest
import trimesh

REPOSITORY = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_a_wheel_installed_elsewhere_reconstructs_with_the_shipped_weights(tmp_path: Path) -> None:
    """The wheel is built from a copy of the sources (so the checkout is left as it was), installed into a
    folder of its own, and run from another working directory: it finds its weights as package data,
    so the pre-trained proposal is refined and no fine-tune is needed, and the example picture is read by
    the shipped image encoder."""
    sources = tmp_path / "sources"
    sources.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(REPOSITORY / name, sources / name)
    shutil.copytree(REPOSITORY / "src", sources / "src", ignore=shutil.ignore_patterns("__pycache__", "*.egg-info"))
    wheels = tmp_path / "wheels"
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", str(wheels),
         str(sources)],
        check=True, capture_output=True, text=True,
    )
    (wheel,) = wheels.glob("secad-*.whl")
    with zipfile.ZipFile(wheel) as archive:
        names = set(archive.namelist())
    assert {"secad/weights/secad-f360.pt", "secad/weights/README.md", "secad/weights/LICENSE.md",
            "secad/weights/secad-f360-image.pt", "secad/weights/secad-f360-image.md"} <= names
    assert "secad/model/sketch_kernels.cpp" in names and any(n.startswith("secad/eval/static/") for n in names)

    site = tmp_path / "site"
    subprocess.run(
        [sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target", str(site), str(wheel)],
        check=True, capture_output=True, text=True,
    )
    work = tmp_path / "work"
    work.mkdir()
    trimesh.creation.box(extents=(30.0, 20.0, 8.0)).export(work / "block.stl")
    overrides = ("SECAD_WEIGHTS", "SECAD_IMAGE_WEIGHTS")
    environment = {key: value for key, value in os.environ.items() if key not in overrides}
    environment["PYTHONPATH"] = str(site)
    where = subprocess.run(
        [sys.executable, "-c", "import secad; print(secad.__file__)"],
        cwd=work, env=environment, check=True, capture_output=True, text=True,
    )
    assert Path(where.stdout.strip()).is_relative_to(site)
    run = subprocess.run(
        [sys.executable, "-m", "secad", "reconstruct", "block.stl", "-o", "out", "--no-freecad"],
        cwd=work, env=environment, capture_output=True, text=True,
    )
    assert run.returncode == 0, run.stderr
    assert "missing from this installation" not in run.stderr
    report = json.loads((work / "out" / "report.json").read_text())
    assert Path(report["finetune"]["weights"]).is_relative_to(site)
    assert report["finetune"]["fine_tuned"] is False and report["valid"]
    assert report["metrics"]["iou"] > 0.99

    (picture,) = (REPOSITORY / "examples").glob("*_picture.png")
    shutil.copy(picture, work / "part.png")
    run = subprocess.run(
        [sys.executable, "-m", "secad", "reconstruct", "part.png", "-o", "picture", "--no-freecad"],
        cwd=work, env=environment, capture_output=True, text=True,
    )
    assert run.returncode == 0, run.stderr
    report = json.loads((work / "picture" / "report.json").read_text())
    assert Path(report["image_encoder"]["weights"]).is_relative_to(site)
    assert report["input_kind"] == "image" and report["valid"]
