"""The optimizer: Adam with the paper's settings; the fast path uses the fused (single-kernel) update."""

from __future__ import annotations

from collections.abc import Iterable

import torch


def make_adam(
    parameters: Iterable[torch.nn.Parameter], learning_rate: float, betas: tuple[float, float], impl: str
) -> torch.optim.Adam:
    """`fused=True` does the whole update in one pass over each parameter instead of about ten
    element-wise kernels, which on a 2.6M-parameter head stack is a visible part of a fine-tune step.
    The reference path keeps PyTorch's default update, as the authors' code does."""
    return torch.optim.Adam(parameters, lr=learning_rate, betas=tuple(betas), fused=impl == "fast" or None)
