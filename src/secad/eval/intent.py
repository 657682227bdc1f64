"""`secad bench intent`: how close our programs are to the ones the designers wrote.

The Fusion 360 designs come with the designer's own build123d program (one `<name>.py` per shape).
A reconstruction can fit the surface to the micrometre and still not be the part the designer drew:
other dimensions, other extrusions, arcs where they had lines. This module compares the two programs
on what a designer types, per shape:

- dimensions: line lengths, arc and circle radii, extrusion depths. Recall is the share of the
  designer's distinct dimensions that one of ours equals, precision the share of ours that equal one
  of the designer's, each at two tolerances relative to the part's largest extent (RELATIVE_TOLERANCES);
- extrusions: how many extrude operations each program has;
- curves: lines, arcs, circles and splines, per shape and per profile;
- patterns: PolarLocations, GridLocations and HexLocations, and Locations with several positions.

The designer's programs are read with `ast` and never run: they were written for build123d < 0.11,
and reading is all a comparison needs. The part's largest extent is the input mesh's (its bounding
box's largest side, the `scale` that every program.json records in `normalization`): it is measured
on the input, the same for both programs, whereas the designer's own geometry would have to be built
(sketch planes, booleans) to give one. The comparison is the standard library's alone; trimesh is
imported only to measure the input mesh of a program.json that records no scale.
"""

from __future__ import annotations

import csv
import shlex
import statistics
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from secad import layout
from secad.atomic import atomic_open
from secad.errors import InputError
from secad.eval.program_summary import Dimension, ProgramSummary, read_designer_program, read_our_program

INTENT_CSV = "intent.csv"
INTENT_MD = "intent.md"

# Dimensions match when they differ by at most this share of the part's largest extent: 1e-6 is a
# value typed the same, 1e-4 a value within a tenth of a millimetre on a 1 m part. program.json keeps
# lengths to a step between 1e-6 and 1e-5 of the extent (secad.cad.program.length_decimals) unless a
# few more decimals write them exactly (a typed value), so at 1e-6 a fitted value that the rounding
# moved by more than the tolerance misses.
RELATIVE_TOLERANCES = (1e-6, 1e-4)
CURVE_KINDS = ("line", "arc", "circle", "spline")
# Folders beside the shapes of a bench or batch folder that hold no shape.
NOT_SHAPES = frozenset({layout.REPORT_ASSETS, layout.SKETCHES})


# --- Comparison -------------------------------------------------------------------------------------


def distinct(dimensions: Iterable[Dimension], tolerance: float) -> list[Dimension]:
    """The dimensions with values equal within `tolerance` merged into one (accepting what any of
    them accepts); values not above the tolerance (a zero-length line) are no dimension at all."""
    merged: list[Dimension] = []
    for dimension in sorted(dimensions, key=lambda d: d.value):
        if dimension.value <= tolerance:
            continue
        if merged and dimension.value - merged[-1].value <= tolerance:
            last = merged[-1]
            merged[-1] = Dimension(last.value, tuple(sorted({*last.accepted, *dimension.accepted})))
        else:
            merged.append(dimension)
    return merged


def matches(dimension: Dimension, others: Sequence[Dimension], tolerance: float) -> bool:
    """Whether a value `dimension` accepts is within `tolerance` of a value one of `others` accepts."""
    return any(abs(a - b) <= tolerance for other in others for a in dimension.accepted for b in other.accepted)


def matched_share(mine: Sequence[Dimension], theirs: Sequence[Dimension], tolerance: float) -> float | None:
    """The share of `mine` (distinct) that one of `theirs` matches; None when there are none of mine."""
    if not mine:
        return None
    return sum(matches(dimension, theirs, tolerance) for dimension in mine) / len(mine)


def per_profile(summary: ProgramSummary, kind: str) -> float | None:
    """Curves of one kind per profile."""
    return summary.curves[kind] / summary.profiles if summary.profiles else None


def tolerance_label(relative: float) -> str:
    """A relative tolerance as a column suffix: 1e-06 -> '1e-6'."""
    mantissa, exponent = f"{relative:.0e}".split("e")
    return f"{mantissa}e{int(exponent)}"


def compare(name: str, ours: ProgramSummary, designer: ProgramSummary, extent: float) -> dict[str, Any]:
    """One intent.csv row: the two programs compared at every tolerance of RELATIVE_TOLERANCES."""
    row: dict[str, Any] = {"name": name, "extent": extent}
    for relative in RELATIVE_TOLERANCES:
        tolerance = relative * extent
        label = tolerance_label(relative)
        theirs, mine = distinct(designer.dimensions, tolerance), distinct(ours.dimensions, tolerance)
        row[f"designer_dimensions_{label}"] = len(theirs)
        row[f"ours_dimensions_{label}"] = len(mine)
        row[f"recall_{label}"] = matched_share(theirs, mine, tolerance)
        row[f"precision_{label}"] = matched_share(mine, theirs, tolerance)
    row["ours_extrusions"] = ours.extrusions
    row["designer_extrusions"] = designer.extrusions
    row["extrusions_equal"] = ours.extrusions == designer.extrusions
    for side, summary in (("ours", ours), ("designer", designer)):
        row[f"{side}_profiles"] = summary.profiles
        for kind in CURVE_KINDS:
            row[f"{side}_{kind}s"] = summary.curves[kind]
            row[f"{side}_{kind}s_per_profile"] = per_profile(summary, kind)
        row[f"{side}_patterns"] = summary.patterns
    row["ours_sketches"] = ours.sketches
    row["ours_constrained_sketches"] = ours.constrained_sketches
    return row


