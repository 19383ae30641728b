"""One rank of the 2-process CPU (gloo) training test: launched by torchrun from tests/test_distributed.py.

Each rank trains the MoE on its own toy env (different seed, so different data) and writes its final
parameters and the KL-adapted learning rate to ``<out>/rank<R>.pt``.
"""

import os
import sys

import torch

sys.path.insert(0, os.path.dirname(__file__))
from toy_env import ToyFaultEnv, small_train_cfg  # noqa: E402

from faultloco.runners import FaultLocoRunner  # noqa: E402


def main(out: str) -> None:
    rank = int(os.environ["RANK"])
    torch.manual_seed(100 + rank)  # different initial weights per rank: rsl-rl must broadcast rank 0's
    env = ToyFaultEnv(num_envs=16, seed=rank)
    cfg = small_train_cfg("moe")
    cfg["algorithm"].update(schedule="adaptive", desired_kl=0.01)
    runner = FaultLocoRunner(env, cfg, log_dir=os.path.join(out, "run") if rank == 0 else None, device="cpu")
    initial = {k: v.clone() for k, v in runner.alg.actor.state_dict().items()}
    runner.learn(num_learning_iterations=3)
    torch.save({"initial": initial, "final": runner.alg.actor.state_dict(), "lr": float(runner.alg.learning_rate),
                "distributed": runner.is_distributed}, os.path.join(out, f"rank{rank}.pt"))


if __name__ == "__main__":
    main(sys.argv[1])
