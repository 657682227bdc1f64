"""Training the single-view image encoder, and reading its weights (paper section 5.4).

The strategy of IM-NET and BSP-Net: the voxel network is trained first; its encoder, frozen, gives each
training shape's code z, and a 2D CNN learns to give the same code from a picture of the shape (MSE).
Decoded by the voxel network's own box and sketch heads, the picture's code becomes extrusions. A
checkpoint therefore carries those heads too (from the voxel weights the targets came from), so one file
turns a picture into a shape.

Runs resume exactly as `secad train` does (secad.train.pretrain): the images of each batch and their
jitter are functions of (seed, step), and torchrun splits each batch over its processes with
DistributedDataParallel. The voxel codes of the training shapes are computed once into the run folder.
"""

from __future__ import annotations

import dataclasses
import hashlib
import logging
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.distributed as dist
import torch.nn.functional as F

from secad.atomic import atomic_open, check_writable, remove_stale_temporaries
from secad.errors import InputError, OutputError, SecadError
from secad.model.config import ImageEncoderConfig, ModelConfig
from secad.model.image_encoder import ImageEncoder
from secad.model.network import SECADNet
from secad.train.checkpoints import (
    FORMAT_VERSION,
    atomic_torch_save,
    checkpoint_model_config,
    load_module_state,
    read_checkpoint,
    read_torch_file,
)
from secad.train.config import ImageTrainConfig, config_from_dict, config_to_dict
from secad.train.pretrain import (
    BEST_CHECKPOINT,
    LAST_CHECKPOINT,
    ShardedBatches,
    _mix_seed,
    _rng_state,
    _set_rng_state,
    init_process_group,
)

log = logging.getLogger(__name__)

IMAGE_FORMAT = "secad-image-encoder"
TARGETS_FILE = "targets.npz"
# An exported weights file keeps the training shapes' codes under its decoder: a picture whose code decodes
# to no solid is moved towards the nearest of them (secad.pipeline.reconstruct.reconstruct_image).
TRAINING_CODES_KEY = "training_codes"
# The image encoder's parameter count is bounded as the voxel network's is (a hostile or broken file).
MAX_PARAMETERS = 250_000_000


