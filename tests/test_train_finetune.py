"""Fine-tuning one shape from initialization, the fine-tuned state file, and its ShapeField."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch

from secad.cli import main
from secad.data.shape import PreparedShape
from secad.errors import InputError, SecadError
from secad.model.config import tiny_config
from secad.train.config import FinetuneConfig
from secad.train.finetune import FinetunedState, finetune_shape, load_finetuned, save_finetuned, shape_field

HALF = np.array([0.3, 0.2, 0.15])


def box_shape(name: str = "box", half: np.ndarray = HALF, seed: int = 0, count: int = 4096) -> PreparedShape:
    """An analytic box sampled like `secad prepare` does: half uniform, half near the surface."""
    rng = np.random.default_rng(seed)
    uniform = rng.uniform(-0.5, 0.5, (count // 2, 3))
    surface = rng.uniform(-1.0, 1.0, (count // 2, 3)) * half
    axis = rng.integers(0, 3, count // 2)
    rows = np.arange(count // 2)
    surface[rows, axis] = np.sign(surface[rows, axis]) * half[axis]
    near = surface + rng.normal(0.0, 1 / 64, surface.shape)
    points = np.concatenate([uniform, near]).astype(np.float32)
    centres = (np.arange(64) + 0.5) / 64 - 0.5
    grid = np.stack(np.meshgrid(centres, centres, centres, indexing="ij"), -1)
    return PreparedShape(
        name=name,
        voxels=(np.abs(grid) <= half + 1 / 128).all(-1).astype(np.uint8),
        points=points,
        occupancy=(np.abs(points) <= half).all(1).astype(np.uint8),
        surface_points=surface.astype(np.float32),
        surface_normals=np.zeros_like(surface, dtype=np.float32),
        center=np.array([1.0, 2.0, 3.0]),
        scale=10.0,
    )


def write_shapes(path: Path, shapes: list[PreparedShape]) -> Path:
    """A dataset file in the layout `secad prepare` writes."""
    with h5py.File(path, "w") as file:
        file.attrs["resolution"] = 64
        file.attrs["format_version"] = 1
        file.create_dataset("names", data=[s.name for s in shapes], dtype=h5py.string_dtype("utf-8"))
        for key in ("voxels", "points", "occupancy", "surface_points", "surface_normals", "center"):
            file.create_dataset(key, data=np.stack([getattr(s, key) for s in shapes]))
        file.create_dataset("scale", data=np.array([s.scale for s in shapes]))
    return path


def grid_iou(field_occupancy, half: np.ndarray = HALF) -> float:  # noqa: ANN001
    centres = (np.arange(40) + 0.5) / 40 - 0.5
    points = np.stack(np.meshgrid(centres, centres, centres, indexing="ij"), -1).reshape(-1, 3)
    predicted = field_occupancy(points) >= 0.5
    truth = (np.abs(points) <= half).all(1)
    return float((predicted & truth).sum() / (predicted | truth).sum())


@pytest.fixture(scope="module")
def finetuned_box() -> FinetunedState:
    # A higher learning rate than the paper's 1e-4 so that a few hundred steps suffice from scratch.
    config = FinetuneConfig(steps=300, points_per_step=1024, learning_rate=2e-3)
    model = tiny_config(latent_dim=16, sketch_width=32, encoder_channels=(4, 4, 8, 8, 16))
    # A network this small runs faster on one thread than on two, by far on a busy machine.
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        return finetune_shape(box_shape(), config=config, progress=False, model_config=model)
    finally:
        torch.set_num_threads(threads)


def test_finetune_from_scratch_fits_a_box(finetuned_box: FinetunedState) -> None:
    field = shape_field(finetuned_box)
    assert grid_iou(field.occupancy) >= 0.9
    assert finetuned_box.metrics["iou"] >= 0.75  # on the samples, half of them within a voxel of the surface
    assert finetuned_box.steps == 300


def test_shape_field_is_plain_numpy_in_fp32(finetuned_box: FinetunedState) -> None:
    field = shape_field(finetuned_box)
    assert field.name == "box" and field.scale == 10.0
    np.testing.assert_array_equal(field.center, [1.0, 2.0, 3.0])
    assert len(field.cylinders) == 4
    for cylinder in field.cylinders:
        assert cylinder.quaternion.shape == (4,) and cylinder.center.shape == (3,) and cylinder.half_height > 0
        values = cylinder.sketch_sdf(np.zeros((70_000, 2)))
        assert values.shape == (70_000,) and values.dtype == np.float32
        assert cylinder.sketch_sdf(np.zeros((0, 2))).shape == (0,)
    occupancy = field.occupancy(np.zeros((5, 3)))
    assert occupancy.dtype == np.float32 and occupancy.shape == (5,) and occupancy[0] > 0.5


def test_shape_field_sketch_matches_the_network_occupancy(finetuned_box: FinetunedState) -> None:
    """Rebuild the union from the plain-data cylinders and compare with the network's occupancy."""
    from secad.shape_field import world_to_box

    field = shape_field(finetuned_box)
    points = np.random.default_rng(3).uniform(-0.5, 0.5, (2000, 3))
    occupancies = []
    for cylinder in field.cylinders:
        local = world_to_box(points, cylinder.quaternion, cylinder.center)
        sketch = torch.from_numpy(cylinder.sketch_sdf(local[:, :2])).double()
        height = torch.from_numpy(np.abs(local[:, 2]) - cylinder.half_height)
        sdf = torch.clamp(torch.maximum(sketch, height), max=0) + torch.hypot(sketch.clamp(min=0), height.clamp(min=0))
        occupancies.append(torch.sigmoid(-finetuned_box.model_config.eta * sdf))
    stacked = torch.stack(occupancies)[None]
    union = (torch.softmax(finetuned_box.model_config.phi * stacked, dim=1) * stacked).sum(1)[0]
    np.testing.assert_allclose(union.numpy(), field.occupancy(points), atol=2e-3)


