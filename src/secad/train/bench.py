"""`secad bench step`: ms per optimizer step of the reference and fast implementations.

Both run on real data: a prepared example shape (examples/*.ply) and the shipped weights, so that the
activations, and with them the subnormal floats that slow IEEE arithmetic, are those of a real
fine-tune. The weights' sketch heads are widened to the paper's width by duplicating each hidden unit
(`widen_sketch_heads`: the same function, the same activations); `--width` measures another width.

Fine-tune: one shape, 4,096 points per step drawn as the fine-tuner draws them (`PointSampler`, half
inside), optimizing z, the box head and the sketch heads; every implementation steps through the same
draws, in interleaved rounds, and each figure is the median over rounds of the mean step time.
`reference` is the authors' computation done their way (fp32, per-head loops over [z, x, y]
concatenated per point, PyTorch's default Adam, IEEE subnormals); `reference_flushed` is the same with
subnormals flushed to zero; `fast` is the project's own path (bf16 where the CPU has AMX or AVX-512
BF16, else fp32; subnormals flushed; fused kernels where the CPU has AVX-512). A fine-tune runs `fast`
by default where its fused kernels build and `reference_flushed` elsewhere (`default_impl`).
With `--authors-code DIR` (a checkout of the authors' repository) their own modules run the same steps
(`secad.train.bench_authors`), as published and with subnormals flushed: that calibrates `reference`.

Pre-train: batch 24 x 8,192 points (the paper's) of the example shapes through the whole network, each
implementation in a fresh process so that its peak resident memory can be reported.

The achieved FLOP/s of the sketch-head matrix products (the bulk of the work) is compared with the
matrix-product peak measured here in the fast path's precision.
"""

from __future__ import annotations

import multiprocessing
import resource
import statistics
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from secad.allocator import configure_allocator
from secad.errors import SecadError
from secad.model.config import ModelConfig
from secad.model.network import SECADNet, flush_denormals, resolve_impl, resolve_precision
from secad.train.checkpoints import checkpoint_model_config, read_checkpoint
from secad.train.config import FinetuneConfig, TrainConfig
from secad.train.losses import secad_loss
from secad.train.optim import make_adam
from secad.train.sampling import PointSampler

FINETUNE_POINTS = 4096
PRETRAIN_BATCH = 24
PRETRAIN_POINTS = 8192
PAPER_WIDTH = ModelConfig().sketch_width
EXAMPLES = Path(__file__).resolve().parents[3] / "examples"


# Shapes for the matrix-product peak: the classic large square product, a mid-size one, and the sketch heads'
# own (4 heads, 4,096 points, 512 wide). On this project's CPU the last is the fastest, so a peak taken
# from 4096^3 alone sits below what the heads' own products reach and overstates the roofline fraction.
PEAK_SHAPES = ((1, 4096, 4096, 4096), (1, 2048, 2048, 2048), (4, 4096, 512, 512))


def step_clock() -> Callable[[], float]:
    """The clock to time steps by: on one thread this thread's CPU time, which time slices given to
    other processes on a busy machine do not inflate; else wall time."""
    return time.thread_time if torch.get_num_threads() == 1 else time.perf_counter


def fast_precision() -> str:
    """The precision the fast path runs in on this machine (its default, "auto")."""
    return resolve_precision("auto", torch.device("cpu"))


def matmul_peak(precision: str, repeats: int = 6) -> tuple[float, str]:
    """(FLOP/s, shape) of the fastest (batch, m x k) @ (batch, k x n) product in `precision` over
    `PEAK_SHAPES`, timed by `step_clock`, as the steps it is compared with."""
    clock = step_clock()
    dtype = torch.bfloat16 if precision == "bf16" else torch.float32
    best_flops, best_shape = 0.0, ""
    for batch, m, k, n in PEAK_SHAPES:
        a = torch.randn(batch, m, k, dtype=dtype)
        b = torch.randn(batch, k, n, dtype=dtype)
        torch.bmm(a, b)  # warm-up: oneDNN picks and JITs its kernel on first use
        fastest = float("inf")
        for _ in range(repeats):
            start = clock()
            torch.bmm(a, b)
            fastest = min(fastest, clock() - start)
        flops = 2.0 * batch * m * k * n / fastest
        if flops > best_flops:
            best_flops, best_shape = flops, f"{batch} x {m}x{k} @ {k}x{n}"
    return best_flops, best_shape


