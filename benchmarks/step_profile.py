"""Where the fast fine-tune step spends its time: a profiler table and the step's kernels alone.

    python benchmarks/step_profile.py [--steps 10] [--threads N]

Part 1: `torch.profiler` over STEPS fast fine-tune steps of `secad bench step`'s set-up (the first
example shape, the shipped weights widened to the paper's 4 heads of 4 x 512, 4,096 points per step
drawn as the fine-tuner draws them, bf16), self CPU time per operator and input shape.
Part 2: the step's kernels alone at the same size, bf16: one hidden layer's forward, input-gradient
and weight-gradient products (the weight gradient both from the transposed view of the activations
and from the row-major transposed copy the fast path keeps), the fused element-wise passes of
`secad.model.sketch_mlp` (compiled kernels, or the PyTorch backend where they do not build), and
PyTorch's own softplus forward and backward for comparison. Each time is the best of 8 calls after 2
warm-ups, in CPU time with --threads 1 (the profiler's table is wall time).
Part 3: the floor those kernels put under a step: per hidden layer (the paper's 4 layers have 2) its
three products, plus the element-wise passes of one step (first layer, hidden layer with transpose,
last layer with the output product, and the three backward passes), against the step time at which
the heads' FLOPs (`secad.train.bench.sketch_head_flops`) would reach 40 % of the bf16 peak measured by
`secad bench step`'s own `matmul_peak`.
"""

from __future__ import annotations

import argparse

import torch
import torch.nn.functional as F
from torch.profiler import ProfilerActivity, profile

from secad.allocator import configure_allocator
from secad.model.config import ModelConfig
from secad.model.network import flush_denormals
from secad.model.sketch_mlp import kernels_for
from secad.train.bench import (
    FINETUNE_POINTS,
    PAPER_WIDTH,
    bench_state,
    default_shape_paths,
    finetune_draws,
    matmul_peak,
    prepare_bench_shapes,
    project_finetune_step,
    sketch_head_flops,
    step_clock,
)
from secad.train.weights import shipped_weights_path


def best_ms(function, repeats: int = 8) -> float:  # noqa: ANN001 - any callable
    clock = step_clock()  # CPU time on one thread, as `secad bench step --threads 1`
    function()
    function()
    fastest = float("inf")
    for _ in range(repeats):
        start = clock()
        function()
        fastest = min(fastest, clock() - start)
    return fastest * 1000.0


def profile_steps(steps: int) -> str:
    config, state = bench_state(shipped_weights_path(), PAPER_WIDTH)
    shape = prepare_bench_shapes(default_shape_paths()[:1])[0]
    step = project_finetune_step(config, state, shape.voxels, "fast", flush=True)
    batches = [(shape.points[draw][None], shape.occupancy[draw][None]) for draw in finetune_draws(shape, 4)]
    for index in range(3):
        step(*batches[index % len(batches)])
    with profile(activities=[ProfilerActivity.CPU], record_shapes=True) as profiler:
        for index in range(steps):
            step(*batches[index % len(batches)])
    averages = profiler.key_averages(group_by_input_shape=True)
    return averages.table(sort_by="self_cpu_time_total", row_limit=25, max_shapes_column_width=60)


