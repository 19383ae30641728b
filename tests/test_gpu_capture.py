"""The captured PPO update on a GPU: the same losses and parameters as the eager update, with and without the
mini-batch gathers in the graph (``algorithm.capture_gathers``), and with them reading padded rows
(``algorithm.pad_gather_rows``; the widths below are not multiples of 4 floats, as the env's 385 and 455). Skipped without CUDA (CI has none); run it on the
GPU machine: ``python -m pytest -q tests/test_gpu_capture.py`` (docs/benchmarks.md, "Next GPU session")."""

from __future__ import annotations

import copy

import pytest
import torch

from faultloco.modules.bench import filled_ppo, load_agent_cfg

pytestmark = pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA (captured update)")

UPDATES = 3


def _train(agent: str, **algorithm) -> tuple[list[dict[str, float]], dict[str, torch.Tensor]]:
    cfg = copy.deepcopy(load_agent_cfg(agent))
    cfg["algorithm"].update(algorithm)
    alg, _ = filled_ppo(cfg, policy_dim=97, estimator_dim=40, critic_dim=113, num_envs=256, num_steps=8,
                        device="cuda", seed=3)
    losses = []
    for k in range(UPDATES):
        if k:  # a new rollout's returns: rsl-rl's compute_returns assigns a new advantages buffer
            with torch.inference_mode():
                alg.storage.values.mul_(0.9)
                alg.compute_returns(alg.storage.observations[-1])
        torch.manual_seed(100 + k)  # the same mini-batch permutation for every variant
        losses.append(alg.update())
    params = {f"actor.{n}": p.detach().clone() for n, p in alg.actor.named_parameters()}
    params.update({f"critic.{n}": p.detach().clone() for n, p in alg.critic.named_parameters()})
    return losses, params


@pytest.mark.parametrize("agent", ["moe_large", "mlp_large"])
@pytest.mark.parametrize(("capture_gathers", "pad_gather_rows"), [(False, False), (True, False), (True, True)])
def test_captured_update_matches_eager(agent: str, capture_gathers: bool, pad_gather_rows: bool) -> None:
    eager_losses, eager_params = _train(agent)
    losses, params = _train(agent, cuda_graph_update=True, capture_gathers=capture_gathers,
                            pad_gather_rows=pad_gather_rows)
    for k, (a, b) in enumerate(zip(losses, eager_losses)):
        for name in ("value", "surrogate", "entropy", "vel_est", "fault_cls"):  # the MLP has no aux losses
            if name not in b:
                continue
            assert a[name] == pytest.approx(b[name], rel=1e-3, abs=1e-5), (k, name)
    for name, p in params.items():
        torch.testing.assert_close(p, eager_params[name], rtol=1e-3, atol=1e-4, msg=name)
