"""The fast version of benchmarks/finetune_schedule.py: snapshots converted and evaluated, guarded, resume."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

REPOSITORY = Path(__file__).resolve().parents[1]


def test_schedule_benchmark_evaluates_every_mark_and_resumes(tmp_path: Path) -> None:
    mesh = REPOSITORY / "examples" / "118269_fa4b08d7_0000.ply"
    out = tmp_path / "schedule"
    command = [
        sys.executable,
        str(REPOSITORY / "benchmarks" / "finetune_schedule.py"),
        str(mesh),
        "-o",
        str(out),
        "--steps",
        "4",
        "--marks",
        "2",
        "--grid",
        "64",
    ]
    subprocess.run(command, check=True, capture_output=True, text=True)
    records = json.loads((out / "118269_fa4b08d7_0000.json").read_text())
    assert [(row["weighting"], row["steps"]) for row in records] == [
        ("balanced", 2),
        ("balanced", 4),
        ("reweighted", 2),
        ("reweighted", 4),
    ]
    for row in records:
        # two to four steps from the shipped weights already give a valid solid in the part's place (a
        # model evaluated in the wrong frame or units scores a CD in the hundreds)
        assert row["valid"] is True and row["num_primitives"] >= 1
        assert row["sample_iou"] > 0.3 and row["cd"] < 20.0
    summary = (out / "summary.md").read_text()
    assert "| guarded | 4 |" in summary and "| balanced | 2 |" in summary
    # A second run finds the shape done and only rewrites the summary.
    before = (out / "118269_fa4b08d7_0000.json").stat().st_mtime_ns
    rerun = subprocess.run(command, check=True, capture_output=True, text=True)
    assert (out / "118269_fa4b08d7_0000.json").stat().st_mtime_ns == before
    assert '"steps"' not in rerun.stdout  # no snapshot was evaluated again
