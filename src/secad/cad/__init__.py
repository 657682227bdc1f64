"""CAD stage: learned sketches to contours, curves, B-rep, STEP, an editable build123d program; edits."""

from typing import Any


def __getattr__(name: str) -> Any:
    # `secad.cad.Program` without importing OpenCascade for every user of this package's modules.
    if name == "Program":
        from secad.cad.edit import Program

        return Program
    raise AttributeError(f"module 'secad.cad' has no attribute {name!r}")
