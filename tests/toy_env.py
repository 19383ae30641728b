"""A small CPU VecEnv with the observation groups of the faultloco Go2 env (for model / runner tests).

Modelled on the DummyEnv of rsl_rl's runner tests, but with structure so the auxiliary networks can learn:

- every env carries a fault class c (resampled at reset with ``fault_probs``); ``expert = class_to_expert[c]``;
  the class fixes which joints are failed (``joint_health``): class 0 none, 1 FL leg, 2 RL leg, 3 RL+RR legs,
  further classes (if any) fail single joints;
- failed joints read a constant limp position in ``q`` (plus noise); healthy joints oscillate, so the classifier
  can read the class from the estimator history;
- the base velocity ``v`` follows the command with first-order dynamics plus noise and a small action effect;
  it is readable linearly from the "angular velocity" and "joint velocity" channels of the history
  (fixed random mixing matrices), so a velocity estimator can regress it;
- the reward is velocity tracking plus an expert-specific action target (healthy joints only), so the experts
  have something different to learn.

Groups (type-major joints), with H = ``history_length``:

- ``policy`` [N, 3 + 42 H + 3]: current base lin vel (3), then H steps of (ang vel 3, gravity 3, q 12, qd 12,
  last action 12), then the command (3). H = 5 gives P = 216.
- ``estimator`` [N, 48 H]: H steps of (IMU acc 3, ang vel 3, gravity 3, cmd 3, q 12, qd 12, last action 12),
  oldest first.
- ``critic`` [N, P + 12 + 3 + K]: policy + joint health + clean velocity + fault one-hot.
- labels: ``base_lin_vel`` [N,3], ``fault_class`` [N] int64, ``expert`` [N] int64, ``joint_health`` [N,12],
  ``fault_onehot`` [N,K].
"""

from __future__ import annotations

import torch
from tensordict import TensorDict

from rsl_rl.env import VecEnv

# type-major joint index of (leg, joint type): leg FL=0, FR=1, RL=2, RR=3; hip=0, thigh=1, calf=2
LEG_JOINTS = {leg: [leg, 4 + leg, 8 + leg] for leg in range(4)}

# joints driven by each expert in the reference [12, 9, 9, 6] layout (type-major indices, output order)
EXPERT_OUTPUT_JOINTS = [
    list(range(12)),
    [1, 5, 9, 2, 6, 10, 3, 7, 11],  # FL down: FR, RL, RR
    [0, 4, 8, 1, 5, 9, 3, 7, 11],  # RL down: FL, FR, RR
    [0, 4, 8, 1, 5, 9],  # RL + RR down: FL, FR
]


def class_health(num_classes: int) -> torch.Tensor:
    """Joint health [C, 12] of each toy fault class."""
    h = torch.ones(num_classes, 12)
    failed = {1: LEG_JOINTS[0], 2: LEG_JOINTS[2], 3: LEG_JOINTS[2] + LEG_JOINTS[3]}
    for c in range(1, num_classes):
        joints = failed.get(c, [(c - 4) % 12])
        h[c, joints] = 0.0
    return h