def sketch_head_flops(config: ModelConfig, points: int) -> float:
    """Matrix-product FLOPs of the sketch heads for one forward + backward (3x forward) at `points` per head."""
    width = config.sketch_width
    per_point = 2 * 2 * width + 2 * width * width * (config.sketch_layers - 2) + 2 * width
    return 3.0 * per_point * points * config.num_cylinders


# ---------------------------------------------------------------------------------------------
# Real inputs: prepared shapes and the shipped weights.


@dataclass
class BenchShape:
    """One prepared shape as tensors."""

    name: str
    voxels: torch.Tensor  # (1, 1, R, R, R) float
    points: torch.Tensor  # (P, 3) normalized
    occupancy: torch.Tensor  # (P,) 0 / 1 float


def default_shape_paths() -> list[Path]:
    """The example meshes of the source tree, sorted by name."""
    return sorted(EXAMPLES.glob("*.ply"))


def prepare_bench_shapes(paths: Sequence[str | Path]) -> list[BenchShape]:
    """Each mesh prepared with `secad prepare`'s defaults."""
    from secad.data.prepare import prepare_shape

    if not paths:
        raise SecadError("no shapes to benchmark on: pass --shape MESH (the examples/ folder was not found)")
    shapes = []
    for path in paths:
        prepared = prepare_shape(path)
        shapes.append(
            BenchShape(
                name=prepared.name,
                voxels=torch.from_numpy(np.asarray(prepared.voxels, dtype=np.float32))[None, None],
                points=torch.from_numpy(np.ascontiguousarray(prepared.points, dtype=np.float32)),
                occupancy=torch.from_numpy(np.asarray(prepared.occupancy, dtype=np.float32)),
            )
        )
    return shapes


def widen_sketch_heads(state: dict[str, torch.Tensor], factor: int) -> dict[str, torch.Tensor]:
    """The state with each sketch-head hidden unit repeated `factor` times and the weights that read
    them divided by `factor`: a network `factor` times as wide computing the same function."""
    if factor == 1:
        return dict(state)
    widened = dict(state)

    def repeat(key: str, *dims: int) -> torch.Tensor:
        tensor = state[key]
        for dim in dims:
            tensor = tensor.repeat_interleave(factor, dim=dim)
        return tensor

    widened["sketch_heads.first_xy"] = repeat("sketch_heads.first_xy", 2)
    widened["sketch_heads.first_z"] = repeat("sketch_heads.first_z", 2)
    widened["sketch_heads.first_bias"] = repeat("sketch_heads.first_bias", 1)
    layer = 0
    while f"sketch_heads.hidden_weights.{layer}" in state:
        widened[f"sketch_heads.hidden_weights.{layer}"] = repeat(f"sketch_heads.hidden_weights.{layer}", 1, 2) / factor
        widened[f"sketch_heads.hidden_biases.{layer}"] = repeat(f"sketch_heads.hidden_biases.{layer}", 1)
        layer += 1
    widened["sketch_heads.out_weight"] = repeat("sketch_heads.out_weight", 1) / factor
    return widened


def bench_state(weights: str | Path, width: int) -> tuple[ModelConfig, dict[str, torch.Tensor]]:
    """(model config at `width`, fp32 state dict) from a weights file, its heads widened to `width`."""
    data = read_checkpoint(weights)
    config = checkpoint_model_config(weights, data)
    if width % config.sketch_width:
        raise SecadError(f"--width {width} is not a multiple of the weights' sketch width {config.sketch_width}")
    state = {key: tensor.float() for key, tensor in data["model"].items()}
    factor = width // config.sketch_width
    return ModelConfig.from_dict({**config.to_dict(), "sketch_width": width}), widen_sketch_heads(state, factor)


