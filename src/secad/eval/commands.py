"""`secad evaluate` and `secad report`."""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add `secad evaluate` and `secad report`."""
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


def _evaluate(args: argparse.Namespace) -> int:
    from secad.eval.metrics import evaluate, format_metrics

    metrics = evaluate(args.pred, args.gt, args.program, seed=args.seed, pred_normalized=args.pred_normalized)
    print(json.dumps(metrics) if args.json else format_metrics(metrics))
    return 0


def _report(args: argparse.Namespace) -> int:
    from secad.eval.report import write_report

    print(write_report(args.folder, input_mesh=args.input))
    return 0
