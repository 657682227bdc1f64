"""`secad bench image`: the single-view benchmark's command (secad.pipeline.image_bench)."""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path
from typing import Any

from secad.errors import SecadError
from secad.pipeline.commands import (
    add_conversion_options,
    add_finetune_options,
    add_limit_options,
    add_picture_options,
    run_options,
)


def register_bench(bench_subparsers: Any) -> None:
    """Add `secad bench image`."""
    from secad.pipeline.image_bench import ImageBenchConfig

    image_defaults = ImageBenchConfig()
    image = bench_subparsers.add_parser(
        "image",
        help="reconstruct pictures of meshes from viewpoints not used in training, beside their voxel input",
        description="For each of the first N meshes, render --views pictures from viewpoints drawn with --seed "
        "(the training renders use seed 0), reconstruct each as `secad reconstruct PICTURE` does, and score it "
        "against the mesh beside the same network on the mesh's voxels (no fine-tune, no refinement): "
        "DIR/results.csv and DIR/summary.md. Resumable.",
    )
    image.add_argument("data", nargs="+", help="mesh/STEP files or folders of them")
    image.add_argument("--n", type=int, default=image_defaults.n, help=f"number of meshes ({image_defaults.n})")
    image.add_argument("--views", type=int, default=image_defaults.views,
                       help=f"pictures per mesh ({image_defaults.views})")
    image.add_argument("--seed", type=int, default=image_defaults.seed,
                       help=f"viewpoint seed ({image_defaults.seed})")
    image.add_argument("--workers", type=int, default=image_defaults.workers, help="shapes in parallel")
    image.add_argument("--image-weights", metavar="CKPT", help="image-encoder weights (default: the shipped ones)")
    image.add_argument("-o", "--output", type=Path, required=True, help="output folder")
    add_picture_options(image)
    add_conversion_options(image)
    add_finetune_options(image)
    add_limit_options(image)
    image.set_defaults(handler=run_bench_image)


def run_bench_image(args: argparse.Namespace) -> int:
    """`secad bench image`."""
    from secad import layout
    from secad.pipeline.image_bench import ImageBenchConfig, run_image_benchmark

    if args.n < 1 or args.workers < 1 or args.views < 1:
        raise SecadError("--n, --views and --workers must be at least 1")
    config = ImageBenchConfig(n=args.n, views=args.views, seed=args.seed, workers=args.workers,
                              options=run_options(args))
    command = "secad " + shlex.join(sys.argv[1:]) if sys.argv and Path(sys.argv[0]).name == "secad" else None
    rows = run_image_benchmark(args.data, args.output, config, command=command)
    failed = [row for row in rows if row.get("error")]
    print((args.output / layout.BENCH_SUMMARY).read_text(encoding="utf-8"))
    for row in failed:
        print(f"secad: {row['name']} failed: {row['error']}", file=sys.stderr)
    return 1 if len(failed) == len(rows) else 0
