"""`secad train`, `secad train-image`, `secad finetune`, `secad export-weights` and `secad bench step`."""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path
from typing import Any

from secad.errors import SecadError
from secad.model.config import IMPLEMENTATION_CHOICES, PRECISION_CHOICES
from secad.train.config import WEIGHTINGS

IMPL_HELP = "fast, reference (the authors' computation), or auto (the default): fast on a GPU or an AVX-512 CPU"
PRECISION_HELP = "bf16, fp32, or auto (the default): bf16 where the CPU has AMX or AVX-512 BF16 or the GPU has bf16"

def register(subparsers: argparse._SubParsersAction) -> None:
    """Add `secad train`, `train-image`, `finetune` and `export-weights`."""
    train = subparsers.add_parser("train", help="pre-train SECAD-Net on a prepared dataset (torchrun for DDP)")
    train.add_argument("--data", required=True, help="training dataset (HDF5 from `secad prepare`)")
    train.add_argument("--val", help="validation dataset; best.pt follows its loss")
    train.add_argument("-o", "--output", required=True, help="run folder for checkpoints and TensorBoard logs")
    length = train.add_mutually_exclusive_group()
    length.add_argument("--epochs", type=int)
    length.add_argument("--steps", type=int)
    train.add_argument("--batch-size", type=int, help="shapes per step over all processes (default 24)")
    train.add_argument("--points-per-shape", type=int, help="occupancy samples per shape per step (8192)")
    train.add_argument("--resume", action="store_true", help="continue from RUN_DIR/last.pt")
    train.add_argument("--precision", choices=PRECISION_CHOICES, help=PRECISION_HELP)
    train.add_argument("--impl", choices=IMPLEMENTATION_CHOICES, help=IMPL_HELP)
    train.add_argument("--seed", type=int)
    train.add_argument("--config", help='JSON file: {"model": {...}, "train": {...}}')
    train.add_argument("--no-progress", action="store_true")
    train.set_defaults(handler=run_train)

    finetune = subparsers.add_parser("finetune", help="fine-tune the network on one shape")
    finetune.add_argument("data", help="dataset (HDF5 from `secad prepare`)")
    which = finetune.add_mutually_exclusive_group(required=True)
    which.add_argument("--index", type=int)
    which.add_argument("--name")
    finetune.add_argument("--weights", help="pre-trained checkpoint; without it, start from initialization")
    finetune.add_argument("-o", "--output", required=True, help="fine-tuned state file (.pt)")
    finetune.add_argument("--steps", type=int)
    finetune.add_argument("--points-per-step", type=int)
    finetune.add_argument("--precision", choices=PRECISION_CHOICES, help=PRECISION_HELP)
    finetune.add_argument("--impl", choices=IMPLEMENTATION_CHOICES, help=IMPL_HELP)
    finetune.add_argument("--seed", type=int)
    finetune.add_argument(
        "--weighting",
        choices=WEIGHTINGS,
        help="loss weighting of the balanced draws (default balanced)",
    )
    finetune.add_argument("--config", help='JSON file: {"model": {...}, "finetune": {...}}')
    finetune.add_argument("--no-progress", action="store_true")
    finetune.set_defaults(handler=run_finetune)

    image = subparsers.add_parser(
        "train-image",
        help="train the single-view image encoder on renders of a prepared dataset (torchrun for DDP)",
        description="Train a 2D CNN to give, from a render of a shape, the code the frozen voxel encoder "
        "gives from its voxels (MSE); the voxel network's box and sketch heads decode it. The run folder "
        "holds last.pt, best.pt, TensorBoard logs and the training shapes' voxel codes.",
    )
    image.add_argument("--data", required=True, help="training dataset (HDF5 from `secad prepare`)")
    image.add_argument("--renders", required=True, help="renders of its shapes (folder from `secad render`)")
    image.add_argument("--weights", help="voxel network weights whose codes are learned (default: the shipped ones)")
    image.add_argument("--val", help="validation dataset; best.pt follows its code error")
    image.add_argument("--val-renders", help="renders of the validation shapes")
    image.add_argument("-o", "--output", required=True, help="run folder for checkpoints and TensorBoard logs")
    image_length = image.add_mutually_exclusive_group()
    image_length.add_argument("--epochs", type=int)
    image_length.add_argument("--steps", type=int)
    image.add_argument("--batch-size", type=int, help="images per step over all processes (default 64)")
    image.add_argument("--resume", action="store_true", help="continue from RUN_DIR/last.pt")
    image.add_argument("--seed", type=int)
    image.add_argument("--config", help='JSON file: {"image": {...}, "train": {...}}')
    image.add_argument("--no-progress", action="store_true")
    image.set_defaults(handler=run_train_image)

    export = subparsers.add_parser(
        "export-weights", help="write a training checkpoint's model as a small weights file (no optimizer state)",
        description="Write the model of a `secad train` or `secad train-image` checkpoint without its optimizer "
        "and RNG state. An image encoder is written in fp32 whatever --dtype says.",
    )
    export.add_argument("checkpoint", metavar="CKPT", help="training checkpoint (RUN_DIR/best.pt or last.pt)")
    export.add_argument("-o", "--output", required=True, metavar="OUT", help="weights file to write (.pt)")
    export.add_argument("--dtype", choices=("bf16", "fp16", "fp32"), default="bf16", help="storage dtype (bf16)")
    export.set_defaults(handler=run_export_weights)