def finetune_draws(shape: BenchShape, count: int, seed: int = 0) -> list[torch.Tensor]:
    """`count` point draws of FINETUNE_POINTS as the fine-tuner draws them."""
    sampler = PointSampler(shape.occupancy, FinetuneConfig().inside_fraction)
    generator = torch.Generator().manual_seed(seed)
    return [sampler.draw(FINETUNE_POINTS, generator) for _ in range(count)]


# ---------------------------------------------------------------------------------------------
# Fine-tune step.

Step = Callable[[torch.Tensor, torch.Tensor], None]  # (points (1, P, 3), target (1, P))


def project_finetune_step(
    config: ModelConfig, state: dict[str, torch.Tensor], voxels: torch.Tensor, impl: str, flush: bool
) -> Step:
    """One fine-tune step of the project's network, as `secad finetune` runs it (paper's Adam)."""
    network = SECADNet(config, impl=impl, precision=fast_precision() if impl == "fast" else "fp32")
    network.load_state_dict(state)
    finetune = FinetuneConfig()
    with flush_denormals(flush), torch.no_grad():
        latent = torch.nn.Parameter(network.encode(voxels).detach().clone())
    network.encoder.requires_grad_(False)
    parameters = [latent, *network.box_head.parameters(), *network.sketch_heads.parameters()]
    optimizer = make_adam(parameters, finetune.learning_rate, finetune.betas, impl)

    def step(points: torch.Tensor, target: torch.Tensor) -> None:
        with flush_denormals(flush):
            output = network.decode(latent, points)
            loss = secad_loss(output, target, config.eta, finetune.sketch_loss_weight).total
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()

    return step


def _flushed(step: Step) -> Step:
    def flushed_step(points: torch.Tensor, target: torch.Tensor) -> None:
        with flush_denormals(True):
            step(points, target)

    return flushed_step


def interleaved_ms(
    steps: dict[str, Step], shape: BenchShape, draws: Sequence[torch.Tensor], rounds: int, repeats: dict[str, int]
) -> dict[str, float]:
    """Median over `rounds` of each step's mean ms over `draws` (times `repeats[name]`), the steps
    taking turns round by round so that a change in the machine's load affects them alike."""
    clock = step_clock()
    batches = [(shape.points[index][None], shape.occupancy[index][None]) for index in draws]
    for step in steps.values():  # warm-up: oneDNN's kernel choice, the allocator's first blocks
        step(*batches[0])
    times: dict[str, list[float]] = {name: [] for name in steps}
    for _ in range(rounds):
        for name, step in steps.items():
            count = repeats.get(name, 1) * len(batches)
            start = clock()
            for index in range(count):
                step(*batches[index % len(batches)])
            times[name].append((clock() - start) / count * 1000.0)
    return {name: statistics.median(values) for name, values in times.items()}


def time_finetune_steps(
    config: ModelConfig,
    state: dict[str, torch.Tensor],
    shape: BenchShape,
    authors_code: str | Path | None = None,
    rounds: int = 3,
    draws: int = 4,
) -> dict[str, float]:
    """ms per fine-tune step: reference, reference_flushed, fast, and with `authors_code` the authors'
    own code as they run it (authors) and with subnormals flushed (authors_flushed)."""
    steps: dict[str, Step] = {
        "reference": project_finetune_step(config, state, shape.voxels, "reference", flush=False),
        "reference_flushed": project_finetune_step(config, state, shape.voxels, "reference", flush=True),
        "fast": project_finetune_step(config, state, shape.voxels, "fast", flush=True),
    }
    if authors_code is not None:
        from secad.train.bench_authors import authors_finetune_step

        steps["authors"] = authors_finetune_step(authors_code, state, config, shape.voxels)
        steps["authors_flushed"] = _flushed(authors_finetune_step(authors_code, state, config, shape.voxels))
    return interleaved_ms(steps, shape, finetune_draws(shape, draws), rounds, {"fast": 5})


