"""`secad evaluate`, `secad report` and `secad bench intent`."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from secad.errors import SecadError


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


def register_bench(bench_subparsers: argparse._SubParsersAction) -> None:
    """Add `secad bench intent`."""
    intent = bench_subparsers.add_parser(
        "intent",
        help="compare reconstructed programs with the designers' own: dimensions, extrusions, curves, patterns",
        description="For every model folder (or every shape of a `secad bench quality` or batch folder) whose "
        "shape has a designer program DIR/<name>.py (build123d, read and never run): the share of the "
        "designer's dimensions (line lengths, radii, extrusion depths) that ours match within 1e-6 and 1e-4 "
        "of the input's largest extent, and the share of ours that match theirs; the extrusions, curves by "
        "kind and patterns of both. Writes intent.csv and intent.md.",
    )
    intent.add_argument(
        "folders", nargs="+", type=Path, metavar="FOLDER", help="model folders, bench quality folders or batch folders"
    )
    intent.add_argument("--programs", type=Path, required=True, metavar="DIR", help="folder of <name>.py programs")
    intent.add_argument(
        "-o", "--output", type=Path, metavar="DIR", help="where intent.csv and intent.md go (default: the one FOLDER)"
    )
    intent.set_defaults(handler=_bench_intent)


def _bench_intent(args: argparse.Namespace) -> int:
    from secad.eval.intent import INTENT_CSV, INTENT_MD, command_line, measure, write_intent

    if args.output is None and len(args.folders) != 1:
        raise SecadError("several FOLDERs: say where intent.csv and intent.md go with -o DIR")
    output = args.output if args.output is not None else args.folders[0]
    rows, notes = measure(args.folders, args.programs)
    for note in notes:
        print(f"secad: {note}", file=sys.stderr)
    if not rows:
        raise SecadError(f"no shape of {', '.join(map(str, args.folders))} has a designer program in {args.programs}")
    summary = write_intent(rows, notes, output, command_line(args.folders, args.programs, args.output))
    print(summary)
    print(f"wrote {output / INTENT_CSV} and {output / INTENT_MD}")
    return 0
