"""Seconds `secad.cad.refine.fitting.clean_ring` takes on section rings with long straight runs.

    python benchmarks/clean_ring_speed.py [--sides 1000,4000] [--repeats 3]

Each ring is a unit square with `sides` vertices along each side, jittered by 1e-7 (a section across a
finely tessellated flat face crosses one triangle edge after another), cleaned at an exact mesh's
tolerance (1e-5) down to its four corners; and a circle of 90 vertices at a scan's (resolution 0.01),
which must stay a circle's polygon. Prints the best of `repeats` runs per ring. Run it from two
checkouts (PYTHONPATH=OTHER/src) to compare.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from secad.cad.refine.config import RefineConfig
from secad.cad.refine.fitting import clean_ring


def square(per_side: int) -> np.ndarray:
    """A unit square's ring with `per_side` vertices along each side, jittered by 1e-7."""
    t = np.linspace(0.0, 1.0, per_side, endpoint=False)
    zero, one = np.zeros_like(t), np.ones_like(t)
    ring = np.vstack([np.c_[t, zero], np.c_[one, t], np.c_[1 - t, one], np.c_[zero, 1 - t]])
    return ring + np.random.default_rng(0).normal(0.0, 1e-7, ring.shape)


def best_seconds(ring: np.ndarray, tolerance: float, repeats: int) -> tuple[float, int]:
    """The fastest of `repeats` cleanings, and the vertices left."""
    best, left = float("inf"), 0
    for _ in range(repeats):
        started = time.perf_counter()
        left = len(clean_ring(ring, tolerance))
        best = min(best, time.perf_counter() - started)
    return best, left


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sides", default="1000,4000", help="vertices per side of the squares (default 1000,4000)")
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    for per_side in (int(value) for value in args.sides.split(",")):
        seconds, left = best_seconds(square(per_side), 1e-5, args.repeats)
        print(f"square of {4 * per_side} vertices: {seconds:.3f} s, {left} left")
    angles = np.linspace(0.0, 2 * np.pi, 90, endpoint=False)
    circle = 0.1 * np.stack([np.cos(angles), np.sin(angles)], axis=1)
    seconds, left = best_seconds(circle, RefineConfig().for_resolution(0.01).min_edge, args.repeats)
    print(f"circle of 90 vertices, radius 0.1, resolution 0.01: {seconds:.4f} s, {left} left")


if __name__ == "__main__":
    main()
