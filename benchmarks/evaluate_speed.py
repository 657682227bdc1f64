"""The evaluation's time and figures on finished reconstructions, one after the other in one process.

    python benchmarks/evaluate_speed.py OUT [-o RESULTS.json]

OUT is a `secad bench quality` folder (its shapes/<name>/ folders, each with report.json naming its
input) or a folder of `secad reconstruct` folders. Each model is evaluated against its input by
`secad.eval.metrics.evaluate`, as `secad reconstruct` does, and timed (OpenCascade is imported before
the first); prints one line per shape and the median, mean, 90th percentile and maximum seconds.
Run it from two checkouts (PYTHONPATH=OTHER/src) to compare the time and check the figures agree.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

from secad import layout
from secad.eval.metrics import METRIC_KEYS, evaluate


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("out", type=Path)
    parser.add_argument("-o", "--output", type=Path, help="write every shape's seconds and metrics as JSON")
    args = parser.parse_args()
    import build123d  # noqa: F401  (OpenCascade's import is not part of any shape's time)

    shapes = args.out / layout.BENCH_SHAPES if (args.out / layout.BENCH_SHAPES).is_dir() else args.out
    rows = []
    for folder in sorted(path for path in shapes.iterdir() if (path / layout.REPORT_JSON).is_file()):
        report = json.loads((folder / layout.REPORT_JSON).read_text())
        started = time.perf_counter()
        metrics = evaluate(folder, report["input"])
        rows.append({"name": folder.name, "seconds": time.perf_counter() - started, **metrics})
        figures = " ".join(f"{key} {metrics[key]}" for key in METRIC_KEYS)
        print(f"{folder.name} {rows[-1]['seconds']:.2f} s {figures}", flush=True)
    seconds = sorted(row["seconds"] for row in rows)
    if seconds:
        p90 = seconds[min(len(seconds) - 1, int(0.9 * len(seconds)))]
        print(
            f"{len(rows)} shapes: median {statistics.median(seconds):.2f} s, mean {statistics.mean(seconds):.2f} s, "
            f"p90 {p90:.2f} s, max {seconds[-1]:.2f} s"
        )
    if args.output:
        args.output.write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