class ToyFaultEnv(VecEnv):
    """Vectorised toy env exposing the faultloco observation groups."""

    step_features = 48
    policy_step_features = 42

    def __init__(
        self,
        num_envs: int = 16,
        num_experts: int = 4,
        num_fault_classes: int | None = None,
        class_to_expert: list[int] | None = None,
        history_length: int = 5,
        max_episode_length: int = 20,
        fault_probs: list[float] | None = None,
        obs_noise: float = 0.01,
        device: str = "cpu",
        seed: int = 0,
    ) -> None:
        self.num_envs = num_envs
        self.num_actions = 12
        self.num_experts = num_experts
        self.num_fault_classes = num_fault_classes if num_fault_classes is not None else num_experts
        if class_to_expert is None:
            class_to_expert = [min(c, num_experts - 1) for c in range(self.num_fault_classes)]
        self.class_to_expert = torch.tensor(class_to_expert, dtype=torch.long, device=device)
        self.history_length = history_length
        self.max_episode_length = max_episode_length
        self.device = device
        self.cfg = {"toy": True, "num_envs": num_envs}
        self.obs_noise = obs_noise
        self.dt = 0.02
        self.gen = torch.Generator(device=device).manual_seed(seed)
        probs = fault_probs or [1.0 / self.num_fault_classes] * self.num_fault_classes
        self.fault_probs = torch.tensor(probs, dtype=torch.float, device=device)
        self.health_table = class_health(self.num_fault_classes).to(device)
        g = torch.Generator().manual_seed(1234)  # fixed "physics" (independent of the env seed)
        self.w_ang = torch.randn(3, 3, generator=g).to(device)
        self.w_qd = (0.5 * torch.randn(3, 12, generator=g)).to(device)
        self.targets = (0.5 * torch.randn(self.num_experts, 12, generator=g)).to(device)
        self.phase_offset = torch.linspace(0, 3.0, 12).to(device)
        self.total_steps = 0

        n, h = num_envs, history_length
        self.episode_length_buf = torch.zeros(n, dtype=torch.long, device=device)
        self.fault_class = torch.zeros(n, dtype=torch.long, device=device)
        self.vel = torch.zeros(n, 3, device=device)
        self.prev_vel = torch.zeros(n, 3, device=device)
        self.cmd = torch.zeros(n, 3, device=device)
        self.last_action = torch.zeros(n, 12, device=device)
        self.phase = torch.zeros(n, device=device)
        self.est_hist = torch.zeros(n, h, self.step_features, device=device)
        self.pol_hist = torch.zeros(n, h, self.policy_step_features, device=device)
        self._reset(torch.arange(n, device=device))

    # -- helpers --------------------------------------------------------------------------------------------
    def _randn(self, *shape: int) -> torch.Tensor:
        return torch.randn(*shape, generator=self.gen, device=self.device)

    def _rand(self, *shape: int) -> torch.Tensor:
        return torch.rand(*shape, generator=self.gen, device=self.device)

    @property
    def expert(self) -> torch.Tensor:
        return self.class_to_expert[self.fault_class]

    @property
    def joint_health(self) -> torch.Tensor:
        return self.health_table[self.fault_class]

    def _frames(self) -> tuple[torch.Tensor, torch.Tensor]:
        n = self.num_envs
        health = self.joint_health
        nz = self.obs_noise
        ang = self.vel @ self.w_ang + nz * self._randn(n, 3)
        grav = torch.tensor([0.0, 0.0, -1.0], device=self.device).expand(n, 3) + nz * self._randn(n, 3)
        osc = 0.5 * torch.sin(self.phase.unsqueeze(1) + self.phase_offset)
        q = health * osc + (1 - health) * (-0.3) + nz * self._randn(n, 12)
        qd = self.vel @ self.w_qd + health * torch.cos(self.phase.unsqueeze(1) + self.phase_offset)
        qd = qd + nz * self._randn(n, 12)
        acc = (self.vel - self.prev_vel) / self.dt + nz * self._randn(n, 3)
        est = torch.cat([acc, ang, grav, self.cmd, q, qd, self.last_action], dim=-1)
        pol = torch.cat([ang, grav, q, qd, self.last_action], dim=-1)
        return est, pol

    def _push_history(self, fill_ids: torch.Tensor | None = None) -> None:
        est, pol = self._frames()
        self.est_hist = torch.cat([self.est_hist[:, 1:], est.unsqueeze(1)], dim=1)
        self.pol_hist = torch.cat([self.pol_hist[:, 1:], pol.unsqueeze(1)], dim=1)
        if fill_ids is not None and len(fill_ids) > 0:
            # after a reset the whole history holds the current frame
            self.est_hist[fill_ids] = est[fill_ids].unsqueeze(1).expand(-1, self.history_length, -1)
            self.pol_hist[fill_ids] = pol[fill_ids].unsqueeze(1).expand(-1, self.history_length, -1)

    def _reset(self, ids: torch.Tensor) -> None:
        if len(ids) == 0:
            return
        k = len(ids)
        self.fault_class[ids] = torch.multinomial(self.fault_probs, k, replacement=True, generator=self.gen)
        self.cmd[ids] = (self._rand(k, 3) * 2 - 1) * torch.tensor([1.0, 0.5, 1.0], device=self.device)
        self.vel[ids] = 0.3 * self._randn(k, 3)
        self.prev_vel[ids] = self.vel[ids]
        self.last_action[ids] = 0.0
        self.phase[ids] = self._rand(k) * 6.28
        self.episode_length_buf[ids] = 0
        self._push_history(fill_ids=ids)

    # -- VecEnv ---------------------------------------------------------------------------------------------
    def get_observations(self) -> TensorDict:
        n = self.num_envs
        health = self.joint_health
        policy = torch.cat([self.vel, self.pol_hist.reshape(n, -1), self.cmd], dim=-1)
        onehot = torch.nn.functional.one_hot(self.expert, self.num_experts).float()
        critic = torch.cat([policy, health, self.vel, onehot], dim=-1)
        return TensorDict(
            {
                "policy": policy,
                "estimator": self.est_hist.reshape(n, -1).clone(),
                "critic": critic,
                "base_lin_vel": self.vel.clone(),
                "fault_class": self.fault_class.clone(),
                "expert": self.expert.clone(),
                "joint_health": health.clone(),
                "fault_onehot": onehot,
            },
            batch_size=[n],
            device=self.device,
        )

    def step(self, actions: torch.Tensor) -> tuple[TensorDict, torch.Tensor, torch.Tensor, dict]:
        actions = actions.to(self.device).clamp(-5.0, 5.0)
        n = self.num_envs
        health = self.joint_health
        drive = (actions * health)[:, :3].tanh()
        self.prev_vel = self.vel.clone()
        self.vel = 0.85 * self.vel + 0.15 * self.cmd + 0.05 * drive + 0.02 * self._randn(n, 3)
        self.phase = self.phase + 0.3
        self.last_action = actions.clone()
        target = self.targets[self.expert]
        track = torch.exp(-((self.vel - self.cmd) ** 2).sum(-1) / 0.25)
        imitation = -(((actions - target) ** 2) * health).sum(-1) / health.sum(-1).clamp(min=1.0)
        rewards = track + 0.5 * imitation
        self.episode_length_buf += 1
        self.total_steps += 1
        time_outs = self.episode_length_buf >= self.max_episode_length
        terminated = (self.vel.abs() > 4.0).any(-1)
        dones = time_outs | terminated
        self._push_history()
        done_ids = dones.nonzero().squeeze(-1)
        self._reset(done_ids)
        extras = {"time_outs": time_outs, "log": {"/toy/track": track.mean()}}
        return self.get_observations(), rewards, dones.long(), extras

    # -- env state for checkpoints (curriculum / fault sampling) --------------------------------------------
    def get_state(self) -> dict:
        return {"fault_probs": self.fault_probs.clone(), "total_steps": self.total_steps}

    def set_state(self, state: dict) -> None:
        self.fault_probs = state["fault_probs"].to(self.device).clone()
        self.total_steps = int(state["total_steps"])