def register_bench(bench_subparsers: argparse._SubParsersAction) -> None:
    """Add `secad bench step`."""
    step = bench_subparsers.add_parser("step", help="ms per training step: reference vs fast implementation")
    step.add_argument("--json", action="store_true", help="print the figures as JSON")
    step.add_argument("--skip-pretrain", action="store_true", help="only the fine-tune step")
    step.add_argument("--weights", help="weights to start from (default: the package's secad/weights/secad-f360.pt)")
    step.add_argument(
        "--shape", action="append", help="mesh to run on, repeatable (default: examples/*.ply; fine-tunes the first)"
    )
    step.add_argument("--width", type=int, help="sketch-head width, the weights' heads widened to it (default: 512)")
    step.add_argument("--rounds", type=int, default=3, help="interleaved rounds of the fine-tune steps (3)")
    step.add_argument(
        "--threads", type=int, help="torch threads (default: torch's); with 1, fine-tune steps are timed by CPU time"
    )
    step.add_argument(
        "--authors-code",
        metavar="DIR",
        help="a checkout of the authors' SECAD-Net code: also time their fine-tune step, to calibrate `reference`",
    )
    step.set_defaults(handler=run_bench_step)


def _overrides(args: argparse.Namespace, names: dict[str, str]) -> dict[str, Any]:
    return {field: getattr(args, arg) for arg, field in names.items() if getattr(args, arg) is not None}


def run_train(args: argparse.Namespace) -> int:
    """`secad train`."""
    from secad.model.config import ModelConfig
    from secad.train.config import TrainConfig, config_from_dict, load_config_file
    from secad.train.pretrain import train

    sections = load_config_file(args.config) if args.config else {}
    source = args.config or "config"
    model_config = ModelConfig.from_dict(sections.get("model", {}))
    values = {
        **sections.get("train", {}),
        **_overrides(
            args,
            {
                "epochs": "epochs",
                "steps": "steps",
                "batch_size": "batch_size",
                "points_per_shape": "points_per_shape",
                "precision": "precision",
                "impl": "impl",
                "seed": "seed",
            },
        ),
    }
    if args.epochs is not None:
        values["steps"] = None
    config = config_from_dict(TrainConfig, values, source)
    if config.batch_size < 1 or config.points_per_shape < 1:
        raise SecadError("--batch-size and --points-per-shape must be positive")
    if args.resume and args.steps is None and args.epochs is None:
        config = None  # the resumed run keeps its own length
    outcome = train(
        args.data, args.output, config, model_config, val=args.val, resume=args.resume, progress=not args.no_progress
    )
    if os.environ.get("RANK", "0") == "0":  # under torchrun, rank 0 alone reports
        print(outcome.last_checkpoint)
    return 0


