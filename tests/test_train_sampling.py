"""Which samples a step draws: the inside share, determinism, and the uniform fall-backs."""

from __future__ import annotations

import pytest
import torch

from secad.errors import SecadError
from secad.train.sampling import PointSampler


def _target(count: int, inside: int) -> torch.Tensor:
    target = torch.zeros(count)
    target[torch.randperm(count, generator=torch.Generator().manual_seed(1))[:inside]] = 1.0
    return target


def test_balanced_draw_takes_the_asked_share_from_the_inside() -> None:
    target = _target(1000, 80)
    index = PointSampler(target, 0.5).draw(200, torch.Generator().manual_seed(0))
    assert index.shape == (200,)
    assert int(target[index].sum()) == 100
    # Among the 920 outside samples, the 100 drawn are distinct (no replacement while there are enough).
    outside = index[target[index] < 0.5]
    assert len(set(outside.tolist())) == 100


def test_a_short_side_is_drawn_with_replacement() -> None:
    target = _target(1000, 10)
    index = PointSampler(target, 0.5).draw(400, torch.Generator().manual_seed(0))
    inside = index[target[index] >= 0.5]
    assert len(inside) == 200 and set(inside.tolist()) <= set(torch.nonzero(target).flatten().tolist())


def test_same_generator_seed_same_points() -> None:
    sampler = PointSampler(_target(500, 120), 0.3)
    first = sampler.draw(64, torch.Generator().manual_seed(7))
    again = sampler.draw(64, torch.Generator().manual_seed(7))
    assert torch.equal(first, again)


@pytest.mark.parametrize("inside", [0, 500])
def test_a_shape_with_one_side_only_is_drawn_uniformly(inside: int) -> None:
    index = PointSampler(_target(500, inside), 0.5).draw(64, torch.Generator().manual_seed(0))
    assert index.shape == (64,) and len(set(index.tolist())) == 64


def test_none_is_a_uniform_draw_without_replacement() -> None:
    target = _target(100, 5)
    index = PointSampler(target, None).draw(1000, torch.Generator().manual_seed(0))
    assert sorted(index.tolist()) == list(range(100))


@pytest.mark.parametrize("fraction", [0.0, 1.0, -0.2, 1.5])
def test_a_fraction_outside_the_open_interval_is_refused(fraction: float) -> None:
    with pytest.raises(SecadError, match="inside_fraction"):
        PointSampler(_target(10, 5), fraction)


def test_loss_weights_are_share_over_fraction_and_average_one() -> None:
    target = _target(1000, 150)
    sampler = PointSampler(target, 0.5)
    index = sampler.draw(200, torch.Generator().manual_seed(0))
    weights = sampler.loss_weights(target[index])
    assert weights is not None
    inside = target[index] >= 0.5
    assert torch.allclose(weights[inside], torch.tensor(0.15 / 0.5))
    assert torch.allclose(weights[~inside], torch.tensor(0.85 / 0.5))
    assert float(weights.mean()) == pytest.approx(1.0)


def test_a_uniform_draw_has_no_weights() -> None:
    target = _target(100, 30)
    assert PointSampler(target, None).loss_weights(target) is None
    assert PointSampler(torch.zeros(100), 0.5).loss_weights(torch.zeros(10)) is None  # fell back to uniform


def test_weighted_loss_of_a_balanced_draw_is_the_loss_over_all_samples() -> None:
    """The weights undo the draw's bias: with every inside sample drawn and a constant error outside,
    the weighted reconstruction loss of one draw equals the mean over all samples exactly; unweighted,
    the inside errors count three times too much."""
    from secad.train.losses import reconstruction_loss

    target = _target(400, 100)
    prediction = torch.full((400,), 0.2)
    prediction[target >= 0.5] = torch.linspace(0.0, 1.0, 100)  # arbitrary inside errors
    sampler = PointSampler(target, 0.5)
    index = sampler.draw(200, torch.Generator().manual_seed(3))  # all 100 inside, 100 of the 300 outside
    assert int(target[index].sum()) == 100 and len(set(index.tolist())) == 200
    full = reconstruction_loss(prediction, target)
    weighted = reconstruction_loss(prediction[index], target[index], sampler.loss_weights(target[index]))
    unweighted = reconstruction_loss(prediction[index], target[index])
    assert float(weighted) == pytest.approx(float(full), rel=1e-6)
    assert abs(float(unweighted) - float(full)) > 0.05