def make_toy_obs(num_envs: int = 8, seed: int = 0, **env_kwargs) -> TensorDict:
    """Observations of a freshly reset toy env."""
    return ToyFaultEnv(num_envs=num_envs, seed=seed, **env_kwargs).get_observations()


def small_train_cfg(
    actor: str = "moe",
    num_experts: int | str = 4,
    aux_loss_coefs: dict | None = None,
    num_steps_per_env: int = 8,
    **actor_kwargs,
) -> dict:
    """A small rsl-rl train_cfg for the toy env: ``actor`` in {"moe", "gated", "mlp"}."""
    if actor == "mlp":
        actor_cfg = {
            "class_name": "MLPModel",
            "hidden_dims": [32, 32, 32],
            "distribution_cfg": {"class_name": "GaussianDistribution", "init_std": 1.0},
        }
        obs_groups = {"actor": ["policy", "fault_onehot"], "critic": ["critic", "fault_onehot"]}
        critic_cfg = {"class_name": "MLPModel", "hidden_dims": [32, 32, 32]}
        aux = aux_loss_coefs or {}
    else:
        actor_cfg = {
            "class_name": "faultloco.modules:MoEActor" if actor == "moe" else "faultloco.modules:GatedMoEActor",
            "num_experts": num_experts,
            "encoder_hidden_dims": [32, 32],
            "expert_hidden_dims": [32],
            "estimator_cfg": {"type": "mlp", "hidden_dims": [32, 32]},
            "classifier_cfg": {"type": "mlp", "hidden_dims": [32, 32]} if actor == "moe" else None,
        }
        if actor == "moe":
            actor_cfg["expert_output_joints"] = EXPERT_OUTPUT_JOINTS
            actor_cfg["distribution_cfg"] = {
                "class_name": "faultloco.modules:MoEGaussianDistribution",
                "init_std": 1.0,
                "std_range": [1e-3, 2.0],
            }
        obs_groups = {"actor": ["policy"], "critic": ["critic"]}
        critic_cfg = {
            "class_name": "faultloco.modules:MoECritic",
            "num_experts": num_experts,
            "encoder_hidden_dims": [32, 32],
            "expert_hidden_dims": [32],
        }
        default_aux = {"vel_est": 1.0, "fault_cls": 1.0} if actor == "moe" else {"vel_est": 1.0, "load_balance": 0.01}
        aux = default_aux if aux_loss_coefs is None else aux_loss_coefs
    actor_cfg.update(actor_kwargs)
    return {
        "num_steps_per_env": num_steps_per_env,
        "save_interval": 50,
        "obs_groups": obs_groups,
        "algorithm": {
            "class_name": "faultloco.runners:FaultPPO",
            "num_learning_epochs": 2,
            "num_mini_batches": 2,
            "entropy_coef": 0.005,
            "learning_rate": 1e-3,
            "aux_loss_coefs": aux,
        },
        "actor": actor_cfg,
        "critic": critic_cfg,
    }