def run_train_image(args: argparse.Namespace) -> int:
    """`secad train-image`."""
    from secad.errors import InputError
    from secad.model.config import ImageEncoderConfig
    from secad.train.config import ImageTrainConfig, config_from_dict
    from secad.train.image_encoder import train_image_encoder
    from secad.train.weights import resolve_weights

    sections: dict[str, Any] = {}
    if args.config:
        try:
            sections = json.loads(Path(args.config).read_text())
        except FileNotFoundError as error:
            raise InputError(args.config, "no such config file") from error
        except (OSError, ValueError) as error:
            raise InputError(args.config, f"not a readable JSON config ({error})") from error
        if not isinstance(sections, dict) or set(sections) - {"image", "train"}:
            raise InputError(args.config, 'expected a JSON object with sections "image" and/or "train"')
    source = args.config or "config"
    image_config = config_from_dict(ImageEncoderConfig, sections.get("image", {}), source)
    values = {**sections.get("train", {}),
              **_overrides(args, {"epochs": "epochs", "steps": "steps", "batch_size": "batch_size", "seed": "seed"})}
    if args.epochs is not None:
        values["steps"] = None
    config = config_from_dict(ImageTrainConfig, values, source)
    if args.resume and args.steps is None and args.epochs is None:
        config = None  # the resumed run keeps its own length
    weights = resolve_weights(args.weights)
    if weights is None:
        raise SecadError("--weights: the image encoder learns the codes of trained voxel weights, not of none")
    outcome = train_image_encoder(
        args.data, args.renders, args.output, config, image_config, voxel_weights=weights, val=args.val,
        val_renders=args.val_renders, resume=args.resume, progress=not args.no_progress,
    )
    if os.environ.get("RANK", "0") == "0":
        print(outcome.last_checkpoint)
    return 0


def run_finetune(args: argparse.Namespace) -> int:
    """`secad finetune`."""
    from secad.data.dataset import read_shape
    from secad.model.config import ModelConfig
    from secad.train.config import FinetuneConfig, config_from_dict, load_config_file
    from secad.train.finetune import finetune_shape, save_finetuned

    sections = load_config_file(args.config) if args.config else {}
    values = {
        **sections.get("finetune", {}),
        **_overrides(
            args,
            {
                "steps": "steps",
                "points_per_step": "points_per_step",
                "precision": "precision",
                "impl": "impl",
                "seed": "seed",
                "weighting": "weighting",
            },
        ),
    }
    config = config_from_dict(FinetuneConfig, values, args.config or "config")
    try:
        config.weighting_for(pretrained=args.weights is not None)
    except SecadError as error:  # a config file's value: name the file
        raise SecadError(f"{args.config}: {error}" if args.config else str(error)) from error
    model_config = ModelConfig.from_dict(sections["model"]) if "model" in sections and not args.weights else None
    shape = read_shape(args.data, index=args.index, name=args.name)
    state = finetune_shape(shape, args.weights, config, progress=not args.no_progress, model_config=model_config)
    save_finetuned(state, args.output)
    metrics = ", ".join(f"{key} {value:.4f}" for key, value in state.metrics.items())
    print(f"{Path(args.output)}: {shape.name}, {state.steps} steps, {metrics}")
    return 0


def run_export_weights(args: argparse.Namespace) -> int:
    """`secad export-weights`."""
    from secad.train.image_encoder import export_image_weights, is_image_checkpoint
    from secad.train.weights import export_weights

    notes = {"source": Path(args.checkpoint).name}
    if is_image_checkpoint(args.checkpoint):
        summary = export_image_weights(args.checkpoint, args.output, notes=notes)
    else:
        summary = export_weights(args.checkpoint, args.output, args.dtype, notes=notes)
    print(
        f"{args.output}: step {summary['step']}, {summary['parameters']:,} parameters in {summary['storage_dtype']}, "
        f"{summary['bytes'] / 2**20:.1f} MiB"
        + (f", {summary['training_codes']:,} training codes" if summary.get("training_codes") else "")
    )
    return 0


def run_bench_step(args: argparse.Namespace) -> int:
    """`secad bench step`."""
    from secad.train.bench import PAPER_WIDTH, format_results, run_step_benchmark

    if args.rounds < 1 or any(value is not None and value < 1 for value in (args.width, args.threads)):
        raise SecadError("--rounds, --width and --threads must be positive")
    results, details = run_step_benchmark(
        include_pretrain=not args.skip_pretrain,
        weights=args.weights,
        shapes=args.shape,
        width=args.width or PAPER_WIDTH,
        authors_code=args.authors_code,
        rounds=args.rounds,
        threads=args.threads,
    )
    if args.json:
        print(json.dumps(results, indent=2))
        print(format_results({}, details), file=sys.stderr)
    else:
        print(format_results(results, details))
    return 0
