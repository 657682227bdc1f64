"""The step benchmark's parts run and report sane figures (its speed is measured by `secad bench step`)."""

from __future__ import annotations

import pytest
import torch

from secad.errors import SecadError
from secad.model.config import ModelConfig, tiny_config
from secad.model.network import SECADNet
from secad.train.bench import (
    FINETUNE_POINTS,
    PEAK_SHAPES,
    BenchShape,
    bench_state,
    fast_precision,
    finetune_draws,
    format_results,
    matmul_peak,
    pretrain_inputs,
    sketch_head_flops,
    time_pretrain_step,
    widen_sketch_heads,
)
from secad.train.weights import shipped_weights_path


def test_pretrain_step_measurement_reports_time_and_memory() -> None:
    milliseconds, peak_bytes = time_pretrain_step("fast", steps=1, warmup=0, batch=2, points=64)
    assert milliseconds > 0 and peak_bytes > 50 * 2**20


def test_flop_count_and_report_format() -> None:
    # 4 heads x 4,096 points x (2*2*512 + 2 * 2*512*512 + 2*512) x 3 for forward and backward
    assert sketch_head_flops(ModelConfig(), 4096) == 3 * 4 * 4096 * (2048 + 1048576 + 1024)
    results = {"finetune": {"reference_ms": 900.0, "fast_ms": 60.0, "speedup": 15.0, "roofline_fraction": 0.4}}
    details = {
        "fast_precision": "bf16",
        "matmul_peak_tflops": 1.5,
        "matmul_peak_shape": "4 x 4096x512 @ 512x512",
        "threads": 2,
    }
    text = format_results(results, {**details, "allocator": "reuse"})
    assert "15.0x" in text and "40%" in text and "1.500 TFLOP/s (4 x 4096x512 @ 512x512" in text
    # where the default path is the reference, its own fraction of the fp32 peak is reported beside
    results["finetune"].update(default_ms=500.0, default_roofline_fraction=0.23)
    text = format_results(results, {**details, "allocator": "reuse", "default_impl": "reference"})
    assert "the default path here (reference): 500.0 ms/step, sketch-head matmuls at 23% of" in text


def test_the_peak_is_the_fastest_of_the_shapes_tried() -> None:
    flops, shape = matmul_peak(fast_precision(), repeats=1)
    labels = [f"{batch} x {m}x{k} @ {k}x{n}" for batch, m, k, n in PEAK_SHAPES]
    assert flops > 1e9 and shape in labels


def test_widened_sketch_heads_compute_the_same_function() -> None:
    torch.manual_seed(0)
    narrow = SECADNet(tiny_config(sketch_width=16), impl="fast", precision="fp32")
    with torch.no_grad():
        for parameter in narrow.sketch_heads.parameters():
            parameter.add_(0.05 * torch.randn_like(parameter))
    wide = SECADNet(tiny_config(sketch_width=48), impl="fast", precision="fp32")
    wide.load_state_dict(widen_sketch_heads(narrow.state_dict(), 3))
    z = torch.randn(2, narrow.config.latent_dim)
    points = torch.rand(2, 100, 3) - 0.5
    with torch.no_grad():
        expected, actual = narrow.decode(z, points), wide.decode(z, points)
    torch.testing.assert_close(actual.sketch_sdf, expected.sketch_sdf, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(actual.occupancy, expected.occupancy, rtol=1e-5, atol=1e-6)


def test_bench_inputs_follow_the_weights_and_the_draws() -> None:
    with pytest.raises(SecadError, match="multiple"):
        bench_state(shipped_weights_path(), 300)
    config, state = bench_state(shipped_weights_path(), 512)
    assert config.sketch_width == 512 and state["sketch_heads.hidden_weights.0"].shape == (4, 512, 512)
    occupancy = (torch.arange(1000) % 5 == 0).float()  # a fifth of the samples inside
    shape = BenchShape("s", torch.zeros(1, 1, 64, 64, 64), torch.rand(1000, 3) - 0.5, occupancy)
    draws = finetune_draws(shape, 2)
    assert [len(draw) for draw in draws] == [FINETUNE_POINTS] * 2
    assert occupancy[draws[0]].mean() == pytest.approx(0.5)  # drawn as the fine-tuner draws: half inside
    batch = pretrain_inputs([shape, shape], config, state, batch=3, points=64)
    assert batch.points.shape == (3, 64, 3) and batch.voxels.shape == (3, 1, 64, 64, 64)
