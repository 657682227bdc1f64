"""`secad bench step`: ms per optimizer step of the reference and fast implementations.

Fine-tune: one shape, the paper's network (4 heads), 4,096 points per step, optimizing z, the box head
and the sketch heads. Pre-train: batch 24 x 8,192 points through the whole network. The achieved FLOP/s
of the sketch-head matrix products (the bulk of the work) is compared with the bf16 matrix-product peak
measured here with one large matmul. Each pre-train measurement runs in a fresh process so that its
peak resident memory can be reported.
"""

from __future__ import annotations

import multiprocessing
import resource
import time
from typing import Any

import torch

from secad.allocator import configure_allocator
from secad.model.config import ModelConfig
from secad.model.network import SECADNet, flush_denormals
from secad.train.losses import secad_loss
from secad.train.optim import make_adam

FINETUNE_POINTS = 4096
PRETRAIN_BATCH = 24
PRETRAIN_POINTS = 8192


# Shapes for the bf16 peak: the classic large square product, a mid-size one, and the sketch heads'
# own (4 heads, 4,096 points, 512 wide). On this project's CPU the last is the fastest, so a peak taken
# from 4096^3 alone sits below what the heads' own products reach and overstates the roofline fraction.
PEAK_SHAPES = ((1, 4096, 4096, 4096), (1, 2048, 2048, 2048), (4, 4096, 512, 512))


def bf16_matmul_peak(repeats: int = 6) -> tuple[float, str]:
    """(FLOP/s, shape) of the fastest bf16 (batch, m x k) @ (batch, k x n) product over `PEAK_SHAPES`."""
    best_flops, best_shape = 0.0, ""
    for batch, m, k, n in PEAK_SHAPES:
        a = torch.randn(batch, m, k, dtype=torch.bfloat16)
        b = torch.randn(batch, k, n, dtype=torch.bfloat16)
        torch.bmm(a, b)  # warm-up: oneDNN picks and JITs its kernel on first use
        fastest = float("inf")
        for _ in range(repeats):
            start = time.perf_counter()
            torch.bmm(a, b)
            fastest = min(fastest, time.perf_counter() - start)
        flops = 2.0 * batch * m * k * n / fastest
        if flops > best_flops:
            best_flops, best_shape = flops, f"{batch} x {m}x{k} @ {k}x{n}"
    return best_flops, best_shape


def sketch_head_flops(config: ModelConfig, points: int) -> float:
    """Matrix-product FLOPs of the sketch heads for one forward + backward (3x forward) at `points` per head."""
    width = config.sketch_width
    per_point = 2 * 2 * width + 2 * width * width * (config.sketch_layers - 2) + 2 * width
    return 3.0 * per_point * points * config.num_cylinders


def _synthetic_batch(batch: int, points: int, resolution: int) -> tuple[torch.Tensor, ...]:
    generator = torch.Generator().manual_seed(0)
    coords = (torch.arange(resolution) + 0.5) / resolution - 0.5
    grid = torch.stack(torch.meshgrid(coords, coords, coords, indexing="ij"), -1)
    voxels = (grid.abs() <= torch.tensor([0.3, 0.2, 0.15])).all(-1).float()
    samples = torch.rand(batch, points, 3, generator=generator) - 0.5
    target = (samples.abs() <= torch.tensor([0.3, 0.2, 0.15])).all(-1).float()
    return voxels[None, None].expand(batch, 1, -1, -1, -1).contiguous(), samples, target


def time_finetune_step(impl: str, steps: int, warmup: int = 2) -> float:
    """Mean ms per fine-tune step of `impl` (reference: fp32 with IEEE subnormals; fast: bf16, flushed)."""
    config = ModelConfig()
    torch.manual_seed(0)
    network = SECADNet(config, impl=impl, precision="bf16" if impl == "fast" else "fp32")
    voxels, points, target = _synthetic_batch(1, FINETUNE_POINTS, config.voxel_resolution)
    with flush_denormals(impl == "fast"):
        latent = torch.nn.Parameter(network.encode(voxels).detach())
        parameters = [latent, *network.box_head.parameters(), *network.sketch_heads.parameters()]
        optimizer = make_adam(parameters, 1e-4, (0.5, 0.99), impl)

        def step() -> None:
            output = network.decode(latent, points)
            loss = secad_loss(output, target, config.eta, 0.01).total
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()

        for _ in range(warmup):
            step()
        start = time.perf_counter()
        for _ in range(steps):
            step()
        return (time.perf_counter() - start) / steps * 1000.0


