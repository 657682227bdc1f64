"""`secad bench quality`: resuming, aggregation, plots and the summary beside the paper.

The shapes are "reconstructed" by a real, if crude, method (the convex hull of the input), evaluated
with the real metrics, so that everything downstream of reconstruct runs as it does in a benchmark.
"""

from __future__ import annotations

import csv
import json
import statistics
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import pytest
import trimesh
from PIL import Image

from secad.errors import InputError
from secad.eval.metrics import evaluate
from secad.pipeline.options import RunOptions
from secad.pipeline.quality import (
    CSV_COLUMNS,
    QualityConfig,
    ShapeJob,
    collect_jobs,
    run_quality_benchmark,
    shape_dir,
)


def convex_hull_reconstruction(job: ShapeJob, out_dir: Path, config: QualityConfig) -> dict[str, Any]:
    """A baseline method: the convex hull of the input as one primitive."""
    folder = shape_dir(out_dir, job.name)
    folder.mkdir(parents=True, exist_ok=True)
    mesh = trimesh.load(job.input_path, force="mesh")
    hull = mesh.convex_hull
    trimesh.Scene(geometry={"cylinder_0": hull}).export(folder / "model.glb")
    program = {
        "format": "secad-program",
        "version": 1,
        "units": "input",
        "normalization": {"center": [0.0, 0.0, 0.0], "scale": 1.0},
        "cylinders": [
            {
                "index": 0,
                "origin": [0.0, 0.0, 0.0],
                "rotation": [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
                "half_height": 0.5,
                "loops": [{"depth": 0, "operation": "add", "parent": None, "curves": [
                    {"type": "circle", "center": [0.0, 0.0], "radius": 0.5}
                ]}],
            }
        ],
    }
    report = {
        "name": job.name,
        "num_primitives": 1,
        "valid": True,
        "timings": {"prepare": 0.5, "finetune": 2.0, "convert": 0.25, "evaluate": 0.25, "total": 3.0},
        "metrics": evaluate(hull, mesh, program),
    }
    (folder / "report.json").write_text(json.dumps(report))
    return report


def _shapes(folder: Path) -> list[Path]:
    folder.mkdir()
    box = trimesh.creation.box([1.0, 0.5, 0.25])
    l_shape = trimesh.util.concatenate(
        [trimesh.creation.box([1.0, 0.2, 0.2]), trimesh.creation.box([0.2, 1.0, 0.2]).apply_translation([0.4, 0.4, 0])]
    )
    cylinder = trimesh.creation.cylinder(radius=0.3, height=0.4, sections=32)
    paths = []
    for name, mesh in (("a_box", box), ("b_l_shape", l_shape), ("c_cylinder", cylinder)):
        path = folder / f"{name}.ply"
        mesh.export(path)
        paths.append(path)
    return paths


def _read_csv(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as handle:
        return list(csv.DictReader(handle))


def test_benchmark_resumes_and_writes_its_aggregates(tmp_path: Path) -> None:
    data = tmp_path / "data"
    _shapes(data)
    (data / "d_broken.stl").write_bytes(b"not a mesh at all")
    out = tmp_path / "bench"
    # A shape finished by an earlier run: read back, not redone (it has no model.glb to prove it).
    done = shape_dir(out, "a_box")
    done.mkdir(parents=True)
    earlier = {
        "name": "a_box",
        "num_primitives": 2,
        "valid": False,
        "timings": {"prepare": 1.0, "finetune": 10.0, "convert": 1.0, "evaluate": 1.0, "total": 13.0},
        "metrics": {"cd": 4.0, "ecd": 6.0, "nc": 0.5, "num_primitives": 2, "iou": 0.25, "valid": False},
        "finetune": {"fine_tuned": False, "because": "the refined proposal keeps no network cylinder"},
    }
    (done / "report.json").write_text(json.dumps(earlier))

    rows = run_quality_benchmark([data], out, QualityConfig(n=50), shape_runner=convex_hull_reconstruction)
    assert [row["name"] for row in rows] == ["a_box", "b_l_shape", "c_cylinder", "d_broken"]
    assert not (done / "model.glb").exists()
    assert (shape_dir(out, "b_l_shape") / "model.glb").is_file()
    assert rows[3]["error"] and rows[3]["cd"] is None

    table = _read_csv(out / "results.csv")
    assert list(table[0].keys()) == list(CSV_COLUMNS)
    assert float(table[0]["cd"]) == 4.0 and table[0]["valid"] == "False" and table[0]["total_s"] == "13.0"
    hull_of_l = json.loads((shape_dir(out, "b_l_shape") / "report.json").read_text())["metrics"]
    assert float(table[1]["cd"]) == hull_of_l["cd"]
    assert float(table[1]["iou"]) == hull_of_l["iou"] and hull_of_l["iou"] < 0.6  # the hull fills the L's corner
    assert table[2]["num_primitives"] == "1" and table[3]["error"]
    assert table[0]["fine_tuned"] == "False" and table[1]["fine_tuned"] == ""  # the stand-in does not say

    summary = (out / "summary.md").read_text()
    mean_cd = statistics.fmean(float(row["cd"]) for row in table[:3])
    median_iou = statistics.median(float(row["iou"]) for row in table[:3])
    assert f"| ours, mean of 3 | {mean_cd:.3f} |" in summary
    assert f"{median_iou:.3f}" in summary.split("ours, median of 3")[1].splitlines()[0]
    assert "| SECAD-Net (paper, Fusion 360) | 2.052 | 3.282 | 0.803 | 5.44 |" in summary
    assert "| ExtrudeNet (paper, Fusion 360) | 2.263 | 3.558 | 0.819 | 15.72 |" in summary
    assert "d_broken" in summary.split("Failed shapes:")[1]
    assert "0.67" in summary  # valid share: 2 of the 3 finished shapes
    assert "Fine-tuned: 0 of 1 shapes" in summary
    totals = [float(row["total_s"]) for row in table[:3]]
    tail = f"median {statistics.median(totals):.1f}, p90 {np.percentile(totals, 90):.1f}, max 13.0 (a_box)."
    assert f"Total seconds per shape: {tail}" in summary

    for plot in ("cd_histogram.png", "time_per_shape.png", "num_primitives.png"):
        with Image.open(out / plot) as image:
            assert image.size[0] > 300 and np.asarray(image.convert("L")).std() > 1.0
    page = (out / "report.html").read_text()
    assert page.count("data:image/png;base64,") == 3
    assert "b_l_shape" in page and "SECAD-Net (paper, Fusion 360)" in page

    # A second run redoes nothing: the failed shape is retried, the rest are read back.
    before = (shape_dir(out, "b_l_shape") / "report.json").stat().st_mtime_ns
    again = run_quality_benchmark([data], out, QualityConfig(n=2), shape_runner=convex_hull_reconstruction)
    assert [row["name"] for row in again] == ["a_box", "b_l_shape"]
    assert (shape_dir(out, "b_l_shape") / "report.json").stat().st_mtime_ns == before
    assert len(_read_csv(out / "results.csv")) == 2


def test_parallel_workers_give_the_same_rows(tmp_path: Path) -> None:
    data = tmp_path / "data"
    _shapes(data)
    serial = run_quality_benchmark(
        [data],
        tmp_path / "serial",
        QualityConfig(n=2, options=RunOptions(shape_timeout=None)),
        shape_runner=convex_hull_reconstruction,
    )
    parallel = run_quality_benchmark(
        [data], tmp_path / "parallel", QualityConfig(n=2, workers=2), shape_runner=convex_hull_reconstruction
    )
    assert serial == parallel


def test_jobs_from_files_folders_and_hdf5(tmp_path: Path) -> None:
    paths = _shapes(tmp_path / "data")
    prepared = tmp_path / "prepared.h5"
    with h5py.File(prepared, "w") as handle:
        handle.create_dataset("names", data=np.array(["x", "y", "a_box"], dtype=h5py.string_dtype()))
    jobs = collect_jobs([paths[2], prepared, tmp_path / "data"], n=None)
    assert [(job.name, job.index) for job in jobs] == [
        ("c_cylinder", None),
        ("x", 0),
        ("y", 1),
        ("a_box", 2),
        ("a_box_1", None),
        ("b_l_shape", None),
        ("c_cylinder_1", None),
    ]
    assert [job.name for job in collect_jobs([tmp_path / "data"], n=2)] == ["a_box", "b_l_shape"]


def test_missing_data_is_a_clear_error(tmp_path: Path) -> None:
    from secad.cli import main

    assert main(["bench", "quality", str(tmp_path / "nothing"), "-o", str(tmp_path / "out")]) == 1
    bad = tmp_path / "bad.h5"
    bad.write_bytes(b"garbage")
    with pytest.raises(InputError, match="bad.h5"):
        collect_jobs([bad], n=None)


@pytest.mark.slow
def test_benchmark_with_the_real_reconstruction(tmp_path: Path) -> None:
    from secad.cli import main

    data = tmp_path / "data"
    data.mkdir()
    trimesh.creation.box([1.0, 0.6, 0.3]).export(data / "plate.ply")
    out = tmp_path / "bench"
    command = ["bench", "quality", str(data), "--n", "1", "--steps", "3", "--mc-resolution", "16", "--no-freecad"]
    command += ["-o", str(out)]
    assert main(command) == 0
    (row,) = _read_csv(out / "results.csv")
    assert row["name"] == "plate" and not row["error"]
    report = json.loads((shape_dir(out, "plate") / "report.json").read_text())
    assert report["valid"] is True and row["valid"] == "True"
    assert float(row["iou"]) == report["metrics"]["iou"] and float(row["cd"]) == report["metrics"]["cd"]
    assert float(row["total_s"]) == report["timings"]["total"]
    assert (shape_dir(out, "plate") / "report.html").is_file()
    assert 'href="shapes/plate/report.html"' in (out / "report.html").read_text()
    stamp = (shape_dir(out, "plate") / "report.json").stat().st_mtime_ns
    assert main(command) == 0  # resumed: nothing redone
    assert (shape_dir(out, "plate") / "report.json").stat().st_mtime_ns == stamp
