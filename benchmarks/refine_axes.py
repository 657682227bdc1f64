"""The refinement's candidate extrusion axes of each mesh, and how much of its surface each explains.

    python benchmarks/refine_axes.py MESH... [--rulings]

Prints one line per mesh: each axis that `secad.cad.refine.axes.candidate_axes` keeps (its normal and
the share of the surface that is cap or wall to it) and, with --rulings, the directions the rulings
of its curved faces give with their turning. Run it from two checkouts (PYTHONPATH=OTHER/src) and diff
the output to see which shapes a change of the axes reaches.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from secad.cad.refine.axes import candidate_axes
from secad.cad.refine.config import RefineConfig
from secad.cad.refine.surface import MeshSurface
from secad.data.geometry import normalization
from secad.data.mesh import load_mesh


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("meshes", nargs="+", type=Path)
    parser.add_argument("--rulings", action="store_true", help="also print the ruling directions")
    args = parser.parse_args()
    config = RefineConfig()
    for path in args.meshes:
        mesh = load_mesh(path)
        center, scale = normalization(mesh)
        surface = MeshSurface.from_input(mesh, center, scale)
        axes = candidate_axes(surface, config)
        print(path.name, [(np.round(axis.normal, 3).tolist(), round(axis.explained, 3)) for axis in axes])
        if args.rulings and hasattr(surface, "ruling_directions"):  # a checkout from before the rulings has none
            arguments = [config.direction_cluster_degrees, config.corner_degrees, config.ruling_directions]
            try:
                rulings = surface.ruling_directions(*arguments, config.bent_edge_degrees, config.arc_chord_ratio)
            except TypeError:  # a checkout from before the chords of curves were told apart
                rulings = surface.ruling_directions(*arguments)
            print("  rulings", [(np.round(r.direction, 3).tolist(), round(r.turning, 3)) for r in rulings])


if __name__ == "__main__":
    main()
