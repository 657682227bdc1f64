"""`secad convert`, `reconstruct`, `edit`, `interpolate` and `secad bench quality`: the commands that
compose stages. Every option's default is read from its config dataclass, and a config's complaint
about a field is reported under the flag that set it."""

from __future__ import annotations

import argparse
import dataclasses
import logging
import os
import shlex
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from secad.cad.convert_config import CURVE_MODES, ConvertConfig
from secad.cad.refine.config import REFINE_MODES, RefineConfig
from secad.errors import ConfigError, SecadError
from secad.pipeline.field_mesh_config import FieldMeshConfig
from secad.pipeline.options import PictureConfig, RunOptions
from secad.train.config import FINETUNE_WHEN, WEIGHTING_FROM_INIT, WEIGHTING_FROM_WEIGHTS, WEIGHTINGS, FinetuneConfig

# (config class, field) -> the flag that sets it, so that a config's error names what the user typed.
FLAGS = {
    ("ConvertConfig", "curves"): "--curves",
    ("ConvertConfig", "grid"): "--grid",
    ("ConvertConfig", "grid_coarse_step"): "--grid-coarse-step",
    ("FieldMeshConfig", "resolution"): "--mc-resolution",
    ("RefineConfig", "mode"): "--refine",
    ("FinetuneConfig", "steps"): "--steps / --finetune-steps",
    ("FinetuneConfig", "weighting"): "--weighting",
    ("RunOptions", "shape_timeout"): "--shape-timeout",
    ("PictureConfig", "neighbours"): "--picture-neighbours",
}


@contextmanager
def flag_errors(flags: dict[tuple[str, str], str] = FLAGS) -> Iterator[None]:
    """Re-raise a ConfigError raised inside as a SecadError that names the command-line flag."""
    try:
        yield
    except ConfigError as error:
        flag = flags.get((error.config, error.field))
        if flag is None:
            raise
        raise SecadError(f"{flag}: {error.problem}") from error


def add_output_option(parser: argparse.ArgumentParser) -> None:
    """The -o/--output folder."""
    parser.add_argument("-o", "--output", required=True, metavar="OUT_DIR", help="output folder (replaced whole)")


def add_conversion_options(parser: argparse.ArgumentParser) -> None:
    """The CAD conversion's flags (ConvertConfig), the refinement's (RefineConfig) and the field mesh's
    (FieldMeshConfig)."""
    convert, refine, field_mesh = ConvertConfig(), RefineConfig(), FieldMeshConfig()
    parser.add_argument(
        "--refine",
        choices=REFINE_MODES,
        default=refine.mode,
        help="make the network's program exact from the input's cross-sections (sections, the default), or "
        f"keep the paper's conversion of the learned sketches (none) ({refine.mode})",
    )
    parser.add_argument(
        "--drafts",
        action=argparse.BooleanOptionalAction,
        default=refine.tapers,
        help="offer drafted (tapered) extrusions where a slab's section grows or shrinks as one offset of "
        "itself: cones, drafted walls, a dome's shell; a steep one that bevels an edge becomes a chamfer of it "
        "where that fits as well "
        f"({'on' if refine.tapers else 'off'})",
    )
    parser.add_argument(
        "--curves",
        choices=CURVE_MODES,
        default=convert.curves,
        help=f"sketch curves: lines and arcs with sharp corners, or the paper's periodic B-splines ({convert.curves})",
    )
    parser.add_argument(
        "--normalized",
        action="store_true",
        default=convert.normalized,
        help="write in normalized units (the input's bounding box centred, largest extent 1), not the input's",
    )
    parser.add_argument(
        "--grid", type=int, default=convert.grid, metavar="N", help=f"sketch SDF samples per side ({convert.grid})"
    )
    parser.add_argument(
        "--grid-coarse-step",
        type=int,
        default=convert.grid_coarse_step,
        metavar="N",
        help="evaluate the sketch network at every N-th pixel of the grid first, and pixel by pixel only where "
        f"the sketch's boundary may pass; 1 evaluates every pixel, as the paper does ({convert.grid_coarse_step})",
    )
    parser.add_argument(
        "--mc-resolution",
        type=int,
        default=field_mesh.resolution,
        metavar="N",
        help=f"marching-cubes grid of the learned field for mc.obj, the network's own surface (e.g. 256; "
        f"default {field_mesh.resolution}: no mc.obj)",
    )
    parser.add_argument(
        "--no-freecad",
        dest="freecad",
        action="store_false",
        default=convert.freecad,
        help="do not write the FreeCAD document (model.FCMacro, and model.FCStd where FreeCAD is installed)",
    )
    parser.add_argument(
        "--no-trim",
        dest="trim",
        action="store_false",
        default=convert.trim,
        help="keep what the cylinders extrude past the input's bounding box (the paper's output; by default "
        "the model is trimmed to that box grown by a quarter of a 64^3 voxel, where the network saw samples)",
    )


