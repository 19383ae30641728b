"""Files published by rename get the mode of a plain ``open``, not mkstemp's 0600 (results on shared machines)."""

from __future__ import annotations

import os
import stat

import pytest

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


def test_a_failed_write_keeps_the_old_file_and_its_mode(tmp_path, umask):
    umask(0o022)
    path = tmp_path / "run.json"
    write_json(path, {"a": 1})
    os.chmod(path, 0o640)
    with pytest.raises(TypeError):
        write_json(path, {"a": object()})  # not JSON-serializable: fails before anything is renamed
    assert path.read_text().strip().startswith("{") and '"a": 1' in path.read_text()
    assert _mode(path) == 0o640
    assert [p.name for p in tmp_path.iterdir()] == ["run.json"]
