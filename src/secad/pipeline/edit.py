"""`secad edit`: a model folder's program changed by edits, rebuilt into a new folder with its page."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from secad.cad.edit import Program
from secad.errors import SecadError


def edit_folder(
    folder: str | Path, edits: list[tuple[str, list[str]]], out_dir: str | Path
) -> dict[str, Any]:
    """Apply `edits` (each an option of `secad edit` without its dashes, and its words), in order, to
    the program in `folder` and write the rebuilt model folder, with report.html, at `out_dir`. The
    input folder is never changed; an edit that makes an invalid solid writes nothing. Returns the
    new folder's report."""
    from secad.eval.report import write_report

    if not edits:
        raise SecadError("no edit given (see `secad edit --help`)")
    program = Program.load(folder)
    for operation, values in edits:
        program = apply_edit(program, operation, values)
    described = [f"--{operation} {' '.join(values)}" for operation, values in edits]
    report = program.save(out_dir, source=folder, edits=described)
    write_report(out_dir)
    return report


def apply_edit(program: Program, operation: str, values: list[str]) -> Program:
    """One `secad edit` option (its name without dashes and its words) applied to a program."""

    def cylinder(word: str) -> int:
        try:
            return int(word)
        except ValueError:
            raise SecadError(f"--{operation}: cylinder index must be an integer, not {word!r}") from None

    def number(word: str) -> float:
        try:
            return float(word)
        except ValueError:
            raise SecadError(f"--{operation}: {word!r} is not a number") from None

    if operation == "move":
        return program.move(cylinder(values[0]), *(number(v) for v in values[1:4]))
    if operation == "rotate":
        return program.rotate(cylinder(values[0]), values[1].lower(), number(values[2]))
    if operation == "scale":
        return program.scale(cylinder(values[0]), number(values[1]))
    if operation == "height":
        return program.set_height(cylinder(values[0]), number(values[1]))
    if operation == "taper":
        return program.set_taper(cylinder(values[0]), number(values[1]))
    if operation == "delete":
        return program.delete(cylinder(values[0]))
    if operation in ("union", "difference"):
        return program.combine(cylinder(values[0]), cylinder(values[1]), operation)
    if operation == "scale-loop":
        return program.scale_loop(cylinder(values[0]), cylinder(values[1]), number(values[2]))
    if operation == "offset-loop":
        return program.offset_loop(cylinder(values[0]), cylinder(values[1]), number(values[2]))
    if operation == "untrim":
        return program.untrimmed()
    raise SecadError(f"unknown edit --{operation}")
