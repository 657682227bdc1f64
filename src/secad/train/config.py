"""Training and fine-tuning settings; the defaults are the paper's (section 4.4)."""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

from secad.errors import ConfigError, InputError, SecadError

ConfigT = TypeVar("ConfigT")


@dataclass
class TrainConfig:
    """Pre-training: schedule, batch, optimizer, precision and implementation, logging."""

    epochs: int = 1000
    steps: int | None = None  # when set, train this many optimizer steps instead of `epochs`
    batch_size: int = 24
    points_per_shape: int = 8192
    learning_rate: float = 1e-4
    betas: tuple[float, float] = (0.5, 0.99)
    sketch_loss_weight: float = 0.01  # lambda
    precision: str = "auto"  # "bf16", "fp32", or "auto": bf16 where the hardware has it (resolve_precision)
    impl: str = "auto"  # "fast", "reference" (the authors' computation), or "auto" (resolve_impl)
    seed: int = 0
    log_every: int = 10  # steps between TensorBoard scalars
    checkpoint_every: int = 200  # steps between last.pt writes (also written at each epoch end)
    val_every_epochs: int = 1
    # Share of each shape's points per step drawn from its inside samples (None: uniform over all
    # samples). Not in the paper: it keeps "empty everywhere" from being a minimum (secad.train.sampling).
    inside_fraction: float | None = 0.5


@dataclass
class ImageTrainConfig:
    """Training the single-view image encoder (`secad train-image`): schedule, batch, optimizer, the
    framing jitter of the inputs, logging."""

    epochs: int = 20
    steps: int | None = None  # when set, train this many optimizer steps instead of `epochs`
    batch_size: int = 64  # images per step over all processes
    # AdamW with a cosine decay from learning_rate to min_learning_rate over the run (a ResNet from
    # scratch; the paper's regression of the voxel code by MSE)
    learning_rate: float = 1e-3
    min_learning_rate: float = 2e-5
    weight_decay: float = 1e-4
    # Each training image is scaled by up to this share and shifted by up to this share of its side:
    # a user's picture is framed from a mask that may be a few pixels off the render's exact box.
    jitter: float = 0.04
    seed: int = 0
    log_every: int = 20  # steps between TensorBoard scalars
    checkpoint_every: int = 200  # steps between last.pt writes (also written at each epoch end)
    val_every_epochs: int = 1

    def __post_init__(self) -> None:
        name = "ImageTrainConfig"
        if self.steps is not None and self.steps < 0:
            raise ConfigError(name, "steps", f"{self.steps} is negative")
        if self.epochs < 0:
            raise ConfigError(name, "epochs", f"{self.epochs} is negative")
        if self.batch_size < 1:
            raise ConfigError(name, "batch_size", f"{self.batch_size} is not positive")
        if not 0.0 < self.min_learning_rate <= self.learning_rate:
            raise ConfigError(name, "min_learning_rate", "must be positive and at most learning_rate")
        if not 0.0 <= self.jitter < 0.5:
            raise ConfigError(name, "jitter", f"{self.jitter} is not a share in [0, 0.5)")
        for field in ("log_every", "checkpoint_every", "val_every_epochs"):
            if getattr(self, field) < 1:
                raise ConfigError(name, field, f"{getattr(self, field)} is not positive")


# Fine-tune steps when none are asked for. From the shipped weights the fit is the proposal that the
# refinement (secad.cad.refine) makes exact from the input, and on tuning shapes the refined models
# came out the same after 100 steps as after two fits of 300 (benchmarks/results/model.md, "Fine-tune
# steps"); the paper-faithful schedule for `--refine none` comparisons is `--steps 300 --weighting
# guarded` or the authors' 12,000. From initialization the IoU rises for longer.
STEPS_FROM_WEIGHTS = 100
STEPS_FROM_INIT = 2000

# Loss weighting when none is asked for (FinetuneConfig.weighting; benchmarks/results/model.md, "Fine-tune
# loss weighting"): one balanced fit. "guarded" (the balanced and the importance-weighted fit, keeping
# the latter unless it collapsed) fits the network better on most shapes at twice the time, which the
# refined model does not need.
WEIGHTINGS = ("balanced", "reweighted", "guarded")
WEIGHTING_FROM_WEIGHTS = "balanced"
WEIGHTING_FROM_INIT = "balanced"

# When `secad reconstruct` fine-tunes (FinetuneConfig.when). With the refinement on, the network's program
# is the proposal, and where the refinement keeps none of its cylinders and fits the input, the fine-tune
# cannot reach the output (benchmarks/results/model.md, "Fine-tune when needed"). "needed" refines the
# pre-trained network's proposal first and fine-tunes only where that does not settle the model;
# "always" fine-tunes every shape.
FINETUNE_WHEN = ("needed", "always")


