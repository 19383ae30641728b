"""Multi-process training through rsl-rl's torch.distributed path, on CPU with gloo (two ranks via torchrun)."""

import os
import socket
import subprocess
import sys
from pathlib import Path

import torch

HERE = Path(__file__).parent


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _torchrun(*args: str, timeout: int = 600) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc-per-node", "2", "--master-addr", "127.0.0.1",
           "--master-port", str(_free_port()), *args]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=env)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return proc


def test_two_ranks_train_one_model(tmp_path):
    """Ranks start from different weights and see different data, yet end with identical parameters that moved
    (rank 0's weights broadcast, gradients all-reduced, one KL-adapted learning rate); only rank 0 writes a run."""
    _torchrun(str(HERE / "distributed_worker.py"), str(tmp_path))
    r0, r1 = (torch.load(tmp_path / f"rank{r}.pt", weights_only=False) for r in (0, 1))
    assert r0["distributed"] and r1["distributed"]
    assert any(not torch.equal(r0["initial"][k], r1["initial"][k]) for k in r0["initial"])
    for k in r0["final"]:
        assert torch.allclose(r0["final"][k], r1["final"][k], atol=1e-6), k
    assert any(not torch.equal(r0["final"][k], r0["initial"][k]) for k in r0["final"])
    assert r0["lr"] == r1["lr"]
    assert (tmp_path / "run").is_dir() and not (tmp_path / "run1").exists()


def test_torchrun_cli_on_cpu(tmp_path):
    """``torchrun ... -m faultloco.cli.train --device cpu``: both ranks train the Go2 env, rank 0 alone writes."""
    _torchrun("-m", "faultloco.cli.train", "--task", "go2_flat", "--agent", "mlp_small", "--num-envs", "4",
              "--device", "cpu", "--max-iterations", "2", "--log-dir", str(tmp_path), "--run-name", "ddp")
    runs = list((tmp_path / "go2_flat").iterdir())
    assert len(runs) == 1 and runs[0].name.endswith("ddp")
    assert (runs[0] / "model_1.pt").exists()
