"""The refinement stage's quality and time per shape, by the paper's protocol, against the inputs.

    python benchmarks/refine_quality.py MESH... [--programs DIR] [--manifest CSV] [-o OUT_DIR]
    python benchmarks/refine_quality.py --list FILE ...      (one mesh path a line)

Each mesh is normalized as `secad prepare` does; its proposal is DIR/<name>/program.json (a normalized
program, as `secad reconstruct --normalized` writes it) or, without --programs or when that file is
missing, an empty one (the refinement on its own). The refined program is built, written as STEP and
evaluated (CD, ECD, NC, #P, IoU, valid: secad.eval.metrics), and so is the proposal when there is one.
Prints one line per shape and the means (and medians of CD) per complexity group of the manifest and
overall; OUT_DIR gets results.jsonl (every number and the refinement's report) and the models.
Every mesh is read as a mesh (`MeshSurface`), also one that `secad reconstruct` reads as the points of
its surface (marching cubes: `secad.data.scan.samples_its_surface`).

The metric floor: `--floor` evaluates each input against a re-triangulated copy of itself instead (a
perfect reconstruction's score under the protocol's 8,192 random surface samples), to read the
refinement's figures against.
"""

from __future__ import annotations

import argparse
import csv
import json
import statistics
import time
from pathlib import Path
from typing import Any

import numpy as np
import trimesh

from secad.cad import exporters
from secad.cad.program import load_program
from secad.cad.refine.config import RefineConfig
from secad.cad.refine.refine import refine_program
from secad.cad.refine.surface import MeshSurface
from secad.cad.solid import build_solid
from secad.data.geometry import normalization
from secad.data.mesh import load_mesh
from secad.eval.metrics import evaluate

MANIFEST = Path(__file__).resolve().parents[2] / "shared" / "data" / "f360" / "manifest.csv"


def empty_program(center: np.ndarray, scale: float) -> dict[str, Any]:
    return {
        "format": "secad-program",
        "version": 1,
        "units": "normalized",
        "normalization": {"center": [float(v) for v in center], "scale": float(scale)},
        "cylinders": [],
        "boolean": "union",
    }


def evaluate_program(program: dict[str, Any], mesh_path: Path, folder: Path) -> dict[str, Any]:
    built = build_solid(program)
    if built.shape is None:
        return {"valid": False, "error": "no solid"}
    folder.mkdir(parents=True, exist_ok=True)
    step = folder / "model.step"
    exporters.write_step(built.shape, step)
    return evaluate(step, mesh_path, program=program, pred_normalized=True)


def run_shape(mesh_path: Path, programs: Path | None, out: Path, config: RefineConfig) -> dict[str, Any]:
    name = mesh_path.stem
    mesh = load_mesh(mesh_path)
    center, scale = normalization(mesh)
    surface = MeshSurface.from_input(mesh, center, scale)
    proposal_path = programs / name / "program.json" if programs else None
    has_proposal = proposal_path is not None and proposal_path.is_file()
    proposal = load_program(proposal_path) if has_proposal else empty_program(center, scale)
    row: dict[str, Any] = {"name": name, "proposal": "network" if has_proposal else "empty"}
    if has_proposal and proposal["cylinders"]:
        row["before"] = evaluate_program(proposal, mesh_path, out / name / "proposal")
    started = time.perf_counter()
    result = refine_program(proposal, surface, config)
    row["refine_s"] = round(time.perf_counter() - started, 3)
    row["after"] = evaluate_program(result.program, mesh_path, out / name)
    row["report"] = result.report
    (out / name).mkdir(parents=True, exist_ok=True)
    (out / name / "program.json").write_text(json.dumps(result.program, indent=1))
    return row


def run_floor(mesh_path: Path) -> dict[str, Any]:
    mesh = load_mesh(mesh_path)
    vertices, faces = trimesh.remesh.subdivide(mesh.vertices, mesh.faces)
    return {"name": mesh_path.stem, "after": evaluate(trimesh.Trimesh(vertices, faces), mesh_path)}


def summarize(rows: list[dict[str, Any]], groups: dict[str, str], key: str) -> None:
    by_group: dict[str, list[dict[str, Any]]] = {}
    for row in rows:
        if isinstance(row.get(key), dict) and "cd" in row[key]:
            by_group.setdefault(groups.get(row["name"], "?"), []).append(row)
    everything = [row for members in by_group.values() for row in members]
    for label, members in [*sorted(by_group.items()), ("all", everything)]:
        if not members:
            continue
        metrics = [row[key] for row in members]
        cd = [m["cd"] for m in metrics]
        times = [row["refine_s"] for row in members if "refine_s" in row]
        parts = [
            f"{label:13s} n={len(members):3d}",
            f"CD {statistics.mean(cd):.3f} (median {statistics.median(cd):.3f})",
            f"ECD {statistics.mean(m['ecd'] for m in metrics):.3f}",
            f"NC {statistics.mean(m['nc'] for m in metrics):.3f}",
            f"IoU {statistics.mean(m['iou'] for m in metrics):.3f}",
            f"valid {sum(bool(m['valid']) for m in metrics)}/{len(metrics)}",
        ]
        primitives = [m["num_primitives"] for m in metrics if m.get("num_primitives") is not None]
        if primitives:
            parts.append(f"#P {statistics.mean(primitives):.2f}")
        if times:
            parts.append(f"time {statistics.mean(times):.2f} s (median {statistics.median(times):.2f})")
        print(f"[{key}] " + " | ".join(parts))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("meshes", nargs="*", type=Path)
    parser.add_argument("--list", type=Path, help="a file with one mesh path a line")
    parser.add_argument("--programs", type=Path, help="folder of <name>/program.json proposals")
    parser.add_argument("--manifest", type=Path, default=MANIFEST)
    parser.add_argument("-o", "--output", type=Path, default=Path("refine_quality"))
    parser.add_argument("--floor", action="store_true", help="score each input against itself re-triangulated")
    args = parser.parse_args()
    meshes = list(args.meshes)
    if args.list:
        meshes += [Path(line.strip()) for line in args.list.read_text().splitlines() if line.strip()]
    groups = {}
    if args.manifest.is_file():
        groups = {row["name"]: row["group"] for row in csv.DictReader(args.manifest.open())}
    import secad.cad.brep  # noqa: F401  (OpenCascade's import is not part of any shape's time)

    args.output.mkdir(parents=True, exist_ok=True)
    config = RefineConfig()
    rows = []
    with (args.output / "results.jsonl").open("w") as log:
        for mesh_path in meshes:
            try:
                row = run_floor(mesh_path) if args.floor else run_shape(mesh_path, args.programs, args.output, config)
            except Exception as error:  # a benchmark goes on past a failing shape and lists it
                row = {"name": mesh_path.stem, "error": f"{type(error).__name__}: {error}"}
            rows.append(row)
            log.write(json.dumps(row, default=str) + "\n")
            log.flush()
            after = row.get("after", {})
            before = row.get("before", {})
            text = " ".join(f"{k} {after[k]:.3f}" for k in ("cd", "ecd", "nc", "iou") if k in after)
            if "cd" in before:
                text += f" (proposal CD {before['cd']:.3f} IoU {before['iou']:.3f})"
            group = groups.get(row["name"], "?")
            print(f"{row['name']} {group} {text} {row.get('refine_s', '')} {row.get('error', '')}", flush=True)
    summarize(rows, groups, "after")
    if any("before" in row for row in rows):
        summarize(rows, groups, "before")


if __name__ == "__main__":
    main()
