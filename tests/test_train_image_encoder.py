"""The single-view image encoder: trained on renders against voxel codes, resumed exactly, exported, and
used by `secad reconstruct` on a picture."""

from __future__ import annotations

import dataclasses
import json
import os
import socket
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.multiprocessing as mp
import trimesh
from PIL import Image

from secad.cad.convert_config import ConvertConfig
from secad.cli import main
from secad.data.dataset import ShapeFile
from secad.data.prepare import PrepareConfig, prepare_dataset
from secad.data.render import RenderConfig, render_meshes
from secad.errors import ConfigError, InputError, SecadError
from secad.model.config import ImageEncoderConfig, tiny_config
from secad.model.image_encoder import ImageEncoder
from secad.model.network import SECADNet
from secad.pipeline.image_bench import ImageBenchConfig, run_image_benchmark
from secad.pipeline.options import PictureConfig, RunOptions
from secad.pipeline.reconstruct import reconstruct
from secad.train.checkpoints import atomic_torch_save, save_checkpoint
from secad.train.config import ImageTrainConfig
from secad.train.image_encoder import (
    evaluate_image,
    export_image_weights,
    is_image_checkpoint,
    jittered,
    load_views,
    read_image_checkpoint,
    read_image_weights,
    train_image_encoder,
    training_targets,
)

IMAGE_CONFIG = ImageEncoderConfig(image_size=32, stage_channels=(8, 16), blocks_per_stage=1, latent_dim=32)


