"""Files published by rename get the mode of a plain ``open``, not mkstemp's 0600 (results on shared machines)."""

from __future__ import annotations

import os
import stat
from pathlib import Path

import pytest
import torch

from faultloco.atomic import new_mode, replacing
from faultloco.cli.common import write_json
from faultloco.runners.runner import atomic_torch_save


@pytest.fixture
def umask():
    """Set the process umask for one test and put the old one back."""
    old = os.umask(0o022)
    yield lambda mask: os.umask(mask)
    os.umask(old)


def _mode(path) -> int:
    return stat.S_IMODE(os.stat(path).st_mode)


@pytest.mark.parametrize("mask, want", [(0o022, 0o644), (0o077, 0o600), (0o002, 0o664)])
def test_results_and_checkpoints_follow_the_umask(tmp_path, umask, mask, want):
    umask(mask)
    write_json(tmp_path / "metrics.json", {"reward": 1.0})
    atomic_torch_save({"iter": 3}, str(tmp_path / "model_3.pt"))
    assert _mode(tmp_path / "metrics.json") == want
    assert _mode(tmp_path / "model_3.pt") == want
    assert sorted(p.name for p in tmp_path.iterdir()) == ["metrics.json", "model_3.pt"]  # no temp file left


def test_a_write_that_fails_midway_keeps_the_old_file_and_leaves_no_temp(tmp_path, umask):
    umask(0o022)
    path = tmp_path / "model_3.pt"
    atomic_torch_save({"iter": 3}, str(path))
    os.chmod(path, 0o640)
    with pytest.raises(Exception, match="pickle"):
        atomic_torch_save({"iter": 4, "bad": lambda: None}, str(path))  # torch.save fails after it began writing
    assert torch.load(path)["iter"] == 3 and _mode(path) == 0o640
    assert [p.name for p in tmp_path.iterdir()] == ["model_3.pt"]


def test_replacing_creates_the_folder_and_publishes_with_the_new_file_mode(tmp_path, umask):
    umask(0o027)
    target = tmp_path / "a" / "b" / "policy.onnx"
    with replacing(target, suffix=".onnx") as tmp:
        assert tmp.endswith(".onnx") and os.path.dirname(tmp) == str(target.parent)
        Path(tmp).write_bytes(b"onnx")
    assert target.read_bytes() == b"onnx" and _mode(target) == 0o640
    assert new_mode(directory=True) == 0o750
