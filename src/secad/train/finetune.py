"""Per-shape fine-tuning (the paper's test-time optimization) and the fine-tuned state file.

The encoder gives the initial shape code z; then z, the box head and the sketch heads are optimized on
that one shape's occupancy samples. The result is a small state (z, box parameters, head weights and
the shape's normalization) that `shape_field` turns into the plain data the CAD converter reads.
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Callable, Collection
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from torch import nn

from secad.errors import InputError, SecadError
from secad.model.config import ModelConfig
from secad.model.network import SECADNet, flush_denormals, resolve_impl, resolve_precision, select_device
from secad.shape_field import ExtrusionField, ShapeField
from secad.train.checkpoints import (
    FINETUNED_FORMAT,
    FORMAT_VERSION,
    atomic_torch_save,
    checkpoint_model_config,
    load_module_state,
    read_checkpoint,
    read_torch_file,
)
from secad.train.config import FinetuneConfig
from secad.train.losses import occupancy_iou, secad_loss
from secad.train.optim import make_adam
from secad.train.sampling import PointSampler, check_inside_fraction

if TYPE_CHECKING:
    from secad.data.shape import PreparedShape

log = logging.getLogger(__name__)

EVALUATION_BATCH = 65536  # points per forward pass when evaluating a fine-tuned field


@dataclass
class FinetunedState:
    """A shape's fine-tuned network, as plain tensors: its latent code, box and sketch head weights, normalization and
    input bounds, and the fit's metrics."""

    model_config: ModelConfig
    latent: torch.Tensor  # (Z,) the optimized shape code
    box_head: dict[str, torch.Tensor]
    sketch_heads: dict[str, torch.Tensor]
    name: str
    center: np.ndarray  # (3,) normalization centre, input units
    scale: float  # normalization scale, input units per normalized unit
    steps: int = 0
    metrics: dict[str, float] = field(default_factory=dict)  # e.g. final loss and IoU on all samples
    # (2, 3) the input's bounding box (normalized), from its surface samples: where the model was fitted
    bounds: np.ndarray | None = None

    def boxes(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(N, 4) quaternions, (N, 3) centres, (N,) half-heights of the fine-tuned extrusion boxes."""
        network = _decoder_network(self)
        with torch.no_grad():
            boxes = network.box_head(self.latent[None].float())
        return (
            boxes.quaternion[0].double().numpy(),
            boxes.center[0].double().numpy(),
            boxes.half_height[0].double().numpy(),
        )


def _network_for(weights: str | Path | None, model_config: ModelConfig | None) -> SECADNet:
    if weights is None:
        return SECADNet(model_config or ModelConfig())
    data = read_checkpoint(weights)
    config = checkpoint_model_config(weights, data)
    if model_config is not None and model_config != config:
        raise SecadError(f"{weights}: its model config differs from the one requested")
    network = SECADNet(config)
    load_module_state(network, data["model"], weights, "model")
    return network


def finetune_shape(
    shape: PreparedShape,
    weights: str | Path | None = None,
    config: FinetuneConfig | None = None,
    *,
    progress: bool = True,
    model_config: ModelConfig | None = None,
    snapshot_at: Collection[int] = (),
    on_snapshot: Callable[[FinetunedState], None] | None = None,
) -> FinetunedState:
    """Fine-tune the network on one prepared shape; without `weights`, start from initialization.

    `model_config` chooses the architecture when there are no weights (the paper's by default).
    With the weighting "guarded" (the default from weights, `FinetuneConfig.weighting_for`) it runs
    the balanced and the reweighted fine-tune from the same start and keeps the reweighted one unless
    it collapsed (`keeps_reweighted`); its metrics name the choice and both IoUs on the samples.
    `on_snapshot` receives the state after each step count in `snapshot_at` (a copy, with its IoU on
    all samples; for "guarded", the one kept at that count), so one long run gives the
    result of every shorter schedule (benchmarks/finetune_schedule.py).
    """
    config = config or FinetuneConfig()
    pretrained = weights is not None
    steps = config.steps_for(pretrained)
    if steps < 0 or config.points_per_step < 1:
        raise SecadError(f"invalid fine-tune config: {config}")
    check_inside_fraction(config.inside_fraction)
    weighting = config.weighting_for(pretrained)
    if weighting != "guarded":
        return _finetune_once(
            shape, weights, config, weighting, progress, model_config, snapshot_at, on_snapshot, pretrained
        )

    candidates: dict[str, FinetunedState] = {}
    snapshots: dict[str, dict[int, FinetunedState]] = {}
    for candidate in ("balanced", "reweighted"):
        kept = snapshots.setdefault(candidate, {})
        candidates[candidate] = _finetune_once(
            shape,
            weights,
            config,
            candidate,
            progress,
            model_config,
            snapshot_at,
            (lambda state, kept=kept: kept.__setitem__(state.steps, state)) if on_snapshot else None,
            pretrained,
        )
    if on_snapshot is not None:
        for count in sorted(snapshots["balanced"]):
            on_snapshot(_guarded(snapshots["balanced"][count], snapshots["reweighted"][count]))
    return _guarded(candidates["balanced"], candidates["reweighted"])


# The reweighted fit has collapsed when its IoU on the shape's samples is under this share of the
# balanced fit's: on the thinnest plates (a part under a voxel thick) the unbiased objective can let
# the part vanish, to a small fraction of the balanced fit's IoU.
COLLAPSE_RATIO = 0.5


def keeps_reweighted(iou_balanced: float, iou_reweighted: float) -> bool:
    """Whether "guarded" keeps the reweighted fit, from the two fits' IoUs on the shape's samples."""
    return iou_reweighted >= COLLAPSE_RATIO * iou_balanced


def _guarded(balanced: FinetunedState, reweighted: FinetunedState) -> FinetunedState:
    keep = keeps_reweighted(balanced.metrics["iou"], reweighted.metrics["iou"])
    chosen, name = (reweighted, "reweighted") if keep else (balanced, "balanced")
    metrics = {
        **chosen.metrics,
        "iou_balanced": balanced.metrics["iou"],
        "iou_reweighted": reweighted.metrics["iou"],
        "reweighted": float(name == "reweighted"),
    }
    return dataclasses.replace(chosen, metrics=metrics)


def _finetune_once(
    shape: PreparedShape,
    weights: str | Path | None,
    config: FinetuneConfig,
    weighting: str,
    progress: bool,
    model_config: ModelConfig | None,
    snapshot_at: Collection[int],
    on_snapshot: Callable[[FinetunedState], None] | None,
    pretrained: bool,
) -> FinetunedState:
    """One fine-tune with one weighting ("balanced" or "reweighted")."""
    from tqdm import tqdm

    steps = config.steps_for(pretrained)
    # The first step whose loss carries importance weights: from weights at once; from initialization
    # after half the steps, since the unbiased objective, like the uniform draw, lets a fresh network
    # collapse to empty (tests/test_train_finetune.py, the thin plate).
    reweight_after = None
    if weighting == "reweighted" and config.inside_fraction is not None:
        reweight_after = 0 if pretrained else steps // 2
    torch.manual_seed(config.seed)
    device = select_device()
    network = _network_for(weights, model_config).to(device)
    network.impl = resolve_impl(config.impl, device)
    network.precision = resolve_precision(config.precision, device)
    resolution = network.config.voxel_resolution
    if shape.voxels.shape != (resolution,) * 3:
        raise SecadError(f"shape {shape.name!r}: voxels of {shape.voxels.shape} do not fit the model ({resolution}^3)")
    points = torch.from_numpy(np.ascontiguousarray(shape.points, dtype=np.float32)).to(device)
    target = torch.from_numpy(np.asarray(shape.occupancy, dtype=np.float32)).to(device)
    voxels = torch.from_numpy(np.asarray(shape.voxels, dtype=np.float32)).to(device)[None, None]
    generator = torch.Generator().manual_seed(config.seed)

    # subnormals keep IEEE arithmetic only where the authors' computation is asked for by name
    with flush_denormals(config.impl != "reference"):
        with torch.no_grad():
            latent = nn.Parameter(network.encode(voxels).detach().clone())
        network.encoder.requires_grad_(False)
        parameters = [latent, *network.box_head.parameters(), *network.sketch_heads.parameters()]
        # Constructing a torch optimizer imports torch._dynamo (seconds on a laptop CPU), which a
        # zero-step fit, the refinement's proposal, never uses.
        optimizer = make_adam(parameters, config.learning_rate, config.betas, network.impl) if steps else None
        sampler = PointSampler(target.cpu(), config.inside_fraction)
        label = f"fine-tune {shape.name}" + (f" ({weighting})" if config.weighting_for(pretrained) == "guarded" else "")
        bar = tqdm(range(steps), desc=label, disable=not progress, unit="step")
        losses = None
        metrics: dict[str, float] = {}

        def sample_iou() -> float:
            # In fp32, as the CAD conversion evaluates the field: a fit that hovers at the surface can
            # be inside at some samples in bf16 and nowhere in fp32 (a thin part can score a fair IoU
            # in bf16 and convert to an empty model), and "guarded" must judge the model the
            # conversion will see.
            training_precision, network.precision = network.precision, "fp32"
            try:
                with torch.no_grad():
                    chunks = torch.split(points, EVALUATION_BATCH)
                    occupancy = torch.cat([network.decode(latent, chunk[None]).occupancy[0] for chunk in chunks])
            finally:
                network.precision = training_precision
            return occupancy_iou(occupancy, target)

        def state_now(done: int, state_metrics: dict[str, float]) -> FinetunedState:
            return FinetunedState(
                model_config=network.config,
                latent=latent.detach()[0].float().cpu().clone(),
                box_head={k: v.detach().cpu().clone() for k, v in network.box_head.state_dict().items()},
                sketch_heads={k: v.detach().cpu().clone() for k, v in network.sketch_heads.state_dict().items()},
                name=shape.name,
                center=np.asarray(shape.center, dtype=np.float64),
                scale=float(shape.scale),
                steps=done,
                metrics=state_metrics,
                bounds=input_bounds(shape),
            )

        for step in bar:
            index = sampler.draw(config.points_per_step, generator).to(device)
            drawn_target = target[index][None]
            reweighted = reweight_after is not None and step >= reweight_after
            point_weights = sampler.loss_weights(drawn_target) if reweighted else None
            output = network.decode(latent, points[index][None])
            losses = secad_loss(output, drawn_target, network.config.eta, config.sketch_loss_weight, point_weights)
            assert optimizer is not None  # steps > 0 inside the loop
            optimizer.zero_grad(set_to_none=True)
            losses.total.backward()
            optimizer.step()
            bar.set_postfix(loss=f"{losses.total.item():.4f}", refresh=False)
            if step + 1 in config.record_iou_at:
                metrics[f"iou@{step + 1}"] = sample_iou()
            if on_snapshot is not None and step + 1 in snapshot_at and step + 1 < steps:
                on_snapshot(state_now(step + 1, {"iou": sample_iou(), "loss": float(losses.total.item())}))
        metrics["iou"] = sample_iou()
        if losses is not None:
            metrics["loss"] = float(losses.total.item())
    final = state_now(steps, metrics)
    if on_snapshot is not None and steps in snapshot_at:
        on_snapshot(final)
    return final


def input_bounds(shape: PreparedShape) -> np.ndarray | None:
    """(2, 3) lower and upper corner of the shape's surface samples (normalized), or None without any.

    The samples lie on the input's surface, so their box is the input's bounding box up to the gap
    between samples (8,192 of them by default); the conversion grows it by a voxel anyway."""
    points = np.asarray(shape.surface_points, dtype=np.float64).reshape(-1, 3)
    points = points[np.isfinite(points).all(axis=1)]
    if len(points) == 0:
        return None
    lower, upper = points.min(axis=0), points.max(axis=0)
    return np.stack([lower, upper]) if (lower < upper).all() else None


def save_finetuned(state: FinetunedState, path: str | Path) -> None:
    """Write the fine-tuned state as a small torch file, whole or not at all."""
    payload: dict[str, Any] = {
        "format": FINETUNED_FORMAT,
        "format_version": FORMAT_VERSION,
        "model_config": state.model_config.to_dict(),
        "latent": state.latent,
        "box_head": state.box_head,
        "sketch_heads": state.sketch_heads,
        "name": state.name,
        "center": [float(c) for c in state.center],
        "scale": float(state.scale),
        "steps": int(state.steps),
        "metrics": {k: float(v) for k, v in state.metrics.items()},
    }
    if state.bounds is not None:
        payload["bounds"] = np.asarray(state.bounds, dtype=np.float64).tolist()
    atomic_torch_save(payload, path)


def load_finetuned(path: str | Path) -> FinetunedState:
    """A fine-tuned state file, read with weights_only=True and checked; InputError naming the file otherwise."""
    data = read_torch_file(path, FINETUNED_FORMAT)
    try:
        config = checkpoint_model_config(path, data)
        state = FinetunedState(
            model_config=config,
            latent=data["latent"],
            box_head=data["box_head"],
            sketch_heads=data["sketch_heads"],
            name=str(data["name"]),
            center=np.asarray(data["center"], dtype=np.float64),
            scale=float(data["scale"]),
            steps=int(data["steps"]),
            metrics=dict(data["metrics"]),
            # states written before the bounds were kept have none: their models are not trimmed
            bounds=np.asarray(data["bounds"], dtype=np.float64) if "bounds" in data else None,
        )
    except KeyError as error:
        raise InputError(path, f"fine-tuned state lacks {error}") from error
    except (TypeError, ValueError, OverflowError) as error:  # e.g. a text centre, or steps that are not a count
        raise InputError(path, f"fine-tuned state has a value of the wrong type ({error})") from error
    if not isinstance(state.latent, torch.Tensor) or state.latent.shape != (config.latent_dim,):
        raise InputError(path, f"latent code does not have shape ({config.latent_dim},)")
    if state.center.shape != (3,) or not np.isfinite(state.center).all():
        raise InputError(path, f"normalization centre {state.center.tolist()} is not three finite numbers")
    if not (np.isfinite(state.scale) and state.scale > 0):
        raise InputError(path, f"normalization scale {state.scale} is not a positive number")
    bounds = state.bounds
    if bounds is not None and (
        bounds.shape != (2, 3) or not np.isfinite(bounds).all() or not (bounds[0] < bounds[1]).all()
    ):
        raise InputError(path, f"input bounds {state.bounds.tolist()} are not a lower and an upper corner")
    _decoder_network(state, path)  # checks the head weights against the config
    # A NaN or infinite weight gives a NaN field, which the converter would turn into empty sketches
    # and a confusing "no valid solid" far from the cause.
    for what, tensors in (
        ("latent code", {"latent": state.latent}),
        ("box head", state.box_head),
        ("sketch head", state.sketch_heads),
    ):
        for key, tensor in tensors.items():
            if tensor.is_floating_point() and not bool(torch.isfinite(tensor).all()):
                raise InputError(path, f"the {what} weight {key!r} holds NaN or infinite values")
    return state


def _decoder_network(state: FinetunedState, path: str | Path = "fine-tuned state") -> SECADNet:
    network = SECADNet(dataclasses.replace(state.model_config), impl="fast", precision="fp32")
    load_module_state(network.box_head, state.box_head, path, "box head")
    load_module_state(network.sketch_heads, state.sketch_heads, path, "sketch head")
    network.eval()
    return network


def _as_points(points: np.ndarray, dimension: int) -> torch.Tensor:
    array = np.ascontiguousarray(points, dtype=np.float32)
    if array.ndim != 2 or array.shape[1] != dimension:
        raise SecadError(f"expected an (M, {dimension}) array of points, got shape {array.shape}")
    return torch.from_numpy(array)


def shape_field(state: FinetunedState) -> ShapeField:
    """The fine-tuned shape as plain data: per cylinder its box and a numpy sketch SDF, plus occupancy."""
    network = _decoder_network(state)
    latent = state.latent.float()
    quaternions, centers, half_heights = state.boxes()

    def sketch_sdf_of(head: int):  # noqa: ANN202 - a closure per head
        def sketch_sdf(points_2d: np.ndarray) -> np.ndarray:
            points = _as_points(points_2d, 2)
            with torch.no_grad(), flush_denormals(True):
                parts = [
                    network.sketch_heads.single_head(head, chunk, latent) for chunk in points.split(EVALUATION_BATCH)
                ]
            return (torch.cat(parts) if parts else torch.zeros(0)).numpy().astype(np.float32)

        return sketch_sdf

    def occupancy(points_3d: np.ndarray) -> np.ndarray:
        points = _as_points(points_3d, 3)
        with torch.no_grad(), flush_denormals(True):
            parts = [network.decode(latent[None], chunk[None]).occupancy[0] for chunk in points.split(EVALUATION_BATCH)]
        return (torch.cat(parts) if parts else torch.zeros(0)).numpy().astype(np.float32)

    cylinders = [
        ExtrusionField(
            quaternion=quaternions[i],
            center=centers[i],
            half_height=float(half_heights[i]),
            sketch_sdf=sketch_sdf_of(i),
        )
        for i in range(state.model_config.num_cylinders)
    ]
    return ShapeField(
        name=state.name,
        cylinders=cylinders,
        center=state.center.copy(),
        scale=state.scale,
        occupancy=occupancy,
        bounds=None if state.bounds is None else np.array(state.bounds, dtype=np.float64),
    )