def add_finetune_options(
    parser: argparse.ArgumentParser, steps_flag: str = "--steps", reconstructs: bool = True
) -> None:
    """The pre-trained weights and the fine-tune's flags (FinetuneConfig); `reconstructs`: the command
    refines its models, so the fine-tune may be left out where it cannot change them (`--finetune`)."""
    parser.add_argument(
        "--weights",
        metavar="CKPT",
        help="pre-trained weights (default: $SECAD_WEIGHTS, else the package's own secad/weights/secad-f360.pt; "
        "'none': fine-tune from the initialization)",
    )
    parser.add_argument(
        steps_flag, dest="finetune_steps", type=int, metavar="S", help="fine-tune steps (default: the fine-tune's)"
    )
    parser.add_argument(
        "--weighting",
        choices=WEIGHTINGS,
        help=f"fine-tune loss weighting (default: {WEIGHTING_FROM_WEIGHTS} from weights, "
        f"{WEIGHTING_FROM_INIT} from initialization)",
    )
    if reconstructs:
        parser.add_argument(
            "--finetune",
            dest="finetune_when",
            choices=FINETUNE_WHEN,
            default=FinetuneConfig.when,
            help="needed: refine the pre-trained network's proposal first and fine-tune only where that "
            "refined model keeps a network cylinder with its own sketch, was not applied or fits uniform "
            "samples of the input "
            f"below an IoU of {FinetuneConfig.settled_fit} (a scan: its occupancy samples below "
            f"{FinetuneConfig.settled_scan_fit}) (from the pre-trained weights with the default steps; --steps "
            "always fine-tunes); always: fine-tune every shape (%(default)s)",
        )


def add_limit_options(parser: argparse.ArgumentParser) -> None:
    """The time limit per shape (RunOptions.shape_timeout)."""
    default = RunOptions().shape_timeout
    parser.add_argument(
        "--shape-timeout",
        type=float,
        default=default,
        metavar="S",
        help="stop a shape's reconstruction after S seconds and record it as failed, with that reason "
        f"(a batch goes on with the next shape); 0: no limit ({default:g})",
    )


def run_options(args: argparse.Namespace) -> RunOptions:
    """The RunOptions that the parsed flags of `add_conversion_options` (and, where the command has
    them, `add_finetune_options`) describe."""
    defaults = RunOptions()
    with flag_errors():
        convert = dataclasses.replace(
            defaults.convert,
            curves=args.curves,
            normalized=args.normalized,
            grid=args.grid,
            grid_coarse_step=args.grid_coarse_step,
            trim=args.trim,
            freecad=args.freecad,
        )
        field_mesh = dataclasses.replace(defaults.field_mesh, resolution=args.mc_resolution)
        refine = dataclasses.replace(defaults.refine, mode=args.refine, tapers=args.drafts)
        finetune = defaults.finetune
        if hasattr(args, "finetune_steps"):
            finetune = dataclasses.replace(finetune, steps=args.finetune_steps, weighting=args.weighting)
        if hasattr(args, "finetune_when"):
            finetune = dataclasses.replace(finetune, when=args.finetune_when)
        shape_timeout = getattr(args, "shape_timeout", defaults.shape_timeout)
        picture = defaults.picture
        if getattr(args, "picture_neighbours", None) is not None:
            picture = dataclasses.replace(picture, neighbours=args.picture_neighbours)
        return RunOptions(
            weights=getattr(args, "weights", None),
            image_weights=getattr(args, "image_weights", None),
            finetune=finetune,
            convert=convert,
            refine=refine,
            field_mesh=field_mesh,
            picture=picture,
            shape_timeout=shape_timeout or None,
        )


