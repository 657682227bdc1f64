"""`secad convert` (a fine-tuned state to CAD files), `secad reconstruct` (a mesh end to end) ,
`secad edit` (a reconstruction changed by edits into a new folder) and `secad interpolate`."""

from __future__ import annotations

import argparse
import os
import sys
from typing import Any

from secad.train.config import WEIGHTINGS

WEIGHTING_HELP = "fine-tune loss weighting (default: guarded from weights, balanced from initialization)"


def _add_conversion_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("-o", "--output", required=True, metavar="OUT_DIR", help="output folder (replaced whole)")
    parser.add_argument(
        "--curves",
        choices=("lines-arcs", "bspline"),
        default="lines-arcs",
        help="lines and arcs with sharp corners (default), or the paper's periodic B-splines",
    )
    parser.add_argument("--normalized", action="store_true", help="write in normalized units, not the input's")
    parser.add_argument("--grid", type=int, default=256, metavar="N", help="sketch SDF samples per side (256)")
    parser.add_argument(
        "--mc-resolution",
        type=int,
        default=256,
        metavar="N",
        help="marching-cubes grid of the learned field for mc.obj (256; 0 skips it)",
    )
    parser.add_argument(
        "--no-trim",
        dest="trim",
        action="store_false",
        help="keep what the cylinders extrude past the input's bounding box (the paper's output; by default "
        "the model is trimmed to that box grown by a quarter voxel, where the network saw samples)",
    )


def register(subparsers: Any) -> None:
    convert = subparsers.add_parser(
        "convert",
        help="turn a fine-tuned shape state into STEP, STL, GLB, program.json/.py and sketches",
        description="Convert a fine-tuned shape (from `secad finetune`) into a CAD model and its files.",
    )
    convert.add_argument("state", metavar="STATE", help="fine-tuned state file")
    _add_conversion_options(convert)
    convert.set_defaults(handler=run_convert)

    reconstruct = subparsers.add_parser(
        "reconstruct",
        help="meshes end to end: prepare, fine-tune, convert, evaluate",
        description=(
            "Reconstruct a mesh (or an entry of a prepared .h5 file) as an editable CAD model in OUT_DIR. "
            "Given a folder, a .h5 file without --index/--name, or several inputs, reconstruct every shape "
            "into OUT_DIR/<name>/ with OUT_DIR/summary.csv: resumable (a rerun skips finished shapes), "
            "--workers K in parallel, and split over the processes of `torchrun --nproc-per-node K -m "
            "secad reconstruct ...`. A shape that fails is listed and the others go on; the exit status "
            "is 1 only when no shape succeeded."
        ),
    )
    reconstruct.add_argument(
        "input", nargs="+", metavar="INPUT", help="mesh or STEP file, prepared .h5 file, or folder of meshes"
    )
    _add_conversion_options(reconstruct)
    reconstruct.add_argument(
        "--weights",
        metavar="CKPT",
        help="pre-trained weights (default: the shipped weights/secad-f360.pt, or $SECAD_WEIGHTS; "
        "'none': fine-tune from the initialization)",
    )
    reconstruct.add_argument("--steps", type=int, metavar="S", help="fine-tune steps (default: the fine-tune default)")
    reconstruct.add_argument("--weighting", choices=WEIGHTINGS, help=WEIGHTING_HELP)
    selection = reconstruct.add_mutually_exclusive_group()
    selection.add_argument("--index", type=int, metavar="I", help="entry of the .h5 file by position")
    selection.add_argument("--name", metavar="N", help="entry of the .h5 file by name")
    reconstruct.add_argument(
        "--workers", type=int, default=1, metavar="K", help="shapes reconstructed in parallel (many shapes; 1)"
    )
    reconstruct.set_defaults(handler=run_reconstruct)

    edit = subparsers.add_parser(
        "edit",
        help="edit a reconstruction (move, rotate, scale, set heights, delete, combine cylinders)",
        description=(
            "Apply edits to the program.json of a `secad reconstruct`/`convert` folder, in command-line "
            "order, and write the rebuilt model (STEP, STL, GLB, program.json/.py, sketches, report) to a "
            "new folder. I is a cylinder's index in program.json; lengths are in the program's units. "
            "The input folder is never changed; an edit that makes an invalid solid is refused."
        ),
    )
    edit.add_argument("folder", metavar="OUT_DIR", help="the folder to edit (holds program.json)")
    edit.add_argument("-o", "--output", required=True, metavar="NEW_DIR", help="the edited model's folder")
    for flag, words, text in _EDIT_OPTIONS:
        edit.add_argument(
            f"--{flag}", nargs=len(words), metavar=words, action=_EditAction, dest="edits", default=[], help=text
        )
    edit.set_defaults(handler=run_edit)

    interpolate = subparsers.add_parser(
        "interpolate",
        help="CAD models between two fine-tuned shapes, and a strip image of them",
        description=(
            "Interpolate two fine-tuned states (from `secad finetune`): the latent codes and the fine-tuned "
            "head weights, linearly, converting every step like `secad convert` into OUT_DIR/step_<k>/, "
            "with OUT_DIR/strip.png showing the steps and their sketches."
        ),
    )
    interpolate.add_argument("a", metavar="A", help="fine-tuned state at t = 0, or a mesh (fine-tuned first)")
    interpolate.add_argument("b", metavar="B", help="fine-tuned state at t = 1, or a mesh (fine-tuned first)")
    interpolate.add_argument(
        "--weights",
        metavar="CKPT",
        help="pre-trained weights for mesh inputs (default: as `secad reconstruct`; 'none': initialization)",
    )
    interpolate.add_argument("--finetune-steps", type=int, metavar="S", help="fine-tune steps for mesh inputs")
    interpolate.add_argument("--steps", type=int, default=5, metavar="K", help="states from A to B, both included (5)")
    _add_conversion_options(interpolate)
    interpolate.set_defaults(handler=run_interpolate)


