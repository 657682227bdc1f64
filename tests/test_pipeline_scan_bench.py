"""`secad bench scan` on one small mesh: its scan and itself reconstructed, scored against the mesh."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest
import trimesh

from secad.cli import main


@pytest.mark.slow
def test_scan_benchmark_scores_every_input_against_the_mesh_and_resumes(tmp_path: Path) -> None:
    data = tmp_path / "data"
    data.mkdir()
    trimesh.creation.box((30.0, 20.0, 6.0)).export(data / "plate.ply")
    out = tmp_path / "bench"
    command = ["bench", "scan", str(data), "-o", str(out), "--variants", "noise_0.25_no_normals", "--points", "3000",
               "--steps", "20", "--mc-resolution", "0", "--no-freecad"]
    assert main(command) == 0
    scan = out / "scans" / "plate__noise_0.25_no_normals.ply"
    assert scan.is_file() and len(trimesh.load(scan).vertices) == 3000
    with open(out / "results.csv", newline="", encoding="utf-8") as handle:
        rows = {row["variant"]: row for row in csv.DictReader(handle)}
    assert sorted(rows) == ["mesh", "noise_0.25_no_normals"]
    for row in rows.values():
        # both scored against the plate itself: valid and near it
        assert row["error"] == "" and row["valid"] == "True"
        assert float(row["iou"]) > 0.6 and float(row["cd"]) < 5.0
    summary = (out / "summary.md").read_text(encoding="utf-8")
    assert "| mesh |" in summary and "| noise_0.25_no_normals |" in summary and "IoU − mesh" in summary
    stamp = (out / "shapes" / "plate__mesh" / "report.json").stat().st_mtime_ns
    assert main(command) == 0  # resumed: nothing reconstructed again
    assert (out / "shapes" / "plate__mesh" / "report.json").stat().st_mtime_ns == stamp
    assert main([*command[:-3], "--variants", "no_such_variant"]) == 1