def add_picture_options(parser: argparse.ArgumentParser) -> None:
    """What becomes of a picture's code that decodes to no solid (PictureConfig)."""
    neighbours = PictureConfig().neighbours
    parser.add_argument(
        "--picture-neighbours", type=int, metavar="K",
        help="a picture whose code decodes to no solid: move its code towards the codes of up to K nearest "
        f"training shapes until the model builds; 0 keeps the picture's own code ({neighbours})",
    )


def register(subparsers: Any) -> None:
    """Add `secad convert`, `reconstruct`, `edit` and `interpolate`."""
    convert = subparsers.add_parser(
        "convert",
        help="turn a fine-tuned shape state into STEP, STL, GLB, program.json/.py and sketches",
        description="Convert a fine-tuned shape (a state from `secad finetune`, or a `secad reconstruct` "
        "folder, which keeps its state) into a CAD model and its files.",
    )
    convert.add_argument("state", metavar="STATE", help="fine-tuned state file, or a reconstruction folder")
    add_output_option(convert)
    add_conversion_options(convert)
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
        "input", nargs="+", metavar="INPUT",
        help="mesh or STEP file, point cloud, prepared .h5 file, folder of meshes, or a PNG/JPEG picture of a part",
    )
    add_output_option(reconstruct)
    add_conversion_options(reconstruct)
    add_finetune_options(reconstruct)
    add_limit_options(reconstruct)
    selection = reconstruct.add_mutually_exclusive_group()
    selection.add_argument("--index", type=int, metavar="I", help="entry of the .h5 file by position")
    selection.add_argument("--name", metavar="N", help="entry of the .h5 file by name")
    reconstruct.add_argument(
        "--workers", type=int, default=1, metavar="K", help="shapes reconstructed in parallel (many shapes; 1)"
    )
    reconstruct.add_argument(
        "--image-weights", metavar="CKPT",
        help="image-encoder weights for a picture input (default: $SECAD_IMAGE_WEIGHTS, else the package's "
        "secad/weights/secad-f360-image.pt)",
    )
    add_picture_options(reconstruct)
    reconstruct.add_argument(
        "--mask", metavar="PNG",
        help="for one picture: an image of its size, white where the part is (default: the picture's alpha "
        "channel, else its plain background)",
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
    for flag, words, text in EDIT_OPTIONS:
        edit.add_argument(
            f"--{flag}", nargs=len(words), metavar=words, action=_EditAction, dest="edits", default=[], help=text
        )
    edit.set_defaults(handler=run_edit)

    interpolate = subparsers.add_parser(
        "interpolate",
        help="CAD models between two fine-tuned shapes, and a strip image of them",
        description=(
            "Interpolate two fine-tuned states (from `secad finetune`, or `secad reconstruct` folders): the "
            "latent codes and the fine-tuned head weights, linearly, converting every step like `secad "
            "convert` into OUT_DIR/step_<k>/, with OUT_DIR/strip.png showing the steps and their sketches."
        ),
    )
    interpolate.add_argument("a", metavar="A", help="state, reconstruction folder or mesh (fine-tuned first) at t = 0")
    interpolate.add_argument("b", metavar="B", help="state, reconstruction folder or mesh (fine-tuned first) at t = 1")
    interpolate.add_argument("--steps", type=int, default=5, metavar="K", help="states from A to B, both included (5)")
    add_output_option(interpolate)
    add_conversion_options(interpolate)
    add_finetune_options(interpolate, steps_flag="--finetune-steps", reconstructs=False)
    interpolate.set_defaults(handler=run_interpolate)


def register_bench(bench_subparsers: Any) -> None:
    """Add `secad bench quality` and `scan` (`image`: secad.pipeline.image_commands)."""
    from secad.pipeline.quality import QualityConfig

    defaults = QualityConfig()
    quality = bench_subparsers.add_parser(
        "quality",
        help="reconstruct and evaluate a set of shapes; results.csv, summary.md, plots, report.html",
        description="Reconstruct the first N shapes as `secad reconstruct` does (with the same options) "
        "and compare the metrics with the paper's. Resumable: a shape whose DIR/shapes/<name>/report.json "
        "exists is not redone.",
    )
    quality.add_argument("data", nargs="+", help="mesh/STEP files, folders of them, or prepared HDF5 files")
    quality.add_argument(
        "--n", type=int, default=defaults.n, help=f"number of shapes, the first N ({defaults.n}, the paper's)"
    )
    quality.add_argument(
        "--workers", type=int, default=defaults.workers, help=f"shapes reconstructed in parallel ({defaults.workers})"
    )
    quality.add_argument("-o", "--output", type=Path, required=True, help="output folder")
    quality.add_argument(
        "--manifest",
        metavar="CSV",
        help="CSV with name and group columns, for the figures by complexity group (default: a "
        "manifest.csv beside the data or in its parent folder)",
    )
    add_conversion_options(quality)
    add_finetune_options(quality)
    add_limit_options(quality)
    quality.set_defaults(handler=run_bench_quality)

    from secad.pipeline.scan_bench import ScanBenchConfig

    scan_defaults = ScanBenchConfig()
    scan = bench_subparsers.add_parser(
        "scan",
        help="reconstruct synthetic scans of meshes (noise, outliers, a missing side, ...) beside the meshes",
        description="For each of the first N meshes, make synthetic scans (every variant of "
        "secad.data.synthetic.SCAN_VARIANTS unless --variants), reconstruct them and the mesh itself as "
        "`secad reconstruct` does (with the same options), and score every result against the original mesh: "
        "DIR/results.csv and DIR/summary.md. Resumable.",
    )
    scan.add_argument("data", nargs="+", help="mesh/STEP files or folders of them")
    scan.add_argument(
        "--n", type=int, default=scan_defaults.n, help=f"number of meshes, the first N ({scan_defaults.n})"
    )
    scan.add_argument("--variants", help="comma-separated scan variants (default: all)")
    scan.add_argument("--points", type=int, default=scan_defaults.points,
                      help=f"points per scan ({scan_defaults.points})")
    scan.add_argument("--workers", type=int, default=scan_defaults.workers, help="reconstructions in parallel")
    scan.add_argument("-o", "--output", type=Path, required=True, help="output folder")
    add_conversion_options(scan)
    add_finetune_options(scan)
    add_limit_options(scan)
    scan.set_defaults(handler=run_bench_scan)


EDIT_OPTIONS = (
    ("move", ("I", "DX", "DY", "DZ"), "translate cylinder I"),
    ("rotate", ("I", "AXIS", "DEG"), "rotate cylinder I about the world x, y or z axis through its origin"),
    ("scale", ("I", "F"), "scale cylinder I (sketch and height) by F about its origin"),
    ("height", ("I", "H"), "set cylinder I's full extrusion height to H (half_height = H/2)"),
    ("taper", ("I", "DEG"), "draft cylinder I's walls by DEG degrees (positive narrows it upward; 0: upright)"),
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
    """`secad edit`."""
    from secad.pipeline.edit import edit_folder

    report = edit_folder(args.folder, args.edits, args.output)
    print(f"{args.output}: {report['num_primitives']} primitives, valid solid, volume {report['volume']:.6g}")
    return 0


def run_interpolate(args: argparse.Namespace) -> int:
    """`secad interpolate`."""
    from secad.pipeline.interpolate import interpolate

    summary = interpolate(args.a, args.b, args.output, steps=args.steps, options=run_options(args))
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
    """`secad convert`: a state (or a reconstruction folder's) to a model folder."""
    from secad import layout
    from secad.pipeline.reconstruct import conversion, load_input, write_conversion
    from secad.train.finetune import load_finetuned

    source = Path(args.state)
    state = load_finetuned(source / layout.STATE if source.is_dir() else source)
    options = run_options(args)
    # a reconstruction folder names its input, which the refinement makes the model exact against
    recorded_report = (layout.read_report(source) or {}) if source.is_dir() else {}
    recorded = recorded_report.get("input")
    loaded = None
    if isinstance(recorded, str) and Path(recorded).is_file():
        loaded = load_input(Path(recorded), name=recorded_report.get("input_entry"))
    result, refinement = conversion(state, options, loaded)
    extra = {"state": str(args.state), "refinement": refinement}
    if loaded is not None:
        extra["input"] = recorded
    report = write_conversion(result, args.output, options, state=state, report_extra=extra)
    return _summary(report, args.output)


def _is_batch(args: argparse.Namespace) -> bool:
    """Many shapes: several inputs, a folder, or a whole prepared dataset (no entry picked)."""
    from secad.pipeline.reconstruct import HDF5_SUFFIXES

    if len(args.input) > 1 or Path(args.input[0]).is_dir():
        return True
    return Path(args.input[0]).suffix.lower() in HDF5_SUFFIXES and args.index is None and args.name is None


def run_reconstruct(args: argparse.Namespace) -> int:
    """`secad reconstruct`: one shape, or many (a batch)."""
    options = run_options(args)
    if _is_batch(args):
        if args.mask is not None:
            raise SecadError("--mask goes with one picture; a batch reads each picture's alpha channel or background")
        return run_reconstruct_batch(args, options)
    if int(os.environ.get("WORLD_SIZE", "1")) > 1:
        raise SecadError(
            f"{args.input[0]}: one shape cannot be split over torchrun's processes; "
            "give a folder, a prepared .h5 file or several inputs"
        )
    (input_path,) = args.input
    if not sys.stderr.isatty():  # no progress bar then; say what the next minutes are spent on
        print(f"secad: reconstructing {input_path} ...", file=sys.stderr, flush=True)
    arguments = (input_path, args.output, options, args.index, args.name, sys.stderr.isatty(), args.mask)
    if options.shape_timeout is None:
        report = reconstruct_one(*arguments)
    else:
        report = _reconstruct_bounded(arguments, options.shape_timeout)
    return _reconstruct_summary(report, args.output)


def reconstruct_one(
    input_path: str, output: str, options: RunOptions, index: int | None, name: str | None, progress: bool,
    mask: str | None = None,
) -> dict[str, Any]:
    """One shape's `secad reconstruct` (in this process or in a bounded worker)."""
    from secad.pipeline.reconstruct import reconstruct

    return reconstruct(input_path, output, options, index=index, name=name, progress=progress, mask=mask)


def _worker_logging(level: int) -> None:
    """A worker logs and tunes malloc as the command that started it."""
    from secad.allocator import configure_allocator

    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")
    configure_allocator()


def _reconstruct_bounded(arguments: tuple, timeout: float) -> dict[str, Any]:
    """`reconstruct_one` in a worker process that is stopped after `timeout` seconds. Whatever the worker
    left half-written (stopped, dead or interrupted) is removed, and the error names the input."""
    from secad.atomic import remove_stale_temporaries
    from secad.pipeline import bounded
    from secad.pipeline.jobs import SHAPE_LIMIT

    output = Path(arguments[1])
    level = logging.getLogger().getEffectiveLevel()
    # Forked where that is safe, so that the worker starts with the modules imported here instead of
    # importing torch and OpenCascade again (seconds).
    start = "fork" if bounded.fork_safe else "spawn"
    worker = bounded.BoundedWorkers(1, timeout, _worker_logging, (level,), SHAPE_LIMIT, start)
    try:
        return worker.call(reconstruct_one, *arguments)
    except bounded.TaskFailed as error:
        raise SecadError(f"{arguments[0]}: {error}") from error
    finally:
        remove_stale_temporaries(output.parent, output.name)  # a finished reconstruction leaves none


def run_reconstruct_batch(args: argparse.Namespace, options: RunOptions) -> int:
    """Every shape of the inputs into OUT_DIR/<name>/. Like `secad prepare`, the run succeeds when at
    least one shape does: the failures are listed (and in summary.csv), and only a run in which every
    shape failed exits 1."""
    from secad import layout
    from secad.pipeline.batch import reconstruct_batch

    if args.index is not None or args.name is not None:
        raise SecadError("--index and --name pick one entry of one .h5 file; leave them out for every shape")
    if args.workers < 1:
        raise SecadError(f"--workers must be at least 1, not {args.workers}")
    result = reconstruct_batch(args.input, args.output, options, workers=args.workers, progress=sys.stderr.isatty())
    if result.rank != 0:  # under torchrun, rank 0 alone reports; every rank exits with the same status
        return 0 if result.ok else 1
    before = f", {result.done_before} of them done before" if result.done_before else ""
    print(f"{args.output}: {len(result.rows)} shapes{before}: {result.ok} ok, {result.failed} failed")
    for row in result.rows:
        if row["status"] != "ok":
            print(f"  failed {row['shape']}: {row['reason']}")
    print(f"summary: {result.out_dir / layout.BATCH_SUMMARY}")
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


def run_bench_quality(args: argparse.Namespace) -> int:
    """`secad bench quality`."""
    from secad import layout
    from secad.pipeline.quality import QualityConfig, run_quality_benchmark

    if args.n < 1 or args.workers < 1:
        raise SecadError("--n and --workers must be at least 1")
    config = QualityConfig(n=args.n, workers=args.workers, options=run_options(args), manifest=args.manifest)
    command = "secad " + shlex.join(sys.argv[1:]) if sys.argv and Path(sys.argv[0]).name == "secad" else None
    rows = run_quality_benchmark(args.data, args.output, config, command=command)
    failed = [row for row in rows if row.get("error")]
    print((args.output / layout.BENCH_SUMMARY).read_text(encoding="utf-8"))
    for row in failed:
        print(f"secad: {row['name']} failed: {row['error']}", file=sys.stderr)
    return 1 if len(failed) == len(rows) else 0


def run_bench_scan(args: argparse.Namespace) -> int:
    """`secad bench scan`."""
    from secad import layout
    from secad.pipeline.scan_bench import ScanBenchConfig, run_scan_benchmark

    if args.n < 1 or args.workers < 1 or args.points < 100:
        raise SecadError("--n and --workers must be at least 1 and --points at least 100")
    variants = tuple(name.strip() for name in args.variants.split(",") if name.strip()) if args.variants else ()
    config = ScanBenchConfig(
        n=args.n, workers=args.workers, variants=variants, points=args.points, options=run_options(args)
    )
    config.chosen_variants()  # an unknown variant fails before any work
    command = "secad " + shlex.join(sys.argv[1:]) if sys.argv and Path(sys.argv[0]).name == "secad" else None
    rows = run_scan_benchmark(args.data, args.output, config, command=command)
    print((args.output / layout.BENCH_SUMMARY).read_text(encoding="utf-8"))
    return 1 if all(row.get("error") for row in rows) else 0
