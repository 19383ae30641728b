"""benchmarks/probe_grouped_mm.py: the sort + grouped-matmul expert dispatch equals the dense one."""

import importlib.util
from pathlib import Path

import torch

SCRIPT = Path(__file__).parents[1] / "benchmarks" / "probe_grouped_mm.py"
spec = importlib.util.spec_from_file_location("probe_grouped_mm", SCRIPT)
probe = importlib.util.module_from_spec(spec)
spec.loader.exec_module(probe)


def test_grouped_dispatch_matches_dense_outputs_and_gradients() -> None:
    diff = probe.agreement(batch=300, k=4, d_in=32, hidden=16, d_out=12, dtype=torch.float32, device="cpu")
    assert set(diff) == {"y", "z"} | {f"{n}{i}" for n in ("w1", "b1", "w2", "b2") for i in range(4)}
    assert max(diff.values()) < 1e-5, diff


def test_grouped_dispatch_routes_each_sample_to_its_own_head() -> None:
    p = probe.make_heads(3, 8, 8, 5, torch.float32, "cpu")
    z, expert = probe.inputs(50, 3, 8, torch.float32, "cpu")
    y = probe.grouped_heads(z, expert, p)
    for i in (0, 17, 49):
        k = int(expert[i])
        head = torch.nn.functional.elu(z[i] @ p["w1"][k].T + p["b1"][k]) @ p["w2"][k].T + p["b2"][k]
        torch.testing.assert_close(y[i], head)
