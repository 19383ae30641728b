"""OnPolicyRunner for faultloco: config filling from the env, MoE metrics logging, atomic checkpoints with env
state, architecture checks on load, ONNX export of the deployment graph."""

from __future__ import annotations

import copy
import inspect
import os

import torch

from rsl_rl.env import VecEnv
from rsl_rl.runners import OnPolicyRunner
from rsl_rl.utils import resolve_callable
from rsl_rl.utils.logger import Logger

from faultloco.atomic import replacing

__all__ = ["FaultLocoRunner", "FaultLogger", "check_state_dict_compatible", "fill_algorithm_cfg_from_env",
           "fill_model_cfg_from_env",
           "masked_term_columns", "policy_only_checkpoint", "PolicyOnlyCheckpointError"]

ENV_FILLED_KEYS = ("num_experts", "num_fault_classes")


def fill_model_cfg_from_env(model_cfg: dict, env: VecEnv) -> dict:
    """Return a copy of a model cfg with ``num_experts`` / ``num_fault_classes`` filled from the env where they are
    missing or ``"auto"`` (only for classes whose constructor takes them: never added to an ``MLPModel`` cfg)."""
    cfg = copy.deepcopy(model_cfg)
    cls = resolve_callable(cfg["class_name"])
    try:
        params = inspect.signature(cls.__init__).parameters
    except (TypeError, ValueError):
        params = {}
    accepts_kwargs = any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values())
    for key in ENV_FILLED_KEYS:
        if key in cfg:
            if cfg[key] not in ("auto", None):
                continue
        elif not (key in params or accepts_kwargs):
            continue
        value = getattr(env, key, None)
        if value is None:
            if cfg.get(key) == "auto":
                raise ValueError(f"{cls.__name__}: {key}='auto' but the env has no attribute '{key}'")
            continue
        cfg[key] = int(value)
    # the expert of every fault class comes from the env's fault catalogue unless the config pins it
    experts = getattr(env, "fault_class_experts", None)
    if experts is not None and ("class_to_expert" in params or "class_to_expert" in cfg):
        if cfg.get("class_to_expert") in (None, "auto"):
            cfg["class_to_expert"] = list(experts)
    for key in ("estimator_cfg", "classifier_cfg"):
        aux = cfg.get(key)
        if isinstance(aux, dict) and aux.get("masked_terms"):
            group = cfg.get("estimator_group", "estimator")
            aux["masked_columns"] = masked_term_columns(env, group, aux["masked_terms"], f"{key}.masked_terms")
    return cfg


def fill_algorithm_cfg_from_env(alg_cfg: dict, env: VecEnv) -> dict:
    """Return a copy of an algorithm cfg with PCGrad's ``pcgrad_num_tasks`` filled from ``env.num_experts`` (one task
    per fault condition's expert) where PCGrad is on and the count is missing or ``"auto"``."""
    cfg = copy.deepcopy(alg_cfg)
    if cfg.get("use_pcgrad") and cfg.get("pcgrad_num_tasks", "auto") in ("auto", None):
        if getattr(env, "num_experts", None) is None:
            raise ValueError("algorithm.pcgrad_num_tasks is 'auto' but the env has no attribute 'num_experts'")
        cfg["pcgrad_num_tasks"] = int(env.num_experts)
    return cfg


def masked_term_columns(env: VecEnv, group: str, terms: list[str], what: str) -> list[list[int]]:
    """``[start, stop]`` of every history slot of ``terms`` in the env's observation group ``group``."""
    manager = getattr(env, "observations", None)
    if manager is None or not hasattr(manager, "group_layout"):
        raise ValueError(f"{what}: the env exposes no observation layout; give masked_columns instead")
    layout = [(label.split("[")[0], start, stop) for label, start, stop in manager.group_layout(group)]
    known = list(dict.fromkeys(name for name, _, _ in layout))
    unknown = [t for t in terms if t not in known]
    if unknown:
        raise ValueError(f"{what}: {unknown} are not terms of group {group!r} (its terms: {known})")
    return [[start, stop] for name, start, stop in layout if name in terms]