# ---------------------------------------------------------------------------------------------
# Pre-train step.


@dataclass
class PretrainInputs:
    """A pre-training batch: per shape its voxels, points and targets (stacked), and the state."""

    voxels: torch.Tensor  # (B, 1, R, R, R)
    points: torch.Tensor  # (B, P, 3)
    target: torch.Tensor  # (B, P)
    config: ModelConfig
    state: dict[str, torch.Tensor] | None  # None: initialization


def pretrain_inputs(
    shapes: Sequence[BenchShape], config: ModelConfig, state: dict[str, torch.Tensor] | None, batch: int, points: int
) -> PretrainInputs:
    """`batch` shapes cycling through `shapes`, each with its own draw of `points` as training draws."""
    generator = torch.Generator().manual_seed(0)
    voxels, samples, targets = [], [], []
    for index in range(batch):
        shape = shapes[index % len(shapes)]
        draw = PointSampler(shape.occupancy, TrainConfig().inside_fraction).draw(points, generator)
        voxels.append(shape.voxels[0])
        samples.append(shape.points[draw])
        targets.append(shape.occupancy[draw])
    return PretrainInputs(torch.stack(voxels), torch.stack(samples), torch.stack(targets), config, state)


def _synthetic_inputs(batch: int, points: int) -> PretrainInputs:
    config = ModelConfig()
    generator = torch.Generator().manual_seed(0)
    coords = (torch.arange(config.voxel_resolution) + 0.5) / config.voxel_resolution - 0.5
    grid = torch.stack(torch.meshgrid(coords, coords, coords, indexing="ij"), -1)
    half = torch.tensor([0.3, 0.2, 0.15])
    voxels = (grid.abs() <= half).all(-1).float()[None, None].expand(batch, 1, -1, -1, -1).contiguous()
    samples = torch.rand(batch, points, 3, generator=generator) - 0.5
    return PretrainInputs(voxels, samples, (samples.abs() <= half).all(-1).float(), config, None)


def _pretrain_worker(
    impl: str, steps: int, warmup: int, inputs: PretrainInputs, threads: int | None, queue: Any
) -> None:
    configure_allocator()  # as the `secad` command does (a spawned process starts with malloc untuned)
    if threads is not None:
        torch.set_num_threads(threads)
    config = inputs.config
    torch.manual_seed(0)
    network = SECADNet(config, impl=impl, precision=fast_precision() if impl == "fast" else "fp32")
    if inputs.state is not None:
        network.load_state_dict(inputs.state)
    train = TrainConfig()
    optimizer = make_adam(network.parameters(), train.learning_rate, train.betas, impl)
    times = []
    with flush_denormals(impl == "fast"):
        for _ in range(warmup + steps):
            start = time.perf_counter()
            output = network(inputs.voxels, inputs.points)
            loss = secad_loss(output, inputs.target, config.eta, train.sketch_loss_weight).total
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            times.append(time.perf_counter() - start)
    peak_bytes = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024  # Linux reports KiB
    queue.put((sum(times[warmup:]) / steps * 1000.0, peak_bytes))


def time_pretrain_step(
    impl: str,
    steps: int,
    warmup: int = 1,
    batch: int = PRETRAIN_BATCH,
    points: int = PRETRAIN_POINTS,
    inputs: PretrainInputs | None = None,
    threads: int | None = None,
) -> tuple[float, int]:
    """(mean ms per pre-train step (wall time), peak resident bytes of the measuring process); without
    `inputs`, a synthetic box batch of `batch` x `points` and a freshly initialized network."""
    inputs = inputs or _synthetic_inputs(batch, points)
    context = multiprocessing.get_context("spawn")
    queue = context.Queue()
    process = context.Process(target=_pretrain_worker, args=(impl, steps, warmup, inputs, threads, queue))
    process.start()
    result = queue.get()
    process.join()
    return result


