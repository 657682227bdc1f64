"""Pre-training: checkpoints, exact resumption, clear errors, and two-process DDP on the CPU."""

from __future__ import annotations

import json
import os
import socket
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.multiprocessing as mp
from tests.test_train_finetune import box_shape, write_shapes

from secad.cli import main
from secad.errors import SecadError
from secad.model.config import tiny_config
from secad.train.checkpoints import read_checkpoint
from secad.train.config import FinetuneConfig, TrainConfig
from secad.train.finetune import finetune_shape
from secad.train.pretrain import train

MODEL = tiny_config(latent_dim=16, sketch_width=32, encoder_channels=(4, 4, 8, 8, 16))


def small_config(**overrides: object) -> TrainConfig:
    values: dict[str, object] = dict(steps=4, batch_size=2, points_per_shape=256, checkpoint_every=2, log_every=1)
    values.update(overrides)
    return TrainConfig(**values)  # type: ignore[arg-type]


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("data")
    halves = [
        np.array([0.3, 0.2, 0.15]),
        np.array([0.1, 0.4, 0.2]),
        np.array([0.25, 0.25, 0.4]),
        np.array([0.4, 0.1, 0.1]),
    ]
    shapes = [box_shape(f"box{i}", half=half, seed=i, count=1024) for i, half in enumerate(halves)]
    return write_shapes(folder / "train.h5", shapes)


def _parameters(path: Path) -> dict[str, torch.Tensor]:
    return read_checkpoint(path)["model"]


def test_resume_continues_at_the_same_step_with_the_same_parameters(dataset: Path, tmp_path: Path) -> None:
    straight = tmp_path / "straight"
    train(dataset, straight, small_config(steps=4), MODEL, progress=False)
    interrupted = tmp_path / "interrupted"
    train(dataset, interrupted, small_config(steps=2), MODEL, progress=False)  # "killed" after step 2
    assert read_checkpoint(interrupted / "last.pt")["step"] == 2
    train(dataset, interrupted, small_config(steps=4), None, resume=True, progress=False)
    resumed = read_checkpoint(interrupted / "last.pt")
    assert resumed["step"] == 4
    expected = _parameters(straight / "last.pt")
    for name, tensor in resumed["model"].items():
        torch.testing.assert_close(tensor, expected[name], rtol=0, atol=0, msg=name)
    assert (straight / "best.pt").is_file()
    assert any((straight / "tensorboard").iterdir())


def test_checkpoint_feeds_finetuning(dataset: Path, tmp_path: Path) -> None:
    train(dataset, tmp_path / "run", small_config(steps=2, impl="reference", precision="fp32"), MODEL, progress=False)
    state = finetune_shape(box_shape(count=512), tmp_path / "run" / "last.pt", FinetuneConfig(steps=2), progress=False)
    assert state.model_config == MODEL


def test_wrong_model_corrupt_and_truncated_checkpoints_give_clear_errors(dataset: Path, tmp_path: Path) -> None:
    train(dataset, tmp_path / "run", small_config(steps=1), MODEL, progress=False)
    last = tmp_path / "run" / "last.pt"
    data = torch.load(last, weights_only=True)
    data["model"]["box_head.linear.weight"] = torch.zeros(3, 3)
    wrong = tmp_path / "wrong.pt"
    torch.save(data, wrong)
    with pytest.raises(SecadError, match=r"wrong.pt.*box_head.linear.weight.*shape"):
        finetune_shape(box_shape(count=512), wrong, progress=False)
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes(last.read_bytes()[:1000])
    with pytest.raises(SecadError, match="truncated.pt.*corrupt or truncated"):
        finetune_shape(box_shape(count=512), truncated, progress=False)
    state_file = tmp_path / "other.pt"
    torch.save({"format": "secad-finetuned", "format_version": 1}, state_file)
    with pytest.raises(SecadError, match="other.pt.*not a secad-checkpoint"):
        read_checkpoint(state_file)
    with pytest.raises(SecadError, match="no checkpoint to resume"):
        train(dataset, tmp_path / "empty", small_config(), MODEL, resume=True, progress=False)


def test_train_command(dataset: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    config = tmp_path / "config.json"
    config.write_text(json.dumps({"model": MODEL.to_dict(), "train": {"checkpoint_every": 1}}))
    run = tmp_path / "run"
    args = [
        "train",
        "--data",
        str(dataset),
        "--val",
        str(dataset),
        "-o",
        str(run),
        "--steps",
        "2",
        "--batch-size",
        "2",
        "--points-per-shape",
        "128",
        "--config",
        str(config),
        "--no-progress",
    ]
    assert main(args) == 0
    assert read_checkpoint(run / "last.pt")["step"] == 2
    assert main([*args[:-3], "--steps", "3", "--resume", "--no-progress"]) == 0
    assert read_checkpoint(run / "last.pt")["step"] == 3
    assert main(["train", "--data", str(tmp_path / "nothing.h5"), "-o", str(run), "--no-progress"]) == 1
    assert "nothing.h5" in capsys.readouterr().err


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def _ddp_worker(rank: int, world_size: int, port: int, dataset: str, run_dir: str, model: dict) -> None:
    import torch.distributed as dist

    from secad.model.config import ModelConfig

    os.environ.update(
        MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port), WORLD_SIZE=str(world_size), RANK=str(rank), LOCAL_RANK=str(rank)
    )
    torch.set_num_threads(1)
    outcome = train(dataset, run_dir, small_config(steps=3, batch_size=2), ModelConfig.from_dict(model), progress=False)
    torch.save(outcome.network.state_dict(), Path(run_dir) / f"rank{rank}.pt")
    dist.destroy_process_group()


def test_two_process_ddp_keeps_parameters_identical(dataset: Path, tmp_path: Path) -> None:
    run = tmp_path / "ddp"
    run.mkdir()
    mp.start_processes(
        _ddp_worker, args=(2, _free_port(), str(dataset), str(run), MODEL.to_dict()), nprocs=2, start_method="spawn"
    )
    first = torch.load(run / "rank0.pt", weights_only=True)
    second = torch.load(run / "rank1.pt", weights_only=True)
    for name, tensor in first.items():
        torch.testing.assert_close(tensor, second[name], rtol=0, atol=0, msg=name)
    checkpoint = read_checkpoint(run / "last.pt")
    assert checkpoint["step"] == 3
    for name, tensor in checkpoint["model"].items():
        torch.testing.assert_close(tensor, first[name], rtol=0, atol=0, msg=name)
    # The ranks really trained: the parameters moved away from a fresh network's.
    torch.manual_seed(0)
    from secad.model.network import SECADNet

    fresh = SECADNet(MODEL).state_dict()
    assert any(not torch.equal(fresh[name], first[name]) for name in fresh)