def check_state_dict_compatible(model: torch.nn.Module, state_dict: dict, name: str) -> None:
    """Raise a ValueError naming missing / unexpected keys and shape mismatches between a model and a state dict."""
    own = model.state_dict()
    missing = [k for k in own if k not in state_dict]
    unexpected = [k for k in state_dict if k not in own]
    shapes = [
        f"{k}: checkpoint {tuple(state_dict[k].shape)} vs model {tuple(own[k].shape)}"
        for k in own
        if k in state_dict and hasattr(state_dict[k], "shape") and tuple(state_dict[k].shape) != tuple(own[k].shape)
    ]
    if missing or unexpected or shapes:
        lines = [f"Checkpoint {name} does not match the {type(model).__name__} architecture of this config:"]
        if shapes:
            lines.append("  shape mismatches: " + "; ".join(shapes[:12]) + (" ..." if len(shapes) > 12 else ""))
        if missing:
            lines.append("  missing in checkpoint: " + ", ".join(missing[:12]) + (" ..." if len(missing) > 12 else ""))
        if unexpected:
            lines.append(
                "  unexpected in checkpoint: " + ", ".join(unexpected[:12]) + (" ..." if len(unexpected) > 12 else "")
            )
        raise ValueError("\n".join(lines))


class FaultLogger(Logger):
    """rsl_rl Logger that writes loss-dict entries whose key contains a ``/`` (``Aux/...``, ``MoE/...``) under that
    tag verbatim instead of ``Loss/<key>``, prints them in their own block, and bins finished episodes without a
    host sync per env step.

    rsl-rl's ``process_env_step`` moves each step's finished-episode returns to the host (``nonzero().cpu()``),
    which stalls the rollout once per step. Here each step only records ``(done, return, length)`` on the device;
    :meth:`log` moves the whole iteration's finished episodes to the host in one transfer, in the same order, so
    the 100-episode buffers hold exactly what rsl-rl's would. (With RND's intrinsic rewards, rsl-rl's own path.)

    On CUDA it waits for the GPU once per iteration, after the rollout's last step: nothing else in the rollout
    syncs, so without it the host would stop rsl-rl's collection clock while the GPU is still stepping and
    count the rest as learning time. With it ``Perf/collection_time`` and ``Perf/learning_time`` are the GPU's.
    """

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self._finished: list[tuple[torch.Tensor, torch.Tensor, torch.Tensor]] = []

    def process_env_step(self, rewards: torch.Tensor, dones: torch.Tensor, extras: dict,  # type: ignore[override]
                         intrinsic_rewards: torch.Tensor | None = None) -> None:
        if self.writer is None or intrinsic_rewards is not None:
            super().process_env_step(rewards, dones, extras, intrinsic_rewards)
            return
        if "episode" in extras:
            self.ep_extras.append(extras["episode"])
        elif "log" in extras:
            self.ep_extras.append(extras["log"])
        self.cur_reward_sum += rewards
        self.cur_episode_length += 1
        done = dones > 0
        self._finished.append((done, self.cur_reward_sum.clone(), self.cur_episode_length.clone()))
        self.cur_reward_sum.masked_fill_(done, 0.0)
        self.cur_episode_length.masked_fill_(done, 0.0)
        if len(self._finished) == self.cfg.get("num_steps_per_env") and torch.device(self.device).type == "cuda":
            torch.cuda.synchronize(self.device)  # the rollout's end: rsl-rl's collection clock stops next

    def flush_finished_episodes(self) -> None:
        """Move the finished episodes recorded since the last call into ``rewbuffer``/``lenbuffer`` (one sync)."""
        if not self._finished:
            return
        done, ret, length = (torch.stack(x) for x in zip(*self._finished))  # [T, N]: rsl-rl's (step, env) order
        self._finished.clear()
        values = torch.stack((ret[done], length[done])).cpu().tolist()
        self.rewbuffer.extend(values[0])
        self.lenbuffer.extend(values[1])

    def log(self, it: int, start_it: int, total_it: int, collect_time: float,  # type: ignore[override]
            learn_time: float, loss_dict: dict, learning_rate: float, action_std: torch.Tensor,
            rnd_weight: float | None, print_minimal: bool = False, width: int = 80, pad: int = 40) -> None:  # fmt: skip
        self.flush_finished_episodes()
        action_std = active_action_std(action_std)
        losses = {k: v for k, v in loss_dict.items() if "/" not in k}
        metrics = {k: v for k, v in loss_dict.items() if "/" in k}
        metrics.update(gpu_memory_metrics(self.device))
        super().log(it, start_it, total_it, collect_time, learn_time, losses, learning_rate, action_std, rnd_weight,
                    print_minimal, width, pad)  # fmt: skip
        self.last_metrics = metrics
        if self.writer is not None and metrics:
            for key, value in metrics.items():
                self.writer.add_scalar(key, value, it)
            if not print_minimal:
                print("\n".join(f"{key + ':':>{pad}} {value:.4f}" for key, value in metrics.items()))


