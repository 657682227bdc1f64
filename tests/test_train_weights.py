"""Weights files: exported small, read back by every checkpoint reader, and the default's resolution."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from secad.errors import InputError
from secad.model.config import tiny_config
from secad.model.network import SECADNet
from secad.train.checkpoints import read_checkpoint, save_checkpoint
from secad.train.finetune import _network_for
from secad.train.weights import WEIGHTS_ENV, default_weights, export_weights, resolve_weights, shipped_weights_path


def _training_checkpoint(path: Path) -> SECADNet:
    network = SECADNet(tiny_config())
    with torch.no_grad():
        for parameter in network.parameters():
            parameter.add_(torch.randn_like(parameter) * 0.01)
    optimizer = torch.optim.Adam(network.parameters())
    save_checkpoint(
        path,
        {
            "model_config": network.config.to_dict(),
            "model": network.state_dict(),
            "optimizer": optimizer.state_dict(),
            "step": 7,
            "epoch": 1,
            "best_metric": 0.25,
        },
    )
    return network


@pytest.mark.parametrize("dtype", ["bf16", "fp32"])
def test_exported_weights_load_into_the_same_network(tmp_path: Path, dtype: str) -> None:
    trained = _training_checkpoint(tmp_path / "last.pt")
    summary = export_weights(tmp_path / "last.pt", tmp_path / "weights.pt", dtype)
    assert summary["step"] == 7 and summary["storage_dtype"] == dtype
    stored = read_checkpoint(tmp_path / "weights.pt")
    assert "optimizer" not in stored
    loaded = _network_for(tmp_path / "weights.pt", None)
    assert loaded.config == trained.config
    for (name, expected), actual in zip(trained.state_dict().items(), loaded.state_dict().values(), strict=True):
        assert actual.dtype == torch.float32, name
        wanted = expected.to(torch.bfloat16).float() if dtype == "bf16" else expected
        assert torch.equal(actual, wanted), name
    if dtype == "bf16":
        assert summary["bytes"] < 0.6 * 4 * summary["parameters"]  # about half of fp32 storage


def test_weights_of_another_config_are_refused_clearly(tmp_path: Path) -> None:
    _training_checkpoint(tmp_path / "last.pt")
    export_weights(tmp_path / "last.pt", tmp_path / "weights.pt")
    stored = read_checkpoint(tmp_path / "weights.pt")
    stored["model_config"]["sketch_width"] = 32  # the config no longer matches the tensors
    payload = {key: value for key, value in stored.items() if key not in ("format", "format_version")}
    save_checkpoint(tmp_path / "mismatch.pt", payload)
    with pytest.raises(InputError, match="mismatch.pt.*sketch head|mismatch.pt.*shape"):
        _network_for(tmp_path / "mismatch.pt", None)


def test_default_weights_follow_the_environment(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(WEIGHTS_ENV, "none")
    assert default_weights() is None
    monkeypatch.setenv(WEIGHTS_ENV, str(tmp_path / "w.pt"))
    assert default_weights() == tmp_path / "w.pt"
    monkeypatch.delenv(WEIGHTS_ENV)
    shipped = shipped_weights_path()
    assert default_weights() == (shipped if shipped.is_file() else None)
    assert resolve_weights("None") is None
    assert resolve_weights(tmp_path / "x.pt") == tmp_path / "x.pt"


def test_missing_shipped_weights_are_said_not_silently_replaced(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    """An installation built without its package data starts from the initialization, with a warning."""
    import secad.train.weights as weights

    monkeypatch.delenv(WEIGHTS_ENV, raising=False)
    monkeypatch.setattr(weights, "shipped_weights_path", lambda: tmp_path / "secad-f360.pt")
    with caplog.at_level("WARNING", logger="secad.train.weights"):
        assert weights.default_weights() is None
    assert "missing from this installation" in caplog.text and str(tmp_path / "secad-f360.pt") in caplog.text


def test_the_shipped_weights_are_package_data() -> None:
    shipped = shipped_weights_path()
    assert shipped.is_file() and shipped.parent.parent == Path(__import__("secad").__file__).parent
