"""The step benchmark's parts run and report sane figures (its speed is measured by `secad bench step`)."""

from __future__ import annotations

from secad.model.config import ModelConfig
from secad.train.bench import PEAK_SHAPES, bf16_matmul_peak, format_results, sketch_head_flops, time_pretrain_step


def test_pretrain_step_measurement_reports_time_and_memory() -> None:
    milliseconds, peak_bytes = time_pretrain_step("fast", steps=1, warmup=0, batch=2, points=64)
    assert milliseconds > 0 and peak_bytes > 50 * 2**20


def test_flop_count_and_report_format() -> None:
    # 4 heads x 4,096 points x (2*2*512 + 2 * 2*512*512 + 2*512) x 3 for forward and backward
    assert sketch_head_flops(ModelConfig(), 4096) == 3 * 4 * 4096 * (2048 + 1048576 + 1024)
    results = {"finetune": {"reference_ms": 900.0, "fast_ms": 60.0, "speedup": 15.0, "roofline_fraction": 0.4}}
    details = {"bf16_peak_tflops": 1.5, "bf16_peak_shape": "4 x 4096x512 @ 512x512", "threads": 2}
    text = format_results(results, {**details, "allocator": "reuse"})
    assert "15.0x" in text and "40%" in text and "1.500 TFLOP/s (4 x 4096x512 @ 512x512" in text


def test_the_peak_is_the_fastest_of_the_shapes_tried() -> None:
    flops, shape = bf16_matmul_peak(repeats=1)
    labels = [f"{batch} x {m}x{k} @ {k}x{n}" for batch, m, k, n in PEAK_SHAPES]
    assert flops > 1e9 and shape in labels