def gpu_memory_metrics(device: str | torch.device) -> dict[str, float]:
    """The device memory a CUDA run holds, in GB, for issue 6's reports: ``Perf/gpu_memory_peak_gb`` is torch's
    peak allocation since the process started (rollout storage, networks, the captured update's pool);
    ``Perf/gpu_memory_used_gb`` is the whole device's use, which also holds Warp's arrays and graphs and the CUDA
    contexts, so it is what another process on the card would find taken. Empty off CUDA."""
    device = torch.device(device)
    if device.type != "cuda":
        return {}
    free, total = torch.cuda.mem_get_info(device)
    return {"Perf/gpu_memory_peak_gb": torch.cuda.max_memory_allocated(device) / 1e9,
            "Perf/gpu_memory_used_gb": (total - free) / 1e9}


def active_action_std(std: torch.Tensor) -> torch.Tensor:
    """The action std on the joints a policy drives: a reduced-output expert reports 0 on the joints it leaves to
    the fault, which would pull rsl-rl's ``Policy/mean_std`` down by the share of such joints."""
    return std[std > 0]


def check_expert_outputs_cover_faults(actor_cfg: dict, env: VecEnv) -> None:
    """Every fault class's healthy joints must be driven by its expert (reduced-output experts, reference §7.1).

    An expert with 9 outputs made for "FL down" cannot drive FL when a fault set routes "FR down" to it: that
    would silently leave a healthy joint without actions. Needs the env's ``fault_class_*`` tables.
    """
    joints = actor_cfg.get("expert_output_joints")
    names = getattr(env, "fault_class_names", None)
    if not joints or names is None:
        return
    experts, failed = env.fault_class_experts, env.fault_class_failed_joints
    for name, expert, broken in zip(names, experts, failed):
        if expert >= len(joints):
            raise ValueError(
                f"fault class {name!r} routes to expert {expert} but expert_output_joints lists {len(joints)} experts"
            )
        uncovered = sorted(set(range(12)) - set(broken) - set(joints[expert]))
        if uncovered:
            raise ValueError(
                f"expert {expert} drives joints {sorted(joints[expert])} but fault class {name!r} has healthy joints "
                f"{uncovered} it would leave without actions; set actor.expert_output_joints=null (every expert "
                f"drives all 12 joints) or give this class its own expert"
            )