def test_the_reported_iou_is_that_of_the_field_the_conversion_sees(finetuned_box: FinetunedState) -> None:
    """The fit trains in bf16, but its IoU (which "guarded" compares) is taken in fp32 like the
    conversion's field, so a fit hovering at the surface is not judged by what bf16 rounding shows."""
    shape = box_shape()
    occupancy = shape_field(finetuned_box).occupancy(shape.points.astype(np.float64))
    predicted, truth = occupancy >= 0.5, shape.occupancy >= 0.5
    expected = (predicted & truth).sum() / (predicted | truth).sum()
    assert finetuned_box.metrics["iou"] == pytest.approx(expected, abs=2e-3)


def test_save_and_load_round_trip(finetuned_box: FinetunedState, tmp_path: Path) -> None:
    path = tmp_path / "state.pt"
    save_finetuned(finetuned_box, path)
    loaded = load_finetuned(path)
    assert loaded.name == finetuned_box.name and loaded.model_config == finetuned_box.model_config
    torch.testing.assert_close(loaded.latent, finetuned_box.latent)
    points = np.random.default_rng(0).uniform(-0.5, 0.5, (100, 3))
    np.testing.assert_array_equal(shape_field(loaded).occupancy(points), shape_field(finetuned_box).occupancy(points))
    assert path.stat().st_size < 2_000_000


def test_the_state_keeps_the_inputs_bounding_box_for_the_trim(finetuned_box: FinetunedState, tmp_path: Path) -> None:
    # the box's surface samples span its bounding box [-HALF, HALF]
    np.testing.assert_allclose(finetuned_box.bounds, np.stack([-HALF, HALF]), atol=1e-6)
    path = tmp_path / "state.pt"
    save_finetuned(finetuned_box, path)
    np.testing.assert_array_equal(shape_field(load_finetuned(path)).bounds, finetuned_box.bounds)
    # a state written before bounds were kept still loads, and its model is not trimmed
    data = torch.load(path, weights_only=True)
    del data["bounds"]
    torch.save(data, tmp_path / "old.pt")
    assert load_finetuned(tmp_path / "old.pt").bounds is None
    data["bounds"] = [[0.0, 0.0, 0.0], [1.0, -1.0, 1.0]]
    torch.save(data, tmp_path / "inverted.pt")
    with pytest.raises(InputError, match="input bounds"):
        load_finetuned(tmp_path / "inverted.pt")


def test_corrupt_truncated_and_foreign_state_files_give_clear_errors(finetuned_box: FinetunedState, tmp_path: Path):
    good = tmp_path / "state.pt"
    save_finetuned(finetuned_box, good)
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    with pytest.raises(SecadError, match="truncated.pt.*corrupt or truncated"):
        load_finetuned(truncated)
    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(b"not a torch file at all")
    with pytest.raises(SecadError, match="garbage.pt"):
        load_finetuned(garbage)
    foreign = tmp_path / "foreign.pt"
    torch.save({"weights": torch.zeros(3)}, foreign)
    with pytest.raises(SecadError, match="foreign.pt.*not a secad-finetuned"):
        load_finetuned(foreign)
    with pytest.raises(SecadError, match="missing.pt"):
        load_finetuned(tmp_path / "missing.pt")


