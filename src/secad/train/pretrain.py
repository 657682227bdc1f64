"""Pre-training on a dataset of shapes, on one process or several with DistributedDataParallel.

Exact resumption: the shapes of each batch are a function of (seed, epoch, batch index) and the points
drawn from each shape a function of (seed, step, shape), so a resumed run that restores the model,
optimizer and step replays the very batches the killed run would have seen. The RNG states are saved
as well, for anything else that draws random numbers.

`torchrun --nproc-per-node K -m secad train ...` starts K processes; each reads its own shard of every
epoch's shape order, gradients are averaged by DDP (gloo on CPU, NCCL on GPU) and rank 0 alone writes
checkpoints, TensorBoard scalars and the progress bar.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.distributed as dist

from secad.atomic import check_writable
from secad.errors import InputError, OutputError, SecadError
from secad.model.config import ModelConfig
from secad.model.network import SECADNet, flush_denormals, resolve_impl, resolve_precision, select_device
from secad.train.checkpoints import checkpoint_model_config, load_module_state, read_checkpoint, save_checkpoint
from secad.train.config import TrainConfig, config_from_dict, config_to_dict
from secad.train.losses import secad_loss
from secad.train.optim import make_adam
from secad.train.sampling import PointSampler, check_inside_fraction

log = logging.getLogger(__name__)

LAST_CHECKPOINT = "last.pt"
BEST_CHECKPOINT = "best.pt"


@dataclass
class TrainOutcome:
    """Where a pre-training run ended: its last checkpoint and step."""

    last_checkpoint: Path
    network: SECADNet  # the trained network (unwrapped from DDP), on its device
    step: int


@dataclass
class ProcessGroup:
    """This process's place in a torch.distributed run (or a lone process)."""

    rank: int
    world_size: int
    local_rank: int
    device: torch.device

    @property
    def is_main(self) -> bool:
        """Rank 0, which writes checkpoints and logs."""
        return self.rank == 0


def init_process_group() -> ProcessGroup:
    """One process, or the torchrun group described by the environment (WORLD_SIZE > 1)."""
    world_size = int(os.environ.get("WORLD_SIZE", "1"))
    if world_size <= 1:
        return ProcessGroup(0, 1, 0, select_device())
    local_rank = int(os.environ.get("LOCAL_RANK", "0"))
    if torch.cuda.is_available():
        device = torch.device("cuda", local_rank)
        torch.cuda.set_device(device)
        backend = "nccl"
    else:
        device = torch.device("cpu")
        backend = "gloo"
    if not dist.is_initialized():
        dist.init_process_group(backend=backend)
    return ProcessGroup(dist.get_rank(), dist.get_world_size(), local_rank, device)


def _mix_seed(*values: int) -> int:
    """A deterministic 63-bit seed from integers (splitmix-style), independent of Python's hash salt."""
    state = 0x9E3779B97F4A7C15
    for value in values:
        state = (state ^ (value & 0xFFFFFFFFFFFFFFFF)) * 0xBF58476D1CE4E5B9 & 0xFFFFFFFFFFFFFFFF
        state ^= state >> 31
    return state & 0x7FFFFFFFFFFFFFFF


