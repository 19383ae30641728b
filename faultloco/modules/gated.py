"""Learned-gating dense MoE actor: the ablation of the fault-aware (explicitly routed) MoE.

Same encoder / experts / velocity estimator as :class:`~faultloco.modules.moe.MoEActor`, but the expert weights
come from a softmax gate on the encoder latent (paper eq. 1-2)::

    g = softmax(gate(z(o)))            # [B, K]
    a = sum_k g_k * e_k(z(o))

With ``top_k`` set, only the k largest gate weights are kept and renormalised (the other experts still run:
the mixture is computed densely, so the compute is C_enc + C_gate + sum_k C_k). No fault label or classifier is
needed for routing; a classifier can still be trained for metrics (``classifier_cfg``, default off).

Auxiliary losses (same interface as the MoE actor, weighted by FaultPPO's ``aux_loss_coefs``):

- ``load_balance``: Switch-Transformer style ``K * sum_k f_k * P_k`` with f_k the fraction of samples whose top-1
  expert is k and P_k the mean gate probability of expert k. Its minimum, 1, is reached for a balanced gate
  (in particular a uniform gate); a collapsed gate gives K.
- ``gate_entropy``: mean per-sample entropy of the gate distribution (use a negative coefficient to encourage
  soft gates, a positive one for decisive gates).

The action distribution is rsl_rl's shared-std ``GaussianDistribution`` by default.
"""

from __future__ import annotations

import copy

import torch
import torch.nn as nn
from tensordict import TensorDict

from rsl_rl.utils import unpad_trajectories

from .moe import MoEActor, _ExportMoEBase, make_mlp

__all__ = ["GatedMoEActor"]