_EDIT_OPTIONS = (
    ("move", ("I", "DX", "DY", "DZ"), "translate cylinder I"),
    ("rotate", ("I", "AXIS", "DEG"), "rotate cylinder I about the world x, y or z axis through its origin"),
    ("scale", ("I", "F"), "scale cylinder I (sketch and height) by F about its origin"),
    ("height", ("I", "H"), "set cylinder I's full extrusion height to H (half_height = H/2)"),
    ("delete", ("I",), "remove cylinder I"),
    ("union", ("I", "J"), "group cylinders I and J (and what they are combined with) into one union"),
    ("difference", ("I", "J"), "cut cylinder J (and what it is combined with) from cylinder I"),
    ("scale-loop", ("I", "LOOP", "F"), "scale loop LOOP of cylinder I (with its holes) about its centroid"),
    ("offset-loop", ("I", "LOOP", "D"), "move loop LOOP of cylinder I outward by D (inward if negative)"),
    ("untrim", (), "drop the trim box: keep what the cylinders extrude past the input's bounding box"),
)


class _EditAction(argparse.Action):
    """Collects every edit option into one list, so the edits apply in command-line order."""

    def __call__(
        self, parser: argparse.ArgumentParser, namespace: argparse.Namespace, values: Any, option: Any = None
    ) -> None:
        edits = list(getattr(namespace, self.dest) or [])
        edits.append((str(option).lstrip("-"), [str(value) for value in values]))
        setattr(namespace, self.dest, edits)


def run_edit(args: argparse.Namespace) -> int:
    from secad.cad.edit import Program, apply_edit, write_edited
    from secad.errors import SecadError

    if not args.edits:
        raise SecadError("no edit given (see `secad edit --help`)")
    program = Program.load(args.folder)
    for operation, values in args.edits:
        program = apply_edit(program, operation, values)
    described = [f"--{operation} {' '.join(values)}" for operation, values in args.edits]
    report = write_edited(program, args.output, source=args.folder, edits=described)
    print(f"{args.output}: {report['num_primitives']} primitives, valid solid, volume {report['volume']:.6g}")
    return 0


def run_interpolate(args: argparse.Namespace) -> int:
    from secad.cad.convert import ConvertConfig
    from secad.cad.interpolate import interpolate

    config = ConvertConfig(
        grid=args.grid,
        curves=args.curves,
        normalized=args.normalized,
        mc_resolution=args.mc_resolution,
        trim=args.trim,
    )
    summary = interpolate(
        args.a,
        args.b,
        args.output,
        steps=args.steps,
        config=config,
        weights=args.weights,
        finetune_steps=args.finetune_steps,
    )
    for step in summary["steps"]:
        state = "valid" if step["valid"] else "NO VALID SOLID"
        print(f"{args.output}/{step['folder']}: t = {step['t']:.3g}, {step['num_primitives']} primitives, {state}")
    return 0


def _summary(report: dict[str, Any], out_dir: str) -> int:
    for failure in report["failures"]:
        print(
            f"secad: warning: cylinder {failure['index']} left out ({failure['stage']}): {failure['reason']}",
            file=sys.stderr,
        )
    if not report["valid"]:
        problems = "; ".join(report["problems"]) or "no valid solid"
        print(f"secad: error: {out_dir}: no valid solid, so no model.step ({problems})", file=sys.stderr)
        return 1
    print(f"{out_dir}: {report['num_primitives']} primitives, valid solid, units {report['units']}")
    return 0


