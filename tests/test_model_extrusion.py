"""Extrusion SDF against analytic box and cylinder SDFs; quaternion transforms; the union."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from secad.model.box_head import Boxes, box_to_world, quaternion_to_matrix, world_to_box
from secad.model.extrusion import extrusion_sdf, occupancy_from_sdf, union_occupancy
from secad.shape_field import quaternion_to_matrix as numpy_quaternion_to_matrix
from secad.shape_field import world_to_box as numpy_world_to_box

HALF = torch.tensor([0.3, 0.2, 0.1], dtype=torch.float64)

# Points chosen to cover every case of the extrusion formula.
CASE_POINTS = torch.tensor(
    [
        [0.0, 0.0, 0.0],  # centre: inside, nearest the caps
        [0.25, 0.0, 0.0],  # inside, nearest a side
        [0.0, 0.0, 0.3],  # above a cap, over the sketch
        [0.5, 0.0, 0.0],  # beside a side, between the caps
        [0.5, 0.4, 0.0],  # beside a vertical edge
        [0.5, 0.0, 0.3],  # beyond a cap edge
        [0.5, 0.4, 0.3],  # beyond a corner
        [0.3, 0.0, 0.0],  # on a side
        [0.0, 0.0, 0.1],  # on a cap
        [0.3, 0.2, 0.1],  # on a corner
    ],
    dtype=torch.float64,
)


def box_sdf_2d(xy: torch.Tensor, half: torch.Tensor) -> torch.Tensor:
    d = xy.abs() - half
    return torch.linalg.vector_norm(d.clamp(min=0), dim=-1) + d.max(dim=-1).values.clamp(max=0)


def box_sdf_3d_by_cases(points: torch.Tensor, half: torch.Tensor) -> torch.Tensor:
    """The exact SDF of an axis-aligned box, written out independently of the extrusion formula."""
    d = points.abs() - half
    outside = torch.sqrt((d.clamp(min=0) ** 2).sum(-1))
    inside = d.max(dim=-1).values
    return torch.where((d <= 0).all(-1), inside, outside)


def cylinder_sdf_by_cases(points: torch.Tensor, radius: float, half_height: float) -> torch.Tensor:
    rho = torch.linalg.vector_norm(points[:, :2], dim=-1)
    height = points[:, 2].abs()
    result = torch.empty_like(rho)
    for i, (r, z) in enumerate(zip(rho.tolist(), height.tolist(), strict=True)):
        if r <= radius and z <= half_height:
            result[i] = -min(radius - r, half_height - z)
        elif r <= radius:
            result[i] = z - half_height
        elif z <= half_height:
            result[i] = r - radius
        else:
            result[i] = ((r - radius) ** 2 + (z - half_height) ** 2) ** 0.5
    return result


def test_extrusion_of_a_rectangle_is_the_box_sdf() -> None:
    generator = torch.Generator().manual_seed(0)
    points = torch.cat([CASE_POINTS, torch.rand(500, 3, generator=generator, dtype=torch.float64) - 0.5])
    sketch = box_sdf_2d(points[:, :2], HALF[:2])
    sdf = extrusion_sdf(sketch, points[:, 2], HALF[2])
    torch.testing.assert_close(sdf, box_sdf_3d_by_cases(points, HALF), rtol=0, atol=1e-12)
    expected_cases = torch.tensor(
        [-0.1, -0.05, 0.2, 0.2, (0.2**2 + 0.2**2) ** 0.5, (0.2**2 + 0.2**2) ** 0.5], dtype=torch.float64
    )
    torch.testing.assert_close(sdf[:6], expected_cases, rtol=0, atol=1e-12)
    torch.testing.assert_close(sdf[7:10], torch.zeros(3, dtype=torch.float64), rtol=0, atol=1e-12)


def test_extrusion_of_a_disc_is_the_capped_cylinder_sdf() -> None:
    generator = torch.Generator().manual_seed(1)
    points = torch.rand(800, 3, generator=generator, dtype=torch.float64) - 0.5
    radius, half_height = 0.25, 0.15
    sketch = torch.linalg.vector_norm(points[:, :2], dim=-1) - radius
    sdf = extrusion_sdf(sketch, points[:, 2], torch.tensor(half_height, dtype=torch.float64))
    torch.testing.assert_close(sdf, cylinder_sdf_by_cases(points, radius, half_height), rtol=0, atol=1e-12)


def test_extrusion_gradient_is_finite_on_edges() -> None:
    sketch = torch.tensor([0.0, 0.0, -0.1, 0.2], dtype=torch.float64, requires_grad=True)
    z = torch.tensor([0.1, 0.0, 0.1, 0.1], dtype=torch.float64, requires_grad=True)
    h = torch.tensor(0.1, dtype=torch.float64, requires_grad=True)
    extrusion_sdf(sketch, z, h).sum().backward()
    for tensor in (sketch, z, h):
        assert torch.isfinite(tensor.grad).all()


def test_occupancy_and_union() -> None:
    assert occupancy_from_sdf(torch.tensor([-1.0, 0.0, 1.0]), 150.0).tolist() == pytest.approx([1.0, 0.5, 0.0])
    occupancies = torch.tensor([[[0.0, 1.0, 0.0, 0.5]], [[0.0, 0.0, 1.0, 0.5]]]).permute(1, 0, 2)  # (1, 2, 4)
    union = union_occupancy(occupancies, phi=25.0)
    assert union[0, 0].item() == pytest.approx(0.0)
    assert union[0, 1].item() == pytest.approx(1.0, abs=1e-9)
    assert union[0, 2].item() == pytest.approx(1.0, abs=1e-9)
    assert union[0, 3].item() == pytest.approx(0.5)
    detached = union_occupancy(occupancies.clone().requires_grad_(), phi=20.0, detach_weights=True)
    assert torch.allclose(detached, union_occupancy(occupancies, phi=20.0))


def _random_quaternions(count: int, seed: int) -> torch.Tensor:
    generator = torch.Generator().manual_seed(seed)
    return torch.nn.functional.normalize(torch.randn(count, 4, generator=generator, dtype=torch.float64), dim=-1)


def _hamilton(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    aw, ax, ay, az = a.unbind(-1)
    bw, bx, by, bz = b.unbind(-1)
    return torch.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        dim=-1,
    )


def test_quaternion_matrix_is_the_rotation_q_v_q_inverse() -> None:
    quaternions = _random_quaternions(20, 2)
    vectors = torch.randn(20, 3, dtype=torch.float64)
    pure = torch.cat([torch.zeros(20, 1, dtype=torch.float64), vectors], dim=-1)
    conjugate = quaternions * torch.tensor([1.0, -1.0, -1.0, -1.0], dtype=torch.float64)
    rotated = _hamilton(_hamilton(quaternions, pure), conjugate)[:, 1:]
    matrices = quaternion_to_matrix(quaternions)
    torch.testing.assert_close(torch.einsum("nij,nj->ni", matrices, vectors), rotated)
    for quaternion, matrix in zip(quaternions, matrices, strict=True):
        np.testing.assert_allclose(numpy_quaternion_to_matrix(quaternion.numpy()), matrix.numpy(), atol=1e-12)


def test_world_box_round_trip_and_agreement_with_shape_field() -> None:
    quaternions = _random_quaternions(6, 3).reshape(2, 3, 4)
    centers = torch.rand(2, 3, 3, dtype=torch.float64) - 0.5
    boxes = Boxes(quaternions, centers, torch.ones(2, 3, dtype=torch.float64))
    points = torch.rand(2, 50, 3, dtype=torch.float64) - 0.5
    local = world_to_box(points, boxes)
    back = box_to_world(local, boxes)
    torch.testing.assert_close(back, points[:, None].expand_as(back))
    expected = numpy_world_to_box(points[1].numpy(), quaternions[1, 2].numpy(), centers[1, 2].numpy())
    np.testing.assert_allclose(local[1, 2].numpy(), expected, atol=1e-12)