# ---------------------------------------------------------------------------------------------
# The command.


def run_step_benchmark(
    include_pretrain: bool = True,
    weights: str | Path | None = None,
    shapes: Sequence[str | Path] | None = None,
    width: int = PAPER_WIDTH,
    authors_code: str | Path | None = None,
    rounds: int = 3,
    threads: int | None = None,
) -> tuple[dict[str, Any], dict[str, Any]]:
    """(figures in the issue's JSON schema, details: the inputs, the measured peak, pre-train memory).

    `threads` sets torch's thread count (also in the pre-train processes); on one thread the fine-tune
    steps are timed by CPU time (`step_clock`)."""
    from secad.train.weights import shipped_weights_path

    if threads is not None:
        torch.set_num_threads(threads)
    allocator = configure_allocator()  # what every `secad` command runs under
    weights = Path(weights) if weights is not None else shipped_weights_path()
    config, state = bench_state(weights, width)
    bench_shapes = prepare_bench_shapes(list(shapes) if shapes else default_shape_paths())
    precision = fast_precision()
    with flush_denormals(True):
        peak, peak_shape = matmul_peak(precision)
    details: dict[str, Any] = {
        # what a fine-tune runs by default here (FinetuneConfig's "auto"): on a CPU without the fused
        # kernels that is the reference path with subnormals flushed, `reference_flushed`
        "default_impl": resolve_impl("auto", torch.device("cpu")),
        "fast_precision": precision,
        "matmul_peak_tflops": round(peak / 1e12, 3),
        "matmul_peak_shape": peak_shape,
        "threads": torch.get_num_threads(),
        "finetune_clock": "thread CPU time" if step_clock() is time.thread_time else "wall time",
        "allocator": allocator,
        "weights": str(weights),
        "sketch_width": width,
        "finetune_shape": bench_shapes[0].name,
    }
    figures = time_finetune_steps(config, state, bench_shapes[0], authors_code, rounds)
    finetune: dict[str, Any] = {name + "_ms": round(value, 2) for name, value in figures.items()}
    finetune["speedup"] = round(figures["reference"] / figures["fast"], 2)
    finetune["speedup_flushed"] = round(figures["reference_flushed"] / figures["fast"], 2)
    if authors_code is not None:
        finetune["reference_vs_authors"] = round(figures["reference"] / figures["authors"], 3)
        finetune["reference_vs_authors_flushed"] = round(figures["reference_flushed"] / figures["authors_flushed"], 3)
        finetune["speedup_vs_authors"] = round(figures["authors"] / figures["fast"], 2)
        finetune["speedup_vs_authors_flushed"] = round(figures["authors_flushed"] / figures["fast"], 2)
    flops = sketch_head_flops(config, FINETUNE_POINTS)
    finetune["roofline_fraction"] = round(flops / (figures["fast"] / 1000.0) / peak, 3)
    # The path a fine-tune takes here by default, against the peak of the precision it computes in (the
    # reference: fp32, whatever the fast path's precision).
    if details["default_impl"] == "fast":
        default_ms, default_peak = figures["fast"], peak
    else:
        default_ms = figures["reference_flushed"]
        if precision == "fp32":
            default_peak = peak
        else:
            with flush_denormals(True):
                default_peak = matmul_peak("fp32")[0]
            details["fp32_matmul_peak_tflops"] = round(default_peak / 1e12, 3)
    finetune["default_ms"] = round(default_ms, 2)
    finetune["default_roofline_fraction"] = round(flops / (default_ms / 1000.0) / default_peak, 3)
    results: dict[str, Any] = {"finetune": finetune}
    if include_pretrain:
        inputs = pretrain_inputs(bench_shapes, config, state, PRETRAIN_BATCH, PRETRAIN_POINTS)
        fast_pre_ms, fast_peak_bytes = time_pretrain_step("fast", steps=2, inputs=inputs, threads=threads)
        # One step of the reference is about a minute: its one-off set-up costs are negligible beside it.
        reference_pre_ms, reference_peak_bytes = time_pretrain_step(
            "reference", steps=1, warmup=0, inputs=inputs, threads=threads
        )
        flops = sketch_head_flops(config, PRETRAIN_BATCH * PRETRAIN_POINTS)
        results["pretrain"] = {
            "reference_ms": round(reference_pre_ms, 1),
            "fast_ms": round(fast_pre_ms, 1),
            "speedup": round(reference_pre_ms / fast_pre_ms, 2),
            "roofline_fraction": round(flops / (fast_pre_ms / 1000.0) / peak, 3),
        }
        details["pretrain_shapes"] = [shape.name for shape in bench_shapes]
        details["pretrain_fast_peak_memory_gib"] = round(fast_peak_bytes / 2**30, 2)
        details["pretrain_reference_peak_memory_gib"] = round(reference_peak_bytes / 2**30, 2)
    return results, details


