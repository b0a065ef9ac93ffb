"""Checkpoints: what ``load_checkpoint`` accepts, and the one-line reason for everything else."""
from __future__ import annotations

import pytest
import torch

from genad_model.training.checkpoint import CheckpointError, load_checkpoint, save_checkpoint


def _content() -> dict:
    return {"model": {"w": torch.arange(3.0)}, "config": {"name": "tiny"}, "step": 7}


def test_a_saved_checkpoint_loads_back_with_weights_only(tmp_path):
    save_checkpoint(tmp_path / "c.pt", _content())
    loaded = load_checkpoint(tmp_path / "c.pt")
    assert loaded["step"] == 7 and torch.equal(loaded["model"]["w"], torch.arange(3.0))
    assert torch.load(tmp_path / "c.pt", weights_only=True)["format"] == "genad.checkpoint"


def test_bad_files_are_refused_with_the_reason(tmp_path):
    with pytest.raises(CheckpointError, match="no such checkpoint file"):
        load_checkpoint(tmp_path / "missing.pt")
    (tmp_path / "text.pt").write_text("hello\n")
    with pytest.raises(CheckpointError, match="text.pt: not a checkpoint"):
        load_checkpoint(tmp_path / "text.pt")
    save_checkpoint(tmp_path / "c.pt", _content())
    data = (tmp_path / "c.pt").read_bytes()
    (tmp_path / "cut.pt").write_bytes(data[: len(data) // 2])              # a copy cut short
    with pytest.raises(CheckpointError, match="cut.pt: not a checkpoint"):
        load_checkpoint(tmp_path / "cut.pt")
    torch.save({"w": torch.zeros(1)}, tmp_path / "plain.pt")             # a torch file, not ours
    with pytest.raises(CheckpointError, match="not a genad checkpoint"):
        load_checkpoint(tmp_path / "plain.pt")
    content = _content()
    del content["step"]
    save_checkpoint(tmp_path / "nostep.pt", content)
    with pytest.raises(CheckpointError, match="without 'step'"):
        load_checkpoint(tmp_path / "nostep.pt")