@dataclass
class FinetuneConfig:
    """The per-shape test-time optimization (paper section 4.2): steps, points, optimizer, precision,
    implementation and how the loss weights the balanced point draws."""

    # None: STEPS_FROM_WEIGHTS from pre-trained weights, STEPS_FROM_INIT from initialization. The
    # authors run 12,000 from pre-trained weights (their schedule, compared in BENCHMARKS.md).
    steps: int | None = None
    points_per_step: int = 4096
    learning_rate: float = 1e-4
    betas: tuple[float, float] = (0.5, 0.99)
    sketch_loss_weight: float = 0.01
    precision: str = "auto"  # "bf16", "fp32", or "auto": bf16 where the hardware has it (resolve_precision)
    impl: str = "auto"  # "fast", "reference" (the authors' computation), or "auto" (resolve_impl)
    seed: int = 0
    inside_fraction: float | None = 0.5  # as TrainConfig.inside_fraction
    # How the balanced draw's loss is weighted (secad/train/sampling.py): "balanced" (unweighted, which
    # grows thin parts past their faces), "reweighted" (importance weights that undo that bias; from
    # initialization only after half the steps) or "guarded" (both from the same start, keeping the
    # reweighted fit unless it collapsed, `secad.train.finetune.keeps_reweighted`). None:
    # WEIGHTING_FROM_WEIGHTS or WEIGHTING_FROM_INIT.
    weighting: str | None = None
    record_iou_at: tuple[int, ...] = ()  # steps after which the IoU on all samples goes into the metrics
    # One of FINETUNE_WHEN. "needed" holds only from pre-trained weights, with the default steps and
    # with the refinement on; an explicit `steps`, the initialization or `--refine none` always fine-tune.
    when: str = "needed"
    # The refined proposal settles the model when the refinement was applied, kept no network cylinder
    # with the network's own sketch (one profiled by the input's section has the input's edges) and
    # fits the input's uniform samples (the evaluation's kind: the refinement's near-surface samples
    # score models exact to the input's tessellation at 0.80-0.95) with at least this IoU: far below it
    # the slabs miss much of the part, which a fine-tuned cylinder may yet explain. On the tuning shapes
    # of benchmarks/results/model.md no fine-tune changed the quality of such a model; their refined
    # proposals' uniform fits lie above it, from 0.894.
    settled_fit: float = 0.85
    # For a scan, on all its occupancy samples, against its own inside test (its noise and its unseen
    # sides keep exact models far below a mesh's fit). On the scans of benchmarks/results/model.md no
    # fine-tune of an applied refinement that kept no network sketch changed the model (but for the
    # cylinders' numbering), at fits from 0.514 up; the bar lies below them.
    settled_scan_fit: float = 0.5

    def __post_init__(self) -> None:
        if self.steps is not None and self.steps < 0:
            raise ConfigError("FinetuneConfig", "steps", f"{self.steps} is negative")
        if self.points_per_step < 1:
            raise ConfigError("FinetuneConfig", "points_per_step", f"{self.points_per_step} is not positive")
        if self.weighting is not None and self.weighting not in WEIGHTINGS:
            raise ConfigError(
                "FinetuneConfig", "weighting", f"one of {', '.join(WEIGHTINGS)}, not {self.weighting!r}"
            )
        if self.when not in FINETUNE_WHEN:
            raise ConfigError("FinetuneConfig", "when", f"one of {', '.join(FINETUNE_WHEN)}, not {self.when!r}")
        for name in ("settled_fit", "settled_scan_fit"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ConfigError("FinetuneConfig", name, f"{getattr(self, name)} is not an IoU in [0, 1]")

    def weighting_for(self, pretrained: bool) -> str:
        """The weighting to run: `weighting`, or the default for a start from weights or initialization."""
        weighting = (
            self.weighting
            if self.weighting is not None
            else (WEIGHTING_FROM_WEIGHTS if pretrained else WEIGHTING_FROM_INIT)
        )
        if weighting not in WEIGHTINGS:
            raise SecadError(f"unknown fine-tune weighting {weighting!r}; choose one of {', '.join(WEIGHTINGS)}")
        return weighting

    def steps_for(self, pretrained: bool) -> int:
        """The steps to run: `steps`, or the default for a start from weights or from initialization."""
        if self.steps is not None:
            return self.steps
        return STEPS_FROM_WEIGHTS if pretrained else STEPS_FROM_INIT

    def only_when_needed(self, pretrained: bool, refined: bool) -> bool:
        """Whether a reconstruction may keep the refined model of the pre-trained proposal unfine-tuned
        (see `when`)."""
        return self.when == "needed" and pretrained and refined and self.steps is None


def config_to_dict(config: object) -> dict[str, Any]:
    """A config dataclass as JSON-ready plain data."""
    data = dataclasses.asdict(config)  # type: ignore[call-overload]
    return {key: list(value) if isinstance(value, tuple) else value for key, value in data.items()}


def config_from_dict(cls: type[ConfigT], data: dict[str, Any], source: str = "config") -> ConfigT:
    """A config dataclass from plain data; unknown keys and bad values name `source`."""
    fields = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    unknown = set(data) - set(fields)
    if unknown:
        raise SecadError(f"{source}: unknown {cls.__name__} keys: {', '.join(sorted(unknown))}")
    values = {key: tuple(value) if isinstance(value, list) else value for key, value in data.items()}
    try:
        return cls(**values)
    except (TypeError, ConfigError) as error:
        raise SecadError(f"{source}: {error}") from error


def load_config_file(path: str | Path) -> dict[str, Any]:
    """A JSON file with optional sections {"model": {...}, "train": {...}, "finetune": {...}}."""
    try:
        data = json.loads(Path(path).read_text())
    except FileNotFoundError as error:
        raise InputError(path, "no such config file") from error
    except (OSError, ValueError) as error:
        raise InputError(path, f"not a readable JSON config ({error})") from error
    if not isinstance(data, dict) or set(data) - {"model", "train", "finetune"}:
        raise InputError(path, 'expected a JSON object with sections "model", "train" and/or "finetune"')
    return data
