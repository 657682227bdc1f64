"""The authors' fine-tune step, run from a folder holding their published code, for `secad bench step`.

Only for calibrating the `reference` implementation against the code it stands for: `secad bench step
--authors-code DIR` with DIR a checkout of the public SECAD-Net repository (BunnySoCrazy/SECAD-Net; at
least model/, utils/ and trainer/loss.py, trainer/acc_recall.py). Nothing of theirs ships here; this
module imports their modules from DIR, copies a SECAD state dict into them and repeats their
fine-tuner's step (`FineTunerAE.train_func`): their Decoder and Generator on the shape code, their
reconLoss and acc_recall, one Adam over the decoder and generator and one over the shape code, both
with their specs' betas (0.5, 0.999), in fp32 on the CPU. Their `.cuda()` calls sit in the trainer,
which this does not use, so nothing of theirs is patched; only `mcubes` (imported by their meshing
utilities, unused here) is stubbed when it is missing.
"""

from __future__ import annotations

import importlib
import importlib.util
import sys
import types
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch

from secad.errors import InputError
from secad.model.config import ModelConfig

AUTHORS_BETAS = (0.5, 0.999)  # their exp_log/*/specs.json and FineTunerAE.load_shape_code
AUTHORS_LOSS_WEIGHTS = {"recon_weight": 1, "sketch_weight": 0.01}  # specs.json, LossWeightFineTune


def _module_from_file(name: str, path: Path) -> types.ModuleType:
    spec = importlib.util.spec_from_file_location(name, path)
    if spec is None or spec.loader is None:
        raise InputError(path, "cannot be imported")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def load_authors_modules(folder: str | Path) -> tuple[Any, Any, Any]:
    """(their model.network, trainer.loss, trainer.acc_recall modules) from a checkout in `folder`."""
    root = Path(folder).resolve()
    for needed in ("model/network.py", "utils/sdfs.py", "utils/utils.py", "trainer/loss.py", "trainer/acc_recall.py"):
        if not (root / needed).is_file():
            raise InputError(root, f"not a SECAD-Net checkout: {needed} is missing")
    if "mcubes" not in sys.modules and importlib.util.find_spec("mcubes") is None:
        sys.modules["mcubes"] = types.ModuleType("mcubes")
    if str(root) not in sys.path:
        sys.path.insert(0, str(root))
    network = importlib.import_module("model.network")
    # By file: their trainer package's __init__ imports the trainers and tensorboardX.
    loss = _module_from_file("secad_authors_loss", root / "trainer" / "loss.py")
    accuracy = _module_from_file("secad_authors_acc_recall", root / "trainer" / "acc_recall.py")
    return network, loss, accuracy


def authors_state_dicts(state: dict[str, torch.Tensor], config: ModelConfig) -> tuple[dict[str, torch.Tensor], ...]:
    """A SECAD state dict as (their Encoder, Decoder, Generator) state dicts: the same function.

    Their first sketch layer takes [z, x, y]; their box layer orders its outputs (parameter, cylinder)
    where ours are (cylinder, parameter); their linear layers store (out, in)."""
    heads, layers = config.num_cylinders, config.sketch_layers - 2
    encoder = {}
    for index in range(len(config.encoder_channels)):
        encoder[f"conv_{index + 1}.weight"] = state[f"encoder.layers.{2 * index}.weight"]
        encoder[f"conv_{index + 1}.bias"] = state[f"encoder.layers.{2 * index}.bias"]
    order = torch.tensor([cylinder * 8 + parameter for parameter in range(8) for cylinder in range(heads)])
    decoder = {
        "primitive_linear.weight": state["box_head.linear.weight"][order],
        "primitive_linear.bias": state["box_head.linear.bias"][order],
    }
    generator = {}
    for head in range(heads):
        prefix = f"sketch_head_{head}"
        first = torch.cat([state["sketch_heads.first_z"][head], state["sketch_heads.first_xy"][head]])
        generator[f"{prefix}.lin0.weight"] = first.t().contiguous()
        generator[f"{prefix}.lin0.bias"] = state["sketch_heads.first_bias"][head]
        for layer in range(layers):
            weight = state[f"sketch_heads.hidden_weights.{layer}"][head]
            generator[f"{prefix}.lin{layer + 1}.weight"] = weight.t().contiguous()
            generator[f"{prefix}.lin{layer + 1}.bias"] = state[f"sketch_heads.hidden_biases.{layer}"][head]
        generator[f"{prefix}.lin{layers + 1}.weight"] = state["sketch_heads.out_weight"][head].t().contiguous()
        generator[f"{prefix}.lin{layers + 1}.bias"] = state["sketch_heads.out_bias"][head : head + 1]
    return encoder, decoder, generator


def authors_finetune_step(
    folder: str | Path, state: dict[str, torch.Tensor], config: ModelConfig, voxels: torch.Tensor
) -> Callable[[torch.Tensor, torch.Tensor], float]:
    """Their fine-tune step as a function of (points (1, P, 3), target occupancy (1, P)) -> loss.

    Their Generator hard-codes 4 heads of 3 x 512 hidden units; other widths get their SketchHead
    class at that width, as their code would with its `dims` changed."""
    network, loss_module, accuracy_module = load_authors_modules(folder)
    heads, width, layers = config.num_cylinders, config.sketch_width, config.sketch_layers - 2
    encoder_state, decoder_state, generator_state = authors_state_dicts(state, config)
    encoder = network.Encoder()
    encoder.load_state_dict(encoder_state)
    decoder = network.Decoder(num_primitives=heads)
    decoder.load_state_dict(decoder_state)
    generator = network.Generator(num_primitives=heads, sharpness=config.eta)
    for head in range(heads):
        setattr(generator, f"sketch_head_{head}", network.SketchHead(config.latent_dim + 2, [width] * (layers + 1)))
    generator.load_state_dict(generator_state)
    loss_function = loss_module.reconLoss(AUTHORS_LOSS_WEIGHTS)
    accuracy_function = accuracy_module.acc_recall()
    # FineTunerAE.load_shape_code: the encoder's code, detached, as a leaf of its own optimizer.
    shape_code = encoder(voxels).detach().cpu().numpy()
    shape_code = torch.from_numpy(shape_code)
    shape_code.requires_grad = True
    optimizer = torch.optim.Adam(
        [
            {"params": decoder.parameters(), "lr": 1e-4, "betas": AUTHORS_BETAS},
            {"params": generator.parameters(), "lr": 1e-4, "betas": AUTHORS_BETAS},
        ]
    )
    optimizer_code = torch.optim.Adam([{"params": shape_code, "lr": 1e-4, "betas": AUTHORS_BETAS}])

    def step(points: torch.Tensor, target: torch.Tensor) -> float:
        # FineTunerAE.train_func, forward and update_network on one batch of points.
        decoder.train()
        generator.train()
        optimizer.zero_grad()
        optimizer_code.zero_grad()
        shape_3d = decoder(shape_code)
        occupancy, occupancy_2d, transformed = generator(points, shape_3d, shape_code)
        outputs = {
            "output_3d_occ": occupancy,
            "total_2d_occ": occupancy_2d,
            "transformed_points": transformed,
            "h": shape_3d[:, 7, :].unsqueeze(1),
        }
        losses = loss_function(outputs, target)
        accuracy = accuracy_function(outputs, target)
        loss = sum(losses.values())
        loss.backward()
        optimizer.step()
        optimizer_code.step()
        for value in (*losses.values(), *accuracy.values()):  # their progress bar reads every value
            value.item()
        return float(loss.item())

    return step
