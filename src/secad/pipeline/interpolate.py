"""`secad interpolate`: CAD models between two fine-tuned shapes (the paper's latent interpolation).

Every step interpolates A and B's states (`secad.train.interpolate.interpolate_states`: the latent code
and the fine-tuned head weights, linearly in t) and is converted like `secad convert` into
DIR/step_<k>/; DIR/strip.png shows the steps in a row with, under each, every cylinder's sketch (an
empty or flat cylinder shows as an empty panel: the adaptive number of primitives).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from secad import layout
from secad.atomic import atomic_directory, atomic_open
from secad.errors import SecadError
from secad.pipeline.options import RunOptions

PANEL_PIXELS = 250  # each panel of the strip is this many pixels square (2.5 in at 100 dpi)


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


def load_or_finetune(path: str | Path, options: RunOptions) -> Any:
    """The fine-tuned state of A or B: a state file as it is; a reconstruction folder's state; a mesh,
    STEP or point-cloud file prepared and fine-tuned first (with `options`' weights and fine-tune
    config)."""
    from secad.data.mesh import SUPPORTED_SUFFIXES
    from secad.train.finetune import load_finetuned

    path = Path(path)
    if path.is_dir():
        state = path / layout.STATE
        if not state.is_file():
            raise SecadError(f"{path}: holds no fine-tuned state ({layout.STATE}); reconstruct it again to get one")
        return load_finetuned(state)
    if path.suffix.lower() not in SUPPORTED_SUFFIXES:
        return load_finetuned(path)
    from secad.data.prepare import prepare_shape
    from secad.train.finetune import finetune_shape
    from secad.train.weights import resolve_weights

    return finetune_shape(prepare_shape(path), resolve_weights(options.weights), options.finetune, progress=False)


def interpolate(
    a_path: str | Path,
    b_path: str | Path,
    out_dir: str | Path,
    *,
    steps: int = 5,
    options: RunOptions | None = None,
) -> dict[str, Any]:
    """Convert `steps` states from A (t = 0) to B (t = 1) into out_dir/step_<k>/ and draw
    out_dir/strip.png; out_dir appears whole once everything is written. Returns the summary that
    is also out_dir/interpolation.json. A and B are fine-tuned state files, reconstruction folders, or
    meshes (any format `secad prepare` reads), which are fine-tuned first with `options`."""
    from secad.pipeline.reconstruct import conversion, write_conversion
    from secad.train.interpolate import interpolate_states

    if steps < 2:
        raise SecadError(f"--steps {steps}: at least 2 (A and B)")
    options = options or RunOptions()
    a = load_or_finetune(a_path, options)
    b = load_or_finetune(b_path, options)
    ts = [k / (steps - 1) for k in range(steps)]
    summary: dict[str, Any] = {"a": str(a_path), "b": str(b_path), "steps": []}
    results = []
    with atomic_directory(out_dir) as folder:
        for k, t in enumerate(ts):
            state = interpolate_states(a, b, t)
            result, _ = conversion(state, options)  # between two inputs there is no input to refine against
            step_folder = layout.interpolation_step(k)
            extra = {"t": t, "a": str(a_path), "b": str(b_path)}
            report = write_conversion(result, folder / step_folder, options, state=state, report_extra=extra)
            results.append(result)
            summary["steps"].append({"t": t, "folder": step_folder, "num_primitives": report["num_primitives"],
                                     "valid": report["valid"], "cylinders": report["cylinders"]})
        columns, rows = write_strip(folder / layout.INTERPOLATION_STRIP, results, ts)
        summary["strip"] = {"file": layout.INTERPOLATION_STRIP, "columns": columns, "rows": rows}
        with atomic_open(folder / layout.INTERPOLATION_JSON, "w", encoding="utf-8") as handle:
            json.dump(summary, handle, indent=1)
            handle.write("\n")
    return summary
