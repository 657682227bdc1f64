"""The fast and reference implementations agree; every parameter learns; bf16 stays close to fp32."""

from __future__ import annotations

import pytest
import torch

from secad.errors import SecadError
from secad.model.config import ModelConfig, tiny_config
from secad.model.network import SECADNet, resolve_impl, resolve_precision
from secad.train.losses import secad_loss


def _inputs(batch: int, points: int, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    generator = torch.Generator().manual_seed(seed)
    voxels = (torch.rand(batch, 1, 64, 64, 64, generator=generator) > 0.7).float()
    samples = torch.rand(batch, points, 3, generator=generator) - 0.5
    target = (samples.abs() <= 0.25).all(-1).float()
    return voxels, samples, target


def _perturbed_network(config: ModelConfig, seed: int = 0) -> SECADNet:
    """A network whose z-columns and biases are non-zero, unlike at initialization, so they are tested."""
    torch.manual_seed(seed)
    network = SECADNet(config, precision="fp32")
    with torch.no_grad():
        for parameter in network.sketch_heads.parameters():
            parameter.add_(0.05 * torch.randn_like(parameter))
    return network


def _loss_and_grads(network: SECADNet, impl: str, batch: int) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    network.impl = impl
    network.zero_grad(set_to_none=True)
    voxels, points, target = _inputs(batch, 300)
    output = network(voxels, points)
    loss = secad_loss(output, target, network.config.eta, 0.01).total
    loss.backward()
    grads = {name: p.grad.clone() for name, p in network.named_parameters()}
    return output.occupancy.detach(), grads


@pytest.mark.parametrize("batch", [1, 3])
def test_fast_and_reference_give_the_same_outputs_and_gradients_in_fp32(batch: int) -> None:
    network = _perturbed_network(tiny_config(num_cylinders=3, sketch_layers=4))
    fast_occupancy, fast_grads = _loss_and_grads(network, "fast", batch)
    reference_occupancy, reference_grads = _loss_and_grads(network, "reference", batch)
    torch.testing.assert_close(fast_occupancy, reference_occupancy, rtol=1e-5, atol=1e-6)
    voxels, points, _ = _inputs(batch, 300)
    network.impl = "fast"
    fast_sdf = network(voxels, points).sketch_sdf
    network.impl = "reference"
    torch.testing.assert_close(fast_sdf, network(voxels, points).sketch_sdf, rtol=1e-5, atol=1e-6)
    for name, grad in fast_grads.items():
        scale = reference_grads[name].abs().max().clamp(min=1e-12)
        torch.testing.assert_close(grad / scale, reference_grads[name] / scale, rtol=0, atol=1e-4, msg=name)


def test_every_parameter_receives_gradient() -> None:
    network = _perturbed_network(tiny_config())
    _, grads = _loss_and_grads(network, "fast", 2)
    for name, parameter in network.named_parameters():
        assert grads[name].abs().sum() > 0, f"{name} got no gradient"
        assert grads[name].shape == parameter.shape


def test_bf16_fast_path_stays_close_to_fp32() -> None:
    network = _perturbed_network(tiny_config())
    voxels, points, _ = _inputs(2, 400)
    network.precision = "fp32"
    exact = network(voxels, points)
    network.precision = "bf16"
    approximate = network(voxels, points)
    assert approximate.sketch_sdf.dtype == torch.float32
    assert (approximate.sketch_sdf - exact.sketch_sdf).abs().max() < 0.02
    assert (approximate.occupancy - exact.occupancy).abs().mean() < 0.02


def test_initial_sketches_are_discs() -> None:
    torch.manual_seed(0)
    config = tiny_config(sketch_init_radius=0.3)
    network = SECADNet(config, precision="fp32")
    xy = torch.tensor([[0.0, 0.0], [0.3, 0.0], [0.0, -0.3], [0.6, 0.0]])
    z = torch.randn(config.latent_dim)
    for head in range(config.num_cylinders):
        sdf = network.sketch_heads.single_head(head, xy, z).detach()
        assert sdf.shape == (4,)
        assert float(sdf[0]) == pytest.approx(-0.3, abs=1e-4)
        assert abs(sdf[1]) < 0.15 and abs(sdf[2]) < 0.15 and sdf[3] > 0.1


def test_network_shapes_and_invalid_settings() -> None:
    network = SECADNet(tiny_config(), precision="fp32")
    voxels, points, _ = _inputs(2, 50)
    output = network(voxels, points)
    assert output.occupancy.shape == (2, 50)
    assert output.cylinder_occupancy.shape == output.sketch_sdf.shape == (2, 4, 50)
    assert (output.boxes.half_height > 0).all()
    torch.testing.assert_close(output.boxes.quaternion.norm(dim=-1), torch.ones(2, 4))
    with pytest.raises(SecadError, match="implementation"):
        network.impl = "turbo"
    with pytest.raises(SecadError, match="precision"):
        network.precision = "fp8"
    with pytest.raises(SecadError, match="voxels"):
        ModelConfig(voxel_resolution=32)
    assert ModelConfig.from_dict(ModelConfig().to_dict()) == ModelConfig()


@pytest.mark.parametrize(
    ("amx", "avx512_bf16", "expected"), [(True, False, "bf16"), (False, True, "bf16"), (False, False, "fp32")]
)
def test_auto_precision_is_bf16_only_where_the_cpu_has_bf16_units(
    monkeypatch: pytest.MonkeyPatch, amx: bool, avx512_bf16: bool, expected: str
) -> None:
    monkeypatch.setattr(torch.cpu, "_is_amx_tile_supported", lambda: amx)
    monkeypatch.setattr(torch.cpu, "_is_avx512_bf16_supported", lambda: avx512_bf16)
    cpu = torch.device("cpu")
    assert resolve_precision("auto", cpu) == expected
    assert resolve_precision("bf16", cpu) == "bf16" and resolve_precision("fp32", cpu) == "fp32"
    with pytest.raises(SecadError, match="unknown precision 'fp8'"):
        resolve_precision("fp8", cpu)


@pytest.mark.parametrize(("kernels", "expected"), [(object(), "fast"), (None, "reference")])
def test_auto_impl_is_the_fast_path_only_where_its_kernels_build_on_a_cpu(
    monkeypatch: pytest.MonkeyPatch, kernels: object, expected: str
) -> None:
    import secad.model.network as network_module

    monkeypatch.setattr(network_module, "load_extension", lambda: kernels)
    cpu = torch.device("cpu")
    assert resolve_impl("auto", cpu) == expected
    assert resolve_impl("auto", torch.device("cuda")) == "fast"
    assert resolve_impl("reference", cpu) == "reference" and resolve_impl("fast", cpu) == "fast"
    with pytest.raises(SecadError, match="unknown implementation 'turbo'"):
        resolve_impl("turbo", cpu)