def csv_columns() -> list[str]:
    """intent.csv's columns, in the order `compare` fills them, then the model folder."""
    columns = ["name", "extent"]
    for relative in RELATIVE_TOLERANCES:
        label = tolerance_label(relative)
        columns += [f"designer_dimensions_{label}", f"ours_dimensions_{label}", f"recall_{label}", f"precision_{label}"]
    columns += ["ours_extrusions", "designer_extrusions", "extrusions_equal"]
    for side in ("ours", "designer"):
        columns.append(f"{side}_profiles")
        for kind in CURVE_KINDS:
            columns += [f"{side}_{kind}s", f"{side}_{kind}s_per_profile"]
        columns.append(f"{side}_patterns")
    return [*columns, "ours_sketches", "ours_constrained_sketches", "folder"]


# --- Finding the shapes -----------------------------------------------------------------------------


@dataclass(frozen=True)
class ShapeFolder:
    """A model folder and the shape's name, which names the designer's program."""

    name: str
    folder: Path


def shape_name(folder: Path) -> str:
    """The shape a model folder reconstructs: report.json's name, else the folder's own name."""
    name = (layout.read_report(folder) or {}).get("name")
    return name if isinstance(name, str) and name else folder.name


def model_folders(folders: Sequence[Path]) -> tuple[list[ShapeFolder], list[str]]:
    """The model folders among `folders`: each is a model folder (it has program.json), a bench
    folder (its shapes/ holds model folders) or a batch folder (model folders inside). A shape of a
    bench or batch without program.json (it failed) is skipped with a note; an explicit folder that
    is none of these is an InputError."""
    found: list[ShapeFolder] = []
    notes: list[str] = []
    for folder in folders:
        folder = Path(folder)
        if not folder.is_dir():
            raise InputError(folder, "no such folder")
        if (folder / layout.PROGRAM_JSON).exists():
            found.append(ShapeFolder(shape_name(folder), folder))
            continue
        parent = folder / layout.BENCH_SHAPES if (folder / layout.BENCH_SHAPES).is_dir() else folder
        children = sorted(
            child
            for child in parent.iterdir()
            if child.is_dir() and not child.name.startswith(".") and child.name not in NOT_SHAPES
        )
        inside = [child for child in children if (child / layout.PROGRAM_JSON).exists()]
        if not inside:
            raise InputError(folder, f"not a model folder (no {layout.PROGRAM_JSON}), nor a bench or batch folder")
        for child in children:
            if child in inside:
                found.append(ShapeFolder(shape_name(child), child))
            elif (child / layout.REPORT_JSON).exists() or parent != folder:
                notes.append(f"{child.name}: skipped, no {layout.PROGRAM_JSON} in {child}")
    return found, notes


def measure(folders: Sequence[Path], programs: Path) -> tuple[list[dict[str, Any]], list[str]]:
    """intent.csv's rows for every shape under `folders` that has a designer program in `programs`,
    and a note for each shape skipped."""
    programs = Path(programs)
    if not programs.is_dir():
        raise InputError(programs, "no such folder of designer programs")
    shapes, notes = model_folders(folders)
    rows = []
    for shape in shapes:
        designer_path = programs / f"{shape.name}.py"
        if not designer_path.exists():
            notes.append(f"{shape.name}: skipped, no designer program {designer_path}")
            continue
        designer = read_designer_program(designer_path)
        ours, extent = read_our_program(shape.folder)
        row = compare(shape.name, ours, designer, extent)
        rows.append({**row, "folder": str(shape.folder)})
    return rows, notes


# --- Writing --------------------------------------------------------------------------------------


def mean_and_median(rows: Sequence[dict[str, Any]], key: str) -> tuple[float | None, float | None]:
    """The mean and median of a column over the rows that have a value in it."""
    values = [float(row[key]) for row in rows if row.get(key) is not None]
    if not values:
        return None, None
    return statistics.fmean(values), statistics.median(values)


def number(value: Any, digits: int = 3) -> str:
    """A table cell: blank for no value, yes/no for a flag, whole numbers as they are."""
    if value is None:
        return "–"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, int):
        return str(value)
    return f"{value:.{digits}f}"


