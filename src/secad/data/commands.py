"""Sub-commands of the data stage: `secad prepare`, `secad render` and `secad bench prepare`."""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path


def _add_sampling_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--resolution", type=int, default=64, help="voxel grid size per axis (default 64)")
    parser.add_argument("--points", type=int, default=16384, help="occupancy samples per shape (default 16384)")
    parser.add_argument("--surface-points", type=int, default=8192,
                        help="surface samples with normals per shape (default 8192)")
    parser.add_argument("--seed", type=int, default=0, help="sampling seed (default 0)")
    parser.add_argument("--workers", type=int, default=1, help="parallel processes (default 1)")


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add `secad prepare`."""
    parser = subparsers.add_parser(
        "prepare",
        help="turn meshes or STEP files into the HDF5 dataset the network trains on",
        description="Normalize each shape, voxelize it conservatively and sample occupancy and surface "
        "points into one HDF5 file. Shapes that fail are listed and the run goes on.",
    )
    parser.add_argument("inputs", nargs="+", metavar="INPUT",
                        help="mesh files (OBJ, STL, PLY, OFF, GLB, GLTF, STEP) or folders of them")
    parser.add_argument("-o", "--output", required=True, metavar="OUT.h5", help="the HDF5 file to write")
    _add_sampling_options(parser)
    parser.add_argument("--manifest", metavar="CSV", help="keep only the inputs this manifest lists for --split")
    parser.add_argument("--split", default="train", help="manifest split to keep (default train)")
    parser.add_argument("--resume", action="store_true", help="continue an interrupted run")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.set_defaults(handler=run_prepare)

    render = subparsers.add_parser(
        "render",
        help="render meshes as shaded grey pictures, for training and testing the image encoder",
        description="Render each mesh, normalized as `secad prepare` normalizes it, as grey PNG images on a "
        "white background from viewpoints drawn over the upper hemisphere with randomized light and shading. "
        "Each shape gets DIR/<name>/view_KK.png and cameras.json (the cameras, lights and normalization).",
    )
    render.add_argument("inputs", nargs="+", metavar="MESH", help="mesh or STEP files, or folders of them")
    render.add_argument("-o", "--output", required=True, metavar="DIR", help="folder of renders to write")
    render.add_argument("--views", type=int, help="viewpoints per mesh (default 8)")
    render.add_argument("--size", type=int, help="pixels per side (default 128)")
    render.add_argument("--seed", type=int, help="viewpoint and shading seed (default 0); another seed draws "
                                                  "viewpoints the encoder was not trained on")
    render.add_argument("--workers", type=int, default=1, help="parallel processes (default 1)")
    render.add_argument("--resume", action="store_true", help="continue an interrupted run")
    render.add_argument("--no-progress", action="store_true", help="no progress bar")
    render.set_defaults(handler=run_render)


def register_bench(subparsers: argparse._SubParsersAction) -> None:
    """Add `secad bench prepare`."""
    parser = subparsers.add_parser("prepare", help="meshes per second of `secad prepare`")
    parser.add_argument("inputs", nargs="+", metavar="INPUT", help="meshes or folders of them to prepare")
    _add_sampling_options(parser)
    parser.add_argument("--json", action="store_true", help="print the result as JSON")
    parser.set_defaults(handler=run_bench_prepare)


def _config(args: argparse.Namespace):  # noqa: ANN202
    from secad.data.prepare import PrepareConfig

    return PrepareConfig(resolution=args.resolution, points=args.points,
                         surface_points=args.surface_points, seed=args.seed)


def run_prepare(args: argparse.Namespace) -> int:
    """`secad prepare`: meshes into one HDF5 dataset."""
    from secad.data.prepare import prepare_dataset

    summary = prepare_dataset(
        args.inputs, args.output, _config(args), workers=args.workers, resume=args.resume,
        manifest=args.manifest, split=args.split if args.manifest else None,
        progress=not args.no_progress,
    )
    resumed = f", {summary.skipped} from the interrupted run" if summary.skipped else ""
    print(f"{summary.output}: {summary.done} shapes{resumed}, {len(summary.failed)} failed")
    for name, reason in summary.failed:
        print(f"  failed {name}: {reason}")
    return 0


def run_render(args: argparse.Namespace) -> int:
    """`secad render`: meshes into a folder of grey renders; 1 when any mesh could not be rendered."""
    from secad.data.render import RenderConfig, render_meshes

    chosen = {name: getattr(args, name) for name in ("views", "size", "seed") if getattr(args, name) is not None}
    summary = render_meshes(args.inputs, args.output, RenderConfig(**chosen), workers=args.workers,
                            resume=args.resume, progress=not args.no_progress)
    resumed = f", {summary.skipped} from the interrupted run" if summary.skipped else ""
    print(f"{summary.output}: {summary.done} shapes rendered{resumed}, {len(summary.failed)} failed")
    for name, reason in summary.failed:
        print(f"  failed {name}: {reason}")
    return 1 if summary.failed else 0


def run_bench_prepare(args: argparse.Namespace) -> int:
    """`secad bench prepare`: meshes per second of preparation."""
    from secad.data.prepare import prepare_dataset

    with tempfile.TemporaryDirectory() as folder:
        start = time.perf_counter()
        summary = prepare_dataset(args.inputs, Path(folder) / "bench.h5", _config(args),
                                  workers=args.workers, progress=False)
        seconds = time.perf_counter() - start
    shapes = summary.done + len(summary.failed)
    result = {
        "shapes": shapes,
        "failed": len(summary.failed),
        "seconds": round(seconds, 2),
        "meshes_per_second": round(shapes / seconds, 3),
        "workers": args.workers,
        "resolution": args.resolution,
        "points": args.points,
        "surface_points": args.surface_points,
    }
    if args.json:
        print(json.dumps(result))
    else:
        print(f"prepare: {shapes} meshes in {seconds:.1f} s = {result['meshes_per_second']:.2f} meshes/s "
              f"({args.workers} workers, {len(summary.failed)} failed)")
    return 0
