"""benchmarks/inductor_cache.sh: the inductor cache packed on one machine comes back whole on another."""

import shutil
import subprocess
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "inductor_cache.sh"

pytestmark = pytest.mark.skipif(shutil.which("xz") is None or shutil.which("bash") is None,
                                reason="needs bash and xz")


def run(cmd: str, tmp_path: Path, **env: str) -> subprocess.CompletedProcess:
    return subprocess.run(["bash", str(SCRIPT), cmd], cwd=tmp_path, env={"PATH": "/usr/bin:/bin", **env},
                          capture_output=True, text=True, timeout=60)


def test_save_then_restore_round_trips_the_cache(tmp_path):
    src = tmp_path / "machine_a" / "torchinductor_root"
    (src / "fxgraph" / "ab").mkdir(parents=True)
    (src / "fxgraph" / "ab" / "entry").write_bytes(b"\x00compiled\xff")
    (src / "triton.so").write_text("kernel")
    out = tmp_path / "out"
    out.mkdir()
    saved = run("save", tmp_path, OUT=str(out), TORCHINDUCTOR_CACHE_DIR=str(src))
    assert saved.returncode == 0, saved.stderr
    packed = out / "inductorcache.tar.xz"
    assert packed.is_file() and not (out / "inductorcache.tar.xz.tmp").exists()

    dst = tmp_path / "machine_b" / "cache"
    restored = run("restore", tmp_path, TORCHINDUCTOR_CACHE_DIR=str(dst), INDUCTOR_CACHE_FILE=str(packed))
    assert restored.returncode == 0, restored.stderr
    assert (dst / "fxgraph" / "ab" / "entry").read_bytes() == b"\x00compiled\xff"
    assert (dst / "triton.so").read_text() == "kernel"


def test_restore_without_a_file_changes_nothing(tmp_path):
    dst = tmp_path / "cache"
    res = run("restore", tmp_path, TORCHINDUCTOR_CACHE_DIR=str(dst), INDUCTOR_CACHE_FILE=str(tmp_path / "none.tar.xz"))
    assert res.returncode == 0 and "nothing restored" in res.stdout
    assert not dst.exists()


def test_save_names_what_is_missing(tmp_path):
    res = run("save", tmp_path, TORCHINDUCTOR_CACHE_DIR=str(tmp_path / "absent"))
    assert res.returncode == 1 and "$OUT is not set" in res.stderr
    res = run("save", tmp_path, OUT=str(tmp_path), TORCHINDUCTOR_CACHE_DIR=str(tmp_path / "absent"))
    assert res.returncode == 1 and "no inductor cache" in res.stderr
    assert run("bogus", tmp_path).returncode == 2
