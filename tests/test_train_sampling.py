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
