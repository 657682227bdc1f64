"""Coarsely tessellated designs: the arc tolerances measured on the input against the configured ones.

    python benchmarks/coarse_tessellation.py OUT [--programs DIR] [--skip 50] [--count 16] [--parts PART_DIR]

Each designer program of DIR (the val designs' build123d programs, sorted; the first --skip are the
quality bench's shapes and are left out) that draws an arc or a circle and builds with this build123d
is tessellated as a quick STL export would be (chordal deviation 1 % of the part's largest extent,
0.5 rad), and reconstructed twice: with the defaults, whose arc tolerances grow to the tessellation
measured on the input (`RefineConfig.for_tessellation`), and with those tolerances fixed at their
configured values (`sagitta_margin` and `turn_margin` 0). Both models are scored against the exact
design. --parts adds the coarse parts of benchmarks/real_parts.py (PART_DIR/<part>_coarse.stl beside
PART_DIR/<part>.step, as `real_parts.py -o PART_DIR --designs PART_DIR --tessellations coarse` writes).

The designer programs were written for build123d < 0.11: their OCP imports (used only by B-spline
edges) are dropped, and a program that does not build is skipped.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import numpy as np
import trimesh

PROGRAMS = Path(__file__).resolve().parents[2] / "shared" / "data" / "f360" / "val_programs"


def design_part(path: Path):  # noqa: ANN201 (a build123d Part)
    """The part a designer program builds, or None when it does not build here."""
    source = "\n".join(line for line in path.read_text().splitlines() if not line.startswith("from OCP"))
    namespace: dict = {}
    try:
        exec(compile(source, str(path), "exec"), namespace)  # noqa: S102 (a trusted data set's program)
        return namespace["build"]()
    except Exception:
        return None


def coarse_mesh(part) -> trimesh.Trimesh:  # noqa: ANN001
    """The part tessellated at 1 % of its largest extent and 0.5 rad."""
    box = part.bounding_box()
    extent = max(box.size.X, box.size.Y, box.size.Z)
    vertices, faces = part.tessellate(0.01 * extent, 0.5)
    return trimesh.Trimesh(np.array([[v.X, v.Y, v.Z] for v in vertices]), np.array(faces), process=True)


def write_designs(out: Path, programs: Path, skip: int, count: int) -> list[tuple[Path, Path]]:
    """(coarse STL, exact STEP) of the first `count` buildable programs with arcs after the first `skip`."""
    from build123d import export_step

    pairs = []
    for path in sorted(programs.glob("*.py"))[skip:]:
        if len(pairs) == count:
            break
        if "CenterArc" not in path.read_text() and "Circle" not in path.read_text():
            continue
        part = design_part(path)
        if part is None:
            continue
        stl, step = out / f"{path.stem}_coarse.stl", out / f"{path.stem}.step"
        coarse_mesh(part).export(stl)
        export_step(part, str(step))
        pairs.append((stl, step))
    return pairs


def curve_kinds(folder: Path) -> dict[str, int]:
    """How many curves of each kind program.json has."""
    kinds: dict[str, int] = {}
    for cylinder in json.loads((folder / "program.json").read_text())["cylinders"]:
        for loop in cylinder["loops"]:
            for curve in loop["curves"]:
                kinds[curve["type"]] = kinds.get(curve["type"], 0) + 1
    return kinds


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("out", type=Path)
    parser.add_argument("--programs", type=Path, default=PROGRAMS)
    parser.add_argument("--skip", type=int, default=50, help="programs left out first (the bench's; default 50)")
    parser.add_argument("--count", type=int, default=16)
    parser.add_argument("--parts", type=Path, help="a folder of real_parts.py's coarse parts and designs")
    args = parser.parse_args()

    from secad.cad.refine.config import RefineConfig
    from secad.eval.metrics import evaluate
    from secad.pipeline.options import RunOptions
    from secad.pipeline.reconstruct import reconstruct

    args.out.mkdir(parents=True, exist_ok=True)
    pairs = write_designs(args.out, args.programs, args.skip, args.count)
    if args.parts is not None:
        pairs += [
            (stl, stl.with_name(stl.name.replace("_coarse.stl", ".step")))
            for stl in sorted(args.parts.glob("*_coarse.stl"))
        ]
    variants = {"measured": RefineConfig(), "fixed": RefineConfig(sagitta_margin=0.0, turn_margin=0.0)}
    print("| shape | measured sagitta | variant | CD | IoU vs design | valid | curves | s |")
    print("|---|---|---|---|---|---|---|---|")
    totals = {name: [] for name in variants}
    for stl, step in pairs:
        for name, refine in variants.items():
            out = args.out / name / stl.stem
            started = time.perf_counter()
            report = reconstruct(stl, out, dataclasses.replace(RunOptions(), refine=refine))
            seconds = time.perf_counter() - started
            metrics = evaluate(out, step)
            totals[name].append(metrics)
            sagitta = report["refinement"]["tessellation"]["measured_sagitta"]
            kinds = ", ".join(f"{count} {kind}" for kind, count in sorted(curve_kinds(out).items()))
            print(
                f"| {stl.stem} | {sagitta:.1e} | {name} | {metrics['cd']:.4f} | {metrics['iou']:.4f} | "
                f"{metrics['valid']} | {kinds} | {seconds:.0f} |",
                flush=True,
            )
    for name, rows in totals.items():
        ious = [m["iou"] for m in rows if m["valid"]]
        cds = [m["cd"] for m in rows if m["valid"]]
        print(
            f"{name}: {len(rows)} shapes, mean CD {np.mean(cds):.4f}, mean IoU vs design {np.mean(ious):.4f}, "
            f"worst IoU {min(ious):.4f}, valid {sum(bool(m['valid']) for m in rows)}/{len(rows)}"
        )


if __name__ == "__main__":
    main()
