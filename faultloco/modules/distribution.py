"""Per-expert Gaussian action distribution for the MoE actor.

``MoEGaussianDistribution`` is rsl_rl's state-independent :class:`GaussianDistribution` with one std vector per
expert (``std_param`` / ``log_std_param`` of shape ``[K, A]``) and an optional per-expert mask of active action
dims (experts that drive fewer than ``A`` joints). With a mask:

- the mean, the samples and the reported std are exactly 0 on inactive dims;
- log-prob, entropy and KL are summed over the active dims only.

The model calls ``update(mean, expert)`` with the per-sample expert index. ``params`` is ``(mean, std, mask)``
(``mask`` as float), so the rollout storage keeps the mask and ``kl_divergence`` needs nothing else.

``SyncFreeGaussianDistribution`` is rsl_rl's own Gaussian with only ``sample()`` changed, for the MLP baseline:
the same parameters and checkpoints, without the host sync of ``torch.normal``.
"""

from __future__ import annotations

import math

import torch
import torch.nn as nn
from torch.distributions import Normal

from rsl_rl.modules.distribution import GaussianDistribution

from .expert_rows import expert_rows

__all__ = ["MoEGaussianDistribution", "SyncFreeGaussianDistribution"]

_LOG_SQRT_2PI = 0.5 * math.log(2.0 * math.pi)


class SyncFreeGaussianDistribution(GaussianDistribution):
    """rsl_rl's Gaussian, sampled as ``mean + std * eps``.

    ``Normal.sample()`` calls ``torch.normal(mean, std)``, which checks ``std >= 0`` with a host sync: once per
    rollout step, and it makes a PPO update that samples (``stochastic_output=True``) uncapturable in a CUDA graph.
    ``std`` is a clamp to positive bounds here, so the check is moot.
    """

    def sample(self) -> torch.Tensor:
        d = self._distribution
        with torch.no_grad():
            return d.loc + d.scale * torch.randn_like(d.loc)  # type: ignore[union-attr]


class MoEGaussianDistribution(GaussianDistribution):
    """Diagonal Gaussian with a learnable std per expert and masked (inactive) action dims."""

    def __init__(
        self,
        output_dim: int,
        num_experts: int = 1,
        init_std: float = 1.0,
        std_range: tuple[float, float] = (1e-6, 1e6),
        std_type: str = "scalar",
        learn_std: bool = True,
        active_mask: torch.Tensor | None = None,
    ) -> None:
        """Args:
        output_dim: action dim A.
        num_experts: K (one std row per expert).
        init_std, std_range, std_type, learn_std: as rsl_rl's GaussianDistribution.
        active_mask: bool/float ``[K, A]``, 1 where expert k drives action dim a. None = all active.
        """
        super().__init__(output_dim, init_std, std_range, std_type, learn_std)
        self.num_experts = int(num_experts)
        # Replace the [A] parameter of the parent by a [K, A] one
        if std_type == "scalar":
            self.std_param = nn.Parameter(init_std * torch.ones(self.num_experts, output_dim), requires_grad=learn_std)
        else:
            self.log_std_param = nn.Parameter(
                math.log(init_std) * torch.ones(self.num_experts, output_dim), requires_grad=learn_std
            )
        if active_mask is None:
            active_mask = torch.ones(self.num_experts, output_dim)
        active_mask = torch.as_tensor(active_mask, dtype=torch.float32)
        if tuple(active_mask.shape) != (self.num_experts, output_dim):
            raise ValueError(f"active_mask must be [{self.num_experts}, {output_dim}], got {tuple(active_mask.shape)}")
        self.register_buffer("active_mask", active_mask, persistent=False)
        self._mean: torch.Tensor | None = None
        self._std: torch.Tensor | None = None
        self._mask: torch.Tensor | None = None

    # ------------------------------------------------------------------------------------------------------
    def expert_std(self) -> torch.Tensor:
        """Clamped std of every expert, ``[K, A]`` (inactive dims included, unmasked)."""
        if self.std_type == "scalar":
            return self.std_param.clamp(self.std_range[0], self.std_range[1])
        return torch.exp(self.log_std_param.clamp(self.log_std_range[0], self.log_std_range[1]))

    def update(self, mlp_output: torch.Tensor, expert: torch.Tensor | None = None) -> None:  # type: ignore[override]
        """Set the distribution from the (already masked) mean ``[..., A]`` and the expert index ``[...]``."""
        if expert is None:
            if self.num_experts != 1:
                raise ValueError("MoEGaussianDistribution.update needs the per-sample expert index")
            expert = torch.zeros(mlp_output.shape[:-1], dtype=torch.long, device=mlp_output.device)
        expert = expert.long()
        std = expert_rows(self.expert_std(), expert)  # [..., A]; unselected rows get an exact zero gradient
        mask = self.active_mask[expert]
        self._mean = mlp_output
        self._std = std
        self._mask = mask
        self._distribution = Normal(mlp_output, std)

    def sample(self) -> torch.Tensor:
        """A draw of N(mean, std) on the active dims (0 elsewhere).

        Written as ``mean + std * eps`` rather than ``Normal.sample()``: ``torch.normal(mean, std)`` checks
        ``std >= 0`` with a host sync (once per rollout step, and it makes the update uncapturable in a CUDA
        graph); ``std`` is a clamp of positive bounds, so the check is moot.
        """
        with torch.no_grad():
            eps = torch.randn_like(self._mean)  # type: ignore[arg-type]
            return (self._mean + self._std * eps) * self._mask  # type: ignore[operator]

    @property
    def mean(self) -> torch.Tensor:
        return self._mean * self._mask  # type: ignore[operator]

    @property
    def std(self) -> torch.Tensor:
        """Per-sample std, 0 on inactive dims."""
        return self._std * self._mask  # type: ignore[operator]

    @property
    def entropy(self) -> torch.Tensor:
        ent = 0.5 + _LOG_SQRT_2PI + torch.log(self._std)  # type: ignore[arg-type]
        return (ent * self._mask).sum(dim=-1)

    @property
    def params(self) -> tuple[torch.Tensor, ...]:
        return (self._mean, self._std, self._mask)  # type: ignore[return-value]

    def log_prob(self, outputs: torch.Tensor) -> torch.Tensor:
        return (self._distribution.log_prob(outputs) * self._mask).sum(dim=-1)  # type: ignore[union-attr]

    def kl_divergence(self, old_params: tuple[torch.Tensor, ...], new_params: tuple[torch.Tensor, ...]) -> torch.Tensor:
        old_mean, old_std, old_mask = old_params[:3]
        new_mean, new_std = new_params[:2]
        kl = torch.distributions.kl_divergence(Normal(old_mean, old_std), Normal(new_mean, new_std))
        return (kl * old_mask).sum(dim=-1)
