"""Coarse-then-fine sampling of the network's sketch SDFs against the exhaustive grid.

    python benchmarks/sketch_sampling.py MESH... [--steps 0] [--coarse-step 4] [--json OUT.json]

For each mesh, the shipped weights' proposal (or a fit of --steps fine-tune steps) gives one sketch
SDF per cylinder; each is sampled by `secad.cad.convert.sketch_grid`, once at every pixel of the
ConvertConfig grid and once with `coarse_step` and `grid_slope_factor`. Prints per mesh the pixels
whose sign differs (the contours come from the sign alone), the points the network was evaluated at
and the seconds of each, and the totals. Run it with nothing else on the machine for the seconds; the
signs and the counts do not depend on the load.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import numpy as np

from secad.cad.convert import sketch_grid
from secad.cad.convert_config import ConvertConfig
from secad.pipeline.options import RunOptions
from secad.pipeline.reconstruct import load_input
from secad.train.finetune import finetune_shape, shape_field
from secad.train.weights import resolve_weights


class Counted:
    """A sketch SDF that counts the points it is evaluated at."""

    def __init__(self, sketch_sdf) -> None:  # noqa: ANN001 - any SketchSDF
        self.sketch_sdf, self.points = sketch_sdf, 0

    def __call__(self, points: np.ndarray) -> np.ndarray:
        self.points += len(points)
        return self.sketch_sdf(points)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("meshes", nargs="+", type=Path)
    parser.add_argument("--steps", type=int, default=0, help="fine-tune steps before sampling (0: the proposal)")
    parser.add_argument("--coarse-step", type=int, default=ConvertConfig.grid_coarse_step)
    parser.add_argument("--json", type=Path, help="also write the per-mesh rows here")
    args = parser.parse_args()
    options = RunOptions(shape_timeout=None)
    config = dataclasses.replace(options.convert, grid_coarse_step=args.coarse_step)
    exhaustive = dataclasses.replace(options.convert, grid_coarse_step=1)
    fit = dataclasses.replace(options.finetune, steps=args.steps, weighting="balanced")
    weights = resolve_weights(options.weights)
    rows = []
    for path in args.meshes:
        field = shape_field(finetune_shape(load_input(path).shape, weights, fit))
        row = {"mesh": path.name, "sketches": 0, "differing_pixels": 0, "full_points": 0, "coarse_points": 0,
               "full_s": 0.0, "coarse_s": 0.0}  # fmt: skip
        for cylinder in field.cylinders:
            full_sdf, coarse_sdf = Counted(cylinder.sketch_sdf), Counted(cylinder.sketch_sdf)
            started = time.perf_counter()
            full = sketch_grid(full_sdf, cylinder.quaternion, cylinder.center, exhaustive)
            row["full_s"] += time.perf_counter() - started
            started = time.perf_counter()
            coarse = sketch_grid(coarse_sdf, cylinder.quaternion, cylinder.center, config)
            row["coarse_s"] += time.perf_counter() - started
            row["sketches"] += 1
            row["differing_pixels"] += int(((full.values < 0) != (coarse.values < 0)).sum())
            row["full_points"] += full_sdf.points
            row["coarse_points"] += coarse_sdf.points
        rows.append(row)
        print(
            f"{path.name}: {row['sketches']} sketches, {row['differing_pixels']} pixels of another sign, "
            f"points {row['coarse_points']} of {row['full_points']}, "
            f"{row['coarse_s']:.2f} s against {row['full_s']:.2f} s",
            flush=True,
        )
    total = {key: sum(row[key] for row in rows) for key in rows[0] if key != "mesh"}
    print(
        f"total: {len(rows)} meshes, {total['sketches']} sketches, {total['differing_pixels']} pixels of another "
        f"sign; points {total['coarse_points'] / max(total['full_points'], 1):.3f} of the full grid's; "
        f"{total['coarse_s']:.1f} s against {total['full_s']:.1f} s"
    )
    if args.json:
        args.json.write_text(json.dumps({"rows": rows, "total": total}, indent=1))


if __name__ == "__main__":
    main()