class FaultLocoRunner(OnPolicyRunner):
    """OnPolicyRunner + env-filled MoE sizes, MoE/aux metrics, atomic checkpoints, env state, ONNX deployment."""

    def __init__(self, env: VecEnv, train_cfg: dict, log_dir: str | None = None, device: str = "cpu") -> None:
        train_cfg = copy.deepcopy(train_cfg)
        for side in ("actor", "critic"):
            train_cfg[side] = fill_model_cfg_from_env(train_cfg[side], env)
        check_expert_outputs_cover_faults(train_cfg["actor"], env)
        train_cfg["algorithm"] = fill_algorithm_cfg_from_env(train_cfg["algorithm"], env)
        super().__init__(env, train_cfg, log_dir, device)
        self.logger = FaultLogger(
            log_dir=log_dir,
            cfg=self.cfg,
            env_cfg=self.env.cfg,
            num_envs=self.env.num_envs,
            is_distributed=self.is_distributed,
            gpu_world_size=self.gpu_world_size,
            gpu_global_rank=self.gpu_global_rank,
            device=self.device,
        )
        self.restored_simulation = False  # set by load(): the env continues where the checkpoint left it

    # -- multi-process ----------------------------------------------------------------------------------------
    def _configure_multi_gpu(self) -> None:
        """rsl-rl's NCCL set-up on CUDA; on CPU (``device == "cpu"`` under torchrun) the same with gloo.

        The CPU path runs rsl-rl's own multi-GPU code (parameter broadcast, gradient all-reduce) on a machine
        without GPUs, e.g. to test it; there a process group that already exists is reused.
        """
        world = int(os.getenv("WORLD_SIZE", "1"))
        if world <= 1 or self.device != "cpu":
            super()._configure_multi_gpu()
            return
        self.gpu_world_size, self.is_distributed = world, True
        self.gpu_local_rank = int(os.getenv("LOCAL_RANK", "0"))
        self.gpu_global_rank = int(os.getenv("RANK", "0"))
        if not 0 <= self.gpu_global_rank < world:
            raise ValueError(f"RANK {self.gpu_global_rank} is outside WORLD_SIZE {world}")
        self.cfg["multi_gpu"] = {"global_rank": self.gpu_global_rank, "local_rank": self.gpu_local_rank,
                                 "world_size": world}
        if not torch.distributed.is_initialized():
            torch.distributed.init_process_group(backend="gloo", rank=self.gpu_global_rank, world_size=world)

    # -- checkpoints ----------------------------------------------------------------------------------------
    def save(self, path: str, infos: dict | None = None) -> None:
        """Atomic save (temp file in the same directory, then ``os.replace``) with the env's task state, torch's
        random streams and the logger's episode sums in ``infos``. The env's simulation state (about 12 kB per
        env, 200 MB at 16,384) goes to one file beside it, ``sim_state.pt``, rewritten at every save and naming
        its checkpoint: resuming from the latest checkpoint is exact, from an older one the robots restart."""
        infos = dict(infos) if infos else {}
        get_state = getattr(self.env, "get_state", None)
        if callable(get_state):
            infos["env_state"] = get_state()
        infos["rng_state"] = _rng_state()
        infos["logger_state"] = _logger_state(self.logger)
        saved = self.alg.save()
        saved["iter"] = self.current_learning_iteration
        saved["infos"] = infos
        atomic_torch_save(saved, path)
        get_sim_state = getattr(self.env, "get_sim_state", None)
        if callable(get_sim_state):
            sidecar = {"checkpoint": os.path.basename(path), "state": get_sim_state()}
            atomic_torch_save(sidecar, os.path.join(os.path.dirname(os.path.abspath(path)), SIM_STATE_FILE))
        self.logger.save_model(path, self.current_learning_iteration)

    def load(
        self, path: str, load_cfg: dict | None = None, strict: bool = True, map_location: str | None = None
    ) -> dict:
        """Load a checkpoint; a wrong architecture raises a ValueError naming the keys / shapes (``strict``). As
        rsl-rl's own keys, the env state is restored without a ``load_cfg`` and with one only if it sets
        ``"env_state": True``. With the env state come torch's random
        streams (action sampling, mini-batch order) and the logger's episode sums: continuing a run."""
        loaded = torch.load(path, weights_only=False, map_location=map_location)
        cfg = load_cfg if load_cfg is not None else {"actor": True, "critic": True, "optimizer": True,
                                                     "iteration": True, "rnd": True}  # fmt: skip
        missing = [key for key in ("optimizer", "critic") if cfg.get(key) and f"{key}_state_dict" not in loaded]
        if missing:
            raise PolicyOnlyCheckpointError(
                f"checkpoint {path!r} holds no {' or '.join(missing)} state (a policy-only checkpoint): it can be "
                "evaluated or exported but not resumed")
        if strict and cfg.get("actor"):
            check_state_dict_compatible(self.alg.get_policy(), loaded["actor_state_dict"], "actor")
        if strict and cfg.get("critic"):
            check_state_dict_compatible(self.alg._raw_critic, loaded["critic_state_dict"], "critic")
        alg_cfg = {k: v for k, v in cfg.items() if k != "env_state"}
        if self.alg.load(loaded, alg_cfg, strict):
            self.current_learning_iteration = loaded["iter"]
        infos = loaded.get("infos") or {}
        set_state = getattr(self.env, "set_state", None)
        # as rsl-rl's own keys: everything without a load_cfg, only what is named with one
        if cfg.get("env_state", load_cfg is None) and "env_state" in infos and callable(set_state):
            set_state(infos["env_state"])
            if "rng_state" in infos:
                _set_rng_state(infos["rng_state"])
            if "logger_state" in infos:
                _set_logger_state(self.logger, infos["logger_state"])
            self.restored_simulation = self._load_sim_state(path, map_location)
        return loaded.get("infos")  # type: ignore[return-value]

    def _load_sim_state(self, path: str, map_location: str | None) -> bool:
        """The simulation state saved with checkpoint ``path``, if the run's sim_state.pt is that one's."""
        set_sim_state = getattr(self.env, "set_sim_state", None)
        sidecar = os.path.join(os.path.dirname(os.path.abspath(path)), SIM_STATE_FILE)
        if not callable(set_sim_state) or not os.path.exists(sidecar):
            return False
        saved = torch.load(sidecar, weights_only=False, map_location=map_location)
        if saved.get("checkpoint") != os.path.basename(path):
            return False
        set_sim_state(saved["state"])
        return True

    # -- export ---------------------------------------------------------------------------------------------
    def export_policy_to_onnx(
        self, path: str, filename: str = "policy.onnx", verbose: bool = False, check: bool = True
    ) -> str:
        """Export the deployment graph (see faultloco.runners.export); returns the file path."""
        from .export import export_policy_onnx

        return export_policy_onnx(self.alg.get_policy(), os.path.join(path, filename), verbose=verbose, check=check)


