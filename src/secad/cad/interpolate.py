"""`secad interpolate`: CAD models between two fine-tuned shapes (the paper's latent interpolation).

Every intermediate state interpolates, linearly in t, the latent code *and* the fine-tuned box and
sketch head weights of A and B (and their normalizations). Fine-tuning changes the heads per shape
(paper section 4.2), so a code of A decoded by B's heads is not A; interpolating the heads too makes
t = 0 exactly A's state and t = 1 exactly B's ((1 - t) a + t b is exact at both ends), and every step
in between a network of the same architecture. Each step is converted like `secad convert` into
DIR/step_<k>/, and DIR/strip.png shows the steps in a row with, under each, every cylinder's sketch
(an empty or flat cylinder shows as an empty panel: the adaptive number of primitives).
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import numpy as np

from secad.atomic import atomic_directory, atomic_open
from secad.errors import SecadError

PANEL_PIXELS = 250  # each panel of the strip is this many pixels square (2.5 in at 100 dpi)


def interpolate_states(a: Any, b: Any, t: float) -> Any:
    """The FinetunedState (1 - t) A + t B: code, head weights, normalization centre and scale."""
    import torch

    from secad.train.finetune import FinetunedState

    if a.model_config.to_dict() != b.model_config.to_dict():
        raise SecadError("the two states have different network configurations, so they cannot be interpolated")

    def mix(first: dict[str, torch.Tensor], second: dict[str, torch.Tensor], what: str) -> dict[str, torch.Tensor]:
        if first.keys() != second.keys():
            raise SecadError(f"the two states' {what} weights do not match")
        return {key: (1 - t) * first[key] + t * second[key] for key in first}

    assert isinstance(a, FinetunedState) and isinstance(b, FinetunedState)
    return FinetunedState(
        model_config=dataclasses.replace(a.model_config),
        latent=(1 - t) * a.latent + t * b.latent,
        box_head=mix(a.box_head, b.box_head, "box head"),
        sketch_heads=mix(a.sketch_heads, b.sketch_heads, "sketch head"),
        name=f"{a.name} to {b.name}, t={t:.3g}",
        center=(1 - t) * np.asarray(a.center) + t * np.asarray(b.center),
        scale=(1 - t) * float(a.scale) + t * float(b.scale),
    )


def write_strip(path: Path, results: list[Any], ts: list[float]) -> tuple[int, int]:
    """The strip image: one column per step, the solid on top and each cylinder's sketch under it.
    Returns (columns, rows); every panel is PANEL_PIXELS square."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from secad.cad import exporters
    from secad.cad.curves import sample_curve

    columns = len(results)
    cylinders = max(len(result.field.cylinders) for result in results)
    rows = 1 + cylinders
    inches = PANEL_PIXELS / 100
    figure = plt.figure(figsize=(columns * inches, rows * inches), dpi=100)
    try:
        meshes = []
        for result in results:
            meshes.append(exporters.tessellate(result.built.shape, 2e-3) if result.valid else None)
        corners = np.vstack([m.bounds for m in meshes if m is not None] or [np.array([[-0.5] * 3, [0.5] * 3])])
        low, high = corners.min(axis=0), corners.max(axis=0)
        middle, reach = (low + high) / 2, float((high - low).max()) / 2 or 0.5
        for column, (result, mesh, t) in enumerate(zip(results, meshes, ts, strict=True)):
            axes = figure.add_subplot(rows, columns, column + 1, projection="3d")
            if mesh is not None:
                axes.plot_trisurf(*mesh.vertices.T, triangles=mesh.faces, color="#9ecae1", linewidth=0.0, shade=True)
            for setter, centre in zip((axes.set_xlim, axes.set_ylim, axes.set_zlim), middle, strict=True):
                setter(centre - reach, centre + reach)
            axes.set_axis_off()
            axes.set_title(f"t = {t:.2f}, #P {result.num_primitives}" if mesh is not None else f"t = {t:.2f}: no solid",
                           fontsize=8)
            for index in range(cylinders):
                axes = figure.add_subplot(rows, columns, (index + 1) * columns + column + 1)
                axes.set_xticks([])
                axes.set_yticks([])
                grid = result.field_grids.get(index)
                sketch = result.sketches.get(index)
                if grid is not None and sketch is not None:
                    limit = float(np.abs(grid.values).max()) or 1.0
                    axes.imshow(grid.values, origin="lower", extent=grid.extent, cmap="RdBu", vmin=-limit, vmax=limit)
                    for loop in sketch.loops:
                        for curve in loop["curves"]:
                            points = sample_curve(curve)
                            axes.plot(points[:, 0], points[:, 1], color="black", linewidth=1.0)
                    axes.set_aspect("equal")
                    axes.set_title(f"cylinder {index}", fontsize=7)
                else:
                    axes.set_title(f"cylinder {index}: empty", fontsize=7)
        figure.subplots_adjust(left=0.01, right=0.99, bottom=0.01, top=0.95, wspace=0.05, hspace=0.2)
        with atomic_open(path, "wb") as handle:
            figure.savefig(handle, format="png", dpi=100)  # no tight box: the strip keeps its panel grid
    finally:
        plt.close(figure)
    return columns, rows


