"""Shared pieces of the faultloco CLIs: override splitting, config resolution, run directories, checkpoints.

A run directory is ``<log-dir>/<task>/<timestamp>_<agent>[_<run-name>]`` holding ``resolved_task.yaml``,
``resolved_agent.yaml``, ``run.json`` and the ``model_<K>.pt`` checkpoints. Every check here runs before a CLI
writes anything, so a bad input leaves the disk untouched.
"""

from __future__ import annotations

import copy
import datetime
import json
import platform
import re
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import yaml

from faultloco.atomic import replacing
from faultloco.config import ConfigError, agent_names, apply_overrides, load_named, parse_yaml, task_names

RUN_FILES = ("run.json", "resolved_task.yaml", "resolved_agent.yaml")
_CKPT = re.compile(r"^model_(\d+)\.pt$")


class CLIError(Exception):
    """A user error: printed as one clear message, exit status 2, nothing written."""


# ---------------------------------------------------------------------------------------------- overrides
def split_overrides(items: list[str]) -> tuple[list[str], list[str]]:
    """``task.a.b=v`` / ``agent.a.b=v`` -> (task overrides, agent overrides) without the prefix."""
    task, agent = [], []
    for item in items:
        key = item.split("=", 1)[0]
        if "=" not in item:
            raise CLIError(f"override {item!r} must look like task.<key>=value or agent.<key>=value")
        if key.startswith("task."):
            task.append(item[len("task."):])
        elif key.startswith("agent."):
            agent.append(item[len("agent."):])
        else:
            raise CLIError(f"override {item!r}: the key must start with 'task.' or 'agent.' "
                           "(e.g. agent.num_steps_per_env=8)")
    return task, agent


def check_name(kind: str, name: str) -> None:
    """Unknown task / agent -> CLIError listing the valid names."""
    valid = task_names() if kind == "task" else agent_names()
    if name not in valid:
        raise CLIError(f"unknown {kind} {name!r}; valid {kind}s: {', '.join(valid)}")


def _shipped_cfg(kind: str, name: str | None) -> dict | None:
    """The current ``configs/<kind>s/<name>.yaml``, or None if there is no such config any more."""
    try:
        return load_named(kind, name) if name else None
    except ConfigError:
        return None


def resolve_task_cfg(base: dict | str, overrides: list[str], shipped: str | None = None) -> dict:
    """A task config (a name, or an already resolved dict of a run) with overrides applied. For a run's dict,
    ``shipped`` names its task: an override may then also set a key that was added to that config later."""
    if isinstance(base, str):
        check_name("task", base)
        cfg = load_named("task", base)
        cfg["name"] = base
    else:
        cfg = base
    if not overrides:
        return dict(cfg)
    return apply_overrides(cfg, overrides, source="task config", newer=_shipped_cfg("task", shipped))


def without_step_compile(task_cfg: dict, overrides: list[str]) -> dict:
    """``env.compile_step: false`` unless one of the (prefix-free) task ``overrides`` sets it: for the short runs of
    faultloco-play and faultloco-refine, where compiling the step (15-60 s per process on an H200) costs far more
    than it saves (about 0.9 ms per step at 16,384 envs, docs/benchmarks.md)."""
    if not any(item.split("=", 1)[0] == "env.compile_step" for item in overrides):
        task_cfg.setdefault("env", {})["compile_step"] = False
    return task_cfg


def resolve_agent_cfg(base: dict | str, overrides: list[str], shipped: str | None = None) -> dict:
    """An agent (train_cfg) config by name or dict, with overrides applied; ``shipped`` as for tasks."""
    if isinstance(base, str):
        check_name("agent", base)
        cfg = load_named("agent", base)
    else:
        cfg = base
    if not overrides:
        return dict(cfg)
    return apply_overrides(cfg, overrides, source="agent config", newer=_shipped_cfg("agent", shipped))


def check_num_envs(n: int | None) -> None:
    if n is not None and n <= 0:
        raise CLIError(f"--num-envs must be a positive integer, got {n}")


def default_device() -> str:
    import torch

    return "cuda:0" if torch.cuda.is_available() else "cpu"


def check_device(device: str) -> None:
    """A CUDA device on a machine without CUDA is a clear error instead of a deep Warp failure."""
    import torch

    try:
        dev = torch.device(device)
    except RuntimeError as e:
        raise CLIError(f"--device {device!r}: {e}") from None
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise CLIError(f"--device {device!r} but CUDA is not available here; use --device cpu")


