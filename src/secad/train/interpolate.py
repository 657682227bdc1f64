"""Interpolating two fine-tuned states: the paper's latent interpolation, with the heads as well.

Fine-tuning changes the box and sketch heads per shape (paper section 4.2), so a code of A decoded by
B's heads is not A. Interpolating, linearly in t, the latent code *and* the fine-tuned head weights (and
the normalizations) makes t = 0 exactly A's state and t = 1 exactly B's ((1 - t) a + t b is exact at
both ends), and every state between a network of the same architecture.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import torch

from secad.errors import SecadError
from secad.train.finetune import FinetunedState


def interpolate_states(a: FinetunedState, b: FinetunedState, t: float) -> FinetunedState:
    """The FinetunedState (1 - t) A + t B: code, head weights, normalization centre and scale.

    It has no input bounds (neither input's box bounds the shapes between), so its model is not
    trimmed."""
    if a.model_config.to_dict() != b.model_config.to_dict():
        raise SecadError("the two states have different network configurations, so they cannot be interpolated")

    def mix(first: dict[str, torch.Tensor], second: dict[str, torch.Tensor], what: str) -> dict[str, torch.Tensor]:
        if first.keys() != second.keys():
            raise SecadError(f"the two states' {what} weights do not match")
        return {key: (1 - t) * first[key] + t * second[key] for key in first}

    return FinetunedState(
        model_config=dataclasses.replace(a.model_config),
        latent=(1 - t) * a.latent + t * b.latent,
        box_head=mix(a.box_head, b.box_head, "box head"),
        sketch_heads=mix(a.sketch_heads, b.sketch_heads, "sketch head"),
        name=f"{a.name} to {b.name}, t={t:.3g}",
        center=(1 - t) * np.asarray(a.center) + t * np.asarray(b.center),
        scale=(1 - t) * float(a.scale) + t * float(b.scale),
    )
