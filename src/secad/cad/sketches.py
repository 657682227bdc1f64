"""Per-cylinder sketch files: a PNG of the sketch SDF with the fitted curves, an SVG and a DXF of the
curves (sketch-plane coordinates in the program's units)."""

from __future__ import annotations

import io
import os
from typing import Any

import numpy as np

from secad.atomic import atomic_open, atomic_path
from secad.cad.curves import Curve, arc_angles, bspline_to_scipy, sample_curve, sample_loop

CURVE_COLOURS = {"line": "#d62728", "arc": "#1f77b4", "circle": "#1f77b4", "bspline": "#2ca02c"}


def write_png(
    path: str | os.PathLike[str],
    values: np.ndarray,
    extent: tuple[float, float, float, float],
    loops: list[dict[str, Any]],
    title: str,
) -> None:
    """The SDF (normalized units) as an image, its zero level, and the fitted curves on top."""
    # A Figure of its own, not pyplot's: no global figure manager or backend to set up per image.
    from matplotlib.collections import LineCollection
    from matplotlib.figure import Figure

    figure = Figure(figsize=(5, 5), dpi=100)
    axes = figure.subplots()
    limit = float(np.abs(values).max()) or 1.0
    axes.imshow(values, origin="lower", extent=extent, cmap="RdBu", vmin=-limit, vmax=limit)
    axes.contour(values, levels=[0.0], extent=extent, colors="black", linewidths=0.6, linestyles="dotted")
    # one collection per colour and one set of end points: a polygon of hundreds of curves is a few
    # artists, not two per curve, each drawn twice by the tight bounding box
    samples = [(curve["type"], sample_curve(curve)) for loop in loops for curve in loop["curves"]]
    for kind, colour in CURVE_COLOURS.items():
        paths = [points for curve_kind, points in samples if curve_kind == kind]
        if paths:
            axes.add_collection(LineCollection(paths, colors=colour, linewidths=1.6))
    if samples:
        ends = np.vstack([points[[0, -1]] for _, points in samples])
        axes.plot(ends[:, 0], ends[:, 1], "k.", markersize=3, linestyle="none")
    axes.set_title(title, fontsize=9)
    axes.set_aspect("equal")
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", bbox_inches="tight")
    with atomic_open(path, "wb") as handle:
        handle.write(buffer.getvalue())


def _svg_path(curves: list[Curve]) -> str:
    """An SVG path of a closed loop; y is flipped by the enclosing group."""
    commands: list[str] = []
    for curve in curves:
        if curve["type"] == "circle":
            cx, cy = curve["center"]
            r = curve["radius"]
            commands.append(f"M {cx + r:.6g} {cy:.6g} A {r:.6g} {r:.6g} 0 1 1 {cx - r:.6g} {cy:.6g}")
            commands.append(f"A {r:.6g} {r:.6g} 0 1 1 {cx + r:.6g} {cy:.6g}")
            continue
        start = sample_curve(curve, 2)[0]
        if not commands:
            commands.append(f"M {start[0]:.6g} {start[1]:.6g}")
        if curve["type"] == "line":
            commands.append(f"L {curve['end'][0]:.6g} {curve['end'][1]:.6g}")
        elif curve["type"] == "arc":
            _, radius, _, sweep = arc_angles(curve)
            large = int(abs(sweep) > np.pi)
            positive = int(sweep > 0)
            end = curve["end"]
            commands.append(f"A {radius:.6g} {radius:.6g} 0 {large} {positive} {end[0]:.6g} {end[1]:.6g}")
        else:
            points = sample_curve(curve, 32)[1:]
            commands.append("L " + " ".join(f"{x:.6g} {y:.6g}" for x, y in points))
    return " ".join(commands) + " Z"


def write_svg(path: str | os.PathLike[str], loops: list[dict[str, Any]]) -> None:
    """All loops of a sketch, filled with the even-odd rule (holes show as holes)."""
    points = np.vstack([sample_loop(loop["curves"], 16) for loop in loops])
    low, high = points.min(axis=0), points.max(axis=0)
    margin = 0.05 * float((high - low).max() or 1.0)
    low, high = low - margin, high + margin
    width, height = high - low
    stroke = 0.004 * float(max(width, height))
    paths = " ".join(_svg_path(loop["curves"]) for loop in loops)
    text = (
        '<?xml version="1.0" encoding="UTF-8"?>\n'
        f'<svg xmlns="http://www.w3.org/2000/svg" viewBox="{low[0]:.6g} {-high[1]:.6g} {width:.6g} {height:.6g}" '
        'width="512" height="512">\n'
        '  <g transform="scale(1,-1)">\n'
        f'    <path d="{paths}" fill="#9ecae1" fill-rule="evenodd" stroke="#08306b" stroke-width="{stroke:.6g}"/>\n'
        "  </g>\n</svg>\n"
    )
    with atomic_open(path, "w", encoding="utf-8") as handle:
        handle.write(text)


