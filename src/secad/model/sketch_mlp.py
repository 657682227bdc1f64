"""The sketch heads' MLP for the fast path, as one autograd function with hand-written backward.

All N heads run at once over stacked weights: activations are (N, M, W) (heads, points, features).
Layer 0 is softplus(x w_x + y w_y + c), with c = W_z z + b once per shape and head (computed outside);
hidden layer l is softplus(h W_l + b_l); the output is h . w_out + b_out. Compared with autograd over
PyTorch operators this

- saves each softplus output y and takes the slope from it (sigmoid(beta x) = 1 - exp(-beta y)), so
  no pre-activation is kept and the backward needs one exp per element instead of exp and log1p;
- keeps each hidden layer's input also transposed, (N, W, M), written by the kernel that produces it,
  so the weight gradient h^T g is a product whose left operand is row-major (oneDNN runs the
  transposed-operand form at about half speed);
- fuses the bias add, the two-input first layer, the output layer's dot product, the bias gradients
  and the first layer's gradients into the element-wise passes.

Two backends compute the same functions: `sketch_kernels.cpp` (AVX-512, built once with
`torch.utils.cpp_extension.load` and cached) and PyTorch operators (`TorchKernels`), used on other
CPUs and devices, when the build fails, and when the environment sets SECAD_KERNELS=torch.
"""

from __future__ import annotations

import contextlib
import logging
import os
import threading
from pathlib import Path
from typing import Any

import torch
import torch.nn.functional as F

log = logging.getLogger(__name__)

KERNELS_ENV = "SECAD_KERNELS"  # "torch": always the PyTorch backend; unset or "auto": the extension where it builds
SOURCE = Path(__file__).with_name("sketch_kernels.cpp")
LANES = 16  # the extension works on blocks of 16 features


class TorchKernels:
    """The element-wise passes of `SketchMLP` in PyTorch operators (any device, any width)."""

    name = "torch"

    @staticmethod
    def first_forward(
        xy: torch.Tensor, weight: torch.Tensor, condition: torch.Tensor, points: int, beta: float,
        like: torch.Tensor, transposed: bool,
    ) -> list[torch.Tensor]:  # fmt: skip
        heads, batch, width = condition.shape
        pre = xy[..., 0:1] * weight[:, None, 0] + xy[..., 1:2] * weight[:, None, 1]
        pre = (pre.view(heads, batch, points, width) + condition[:, :, None, :]).view(heads, batch * points, width)
        out = F.softplus(pre, beta=beta).to(like.dtype)
        return [out, out.transpose(1, 2) if transposed else out.new_empty(0)]

    @staticmethod
    def hidden_forward(
        pre: torch.Tensor, bias: torch.Tensor, beta: float, transposed: bool, out_weight: torch.Tensor
    ) -> list[torch.Tensor]:
        pre.copy_(F.softplus(pre.float() + bias[:, None, :], beta=beta))
        distance = torch.bmm(pre.float(), out_weight[:, :, None])[..., 0] if out_weight.numel() else bias.new_empty(0)
        return [pre.transpose(1, 2) if transposed else pre.new_empty(0), distance]

    @staticmethod
    def _slope(y: torch.Tensor, beta: float) -> torch.Tensor:
        return -torch.expm1(-beta * y.float())

    @staticmethod
    def softplus_backward(gradient: torch.Tensor, y: torch.Tensor, beta: float) -> torch.Tensor:
        g = gradient.float() * TorchKernels._slope(y, beta)
        gradient.copy_(g)
        return g.sum(1)

    @staticmethod
    def output_backward(
        y: torch.Tensor, distance_grad: torch.Tensor, out_weight: torch.Tensor, beta: float
    ) -> list[torch.Tensor]:
        g = distance_grad[:, :, None] * out_weight[:, None, :] * TorchKernels._slope(y, beta)
        weight_grad = torch.bmm(distance_grad[:, None, :], y.float())[:, 0]
        return [g.to(y.dtype), g.sum(1), weight_grad]

    @staticmethod
    def first_backward(
        gradient: torch.Tensor, y: torch.Tensor, xy: torch.Tensor, weight: torch.Tensor, points: int, batch: int,
        beta: float,
    ) -> list[torch.Tensor]:  # fmt: skip
        heads, _, width = y.shape
        g = gradient.float() * TorchKernels._slope(y, beta)
        xy_grad = torch.bmm(g, weight.transpose(1, 2))
        weight_grad = torch.bmm(xy.transpose(1, 2), g)
        condition_grad = g.view(heads, batch, points, width).sum(2)
        return [xy_grad, weight_grad, condition_grad]


