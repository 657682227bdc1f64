"""Does the bf16 fast path fine-tune as well as fp32? The same val shapes fine-tuned both ways.

    python benchmarks/precision_quality.py [--indices 60 75 90] [--steps N] [--threads 1]

Each mesh of the shared val split (sorted by name; the first 50 are the quality benchmark, so the
defaults lie beyond them) is prepared with `secad prepare`'s defaults and fine-tuned from the shipped
weights with the defaults (`FinetuneConfig`: 300 steps, guarded weighting, seed 0), once with
precision bf16 (the default) and once with fp32, both on the fast path. Printed per shape and
precision: the IoU on all the shape's samples (evaluated in fp32, as the fine-tuner reports it),
both candidate fits' IoUs, the final loss and the wall time.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import torch

from secad.data.prepare import prepare_shape
from secad.train.config import FinetuneConfig
from secad.train.finetune import finetune_shape
from secad.train.weights import shipped_weights_path

VAL = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "f360" / "val"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--val", type=Path, default=VAL, help="folder of val meshes (default: ../shared/data/f360/val)")
    parser.add_argument("--indices", type=int, nargs="+", default=[60, 75, 90])
    parser.add_argument("--steps", type=int, help="fine-tune steps (default: FinetuneConfig's)")
    parser.add_argument("--precisions", nargs="+", default=["bf16", "fp32"], choices=["bf16", "fp32"])
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    meshes = sorted(args.val.glob("*.ply"))
    print("shape | precision | IoU | IoU balanced | IoU reweighted | kept | loss | s")
    for index in args.indices:
        shape = prepare_shape(meshes[index])
        for precision in args.precisions:
            config = FinetuneConfig(steps=args.steps, precision=precision)
            start = time.perf_counter()
            state = finetune_shape(shape, shipped_weights_path(), config, progress=False)
            seconds = time.perf_counter() - start
            m = state.metrics
            kept = "reweighted" if m.get("reweighted", 1.0) else "balanced"
            print(
                f"{shape.name} | {precision} | {m['iou']:.4f} | {m.get('iou_balanced', float('nan')):.4f} | "
                f"{m.get('iou_reweighted', float('nan')):.4f} | {kept} | {m['loss']:.4f} | {seconds:.0f}",
                flush=True,
            )


if __name__ == "__main__":
    main()
