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
coefficients 0, the parameter update is exactly stock PPO's.

Rollout decisions: if the actor has ``decision_record_spec()`` (classifier / scheduled routing, estimator
velocity), ``act()`` stores the decisions the actor took as extra observation keys, so the update evaluates the
same distribution that sampled the action. ``update()`` calls ``actor.step_schedule()`` once at the end.

Pinned to rsl-rl-lib 5.5.x (the normalizer update location differs on 5.4.x; rsl_rl.md §0.2).
"""

from __future__ import annotations

import torch
import torch.nn as nn
from tensordict import TensorDict

from rsl_rl.algorithms import PPO
from rsl_rl.storage import RolloutStorage

__all__ = ["FaultPPO"]


class FaultPPO(PPO):
    """PPO + auxiliary losses of the actor (``aux_loss_coefs``) in the same gradient step."""

    def __init__(
        self,
        actor: nn.Module,
        critic: nn.Module,
        storage: RolloutStorage,
        aux_loss_coefs: dict[str, float] | None = None,
        log_aux_metrics: bool = True,
        **ppo_kwargs,
    ) -> None:
        """Args:
        aux_loss_coefs: weight of each auxiliary loss the actor returns from ``aux_losses`` (missing: 0, the
            loss is still logged). A name the actor does not produce raises a ValueError.
        log_aux_metrics: add ``actor.aux_metrics`` on the rollout to the loss dict.
        ppo_kwargs: the rsl_rl PPO constructor arguments (unknown keys raise a TypeError there).
        """
        super().__init__(actor, critic, storage, **ppo_kwargs)
        self.aux_loss_coefs = {k: float(v) for k, v in (aux_loss_coefs or {}).items()}
        self.log_aux_metrics = log_aux_metrics
        self.has_aux = callable(getattr(actor, "aux_losses", None))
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

    def update(self) -> dict[str, float]:  # noqa: C901 - mirrors PPO.update
        """Run optimization epochs over stored batches and return mean losses (+ aux losses and metrics)."""
        mean_value_loss = 0
        mean_surrogate_loss = 0
        mean_entropy = 0
        mean_aux: dict[str, float] = {}
        # RND loss
        mean_rnd_loss = 0 if self.rnd else None
        # Symmetry loss
        mean_symmetry_loss = 0 if self.symmetry else None

        # Get mini-batch generator
        if self.actor.is_recurrent or self.critic.is_recurrent:
            generator = self.storage.recurrent_mini_batch_generator(self.num_mini_batches, self.num_learning_epochs)
        else:
            generator = self.storage.mini_batch_generator(self.num_mini_batches, self.num_learning_epochs)

        # Iterate over mini-batches
        for batch in generator:
            original_batch_size = batch.observations.batch_size[0]

            # Check if we should normalize advantages per mini-batch
            if self.normalize_advantage_per_mini_batch:
                with torch.no_grad():
                    batch.advantages = (batch.advantages - batch.advantages.mean()) / (batch.advantages.std() + 1e-8)  # type: ignore

            # Perform symmetric augmentation if enabled
            if self.symmetry:
                self.symmetry.augment_batch(batch, original_batch_size)

            # Optionally use mixed precision for the forward pass and loss computation
            with torch.amp.autocast(  # type: ignore
                device_type=torch.device(self.device).type, enabled=self.use_mixed_precision, dtype=torch.bfloat16
            ):
                # Recompute actions log prob and entropy for current batch of transitions
                self.actor(
                    batch.observations,
                    masks=batch.masks,
                    hidden_state=batch.hidden_states[0],
                    stochastic_output=True,
                )
                actions_log_prob = self.actor.get_output_log_prob(batch.actions)  # type: ignore
                values = self.critic(batch.observations, masks=batch.masks, hidden_state=batch.hidden_states[1])
                # Note: We only keep the following tensors for the original samples in case of symmetry augmentation
                distribution_params = tuple(p[:original_batch_size] for p in self.actor.output_distribution_params)
                entropy = self.actor.output_entropy[:original_batch_size]

                # Compute KL divergence and adapt the learning rate
                if self.desired_kl is not None and self.schedule == "adaptive":
                    with torch.inference_mode():
                        kl = self.actor.get_kl_divergence(batch.old_distribution_params, distribution_params)  # type: ignore
                        kl_mean = torch.mean(kl)

                        # Reduce the KL divergence across all GPUs
                        if self.is_multi_gpu:
                            torch.distributed.all_reduce(kl_mean, op=torch.distributed.ReduceOp.SUM)
                            kl_mean /= self.gpu_world_size

                        # Update the learning rate only on the main process
                        if self.gpu_global_rank == 0:
                            if kl_mean > self.desired_kl * 2.0:
                                self.learning_rate = max(1e-5, self.learning_rate / 1.5)
                            elif kl_mean < self.desired_kl / 2.0 and kl_mean > 0.0:
                                self.learning_rate = min(1e-2, self.learning_rate * 1.5)

                        # Update the learning rate for all GPUs
                        if self.is_multi_gpu:
                            lr_tensor = torch.tensor(self.learning_rate, device=self.device)
                            torch.distributed.broadcast(lr_tensor, src=0)
                            self.learning_rate = lr_tensor.item()

                        # Update the learning rate for all parameter groups
                        for param_group in self.optimizer.param_groups:
                            param_group["lr"] = self.learning_rate

                # Surrogate loss
                ratio = torch.exp(actions_log_prob - torch.squeeze(batch.old_actions_log_prob))  # type: ignore
                surrogate = -torch.squeeze(batch.advantages) * ratio  # type: ignore
                surrogate_clipped = -torch.squeeze(batch.advantages) * torch.clamp(  # type: ignore
                    ratio, 1.0 - self.clip_param, 1.0 + self.clip_param
                )
                surrogate_loss = torch.max(surrogate, surrogate_clipped).mean()

                # Value function loss
                if self.use_clipped_value_loss:
                    value_clipped = batch.values + (values - batch.values).clamp(-self.clip_param, self.clip_param)
                    value_losses = (values - batch.returns).pow(2)
                    value_losses_clipped = (value_clipped - batch.returns).pow(2)
                    value_loss = torch.max(value_losses, value_losses_clipped).mean()
                else:
                    value_loss = (batch.returns - values).pow(2).mean()

                loss = surrogate_loss + self.value_loss_coef * value_loss - self.entropy_coef * entropy.mean()

                # Auxiliary losses of the actor (velocity estimator, fault classifier, gate losses)
                aux_losses: dict[str, torch.Tensor] = {}
                if self.has_aux:
                    aux_obs = batch.observations[:original_batch_size] if batch.masks is None else batch.observations
                    aux_losses = self.actor.aux_losses(aux_obs, masks=batch.masks)  # type: ignore[operator]
                    for name, aux_loss in aux_losses.items():
                        coef = self._aux_coef(name)
                        if coef != 0.0:
                            loss = loss + coef * aux_loss

                # RND loss
                rnd_loss = self.rnd.compute_loss(batch.observations[:original_batch_size]) if self.rnd else None  # type: ignore

                # Symmetry loss
                if self.symmetry:
                    symmetry_loss = self.symmetry.compute_loss(self.actor, batch, original_batch_size)
                    if self.symmetry.use_mirror_loss:
                        loss = loss + self.symmetry.mirror_loss_coeff * symmetry_loss

            # Compute the gradients for PPO
            self.optimizer.zero_grad()
            loss.backward()
            # Compute the gradients for RND
            if self.rnd:
                self.rnd.optimizer.zero_grad()
                rnd_loss.backward()

            # Collect gradients from all GPUs
            if self.is_multi_gpu:
                self.reduce_parameters()

            # Apply the gradients for PPO
            nn.utils.clip_grad_norm_(self.actor.parameters(), self.max_grad_norm)
            nn.utils.clip_grad_norm_(self.critic.parameters(), self.max_grad_norm)
            self.optimizer.step()
            # Apply the gradients for RND
            if self.rnd:
                self.rnd.optimizer.step()

            # Store the losses
            mean_value_loss += value_loss.item()
            mean_surrogate_loss += surrogate_loss.item()
            mean_entropy += entropy.mean().item()
            for name, aux_loss in aux_losses.items():
                mean_aux[name] = mean_aux.get(name, 0.0) + aux_loss.item()
            # RND loss
            if mean_rnd_loss is not None:
                mean_rnd_loss += rnd_loss.item()
            # Symmetry loss
            if mean_symmetry_loss is not None:
                mean_symmetry_loss += symmetry_loss.item()

        # Update the normalizers
        obs = self.storage.observations.flatten(0, 1)
        self.actor.update_normalization(obs)  # type: ignore
        self.critic.update_normalization(obs)  # type: ignore
        if self.rnd:
            self.rnd.update_normalization(obs)  # type: ignore

        # Divide the losses by the number of updates
        num_updates = self.num_learning_epochs * self.num_mini_batches
        mean_value_loss /= num_updates
        mean_surrogate_loss /= num_updates
        mean_entropy /= num_updates
        if mean_rnd_loss is not None:
            mean_rnd_loss /= num_updates
        if mean_symmetry_loss is not None:
            mean_symmetry_loss /= num_updates

        # Construct the loss dictionary
        loss_dict = {
            "value": mean_value_loss,
            "surrogate": mean_surrogate_loss,
            "entropy": mean_entropy,
        }
        if self.rnd:
            loss_dict["rnd"] = mean_rnd_loss
        if self.symmetry:
            loss_dict["symmetry"] = mean_symmetry_loss
        for name, total in mean_aux.items():
            loss_dict[name] = total / num_updates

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
