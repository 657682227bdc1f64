"""Which of a shape's occupancy samples a training or fine-tuning step uses.

`secad prepare` writes half near-surface and half uniform samples, so on Fusion 360 parts only about
5-25 % of them are inside. Drawn uniformly, "empty everywhere" is then a cheap local minimum, and one
the model cannot leave: once every sketch head's output reaches the clamp at +1 its gradient is exactly
zero, and a thin part fine-tuned from initialization with uniform draws ends with every head there.
Drawing a fixed fraction of each step's points from the inside samples keeps the inside worth as much
as the outside.

That draw also moves the optimum: an inside sample is drawn `inside_fraction / inside share` times as
often as uniformly (3.3 times at a share of 0.15), so the fit grows past the true surface, which on thin
plates means several times the true volume. `PointSampler.loss_weights` gives each drawn point the
importance weight (its share over its drawn fraction) that makes the loss's expectation the uniform
draw's again, while every step still sees half its points inside. Fine-tuning from weights uses it by
default (`FinetuneConfig.weighting`, "guarded").
"""

from __future__ import annotations

import torch

from secad.errors import SecadError


def check_inside_fraction(inside_fraction: float | None) -> None:
    """Raise SecadError unless the fraction is None or in (0, 1)."""
    if inside_fraction is not None and not 0.0 < inside_fraction < 1.0:
        raise SecadError(f"inside_fraction must lie strictly between 0 and 1 (or be null), not {inside_fraction}")


class PointSampler:
    """Draws sample indices of one shape: `inside_fraction` of them among the inside samples (target
    occupancy >= 0.5), the rest among the outside ones; uniformly over all samples when the fraction is
    None or the shape has no inside (or no outside) samples.

    Without replacement while a side has enough samples, with replacement beyond, so the step always
    gets the points it asks for.
    """

    def __init__(self, target: torch.Tensor, inside_fraction: float | None) -> None:
        check_inside_fraction(inside_fraction)
        self.count = int(target.shape[0])
        inside = target >= 0.5
        self.inside = torch.nonzero(inside).flatten()
        self.outside = torch.nonzero(~inside).flatten()
        balanced = inside_fraction is not None and len(self.inside) > 0 and len(self.outside) > 0
        self.inside_fraction = inside_fraction if balanced else None
        self.inside_share = len(self.inside) / max(self.count, 1)

    def draw(self, wanted: int, generator: torch.Generator) -> torch.Tensor:
        """(min(wanted, count),) indices when uniform, (wanted,) when balanced; on the CPU."""
        if self.inside_fraction is None:
            return torch.randperm(self.count, generator=generator)[:wanted]
        wanted_inside = min(max(round(wanted * self.inside_fraction), 1), wanted - 1)
        return torch.cat(
            [
                _take(self.inside, wanted_inside, generator),
                _take(self.outside, wanted - wanted_inside, generator),
            ]
        )

    def loss_weights(self, drawn_target: torch.Tensor) -> torch.Tensor | None:
        """Importance weights for the points of a balanced draw, from their target occupancy: inside
        share / inside fraction inside, outside share / outside fraction outside. Their mean over a
        draw is 1, and the weighted loss's expectation is the loss of a uniform draw. None when the
        draw is uniform (nothing to undo)."""
        if self.inside_fraction is None:
            return None
        inside_weight = self.inside_share / self.inside_fraction
        outside_weight = (1.0 - self.inside_share) / (1.0 - self.inside_fraction)
        return torch.where(drawn_target >= 0.5, inside_weight, outside_weight).to(drawn_target.dtype)


def _take(pool: torch.Tensor, wanted: int, generator: torch.Generator) -> torch.Tensor:
    if wanted <= len(pool):
        return pool[torch.randperm(len(pool), generator=generator)[:wanted]]
    return pool[torch.randint(len(pool), (wanted,), generator=generator)]
