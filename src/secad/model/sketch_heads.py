"""The N sketch heads: MLPs from a box-frame point (x, y) and the shape code z to a 2D signed distance.

All heads' weights are stored stacked over the head axis, so the two implementations share one set of
parameters (and one state dict):

- `reference`: the authors' computation. For each head in turn, [z, x, y] is concatenated per point and
  pushed through the layers as ordinary linear layers, in fp32.
- `fast`: the first layer is split into W_z z + b (once per shape and head) plus W_xy (x, y) (per point,
  in fp32), and the N heads run as batched matrix products (`torch.bmm`) over the stacked weights,
  with fused element-wise kernels and a hand-written backward (`secad.model.sketch_mlp`). The caller
  picks the activation dtype: bf16 stores the activations and runs the hidden products in bf16 (fp32
  master weights, fp32 arithmetic in the element-wise passes).

Both compute the same function, so in fp32 they agree to rounding (tests/test_model_network.py).
"""

from __future__ import annotations

import math
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from secad.model.config import ModelConfig
from secad.model.sketch_mlp import TorchKernels, sketch_mlp


class SketchHeads(nn.Module):
    """The N sketch heads, their weights stacked over the head axis (see the module docstring)."""

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        heads, width, latent = config.num_cylinders, config.sketch_width, config.latent_dim
        self.num_heads = heads
        self.width = width
        self.latent_dim = latent
        self.beta = config.softplus_beta
        self.first_xy = nn.Parameter(torch.empty(heads, 2, width))
        self.first_z = nn.Parameter(torch.empty(heads, latent, width))
        self.first_bias = nn.Parameter(torch.empty(heads, width))
        hidden = config.sketch_layers - 2
        self.hidden_weights = nn.ParameterList([nn.Parameter(torch.empty(heads, width, width)) for _ in range(hidden)])
        self.hidden_biases = nn.ParameterList([nn.Parameter(torch.empty(heads, width)) for _ in range(hidden)])
        self.out_weight = nn.Parameter(torch.empty(heads, width, 1))
        self.out_bias = nn.Parameter(torch.empty(heads))
        self.geometric_init(config.sketch_init_radius)

    @torch.no_grad()
    def geometric_init(self, radius: float) -> None:
        """SAL's geometric initialization, calibrated so that each head starts as ||(x, y)|| - radius.

        SAL's weights (hidden N(0, sqrt(2)/sqrt(width)), last layer about sqrt(pi)/sqrt(width)) make the
        head grow like the distance from the origin, but softplus(0) = log(2)/beta > 0 summed over the
        last layer's inputs shifts it by a width-dependent offset (about +0.28 at width 512), and the
        slope is not exactly 1. The offset and slope are measured on the fresh network and corrected,
        so the initial sketch is a disc of the requested radius whatever the width. The z columns of
        the first layer start at zero so that the initial disc does not depend on z.
        """
        hidden_std = math.sqrt(2.0) / math.sqrt(self.width)
        self.first_xy.normal_(0.0, hidden_std)
        self.first_z.zero_()
        self.first_bias.zero_()
        for weight, bias in zip(self.hidden_weights, self.hidden_biases, strict=True):
            weight.normal_(0.0, hidden_std)
            bias.zero_()
        self.out_weight.normal_(math.sqrt(math.pi) / math.sqrt(self.width), 1e-5)
        self.out_bias.zero_()
        angles = torch.linspace(0.0, 2.0 * math.pi, 33)[:-1]
        ring = 0.5 * torch.stack([torch.cos(angles), torch.sin(angles)], dim=-1)
        probe = torch.cat([torch.zeros(1, 2), ring])[None, None].expand(1, self.num_heads, -1, -1)
        raw = self._forward_fast(probe, torch.zeros(1, self.latent_dim), clamp=False, kernels=TorchKernels)[0]
        at_origin, on_ring = raw[:, 0], raw[:, 1:].mean(dim=1)
        slope = (on_ring - at_origin) / 0.5
        self.out_weight.div_(slope[:, None, None])
        self.out_bias.copy_(-at_origin / slope - radius)

    def _softplus(self, x: torch.Tensor) -> torch.Tensor:
        return F.softplus(x, beta=self.beta)

    def forward(
        self, xy: torch.Tensor, z: torch.Tensor, impl: str = "fast", dtype: torch.dtype = torch.float32
    ) -> torch.Tensor:
        """(B, N, P, 2) box-frame points and (B, Z) codes -> (B, N, P) sketch SDFs clamped to [-1, 1].

        `dtype` is the fast path's activation and product dtype (float32 or bfloat16); the reference
        path is float32 whatever it is."""
        if impl == "reference":
            return self._forward_reference(xy, z)
        return self._forward_fast(xy, z, dtype=dtype)

    def _forward_fast(
        self,
        xy: torch.Tensor,
        z: torch.Tensor,
        clamp: bool = True,
        dtype: torch.dtype = torch.float32,
        kernels: Any = None,
    ) -> torch.Tensor:
        batch, heads, points, _ = xy.shape
        # The conditioning term of the first layer: one vector per shape and head, not per point.
        condition = torch.einsum("bz,nzw->nbw", z.float(), self.first_z) + self.first_bias[:, None, :]
        flat_xy = xy.transpose(0, 1).reshape(heads, batch * points, 2)
        hidden = list(zip(self.hidden_weights, self.hidden_biases, strict=True))
        distance = sketch_mlp(
            flat_xy, condition, self.first_xy, hidden, self.out_weight, self.out_bias, self.beta, dtype, kernels
        )
        distance = distance.reshape(heads, batch, points).transpose(0, 1)
        return torch.clamp(distance, -1.0, 1.0) if clamp else distance

    def _forward_reference(self, xy: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        batch, heads, points, _ = xy.shape
        # One tensor per head, as the authors' per-head nn.Linear layers: their gradients are stacked
        # once, not scattered into a zeroed copy of the whole stack per head.
        first_z, first_xy, first_bias = self.first_z.unbind(0), self.first_xy.unbind(0), self.first_bias.unbind(0)
        hidden_layers = [
            (weights.unbind(0), biases.unbind(0))
            for weights, biases in zip(self.hidden_weights, self.hidden_biases, strict=True)
        ]
        out_weight, out_bias = self.out_weight.unbind(0), self.out_bias[:, None].unbind(0)
        distances = []
        for head in range(heads):
            # The authors' layout: the code first, then the point, concatenated for every point.
            inputs = torch.cat([z[:, None, :].expand(batch, points, self.latent_dim), xy[:, head]], dim=-1)
            first_weight = torch.cat([first_z[head], first_xy[head]], dim=0)  # (Z + 2, W)
            hidden = self._softplus(F.linear(inputs, first_weight.t(), first_bias[head]))
            for weights, biases in hidden_layers:
                hidden = self._softplus(F.linear(hidden, weights[head].t(), biases[head]))
            distance = F.linear(hidden, out_weight[head].t(), out_bias[head])
            distances.append(torch.clamp(distance[..., 0], -1.0, 1.0))
        return torch.stack(distances, dim=1)

    def single_head(self, head: int, xy: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        """One head's SDF at (M, 2) box-frame points for one code (Z,), fp32: for CAD conversion."""
        condition = z @ self.first_z[head] + self.first_bias[head]
        hidden = self._softplus(torch.addmm(condition[None, :], xy, self.first_xy[head]))
        for weight, bias in zip(self.hidden_weights, self.hidden_biases, strict=True):
            hidden = self._softplus(torch.addmm(bias[head][None, :], hidden, weight[head]))
        distance = torch.addmm(self.out_bias[head : head + 1][None, :], hidden, self.out_weight[head])
        return torch.clamp(distance[:, 0], -1.0, 1.0)