def _pretrain_worker(impl: str, steps: int, warmup: int, batch: int, points: int, queue: Any) -> None:
    configure_allocator()  # as the `secad` command does (a spawned process starts with malloc untuned)
    config = ModelConfig()
    torch.manual_seed(0)
    network = SECADNet(config, impl=impl, precision="bf16" if impl == "fast" else "fp32")
    optimizer = make_adam(network.parameters(), 1e-4, (0.5, 0.99), impl)
    voxels, samples, target = _synthetic_batch(batch, points, config.voxel_resolution)
    times = []
    with flush_denormals(impl == "fast"):
        for _ in range(warmup + steps):
            start = time.perf_counter()
            output = network(voxels, samples)
            loss = secad_loss(output, target, config.eta, 0.01).total
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            times.append(time.perf_counter() - start)
    peak_bytes = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024  # Linux reports KiB
    queue.put((sum(times[warmup:]) / steps * 1000.0, peak_bytes))


def time_pretrain_step(
    impl: str, steps: int, warmup: int = 1, batch: int = PRETRAIN_BATCH, points: int = PRETRAIN_POINTS
) -> tuple[float, int]:
    """(mean ms per pre-train step, peak resident bytes of the measuring process)."""
    context = multiprocessing.get_context("spawn")
    queue = context.Queue()
    process = context.Process(target=_pretrain_worker, args=(impl, steps, warmup, batch, points, queue))
    process.start()
    result = queue.get()
    process.join()
    return result


def run_step_benchmark(include_pretrain: bool = True) -> tuple[dict[str, Any], dict[str, Any]]:
    """(figures in the issue's JSON schema, details: the measured peak and pre-train peak memory)."""
    config = ModelConfig()
    allocator = configure_allocator()  # what every `secad` command runs under
    with flush_denormals(True):
        peak, peak_shape = bf16_matmul_peak()
    details: dict[str, Any] = {
        "bf16_peak_tflops": round(peak / 1e12, 3),
        "bf16_peak_shape": peak_shape,
        "threads": torch.get_num_threads(),
        "allocator": allocator,
    }
    reference_ms = time_finetune_step("reference", steps=3, warmup=1)
    fast_ms = time_finetune_step("fast", steps=20)
    flops = sketch_head_flops(config, FINETUNE_POINTS)
    results: dict[str, Any] = {
        "finetune": {
            "reference_ms": round(reference_ms, 2),
            "fast_ms": round(fast_ms, 2),
            "speedup": round(reference_ms / fast_ms, 2),
            "roofline_fraction": round(flops / (fast_ms / 1000.0) / peak, 3),
        }
    }
    if include_pretrain:
        fast_pre_ms, fast_peak_bytes = time_pretrain_step("fast", steps=2)
        # One step of the reference is tens of seconds: its one-off set-up costs are negligible beside it.
        reference_pre_ms, reference_peak_bytes = time_pretrain_step("reference", steps=1, warmup=0)
        flops = sketch_head_flops(config, PRETRAIN_BATCH * PRETRAIN_POINTS)
        results["pretrain"] = {
            "reference_ms": round(reference_pre_ms, 1),
            "fast_ms": round(fast_pre_ms, 1),
            "speedup": round(reference_pre_ms / fast_pre_ms, 2),
            "roofline_fraction": round(flops / (fast_pre_ms / 1000.0) / peak, 3),
        }
        details["pretrain_fast_peak_memory_gib"] = round(fast_peak_bytes / 2**30, 2)
        details["pretrain_reference_peak_memory_gib"] = round(reference_peak_bytes / 2**30, 2)
    return results, details


def format_results(results: dict[str, Any], details: dict[str, Any]) -> str:
    """The step benchmark's figures as lines for the terminal."""
    lines = [
        f"bf16 matmul peak: {details['bf16_peak_tflops']:.3f} TFLOP/s ({details['bf16_peak_shape']}, "
        f"{details['threads']:.0f} threads); malloc policy {details['allocator']}"
    ]
    for name in ("finetune", "pretrain"):
        if name not in results:
            continue
        r = results[name]
        lines.append(
            f"{name}: reference {r['reference_ms']:.1f} ms/step, fast {r['fast_ms']:.1f} ms/step, "
            f"speedup {r['speedup']:.1f}x, sketch-head matmuls at {100 * r['roofline_fraction']:.0f}% of the bf16 peak"
        )
    if "pretrain_fast_peak_memory_gib" in details:
        lines.append(
            f"pre-train step peak resident memory: fast {details['pretrain_fast_peak_memory_gib']:.2f} GiB, "
            f"reference {details['pretrain_reference_peak_memory_gib']:.2f} GiB"
        )
    return "\n".join(lines)
