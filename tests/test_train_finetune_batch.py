"""Several shapes fine-tuned in one batch give what fine-tuning them one at a time gives."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from secad.model.config import tiny_config
from secad.train.config import FinetuneConfig
from secad.train.finetune import finetune_shape
from secad.train.finetune_batch import finetune_shapes
from test_train_finetune import box_shape

MODEL = tiny_config(latent_dim=16, sketch_width=32, encoder_channels=(4, 4, 8, 8, 16))


@pytest.fixture
def one_thread():  # noqa: ANN201 - a network this small runs faster on one thread than on two
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.mark.parametrize("precision", ["fp32", "bf16"])
def test_a_batch_gives_each_shape_its_own_fine_tune(one_thread, precision: str) -> None:  # noqa: ANN001
    shapes = [box_shape("a"), box_shape("b", half=np.array([0.15, 0.3, 0.2]), seed=1)]
    # "guarded" from initialization: both candidate fits of both shapes share the batch, and the
    # reweighted ones switch to importance weights half-way.
    config = FinetuneConfig(
        steps=40, points_per_step=512, learning_rate=2e-3, weighting="guarded", precision=precision, impl="fast",
        record_iou_at=(20,),
    )
    together = finetune_shapes(shapes, config=config, progress=False, model_config=MODEL)
    for shape, batched in zip(shapes, together, strict=True):
        alone = finetune_shape(shape, config=config, progress=False, model_config=MODEL)
        assert batched.name == alone.name and batched.steps == alone.steps
        # On one thread the batch repeats each fit's arithmetic (to the last bit with the compiled
        # kernels); the tolerance allows for sums grouped differently by other backends.
        tolerance = 1e-5
        for tensors, expected in ((batched.sketch_heads, alone.sketch_heads), (batched.box_head, alone.box_head)):
            assert tensors.keys() == expected.keys()
            for key, value in expected.items():
                scale = value.abs().max().clamp(min=1e-6)
                torch.testing.assert_close(tensors[key] / scale, value / scale, rtol=0, atol=tolerance, msg=key)
        torch.testing.assert_close(batched.latent, alone.latent, rtol=0, atol=tolerance)
        assert batched.metrics.keys() == alone.metrics.keys()
        for key, value in alone.metrics.items():
            assert batched.metrics[key] == pytest.approx(value, abs=1e-4), key
