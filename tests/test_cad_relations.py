"""program.json's "relations": the sketch relations that validate_program accepts and rejects."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from secad.cad.program import validate_program
from secad.errors import InputError


def _triangle_program() -> dict:
    corners = [[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]
    lines = [{"type": "line", "start": corners[k], "end": corners[(k + 1) % 3]} for k in range(3)]
    cylinder = {
        "index": 0,
        "origin": [0.0, 0.0, 0.0],
        "rotation": np.eye(3).tolist(),
        "half_height": 0.1,
        "loops": [{"depth": 0, "operation": "add", "parent": None, "curves": lines}],
    }
    return {
        "format": "secad-program",
        "version": 1,
        "units": "normalized",
        "normalization": {"center": [0.0, 0.0, 0.0], "scale": 1.0},
        "cylinders": [cylinder],
    }


def test_known_relations_pass() -> None:
    program = _triangle_program()
    program["cylinders"][0]["relations"] = [
        {"type": "horizontal", "curves": [[0, 0]]},
        {"type": "perpendicular", "curves": [[0, 0], [0, 2]]},
    ]
    validate_program(program)


@pytest.mark.parametrize(
    "relations",
    [
        [{"type": "sideways", "curves": [[0, 0]]}],  # unknown type
        [{"type": "horizontal", "curves": [[0, 5]]}],  # no such curve
        [{"type": "horizontal", "curves": [[1, 0]]}],  # no such loop
        [{"type": "equal_radius", "curves": [[0, 0], [0, 1]]}],  # lines have no radius
        [{"type": "parallel", "curves": [[0, 0]]}],  # needs two lines
        [{"type": "tangent", "curves": [[0, 0], [0, 1]]}],  # two lines are never tangent
        "horizontal",
    ],
)
def test_bad_relations_are_refused(relations: object) -> None:
    program = copy.deepcopy(_triangle_program())
    program["cylinders"][0]["relations"] = relations
    with pytest.raises(InputError, match="relation"):
        validate_program(program)
