"""Several shapes fine-tuned together, one optimizer step for all of them per step.

`finetune_shapes` gives each shape what `finetune_shape` gives it: the same start, the same point
draws (each fit has its own sampler and generator, seeded alike), the same loss and the same Adam
update, since the stacked copies (`secad.model.shape_batch.ShapeBatch`) share no parameter and the
summed loss gives each copy its own loss's gradient. The two candidate fits of the "guarded"
weighting are two entries of the batch. What changes is the work per step: the sketch heads of all
fits run as one set of batched products and fused passes, and the step's fixed costs are paid once.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import torch

from secad.errors import SecadError
from secad.model.config import ModelConfig
from secad.model.network import flush_denormals, resolve_impl, resolve_precision, select_device
from secad.model.shape_batch import ShapeBatch
from secad.train.config import FinetuneConfig
from secad.train.finetune import (
    EVALUATION_BATCH,
    FinetunedState,
    _decoder_network,
    _guarded,
    _network_for,
    finetune_shape,
    input_bounds,
)
from secad.train.losses import occupancy_iou, secad_loss
from secad.train.optim import make_adam
from secad.train.sampling import PointSampler, check_inside_fraction

if TYPE_CHECKING:
    from secad.data.shape import PreparedShape


@dataclasses.dataclass
class _Fit:
    """One entry of the batch: a shape and the weighting its fit uses."""

    shape: PreparedShape
    weighting: str
    points: torch.Tensor
    target: torch.Tensor
    sampler: PointSampler
    generator: torch.Generator
    reweight_after: int | None
    metrics: dict[str, float] = dataclasses.field(default_factory=dict)


def finetune_shapes(
    shapes: Sequence[PreparedShape],
    weights: str | Path | None = None,
    config: FinetuneConfig | None = None,
    *,
    progress: bool = True,
    model_config: ModelConfig | None = None,
) -> list[FinetunedState]:
    """Fine-tune every shape as `finetune_shape` does (same config, same result to rounding), all in
    one batched step per step; the reference implementation runs them one at a time."""
    config = config or FinetuneConfig()
    pretrained = weights is not None
    steps = config.steps_for(pretrained)
    if steps < 0 or config.points_per_step < 1:
        raise SecadError(f"invalid fine-tune config: {config}")
    check_inside_fraction(config.inside_fraction)
    weighting = config.weighting_for(pretrained)
    if resolve_impl(config.impl, select_device()) != "fast" or len(shapes) == 0:
        return [finetune_shape(s, weights, config, progress=progress, model_config=model_config) for s in shapes]
    from tqdm import tqdm

    torch.manual_seed(config.seed)
    device = select_device()
    network = _network_for(weights, model_config).to(device)
    network.impl, network.precision = "fast", resolve_precision(config.precision, device)
    resolution = network.config.voxel_resolution
    candidates = ("balanced", "reweighted") if weighting == "guarded" else (weighting,)
    fits: list[_Fit] = []
    for shape in shapes:
        if shape.voxels.shape != (resolution,) * 3:
            raise SecadError(
                f"shape {shape.name!r}: voxels of {shape.voxels.shape} do not fit the model ({resolution}^3)"
            )
        target = torch.from_numpy(np.asarray(shape.occupancy, dtype=np.float32)).to(device)
        points = torch.from_numpy(np.ascontiguousarray(shape.points, dtype=np.float32)).to(device)
        for candidate in candidates:
            reweight_after = None
            if candidate == "reweighted" and config.inside_fraction is not None:
                reweight_after = 0 if pretrained else steps // 2
            sampler = PointSampler(target.cpu(), config.inside_fraction)
            generator = torch.Generator().manual_seed(config.seed)
            fits.append(_Fit(shape, candidate, points, target, sampler, generator, reweight_after))
    wanted = config.points_per_step
    sizes = {wanted if fit.sampler.inside_fraction is not None else min(wanted, fit.sampler.count) for fit in fits}
    if len(sizes) > 1:  # uniform draws from shapes with fewer samples than a step wants: unequal draws
        return [finetune_shape(s, weights, config, progress=progress, model_config=model_config) for s in shapes]

    with flush_denormals(True):
        with torch.no_grad():
            codes = {}
            for shape in shapes:
                voxels = torch.from_numpy(np.asarray(shape.voxels, dtype=np.float32)).to(device)[None, None]
                codes[id(shape)] = network.encode(voxels)[0]
            latents = torch.stack([codes[id(fit.shape)] for fit in fits])
        batch = ShapeBatch(network, latents).to(device)
        optimizer = make_adam(batch.parameters(), config.learning_rate, config.betas, "fast")
        bar = tqdm(range(steps), desc=f"fine-tune {len(shapes)} shapes", disable=not progress, unit="step")
        output = targets = point_weights = None
        for step in bar:
            indices = [fit.sampler.draw(config.points_per_step, fit.generator).to(device) for fit in fits]
            targets = torch.stack([fit.target[index] for fit, index in zip(fits, indices, strict=True)])
            point_weights = _point_weights(fits, targets, step)
            points = torch.stack([fit.points[index] for fit, index in zip(fits, indices, strict=True)])
            output = batch.decode(points)
            losses = secad_loss(output, targets, network.config.eta, config.sketch_loss_weight, point_weights)
            optimizer.zero_grad(set_to_none=True)
            # The sum of the fits' own losses (secad_loss averages over the batch).
            (losses.total * len(fits)).backward()
            optimizer.step()
            if step + 1 in config.record_iou_at:
                for index, fit in enumerate(fits):
                    state = _state(batch, index, fit, network.config, step + 1)
                    fit.metrics[f"iou@{step + 1}"] = _sample_iou(state, fit)
        final_losses = _entry_losses(output, targets, point_weights, network.config.eta, config.sketch_loss_weight)

    results = []
    for index, fit in enumerate(fits):
        state = _state(batch, index, fit, network.config, steps)
        state.metrics = {**fit.metrics, "iou": _sample_iou(state, fit)}
        if final_losses is not None:
            state.metrics["loss"] = final_losses[index]
        results.append(state)
    if weighting != "guarded":
        return results
    return [_guarded(results[2 * i], results[2 * i + 1]) for i in range(len(shapes))]


def _point_weights(fits: Sequence[_Fit], targets: torch.Tensor, step: int) -> torch.Tensor | None:
    """(K, P) loss weights, ones for the fits that are not reweighted at this step; None if none is."""
    rows = []
    for fit, target in zip(fits, targets, strict=True):
        weights = None
        if fit.reweight_after is not None and step >= fit.reweight_after:
            weights = fit.sampler.loss_weights(target)
        rows.append(weights)
    if all(row is None for row in rows):
        return None
    ones = torch.ones_like(targets[0])
    return torch.stack([ones if row is None else row for row in rows])


def _entry_losses(output, targets, point_weights, eta: float, sketch_weight: float) -> list[float] | None:  # noqa: ANN001
    if output is None:
        return None
    losses = []
    with torch.no_grad():
        for index in range(targets.shape[0]):
            part = dataclasses.replace(
                output,
                occupancy=output.occupancy[index : index + 1],
                cylinder_occupancy=output.cylinder_occupancy[index : index + 1],
                sketch_sdf=output.sketch_sdf[index : index + 1],
                z_box=output.z_box[index : index + 1],
                boxes=dataclasses.replace(
                    output.boxes,
                    quaternion=output.boxes.quaternion[index : index + 1],
                    center=output.boxes.center[index : index + 1],
                    half_height=output.boxes.half_height[index : index + 1],
                ),
            )
            weights = None if point_weights is None else point_weights[index : index + 1]
            losses.append(float(secad_loss(part, targets[index : index + 1], eta, sketch_weight, weights).total))
    return losses


def _state(batch: ShapeBatch, index: int, fit: _Fit, model_config: ModelConfig, steps: int) -> FinetunedState:
    latent, box_head, sketch_heads = batch.entry(index)
    return FinetunedState(
        model_config=model_config,
        latent=latent,
        box_head=box_head,
        sketch_heads=sketch_heads,
        name=fit.shape.name,
        center=np.asarray(fit.shape.center, dtype=np.float64),
        scale=float(fit.shape.scale),
        steps=steps,
        metrics={},
        bounds=input_bounds(fit.shape),
    )


def _sample_iou(state: FinetunedState, fit: _Fit) -> float:
    """The IoU on all the shape's samples in fp32, as `finetune_shape` reports it."""
    network = _decoder_network(state).to(fit.points.device)
    latent = state.latent[None].float().to(fit.points.device)
    with torch.no_grad(), flush_denormals(True):
        chunks = torch.split(fit.points, EVALUATION_BATCH)
        occupancy = torch.cat([network.decode(latent, chunk[None]).occupancy[0] for chunk in chunks])
    return occupancy_iou(occupancy, fit.target)