SIM_STATE_FILE = "sim_state.pt"


def _rng_state() -> dict:
    """torch's global CPU and CUDA generators (rsl-rl samples actions and shuffles mini-batches with them)."""
    cuda = torch.cuda.get_rng_state_all() if torch.cuda.is_available() and torch.cuda.is_initialized() else []
    return {"torch": torch.get_rng_state(), "cuda": cuda}


def _set_rng_state(state: dict) -> None:
    torch.set_rng_state(state["torch"].cpu())
    if state["cuda"] and torch.cuda.is_available() and len(state["cuda"]) == torch.cuda.device_count():
        torch.cuda.set_rng_state_all([s.cpu() for s in state["cuda"]])


_LOGGER_TENSORS = ("cur_reward_sum", "cur_episode_length")
_LOGGER_VALUES = ("rewbuffer", "lenbuffer", "tot_timesteps", "tot_time")


def _logger_state(logger) -> dict:
    """rsl-rl's running episode sums and totals: without them a resumed run logs cut episodes and restarts its
    step count."""
    state = {k: getattr(logger, k).clone() for k in _LOGGER_TENSORS if hasattr(logger, k)}
    state.update({k: list(v) if k.endswith("buffer") else v
                  for k in _LOGGER_VALUES if (v := getattr(logger, k, None)) is not None})
    return state


def _set_logger_state(logger, state: dict) -> None:
    for key, value in state.items():
        own = getattr(logger, key, None)
        if key in _LOGGER_TENSORS and own is not None and own.shape == value.shape:
            own.copy_(value.to(own.device))
        elif key.endswith("buffer") and own is not None:
            own.clear()
            own.extend(value)
        elif key in ("tot_timesteps", "tot_time"):
            setattr(logger, key, value)


def atomic_torch_save(obj: dict, path: str) -> None:
    """``torch.save`` to a temp file in the same directory, then ``os.replace``: a crash leaves the old file."""
    with replacing(path) as tmp, open(tmp, "wb") as f:
        torch.save(obj, f)
        f.flush()
        os.fsync(f.fileno())


class PolicyOnlyCheckpointError(ValueError):
    """A checkpoint without critic or optimizer state was loaded where they are needed (to continue training)."""


def policy_only_checkpoint(src: str, dst: str) -> None:
    """Write ``src`` with the actor alone (no critic, optimizer or env state): a checkpoint small enough to commit,
    which ``faultloco-play`` evaluates and ``faultloco-export`` exports but ``faultloco-train --resume`` refuses (it
    could not continue exactly)."""
    loaded = torch.load(src, weights_only=False, map_location="cpu")
    for key in ("critic_state_dict", "optimizer_state_dict"):
        loaded.pop(key, None)
    infos = dict(loaded.get("infos") or {})
    for key in ("env_state", "rng_state", "logger_state"):
        infos.pop(key, None)
    loaded["infos"] = {**infos, "policy_only": True}
    atomic_torch_save(loaded, dst)