def file_sha256(path: str | Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


# --- the voxel network's codes of the training shapes --------------------------------------------------


def voxel_network(weights: str | Path) -> SECADNet:
    """The pre-trained voxel network of a weights file or checkpoint, in fp32 and eval mode."""
    data = read_checkpoint(weights)
    config = checkpoint_model_config(weights, data)
    network = SECADNet(config, impl="reference", precision="fp32")
    load_module_state(network, data["model"], weights, "model")
    return network.eval()


def encode_voxels(shapes: Any, network: SECADNet, progress: bool = False) -> np.ndarray:
    """(N, Z) float32: the voxel encoder's code of every shape of a ShapeFile."""
    from tqdm import tqdm

    codes = []
    with torch.no_grad():
        for start in tqdm(range(0, len(shapes), 16), desc="voxel codes", unit="batch", disable=not progress):
            indices = range(start, min(start + 16, len(shapes)))
            voxels = torch.stack([torch.from_numpy(shapes.voxels(i).astype(np.float32)) for i in indices])
            codes.append(network.encode(voxels[:, None]).numpy())
    return np.concatenate(codes).astype(np.float32)


def training_targets(run_dir: Path, shapes: Any, weights: Path, progress: bool) -> np.ndarray:
    """The codes of `shapes` from the voxel `weights`, computed once into the run folder and reused while
    the dataset and the weights are the same."""
    path = run_dir / TARGETS_FILE
    names = np.array(shapes.names)
    sha = file_sha256(weights)
    if path.is_file():
        with np.load(path, allow_pickle=False) as cached:
            if str(cached["weights_sha256"]) == sha and np.array_equal(cached["names"], names):
                return cached["codes"]
        log.info("%s is of other weights or shapes: computing the codes again", path)
    codes = encode_voxels(shapes, voxel_network(weights), progress)
    with atomic_open(path, "wb") as handle:
        np.savez(handle, codes=codes, names=names, weights_sha256=np.array(sha))
    return codes


# --- the renders ----------------------------------------------------------------------------------------


@dataclass
class RenderedViews:
    """Every view of the shapes that have renders: (V, S, S) uint8 images and the shape of each."""

    images: torch.Tensor
    shape_index: np.ndarray  # (V,) index into the dataset's shapes
    missing: list[str]  # dataset shapes without renders
    # how the renders frame the part ({"fill", "background"}, secad.data.render.RenderConfig): a picture
    # given to the encoder is framed the same way
    framing: dict[str, float]

    def __len__(self) -> int:
        return len(self.shape_index)


def load_views(renders: str | Path, names: list[str], image_size: int, progress: bool = False) -> RenderedViews:
    """The renders of `names` (secad.data.render's folders) at `image_size` pixels; shapes without a
    folder are listed in `missing`. InputError when no shape has renders or a listed view is unreadable."""
    import cv2
    from PIL import Image
    from tqdm import tqdm

    from secad.data.render import CAMERAS_FILE, read_cameras

    renders = Path(renders)
    if not renders.is_dir():
        raise InputError(renders, "no such folder of renders")
    images, shape_index, missing = [], [], []
    framing: dict[str, float] | None = None
    for index, name in enumerate(tqdm(names, desc="renders", unit="shape", disable=not progress)):
        folder = renders / name
        if not (folder / CAMERAS_FILE).is_file():
            missing.append(name)
            continue
        cameras = read_cameras(folder)
        settings = cameras.get("config") if isinstance(cameras.get("config"), dict) else {}
        try:
            shape_framing = {key: float(settings[key]) for key in ("fill", "background")}
        except (KeyError, TypeError, ValueError) as error:
            raise InputError(folder / CAMERAS_FILE, "does not say how the renders are framed") from error
        if framing is None:
            framing = shape_framing
        elif shape_framing != framing:
            raise InputError(folder, f"is framed as {shape_framing}, the shapes before it as {framing}")
        for view in cameras["views"]:
            path = folder / str(view["file"])
            try:
                with Image.open(path) as opened:
                    image = np.asarray(opened.convert("L"))
            except (OSError, ValueError) as error:
                raise InputError(path, f"not a readable render ({error})") from error
            if image.shape != (image_size, image_size):
                image = cv2.resize(image, (image_size, image_size), interpolation=cv2.INTER_AREA)
            images.append(image)
            shape_index.append(index)
    if not images or framing is None:
        raise InputError(renders, f"holds renders of none of the {len(names)} shapes of the dataset")
    return RenderedViews(torch.from_numpy(np.stack(images)), np.array(shape_index), missing, framing)


def as_input(images: torch.Tensor) -> torch.Tensor:
    """(B, S, S) uint8 -> (B, 1, S, S) float images in [0, 1]."""
    return images[:, None].float() / 255.0


def jittered(images: torch.Tensor, jitter: float, generator: torch.Generator) -> torch.Tensor:
    """Each image scaled by up to `jitter` and shifted by up to `jitter` of its side, on white."""
    count = images.shape[0]
    scale = 1.0 + jitter * (2.0 * torch.rand(count, generator=generator) - 1.0)
    shift = jitter * 2.0 * (2.0 * torch.rand(count, 2, generator=generator) - 1.0)  # grid units span 2
    theta = torch.zeros(count, 2, 3)
    theta[:, 0, 0] = theta[:, 1, 1] = 1.0 / scale
    theta[:, :, 2] = shift
    grid = F.affine_grid(theta, list(images.shape), align_corners=False)
    # the sampled image's outside is the background: shift white to zero, sample with zero padding
    return 1.0 + F.grid_sample(images - 1.0, grid, padding_mode="zeros", align_corners=False)


# --- training -------------------------------------------------------------------------------------------


@dataclass
class ImageTrainOutcome:
    """Where an image-encoder run ended."""

    last_checkpoint: Path
    encoder: ImageEncoder
    step: int


def learning_rate_at(step: int, total: int, config: ImageTrainConfig) -> float:
    """Cosine decay from learning_rate at step 0 to min_learning_rate at the last step."""
    progress = min(step / max(total, 1), 1.0)
    return config.min_learning_rate + 0.5 * (config.learning_rate - config.min_learning_rate) * (
        1.0 + math.cos(math.pi * progress))


def evaluate_image(encoder: ImageEncoder, views: RenderedViews, targets: np.ndarray,
                   batch_size: int) -> dict[str, float]:
    """Mean squared error of the codes over every view, and the error's norm relative to the code's."""
    encoder.eval()
    squared = relative = 0.0
    with torch.no_grad():
        for start in range(0, len(views), batch_size):
            stop = min(start + batch_size, len(views))
            predicted = encoder(as_input(views.images[start:stop]))
            target = torch.from_numpy(targets[views.shape_index[start:stop]])
            squared += float(((predicted - target) ** 2).mean(dim=1).sum())
            relative += float(((predicted - target).norm(dim=1) / target.norm(dim=1).clamp(min=1e-9)).sum())
    encoder.train()
    return {"mse": squared / len(views), "relative_error": relative / len(views)}


def train_image_encoder(
    data: str | Path,
    renders: str | Path,
    run_dir: str | Path,
    config: ImageTrainConfig | None = None,
    image_config: ImageEncoderConfig | None = None,
    *,
    voxel_weights: str | Path,
    val: str | Path | None = None,
    val_renders: str | Path | None = None,
    resume: bool = False,
    progress: bool = True,
) -> ImageTrainOutcome:
    """Train the image encoder on the renders of `data`'s shapes against their voxel codes; see the module
    docstring. On `resume`, the run's saved settings apply; a `config` given then only sets its length."""
    from secad.data.dataset import ShapeFile

    run_dir = Path(run_dir)
    group = init_process_group()
    if group.is_main:
        try:
            run_dir.mkdir(parents=True, exist_ok=True)
        except OSError as error:
            raise OutputError(run_dir, f"cannot create the run folder ({error.strerror})", error.errno) from error
        check_writable(run_dir / LAST_CHECKPOINT)
    last_path = run_dir / LAST_CHECKPOINT
    checkpoint: dict[str, Any] | None = None
    voxel_weights = Path(voxel_weights)
    if resume:
        if not last_path.is_file():
            raise InputError(last_path, "no checkpoint to resume from")
        checkpoint = read_image_checkpoint(last_path)
        image_config = image_encoder_config(last_path, checkpoint)
        saved = config_from_dict(ImageTrainConfig, checkpoint.get("train_config", {}), str(last_path))
        config = saved if config is None else dataclasses.replace(saved, epochs=config.epochs, steps=config.steps)
        if not voxel_weights.is_file() or file_sha256(voxel_weights) != checkpoint["decoder"]["weights_sha256"]:
            raise InputError(voxel_weights, f"are not the voxel weights the run in {run_dir} was started with")
    config = config or ImageTrainConfig()
    image_config = image_config or ImageEncoderConfig()
    torch.manual_seed(config.seed)

    voxel = voxel_network(voxel_weights)
    if voxel.config.latent_dim != image_config.latent_dim:
        raise SecadError(f"{voxel_weights}: codes of {voxel.config.latent_dim} numbers, the image encoder gives "
                         f"{image_config.latent_dim}")
    shapes = ShapeFile(data)
    # rank 0 computes the codes once; the others wait and read them
    if group.is_main:
        targets = training_targets(run_dir, shapes, voxel_weights, progress)
    if group.world_size > 1:
        dist.barrier()
    if not group.is_main:
        targets = training_targets(run_dir, shapes, voxel_weights, progress=False)
    views = load_views(renders, shapes.names, image_config.image_size, progress and group.is_main)
    if views.missing:
        log.warning("%d of the %d shapes of %s have no renders in %s and are left out", len(views.missing),
                    len(shapes), data, renders)
    val_views = val_targets = None
    if val is not None:
        if val_renders is None:
            raise SecadError("--val needs --val-renders: the renders of the validation shapes")
        val_shapes = ShapeFile(val)
        val_targets = encode_voxels(val_shapes, voxel)
        val_views = load_views(val_renders, val_shapes.names, image_config.image_size)

    batches = ShardedBatches(len(views), config.batch_size, group, config.seed)
    total_steps = config.steps if config.steps is not None else config.epochs * batches.steps_per_epoch
    encoder = ImageEncoder(image_config).to(group.device)
    optimizer = torch.optim.AdamW(encoder.parameters(), lr=config.learning_rate, weight_decay=config.weight_decay)
    step, best = 0, math.inf
    if checkpoint is not None:
        load_module_state(encoder, checkpoint["model"], last_path, "image encoder")
        optimizer.load_state_dict(checkpoint["optimizer"])
        step = int(checkpoint["step"])
        best = float(checkpoint.get("best_metric", math.inf))
        _set_rng_state(checkpoint["rng"])
    else:
        with torch.no_grad():  # start from the mean code: the first steps learn shapes, not the offset
            encoder.head.bias.copy_(torch.from_numpy(targets[views.shape_index].mean(axis=0)))
    trained: torch.nn.Module = encoder
    if group.world_size > 1:
        trained = torch.nn.parallel.DistributedDataParallel(
            encoder, device_ids=[group.device.index] if group.device.type == "cuda" else None
        )
    decoder = {
        "model_config": voxel.config.to_dict(),
        "box_head": voxel.box_head.state_dict(),
        "sketch_heads": voxel.sketch_heads.state_dict(),
        "weights": voxel_weights.name,
        "weights_sha256": file_sha256(voxel_weights),
    }

    def save(path: Path, metric: float) -> None:
        atomic_torch_save({
            "format": IMAGE_FORMAT,
            "format_version": FORMAT_VERSION,
            "image_config": image_config.to_dict(),
            "train_config": config_to_dict(config),
            "model": encoder.state_dict(),
            "optimizer": optimizer.state_dict(),
            "step": step,
            "epoch": step // batches.steps_per_epoch,
            "rng": _rng_state(),
            "best_metric": metric,
            "decoder": decoder,
            "framing": views.framing,
        }, path)
        remove_stale_temporaries(path.parent, path.name)  # a killed write's leftover (save_checkpoint)

    writer = bar = None
    if group.is_main:
        from torch.utils.tensorboard import SummaryWriter
        from tqdm import tqdm

        writer = SummaryWriter(str(run_dir / "tensorboard"))
        bar = tqdm(total=total_steps, initial=step, desc="train-image", unit="step", disable=not progress)
    window_start, window_steps = time.perf_counter(), 0
    try:
        while step < total_steps:
            indices = batches.shapes(step)
            generator = torch.Generator().manual_seed(_mix_seed(config.seed, step, 2))
            images = jittered(as_input(views.images[indices]), config.jitter, generator).to(group.device)
            target = torch.from_numpy(targets[views.shape_index[indices]]).to(group.device)
            for group_settings in optimizer.param_groups:
                group_settings["lr"] = learning_rate_at(step, total_steps, config)
            loss = F.mse_loss(trained(images), target)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            step += 1
            window_steps += 1
            epoch_done = step % batches.steps_per_epoch == 0
            if not group.is_main:
                continue
            assert bar is not None and writer is not None
            bar.update(1)
            bar.set_postfix(mse=f"{loss.item():.4f}", refresh=False)
            if step % config.log_every == 0 or step == total_steps:
                elapsed = time.perf_counter() - window_start
                writer.add_scalar("train/mse", loss.item(), step)
                writer.add_scalar("train/learning_rate", optimizer.param_groups[0]["lr"], step)
                writer.add_scalar("train/images_per_s", window_steps * len(indices) * group.world_size
                                  / max(elapsed, 1e-9), step)
                window_start, window_steps = time.perf_counter(), 0
            epoch = step // batches.steps_per_epoch
            if epoch_done and val_views is not None and epoch % config.val_every_epochs == 0:
                metrics = evaluate_image(encoder, val_views, val_targets, config.batch_size)
                for key, value in metrics.items():
                    writer.add_scalar(f"val/{key}", value, step)
                if metrics["mse"] < best:
                    best = metrics["mse"]
                    save(run_dir / BEST_CHECKPOINT, best)
            elif epoch_done and val_views is None and loss.item() < best:
                best = loss.item()
                save(run_dir / BEST_CHECKPOINT, best)
            if epoch_done or step % config.checkpoint_every == 0 or step == total_steps:
                save(last_path, best)
        if group.is_main and not (run_dir / BEST_CHECKPOINT).is_file():
            save(run_dir / BEST_CHECKPOINT, best)
    finally:
        if bar is not None:
            bar.close()
        if writer is not None:
            writer.close()
    if group.world_size > 1:
        # DDP hands rank 0's batch-norm statistics to every forward, but the last step's update stays each
        # rank's own: every rank returns the encoder the checkpoints hold.
        for buffer in encoder.buffers():
            dist.broadcast(buffer, 0)
        dist.barrier()
    return ImageTrainOutcome(last_path, encoder, step)


# --- reading and exporting weights -----------------------------------------------------------------------


def read_image_checkpoint(path: str | Path) -> dict[str, Any]:
    """An image-encoder checkpoint or weights file, read with weights_only=True and checked."""
    data = read_torch_file(path, IMAGE_FORMAT)
    for key in ("image_config", "model", "step", "decoder", "framing"):
        if key not in data:
            raise InputError(path, f"image-encoder file lacks {key!r}")
    decoder = data["decoder"]
    if not isinstance(decoder, dict) or not {"model_config", "box_head", "sketch_heads", "weights_sha256"} <= set(
            decoder):
        raise InputError(path, "image-encoder file lacks the voxel network's heads")
    return data


def image_encoder_config(path: str | Path, data: dict[str, Any]) -> ImageEncoderConfig:
    raw = data.get("image_config")
    if not isinstance(raw, dict):
        raise InputError(path, "image-encoder file has no config")
    try:
        config = ImageEncoderConfig.from_dict(raw)
    except Exception as error:  # noqa: BLE001 - any malformed config is the file's fault
        raise InputError(path, f"invalid image encoder config ({error})") from error
    for name in ("image_size", "blocks_per_stage", "latent_dim"):
        value = getattr(config, name)
        if not isinstance(value, int) or isinstance(value, bool):
            raise InputError(path, f"invalid image encoder config ({name} = {value!r})")
    widths = (1, *config.stage_channels)
    parameters = sum(9 * a * b * config.blocks_per_stage * 2 for a, b in zip(widths, widths[1:], strict=False))
    if parameters > MAX_PARAMETERS or config.image_size > 4096:
        raise InputError(path, "image encoder config asks for a network too large to build")
    return config


@dataclass
class ImageWeights:
    """A trained image encoder and the voxel network's heads that decode its codes."""

    path: Path
    encoder: ImageEncoder  # in eval mode
    model_config: ModelConfig
    box_head: dict[str, torch.Tensor]
    sketch_heads: dict[str, torch.Tensor]
    voxel_weights: str  # the voxel weights' file name and sha256, for the report
    voxel_weights_sha256: str
    step: int
    framing: dict[str, float]  # RenderedViews.framing of the renders it was trained on
    # the voxel codes of the shapes it was trained on (K, Z) and their names; None when the file has none
    training_codes: np.ndarray | None = None
    training_names: tuple[str, ...] = ()

    def nearest_training_codes(self, code: torch.Tensor, count: int) -> list[tuple[str, float, torch.Tensor]]:
        """The `count` training shapes whose codes lie nearest `code` (Euclidean), nearest first (ties by
        index): name, distance and code."""
        if self.training_codes is None or count < 1:
            return []
        distances = np.linalg.norm(self.training_codes - code.detach().numpy().astype(np.float32), axis=1)
        order = np.argsort(distances, kind="stable")[:count]
        return [(self.training_names[i], float(distances[i]), torch.from_numpy(self.training_codes[i].copy()))
                for i in order]

    def encode(self, framed: np.ndarray) -> torch.Tensor:
        """(S, S) float framed picture in [0, 1] -> (Z,) shape code."""
        size = self.encoder.config.image_size
        if framed.shape != (size, size):
            raise SecadError(f"the image encoder takes {size}x{size} pictures, not {framed.shape}")
        with torch.no_grad():
            return self.encoder(torch.from_numpy(np.ascontiguousarray(framed, dtype=np.float32))[None, None])[0]


def read_image_weights(path: str | Path) -> ImageWeights:
    """The image encoder and decoder heads of an image-encoder checkpoint or weights file."""
    path = Path(path)
    data = read_image_checkpoint(path)
    config = image_encoder_config(path, data)
    encoder = ImageEncoder(config)
    model = {key: tensor.float() if tensor.is_floating_point() else tensor for key, tensor in data["model"].items()}
    load_module_state(encoder, model, path, "image encoder")
    decoder = data["decoder"]
    model_config = checkpoint_model_config(path, decoder)
    if model_config.latent_dim != config.latent_dim:
        raise InputError(path, f"its heads decode codes of {model_config.latent_dim} numbers, its encoder gives "
                               f"{config.latent_dim}")
    heads = SECADNet(model_config)
    load_module_state(heads.box_head, decoder["box_head"], path, "box head")
    load_module_state(heads.sketch_heads, decoder["sketch_heads"], path, "sketch head")
    for what, tensors in (("image encoder", model), ("box head", decoder["box_head"]),
                          ("sketch head", decoder["sketch_heads"])):
        for key, tensor in tensors.items():
            if tensor.is_floating_point() and not bool(torch.isfinite(tensor).all()):
                raise InputError(path, f"the {what} weight {key!r} holds NaN or infinite values")
    framing = data["framing"]
    try:
        framing = {key: float(framing[key]) for key in ("fill", "background")}
    except (KeyError, TypeError, ValueError) as error:
        raise InputError(path, f"its framing {framing!r} is not a fill and a background") from error
    if not (0.1 <= framing["fill"] <= 1.0 and 0.0 <= framing["background"] <= 1.0):
        raise InputError(path, f"its framing {framing} is out of range")
    codes, names = _read_training_codes(path, decoder.get(TRAINING_CODES_KEY), config.latent_dim)
    return ImageWeights(path, encoder.eval(), model_config, decoder["box_head"], decoder["sketch_heads"],
                        str(decoder.get("weights", "")), str(decoder["weights_sha256"]), int(data["step"]), framing,
                        codes, names)


def _read_training_codes(path: Path, entry: Any, latent_dim: int) -> tuple[np.ndarray | None, tuple[str, ...]]:
    """A weights file's training codes (TRAINING_CODES_KEY), checked; (None, ()) when it has none."""
    if entry is None:
        return None, ()
    codes, names = (entry.get("codes"), entry.get("names")) if isinstance(entry, dict) else (None, None)
    if (not isinstance(codes, torch.Tensor) or codes.ndim != 2 or codes.shape[1] != latent_dim
            or not codes.is_floating_point() or not isinstance(names, list) or len(names) != codes.shape[0]
            or not all(isinstance(name, str) for name in names)):
        raise InputError(path, f"its training codes are not a (K, {latent_dim}) array with a name per code")
    array = codes.float().numpy()
    if not np.isfinite(array).all():
        raise InputError(path, "its training codes hold NaN or infinite values")
    return array, tuple(names)


def run_training_codes(run_dir: Path, voxel_weights_sha256: str) -> dict[str, Any] | None:
    """The training shapes' codes that a run folder holds (TARGETS_FILE) for these voxel weights, as a
    weights file stores them (fp16: they only pick and blend codes), or None."""
    path = run_dir / TARGETS_FILE
    if not path.is_file():
        return None
    with np.load(path, allow_pickle=False) as cached:
        if str(cached["weights_sha256"]) != voxel_weights_sha256:
            return None
        return {"codes": torch.from_numpy(cached["codes"].astype(np.float16)),
                "names": [str(name) for name in cached["names"]]}


def export_image_weights(checkpoint: str | Path, out_path: str | Path,
                         notes: dict[str, Any] | None = None) -> dict[str, Any]:
    """Write an image-encoder checkpoint without its optimizer and RNG state (fp32: the batch norms'
    running statistics lose too much in bf16), with the training shapes' codes from its run folder;
    returns its summary."""
    data = read_image_checkpoint(checkpoint)
    config = image_encoder_config(checkpoint, data)
    decoder = dict(data["decoder"])
    if TRAINING_CODES_KEY not in decoder:
        codes = run_training_codes(Path(checkpoint).parent, str(decoder["weights_sha256"]))
        if codes is None:
            log.warning("%s: no %s of its voxel weights beside it: the weights file holds no training codes, and a "
                        "picture whose code decodes to no solid stays without one", checkpoint, TARGETS_FILE)
        else:
            decoder[TRAINING_CODES_KEY] = codes
    payload = {
        "format": IMAGE_FORMAT,
        "format_version": FORMAT_VERSION,
        "image_config": config.to_dict(),
        "train_config": data.get("train_config", {}),
        "model": data["model"],
        "step": int(data["step"]),
        "epoch": int(data.get("epoch", 0)),
        "best_metric": float(data.get("best_metric", float("nan"))),
        "decoder": decoder,
        "framing": data["framing"],
        "notes": {str(k): str(v) for k, v in (notes or {}).items()},
    }
    atomic_torch_save(payload, out_path)
    return {
        "image_config": config.to_dict(),
        "step": payload["step"],
        "parameters": sum(t.numel() for t in data["model"].values()),
        "bytes": Path(out_path).stat().st_size,
        "storage_dtype": "fp32",
        "training_codes": len(decoder.get(TRAINING_CODES_KEY, {}).get("names", ())),
    }


def is_image_checkpoint(path: str | Path) -> bool:
    """Whether a torch file written by this package is an image-encoder file (by its format tag)."""
    try:
        read_torch_file(path, IMAGE_FORMAT)
    except InputError:
        return False
    return True

