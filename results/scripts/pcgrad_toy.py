"""PCGrad against plain PPO on the toy fault env of the tests (CPU): does the projection train at least as well?

The toy env (tests/toy_env.py) gives each of four fault conditions its own action target, so the conditions
share an encoder but want different things from it. Each run trains the small MoE of the tests from scratch and
reports the mean return of its last 100 training episodes and the share of condition pairs whose encoder
gradients conflicted (PCGrad runs only).

    python results/scripts/pcgrad_toy.py --seeds 0 1 2 --iterations 100 --num-envs 128 --out results/eval/pcgrad_toy/pcgrad_toy.json
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
from faultloco.runners import FaultLocoRunner  # noqa: E402
from tests.toy_env import ToyFaultEnv, small_train_cfg  # noqa: E402


def train(seed: int, use_pcgrad: bool, iterations: int, num_envs: int) -> dict:
    torch.manual_seed(seed)
    cfg = small_train_cfg("moe", num_steps_per_env=24)
    cfg["algorithm"]["use_pcgrad"] = use_pcgrad
    log_dir = tempfile.mkdtemp(prefix="pcgrad_toy_")  # the logger keeps episode returns only with a writer
    runner = FaultLocoRunner(ToyFaultEnv(num_envs=num_envs, seed=seed), cfg, log_dir=log_dir, device="cpu")
    shares: list[float] = []
    update = runner.alg.update

    def logged_update() -> dict:
        out = update()
        if "PCGrad/actor_conflict_share" in out:
            shares.append(out["PCGrad/actor_conflict_share"])
        return out

    runner.alg.update = logged_update
    start = time.perf_counter()
    runner.learn(num_learning_iterations=iterations)
    runner.logger.flush_finished_episodes()
    returns = list(runner.logger.rewbuffer)
    return {"seed": seed, "use_pcgrad": use_pcgrad, "iterations": iterations, "num_envs": num_envs,
            "mean_return_last_100": statistics.fmean(returns), "wall_s": time.perf_counter() - start,
            "actor_conflict_share_mean": statistics.fmean(shares) if shares else None}  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--iterations", type=int, default=150)
    parser.add_argument("--num-envs", type=int, default=256)
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    runs = [train(seed, pc, args.iterations, args.num_envs) for seed in args.seeds for pc in (False, True)]
    for r in runs:
        print(f"seed {r['seed']} pcgrad {r['use_pcgrad']!s:5}: return {r['mean_return_last_100']:.3f}, "
              f"conflicts {r['actor_conflict_share_mean']}, {r['wall_s']:.0f} s")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"command": " ".join(sys.argv), "runs": runs}, indent=1))


if __name__ == "__main__":
    main()