class ShardedBatches:
    """Which shapes each rank trains on at each step, and the points it draws from them."""

    def __init__(self, count: int, batch_size: int, group: ProcessGroup, seed: int) -> None:
        if batch_size % group.world_size:
            raise SecadError(f"batch size {batch_size} does not split over {group.world_size} processes")
        self.count = count
        self.group = group
        self.seed = seed
        per_rank_shapes = count // group.world_size
        if per_rank_shapes == 0:
            raise SecadError(f"{count} shapes cannot feed {group.world_size} processes")
        self.per_rank_batch = min(batch_size // group.world_size, per_rank_shapes)
        self.steps_per_epoch = per_rank_shapes // self.per_rank_batch

    def shapes(self, step: int) -> list[int]:
        """The shape indices of this rank's batches in one epoch."""
        epoch, position = divmod(step, self.steps_per_epoch)
        order = torch.randperm(self.count, generator=torch.Generator().manual_seed(_mix_seed(self.seed, epoch)))
        shard = order[self.group.rank :: self.group.world_size]
        start = position * self.per_rank_batch
        return shard[start : start + self.per_rank_batch].tolist()

    def point_choice(
        self, step: int, shape: int, occupancy: np.ndarray, wanted: int, inside_fraction: float | None
    ) -> torch.Tensor:
        """The same points for the same (seed, step, shape), so a resumed run draws what it would have."""
        generator = torch.Generator().manual_seed(_mix_seed(self.seed, step, shape, 1))
        return PointSampler(torch.from_numpy(occupancy), inside_fraction).draw(wanted, generator)


def load_batch(
    shapes: Any,
    indices: list[int],
    points_per_shape: int,
    batches: ShardedBatches,
    step: int,
    device: torch.device,
    inside_fraction: float | None = None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The voxels, points and occupancies of a batch of shapes, on the device."""
    voxels, points, targets = [], [], []
    for index in indices:
        shape_points, occupancy = shapes.samples(index)
        chosen = batches.point_choice(step, index, occupancy, points_per_shape, inside_fraction).numpy()
        voxels.append(torch.from_numpy(shapes.voxels(index).astype(np.float32)))
        points.append(torch.from_numpy(shape_points[chosen]))
        targets.append(torch.from_numpy(occupancy[chosen]))
    return (
        torch.stack(voxels)[:, None].to(device),
        torch.stack(points).to(device),
        torch.stack(targets).to(device),
    )


def _rng_state() -> dict[str, Any]:
    state: dict[str, Any] = {"torch": torch.get_rng_state()}
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def _set_rng_state(state: dict[str, Any]) -> None:
    torch.set_rng_state(state["torch"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def _total_steps(config: TrainConfig, batches: ShardedBatches) -> int:
    if config.steps is not None:
        return config.steps
    return config.epochs * batches.steps_per_epoch


def evaluate(network: SECADNet, shapes: Any, config: TrainConfig, device: torch.device) -> dict[str, float]:
    """Mean losses and occupancy accuracy / recall / IoU over a validation file, on fixed points."""
    network.eval()
    batches = ShardedBatches(len(shapes), 1, ProcessGroup(0, 1, 0, device), config.seed)
    sums = {"loss": 0.0, "reconstruction": 0.0, "sketch": 0.0}
    hits = positives = true_positives = predicted_or_true = total = 0
    with torch.no_grad():
        for start in range(0, len(shapes), config.batch_size):
            indices = list(range(start, min(start + config.batch_size, len(shapes))))
            voxels, points, target = load_batch(shapes, indices, config.points_per_shape, batches, -1, device)
            output = network(voxels, points)
            losses = secad_loss(output, target, network.config.eta, config.sketch_loss_weight)
            for key, value in (
                ("loss", losses.total),
                ("reconstruction", losses.reconstruction),
                ("sketch", losses.sketch),
            ):
                sums[key] += value.item() * len(indices)
            predicted, truth = output.occupancy >= 0.5, target >= 0.5
            hits += (predicted == truth).sum().item()
            positives += truth.sum().item()
            true_positives += (predicted & truth).sum().item()
            predicted_or_true += (predicted | truth).sum().item()
            total += truth.numel()
    network.train()
    metrics = {key: value / len(shapes) for key, value in sums.items()}
    metrics["accuracy"] = hits / max(total, 1)
    metrics["recall"] = true_positives / max(positives, 1)
    metrics["iou"] = true_positives / max(predicted_or_true, 1)
    return metrics


def train(
    data: str | Path,
    run_dir: str | Path,
    config: TrainConfig | None = None,
    model_config: ModelConfig | None = None,
    *,
    val: str | Path | None = None,
    resume: bool = False,
    progress: bool = True,
) -> TrainOutcome:
    """Pre-train on `data`; returns the last checkpoint's path and the network. See the module docstring.

    On `resume`, the run's saved settings apply; a `config` given then only sets how long it runs.
    """
    from secad.data.dataset import ShapeFile

    run_dir = Path(run_dir)
    group = init_process_group()
    if group.is_main:
        # Now, not after the data is loaded or at the first checkpoint: a run folder that cannot be
        # written (read-only, full, not a folder) is a clear error naming it.
        try:
            run_dir.mkdir(parents=True, exist_ok=True)
        except OSError as error:
            raise OutputError(run_dir, f"cannot create the run folder ({error.strerror})", error.errno) from error
        check_writable(run_dir / LAST_CHECKPOINT)
    last_path = run_dir / LAST_CHECKPOINT
    checkpoint: dict[str, Any] | None = None
    if resume:
        if not last_path.is_file():
            raise InputError(last_path, "no checkpoint to resume from")
        checkpoint = read_checkpoint(last_path)
        model_config = checkpoint_model_config(last_path, checkpoint)
        saved = config_from_dict(TrainConfig, checkpoint.get("train_config", {}), str(last_path))
        # The run goes on with its own settings; only how long it runs may be changed on resuming.
        config = saved if config is None else dataclasses.replace(saved, epochs=config.epochs, steps=config.steps)
    config = config or TrainConfig()
    check_inside_fraction(config.inside_fraction)
    model_config = model_config or ModelConfig()
    torch.manual_seed(config.seed)
    shapes = ShapeFile(data)
    if shapes.layout.resolution != model_config.voxel_resolution:
        raise InputError(
            data, f"voxels are {shapes.layout.resolution}^3, the model needs {model_config.voxel_resolution}^3"
        )
    val_shapes = ShapeFile(val) if val is not None else None
    batches = ShardedBatches(len(shapes), config.batch_size, group, config.seed)
    total_steps = _total_steps(config, batches)
    points_per_shape = config.points_per_shape

    impl, precision = resolve_impl(config.impl, group.device), resolve_precision(config.precision, group.device)
    network = SECADNet(model_config, impl=impl, precision=precision).to(group.device)
    optimizer = make_adam(network.parameters(), config.learning_rate, config.betas, impl)
    step, best = 0, math.inf
    if checkpoint is not None:
        load_module_state(network, checkpoint["model"], last_path, "model")
        optimizer.load_state_dict(checkpoint["optimizer"])
        step = int(checkpoint["step"])
        best = float(checkpoint.get("best_metric", math.inf))
        _set_rng_state(checkpoint["rng"])
    trained: torch.nn.Module = network
    if group.world_size > 1:
        trained = torch.nn.parallel.DistributedDataParallel(
            network, device_ids=[group.device.index] if group.device.type == "cuda" else None
        )

    def save(path: Path, metric: float) -> None:
        save_checkpoint(
            path,
            {
                "model_config": model_config.to_dict(),
                "train_config": config_to_dict(config),
                "model": network.state_dict(),
                "optimizer": optimizer.state_dict(),
                "step": step,
                "epoch": step // batches.steps_per_epoch,
                "rng": _rng_state(),
                "best_metric": metric,
            },
        )

    writer = None
    bar = None
    if group.is_main:
        from torch.utils.tensorboard import SummaryWriter
        from tqdm import tqdm

        writer = SummaryWriter(str(run_dir / "tensorboard"))
        bar = tqdm(total=total_steps, initial=step, desc="train", unit="step", disable=not progress)
    window_start, window_steps = time.perf_counter(), 0
    try:
        with flush_denormals(config.impl != "reference"):
            while step < total_steps:
                indices = batches.shapes(step)
                voxels, points, target = load_batch(
                    shapes, indices, points_per_shape, batches, step, group.device, config.inside_fraction
                )
                output = trained(voxels, points)
                losses = secad_loss(output, target, model_config.eta, config.sketch_loss_weight)
                optimizer.zero_grad(set_to_none=True)
                losses.total.backward()
                optimizer.step()
                step += 1
                window_steps += 1
                epoch_done = step % batches.steps_per_epoch == 0
                if not group.is_main:
                    continue
                assert bar is not None and writer is not None
                loss = losses.total.item()
                bar.update(1)
                bar.set_postfix(loss=f"{loss:.4f}", refresh=False)
                if step % config.log_every == 0 or step == total_steps:
                    with torch.no_grad():
                        predicted, truth = output.occupancy >= 0.5, target >= 0.5
                        accuracy = (predicted == truth).float().mean().item()
                        recall = ((predicted & truth).sum() / truth.sum().clamp(min=1)).item()
                    elapsed = time.perf_counter() - window_start
                    writer.add_scalar("train/loss", loss, step)
                    writer.add_scalar("train/reconstruction", losses.reconstruction.item(), step)
                    writer.add_scalar("train/sketch", losses.sketch.item(), step)
                    writer.add_scalar("train/accuracy", accuracy, step)
                    writer.add_scalar("train/recall", recall, step)
                    writer.add_scalar("train/learning_rate", optimizer.param_groups[0]["lr"], step)
                    writer.add_scalar("train/steps_per_s", window_steps / max(elapsed, 1e-9), step)
                    window_start, window_steps = time.perf_counter(), 0
                epoch = step // batches.steps_per_epoch
                if epoch_done and val_shapes is not None and epoch % config.val_every_epochs == 0:
                    metrics = evaluate(network, val_shapes, config, group.device)
                    for key, value in metrics.items():
                        writer.add_scalar(f"val/{key}", value, step)
                    if metrics["loss"] < best:
                        best = metrics["loss"]
                        save(run_dir / BEST_CHECKPOINT, best)
                elif epoch_done and val_shapes is None and loss < best:
                    best = loss  # without validation data, the best epoch-end training loss
                    save(run_dir / BEST_CHECKPOINT, best)
                if epoch_done or step % config.checkpoint_every == 0 or step == total_steps:
                    save(last_path, best)
        if group.is_main and not (run_dir / BEST_CHECKPOINT).is_file():
            save(run_dir / BEST_CHECKPOINT, best)  # a run shorter than an epoch: its end is its best
    finally:
        if bar is not None:
            bar.close()
        if writer is not None:
            writer.close()
    if group.world_size > 1:
        dist.barrier()
    return TrainOutcome(last_path, network, step)
