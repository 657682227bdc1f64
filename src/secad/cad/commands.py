"""`secad convert` (a fine-tuned state to CAD files) and `secad reconstruct` (a mesh end to end)."""

from __future__ import annotations

import argparse
import sys
from typing import Any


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
        help="one mesh end to end: prepare, fine-tune, convert, evaluate",
        description="Reconstruct a mesh (or an entry of a prepared .h5 file) as an editable CAD model.",
    )
    reconstruct.add_argument("input", metavar="INPUT", help="mesh or STEP file, or a prepared .h5 file")
    _add_conversion_options(reconstruct)
    reconstruct.add_argument("--weights", metavar="CKPT", help="pre-trained checkpoint (default: initialization)")
    reconstruct.add_argument("--steps", type=int, metavar="S", help="fine-tune steps (default: the fine-tune default)")
    selection = reconstruct.add_mutually_exclusive_group()
    selection.add_argument("--index", type=int, metavar="I", help="entry of the .h5 file by position")
    selection.add_argument("--name", metavar="N", help="entry of the .h5 file by name")
    reconstruct.set_defaults(handler=run_reconstruct)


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
        eta=state.model_config.eta,
        phi=state.model_config.phi,
    )
    field = shape_field(state)
    report = write_outputs(convert_field(field, config), args.output, report_extra={"state": str(args.state)})
    return _summary(report, args.output)


def run_reconstruct(args: argparse.Namespace) -> int:
    from secad.cad.reconstruct import reconstruct

    if not sys.stderr.isatty():  # no progress bar then; say what the next minutes are spent on
        print(f"secad: reconstructing {args.input} ...", file=sys.stderr, flush=True)
    report = reconstruct(
        args.input,
        args.output,
        weights=args.weights,
        steps=args.steps,
        curves=args.curves,
        normalized=args.normalized,
        index=args.index,
        name=args.name,
        mc_resolution=args.mc_resolution,
        grid=args.grid,
        progress=sys.stderr.isatty(),
    )
    return _reconstruct_summary(report, args.output)


def _reconstruct_summary(report: dict[str, Any], out_dir: str) -> int:
    """One line per shape: the metrics a user judges a reconstruction by, the validity and the time."""
    code = _summary(report, out_dir)
    metrics = report.get("metrics") or {}
    parts = [f"{key.upper()} {metrics[key]:.4g}" for key in ("cd", "ecd", "nc", "iou") if metrics.get(key) is not None]
    parts += [f"#P {report['num_primitives']}", "valid" if report["valid"] else "INVALID",
              f"{report['timings']['total']:.0f} s"]
    print(f"{report['name']}: " + ", ".join(parts))
    return code