_extension: Any = None
_extension_tried = False
_lock = threading.Lock()


def _cpu_flags() -> set[str]:
    try:
        with open("/proc/cpuinfo") as cpuinfo:
            for line in cpuinfo:
                if line.startswith("flags"):
                    return set(line.split(":", 1)[1].split())
    except OSError:
        pass
    return set()


def _build_flags() -> tuple[str, list[str]] | None:
    """(extension name, compiler flags) for this CPU, or None where the kernels cannot run.

    The instruction sets are named rather than -march=native, and the name says which, so that a
    build cached in a shared home folder is never loaded on a CPU that lacks them."""
    try:
        capability = torch.backends.cpu.get_cpu_capability()
    except AttributeError:  # torch < 2.1 has no capability query
        return None
    if capability not in ("AVX512", "AMX"):  # AVX512 here means F, BW, DQ and VL
        return None
    flags = ["-O3", "-fopenmp", "-mfma", "-mavx512f", "-mavx512bw", "-mavx512dq", "-mavx512vl"]
    name = "secad_sketch_kernels_avx512"
    if "avx512_bf16" in _cpu_flags():
        flags.append("-mavx512bf16")
        name += "_bf16"
    return name, flags


def load_extension() -> Any:
    """The compiled kernels, or None where they cannot be built (logged once)."""
    global _extension, _extension_tried
    with _lock:
        if _extension_tried:
            return _extension
        _extension_tried = True
        build = _build_flags()
        if os.environ.get(KERNELS_ENV, "auto") == "torch" or build is None:
            return None
        name, flags = build
        path = os.environ.get("PATH", "")
        try:
            from torch.utils.cpp_extension import load

            # The ninja wheel's binary, which is not on PATH unless the virtual environment is activated.
            with contextlib.suppress(ImportError, AttributeError):
                import ninja

                os.environ["PATH"] = os.pathsep.join([ninja.BIN_DIR, path])
            _extension = load(name=name, sources=[str(SOURCE)], extra_cflags=flags, extra_ldflags=["-fopenmp"])
        except Exception as error:  # noqa: BLE001 - any build failure means: use the PyTorch backend
            log.warning("sketch-head kernels not built (%s); using the PyTorch backend", str(error).splitlines()[0])
            _extension = None
        finally:
            os.environ["PATH"] = path
        return _extension


def flush_worker_threads(enabled: bool) -> bool:
    """Flush subnormals (FTZ and DAZ) on torch's intra-op worker threads too, or stop; True where done.

    `torch.set_flush_denormal` reaches only the calling thread, so the share of each operator that a
    worker thread computes would keep IEEE subnormals. Needs the compiled kernels (built here when
    flushing starts); without them only the calling thread is flushed."""
    extension = load_extension() if enabled else _extension
    if extension is None:
        return False
    extension.set_flush_denormal_all_threads(enabled)
    return True


def kernels_for(tensor: torch.Tensor, width: int) -> Any:
    """The backend for activations like `tensor`: the extension on a CPU where it builds, else PyTorch."""
    if tensor.device.type != "cpu" or width % LANES or os.environ.get(KERNELS_ENV, "auto") == "torch":
        return TorchKernels
    return load_extension() or TorchKernels