class GatedMoEActor(MoEActor):
    """Dense MoE actor with a learned softmax gate (optional top-k), load-balance and gate-entropy losses."""

    def __init__(
        self,
        obs: TensorDict,
        obs_groups: dict[str, list[str]],
        obs_set: str,
        output_dim: int,
        num_experts: int | str = "auto",
        gate_hidden_dims: tuple[int, ...] | list[int] = (),
        top_k: int | None = None,
        distribution_cfg: dict | None = None,
        classifier_cfg: dict | str | None = None,
        eval_velocity_input: str = "estimator",
        **moe_cfg,
    ) -> None:
        """``moe_cfg``: the MoEActor keys except the routing ones (``routing``, ``eval_routing``,
        ``routing_schedule``, ``class_to_expert``, ``expert_output_joints`` are not used by a learned gate)."""
        for key in ("routing", "eval_routing", "routing_schedule", "expert_output_joints"):
            if key in moe_cfg:
                raise TypeError(f"GatedMoEActor does not take '{key}' (routing is learned)")
        if distribution_cfg is None:
            distribution_cfg = {"class_name": "GaussianDistribution", "init_std": 1.0, "std_type": "scalar"}
        super().__init__(
            obs, obs_groups, obs_set, output_dim, num_experts=num_experts, distribution_cfg=distribution_cfg,
            classifier_cfg=classifier_cfg, routing="label", eval_routing="label",
            eval_velocity_input=eval_velocity_input, **moe_cfg,
        )  # fmt: skip
        if top_k is not None and not (1 <= int(top_k) <= self.num_experts):
            raise ValueError(f"top_k must be in [1, {self.num_experts}], got {top_k}")
        self.top_k = None if top_k is None else int(top_k)
        self.gate = make_mlp(self.latent_dim, self.num_experts, list(gate_hidden_dims), "elu")

    # -- routing is learned: no expert index is read or recorded -------------------------------------------
    @property
    def _records_expert(self) -> bool:
        return False

    def _route(self, obs: TensorDict, mode: str, lead: torch.Size) -> torch.Tensor:
        dev = obs[self.obs_groups[0]].device
        return torch.zeros(lead, dtype=torch.long, device=dev)

    def schedule_probs(self) -> dict[str, float]:
        return {"estimator_velocity": super().schedule_probs()["estimator_velocity"]}

    def pcgrad_shared_module(self) -> None:
        """None: the gate and the std are shared too (:meth:`pcgrad_shared_parameters`), not just the encoder."""
        return None

    def pcgrad_shared_parameters(self) -> list[nn.Parameter]:
        """Every policy parameter (FaultPPO's ``use_pcgrad``): each sample's gate mixes all experts and the std
        is shared, so every fault condition's loss reaches them all. Not the estimator's or classifier's."""
        aux = {id(p) for m in (self.estimator, self.classifier) if m is not None for p in m.parameters()}
        return [p for p in self.parameters() if id(p) not in aux]

    def gate_probs_from_latent(self, z: torch.Tensor) -> torch.Tensor:
        """Softmax gate ``[B, K]`` (before top-k)."""
        return torch.softmax(self.gate(z), dim=-1)

    def mixture_weights(self, probs: torch.Tensor) -> torch.Tensor:
        """Gate weights after optional top-k truncation and renormalisation."""
        if self.top_k is None or self.top_k == self.num_experts:
            return probs
        top_val, top_idx = probs.topk(self.top_k, dim=-1)
        w = torch.zeros_like(probs).scatter(-1, top_idx, top_val)
        return w / w.sum(-1, keepdim=True)

    def compute_mean(self, z: torch.Tensor, route: torch.Tensor | None) -> torch.Tensor:
        w = self.mixture_weights(self.gate_probs_from_latent(z))
        out = None
        for k, head in enumerate(self.experts):
            y = head(z) * w[:, k : k + 1]
            out = y if out is None else out + y
        return out  # type: ignore[return-value]

    def update_distribution(self, mean: torch.Tensor, route: torch.Tensor | None) -> None:
        self.distribution.update(mean)

    def gate_probs(self, obs: TensorDict) -> torch.Tensor:
        z = self.get_latent(obs)
        return self.gate_probs_from_latent(z)

    # -- aux losses / metrics -------------------------------------------------------------------------------
    @property
    def aux_loss_names(self) -> list[str]:
        return [*super().aux_loss_names, "load_balance", "gate_entropy"]

    @staticmethod
    def load_balance_loss(probs: torch.Tensor) -> torch.Tensor:
        """Switch-style ``K * sum_k f_k * P_k`` for gate probabilities ``[B, K]`` (f_k non-differentiable)."""
        k = probs.shape[-1]
        probs = probs.reshape(-1, k)
        f = torch.bincount(probs.argmax(-1), minlength=k).to(probs.dtype) / probs.shape[0]
        return k * (f.detach() * probs.mean(0)).sum()

    @staticmethod
    def gate_entropy(probs: torch.Tensor) -> torch.Tensor:
        """Mean per-sample entropy of the gate distribution."""
        return -(probs * torch.log(probs.clamp_min(1e-12))).sum(-1).mean()

    def aux_losses(self, obs: TensorDict, masks: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        losses = super().aux_losses(obs, masks)
        obs = unpad_trajectories(obs, masks) if masks is not None else obs
        probs = self.gate_probs(obs)
        losses["load_balance"] = self.load_balance_loss(probs)
        losses["gate_entropy"] = self.gate_entropy(probs)
        return losses

    def routed_experts(self, obs: TensorDict) -> torch.Tensor:
        with torch.no_grad():
            return self.gate_probs(obs).argmax(-1).reshape(-1)

    @torch.no_grad()
    def aux_metric_tensors(self, obs: TensorDict) -> dict[str, torch.Tensor]:
        t = super().aux_metric_tensors(obs)
        t.pop("Aux/routing_acc", None)
        probs = self.gate_probs(obs).reshape(-1, self.num_experts)
        mean_p = probs.mean(0)
        for k in range(self.num_experts):
            t[f"MoE/gate_mean_{k}"] = mean_p[k]
        t["MoE/gate_entropy"] = self.gate_entropy(probs)
        if self.expert_group in obs.keys():
            # how often the top-1 expert agrees with the fault expert label (specialisation)
            label = obs[self.expert_group].reshape(-1).long()
            t["MoE/gate_label_agreement"] = (probs.argmax(-1) == label).float().mean()
        return t

    # -- export ---------------------------------------------------------------------------------------------
    def as_jit(self) -> nn.Module:
        return _TorchGatedMoEActor(self)

    def as_onnx(self, verbose: bool = False) -> nn.Module:
        return _OnnxGatedMoEActor(self, verbose)


class _GatedExportBase(_ExportMoEBase):
    def __init__(self, model: GatedMoEActor) -> None:
        super().__init__(model)
        self.gate = copy.deepcopy(model.gate)
        self.top_k = model.top_k if model.top_k is not None else model.num_experts

    def _mix(self, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        probs = torch.softmax(self.gate(z), dim=-1)
        w = probs
        if self.top_k < self.num_experts:
            top_val, top_idx = probs.topk(self.top_k, dim=-1)
            w = torch.zeros_like(probs).scatter(-1, top_idx, top_val)
            w = w / w.sum(-1, keepdim=True)
        out = torch.zeros(z.shape[0], self.output_dim, dtype=z.dtype, device=z.device)
        for k, head in enumerate(self.experts):
            out = out + head(z) * w[:, k : k + 1]
        return out, probs


class _OnnxGatedMoEActor(_GatedExportBase):
    is_recurrent: bool = False

    def __init__(self, model: GatedMoEActor, verbose: bool = False) -> None:
        super().__init__(model)
        self.verbose = verbose

    def forward(self, policy_obs: torch.Tensor, estimator_obs: torch.Tensor):  # noqa: ANN201
        vel, _ = self._aux(policy_obs, estimator_obs)
        actions, probs = self._mix(self._latent(policy_obs, vel))
        return actions, vel, probs, torch.argmax(probs, dim=-1)

    def get_dummy_inputs(self) -> tuple[torch.Tensor, ...]:
        return (torch.zeros(1, self.policy_dim), torch.zeros(1, self.estimator_dim))

    @property
    def input_names(self) -> list[str]:
        return ["policy_obs", "estimator_obs"]

    @property
    def output_names(self) -> list[str]:
        return ["actions", "base_lin_vel", "gate_probs", "expert"]


class _TorchGatedMoEActor(_GatedExportBase):
    def forward(self, policy_obs: torch.Tensor, estimator_obs: torch.Tensor) -> torch.Tensor:
        vel, _ = self._aux(policy_obs, estimator_obs)
        return self._mix(self._latent(policy_obs, vel))[0]

    @torch.jit.export
    def reset(self) -> None:
        pass