def test_finetune_command_writes_a_state(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    data = write_shapes(tmp_path / "shapes.h5", [box_shape("a", seed=1), box_shape("b", seed=2)])
    config = tmp_path / "config.json"
    config.write_text('{"model": {"latent_dim": 32, "sketch_width": 32, "encoder_channels": [4, 8, 8, 16, 32]}}')
    output = tmp_path / "out" / "b.pt"
    code = main(
        [
            "finetune",
            str(data),
            "--name",
            "b",
            "-o",
            str(output),
            "--steps",
            "3",
            "--points-per-step",
            "256",
            "--config",
            str(config),
            "--no-progress",
        ]
    )
    assert code == 0
    state = load_finetuned(output)
    assert state.name == "b" and state.steps == 3 and state.model_config.sketch_width == 32
    assert main(["finetune", str(data), "--name", "zzz", "-o", str(output), "--no-progress"]) == 1
    assert "zzz" in capsys.readouterr().err


def test_finetune_rejects_voxels_of_another_resolution() -> None:
    shape = box_shape()
    shape.voxels = shape.voxels[:32, :32, :32]
    with pytest.raises(SecadError, match="voxels"):
        finetune_shape(shape, config=FinetuneConfig(steps=1), progress=False, model_config=tiny_config())


def test_reweighted_draws_fit_a_thin_plate_without_growing_it() -> None:
    """The balanced draw over-weights the inside (4 % of the volume here, 24 % of the samples), which
    grows a thin part past its faces; the importance weights, switched on after half the steps from
    initialization, bring the volume back to the plate's. Weighting from the first step instead
    would let the fresh network collapse to empty, as the uniform draw does."""
    half = np.array([0.35, 0.3, 0.04])
    shape = box_shape(half=half, count=8192)
    model = tiny_config(latent_dim=16, sketch_width=32, encoder_channels=(4, 4, 8, 8, 16))
    centres = (np.arange(48) + 0.5) / 48 - 0.5
    points = np.stack(np.meshgrid(centres, centres, centres, indexing="ij"), -1).reshape(-1, 3)
    truth = (np.abs(points) <= half).all(1)
    volume_ratio = {}
    states = {}
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        for weighting in ("balanced", "reweighted", "guarded"):
            config = FinetuneConfig(steps=300, points_per_step=1024, learning_rate=2e-3, weighting=weighting)
            states[weighting] = finetune_shape(shape, config=config, progress=False, model_config=model)
            volume_ratio[weighting] = (shape_field(states[weighting]).occupancy(points) >= 0.5).sum() / truth.sum()
    finally:
        torch.set_num_threads(threads)
    assert volume_ratio["balanced"] > 1.1
    assert abs(volume_ratio["reweighted"] - 1.0) < 0.05
    # guarded ran both from the same start (same seed, so the same two fits) and kept the reweighted
    # one, which did not collapse.
    best = states["guarded"].metrics
    assert best["iou_balanced"] == pytest.approx(states["balanced"].metrics["iou"])
    assert best["iou_reweighted"] == pytest.approx(states["reweighted"].metrics["iou"])
    assert best["iou_reweighted"] >= 0.5 * best["iou_balanced"]
    assert best["reweighted"] == 1.0 and best["iou"] == states["reweighted"].metrics["iou"]
    assert volume_ratio["guarded"] == volume_ratio["reweighted"]


def test_default_weighting_is_balanced_and_an_asked_one_is_kept() -> None:
    assert FinetuneConfig().weighting_for(pretrained=True) == "balanced"
    assert FinetuneConfig(weighting="guarded").weighting_for(pretrained=True) == "guarded"
    assert FinetuneConfig().weighting_for(pretrained=False) == "balanced"
    with pytest.raises(SecadError, match="FinetuneConfig.weighting: one of balanced, .* not 'uniform'"):
        FinetuneConfig(weighting="uniform")


def test_only_the_default_steps_from_weights_with_the_refinement_may_leave_the_fine_tune_out() -> None:
    assert FinetuneConfig().only_when_needed(pretrained=True, refined=True)
    assert not FinetuneConfig(when="always").only_when_needed(pretrained=True, refined=True)
    assert not FinetuneConfig(steps=100).only_when_needed(pretrained=True, refined=True)
    assert not FinetuneConfig().only_when_needed(pretrained=False, refined=True)
    assert not FinetuneConfig().only_when_needed(pretrained=True, refined=False)
    with pytest.raises(SecadError, match="FinetuneConfig.when: one of needed, always, not 'never'"):
        FinetuneConfig(when="never")
    with pytest.raises(SecadError, match="FinetuneConfig.settled_fit: 1.5 is not an IoU"):
        FinetuneConfig(settled_fit=1.5)


def test_snapshots_give_the_states_of_shorter_runs() -> None:
    """A snapshot after k steps is the state a k-step run ends in (same seed, same draws)."""
    model = tiny_config(latent_dim=8, sketch_width=16, encoder_channels=(2, 2, 4, 4, 8))
    shape = box_shape(count=2048)
    config = FinetuneConfig(steps=12, points_per_step=256, learning_rate=2e-3)
    seen: list[FinetunedState] = []
    final = finetune_shape(
        shape, config=config, progress=False, model_config=model, snapshot_at=(5, 12), on_snapshot=seen.append
    )
    short = finetune_shape(shape, config=dataclasses.replace(config, steps=5), progress=False, model_config=model)
    assert [state.steps for state in seen] == [5, 12] and seen[-1] is final
    assert torch.equal(seen[0].latent, short.latent)
    for key, value in short.sketch_heads.items():
        assert torch.equal(seen[0].sketch_heads[key], value)