# ---------------------------------------------------------------------------------------------- run dirs
def device_name(device: str) -> str:
    """The card's (or CPU's) name, for result files: "cuda:0" says nothing about which GPU produced a number."""
    import torch

    dev = torch.device(device)
    if dev.type == "cuda":
        return torch.cuda.get_device_name(dev)
    return platform.processor() or platform.machine()


def timestamp() -> str:
    return datetime.datetime.now().strftime("%Y-%m-%d_%H-%M-%S")


def new_run_dir(log_dir: str | Path, task: str, agent: str, run_name: str | None) -> Path:
    """A fresh, not yet existing run directory path (a numeric suffix avoids collisions in the same second)."""
    if run_name is not None and not re.fullmatch(r"[A-Za-z0-9._-]+", run_name):
        raise CLIError(f"--run-name {run_name!r}: use letters, digits, '.', '_' and '-' only")
    stem = f"{timestamp()}_{agent}" + (f"_{run_name}" if run_name else "")
    path = Path(log_dir) / task / stem
    k = 1
    while path.exists():
        path = Path(log_dir) / task / f"{stem}-{k}"
        k += 1
    return path


@dataclass
class RunInfo:
    """What a run directory holds: its resolved configs and run.json."""

    path: Path
    task_cfg: dict
    agent_cfg: dict
    meta: dict

    @property
    def agent(self) -> str:
        return self.meta.get("agent", "agent")

    @property
    def task(self) -> str:
        return self.meta.get("task", self.task_cfg.get("name", "task"))

    def inference_agent_cfg(self) -> dict:
        """The agent config for evaluation and export: training-only device features off, so a run trained
        with the captured (CUDA-only) PPO update can be played or exported on any device."""
        return without_captured_update(self.agent_cfg)


CAPTURED_UPDATE_KEYS = ("cuda_graph_update", "capture_gathers", "pad_gather_rows")  # CUDA-only switches of the PPO update


def without_captured_update(agent_cfg: dict) -> dict:
    """A copy of ``agent_cfg`` with the captured PPO update's switches off (those the config has)."""
    cfg = copy.deepcopy(agent_cfg)
    algorithm = cfg.get("algorithm")
    if isinstance(algorithm, dict):
        for key in CAPTURED_UPDATE_KEYS:
            if key in algorithm:
                algorithm[key] = False
    return cfg


def load_run(path: str | Path) -> RunInfo:
    """Read a run directory; a directory that is not a faultloco run is a CLIError naming what is missing."""
    path = Path(path)
    if not path.is_dir():
        raise CLIError(f"run directory {str(path)!r} does not exist")
    missing = [f for f in RUN_FILES if not (path / f).is_file()]
    if missing:
        raise CLIError(f"{str(path)!r} is not a faultloco run directory (missing {', '.join(missing)})")
    try:
        meta = json.loads((path / "run.json").read_text())
        task_cfg = parse_yaml((path / "resolved_task.yaml").read_text())
        agent_cfg = parse_yaml((path / "resolved_agent.yaml").read_text())
    except (json.JSONDecodeError, yaml.YAMLError) as e:
        raise CLIError(f"{str(path)!r}: unreadable run files ({e})") from None
    if not isinstance(task_cfg, dict) or not isinstance(agent_cfg, dict):
        raise CLIError(f"{str(path)!r}: resolved configs must be mappings")
    return RunInfo(path, task_cfg, agent_cfg, meta)


def list_checkpoints(run: str | Path) -> dict[int, Path]:
    """``{K: path}`` of the ``model_K.pt`` files of a run."""
    out = {}
    for p in Path(run).iterdir():
        m = _CKPT.match(p.name)
        if m and p.is_file():
            out[int(m.group(1))] = p
    return dict(sorted(out.items()))


def find_checkpoint(run: str | Path, checkpoint: int | None) -> Path:
    """model_<checkpoint>.pt, or the latest one; a missing checkpoint is a CLIError listing what exists."""
    ckpts = list_checkpoints(run)
    if not ckpts:
        raise CLIError(f"run {str(run)!r} has no checkpoints (model_<K>.pt)")
    if checkpoint is None:
        return ckpts[max(ckpts)]
    if checkpoint not in ckpts:
        raise CLIError(f"run {str(run)!r} has no checkpoint model_{checkpoint}.pt; available: {sorted(ckpts)}")
    return ckpts[checkpoint]