def run_convert(args: argparse.Namespace) -> int:
    from secad.cad.convert import ConvertConfig, convert_field, write_outputs
    from secad.train.finetune import load_finetuned, shape_field

    state = load_finetuned(args.state)
    config = ConvertConfig(
        grid=args.grid,
        curves=args.curves,
        normalized=args.normalized,
        mc_resolution=args.mc_resolution,
        trim=args.trim,
        eta=state.model_config.eta,
        phi=state.model_config.phi,
    )
    field = shape_field(state)
    report = write_outputs(convert_field(field, config), args.output, report_extra={"state": str(args.state)})
    return _summary(report, args.output)


def _is_batch(args: argparse.Namespace) -> bool:
    """Many shapes: several inputs, a folder, or a whole prepared dataset (no entry picked)."""
    from pathlib import Path

    from secad.cad.reconstruct import H5_SUFFIXES

    if len(args.input) > 1 or Path(args.input[0]).is_dir():
        return True
    return Path(args.input[0]).suffix.lower() in H5_SUFFIXES and args.index is None and args.name is None


def run_reconstruct(args: argparse.Namespace) -> int:
    from secad.cad.reconstruct import reconstruct
    from secad.errors import SecadError

    if _is_batch(args):
        return run_reconstruct_batch(args)
    if int(os.environ.get("WORLD_SIZE", "1")) > 1:
        raise SecadError(
            f"{args.input[0]}: one shape cannot be split over torchrun's processes; "
            "give a folder, a prepared .h5 file or several inputs"
        )
    (input_path,) = args.input
    if not sys.stderr.isatty():  # no progress bar then; say what the next minutes are spent on
        print(f"secad: reconstructing {input_path} ...", file=sys.stderr, flush=True)
    report = reconstruct(
        input_path,
        args.output,
        weights=args.weights,
        steps=args.steps,
        weighting=args.weighting,
        curves=args.curves,
        normalized=args.normalized,
        index=args.index,
        name=args.name,
        mc_resolution=args.mc_resolution,
        grid=args.grid,
        trim=args.trim,
        progress=sys.stderr.isatty(),
    )
    return _reconstruct_summary(report, args.output)


def run_reconstruct_batch(args: argparse.Namespace) -> int:
    """Every shape of the inputs into OUT_DIR/<name>/. Like `secad prepare`, the run succeeds when at
    least one shape does: the failures are listed (and in summary.csv), and only a run in which every
    shape failed exits 1."""
    from secad.cad.batch import SUMMARY_NAME, BatchOptions, reconstruct_batch
    from secad.errors import SecadError

    if args.index is not None or args.name is not None:
        raise SecadError("--index and --name pick one entry of one .h5 file; leave them out for every shape")
    if args.workers < 1:
        raise SecadError(f"--workers must be at least 1, not {args.workers}")
    options = BatchOptions(
        weights=args.weights,
        steps=args.steps,
        weighting=args.weighting,
        curves=args.curves,
        normalized=args.normalized,
        grid=args.grid,
        mc_resolution=args.mc_resolution,
        trim=args.trim,
    )
    result = reconstruct_batch(args.input, args.output, options, workers=args.workers, progress=sys.stderr.isatty())
    if result.rank != 0:  # under torchrun, rank 0 alone reports; every rank exits with the same status
        return 0 if result.ok else 1
    before = f", {result.done_before} of them done before" if result.done_before else ""
    print(f"{args.output}: {len(result.rows)} shapes{before}: {result.ok} ok, {result.failed} failed")
    for row in result.rows:
        if row["status"] != "ok":
            print(f"  failed {row['shape']}: {row['reason']}")
    print(f"summary: {result.out_dir / SUMMARY_NAME}")
    if not result.ok:
        print(f"secad: error: {args.output}: no shape was reconstructed", file=sys.stderr)
        return 1
    return 0


def _reconstruct_summary(report: dict[str, Any], out_dir: str) -> int:
    """One line per shape: the metrics a user judges a reconstruction by, the validity and the time."""
    code = _summary(report, out_dir)
    metrics = report.get("metrics") or {}
    parts = [f"{key.upper()} {metrics[key]:.4g}" for key in ("cd", "ecd", "nc", "iou") if metrics.get(key) is not None]
    parts += [
        f"#P {report['num_primitives']}",
        "valid" if report["valid"] else "INVALID",
        f"{report['timings']['total']:.0f} s",
    ]
    print(f"{report['name']}: " + ", ".join(parts))
    return code
