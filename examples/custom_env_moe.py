"""faultloco's MoE actor/critic and FaultPPO in another rsl-rl project: a toy VecEnv of its own, CPU, seconds.

The env only has to provide the observation groups the models read (docs/observations.md):
``policy`` (actor input, base velocity in columns 0:3), ``critic``, ``estimator`` (history for the velocity
estimator and the fault classifier), ``base_lin_vel`` (estimator target), ``fault_class`` and ``expert`` (int64
labels). Here: a point "robot" whose actuators fail per episode; the action should cancel a velocity error.

    python examples/custom_env_moe.py
"""

from __future__ import annotations

import tempfile

import torch
from rsl_rl.env import VecEnv
from rsl_rl.runners import OnPolicyRunner
from tensordict import TensorDict

NUM_CLASSES = 3  # 0 healthy, 1 and 2: half of the actuators dead


class ToyFaultEnv(VecEnv):
    """N independent 4-D velocity-tracking tasks; fault class k zeroes actuator block k."""

    def __init__(self, num_envs: int = 64, device: str = "cpu", episode_length: int = 50) -> None:
        self.num_envs, self.num_actions, self.device = num_envs, 4, torch.device(device)
        self.max_episode_length = episode_length
        self.cfg = {"name": "toy_fault_env"}
        self.episode_length_buf = torch.zeros(num_envs, dtype=torch.long)
        self.vel = torch.zeros(num_envs, 3)
        self.target = torch.zeros(num_envs, 4)
        self.fault = torch.zeros(num_envs, dtype=torch.long)
        self.history = torch.zeros(num_envs, 5, 8)
        self._reset(torch.ones(num_envs, dtype=torch.bool))

    def _reset(self, mask: torch.Tensor) -> None:
        n = int(mask.sum())
        self.target[mask] = torch.randn(n, 4)
        self.vel[mask] = torch.randn(n, 3) * 0.1
        self.fault[mask] = torch.randint(0, NUM_CLASSES, (n,))
        self.history[mask] = 0.0
        self.episode_length_buf[mask] = 0

    def _health(self) -> torch.Tensor:
        h = torch.ones(self.num_envs, 4)
        h[self.fault == 1, :2] = 0.0
        h[self.fault == 2, 2:] = 0.0
        return h

    def get_observations(self) -> TensorDict:
        policy = torch.cat([self.vel, self.target], dim=-1)  # base velocity first (vel_obs_slice [0, 3])
        return TensorDict({
            "policy": policy,
            "critic": torch.cat([policy, self._health()], dim=-1),
            "estimator": self.history.flatten(1),
            "base_lin_vel": self.vel.clone(),
            "fault_class": self.fault.clone(),
            "expert": self.fault.clone(),  # one expert per class here
        }, batch_size=[self.num_envs])

    def step(self, actions: torch.Tensor):
        applied = actions.clamp(-3, 3) * self._health()
        err = applied - self.target
        reward = torch.exp(-(err ** 2).sum(-1))
        self.vel = 0.9 * self.vel + 0.1 * applied[:, :3]
        frame = torch.cat([self.vel + 0.01 * torch.randn_like(self.vel), actions[:, :4], self.fault[:, None] * 0.0], -1)
        self.history = torch.cat([self.history[:, 1:], frame[:, None, :8]], dim=1)
        self.episode_length_buf += 1
        time_outs = self.episode_length_buf >= self.max_episode_length
        self._reset(time_outs)
        return self.get_observations(), reward, time_outs.long(), {"time_outs": time_outs, "log": {}}


def train_cfg() -> dict:
    return {
        "num_steps_per_env": 16, "save_interval": 1000, "obs_groups": {"actor": ["policy"], "critic": ["critic"]},
        "algorithm": {"class_name": "faultloco.runners:FaultPPO", "learning_rate": 1e-3, "num_learning_epochs": 2,
                      "num_mini_batches": 2, "aux_loss_coefs": {"vel_est": 1.0, "fault_cls": 1.0}},
        "actor": {"class_name": "faultloco.modules:MoEActor", "num_experts": NUM_CLASSES,
                  "num_fault_classes": NUM_CLASSES, "encoder_hidden_dims": [32, 32], "expert_hidden_dims": [32],
                  "routing": "label", "eval_routing": "classifier", "velocity_input": "true",
                  "eval_velocity_input": "estimator", "vel_obs_slice": [0, 3], "history_length": 5,
                  "estimator_cfg": {"type": "mlp", "hidden_dims": [32]},
                  "classifier_cfg": {"type": "mlp", "hidden_dims": [32]},
                  "distribution_cfg": {"class_name": "faultloco.modules:MoEGaussianDistribution", "init_std": 1.0}},
        "critic": {"class_name": "faultloco.modules:MoECritic", "num_experts": NUM_CLASSES,
                   "encoder_hidden_dims": [64, 64], "expert_hidden_dims": [64]},
    }


def main(iterations: int = 15) -> float:
    torch.manual_seed(0)
    env = ToyFaultEnv()
    with tempfile.TemporaryDirectory() as log_dir:
        runner = OnPolicyRunner(env, train_cfg(), log_dir=log_dir, device="cpu")  # rsl-rl's own runner
        runner.learn(iterations)
    policy = runner.get_inference_policy("cpu")  # eval mode: routed by the fault classifier
    obs = env.get_observations()
    with torch.no_grad():
        acc = (policy.fault_logits(obs).argmax(-1) == obs["fault_class"]).float().mean().item()
    print(f"fault classifier accuracy after {iterations} iterations: {acc:.2f}")
    return acc


if __name__ == "__main__":
    main()