def summary_rows(rows: Sequence[dict[str, Any]]) -> list[tuple[str, str, str]]:
    """The means-and-medians table of intent.md: (what, mean, median)."""
    table = []
    for relative in RELATIVE_TOLERANCES:
        label = tolerance_label(relative)
        for key, what in (("recall", "dimension recall"), ("precision", "dimension precision")):
            mean, median = mean_and_median(rows, f"{key}_{label}")
            table.append((f"{what}, within {label} × extent", number(mean), number(median)))
    for key, what in (
        ("designer_dimensions_1e-6", "designer's distinct dimensions"),
        ("ours_dimensions_1e-6", "our distinct dimensions"),
        ("designer_extrusions", "extrusions, designer"),
        ("ours_extrusions", "extrusions, ours"),
        ("designer_profiles", "profiles, designer"),
        ("ours_profiles", "profiles, ours"),
        ("designer_patterns", "patterns, designer"),
        ("ours_patterns", "patterns, ours"),
    ):
        mean, median = mean_and_median(rows, key)
        table.append((what, number(mean, 2), number(median, 2)))
    equal = sum(bool(row["extrusions_equal"]) for row in rows)
    table.append(("extrusions equal", f"{equal} of {len(rows)}", ""))
    sketches = [row for row in rows if row.get("ours_sketches") is not None]
    if sketches:
        constrained = sum(row["ours_constrained_sketches"] for row in sketches)
        total = sum(row["ours_sketches"] for row in sketches)
        table.append(("FreeCAD sketches fully constrained (0 DoF)", f"{constrained} of {total}", ""))
    return table


def curve_rows(rows: Sequence[dict[str, Any]]) -> list[tuple[str, ...]]:
    """The curve-kind table of intent.md: per kind, the mean count per shape and per profile."""
    table = []
    for kind in CURVE_KINDS:
        cells = [f"{kind}s"]
        for suffix in ("s", "s_per_profile"):
            for side in ("designer", "ours"):
                mean, _ = mean_and_median(rows, f"{side}_{kind}{suffix}")
                cells.append(number(mean, 2))
        table.append(tuple(cells))
    return table


def markdown_table(header: Sequence[str], body: Iterable[Sequence[str]]) -> list[str]:
    """A Markdown table's lines."""
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(cells) + " |" for cells in body]
    return lines


def shape_table(rows: Sequence[dict[str, Any]]) -> list[str]:
    """The per-shape table of intent.md."""
    labels = [tolerance_label(relative) for relative in RELATIVE_TOLERANCES]
    header = ["shape", *(f"{key} {label}" for key in ("recall", "precision") for label in labels)]
    header.append("extrusions (designer / ours)")
    header += [f"{kind}s (designer / ours)" for kind in CURVE_KINDS]
    body = []
    for row in rows:
        cells = [row["name"]]
        cells += [number(row[f"{key}_{label}"]) for key in ("recall", "precision") for label in labels]
        cells.append(f"{row['designer_extrusions']} / {row['ours_extrusions']}")
        cells += [f"{row[f'designer_{kind}s']} / {row[f'ours_{kind}s']}" for kind in CURVE_KINDS]
        body.append(cells)
    return markdown_table(header, body)


def summary_markdown(rows: Sequence[dict[str, Any]], notes: Sequence[str], command: str | None) -> str:
    """intent.md's summary: what was measured, the means and medians, and the curve kinds."""
    lines = ["# Design intent: our programs against the designers'", ""]
    if command:
        lines += [f"Command: `{command}`", ""]
    lines += [
        f"Shapes: {len(rows)} compared, {len(notes)} skipped. Dimensions are line lengths, arc and circle "
        "radii and extrusion depths (a symmetric extrude matches its amount or twice it); recall is the share "
        "of the designer's distinct dimensions that one of ours equals, precision the share of ours that equal "
        "one of the designer's, within the given share of the input's largest extent.",
        "",
    ]
    lines += markdown_table(("measure", "mean", "median"), summary_rows(rows))
    lines += ["", "Curves (means over the shapes):", ""]
    header = ("kind", "designer per shape", "ours per shape", "designer per profile", "ours per profile")
    lines += markdown_table(header, curve_rows(rows))
    if notes:
        lines += ["", "Skipped:", ""] + [f"- {note}" for note in notes]
    return "\n".join(lines) + "\n"


def write_intent(rows: Sequence[dict[str, Any]], notes: Sequence[str], output: Path, command: str | None = None) -> str:
    """Write intent.csv and intent.md into `output` (each whole or not at all); returns the summary."""
    output = Path(output)
    columns = csv_columns()
    with atomic_open(output / INTENT_CSV, "w", newline="", encoding="utf-8") as handle:
        writer = csv.DictWriter(handle, fieldnames=columns)
        writer.writeheader()
        for row in rows:
            writer.writerow({key: "" if row.get(key) is None else row[key] for key in columns})
    summary = summary_markdown(rows, notes, command)
    text = summary + "\nPer shape:\n\n" + "\n".join(shape_table(rows)) + "\n"
    with atomic_open(output / INTENT_MD, "w", encoding="utf-8") as handle:
        handle.write(text)
    return summary


def command_line(folders: Sequence[Path], programs: Path, output: Path | None) -> str:
    """The `secad bench intent` command that gives these arguments, for intent.md."""
    words = ["secad", "bench", "intent", *map(str, folders), "--programs", str(programs)]
    if output is not None:
        words += ["-o", str(output)]
    return shlex.join(words)
