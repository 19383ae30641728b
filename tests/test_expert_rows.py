"""expert_rows: the per-sample rows of a per-expert table, equal to indexing, with a backward free of index_put."""

import torch

from faultloco.modules.distribution import MoEGaussianDistribution
from faultloco.modules.expert_rows import expert_rows


def _autograd_node_names(t: torch.Tensor) -> set[str]:
    names, stack, seen = set(), [t.grad_fn], set()
    while stack:
        node = stack.pop()
        if node is None or node in seen:
            continue
        seen.add(node)
        names.add(type(node).__name__)
        stack.extend(n for n, _ in node.next_functions)
    return names


def test_values_and_gradients_equal_indexing():
    g = torch.Generator().manual_seed(0)
    table = torch.randn(4, 12, generator=g, requires_grad=True)
    expert = torch.tensor([0, 3, 3, 1, 0, 3])  # expert 2 unused
    upstream = torch.randn(6, 12, generator=g)
    rows = expert_rows(table, expert)
    assert torch.equal(rows, table[expert])  # exact, not close
    (grad,) = torch.autograd.grad((rows * upstream).sum(), table)
    (ref,) = torch.autograd.grad((table[expert] * upstream).sum(), table)
    torch.testing.assert_close(grad, ref)
    assert torch.equal(grad[2], torch.zeros(12))  # an unused expert's row gets an exact zero


def test_batched_index_and_higher_rank_table():
    table = torch.arange(4 * 2 * 3, dtype=torch.float32).view(4, 2, 3)
    expert = torch.tensor([[1, 2], [3, 0], [0, 0]])  # [T, B] like a rollout
    assert torch.equal(expert_rows(table, expert), table[expert])


def test_moe_distribution_std_has_no_index_backward():
    """The per-expert std reaches the samples through a reduction, not an index whose backward serialises."""
    dist = MoEGaussianDistribution(output_dim=12, num_experts=4, init_std=0.7)
    mean = torch.zeros(8, 12, requires_grad=True)
    expert = torch.tensor([0, 1, 2, 3, 3, 2, 1, 0])
    dist.update(mean, expert)
    names = _autograd_node_names(dist.log_prob(torch.ones(8, 12)).sum())
    assert not any(n.startswith("IndexBackward") for n in names), names
    assert torch.equal(dist.std, dist.expert_std()[expert])