class SketchMLP(torch.autograd.Function):
    """(N, M, 2) points, (N, B, W) first-layer conditions (M = B * points) and the layers' weights ->
    (N, M) distances before the clamp, with activations stored in `dtype`."""

    @staticmethod
    def forward(  # type: ignore[override]
        ctx: Any,
        kernels: Any,
        dtype: torch.dtype,
        beta: float,
        points: int,
        xy: torch.Tensor,
        condition: torch.Tensor,
        first_xy: torch.Tensor,
        out_weight: torch.Tensor,
        out_bias: torch.Tensor,
        *hidden: torch.Tensor,
    ) -> torch.Tensor:
        layers = len(hidden) // 2
        # Without a backward to come (evaluation), no transposes and no activations are kept.
        keep = any(ctx.needs_input_grad)
        like = torch.empty(0, dtype=dtype, device=xy.device)
        out_vector = out_weight[..., 0].contiguous()
        y, y_t = kernels.first_forward(xy, first_xy, condition, points, beta, like, keep and layers > 0)
        activations, transposed, weights = [y], [y_t], []
        distance = None
        for index in range(layers):
            weight, bias = hidden[2 * index].to(dtype), hidden[2 * index + 1]
            pre = torch.bmm(activations[-1], weight)
            last = index == layers - 1
            y_t, dot = kernels.hidden_forward(pre, bias, beta, keep and not last, out_vector if last else like.float())
            if keep:
                weights.append(weight)
                activations.append(pre)
                transposed.append(y_t)
            else:
                activations = [pre]
            if last:
                distance = dot
        if distance is None:  # no hidden layer: the output reads the first layer directly
            distance = torch.bmm(activations[-1].float(), out_vector[:, :, None])[..., 0]
        ctx.kernels, ctx.beta, ctx.points, ctx.layers = kernels, beta, points, layers
        if keep:
            ctx.save_for_backward(xy, first_xy, out_vector, *activations, *transposed[:layers], *weights)
        return distance + out_bias[:, None]

    @staticmethod
    def backward(ctx: Any, distance_grad: torch.Tensor) -> tuple[torch.Tensor | None, ...]:  # type: ignore[override]
        kernels, beta, points, layers = ctx.kernels, ctx.beta, ctx.points, ctx.layers
        saved = ctx.saved_tensors
        xy, first_xy, out_vector = saved[0:3]
        activations = saved[3 : 4 + layers]
        transposed = saved[4 + layers : 4 + 2 * layers]
        weights = saved[4 + 2 * layers :]
        distance_grad = distance_grad.float().contiguous()
        out_bias_grad = distance_grad.sum(1)
        hidden_grads: list[torch.Tensor | None] = [None] * (2 * layers)
        if layers == 0:
            y = activations[0]
            out_weight_grad = torch.bmm(distance_grad[:, None, :], y.float())[:, 0]
            gradient = (distance_grad[:, :, None] * out_vector[:, None, :]).to(y.dtype)
        else:
            gradient, bias_grad, out_weight_grad = kernels.output_backward(
                activations[-1], distance_grad, out_vector, beta
            )
            for index in reversed(range(layers)):
                hidden_grads[2 * index + 1] = bias_grad
                hidden_grads[2 * index] = torch.bmm(transposed[index], gradient).float()
                gradient = torch.bmm(gradient, weights[index].transpose(1, 2))
                if index > 0:
                    bias_grad = kernels.softplus_backward(gradient, activations[index], beta)
        xy_grad, first_xy_grad, condition_grad = kernels.first_backward(
            gradient, activations[0], xy, first_xy, points, xy.shape[1] // points, beta
        )
        return (
            None, None, None, None, xy_grad, condition_grad, first_xy_grad, out_weight_grad[..., None], out_bias_grad,
            *hidden_grads,
        )  # fmt: skip


def sketch_mlp(
    xy: torch.Tensor,
    condition: torch.Tensor,
    first_xy: torch.Tensor,
    hidden: list[tuple[torch.Tensor, torch.Tensor]],
    out_weight: torch.Tensor,
    out_bias: torch.Tensor,
    beta: float,
    dtype: torch.dtype,
    kernels: Any = None,
) -> torch.Tensor:
    """(N, M, 2) points and (N, B, W) conditions -> (N, M) distances (fp32) of the stacked heads.

    `dtype` (float32 or bfloat16) stores the activations and runs the hidden products; the element-wise
    arithmetic is float32. `kernels` picks a backend (default: `kernels_for`)."""
    width = first_xy.shape[-1]
    kernels = kernels or kernels_for(xy, width)
    points = xy.shape[1] // condition.shape[1]
    flat_hidden = [tensor for pair in hidden for tensor in pair]
    device_type = xy.device.type
    with torch.autocast(device_type, enabled=False):
        return SketchMLP.apply(
            kernels, dtype, float(beta), points, xy.float().contiguous(), condition.float().contiguous(),
            first_xy.contiguous(), out_weight, out_bias, *flat_hidden,
        )  # fmt: skip