def kernel_times() -> dict[str, float]:
    config = ModelConfig()
    heads, points, width, beta = config.num_cylinders, FINETUNE_POINTS, config.sketch_width, config.softplus_beta
    generator = torch.Generator().manual_seed(0)
    pre = (0.05 * torch.randn(heads, points, width, generator=generator)).to(torch.bfloat16)
    hidden = F.softplus(pre.float(), beta=beta).to(torch.bfloat16)
    hidden_t = hidden.transpose(1, 2).contiguous()
    gradient = torch.randn(heads, points, width, generator=generator).to(torch.bfloat16)
    weight = (torch.randn(heads, width, width, generator=generator) / width**0.5).to(torch.bfloat16)
    bias = 0.01 * torch.randn(heads, width, generator=generator)
    xy = torch.rand(heads, points, 2, generator=generator) - 0.5
    first_xy = torch.randn(heads, 2, width, generator=generator)
    condition = 0.1 * torch.randn(heads, 1, width, generator=generator)
    out_weight = 0.1 * torch.randn(heads, width, generator=generator)
    distance_grad = torch.randn(heads, points, generator=generator)
    scratch, incoming, none = pre.clone(), gradient.clone(), torch.empty(0)
    kernels = kernels_for(pre, width)
    rows: dict[str, float] = {}
    with flush_denormals(True):
        for name, function in (
            ("matmul forward", lambda: torch.bmm(hidden, weight)),
            ("matmul input gradient", lambda: torch.bmm(gradient, weight.transpose(1, 2))),
            ("matmul weight gradient, transposed view", lambda: torch.bmm(hidden.transpose(1, 2), gradient)),
            ("matmul weight gradient, transposed copy", lambda: torch.bmm(hidden_t, gradient)),
            ("torch softplus forward", lambda: F.softplus(pre, beta=beta)),
            ("torch softplus backward", lambda: torch.ops.aten.softplus_backward(gradient, pre, beta, 20.0)),
            ("copy (subtracted from the in-place passes)", lambda: scratch.copy_(pre)),
            ("first layer", lambda: kernels.first_forward(xy, first_xy, condition, points, beta, pre, True)),
            ("hidden layer + transpose", lambda: kernels.hidden_forward(scratch.copy_(pre), bias, beta, True, none)),
            (
                "last layer + output product",
                lambda: kernels.hidden_forward(scratch.copy_(pre), bias, beta, False, out_weight),
            ),
            ("output backward", lambda: kernels.output_backward(hidden, distance_grad, out_weight, beta)),
            ("softplus backward", lambda: kernels.softplus_backward(incoming.copy_(gradient), hidden, beta)),
            ("first layer backward", lambda: kernels.first_backward(gradient, hidden, xy, first_xy, points, 1, beta)),
        ):
            rows[name] = best_ms(function)
    copy = rows["copy (subtracted from the in-place passes)"]
    for name in ("hidden layer + transpose", "last layer + output product", "softplus backward"):
        rows[name] = max(rows[name] - copy, 0.0)
    rows["backend"] = kernels.name if hasattr(kernels, "name") else "compiled"
    return rows


PASSES = (
    "first layer",
    "hidden layer + transpose",
    "last layer + output product",
    "output backward",
    "softplus backward",
    "first layer backward",
)


def step_floor(kernels: dict[str, float], config: ModelConfig) -> tuple[float, float, float]:
    """(floor ms, 40 % budget ms, peak FLOP/s): the sum of the kernels a fast step runs, and the step
    time at which the heads' FLOPs would reach 40 % of the measured bf16 peak."""
    hidden_layers = config.sketch_layers - 2
    products = sum(
        kernels[name] for name in ("matmul forward", "matmul input gradient", "matmul weight gradient, transposed copy")
    )
    floor = hidden_layers * products + sum(kernels[name] for name in PASSES)
    peak, _ = matmul_peak("bf16")
    budget = sketch_head_flops(config, FINETUNE_POINTS) / (0.4 * peak) * 1000.0
    return floor, budget, peak


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=10)
    parser.add_argument("--threads", type=int, help="torch threads (default: torch's)")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    policy = configure_allocator()
    print(f"threads {torch.get_num_threads()}, malloc policy {policy}")
    print(profile_steps(args.steps))
    kernels = kernel_times()
    print(f"element-wise passes: {kernels.pop('backend')} backend")
    width = ModelConfig().sketch_width
    flops = 2.0 * 4 * FINETUNE_POINTS * width * width
    for name, milliseconds in kernels.items():
        rate = f" ({flops / milliseconds / 1e9:.2f} TFLOP/s)" if name.startswith("matmul") else ""
        print(f"{name}{rate}: {milliseconds:.2f} ms")
    floor, budget, peak = step_floor(kernels, ModelConfig())
    print(
        f"floor of the kernels a fast step runs: {floor:.1f} ms; a step at 40 % of the bf16 peak "
        f"({peak / 1e12:.3f} TFLOP/s) takes {budget:.1f} ms"
    )


if __name__ == "__main__":
    main()
