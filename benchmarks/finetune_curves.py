"""IoU of a fine-tune along the way, for choosing fine-tune settings (benchmarks/results/model.md).

    python benchmarks/finetune_curves.py DATA.h5 --index 60 [--weights CKPT|none] [--lr 1e-4]
        [--steps 1500] [--inside-fraction 0.5|none] [--threads 1]

Prints one JSON line: the shape, the settings, the IoU on all of the shape's samples after 100, 250,
500, 1,000, ... steps, the final loss and the seconds taken.
"""

from __future__ import annotations

import argparse
import json
import time

import torch

from secad.data.dataset import read_shape
from secad.train.config import FinetuneConfig
from secad.train.finetune import finetune_shape
from secad.train.weights import resolve_weights

MARKS = (100, 250, 500, 1000, 1500, 2000, 3000, 4000, 6000, 8000, 12000)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("data", help="prepared dataset (HDF5 from `secad prepare`)")
    parser.add_argument("--index", type=int, required=True, help="entry of the dataset")
    parser.add_argument("--weights", default="none", help="pre-trained weights, or 'none' (default)")
    parser.add_argument("--lr", type=float, default=1e-4)
    parser.add_argument("--steps", type=int, default=1500)
    parser.add_argument("--inside-fraction", default="0.5", help="share of inside points per step, or 'none'")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    inside_fraction = None if args.inside_fraction == "none" else float(args.inside_fraction)
    config = FinetuneConfig(
        steps=args.steps,
        learning_rate=args.lr,
        inside_fraction=inside_fraction,
        record_iou_at=tuple(mark for mark in MARKS if mark <= args.steps),
    )
    shape = read_shape(args.data, index=args.index)
    started = time.perf_counter()
    state = finetune_shape(shape, resolve_weights(args.weights), config, progress=False)
    print(
        json.dumps(
            {
                "shape": shape.name,
                "weights": args.weights,
                "lr": args.lr,
                "inside_fraction": inside_fraction,
                **{key: round(value, 3) for key, value in state.metrics.items()},
                "seconds": round(time.perf_counter() - started),
            }
        )
    )


if __name__ == "__main__":
    main()
