"""The recorded evaluation rollout.

Fault modes are split *exactly* evenly over the envs (env n gets mode ``n % M``): the task runs with
``faults.resample_on_reset=false``, the training fault set is kept (so class labels and the classifier's outputs
keep their meaning), and each env's pattern is written through ``FaultManager.set_state`` before a full reset.
Every later reset keeps the env's pattern; onsets, randomization and commands are sampled as in training.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from faultloco.envs.faults import canonical_name


def resolve_modes(requested: list[str] | None, class_names: list[str]) -> list[str]:
    """Canonical names of the requested modes (default: the whole fault set); each must be a trained class."""
    if not requested:
        return list(class_names)
    out = []
    for name in requested:
        canon = canonical_name(name)  # ValueError listing the catalogue for unknown names
        if canon not in class_names:
            raise ValueError(f"fault mode {name!r} is not in the policy's fault set {class_names}")
        if canon not in out:
            out.append(canon)
    return out


def assign_modes(env, modes: list[str]) -> list[str]:
    """Give env n the pattern ``modes[n % M]`` and reset every env; returns the per-env mode names."""
    faults = env.faults
    if faults.cfg["resample_on_reset"]:
        raise ValueError("assign_modes needs faults.resample_on_reset=false (patterns must survive resets)")
    if env.num_envs < len(modes):
        raise ValueError(f"{env.num_envs} envs cannot cover {len(modes)} fault modes; use --num-envs >= {len(modes)}")
    index = torch.tensor([faults.class_names.index(m) for m in modes], dtype=torch.long, device=faults.device)
    per_env = index[torch.arange(env.num_envs, device=faults.device) % len(modes)]
    state = faults.get_state()
    state["pattern"] = per_env
    faults.set_state(state)
    env.reset()
    assert torch.equal(faults.pattern, per_env)
    return [modes[n % len(modes)] for n in range(env.num_envs)]


@dataclass
class Record:
    """``[T, N]`` arrays of one evaluation rollout (see faultloco.eval.metrics for their meaning)."""

    reward: np.ndarray
    done: np.ndarray
    time_out: np.ndarray
    valid: np.ndarray
    vel_err_sq: np.ndarray
    yaw_err_sq: np.ndarray
    label: np.ndarray
    pred: np.ndarray | None
    qpos: dict[int, np.ndarray] = field(default_factory=dict)  # env -> [T+1, nq] for videos


def classifier_of(policy):
    """The policy's fault classifier (``fault_logits(obs)``), or None (MLP actors, no classifier)."""
    if getattr(policy, "classifier", None) is not None and hasattr(policy, "fault_logits"):
        return policy.fault_logits
    return None


def tracking_errors_sq(env) -> tuple[torch.Tensor, torch.Tensor]:
    """Squared command-tracking errors [N] of the env's current state: planar base velocity and yaw rate.

    After ``env.step`` a done env's state is already its next episode's; callers mask those steps out.
    """
    s, cmd = env.state, env.commands.command
    return ((cmd[:, :2] - s.base_lin_vel_b[:, :2]) ** 2).sum(-1), (cmd[:, 2] - s.base_ang_vel_b[:, 2]) ** 2


@torch.no_grad()
def record_rollout(env, policy, steps: int, video_envs: list[int] | tuple = ()) -> Record:
    """Run ``policy`` (eval mode, deterministic) for ``steps`` env steps; everything stays on the device until
    the end (one transfer)."""
    dev, n = env.device, env.num_envs
    buf = {k: torch.zeros(steps, n, device=dev) for k in ("reward", "vel_err_sq", "yaw_err_sq")}
    flags = {k: torch.zeros(steps, n, dtype=torch.bool, device=dev) for k in ("done", "time_out")}
    label = torch.zeros(steps, n, dtype=torch.long, device=dev)
    logits_fn = classifier_of(policy)
    pred = torch.zeros(steps, n, dtype=torch.long, device=dev) if logits_fn is not None else None
    qpos = {i: [env.sim.qpos[i].clone()] for i in video_envs}
    obs = env.get_observations()
    for t in range(steps):
        label[t] = obs["fault_class"]
        if pred is not None:
            pred[t] = logits_fn(obs).argmax(-1)
        actions = policy(obs)
        obs, rew, dones, extras = env.step(actions)
        buf["reward"][t] = rew
        flags["done"][t] = dones.bool()
        flags["time_out"][t] = extras["time_outs"].bool()
        buf["vel_err_sq"][t], buf["yaw_err_sq"][t] = tracking_errors_sq(env)
        for i in video_envs:
            qpos[i].append(env.sim.qpos[i].clone())
    np_ = lambda x: x.cpu().numpy()  # noqa: E731
    done = np_(flags["done"])
    return Record(
        reward=np_(buf["reward"]), done=done, time_out=np_(flags["time_out"]), valid=~done,
        vel_err_sq=np_(buf["vel_err_sq"]), yaw_err_sq=np_(buf["yaw_err_sq"]), label=np_(label),
        pred=None if pred is None else np_(pred),
        qpos={i: torch.stack(q).cpu().numpy() for i, q in qpos.items()},
    )
