"""CAD quality after 300, 600, ... 12,000 fine-tune steps from one run per shape (issue 3's step default).

    python benchmarks/finetune_schedule.py MESH [MESH ...] -o OUT [--steps 12000]
        [--marks 300,1000,3000,6000,12000] [--weightings balanced,reweighted] [--weights W]
        [--threads 1] [--grid 256]

Each shape is fine-tuned once per weighting to --steps (the authors' 12,000 by default, at their
learning rate, on the fast path); the state after each mark is converted to a STEP solid and evaluated
against the mesh by the paper's protocol, so one run gives the result of every shorter schedule with the
same draws. "guarded" (the default from weights) is read off the two: at each mark the reweighted fit
unless it collapsed (`secad.train.finetune.keeps_reweighted`), its time the sum of both.
OUT/<shape>.json holds one record per weighting and mark (CD, ECD, NC, #P, IoU, valid, fine-tune
seconds to that mark); a finished shape is not redone, so the run resumes. OUT/summary.md is the table of means.
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path

import torch

from secad.atomic import atomic_path
from secad.cad.convert import ConvertConfig, convert_field, write_outputs
from secad.data.prepare import prepare_shape
from secad.eval.metrics import evaluate
from secad.train.config import FinetuneConfig
from secad.train.finetune import FinetunedState, finetune_shape, keeps_reweighted, shape_field
from secad.train.weights import resolve_weights

METRICS = ("cd", "ecd", "nc", "num_primitives", "iou")


def evaluate_state(state: FinetunedState, mesh: Path, grid: int) -> dict[str, object]:
    """Convert a fine-tuned state as `secad reconstruct` does (without mc.obj and the FreeCAD document)
    and evaluate its STEP."""
    result = convert_field(shape_field(state), ConvertConfig(grid=grid, freecad=False))
    record: dict[str, object] = {"valid": bool(result.valid)}
    if result.valid:
        with tempfile.TemporaryDirectory() as scratch:
            folder = Path(scratch) / "model"
            write_outputs(result, folder)
            metrics = evaluate(folder / "model.step", mesh, program=result.program)
        record.update({key: metrics[key] for key in METRICS})
    return record


def run_shape(mesh: Path, args: argparse.Namespace, marks: list[int]) -> list[dict[str, object]]:
    shape = prepare_shape(mesh)
    records: list[dict[str, object]] = []
    for weighting in args.weightings.split(","):
        records += run_weighting(shape, mesh, weighting, args, marks)
    return records


def run_weighting(
    shape: object, mesh: Path, weighting: str, args: argparse.Namespace, marks: list[int]
) -> list[dict[str, object]]:
    config = FinetuneConfig(steps=args.steps, weighting=weighting)
    records: list[dict[str, object]] = []
    clock = {"finetune": 0.0, "since": time.perf_counter()}

    def on_snapshot(state: FinetunedState) -> None:
        clock["finetune"] += time.perf_counter() - clock["since"]  # conversion time left out
        record = {
            "name": state.name,
            "weighting": weighting,
            "steps": state.steps,
            "finetune_s": round(clock["finetune"], 1),
            "sample_iou": round(state.metrics["iou"], 4),
            **evaluate_state(state, mesh, args.grid),
        }
        records.append(record)
        print(json.dumps(record), flush=True)
        clock["since"] = time.perf_counter()

    finetune_shape(
        shape,  # type: ignore[arg-type]
        resolve_weights(args.weights),
        config,
        progress=False,
        snapshot_at=marks,
        on_snapshot=on_snapshot,
    )
    return records


def guarded(records: list[dict[str, object]], mark: int) -> dict[str, object] | None:
    """The record "guarded" keeps at `mark` (as `finetune_shape` does), timed as both fits."""
    pair = {row["weighting"]: row for row in records if row["steps"] == mark}
    if set(pair) != {"balanced", "reweighted"}:
        return None
    balanced, reweighted = pair["balanced"], pair["reweighted"]
    kept = reweighted if keeps_reweighted(float(balanced["sample_iou"]), float(reweighted["sample_iou"])) else balanced
    return {**kept, "weighting": "guarded", "finetune_s": balanced["finetune_s"] + reweighted["finetune_s"]}


def summary(out: Path, marks: list[int]) -> str:
    shapes = [json.loads(path.read_text()) for path in sorted(out.glob("*.json"))]
    for records in shapes:
        records += [row for mark in marks if (row := guarded(records, mark)) is not None]
    lines = [
        f"Shapes: {len(shapes)}. Means over the shapes with a valid solid at that step count.",
        "",
        "| weighting | steps | CD ×1000 | ECD ×100 | NC | #P | IoU | valid | fine-tune s |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    weightings = sorted({row["weighting"] for records in shapes for row in records})
    for weighting, mark in ((weighting, mark) for weighting in weightings for mark in marks):
        rows = [row for records in shapes for row in records if row["steps"] == mark and row["weighting"] == weighting]
        if not rows:
            continue
        good = [row for row in rows if row["valid"]]

        def mean(key: str, rows: list[dict[str, object]] = good) -> str:
            return f"{statistics.mean(float(row[key]) for row in rows):.3f}" if rows else "–"

        lines.append(
            f"| {weighting} | {mark} | {mean('cd')} | {mean('ecd')} | {mean('nc')} | {mean('num_primitives')} "
            f"| {mean('iou')} | {len(good)}/{len(rows)} | {mean('finetune_s', rows)} |"
        )
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("meshes", nargs="+", type=Path)
    parser.add_argument("-o", "--output", required=True, type=Path)
    parser.add_argument("--steps", type=int, default=12000)
    parser.add_argument("--marks", default="300,1000,3000,6000,12000")
    parser.add_argument("--weightings", default="balanced,reweighted", help="comma-separated, run in turn")
    parser.add_argument("--weights", default=None, help="pre-trained weights (default: the shipped ones)")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--grid", type=int, default=256, help="sketch SDF samples per side, as reconstruct's --grid")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    marks = sorted({int(mark) for mark in args.marks.split(",")} | {args.steps})
    args.output.mkdir(parents=True, exist_ok=True)
    for mesh in args.meshes:
        done = args.output / f"{mesh.stem}.json"
        if done.is_file():
            continue
        records = run_shape(mesh, args, [mark for mark in marks if mark <= args.steps])
        with atomic_path(done) as temporary:
            Path(temporary).write_text(json.dumps(records, indent=1))
    with atomic_path(args.output / "summary.md") as temporary:
        Path(temporary).write_text(summary(args.output, [mark for mark in marks if mark <= args.steps]))
    print((args.output / "summary.md").read_text())


if __name__ == "__main__":
    main()
