"""How much a trim to the input's bounding box changes a finished quality run's metrics, per margin.

    python benchmarks/trim_margin.py RUN_DIR [--margin 0.015625] > table.txt

RUN_DIR is a `secad bench quality` output folder whose models were written untrimmed (`--no-trim`, or a
run from before the trim existed). Each shape's model.step is intersected with the exact bounding box of
its input mesh, grown by MARGIN times the largest extent on every side, and evaluated again by the
paper's protocol; a shape whose intersection is empty keeps its untrimmed solid (and is listed). Prints
one line per shape (name, CD before/after, ECD before/after, NC before/after, valid) and the means.
This is how the one-voxel margin of `ConvertConfig.trim_margin` was compared with others.
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
from pathlib import Path

import trimesh
from build123d import Box, Pos, export_step, import_step

from secad.eval.metrics import evaluate


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("run", type=Path)
    parser.add_argument("--margin", type=float, default=1.0 / 64.0)
    args = parser.parse_args()
    rows = []
    for report_path in sorted(args.run.glob("shapes/*/report.json")):
        report = json.loads(report_path.read_text())
        if not report["valid"]:
            continue
        ground_truth = trimesh.load(report["input"], force="mesh")
        lower, upper = ground_truth.bounds
        size = upper - lower
        pad = args.margin * size.max()
        solid = import_step(report_path.parent / "model.step")
        clipped = solid & (Pos(*((lower + upper) / 2)) * Box(*(size + 2 * pad)))
        if clipped is None or getattr(clipped, "wrapped", None) is None or clipped.volume <= 0:
            print("EMPTY", report["name"], flush=True)
            clipped = solid
        with tempfile.TemporaryDirectory() as scratch:
            path = Path(scratch) / "clipped.step"
            export_step(clipped, str(path))
            metrics = evaluate(path, report["input"])
        before = report["metrics"]
        rows.append((report["name"], before["cd"], metrics["cd"], before["ecd"], metrics["ecd"], before["nc"],
                     metrics["nc"], metrics["valid"]))
        print(*[f"{value:.3f}" if isinstance(value, float) else value for value in rows[-1]], flush=True)
    for label, before, after in (("cd", 1, 2), ("ecd", 3, 4), ("nc", 5, 6)):
        mean_before = statistics.mean(row[before] for row in rows)
        mean_after = statistics.mean(row[after] for row in rows)
        print(f"mean {label} {mean_before:.4f} -> {mean_after:.4f}")
    print(f"n {len(rows)}, valid after {sum(bool(row[7]) for row in rows)}")


if __name__ == "__main__":
    main()