@pytest.fixture(scope="module")
def image_data(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Four shapes prepared and rendered small, and tiny voxel weights whose codes the encoder learns."""
    root = tmp_path_factory.mktemp("image_data")
    meshes = root / "meshes"
    meshes.mkdir()
    trimesh.creation.box(extents=(2.0, 1.0, 0.5)).export(meshes / "slab.stl")
    trimesh.creation.box(extents=(0.3, 0.3, 2.0)).export(meshes / "post.stl")
    trimesh.creation.cylinder(radius=1.0, height=0.3, sections=32).export(meshes / "disc.stl")
    trimesh.creation.icosphere(subdivisions=2).export(meshes / "ball.stl")
    prepare_dataset([meshes], root / "shapes.h5", PrepareConfig(points=64, surface_points=16), progress=False)
    render_meshes([meshes], root / "renders", RenderConfig(size=32, views=3), progress=False)
    torch.manual_seed(0)
    network = SECADNet(tiny_config())
    with torch.no_grad():  # codes that differ from shape to shape
        for parameter in network.encoder.parameters():
            parameter.mul_(3.0)
    save_checkpoint(root / "voxel.pt", {"model_config": network.config.to_dict(), "model": network.state_dict(),
                                        "step": 1})
    return {"data": root / "shapes.h5", "renders": root / "renders", "weights": root / "voxel.pt", "root": root}


def _train(image_data: dict[str, Path], run: Path, steps: int, resume: bool = False) -> torch.nn.Module:
    config = ImageTrainConfig(steps=steps, batch_size=12, learning_rate=3e-3, checkpoint_every=1000)
    outcome = train_image_encoder(image_data["data"], image_data["renders"], run, config, IMAGE_CONFIG,
                                  voxel_weights=image_data["weights"], resume=resume, progress=False)
    return outcome.encoder


def test_training_brings_the_codes_of_the_renders_towards_the_voxel_codes(image_data: dict, tmp_path: Path) -> None:
    shapes = ShapeFile(image_data["data"])
    targets = training_targets(tmp_path, shapes, image_data["weights"], progress=False)
    views = load_views(image_data["renders"], shapes.names, IMAGE_CONFIG.image_size)
    assert len(views) == 12 and not views.missing and views.framing == {"fill": 0.85, "background": 1.0}
    spread = float(((targets - targets.mean(axis=0)) ** 2).mean())
    encoder = _train(image_data, tmp_path / "run", steps=80)
    error = evaluate_image(encoder, views, targets, batch_size=8)["mse"]
    assert error < 0.4 * spread  # far below what the mean code scores


def test_a_resumed_run_ends_where_an_uninterrupted_one_does(
        image_data: dict, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    straight = _train(image_data, tmp_path / "straight", steps=6)
    batches_drawn = []

    def interrupted_at_the_fourth_batch(*args: object) -> torch.Tensor:
        batches_drawn.append(1)
        if len(batches_drawn) == 4:
            raise KeyboardInterrupt
        return jittered(*args)

    monkeypatch.setattr("secad.train.image_encoder.jittered", interrupted_at_the_fourth_batch)
    with pytest.raises(KeyboardInterrupt):
        _train(image_data, tmp_path / "stopped", steps=6)
    monkeypatch.undo()
    assert read_image_checkpoint(tmp_path / "stopped" / "last.pt")["step"] == 3  # each step ends an epoch here
    resumed = _train(image_data, tmp_path / "stopped", steps=6, resume=True)
    for (name, expected), actual in zip(straight.state_dict().items(), resumed.state_dict().values(), strict=True):
        assert torch.equal(expected, actual), name
    with pytest.raises(InputError, match="not the voxel weights"):
        train_image_encoder(image_data["data"], image_data["renders"], tmp_path / "stopped",
                            voxel_weights=image_data["data"], resume=True, progress=False)


def test_exported_weights_read_back_and_foreign_files_are_refused(image_data: dict, tmp_path: Path) -> None:
    trained = _train(image_data, tmp_path / "run", steps=2)
    summary = export_image_weights(tmp_path / "run" / "last.pt", tmp_path / "image.pt")
    assert summary["step"] == 2 and "optimizer" not in read_image_checkpoint(tmp_path / "image.pt")
    weights = read_image_weights(tmp_path / "image.pt")
    trained.eval()
    for (name, expected), actual in zip(trained.state_dict().items(), weights.encoder.state_dict().values(),
                                        strict=True):
        assert torch.equal(expected, actual), name
    assert weights.model_config == tiny_config() and weights.framing["fill"] == 0.85
    code = weights.encode(np.full((32, 32), 1.0, dtype=np.float32))
    assert code.shape == (32,) and bool(torch.isfinite(code).all())
    assert is_image_checkpoint(tmp_path / "image.pt") and not is_image_checkpoint(image_data["weights"])

    data = torch.load(tmp_path / "image.pt", weights_only=True)
    data["framing"] = {"fill": 7.0, "background": 1.0}
    atomic_torch_save(data, tmp_path / "bad_framing.pt")
    with pytest.raises(InputError, match="bad_framing.pt: its framing"):
        read_image_weights(tmp_path / "bad_framing.pt")
    with pytest.raises(InputError, match="not a secad-image-encoder file"):
        read_image_weights(image_data["weights"])


def test_a_picture_reconstructs_into_a_model_folder_with_the_picture_in_its_report(
        image_data: dict, tmp_path: Path) -> None:
    _train(image_data, tmp_path / "run", steps=2)
    export_image_weights(tmp_path / "run" / "last.pt", tmp_path / "image.pt")
    picture = image_data["renders"] / "slab" / "view_00.png"
    out = tmp_path / "slab_model"
    options = RunOptions(image_weights=str(tmp_path / "image.pt"), convert=ConvertConfig(freecad=False))
    report = reconstruct(picture, out, options)
    assert report["input_kind"] == "image" and report["image_encoder"]["step"] == 2
    assert report["refinement"]["applied"] is False and report["metrics"] is None
    assert json.loads((out / "program.json").read_text())["units"] == "normalized"
    for name in ("model.step", "program.py", "report.html", "input.png", "input_framed.png"):
        assert (out / name).is_file(), name
    assert json.loads((out / "report.json").read_text())["image"]["framing"]["fill"] == 0.85
    assert "the input picture" in (out / "report.html").read_text()


def test_a_code_that_decodes_to_no_solid_is_moved_towards_the_nearest_training_shape(
        image_data: dict, tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    _train(image_data, tmp_path / "run", steps=2)
    export_image_weights(tmp_path / "run" / "last.pt", tmp_path / "image.pt")
    weights = read_image_weights(tmp_path / "image.pt")
    shapes = ShapeFile(image_data["data"])
    assert weights.training_names == tuple(shapes.names)
    targets = training_targets(tmp_path / "run", shapes, image_data["weights"], progress=False)
    slab = shapes.names.index("slab")
    ((name, distance, code),) = weights.nearest_training_codes(torch.from_numpy(targets[slab]), 1)
    assert name == "slab" and distance < 1e-2 and torch.allclose(code, torch.from_numpy(targets[slab]), atol=1e-2)

    # an encoder whose every picture gives a code far from the training shapes': the heads draw nothing
    data = read_image_checkpoint(tmp_path / "image.pt")
    data["model"]["head.weight"].zero_()
    data["model"]["head.bias"].fill_(-100.0)
    atomic_torch_save(data, tmp_path / "far.pt")
    picture = image_data["renders"] / "slab" / "view_00.png"
    options = RunOptions(image_weights=str(tmp_path / "far.pt"), convert=ConvertConfig(freecad=False),
                         picture=PictureConfig(neighbours=0))
    kept = reconstruct(picture, tmp_path / "kept", options)
    assert kept["valid"] is False and kept["image_encoder"]["code"]["decoded_to_no_solid"] is True
    moved = reconstruct(picture, tmp_path / "moved", dataclasses.replace(options, picture=PictureConfig()))
    entry = moved["image_encoder"]["code"]
    assert moved["valid"] is True and entry["share"] in PictureConfig().shares
    far = torch.full((IMAGE_CONFIG.latent_dim,), -100.0)
    nearest = [name for name, _, _ in read_image_weights(tmp_path / "far.pt").nearest_training_codes(far, 3)]
    assert entry["training_shape"] in nearest
    assert entry["codes_tried"] == nearest.index(entry["training_shape"]) * len(PictureConfig().shares) + \
        PictureConfig().shares.index(entry["share"]) + 1

    # a checkpoint away from its run folder exports without training codes, and says so
    (tmp_path / "alone").mkdir()
    (tmp_path / "alone" / "last.pt").write_bytes((tmp_path / "run" / "last.pt").read_bytes())
    export_image_weights(tmp_path / "alone" / "last.pt", tmp_path / "bare.pt")
    assert "holds no training codes" in caplog.text
    assert read_image_weights(tmp_path / "bare.pt").training_codes is None
    data["decoder"]["training_codes"] = {"codes": torch.zeros(2, IMAGE_CONFIG.latent_dim + 1), "names": ["a", "b"]}
    atomic_torch_save(data, tmp_path / "odd_codes.pt")
    with pytest.raises(InputError, match="odd_codes.pt: its training codes are not a"):
        read_image_weights(tmp_path / "odd_codes.pt")
    with pytest.raises(ConfigError, match="shares"):
        PictureConfig(shares=(0.5, 0.25))


def test_a_picture_without_a_part_fails_by_name_and_leaves_nothing(
        image_data: dict, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    _train(image_data, tmp_path / "run", steps=1)
    export_image_weights(tmp_path / "run" / "last.pt", tmp_path / "image.pt")
    Image.fromarray(np.full((64, 64), 255, np.uint8)).save(tmp_path / "blank.png")
    code = main(["reconstruct", str(tmp_path / "blank.png"), "-o", str(tmp_path / "out"), "--image-weights",
                 str(tmp_path / "image.pt"), "--shape-timeout", "0"])
    assert code == 1
    assert "blank.png: shows no part" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()
    code = main(["reconstruct", str(image_data["renders"] / "slab" / "view_00.png"), "-o", str(tmp_path / "out"),
                 "--image-weights", str(tmp_path / "missing.pt"), "--shape-timeout", "0"])
    assert code == 1 and "missing.pt: no such checkpoint file" in capsys.readouterr().err


def test_the_image_bench_scores_held_apart_views_beside_the_voxel_input(image_data: dict, tmp_path: Path) -> None:
    _train(image_data, tmp_path / "run", steps=2)
    export_image_weights(tmp_path / "run" / "last.pt", tmp_path / "image.pt")
    options = RunOptions(weights=str(image_data["weights"]), image_weights=str(tmp_path / "image.pt"),
                         convert=ConvertConfig(freecad=False), shape_timeout=None)
    config = ImageBenchConfig(n=1, views=1, options=options)
    rows = run_image_benchmark([image_data["root"] / "meshes" / "slab.stl"], tmp_path / "bench", config)
    (row,) = rows
    assert row["error"] is None and row["views"] == 1
    summary = json.loads((tmp_path / "bench" / "shapes" / "slab" / "report.json").read_text())
    training = json.loads((image_data["renders"] / "slab" / "cameras.json").read_text())
    assert {v["azimuth_degrees"] for v in summary["views"]}.isdisjoint(v["azimuth_degrees"] for v in training["views"])
    if row["views_valid"]:
        assert 0.0 <= row["iou"] <= 1.0 and row["worst_view_iou"] <= row["iou"] + 1e-12
    assert summary["voxel"]["valid"] == row["network_valid"]
    text = (tmp_path / "bench" / "summary.md").read_text()
    assert "| picture, mean of 1 |" in text and "| voxels, network only, mean of 1 |" in text

    other = dataclasses.replace(options, weights=None)  # the shipped voxel weights, not the encoder's
    with pytest.raises(SecadError, match="learned the codes of the voxel weights voxel.pt"):
        run_image_benchmark([image_data["root"] / "meshes" / "slab.stl"], tmp_path / "bench2",
                            dataclasses.replace(config, options=other))


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def _ddp_worker(rank: int, world_size: int, port: int, paths: dict[str, str], run_dir: str) -> None:
    import torch.distributed as dist

    os.environ.update(
        MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port), WORLD_SIZE=str(world_size), RANK=str(rank), LOCAL_RANK=str(rank)
    )
    torch.set_num_threads(1)
    config = ImageTrainConfig(steps=3, batch_size=6, learning_rate=3e-3, checkpoint_every=1000)
    outcome = train_image_encoder(paths["data"], paths["renders"], run_dir, config, IMAGE_CONFIG,
                                  voxel_weights=paths["weights"], progress=False)
    torch.save(outcome.encoder.state_dict(), Path(run_dir) / f"rank{rank}.pt")
    dist.destroy_process_group()


def test_two_process_ddp_keeps_the_encoders_identical(image_data: dict, tmp_path: Path) -> None:
    run = tmp_path / "ddp"
    run.mkdir()
    paths = {key: str(image_data[key]) for key in ("data", "renders", "weights")}
    mp.start_processes(_ddp_worker, args=(2, _free_port(), paths, str(run)), nprocs=2, start_method="spawn")
    first = torch.load(run / "rank0.pt", weights_only=True)
    second = torch.load(run / "rank1.pt", weights_only=True)
    for name, tensor in first.items():
        torch.testing.assert_close(tensor, second[name], rtol=0, atol=0, msg=name)
    checkpoint = read_image_checkpoint(run / "last.pt")
    assert checkpoint["step"] == 3
    for name, tensor in checkpoint["model"].items():
        torch.testing.assert_close(tensor, first[name], rtol=0, atol=0, msg=name)
    torch.manual_seed(0)
    fresh = ImageEncoder(IMAGE_CONFIG).state_dict()
    assert any(not torch.equal(fresh[name], first[name]) for name in fresh if fresh[name].is_floating_point())