def format_results(results: dict[str, Any], details: dict[str, Any]) -> str:
    """The step benchmark's figures as lines for the terminal."""
    lines = [
        f"fast path in {details['fast_precision']}; its matmul peak: {details['matmul_peak_tflops']:.3f} TFLOP/s "
        f"({details['matmul_peak_shape']}, "
        f"{details['threads']:.0f} threads); malloc policy {details['allocator']}"
    ]
    if details.get("default_impl") == "reference":
        lines.append("the default path here is the reference (no fused kernels on this CPU), with subnormals flushed")
    if "finetune_clock" in details:
        lines.append(f"fine-tune steps timed by {details['finetune_clock']}")
    if "weights" in details:
        lines.append(
            f"inputs: {details['weights']} at sketch width {details['sketch_width']}, fine-tune shape "
            f"{details['finetune_shape']}"
        )
    for name in ("finetune", "pretrain"):
        if name not in results:
            continue
        r = results[name]
        line = (
            f"{name}: reference {r['reference_ms']:.1f} ms/step, fast {r['fast_ms']:.1f} ms/step, "
            f"speedup {r['speedup']:.1f}x, sketch-head matmuls at {100 * r['roofline_fraction']:.0f}% of the peak"
        )
        if "reference_flushed_ms" in r:
            line += (
                f"; reference with subnormals flushed {r['reference_flushed_ms']:.1f} ms/step "
                f"({r['speedup_flushed']:.1f}x)"
            )
        lines.append(line)
        if "default_roofline_fraction" in r:
            lines.append(
                f"{name}, the default path here ({details.get('default_impl', 'fast')}): "
                f"{r['default_ms']:.1f} ms/step, sketch-head matmuls at "
                f"{100 * r['default_roofline_fraction']:.0f}% of its precision's peak"
            )
        if "authors_ms" in r:
            lines.append(
                f"{name}, the authors' code: {r['authors_ms']:.1f} ms/step as published "
                f"(reference / authors {r['reference_vs_authors']:.2f}, fast {r['speedup_vs_authors']:.1f}x faster), "
                f"{r['authors_flushed_ms']:.1f} ms/step with subnormals flushed "
                f"({r['reference_vs_authors_flushed']:.2f}, {r['speedup_vs_authors_flushed']:.1f}x)"
            )
    if "pretrain_fast_peak_memory_gib" in details:
        lines.append(
            f"pre-train step peak resident memory: fast {details['pretrain_fast_peak_memory_gib']:.2f} GiB, "
            f"reference {details['pretrain_reference_peak_memory_gib']:.2f} GiB"
        )
    return "\n".join(lines)
