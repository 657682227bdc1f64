"""Several shapes' fine-tuned decoders as one module: per-shape codes, box heads and sketch heads.

After fine-tuning every shape has its own z, box head and sketch heads. Stacking K shapes' copies
(the sketch heads over a K * N head axis) lets one fast decode run all of them: the sketch heads of
all shapes go through `sketch_mlp` as K * N heads at once, the box heads as one batched product.
Entry k computes exactly what `SECADNet.decode` computes with shape k's parameters.
"""

from __future__ import annotations

import torch
from torch import nn

from secad.model.box_head import BOX_PARAMETERS, boxes_from_raw, world_to_box
from secad.model.extrusion import extrusion_sdf, occupancy_from_sdf, union_occupancy
from secad.model.network import NetworkOutput, SECADNet
from secad.model.sketch_mlp import sketch_mlp


class ShapeBatch(nn.Module):
    """K copies of a network's decoder (z, box head, sketch heads), each free to move on its own."""

    def __init__(self, network: SECADNet, latents: torch.Tensor) -> None:
        """`latents` (K, Z): each copy's starting code; all copies start from `network`'s weights."""
        super().__init__()
        config = network.config
        self.config = config
        self.count = latents.shape[0]
        self.precision = network.precision
        heads, count = config.num_cylinders, self.count
        self.latent = nn.Parameter(latents.detach().float().clone())
        linear = network.box_head.linear
        self.box_weight = nn.Parameter(linear.weight.detach()[None].repeat(count, 1, 1))  # (K, 8 N, Z)
        self.box_bias = nn.Parameter(linear.bias.detach()[None].repeat(count, 1))
        sketch = network.sketch_heads

        def stacked(tensor: torch.Tensor) -> nn.Parameter:  # (N, ...) -> (K * N, ...)
            return nn.Parameter(tensor.detach()[None].repeat(count, *([1] * tensor.dim())).flatten(0, 1))

        self.first_xy = stacked(sketch.first_xy)
        self.first_z = stacked(sketch.first_z)
        self.first_bias = stacked(sketch.first_bias)
        self.hidden_weights = nn.ParameterList([stacked(weight) for weight in sketch.hidden_weights])
        self.hidden_biases = nn.ParameterList([stacked(bias) for bias in sketch.hidden_biases])
        self.out_weight = stacked(sketch.out_weight)
        self.out_bias = stacked(sketch.out_bias)
        assert self.first_z.shape[0] == count * heads

    @property
    def sketch_dtype(self) -> torch.dtype:
        return torch.bfloat16 if self.precision == "bf16" else torch.float32

    def decode(self, points: torch.Tensor) -> NetworkOutput:
        """(K, P, 3) points, P per shape -> each shape's occupancy and its parts, as `SECADNet.decode`."""
        config = self.config
        count, heads, width, latent_dim = self.count, config.num_cylinders, config.sketch_width, config.latent_dim
        raw = torch.baddbmm(self.box_bias[:, None, :], self.latent[:, None, :], self.box_weight.transpose(1, 2))
        boxes = boxes_from_raw(raw[:, 0], heads)
        local = world_to_box(points, boxes)  # (K, N, P, 3)
        first_z = self.first_z.view(count, heads, latent_dim, width)
        condition = torch.einsum("kz,knzw->knw", self.latent, first_z) + self.first_bias.view(count, heads, width)
        xy = local[..., :2].reshape(count * heads, points.shape[1], 2)
        hidden = list(zip(self.hidden_weights, self.hidden_biases, strict=True))
        distance = sketch_mlp(
            xy, condition.reshape(count * heads, 1, width), self.first_xy, hidden, self.out_weight, self.out_bias,
            config.softplus_beta, self.sketch_dtype,
        )  # fmt: skip
        sketch_sdf = torch.clamp(distance.view(count, heads, -1), -1.0, 1.0)
        z_box = local[..., 2]
        cylinder_sdf = extrusion_sdf(sketch_sdf, z_box, boxes.half_height[..., None])
        cylinder_occupancy = occupancy_from_sdf(cylinder_sdf, config.eta)
        occupancy = union_occupancy(cylinder_occupancy, config.phi, config.detach_union_weights)
        return NetworkOutput(occupancy, cylinder_occupancy, sketch_sdf, z_box, boxes)

    def entry(self, index: int) -> tuple[torch.Tensor, dict[str, torch.Tensor], dict[str, torch.Tensor]]:
        """Copy `index`'s (latent (Z,), box head state dict, sketch heads state dict), detached, on the CPU."""
        heads = self.config.num_cylinders
        rows = slice(index * heads, (index + 1) * heads)

        def take(tensor: torch.Tensor) -> torch.Tensor:
            return tensor.detach()[rows].cpu().clone()

        box_head = {
            "linear.weight": self.box_weight.detach()[index].cpu().clone(),
            "linear.bias": self.box_bias.detach()[index].cpu().clone(),
        }
        sketch_heads = {
            "first_xy": take(self.first_xy),
            "first_z": take(self.first_z),
            "first_bias": take(self.first_bias),
            "out_weight": take(self.out_weight),
            "out_bias": take(self.out_bias),
        }
        for layer, (weight, bias) in enumerate(zip(self.hidden_weights, self.hidden_biases, strict=True)):
            sketch_heads[f"hidden_weights.{layer}"] = take(weight)
            sketch_heads[f"hidden_biases.{layer}"] = take(bias)
        assert box_head["linear.weight"].shape[0] == heads * BOX_PARAMETERS
        return self.latent.detach()[index].cpu().clone(), box_head, sketch_heads
