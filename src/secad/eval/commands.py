"""`secad evaluate`, `secad report` and `secad bench quality`."""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from pathlib import Path

from secad.train.config import WEIGHTINGS


def register(subparsers: argparse._SubParsersAction) -> None:
    evaluate = subparsers.add_parser(
        "evaluate",
        help="compare a reconstruction with the ground truth (CD, ECD, NC, #P, IoU, validity)",
        description="Metrics by the paper's protocol (supplement, section 1) on both shapes normalized "
        "with the ground truth's bounding box. CD x1000 and NC on 8,192 surface samples, ECD x100 on "
        "sharp-edge samples among 12,000, IoU on 100,000 fixed points, seeded so re-runs agree.",
    )
    evaluate.add_argument("pred", type=Path, help="predicted mesh or STEP, or a `secad reconstruct` folder")
    evaluate.add_argument("gt", type=Path, help="ground-truth mesh, STEP or point cloud (the original input)")
    evaluate.add_argument("--program", type=Path, help="program.json for #P (default: the folder's own)")
    evaluate.add_argument("--json", action="store_true", help="print the metrics as one JSON object")
    evaluate.add_argument("--seed", type=int, default=0, help="seed of the samples (default 0)")
    evaluate.add_argument(
        "--pred-normalized",
        action="store_true",
        default=None,
        help="PRED is already in GT's normalized frame (reconstruct --normalized; a folder's report.json says so)",
    )
    evaluate.set_defaults(handler=_evaluate)

    report = subparsers.add_parser(
        "report", help="write report.html for a `secad reconstruct` folder (self-contained, opens offline)"
    )
    report.add_argument("folder", type=Path, help="a `secad reconstruct` output folder")
    report.add_argument("--input", type=Path, help="the input mesh to show beside the model")
    report.set_defaults(handler=_report)


def register_bench(bench_subparsers: argparse._SubParsersAction) -> None:
    quality = bench_subparsers.add_parser(
        "quality",
        help="reconstruct and evaluate a set of shapes; results.csv, summary.md, plots, report.html",
        description="Resumable: a shape whose DIR/shapes/<name>/report.json exists is not redone.",
    )
    quality.add_argument("data", nargs="+", help="mesh/STEP files, folders of them, or prepared HDF5 files")
    quality.add_argument("--n", type=int, default=50, help="number of shapes, the first N (default 50, the paper's)")
    quality.add_argument("--steps", type=int, help="fine-tuning steps per shape (default: reconstruct's)")
    quality.add_argument("--weights", help="pre-trained checkpoint (default: reconstruct's)")
    quality.add_argument("--weighting", choices=WEIGHTINGS, help="fine-tune loss weighting (default: reconstruct's)")
    quality.add_argument("-o", "--output", type=Path, required=True, help="output folder")
    quality.add_argument("--workers", type=int, default=1, help="shapes reconstructed in parallel (default 1)")
    quality.add_argument("--curves", default="lines-arcs", help="sketch curve fitting (default lines-arcs)")
    quality.add_argument("--mc-resolution", type=int, default=256, help="marching-cubes resolution (default 256)")
    quality.add_argument(
        "--no-trim", dest="trim", action="store_false", help="do not trim the models to the inputs' bounding boxes"
    )
    quality.set_defaults(handler=_bench_quality)


def _evaluate(args: argparse.Namespace) -> int:
    from secad.eval.metrics import evaluate, format_metrics

    metrics = evaluate(args.pred, args.gt, args.program, seed=args.seed, pred_normalized=args.pred_normalized)
    print(json.dumps(metrics) if args.json else format_metrics(metrics))
    return 0


def _report(args: argparse.Namespace) -> int:
    from secad.eval.report import write_report

    print(write_report(args.folder, input_mesh=args.input))
    return 0


def _bench_quality(args: argparse.Namespace) -> int:
    from secad.errors import SecadError
    from secad.eval.quality import QualityConfig, run_quality_benchmark

    if args.n < 1 or args.workers < 1:
        raise SecadError("--n and --workers must be at least 1")
    config = QualityConfig(
        n=args.n,
        steps=args.steps,
        weighting=args.weighting,
        weights=args.weights,
        workers=args.workers,
        curves=args.curves,
        mc_resolution=args.mc_resolution,
        trim=args.trim,
    )
    command = "secad " + shlex.join(sys.argv[1:]) if sys.argv and Path(sys.argv[0]).name == "secad" else None
    rows = run_quality_benchmark(args.data, args.output, config, command=command)
    failed = [row for row in rows if row.get("error")]
    print((args.output / "summary.md").read_text(encoding="utf-8"))
    for row in failed:
        print(f"secad: {row['name']} failed: {row['error']}", file=sys.stderr)
    return 1 if len(failed) == len(rows) else 0