def load_or_finetune(path: str | Path, weights: str | Path | None = None, finetune_steps: int | None = None) -> Any:
    """A fine-tuned state file as it is; a mesh or STEP file is prepared and fine-tuned first (from
    `weights`; None: the default weights as in `secad reconstruct`, "none": the initialization)."""
    from secad.data.mesh import SUPPORTED_SUFFIXES
    from secad.train.finetune import load_finetuned

    path = Path(path)
    if path.suffix.lower() not in SUPPORTED_SUFFIXES:
        return load_finetuned(path)
    from secad.data.prepare import prepare_shape
    from secad.train.config import FinetuneConfig
    from secad.train.finetune import finetune_shape
    from secad.train.weights import resolve_weights

    config = FinetuneConfig() if finetune_steps is None else FinetuneConfig(steps=finetune_steps)
    return finetune_shape(prepare_shape(path), resolve_weights(weights), config, progress=False)


def interpolate(
    a_path: str | Path,
    b_path: str | Path,
    out_dir: str | Path,
    *,
    steps: int = 5,
    config: Any = None,
    weights: str | Path | None = None,
    finetune_steps: int | None = None,
) -> dict[str, Any]:
    """Convert `steps` states from A (t = 0) to B (t = 1) into out_dir/step_<k>/ and draw
    out_dir/strip.png; out_dir appears whole once everything is written. Returns the summary that
    is also out_dir/interpolation.json. A and B are fine-tuned state files, or meshes (any format
    `secad prepare` reads), which are fine-tuned first (from `weights`, for `finetune_steps`)."""
    from secad.cad.convert import ConvertConfig, convert_field, write_outputs
    from secad.train.finetune import shape_field

    if steps < 2:
        raise SecadError(f"--steps {steps}: at least 2 (A and B)")
    a = load_or_finetune(a_path, weights, finetune_steps)
    b = load_or_finetune(b_path, weights, finetune_steps)
    config = config or ConvertConfig()
    config = dataclasses.replace(config, eta=a.model_config.eta, phi=a.model_config.phi)
    ts = [k / (steps - 1) for k in range(steps)]
    summary: dict[str, Any] = {"a": str(a_path), "b": str(b_path), "steps": []}
    results = []
    with atomic_directory(out_dir) as folder:
        for k, t in enumerate(ts):
            result = convert_field(shape_field(interpolate_states(a, b, t)), config)
            report = write_outputs(result, folder / f"step_{k}", report_extra={"t": t, "a": str(a_path),
                                                                                "b": str(b_path)})
            results.append(result)
            summary["steps"].append({"t": t, "folder": f"step_{k}", "num_primitives": report["num_primitives"],
                                     "valid": report["valid"], "cylinders": report["cylinders"]})
        columns, rows = write_strip(folder / "strip.png", results, ts)
        summary["strip"] = {"file": "strip.png", "columns": columns, "rows": rows}
        with atomic_open(folder / "interpolation.json", "w", encoding="utf-8") as handle:
            json.dump(summary, handle, indent=1)
            handle.write("\n")
    return summary
