"""Models of the real parts scored against the parts' exact designs, beside their scores against the input.

    python benchmarks/real_parts.py -o PARTS --designs DESIGNS
    secad bench quality PARTS -o OUT ...
    python benchmarks/against_designs.py OUT DESIGNS [--json FILE]

A fine or coarse STL is its design to within its chordal deviation, so a model's score against it is its
score against the design. A marching-cubes surface is the design only to within its grid: the design
itself scores well below 1 IoU against it, and a model that fits the staircase closer than the design
does is further from the part. Each row gives, for OUT/shapes/<part>_<tessellation>/model.step: the
model against the input (what the bench reports), the model against DESIGNS/<part>.step, and the input
against the design (how far the input is from the part: the floor of a marching-cubes input's scores).
All by `secad.eval.metrics.evaluate`, seeded as the bench is.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from secad.eval.metrics import evaluate


def design_of(folder: Path, designs: Path) -> Path | None:
    """DESIGNS/<part>.step for a bench folder named <part>_<tessellation>, or None."""
    part = folder.name.rsplit("_", 1)[0]
    path = designs / f"{part}.step"
    return path if path.exists() else None


def scores(folder: Path, design: Path) -> dict[str, Any]:
    """The model of one bench folder against its input and its design, and the input against the design."""
    report = json.loads((folder / "report.json").read_text())
    model, source = folder / "model.step", Path(report["input"])
    row: dict[str, Any] = {"shape": folder.name, "input": str(source)}
    row["model_vs_input"] = report.get("metrics")
    row["model_vs_design"] = evaluate(model, design) if model.exists() else None
    row["input_vs_design"] = evaluate(source, design)
    row["read_as"] = (report.get("preparation") or {}).get("input", "mesh")
    return row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("bench", type=Path, help="a `secad bench quality` output folder")
    parser.add_argument("designs", type=Path, help="the --designs folder of benchmarks/real_parts.py")
    parser.add_argument("--json", type=Path, default=None, help="also write every number here")
    args = parser.parse_args()
    rows = []
    for folder in sorted(p for p in (args.bench / "shapes").iterdir() if (p / "report.json").exists()):
        design = design_of(folder, args.designs)
        if design is not None:
            rows.append(scores(folder, design))
    if not rows:
        parser.error(f"no shape of {args.bench / 'shapes'} has a design in {args.designs}")

    def pair(metrics: dict[str, Any] | None) -> str:
        return "–, –" if not metrics else f"{metrics['iou']:.3f}, {metrics['cd']:.3f}"

    print("| shape | read as | model vs input: IoU, CD | model vs design: IoU, CD | input vs design: IoU, CD |")
    print("|---|---|---|---|---|")
    for row in rows:
        print(f"| {row['shape']} | {row['read_as']} | {pair(row['model_vs_input'])} | "
              f"{pair(row['model_vs_design'])} | {pair(row['input_vs_design'])} |")
    if args.json is not None:
        args.json.write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
