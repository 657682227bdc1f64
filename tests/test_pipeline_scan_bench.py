"""`secad bench scan` on one small mesh: its scan and itself reconstructed, scored against the mesh."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest
import trimesh

from secad.cli import main
from secad.pipeline.scan_bench import variant_means, write_scan_results


@pytest.mark.slow
def test_scan_benchmark_scores_every_input_against_the_mesh_and_resumes(tmp_path: Path) -> None:
    data = tmp_path / "data"
    data.mkdir()
    trimesh.creation.box((30.0, 20.0, 6.0)).export(data / "plate.ply")
    out = tmp_path / "bench"
    # the defaults' fine-tune where needed: none, the plate's refinement is exact (a fine-tune is the
    # pipeline's, tested there)
    command = ["bench", "scan", str(data), "-o", str(out), "--variants", "noise_0.25_no_normals", "--points", "3000",
               "--mc-resolution", "0", "--no-freecad"]
    assert main(command) == 0
    scan = out / "scans" / "plate__noise_0.25_no_normals.ply"
    assert scan.is_file() and len(trimesh.load(scan).vertices) == 3000
    with open(out / "results.csv", newline="", encoding="utf-8") as handle:
        rows = {row["variant"]: row for row in csv.DictReader(handle)}
    assert sorted(rows) == ["mesh", "noise_0.25_no_normals"]
    for row in rows.values():
        # both scored against the plate itself: valid and near it
        assert row["error"] == "" and row["valid"] == "True" and row["closed"] == "True"
        assert float(row["iou"]) > 0.6 and float(row["cd"]) < 5.0
    summary = (out / "summary.md").read_text(encoding="utf-8")
    assert "| mesh |" in summary and "| noise_0.25_no_normals |" in summary and "IoU − mesh" in summary
    stamp = (out / "shapes" / "plate__mesh" / "report.json").stat().st_mtime_ns
    assert main(command) == 0  # resumed: nothing reconstructed again
    assert (out / "shapes" / "plate__mesh" / "report.json").stat().st_mtime_ns == stamp
    assert main([*command[:-3], "--variants", "no_such_variant"]) == 1


def test_the_worst_shape_is_reported_beside_the_mean(tmp_path: Path) -> None:
    """Four shapes whose scans lose 0.01 IoU and one that loses its walls (0.6): the mean (-0.128) is
    not the story, the worst shape is, and the per-shape bar names it."""
    losses = {"a": 0.01, "b": 0.01, "c": 0.01, "d": 0.01, "thin": 0.6}
    rows = [{"shape": shape, "variant": "mesh", "iou": 0.99, "valid": True, "closed": shape != "d", "error": None}
            for shape in losses]
    rows += [{"shape": shape, "variant": "noise_0.25_no_normals", "iou": 0.99 - loss, "valid": True,
              "closed": shape != "d", "error": None} for shape, loss in losses.items()]
    means = variant_means(rows, ("mesh", "noise_0.25_no_normals"))["noise_0.25_no_normals"]
    assert means["worst_shape"] == "thin"
    assert means["worst_iou_minus_mesh"] == pytest.approx(-0.6)
    assert means["iou_minus_mesh"] == pytest.approx(-0.128)
    write_scan_results(tmp_path, rows, ("mesh", "noise_0.25_no_normals"), command=None)
    summary = (tmp_path / "summary.md").read_text(encoding="utf-8")
    assert "-0.600 (thin)" in summary
    assert "noise_0.25_no_normals, each shape: 4 of 5 within 0.05; beyond it: thin" in summary
    assert "ground truth not a closed solid" not in summary  # d is not closed, but within the bar
    rows[-1]["iou"] = rows[-2]["iou"] = 0.5
    write_scan_results(tmp_path, rows, ("mesh", "noise_0.25_no_normals"), command=None)
    summary = (tmp_path / "summary.md").read_text(encoding="utf-8")
    assert "beyond it: d, thin" in summary
    assert "ground truth not a closed solid (its inside is its generalized winding number): d" in summary


def test_the_scan_with_outliers_has_the_noisy_scans_bar(tmp_path: Path) -> None:
    """The scans are judged by 0.25 % noise, 1 % outliers and no normals (`outliers_1`): its mean and
    each shape are held to 0.05 of the mesh input's, as the noise alone is."""
    rows = [{"shape": shape, "variant": "mesh", "iou": 0.99, "valid": True, "closed": True, "error": None}
            for shape in ("a", "b")]
    rows += [{"shape": "a", "variant": "outliers_1", "iou": 0.97, "valid": True, "closed": True, "error": None},
             {"shape": "b", "variant": "outliers_1", "iou": 0.93, "valid": True, "closed": True, "error": None}]
    write_scan_results(tmp_path, rows, ("mesh", "outliers_1"), command=None)
    summary = (tmp_path / "summary.md").read_text(encoding="utf-8")
    assert "- outliers_1: IoU − mesh -0.040, valid 1.00: met" in summary
    assert "- outliers_1, each shape: 1 of 2 within 0.05; beyond it: b" in summary
