"""faultloco.modules.bias_grad: nn.Linear with the bias gradient as one matrix product."""

from __future__ import annotations

import copy

import pytest
import torch
from rsl_rl.modules import MLP
from torch import nn

from faultloco.modules.bias_grad import MatmulBiasGradLinear, linear, use_matmul_bias_grad
from faultloco.modules.moe import stacked_heads_dense

from test_fault_ppo import build_and_update, small_train_cfg


def _pair() -> tuple[nn.Module, nn.Module]:
    torch.manual_seed(0)
    plain = MLP(7, 3, [16, 16], "elu")
    swapped = copy.deepcopy(plain)
    assert use_matmul_bias_grad(swapped) == 3
    return plain, swapped


@pytest.mark.parametrize("shape", [(33, 7), (5, 4, 7)])
def test_values_and_gradients_equal_nn_linear(shape: tuple[int, ...]) -> None:
    """Outputs and the gradients of input, weights and biases match nn.Linear's, for flat and batched inputs."""
    plain, swapped = _pair()
    x = torch.randn(*shape, dtype=torch.float64)
    plain.double(), swapped.double()
    xa, xb = x.clone().requires_grad_(), x.clone().requires_grad_()
    ya, yb = plain(xa), swapped(xb)
    torch.testing.assert_close(ya, yb, rtol=0, atol=1e-12)
    w = torch.randn_like(ya)
    (ya * w).sum().backward()
    (yb * w).sum().backward()
    torch.testing.assert_close(xa.grad, xb.grad, rtol=0, atol=1e-12)
    for (name, pa), pb in zip(plain.named_parameters(), swapped.parameters()):
        torch.testing.assert_close(pa.grad, pb.grad, rtol=0, atol=1e-12, msg=name)
    assert any(type(m) is MatmulBiasGradLinear for m in swapped.modules())


def test_the_layer_is_an_nn_linear_with_the_same_state_dict() -> None:
    plain, swapped = _pair()
    assert list(plain.state_dict()) == list(swapped.state_dict())
    swapped.load_state_dict(plain.state_dict())  # checkpoints load either way
    assert all(isinstance(m, nn.Linear) for m in swapped.modules() if type(m) is MatmulBiasGradLinear)


def test_outside_autograd_it_is_f_linear_and_traces() -> None:
    """Under no_grad the custom function is not used, so tracing and export see plain F.linear."""
    plain, swapped = _pair()
    x = torch.randn(4, 7)
    with torch.no_grad():
        traced = torch.jit.trace(swapped, x)
        torch.testing.assert_close(traced(x), plain(x))
    assert "LinearMatmulBiasGrad" not in str(traced.graph)


def test_stacked_dense_heads_take_the_same_gradients_through_it() -> None:
    """The MoE's stacked expert heads (two functional linears over K heads) with ``linear`` swapped in."""
    torch.manual_seed(1)
    k, latent, hidden, out = 4, 6, 5, 3
    params = [torch.randn(*shape, dtype=torch.float64) for _ in range(k)
              for shape in ((hidden, latent), (hidden,), (out, hidden), (out,))]
    z, expert = torch.randn(40, latent, dtype=torch.float64), torch.randint(0, k, (40,))
    grads = []
    for fn in (torch.nn.functional.linear, linear):
        ps = [p.clone().requires_grad_() for p in params]
        w1, b1, w2, b2 = ps[0::4], ps[1::4], ps[2::4], ps[3::4]
        y = stacked_heads_dense(z, expert, w1, b1, torch.nn.ELU(), w2, b2, linear=fn)
        y.square().sum().backward()
        grads.append((y.detach(), [p.grad for p in ps]))
    torch.testing.assert_close(grads[0][0], grads[1][0], rtol=0, atol=1e-12)
    for ga, gb in zip(grads[0][1], grads[1][1]):
        torch.testing.assert_close(ga, gb, rtol=0, atol=1e-12)


@pytest.mark.parametrize("actor, pcgrad", [("mlp", False), ("moe", False), ("moe", True)])
def test_fault_ppo_option_swaps_every_linear_and_keeps_the_update(actor: str, pcgrad: bool) -> None:
    """``algorithm.matmul_bias_grad``: every nn.Linear of actor and critic is swapped, and one PPO update on the
    same rollout gives the same losses and parameters as without it (with PCGrad's extra backward too)."""
    cfg = small_train_cfg(actor)
    if pcgrad:
        cfg["algorithm"].update(use_pcgrad=True, pcgrad_num_tasks=4)
    ref_alg, ref = build_and_update(cfg)
    cfg["algorithm"]["matmul_bias_grad"] = True
    alg, loss = build_and_update(cfg)
    for net in (alg.actor, alg.critic):
        layers = [m for m in net.modules() if isinstance(m, nn.Linear)]
        assert layers and all(type(m) is MatmulBiasGradLinear for m in layers)
        if actor == "moe":  # the stacked dense expert heads, computed functionally
            assert net.linear_fn is linear and net._dispatch_mode() == "dense"
    assert not any(type(m) is MatmulBiasGradLinear for m in ref_alg.actor.modules())
    assert set(loss) == set(ref)
    for name, value in ref.items():
        assert loss[name] == pytest.approx(value, rel=1e-4, abs=1e-6), name
    for pa, pb in zip(ref_alg.actor.parameters(), alg.actor.parameters()):
        torch.testing.assert_close(pa, pb, rtol=1e-4, atol=1e-6)