def write_dxf(path: str | os.PathLike[str], loops: list[dict[str, Any]]) -> None:
    """Lines, arcs, circles and splines on one layer per loop depth (LOOP_DEPTH_0, ...)."""
    import logging

    import ezdxf

    logging.getLogger("ezdxf").setLevel(logging.WARNING)  # it narrates every table it creates
    document = ezdxf.new("R2010")
    modelspace = document.modelspace()
    for loop in loops:
        layer = f"LOOP_DEPTH_{loop['depth']}"
        if layer not in document.layers:
            document.layers.add(layer, color=1 + loop["depth"] % 6)
        attributes = {"layer": layer}
        for curve in loop["curves"]:
            kind = curve["type"]
            if kind == "line":
                modelspace.add_line(tuple(curve["start"]), tuple(curve["end"]), dxfattribs=attributes)
            elif kind == "circle":
                modelspace.add_circle(tuple(curve["center"]), curve["radius"], dxfattribs=attributes)
            elif kind == "arc":
                center, radius, angle_start, sweep = arc_angles(curve)
                begin, finish = (angle_start, angle_start + sweep) if sweep > 0 else (angle_start + sweep, angle_start)
                modelspace.add_arc(tuple(center), radius, np.degrees(begin), np.degrees(finish), dxfattribs=attributes)
            else:
                knots, control, degree = bspline_to_scipy(curve)
                modelspace.add_open_spline(
                    [tuple(p) for p in control], degree=degree, knots=list(knots), dxfattribs=attributes
                )
    with atomic_path(path, suffix=".dxf") as temporary:
        document.saveas(temporary)


def curves_distance_image(
    loops: list[dict[str, Any]], size: int = 160
) -> tuple[np.ndarray, tuple[float, float, float, float]]:
    """A signed distance image of a sketch computed from its curves (negative in material), and its
    extent (x0, x1, y0, y1): what a sketch's PNG shows when there is no learned SDF that matches its
    curves (an edited or refined sketch)."""
    from matplotlib.path import Path as PolygonPath
    from scipy.spatial import cKDTree

    polygons = [sample_loop(loop["curves"], 48) for loop in loops]
    points = np.vstack(polygons)
    low, high = points.min(axis=0), points.max(axis=0)
    margin = 0.1 * float((high - low).max() or 1.0)
    low, side = low - margin, float((high - low).max()) + 2 * margin
    pixel = side / size
    steps = (np.arange(size) + 0.5) * pixel
    grid_x, grid_y = np.meshgrid(low[0] + steps, low[1] + steps)  # [row, col] = (y, x)
    queries = np.stack([grid_x.ravel(), grid_y.ravel()], axis=1)
    # the distance to the outline, to a tenth of a pixel: to points along every segment that far apart
    boundary = []
    for polygon in polygons:
        starts, ends = polygon, np.roll(polygon, -1, axis=0)
        counts = np.maximum(np.ceil(np.linalg.norm(ends - starts, axis=1) / (0.1 * pixel)), 1).astype(np.int64)
        segment = np.repeat(np.arange(len(starts)), counts)
        fraction = (np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)) / np.repeat(counts, counts)
        boundary.append(starts[segment] + fraction[:, None] * (ends - starts)[segment])
    distance, _ = cKDTree(np.vstack(boundary)).query(queries)
    containing = np.zeros(len(queries), dtype=np.int64)
    for polygon in polygons:
        containing += PolygonPath(polygon).contains_points(queries)
    # nested loops alternate material and hole, so a point is in material inside an odd number of loops
    sign = np.where(containing % 2 == 1, -1.0, 1.0)
    values = (sign * distance).reshape(size, size)
    return values, (float(low[0]), float(low[0] + side), float(low[1]), float(low[1] + side))
