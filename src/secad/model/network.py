"""SECAD-Net: voxels -> z -> extrusion boxes and sketches -> cylinder SDFs -> union occupancy."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from dataclasses import dataclass

import torch
from torch import nn

from secad.errors import SecadError
from secad.model.box_head import Boxes, BoxHead, world_to_box
from secad.model.config import IMPLEMENTATION_CHOICES, IMPLEMENTATIONS, PRECISION_CHOICES, PRECISIONS, ModelConfig
from secad.model.encoder import VoxelEncoder
from secad.model.extrusion import extrusion_sdf, occupancy_from_sdf, union_occupancy
from secad.model.sketch_heads import SketchHeads
from secad.model.sketch_mlp import flush_worker_threads, load_extension


@dataclass
class NetworkOutput:
    """What one decoding gives: the union occupancy and, per cylinder, its occupancy, sketch SDF, box-frame heights and
    boxes."""

    occupancy: torch.Tensor  # (B, P) union occupancy
    cylinder_occupancy: torch.Tensor  # (B, N, P)
    sketch_sdf: torch.Tensor  # (B, N, P) 2D sketch distance at each point's box-frame (x, y)
    z_box: torch.Tensor  # (B, N, P) each point's box-frame height
    boxes: Boxes


class SECADNet(nn.Module):
    """SECAD-Net: voxel encoder, box head and sketch heads, decoded into extrusion occupancies and their union."""

    def __init__(self, config: ModelConfig, impl: str = "fast", precision: str = "bf16") -> None:
        super().__init__()
        self.config = config
        self.encoder = VoxelEncoder(config)
        self.box_head = BoxHead(config)
        self.sketch_heads = SketchHeads(config)
        self.impl = impl
        self.precision = precision

    @property
    def impl(self) -> str:
        """The sketch heads' implementation: "fast" or the authors' "reference"."""
        return self._impl

    @impl.setter
    def impl(self, value: str) -> None:
        if value not in IMPLEMENTATIONS:
            raise SecadError(f"unknown implementation {value!r}; choose one of {', '.join(IMPLEMENTATIONS)}")
        self._impl = value

    @property
    def precision(self) -> str:
        """The arithmetic: "bf16" (autocast on the fast path) or "fp32"."""
        return self._precision

    @precision.setter
    def precision(self, value: str) -> None:
        if value not in PRECISIONS:
            raise SecadError(f"unknown precision {value!r}; choose one of {', '.join(PRECISIONS)}")
        self._precision = value

    def _autocast(self, device: torch.device) -> contextlib.AbstractContextManager[object]:
        # The reference path is the authors' fp32 computation whatever the precision setting.
        enabled = self.precision == "bf16" and self.impl == "fast"
        return torch.autocast(device.type, dtype=torch.bfloat16, enabled=enabled)

    @property
    def sketch_dtype(self) -> torch.dtype:
        """The dtype of the fast sketch heads' activations and hidden products (fp32 master weights)."""
        return torch.bfloat16 if self.precision == "bf16" and self.impl == "fast" else torch.float32

    def encode(self, voxels: torch.Tensor) -> torch.Tensor:
        """(B, 1, R, R, R) -> (B, Z)."""
        with self._autocast(voxels.device):
            return self.encoder(voxels).float()

    def decode(self, z: torch.Tensor, points: torch.Tensor) -> NetworkOutput:
        """Shape codes (B, Z) and normalized points (B, P, 3) -> occupancy and its parts."""
        boxes = self.box_head(z)
        local = world_to_box(points, boxes)  # (B, N, P, 3)
        sketch_sdf = self.sketch_heads(local[..., :2], z, impl=self.impl, dtype=self.sketch_dtype)
        z_box = local[..., 2]
        cylinder_sdf = extrusion_sdf(sketch_sdf, z_box, boxes.half_height[..., None])
        cylinder_occupancy = occupancy_from_sdf(cylinder_sdf, self.config.eta)
        occupancy = union_occupancy(cylinder_occupancy, self.config.phi, self.config.detach_union_weights)
        return NetworkOutput(occupancy, cylinder_occupancy, sketch_sdf, z_box, boxes)

    def forward(self, voxels: torch.Tensor, points: torch.Tensor) -> NetworkOutput:
        return self.decode(self.encode(voxels), points)


@contextlib.contextmanager
def flush_denormals(enabled: bool) -> Iterator[None]:
    """Flush subnormal floats to zero while inside (the fast path), restoring IEEE behaviour after.

    softplus with beta = 100 underflows into subnormals, which slow CPU arithmetic by a large factor.
    The worker threads are flushed too where the sketch-head kernels build (`flush_worker_threads`).
    """
    torch.set_flush_denormal(enabled)
    workers = enabled and flush_worker_threads(True)
    try:
        yield
    finally:
        torch.set_flush_denormal(False)
        if workers:
            flush_worker_threads(False)


def select_device() -> torch.device:
    """CUDA when there is a GPU, else the CPU."""
    return torch.device("cuda" if torch.cuda.is_available() else "cpu")


def native_bf16(device: torch.device) -> bool:
    """Whether bf16 matrix products run on bf16 hardware on `device`: a GPU that supports them, or a
    CPU with AMX or AVX-512 BF16. Elsewhere (AVX2 laptops and servers) PyTorch converts each bf16
    product to fp32 and back, which makes the bf16 path several times slower than plain fp32."""
    if device.type == "cuda":
        return torch.cuda.is_bf16_supported()
    if device.type != "cpu":
        return False
    return torch.cpu._is_amx_tile_supported() or torch.cpu._is_avx512_bf16_supported()


def resolve_impl(impl: str, device: torch.device) -> str:
    """The implementation to run: `impl`, or for "auto" the fast one on a GPU and on a CPU where its
    fused kernels build (AVX-512), else the reference. On other CPUs the fast path's element-wise
    passes run as separate PyTorch operators, which makes its step slower than the reference's
    (PyTorch's own fused softplus and its backward; BENCHMARKS.md, "Network step")."""
    if impl not in IMPLEMENTATION_CHOICES:
        raise SecadError(f"unknown implementation {impl!r}; choose one of {', '.join(IMPLEMENTATION_CHOICES)}")
    if impl == "auto":
        return "fast" if device.type != "cpu" or load_extension() is not None else "reference"
    return impl


def resolve_precision(precision: str, device: torch.device) -> str:
    """The precision to run: `precision`, or for "auto" bf16 where `native_bf16`, else fp32."""
    if precision not in PRECISION_CHOICES:
        raise SecadError(f"unknown precision {precision!r}; choose one of {', '.join(PRECISION_CHOICES)}")
    if precision == "auto":
        return "bf16" if native_bf16(device) else "fp32"
    return precision
