"""Where the fast fine-tune step spends its time: a profiler table and the sketch heads' kernels alone.

    python benchmarks/step_profile.py [--steps 10]

Part 1: `torch.profiler` over STEPS fast fine-tune steps of `secad bench step`'s set-up (1 shape, the
paper's 4 heads of 4 x 512, 4,096 points, bf16), self CPU time per operator and input shape.
Part 2: one hidden layer's kernels at the same size, bf16, on the threads torch uses: the forward,
input-gradient and weight-gradient matrix products, softplus (beta = 100) forward (eager and
`torch.compile`d) and backward, and an element-wise multiply for scale. Each kernel's time is the
best of 8 calls after 2 warm-ups.
Part 3: the floor those kernels put under a step, against the 40 % roofline target of issue #3. The
heads' forward and backward need, at the least, per hidden layer (the paper's 4 layers have 2) one
product of each kind, and per softplus layer (3: the first and the two hidden) one softplus forward
and one backward; the sum of their best times is a lower bound on the step that ignores everything
else it does (first and last layers, box transform, extrusion, union, loss, casts, Adam). The budget
is the heads' FLOPs (`secad.train.bench.sketch_head_flops`) at 40 % of the bf16 peak measured by
`secad bench step`'s own `bf16_matmul_peak`.
"""

from __future__ import annotations

import argparse
import time

import torch
import torch.nn.functional as F
from torch.profiler import ProfilerActivity, profile

from secad.allocator import configure_allocator
from secad.model.config import ModelConfig
from secad.model.network import SECADNet, flush_denormals
from secad.train.bench import FINETUNE_POINTS, _synthetic_batch, bf16_matmul_peak, sketch_head_flops
from secad.train.losses import secad_loss
from secad.train.optim import make_adam


def best_ms(function, repeats: int = 8) -> float:  # noqa: ANN001 - any callable
    function()
    function()
    fastest = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        function()
        fastest = min(fastest, time.perf_counter() - start)
    return fastest * 1000.0


def profile_steps(steps: int) -> str:
    config = ModelConfig()
    torch.manual_seed(0)
    network = SECADNet(config, impl="fast", precision="bf16")
    voxels, points, target = _synthetic_batch(1, FINETUNE_POINTS, config.voxel_resolution)
    with flush_denormals(True):
        latent = torch.nn.Parameter(network.encode(voxels).detach())
        parameters = [latent, *network.box_head.parameters(), *network.sketch_heads.parameters()]
        optimizer = make_adam(parameters, 1e-4, (0.5, 0.99), "fast")

        def step() -> None:
            loss = secad_loss(network.decode(latent, points), target, config.eta, 0.01).total
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()

        for _ in range(3):
            step()
        with profile(activities=[ProfilerActivity.CPU], record_shapes=True) as profiler:
            for _ in range(steps):
                step()
    averages = profiler.key_averages(group_by_input_shape=True)
    return averages.table(sort_by="self_cpu_time_total", row_limit=20, max_shapes_column_width=60)


def kernel_times() -> dict[str, float]:
    heads, points, width, beta = 4, FINETUNE_POINTS, ModelConfig().sketch_width, ModelConfig().softplus_beta
    hidden = torch.randn(heads, points, width, dtype=torch.bfloat16) * 0.05
    gradient = torch.randn_like(hidden)
    weight = torch.randn(heads, width, width, dtype=torch.bfloat16)
    rows: dict[str, float] = {}
    with flush_denormals(True):
        for name, function in (
            ("matmul forward", lambda: torch.bmm(hidden, weight)),
            ("matmul input gradient", lambda: torch.bmm(gradient, weight.transpose(1, 2))),
            ("matmul weight gradient", lambda: torch.bmm(hidden.transpose(1, 2), gradient)),
        ):
            rows[name] = best_ms(function)
        rows["softplus forward"] = best_ms(lambda: F.softplus(hidden, beta=beta))
        rows["softplus backward"] = best_ms(lambda: torch.ops.aten.softplus_backward(gradient, hidden, beta, 20.0))
        # inductor's own vectorized C++ for the same function (compiled in best_ms's warm-up calls)
        compiled = torch.compile(lambda x: F.softplus(x, beta=beta), dynamic=False)
        rows["softplus forward, torch.compile"] = best_ms(lambda: compiled(hidden))
        rows["element-wise multiply"] = best_ms(lambda: gradient * hidden)
    return rows


def step_floor(kernels: dict[str, float], config: ModelConfig) -> tuple[float, float, float, float]:
    """(floor ms, floor ms with the weight gradient as fast as the forward product, 40 % budget ms,
    peak FLOP/s): the sum of the kernels a fine-tune step cannot skip, and the step time at which the
    heads' FLOPs would reach 40 % of the measured bf16 peak."""
    hidden_layers = config.sketch_layers - 2
    softplus = (config.sketch_layers - 1) * (kernels["softplus forward"] + kernels["softplus backward"])
    products = kernels["matmul forward"] + kernels["matmul input gradient"]
    floor = hidden_layers * (products + kernels["matmul weight gradient"]) + softplus
    floor_fast_gradient = hidden_layers * (products + kernels["matmul forward"]) + softplus
    peak, _ = bf16_matmul_peak()
    budget = sketch_head_flops(config, FINETUNE_POINTS) / (0.4 * peak) * 1000.0
    return floor, floor_fast_gradient, budget, peak


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=10)
    args = parser.parse_args()
    policy = configure_allocator()
    print(f"threads {torch.get_num_threads()}, malloc policy {policy}")
    print(profile_steps(args.steps))
    kernels = kernel_times()
    width = ModelConfig().sketch_width
    flops = 2.0 * 4 * FINETUNE_POINTS * width * width
    for name, milliseconds in kernels.items():
        rate = f" ({flops / milliseconds / 1e9:.2f} TFLOP/s)" if name.startswith("matmul") else ""
        print(f"{name}{rate}: {milliseconds:.2f} ms")
    floor, floor_fast_gradient, budget, peak = step_floor(kernels, ModelConfig())
    print(
        f"floor of the kernels a step cannot skip: {floor:.1f} ms ({floor_fast_gradient:.1f} ms if the weight "
        f"gradient ran as fast as the forward product); a step at 40 % of the bf16 peak "
        f"({peak / 1e12:.3f} TFLOP/s) takes {budget:.1f} ms"
    )


if __name__ == "__main__":
    main()
