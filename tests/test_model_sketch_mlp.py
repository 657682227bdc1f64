"""The fast sketch-head MLP: its hand-written backward against autograd, and the compiled kernels
against the PyTorch backend (values and gradients, float32 and bfloat16)."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from secad.model import sketch_mlp
from secad.model.sketch_mlp import TorchKernels, kernels_for, load_extension

BETA = 100.0


def _parameters(heads: int, batch: int, points: int, width: int, layers: int, seed: int = 0) -> dict[str, torch.Tensor]:
    generator = torch.Generator().manual_seed(seed)

    def normal(*shape: int, std: float) -> torch.Tensor:
        return (std * torch.randn(*shape, generator=generator)).requires_grad_()

    tensors = {
        "xy": (torch.rand(heads, batch * points, 2, generator=generator) - 0.5).requires_grad_(),
        "condition": normal(heads, batch, width, std=0.1),
        "first_xy": normal(heads, 2, width, std=0.5),
        "out_weight": normal(heads, width, 1, std=0.1),
        "out_bias": normal(heads, std=1.0),
    }
    for layer in range(layers):
        tensors[f"w{layer}"] = normal(heads, width, width, std=(2.0 / width) ** 0.5)
        tensors[f"b{layer}"] = normal(heads, width, std=0.05)
    return tensors


def _run(tensors: dict[str, torch.Tensor], dtype: torch.dtype, kernels) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:  # noqa: ANN001
    for tensor in tensors.values():
        tensor.grad = None
    layers = sum(1 for name in tensors if name.startswith("w"))
    hidden = [(tensors[f"w{i}"], tensors[f"b{i}"]) for i in range(layers)]
    distance = sketch_mlp.sketch_mlp(
        tensors["xy"], tensors["condition"], tensors["first_xy"], hidden, tensors["out_weight"], tensors["out_bias"],
        BETA, dtype, kernels,
    )  # fmt: skip
    weights = torch.randn(distance.shape, generator=torch.Generator().manual_seed(1))
    (distance * weights).sum().backward()
    return distance.detach(), {name: tensor.grad.clone() for name, tensor in tensors.items()}


def _autograd_reference(tensors: dict[str, torch.Tensor]) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """The same function in plain PyTorch operators, differentiated by autograd (float32)."""
    for tensor in tensors.values():
        tensor.grad = None
    xy, condition = tensors["xy"], tensors["condition"]
    heads, batch, width = condition.shape
    pre = torch.bmm(xy, tensors["first_xy"]).view(heads, batch, -1, width) + condition[:, :, None]
    hidden = F.softplus(pre.view(heads, -1, width), beta=BETA)
    layer = 0
    while f"w{layer}" in tensors:
        hidden = F.softplus(torch.bmm(hidden, tensors[f"w{layer}"]) + tensors[f"b{layer}"][:, None], beta=BETA)
        layer += 1
    distance = torch.bmm(hidden, tensors["out_weight"])[..., 0] + tensors["out_bias"][:, None]
    weights = torch.randn(distance.shape, generator=torch.Generator().manual_seed(1))
    (distance * weights).sum().backward()
    return distance.detach(), {name: tensor.grad.clone() for name, tensor in tensors.items()}


def _assert_close(actual: dict[str, torch.Tensor], expected: dict[str, torch.Tensor], tolerance: float) -> None:
    for name, value in expected.items():
        scale = value.abs().max().clamp(min=1e-12)
        torch.testing.assert_close(actual[name] / scale, value / scale, rtol=0, atol=tolerance, msg=name)


@pytest.mark.parametrize("layers", [0, 2])
def test_the_hand_written_backward_matches_autograd(layers: int) -> None:
    tensors = _parameters(heads=3, batch=2, points=37, width=24, layers=layers)
    distance, grads = _run(tensors, torch.float32, TorchKernels)
    expected_distance, expected_grads = _autograd_reference(tensors)
    torch.testing.assert_close(distance, expected_distance, rtol=1e-5, atol=1e-6)
    _assert_close(grads, expected_grads, 1e-5)


@pytest.fixture(scope="module")
def extension():  # noqa: ANN201
    kernels = load_extension()
    if kernels is None:
        pytest.skip("the sketch-head kernels need an AVX-512 CPU and a C++ compiler")
    return kernels


@pytest.mark.parametrize(
    ("dtype", "tolerance"),
    # bfloat16: both backends round the same activations, but the kernels' short polynomials and
    # fused sums round differently, which one bfloat16 step (2^-8) can turn into a visible difference.
    [(torch.float32, 2e-6), (torch.bfloat16, 1e-2)],
)
@pytest.mark.parametrize(("batch", "points", "layers"), [(1, 100, 2), (2, 37, 1), (3, 16, 0)])
def test_the_kernels_match_the_pytorch_backend(
    extension, dtype: torch.dtype, tolerance: float, batch: int, points: int, layers: int
) -> None:  # noqa: ANN001
    # Point counts off the kernels' 16- and 32-row blocks test their partial tiles.
    tensors = _parameters(heads=3, batch=batch, points=points, width=48, layers=layers)
    distance, grads = _run(tensors, dtype, extension)
    expected_distance, expected_grads = _run(tensors, dtype, TorchKernels)
    scale = expected_distance.abs().max()
    torch.testing.assert_close(distance / scale, expected_distance / scale, rtol=0, atol=tolerance)
    _assert_close(grads, expected_grads, tolerance)


def test_softplus_kernels_are_accurate_over_the_whole_range(extension) -> None:  # noqa: ANN001
    # One head of width 16, condition zero: the first layer's output is softplus(x w_x) per feature.
    pre = torch.linspace(-2.0, 2.0, 4001)
    xy = torch.stack([pre, torch.zeros_like(pre)], -1)[None]
    weight = torch.zeros(1, 2, 16)
    weight[0, 0] = 1.0
    condition = torch.zeros(1, 1, 16)
    for dtype, tolerance in ((torch.float32, 1e-6), (torch.bfloat16, 4e-3)):
        like = torch.empty(0, dtype=dtype)
        y, _ = extension.first_forward(xy, weight, condition, len(pre), BETA, like, False)
        expected = F.softplus(pre, beta=BETA)
        # relative to the value where it is above 1e-3 / beta, absolute below
        error = (y[0, :, 0].float() - expected).abs() / expected.clamp(min=1e-5)
        assert error.max() < tolerance, (dtype, error.max())
        gradient = torch.ones(1, len(pre), 16, dtype=dtype)
        _, weight_grad, _ = extension.first_backward(gradient, y, xy, weight, len(pre), 1, BETA)
        slope = torch.sigmoid(BETA * pre)
        torch.testing.assert_close(weight_grad[0, 0, 0], (slope * pre).sum(), rtol=10 * tolerance, atol=1e-3)


def test_no_subnormal_activations(extension) -> None:  # noqa: ANN001
    xy = torch.tensor([[[-0.85, 0.0], [-0.9, 0.0], [-5.0, 0.0]]])
    weight = torch.zeros(1, 2, 16)
    weight[0, 0] = 1.0
    y, _ = extension.first_forward(xy, weight, torch.zeros(1, 1, 16), 3, BETA, torch.empty(0), False)
    values = y[0, :, 0]
    assert ((values == 0) | (values.abs() >= torch.finfo(torch.float32).tiny)).all(), values


def test_the_environment_forces_the_pytorch_backend(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(sketch_mlp.KERNELS_ENV, "torch")
    assert kernels_for(torch.zeros(1), 512) is TorchKernels
    monkeypatch.delenv(sketch_mlp.KERNELS_ENV)
    assert kernels_for(torch.zeros(1), 24) is TorchKernels  # not a multiple of the kernels' 16 lanes


def test_flush_denormals_reaches_the_worker_threads(extension) -> None:  # noqa: ANN001
    from secad.model.network import flush_denormals

    threads = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        subnormal = torch.full((1 << 20,), 1e-39)  # large enough for both threads to take a share
        with flush_denormals(True):
            assert int((subnormal * 1.0 != 0).sum()) == 0
        assert bool((subnormal * 1.0 != 0).all())
    finally:
        torch.set_num_threads(threads)