def read_checkpoint(path: Path) -> dict:
    """Load a checkpoint on CPU; a file that is not an rsl-rl checkpoint is a CLIError."""
    import torch

    try:
        ckpt = torch.load(path, weights_only=False, map_location="cpu")
    except Exception as e:  # noqa: BLE001 - any unpickling failure means "not a checkpoint"
        raise CLIError(f"{str(path)!r} is not a readable checkpoint ({type(e).__name__}: {e})") from None
    if not isinstance(ckpt, dict) or "actor_state_dict" not in ckpt or "iter" not in ckpt:
        raise CLIError(f"{str(path)!r} is not an rsl-rl checkpoint (no actor_state_dict / iter)")
    return ckpt


def load_policy_checkpoint(runner, path: Path, **load_cfg: bool) -> dict:
    """runner.load with a foreign checkpoint (another agent / architecture) turned into a CLIError."""
    cfg = {"actor": True, "critic": True, "optimizer": True, "iteration": True, "rnd": True, "env_state": True}
    cfg.update(load_cfg)
    from faultloco.runners import PolicyOnlyCheckpointError

    try:
        return runner.load(str(path), load_cfg=cfg, map_location=str(runner.device))
    except PolicyOnlyCheckpointError as e:
        raise CLIError(str(e)) from None
    except (ValueError, RuntimeError, KeyError) as e:
        raise CLIError(f"checkpoint {str(path)!r} does not fit this agent config:\n{e}") from None


# ---------------------------------------------------------------------------------------------- writing
def atomic_write_text(path: Path, text: str) -> None:
    """Write via a temp file + rename so an interrupted write never leaves half a file."""
    with replacing(path) as tmp:
        Path(tmp).write_text(text)


def write_json(path: Path, data: Any) -> None:
    atomic_write_text(path, json.dumps(data, indent=2, default=_json_default) + "\n")


def write_yaml(path: Path, data: dict) -> None:
    atomic_write_text(path, yaml.safe_dump(data, sort_keys=False))


def _json_default(obj: Any) -> Any:
    if hasattr(obj, "tolist"):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


# ---------------------------------------------------------------------------------------------- provenance
def git_revision(start: Path | None = None) -> str | None:
    """HEAD commit of the repository holding this package, read from .git (no git process is spawned)."""
    here = Path(start or __file__).resolve()
    for folder in [here, *here.parents]:
        git = folder / ".git"
        if git.is_file():  # worktree / submodule: "gitdir: <path>"
            text = git.read_text().strip()
            if text.startswith("gitdir:"):
                git = (folder / text.split(":", 1)[1].strip()).resolve()
        if not git.is_dir():
            continue
        try:
            head = (git / "HEAD").read_text().strip()
            if not head.startswith("ref:"):
                return head
            ref = head.split(":", 1)[1].strip()
            common = git / "commondir"
            roots = [git] + ([(git / common.read_text().strip()).resolve()] if common.is_file() else [])
            for root in roots:
                if (root / ref).is_file():
                    return (root / ref).read_text().strip()
                packed = root / "packed-refs"
                if packed.is_file():
                    for line in packed.read_text().splitlines():
                        if line.endswith(" " + ref):
                            return line.split()[0]
        except OSError:
            return None
        return None
    return None


def versions() -> dict[str, str]:
    """Versions of the packages a result depends on."""
    from importlib import metadata

    out = {"python": platform.python_version()}
    for pkg in ("faultloco", "torch", "rsl-rl-lib", "mujoco", "mujoco-warp", "warp-lang", "tensordict"):
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            pass
    return out


def command_line(prog: str, argv: list[str] | None) -> str:
    import shlex

    return " ".join([prog] + [shlex.quote(a) for a in (argv if argv is not None else sys.argv[1:])])


# ---------------------------------------------------------------------------------------------- entry
def run_cli(prog: str, fn: Callable[[], int]) -> int:
    """Run a CLI body; user errors become one line on stderr and exit status 2."""
    try:
        return fn()
    except (CLIError, ConfigError) as e:
        print(f"{prog}: error: {e}", file=sys.stderr)
        return 2


def build_env(task_cfg: dict, num_envs: int, device: str):
    """FaultLocoEnv from a resolved task config; config errors the env finds (fault names, sections) -> CLIError."""
    from faultloco.envs.go2_env import FaultLocoEnv

    try:
        return FaultLocoEnv(task_cfg, num_envs, device)
    except (ValueError, KeyError) as e:
        raise CLIError(f"task config rejected by the env: {e}") from None
