"""PPO with the auxiliary supervised losses of the fault-aware MoE in one joint loss.

``FaultPPO.update()`` follows rsl-rl 5.5.1's ``PPO.update()`` step by step (mini-batch generator choice, per
mini-batch advantage normalisation, symmetry augmentation, autocast, KL-adaptive learning rate, clipped
surrogate and value loss, RND, symmetry loss, ``zero_grad``/``backward``, ``reduce_parameters``, the two
``clip_grad_norm_`` calls, normalizer update on the whole rollout at the end) and adds, inside the same
mini-batch step,

    loss += sum_name aux_loss_coefs[name] * actor.aux_losses(batch.observations)[name]

The aux losses of actors that expose ``aux_losses`` (``vel_est``, ``fault_cls``, ``load_balance``,
``gate_entropy``) are averaged over the mini-batches and returned in the loss dict next to ``value``,
``surrogate``, ``entropy``; ``actor.aux_metrics`` on the whole rollout (keys with a ``/``, e.g.
``Aux/fault_cls_acc``, ``MoE/expert_0_count``) are added too. With a plain ``MLPModel`` actor, or with all
coefficients 0, the parameter update is stock PPO's up to float rounding (~1e-8: see below).

Speed (docs/benchmarks.md): the mini-batch loop never waits for the GPU. rsl-rl syncs the host about seven
times per mini-batch (the KL test of the adaptive learning rate, one ``.item()`` per logged loss); here the
learning rate is a device tensor shared by the param groups of a *fused* Adam/AdamW (rsl-rl's optimizer is
rebuilt with the same settings) and the KL rule runs as ``torch.where``, and the losses are summed on the
device and fetched once per update. ``cuda_graph_update=True`` additionally captures one mini-batch step
(forward, losses, backward, gradient clipping, Adam) in a CUDA graph and replays it for the others.

Rollout decisions: if the actor has ``decision_record_spec()`` (classifier / scheduled routing, estimator
velocity), ``act()`` stores the decisions the actor took as extra observation keys, so the update evaluates the
same distribution that sampled the action. ``update()`` calls ``actor.step_schedule()`` once at the end.

Pinned to rsl-rl-lib 5.5.x (the normalizer update location differs on 5.4.x; rsl_rl.md §0.2).
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Callable, Iterator

import torch
import torch.nn as nn
from tensordict import TensorDict

from rsl_rl.algorithms import PPO
from rsl_rl.storage import RolloutStorage

from faultloco.modules.bias_grad import use_matmul_bias_grad

from .pcgrad import (
    OutputCapture,
    conflict_share,
    project_conflicting,
    task_gradients_of_losses,
    task_gradients_through_output,
)

__all__ = ["FaultPPO", "MATMUL_PRECISIONS"]

MATMUL_PRECISIONS = ("highest", "high", "medium")


class FaultPPO(PPO):
    """PPO + auxiliary losses of the actor (``aux_loss_coefs``) in the same gradient step."""

    def __init__(
        self,
        actor: nn.Module,
        critic: nn.Module,
        storage: RolloutStorage,
        aux_loss_coefs: dict[str, float] | None = None,
        log_aux_metrics: bool = True,
        cuda_graph_update: bool = False,
        capture_gathers: bool | None = None,
        pad_gather_rows: bool | None = None,
        matmul_precision: str | None = None,
        matmul_bias_grad: bool = False,
        aux_batch_fraction: float = 1.0,
        aux_learning_rate: float | None = None,
        use_pcgrad: bool = False,
        pcgrad_num_tasks: int | str = "auto",
        pcgrad_task_group: str = "expert",
        pcgrad_networks: tuple[str, ...] | list[str] = ("actor", "critic"),
        **ppo_kwargs,
    ) -> None:
        """Args:
        aux_loss_coefs: weight of each auxiliary loss the actor returns from ``aux_losses`` (missing: 0, the
            loss is still logged). A name the actor does not produce raises a ValueError.
        log_aux_metrics: add ``actor.aux_metrics`` on the rollout to the loss dict.
        cuda_graph_update: capture one mini-batch step (forward, losses, backward, clipping, Adam) in a CUDA
            graph and replay it for the others (CUDA only; not with recurrent models, RND, symmetry, multi-GPU).
        capture_gathers: with ``cuda_graph_update``, the mini-batch's row gathers from the rollout storage run
            inside the graph too, through a static index tensor: each replay copies the 98,304 indices (at 16,384
            envs x 24 steps, 4 mini-batches) instead of the whole gathered mini-batch, about 0.9 GB of traffic
            per mini-batch. The mini-batches are the ones rsl-rl's ``mini_batch_generator`` draws (the same
            permutation and slices). ``None`` (default): on exactly when ``cuda_graph_update`` is; measured
            7 ms off the captured MoE Large's and MLP Large's updates on an H100 (docs/benchmarks.md).
        pad_gather_rows: with ``capture_gathers``, pad the rollout's observation rows to a multiple of 16 bytes
            (the policy's 385 floats to 388, the critic's 455 to 456), so that torch's CUDA gather takes its
            vectorized row kernel instead of its generic one (:func:`pad_observation_rows`). The same values
            and shapes. ``None`` (default): on exactly when the captured gathers are; measured 3 ms off the
            captured ``moe_large_fast`` update and 2 ms off ``mlp_large``'s on an H100 (docs/benchmarks.md).
        matmul_precision: torch's float32 matmul precision, set for the whole process
            (``torch.set_float32_matmul_precision``): ``highest`` is full float32; ``high`` lets CUDA use TF32
            tensor cores, about 8x the float32 matmul rate on an H100, with a 10-bit mantissa. None leaves the
            process's setting as it is (an embedding project's own choice).
        matmul_bias_grad: take every ``nn.Linear`` bias gradient of actor and critic as one matrix product
            instead of autograd's column sum (:mod:`faultloco.modules.bias_grad`): the same gradient, to the
            matmul precision; on an H100 the MoE Large's captured update fell from 172 to 153 ms
            (docs/benchmarks.md). Parameters and checkpoints are unchanged.
        aux_batch_fraction: share of each mini-batch the aux losses see, in (0, 1]. The mini-batches are
            random permutations of the rollout, so their leading samples are a uniform subsample: a view, no
            gather. The MoE's estimator and classifier get no gradient from PPO (the actor sees their outputs
            detached), so for them this only trades gradient noise for update time; the authors trained theirs
            on batches of 512 (reference.md §7.3). The gated MoE's gate losses also see only that share.
            1.0: every sample, as before. Recurrent actors (padded batches) always use the whole batch.
        aux_learning_rate: a fixed learning rate for the actor's estimator and classifier, in an Adam group of
            their own (the authors trained them with their own Adam at 1e-3, reference.md §7.3). None: they share
            the policy's group, whose KL-adaptive rate (1e-5 to 1e-2) follows the policy's KL, not theirs.
        use_pcgrad: PCGrad on the PPO loss, one task per fault condition (:mod:`faultloco.runners.pcgrad`; the
            released MoE's ``use_pcgrad: true``). Costs a batched backward pass per network and mini-batch: through
            the MoE's encoder alone, or the whole network for models without a ``pcgrad_shared_module()``.
        pcgrad_num_tasks: the number of tasks (the env's experts); ``"auto"``: the actor's ``num_experts``
            (FaultLocoRunner fills it from the env).
        pcgrad_task_group: the observation key holding each sample's task index (the env's ``expert``).
        pcgrad_networks: which networks PCGrad projects, a subset of ``actor`` and ``critic`` (both in the
            released setting, as far as is known); the others keep their plain PPO gradient.
        ppo_kwargs: the rsl_rl PPO constructor arguments (unknown keys raise a TypeError there).
        """
        if not 0.0 < float(aux_batch_fraction) <= 1.0:
            raise ValueError(f"algorithm.aux_batch_fraction must be in (0, 1], got {aux_batch_fraction!r}")
        if matmul_precision is not None:
            if matmul_precision not in MATMUL_PRECISIONS:
                raise ValueError(
                    f"algorithm.matmul_precision must be one of {MATMUL_PRECISIONS}, got {matmul_precision!r}")
            torch.set_float32_matmul_precision(matmul_precision)
        if aux_learning_rate is not None and not float(aux_learning_rate) > 0:
            raise ValueError(f"algorithm.aux_learning_rate must be positive or null, got {aux_learning_rate!r}")
        self.aux_learning_rate = None if aux_learning_rate is None else float(aux_learning_rate)
        super().__init__(actor, critic, storage, **ppo_kwargs)
        self.matmul_bias_grad = bool(matmul_bias_grad)
        if self.matmul_bias_grad:
            use_matmul_bias_grad(self.actor)
            use_matmul_bias_grad(self.critic)
        self.cuda_graph_update = bool(cuda_graph_update)
        if self.cuda_graph_update:
            self._check_capturable()
        self.capture_gathers = self.cuda_graph_update if capture_gathers is None else bool(capture_gathers)
        if self.capture_gathers and not self.cuda_graph_update:
            raise ValueError("algorithm.capture_gathers needs algorithm.cuda_graph_update=true (it captures the "
                             "mini-batch gathers into the update's CUDA graph)")
        self.pad_gather_rows = self.capture_gathers if pad_gather_rows is None else bool(pad_gather_rows)
        if self.pad_gather_rows and not self.capture_gathers:
            raise ValueError("algorithm.pad_gather_rows needs the captured gathers (algorithm.capture_gathers, on "
                             "with algorithm.cuda_graph_update=true): only they read the padded rows whole")
        self._rebuild_optimizer(capturable=self.cuda_graph_update)
        self._graph, self._graph_warmup = None, 3
        self._captured_addresses: dict[str, int] = {}  # where the captured step's tensors lived at capture
        self._capture_stream = None  # one side stream for the warm-up and the capture (see _captured_step)
        self._static_idx, self._static_sources = None, None  # capture_gathers: the graph's index and sources
        self.aux_loss_coefs = {k: float(v) for k, v in (aux_loss_coefs or {}).items()}
        self.log_aux_metrics = log_aux_metrics
        self.aux_batch_fraction = float(aux_batch_fraction)
        self.has_aux = callable(getattr(actor, "aux_losses", None))
        self._clip_groups = self._gradient_clip_groups(actor)
        self.use_pcgrad = bool(use_pcgrad)
        if self.use_pcgrad:
            self._setup_pcgrad(pcgrad_num_tasks, pcgrad_task_group, pcgrad_networks)
        names = list(getattr(actor, "aux_loss_names", []))
        unknown = [k for k, v in self.aux_loss_coefs.items() if k not in names and v != 0.0]
        if unknown:
            raise ValueError(
                f"aux_loss_coefs {unknown} have no matching auxiliary loss in {type(actor).__name__} "
                f"(it provides {names})"
            )
        # Extra observation keys for the actor's rollout decisions
        spec_fn = getattr(actor, "decision_record_spec", None)
        self.record_spec: dict = spec_fn() if callable(spec_fn) else {}
        obs_buf = self.storage.observations
        t, n = obs_buf.batch_size[:2]
        for key, (shape, dtype) in self.record_spec.items():
            obs_buf[key] = torch.zeros(t, n, *shape, dtype=dtype, device=obs_buf.device)
        if self.pad_gather_rows:  # the captured gathers then read whole aligned rows: torch's vectorized row gather
            pad_observation_rows(obs_buf)

    @staticmethod
    def _gradient_clip_groups(actor: nn.Module) -> list[list[nn.Parameter]]:
        """The policy's parameters, and each auxiliary network's (velocity estimator, fault classifier) on its
        own: they share one loss but no gradient, and one norm over all would let the aux losses shrink the
        policy's step."""
        aux = [list(m.parameters()) for name in ("estimator", "classifier")
               if isinstance(m := getattr(actor, name, None), nn.Module)]
        aux = [group for group in aux if group]
        taken = {id(p) for group in aux for p in group}
        return [[p for p in actor.parameters() if id(p) not in taken], *aux]

    def _setup_pcgrad(self, num_tasks: int | str, task_group: str, networks: tuple[str, ...] | list[str]) -> None:
        """Tasks and the shared parameters PCGrad projects, one group per network (actor, critic)."""
        reasons = [name for name, on in (("symmetry augmentation", self.symmetry), ("RND", self.rnd),
                                         ("recurrent models", self.actor.is_recurrent or self.critic.is_recurrent))
                   if on]  # fmt: skip
        if reasons:
            raise ValueError(f"algorithm.use_pcgrad is not supported with: {', '.join(reasons)}")
        if num_tasks in ("auto", None):
            num_tasks = getattr(self.actor, "num_experts", None)
            if num_tasks is None:
                raise ValueError(
                    "algorithm.pcgrad_num_tasks is 'auto' but the actor has no num_experts; set it to the env's "
                    "number of experts or build through FaultLocoRunner, which fills it")
        if int(num_tasks) < 2:
            raise ValueError(f"algorithm.use_pcgrad needs at least 2 tasks, got pcgrad_num_tasks={num_tasks!r}")
        networks = [networks] if isinstance(networks, str) else list(networks)
        unknown = [n for n in networks if n not in ("actor", "critic")]
        if unknown or not networks:
            raise ValueError(f"algorithm.pcgrad_networks must be a non-empty subset of ['actor', 'critic'], got "
                             f"{networks!r}")
        self.pcgrad_num_tasks, self.pcgrad_task_group = int(num_tasks), task_group
        policy = self._clip_groups[0]
        self._pcgrad_groups: list[tuple[str, list[nn.Parameter]]] = []
        self._pcgrad_captures: dict[str, OutputCapture] = {}  # groups whose task gradients start at a module output
        for name, model, fallback in (("actor", self.actor, policy), ("critic", self.critic, None)):
            if name not in networks:
                continue
            module_fn = getattr(model, "pcgrad_shared_module", None)
            module = module_fn() if callable(module_fn) else None
            if module is not None:
                params = list(module.parameters())
            else:
                shared_fn = getattr(model, "pcgrad_shared_parameters", None)
                params = list(shared_fn()) if callable(shared_fn) else list(fallback or model.parameters())
            params = [p for p in params if p.requires_grad]
            if params:
                self._pcgrad_groups.append((name, params))
                if module is not None:
                    self._pcgrad_captures[name] = OutputCapture(module)

    def _pcgrad_sample_tasks(self, batch: RolloutStorage.Batch, num_samples: int) -> tuple[torch.Tensor, int]:
        """Each sample's task index ``[B]`` (the fault condition) and the number of tasks."""
        tasks = batch.observations[self.pcgrad_task_group].reshape(-1).long()
        if tasks.shape[0] != num_samples:
            raise ValueError(f"observation '{self.pcgrad_task_group}' has {tasks.shape[0]} entries for "
                             f"{num_samples} samples: it must hold one task index per sample")
        return tasks, self.pcgrad_num_tasks

    def pcgrad_task_gradients(self, loss: torch.Tensor, per_sample: torch.Tensor, tasks: torch.Tensor,
                              num_tasks: int) -> dict[str, torch.Tensor]:
        """Runs ``loss.backward()`` and returns each PCGrad group's per-task gradients ``[tasks, params]`` of the
        PPO loss (``per_sample``'s mini-batch mean, split by ``tasks``), flat float32
        (:mod:`faultloco.runners.pcgrad`)."""
        mask = tasks.unsqueeze(0) == torch.arange(num_tasks, device=tasks.device).unsqueeze(1)  # [K, B]
        out: dict[str, torch.Tensor] = {}
        whole = [(name, params) for name, params in self._pcgrad_groups if name not in self._pcgrad_captures]
        if whole:  # before the backward below frees the graph
            task_losses = torch.where(mask, per_sample.unsqueeze(0), torch.zeros_like(per_sample)).sum(dim=1)
            task_losses = task_losses / per_sample.shape[0]
            for name, params in whole:
                out[name] = task_gradients_of_losses(task_losses, params)
        outputs = {name: capture.take() for name, capture in self._pcgrad_captures.items()}
        output_grads: dict[str, torch.Tensor] = {}
        hooks = [z.register_hook(lambda g, name=name: output_grads.__setitem__(name, g)) for name, z in outputs.items()]
        loss.backward(retain_graph=bool(outputs))
        for hook in hooks:
            hook.remove()
        for name, params in self._pcgrad_groups:
            if name in outputs:
                out[name] = task_gradients_through_output(outputs[name], output_grads[name], mask, params)
        return out

    def _pcgrad_backward(self, loss: torch.Tensor, per_sample: torch.Tensor,
                         batch: RolloutStorage.Batch) -> dict[str, torch.Tensor]:
        """``loss.backward()``, then each group's PPO gradient replaced by the sum of its projected per-task
        gradients (the aux losses' share of the gradient stays). Returns each group's conflict share and
        ``step_change``, the norm of what the projection changed relative to the plain PPO gradient's."""
        tasks, num_tasks = self._pcgrad_sample_tasks(batch, per_sample.shape[0])
        per_task = self.pcgrad_task_gradients(loss, per_sample, tasks, num_tasks)
        metrics = {}
        for name, params in self._pcgrad_groups:
            g = per_task[name]
            plain = g.sum(dim=0)
            change = project_conflicting(g).sum(dim=0) - plain
            for p, step in zip(params, change.split([p.numel() for p in params])):
                step = step.view_as(p).to(p.dtype)
                if p.grad is None:
                    p.grad = step.clone()
                else:
                    p.grad.add_(step)
            metrics[f"PCGrad/{name}_conflict_share"] = conflict_share(g)
            metrics[f"PCGrad/{name}_step_change"] = change.norm() / plain.norm().clamp_min(1e-30)
        return metrics

    # ------------------------------------------------------------------------------------------------------
    def act(self, obs: TensorDict) -> torch.Tensor:
        if self.record_spec:
            # the env may hand back the same TensorDict every step: never reuse a stale decision
            for key in self.record_spec:
                if key in obs.keys():
                    del obs[key]
        actions = super().act(obs)
        if self.record_spec:
            record = self.actor.last_decision_record()
            for key in self.record_spec:
                obs[key] = record[key]  # type: ignore[index]
        return actions

    def _aux_coef(self, name: str) -> float:
        return self.aux_loss_coefs.get(name, 0.0)

    def _mini_batch_step(self, batch: RolloutStorage.Batch) -> dict[str, torch.Tensor]:
        """One gradient step of PPO.update() (rsl-rl 5.5.1) + the aux losses; returns detached loss tensors.

        No host sync: the KL-adaptive learning rate is updated on the device (see :meth:`_adapt_learning_rate`).
        """
        original_batch_size = batch.observations.batch_size[0]
        if self.normalize_advantage_per_mini_batch:
            with torch.no_grad():
                batch.advantages = (batch.advantages - batch.advantages.mean()) / (batch.advantages.std() + 1e-8)
        if self.symmetry:
            self.symmetry.augment_batch(batch, original_batch_size)
        if self.use_pcgrad:
            for capture in self._pcgrad_captures.values():
                capture.arm()

        with torch.amp.autocast(  # type: ignore[attr-defined]
            device_type=torch.device(self.device).type, enabled=self.use_mixed_precision, dtype=torch.bfloat16
        ):
            self.actor(batch.observations, masks=batch.masks, hidden_state=batch.hidden_states[0],
                       stochastic_output=True)
            actions_log_prob = self.actor.get_output_log_prob(batch.actions)  # type: ignore[operator]
            values = self.critic(batch.observations, masks=batch.masks, hidden_state=batch.hidden_states[1])
            # only the original samples count for KL and entropy under symmetry augmentation
            distribution_params = tuple(p[:original_batch_size] for p in self.actor.output_distribution_params)
            entropy = self.actor.output_entropy[:original_batch_size]

            if self.desired_kl is not None and self.schedule == "adaptive":
                with torch.inference_mode():
                    kl = self.actor.get_kl_divergence(batch.old_distribution_params, distribution_params)
                    self._adapt_learning_rate(torch.mean(kl))

            ratio = torch.exp(actions_log_prob - torch.squeeze(batch.old_actions_log_prob))
            advantages = torch.squeeze(batch.advantages)
            surrogate = -advantages * ratio
            surrogate_clipped = -advantages * torch.clamp(ratio, 1.0 - self.clip_param, 1.0 + self.clip_param)
            surrogate_per_sample = torch.max(surrogate, surrogate_clipped)
            surrogate_loss = surrogate_per_sample.mean()

            if self.use_clipped_value_loss:
                value_clipped = batch.values + (values - batch.values).clamp(-self.clip_param, self.clip_param)
                value_losses = (values - batch.returns).pow(2)
                value_losses_clipped = (value_clipped - batch.returns).pow(2)
                value_per_sample = torch.max(value_losses, value_losses_clipped)
            else:
                value_per_sample = (batch.returns - values).pow(2)
            value_loss = value_per_sample.mean()

            entropy_mean = entropy.mean()
            loss = surrogate_loss + self.value_loss_coef * value_loss - self.entropy_coef * entropy_mean
            per_sample = None
            if self.use_pcgrad:  # the PPO loss per sample: its mini-batch mean is the PPO part of ``loss``
                per_sample = (surrogate_per_sample.reshape(-1) + self.value_loss_coef * value_per_sample.reshape(-1)
                              - self.entropy_coef * entropy.reshape(-1))

            # auxiliary losses of the actor (velocity estimator, fault classifier, gate losses)
            aux_losses: dict[str, torch.Tensor] = {}
            if self.has_aux:
                aux_obs = batch.observations  # recurrent (padded) batches: whole
                if batch.masks is None:  # without the symmetry copies, thinned per aux_batch_fraction
                    aux_obs = aux_obs[: max(1, round(self.aux_batch_fraction * original_batch_size))]
                aux_losses = self.actor.aux_losses(aux_obs, masks=batch.masks)  # type: ignore[operator]
                for name, aux_loss in aux_losses.items():
                    coef = self._aux_coef(name)
                    if coef != 0.0:
                        loss = loss + coef * aux_loss

            rnd_loss = self.rnd.compute_loss(batch.observations[:original_batch_size]) if self.rnd else None
            symmetry_loss = None
            if self.symmetry:
                symmetry_loss = self.symmetry.compute_loss(self.actor, batch, original_batch_size)
                if self.symmetry.use_mirror_loss:
                    loss = loss + self.symmetry.mirror_loss_coeff * symmetry_loss

        self.optimizer.zero_grad()
        pcgrad_metrics: dict[str, torch.Tensor] = {}
        if per_sample is not None:
            pcgrad_metrics = self._pcgrad_backward(loss, per_sample, batch)
        else:
            loss.backward()
        if self.rnd:
            self.rnd.optimizer.zero_grad()
            rnd_loss.backward()
        if self.is_multi_gpu:
            self.reduce_parameters()
        for group in self._clip_groups:
            nn.utils.clip_grad_norm_(group, self.max_grad_norm)
        nn.utils.clip_grad_norm_(self.critic.parameters(), self.max_grad_norm)
        self.optimizer.step()
        if self.rnd:
            self.rnd.optimizer.step()

        out = {"value": value_loss, "surrogate": surrogate_loss, "entropy": entropy_mean}
        if rnd_loss is not None:
            out["rnd"] = rnd_loss
        if symmetry_loss is not None:
            out["symmetry"] = symmetry_loss
        out.update(aux_losses)
        out.update(pcgrad_metrics)
        return {k: v.detach() for k, v in out.items()}

    # ------------------------------------------------------------------------------------------------------
    # learning rate on the device
    @property
    def learning_rate(self) -> float:
        lr = self.__dict__.get("_lr")
        return float(lr) if lr is not None else self.__dict__["_lr_init"]

    @learning_rate.setter
    def learning_rate(self, value) -> None:
        lr = self.__dict__.get("_lr")
        if lr is None:  # rsl-rl's constructor (before the rebuild), or an optimizer other than Adam/AdamW
            self.__dict__["_lr_init"] = float(value)
        else:
            with torch.no_grad():
                lr.copy_(torch.as_tensor(value, dtype=lr.dtype))

    def _adapt_learning_rate(self, kl_mean: torch.Tensor) -> None:
        """rsl-rl's KL-adaptive rule (÷1.5 above 2·desired_kl, ×1.5 below desired_kl/2) as device ops."""
        if self.is_multi_gpu:
            torch.distributed.all_reduce(kl_mean, op=torch.distributed.ReduceOp.SUM)
            kl_mean = kl_mean / self.gpu_world_size
        lr = self.__dict__.get("_lr")
        if lr is None:  # an optimizer kept from rsl-rl: host-side float lr, as upstream (one sync)
            value = self.learning_rate
            if kl_mean > self.desired_kl * 2.0:
                value = max(1e-5, value / 1.5)
            elif self.desired_kl / 2.0 > kl_mean > 0.0:
                value = min(1e-2, value * 1.5)
            self.learning_rate = value
            for group in self.optimizer.param_groups:
                group["lr"] = value
            return
        lower = torch.clamp(lr / 1.5, min=1e-5)
        higher = torch.clamp(lr * 1.5, max=1e-2)
        kl = kl_mean.to(lr.dtype)
        new = torch.where(kl > self.desired_kl * 2.0, lower,
                          torch.where((kl < self.desired_kl / 2.0) & (kl > 0.0), higher, lr))
        if self.is_multi_gpu:
            torch.distributed.broadcast(new, src=0)
        lr.copy_(new)

    def _rebuild_optimizer(self, capturable: bool) -> None:
        """Adam/AdamW again, fused, with the learning rate as a device tensor shared by every group.

        rsl-rl builds ``resolve_optimizer(name)(params, lr=float)``; a float lr would need a host sync per
        mini-batch to adapt. Other optimizers keep rsl-rl's instance and a host-side float lr.
        """
        old = self.optimizer
        kind = type(old)
        if kind not in (torch.optim.Adam, torch.optim.AdamW):
            if capturable:
                raise ValueError("cuda_graph_update needs optimizer 'adam' or 'adamw'")
            if self.aux_learning_rate is not None:
                raise ValueError("algorithm.aux_learning_rate needs optimizer 'adam' or 'adamw'")
            return
        params = [p for g in old.param_groups for p in g["params"]]
        lr = torch.tensor(self.__dict__["_lr_init"], dtype=torch.float32, device=self.device)
        groups = [{"params": params, "lr": lr}]
        aux = [p for group in self._gradient_clip_groups(self.actor)[1:] for p in group]
        if self.aux_learning_rate is not None and aux:
            taken = {id(p) for p in aux}
            aux_lr = torch.tensor(self.aux_learning_rate, dtype=torch.float32, device=self.device)
            groups = [{"params": [p for p in params if id(p) not in taken], "lr": lr}, {"params": aux, "lr": aux_lr}]
            self.__dict__["_aux_lr"] = aux_lr
        kwargs = {k: old.defaults[k] for k in ("betas", "eps", "weight_decay", "amsgrad") if k in old.defaults}
        self.optimizer = kind(groups, lr=lr, fused=True, capturable=capturable, **kwargs)
        self.__dict__["_lr"] = lr

    def _bind_learning_rate(self) -> None:
        """After ``optimizer.load_state_dict`` (which installs the saved lr), share one lr tensor again."""
        lr = self.__dict__.get("_lr")
        if lr is None:
            return
        loaded = self.optimizer.param_groups[0]["lr"]
        with torch.no_grad():
            lr.copy_(torch.as_tensor(loaded, dtype=lr.dtype))
        for group in self.optimizer.param_groups:
            group["lr"] = lr
        aux_lr = self.__dict__.get("_aux_lr")
        if aux_lr is not None:  # the aux group's rate is this config's, fixed
            self.optimizer.param_groups[1]["lr"] = aux_lr

    def load(self, loaded_dict: dict, load_cfg: dict | None, strict: bool) -> bool:
        # the saved param groups carry the saving run's fused/capturable flags; keep this instance's
        flags = {k: v for k, v in self.optimizer.param_groups[0].items() if k in ("fused", "capturable", "foreach")}
        saved = (loaded_dict.get("optimizer_state_dict") or {}).get("param_groups")
        wants_optimizer = load_cfg is None or load_cfg.get("optimizer")
        if wants_optimizer and saved is not None and len(saved) != len(self.optimizer.param_groups):
            raise ValueError(
                f"the checkpoint's optimizer has {len(saved)} parameter group(s), this algorithm "
                f"{len(self.optimizer.param_groups)}: algorithm.aux_learning_rate gives the estimator and "
                f"classifier a group of their own, so resume with the run's own setting "
                f"(now {self.aux_learning_rate!r})")
        out = super().load(loaded_dict, load_cfg, strict)
        for group in self.optimizer.param_groups:
            group.update(flags)
        self._bind_learning_rate()
        return out

    # ------------------------------------------------------------------------------------------------------
    # CUDA-graph capture of the mini-batch step
    def _check_capturable(self) -> None:
        reasons = []
        if torch.device(self.device).type != "cuda":
            reasons.append(f"device {self.device} is not CUDA")
        if self.actor.is_recurrent or self.critic.is_recurrent:
            reasons.append("recurrent models")
        if self.rnd:
            reasons.append("RND")
        if self.symmetry:
            reasons.append("symmetry augmentation")
        if self.is_multi_gpu:
            reasons.append("multi-GPU")
        for name, model in (("actor", self.actor), ("critic", self.critic)):
            if getattr(model, "train_dispatch", None) == "sparse":
                # sparse dispatch sizes each expert's batch with nonzero(): a host sync, data-dependent shapes
                reasons.append(f"{name}.train_dispatch=sparse (use dense or grouped_mm)")
        if reasons:
            raise ValueError(f"cuda_graph_update is not supported with: {', '.join(reasons)}")

    def _run_captured(self, eager: Callable[[], dict[str, torch.Tensor]],
                      prepare: Callable[[], Callable[[], dict[str, torch.Tensor]]],
                      refill: Callable[[], None]) -> dict[str, torch.Tensor]:
        """Warm up, capture once, then replay the mini-batch step.

        The first mini-batches run ``eager`` on a side stream (warm-up, as torch.cuda.graphs requires); the next
        one runs ``prepare`` (which sets up the graph's static inputs and returns the step to capture) and is
        captured; every later one runs ``refill`` (which loads its inputs into the static ones) and replays. The
        warm-up and the capture share one stream: autograd's gradient accumulators remember the stream they were
        made on, and a fresh stream per warm-up made torch warn that they mismatch the capture's. A failed capture
        raises (it leaves the CUDA RNG mid-capture, so falling back to eager in the same process does not work:
        seen on an H200).
        """
        if self._graph is None:
            if self._capture_stream is None:
                self._capture_stream = torch.cuda.Stream(self.device)
            side = self._capture_stream
            if self._graph_warmup > 0:
                self._graph_warmup -= 1
                side.wait_stream(torch.cuda.current_stream(self.device))
                with torch.cuda.stream(side):
                    out = eager()
                torch.cuda.current_stream(self.device).wait_stream(side)
                return out
            step = prepare()
            self.optimizer.zero_grad(set_to_none=True)
            graph = torch.cuda.CUDAGraph()
            try:
                with torch.cuda.graph(graph, stream=side):
                    self._static_out = step()
            except RuntimeError as e:
                raise RuntimeError(
                    f"algorithm.cuda_graph_update: the PPO mini-batch step could not be captured ({e}); "
                    "the actor or critic syncs with the host. Set algorithm.cuda_graph_update=false."
                ) from e
            self._graph = graph
            self._captured_addresses = self.tensor_addresses()
        else:
            refill()
        self._graph.replay()
        return {k: v.clone() for k, v in self._static_out.items()}

    def tensor_addresses(self) -> dict[str, int]:
        """Where every tensor that a captured mini-batch step reads lives: the actor's and critic's parameters and
        buffers and the optimizer's learning rates and state. A CUDA graph reads fixed addresses, so none may move
        after the capture."""
        out, names = {}, {}
        for net in ("actor", "critic"):
            module = getattr(self, net)
            for n, p in module.named_parameters(prefix=net):
                out[n], names[id(p)] = p.data_ptr(), n
            out.update({f"{n} (buffer)": t.data_ptr() for n, t in module.named_buffers(prefix=net)})
        for i, group in enumerate(self.optimizer.param_groups):
            if torch.is_tensor(group["lr"]):
                out[f"optimizer group {i} lr"] = group["lr"].data_ptr()
            for p in group["params"]:
                for key, t in self.optimizer.state.get(p, {}).items():
                    if torch.is_tensor(t):
                        out[f"optimizer {key} of {names.get(id(p), '?')}"] = t.data_ptr()
        return out

    def _check_captured_addresses(self) -> None:
        """Refuse to replay a graph whose tensors moved (the replay would read stale memory, silently)."""
        now = self.tensor_addresses()
        moved = [k for k, ptr in self._captured_addresses.items() if now.get(k) != ptr]
        if moved:
            raise RuntimeError(
                f"algorithm.cuda_graph_update: {len(moved)} tensor(s) the captured PPO step reads were replaced since "
                f"the capture, so a replay would read stale memory: {', '.join(moved[:8])}. Update them in place "
                "(tensor.copy_), or set algorithm.cuda_graph_update=false.")

    def _captured_step(self, batch: RolloutStorage.Batch) -> dict[str, torch.Tensor]:
        """The captured mini-batch step on static copies of the batch rsl-rl's generator gathered."""

        def prepare() -> Callable[[], dict[str, torch.Tensor]]:
            self._static_batch = _clone_batch(batch)
            return lambda: self._mini_batch_step(self._static_batch)

        return self._run_captured(lambda: self._mini_batch_step(batch), prepare,
                                  lambda: _copy_batch(self._static_batch, batch))

    def mini_batch_indices(self) -> Iterator[torch.Tensor]:
        """The rollout rows of each mini-batch, as rsl-rl's ``mini_batch_generator`` draws them: one permutation
        of the flattened rollout for all epochs, cut into ``num_mini_batches`` equal slices."""
        batch_size = self.storage.num_envs * self.storage.num_transitions_per_env
        if not 1 <= self.num_mini_batches <= batch_size:
            raise ValueError("num_mini_batches must be between 1 and the rollout batch size.")
        indices = torch.randperm(batch_size, requires_grad=False, device=self.device)
        for _ in range(self.num_learning_epochs):
            for i in range(self.num_mini_batches):
                yield indices[i * batch_size // self.num_mini_batches:(i + 1) * batch_size // self.num_mini_batches]

    def rollout_sources(self) -> RolloutStorage.Batch:
        """The whole rollout, flattened to one row per transition: views of the storage's buffers."""
        st = self.storage
        return RolloutStorage.Batch(
            observations=st.observations.flatten(0, 1),
            actions=st.actions.flatten(0, 1),
            values=st.values.flatten(0, 1),
            advantages=st.advantages.flatten(0, 1),
            returns=st.returns.flatten(0, 1),
            old_actions_log_prob=st.actions_log_prob.flatten(0, 1),
            old_distribution_params=tuple(p.flatten(0, 1) for p in st.distribution_params),
        )

    def _captured_indexed_step(self, idx: torch.Tensor) -> dict[str, torch.Tensor]:
        """``capture_gathers``: the captured mini-batch step with its row gathers in the graph, reading the rollout
        through a static index tensor. The graph reads the buffers that were the storage's at capture;
        :meth:`update` refreshes them first."""

        def prepare() -> Callable[[], dict[str, torch.Tensor]]:
            self._static_idx, self._static_sources = idx.clone(), self.rollout_sources()
            return lambda: self._mini_batch_step(_gather_batch(self._static_sources, self._static_idx))

        return self._run_captured(lambda: self._mini_batch_step(_gather_batch(self.rollout_sources(), idx)),
                                  prepare, lambda: self._static_idx.copy_(idx))

    def update(self) -> dict[str, float]:
        """Run optimization epochs over stored batches and return mean losses (+ aux losses and metrics).

        The mini-batch steps queue on the device without a host sync (losses and the adaptive learning rate stay
        tensors); the loss means come to the host once, at the end.
        """
        if self._graph is not None:
            self._check_captured_addresses()
        if self.actor.is_recurrent or self.critic.is_recurrent:
            generator = self.storage.recurrent_mini_batch_generator(self.num_mini_batches, self.num_learning_epochs)
            steps = map(self._mini_batch_step, generator)
        elif self.capture_gathers:
            if self._graph is not None:  # rsl-rl replaces some buffers every update (compute_returns: advantages)
                _refresh_moved(self._static_sources, self.rollout_sources())
            steps = map(self._captured_indexed_step, self.mini_batch_indices())
        else:
            generator = self.storage.mini_batch_generator(self.num_mini_batches, self.num_learning_epochs)
            steps = map(self._captured_step if self.cuda_graph_update else self._mini_batch_step, generator)
        sums: dict[str, torch.Tensor] = {}
        for step in steps:
            for name, value in step.items():
                sums[name] = sums[name] + value if name in sums else value.clone()
        num_updates = self.num_learning_epochs * self.num_mini_batches
        names = list(sums)
        means = (torch.stack([sums[n].float() for n in names]) / num_updates).tolist() if names else []
        loss_dict = dict(zip(names, means))

        # Update the normalizers (in place: a captured mini-batch step reads the buffers it was captured with)
        obs = self.storage.observations.flatten(0, 1)
        with buffers_kept_in_place(self.actor, self.critic):
            self.actor.update_normalization(obs)  # type: ignore
            self.critic.update_normalization(obs)  # type: ignore
        if self.rnd:
            self.rnd.update_normalization(obs)  # type: ignore

        # Metrics of the auxiliary networks and the experts on the whole rollout
        metrics_fn = getattr(self._raw_actor, "aux_metrics", None)
        if self.log_aux_metrics and callable(metrics_fn):
            loss_dict.update(metrics_fn(obs))

        # Advance the routing / velocity schedules
        step_fn = getattr(self._raw_actor, "step_schedule", None)
        if callable(step_fn):
            step_fn()

        # Clear the storage
        self.storage.clear()

        return loss_dict


@contextlib.contextmanager
def buffers_kept_in_place(*modules: nn.Module) -> Iterator[None]:
    """Write every buffer that the block assigns anew back into the buffer's old storage.

    rsl-rl's ``EmpiricalNormalization.update`` assigns a new ``_std`` tensor (``self._std = torch.sqrt(...)``).
    A captured mini-batch step (``cuda_graph_update``) goes on reading the tensor it was captured with, so without
    this the normalizer's std stayed at its value at capture (ones) for the whole run, in the update only.
    """
    before = [(m, name, buf) for module in modules for m in module.modules()
              for name, buf in m._buffers.items() if buf is not None]
    yield
    for m, name, old in before:
        new = m._buffers.get(name)
        if new is None or new is old:
            continue
        if new.shape != old.shape or new.dtype != old.dtype or new.device != old.device:
            raise RuntimeError(f"buffer {name!r} of {type(m).__name__} changed shape, dtype or device in the "
                               f"normalizer update: {tuple(old.shape)} {old.dtype} -> {tuple(new.shape)} {new.dtype}")
        with torch.no_grad():
            old.copy_(new)
        m._buffers[name] = old


_BATCH_TENSORS = ("actions", "values", "advantages", "returns", "old_actions_log_prob")


def _clone_batch(batch: RolloutStorage.Batch) -> RolloutStorage.Batch:
    return RolloutStorage.Batch(
        observations=batch.observations.clone(),
        **{k: getattr(batch, k).clone() for k in _BATCH_TENSORS},
        old_distribution_params=tuple(p.clone() for p in batch.old_distribution_params),
    )


def _copy_batch(dst: RolloutStorage.Batch, src: RolloutStorage.Batch) -> None:
    dst.observations.update_(src.observations)
    for k in _BATCH_TENSORS:
        getattr(dst, k).copy_(getattr(src, k))
    for d, s in zip(dst.old_distribution_params, src.old_distribution_params):
        d.copy_(s)


ROW_ALIGN_BYTES = 16  # ATen's vectorized row gather (vectorized_gather_kernel<16>) needs rows of a multiple of this


def pad_observation_rows(obs_buf: TensorDict, min_row_bytes: int = 256) -> list[str]:
    """Give each rollout observation buffer ``[T, N, D]`` whose rows are not a multiple of 16 bytes a padded row
    stride, as a view of its own width: the same shapes and values, so rsl-rl's storage writes into it as before.

    torch's CUDA ``index`` takes its vectorized row gather only for rows of a multiple of 16 bytes; the policy's
    385 and the critic's 455 floats (1,540 and 1,820 bytes) took its generic index kernel instead (140 calls,
    9.4 ms of a ``moe_large_fast`` update on an H100, twenty-second session). :func:`_gather_rows` reads the
    padded rows whole. Rows under ``min_row_bytes`` are left alone (their gathers are tiny). Returns the keys
    padded."""
    padded = []
    for key in list(obs_buf.keys(include_nested=True, leaves_only=True)):
        buf = obs_buf[key]
        row_bytes = buf.shape[-1] * buf.element_size() if buf.dim() == 3 else 0
        if row_bytes < min_row_bytes or row_bytes % ROW_ALIGN_BYTES == 0:
            continue
        quantum = ROW_ALIGN_BYTES // math.gcd(ROW_ALIGN_BYTES, buf.element_size())  # elements per 16 bytes
        width = -(-buf.shape[-1] // quantum) * quantum
        wide = buf.new_zeros(*buf.shape[:-1], width)
        wide[..., : buf.shape[-1]] = buf
        obs_buf[key] = wide[..., : buf.shape[-1]]
        padded.append(key if isinstance(key, str) else ".".join(key))
    return padded


def _gather_rows(src: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """``src[idx]`` for a ``[rows, D]`` tensor; where ``src`` is a view of wider rows (:func:`pad_observation_rows`),
    it gathers the whole rows and returns the view of their first ``D`` columns."""
    if src.dim() == 2 and src.stride(1) == 1 and src.stride(0) > src.shape[1]:
        rows, stride = src.shape[0], src.stride(0)
        if src.storage_offset() + rows * stride <= src.untyped_storage().nbytes() // src.element_size():
            return src.as_strided((rows, stride), (stride, 1))[idx][:, : src.shape[1]]
    return src[idx]


def _gather_batch(sources: RolloutStorage.Batch, idx: torch.Tensor) -> RolloutStorage.Batch:
    """The rows ``idx`` of every tensor of ``sources``, as rsl-rl's ``mini_batch_generator`` yields them."""
    return RolloutStorage.Batch(
        observations=sources.observations.apply(lambda x: _gather_rows(x, idx), batch_size=[idx.shape[0]]),
        **{k: getattr(sources, k)[idx] for k in _BATCH_TENSORS},
        old_distribution_params=tuple(p[idx] for p in sources.old_distribution_params),
    )


def _refresh_moved(captured: RolloutStorage.Batch, current: RolloutStorage.Batch) -> None:
    """Copy each tensor of ``current`` whose buffer is not the captured one into the captured one.

    The storage's buffers are inference tensors (the rollout and ``compute_returns`` run under
    ``torch.inference_mode``), which only take in-place writes inside it."""
    pairs = [(captured.observations[k], current.observations[k])
             for k in captured.observations.keys(include_nested=True, leaves_only=True)]
    pairs += [(getattr(captured, k), getattr(current, k)) for k in _BATCH_TENSORS]
    pairs += list(zip(captured.old_distribution_params, current.old_distribution_params))
    with torch.inference_mode():
        for dst, src in pairs:
            if dst.data_ptr() != src.data_ptr():
                dst.copy_(src)
