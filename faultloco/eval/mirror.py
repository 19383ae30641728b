"""Evaluating (and driving) fault modes a policy never trained on through the Go2's left-right mirror.

A policy trained on LF, LH and LH+RH drives an RF robot by seeing it in the mirror (``faultloco.envs.symmetry``):
its observation is mirrored, so it looks like an LF robot, and the action is mirrored back. Which robots are seen
in the mirror (the *frame*) is decided per step:

- ``label``: by the true fault (the oracle setting, like routing by the fault label): a robot whose fault class is
  not one the policy knows but whose mirror image is;
- ``classifier``: by the MoE's own fault classifier, run on the robot's history both as it is and mirrored
  (deployment: no fault label needed). ``FRAME_RULES`` turns the two outputs into a frame; the default,
  ``side_gate``, mirrors where the one-sided classes (LF, LH) are more probable in the mirror and exceed 0.5 there
  (``results/scripts/probe_mirror_frame.py`` compares the rules; ``docs/results.md``, eleventh session).

The evaluation env holds the policy's own fault classes first, then the mirror-only modes (``extend_fault_set``),
so class labels and the classifier's outputs keep their meaning; ``PolicyClassView`` shows the runner only the
policy's classes, so it builds the model the checkpoint was trained as.
"""

from __future__ import annotations

import copy

import torch
from tensordict import TensorDict

from faultloco.envs.faults import HEALTHY, canonical_name, resolve_fault_set
from faultloco.envs.symmetry import ObservationMirror, class_mirror, mirror_pattern_name

FRAMES = ("off", "label", "classifier")


def _by_confidence(p_raw: torch.Tensor, p_mir: torch.Tensor, side: torch.Tensor) -> torch.Tensor:
    """Mirror where the classifier's top class is more probable in the mirror."""
    return p_mir.amax(-1) > p_raw.amax(-1)


def _by_side(p_raw: torch.Tensor, p_mir: torch.Tensor, side: torch.Tensor) -> torch.Tensor:
    """Mirror where the one-sided classes (LF, LH: those whose mirror image is another fault) are more probable in
    the mirror: the frame in which the robot looks like a trained one-sided fault."""
    return (p_mir * side).sum(-1) > (p_raw * side).sum(-1)


def _by_side_margin(p_raw: torch.Tensor, p_mir: torch.Tensor, side: torch.Tensor, margin: float = 0.5) -> torch.Tensor:
    """``side`` with a margin: mirror only where the one-sided classes are clearly more probable in the mirror, so a
    healthy or LH+RH robot (no one-sided class in either frame) stays as it is instead of flipping frames."""
    return (p_mir * side).sum(-1) > (p_raw * side).sum(-1) + margin


def _by_side_gate(p_raw: torch.Tensor, p_mir: torch.Tensor, side: torch.Tensor, gate: float = 0.5) -> torch.Tensor:
    """``side``, where the mirror also makes a one-sided class likely (> ``gate``): a healthy or LH+RH robot, which
    looks one-sided in neither frame, stays as it is; an RF robot is mirrored as soon as its mirror looks like LF."""
    side_mir = (p_mir * side).sum(-1)
    return (side_mir > (p_raw * side).sum(-1)) & (side_mir > gate)


# classifier-frame rules: (class probabilities as is [N, K], mirrored [N, K], one-sided classes [K]) -> mirror [N]
FRAME_RULES = {"confidence": _by_confidence, "side": _by_side, "side_margin": _by_side_margin,
               "side_gate": _by_side_gate}


def policy_class_names(task_cfg: dict) -> list[str]:
    """Fault classes of the env a run trained in (the healthy class is appended there for random onsets)."""
    faults = task_cfg.get("faults") or {}
    names = [e["pattern"] for e in resolve_fault_set(faults.get("set", "paper"))]
    onset = faults.get("onset") or {}
    if onset.get("mode") == "random" and float(onset.get("probability", 0.5)) > 0 and HEALTHY not in names:
        names.append(HEALTHY)
    return names


def with_mirror_images(classes: list[str]) -> list[str]:
    """The classes followed by the mirror images that are not classes themselves (the default mirrored modes)."""
    out = list(classes)
    for name in classes:
        twin = mirror_pattern_name(name)
        if twin not in out:
            out.append(twin)
    return out


def extend_fault_set(task_cfg: dict, policy_classes: list[str], modes: list[str]) -> tuple[dict, list[str]]:
    """The eval task config with every requested mode the policy lacks appended (weight 0: never sampled, only
    assigned) after the policy's own classes; returns it and the appended names. A mode whose mirror image is not a
    policy class either is a ValueError that names both."""
    entries = resolve_fault_set((task_cfg.get("faults") or {}).get("set", "paper"))
    if HEALTHY in policy_classes and HEALTHY not in [e["pattern"] for e in entries]:
        entries.append({"pattern": HEALTHY, "weight": 0.0, "kind": None})
    kind_of = {e["pattern"]: e["kind"] for e in entries}
    added = []
    for mode in modes:
        canon = canonical_name(mode)
        if canon in policy_classes or canon in added:
            continue
        twin = mirror_pattern_name(canon)
        if twin not in policy_classes:
            raise ValueError(f"fault mode {canon!r} is not in the policy's fault set {policy_classes}, nor is its "
                             f"mirror image {twin!r}")
        entries.append({"pattern": canon, "weight": 0.0, "kind": kind_of.get(twin)})
        added.append(canon)
    cfg = copy.deepcopy(task_cfg)
    cfg.setdefault("faults", {})["set"] = entries
    return cfg, added


class PolicyClassView:
    """The env as the policy knows it: only its first ``num_classes`` fault classes (for building the runner)."""

    def __init__(self, env, num_classes: int) -> None:
        self._env, self._k = env, num_classes

    def __getattr__(self, name: str):
        return getattr(self._env, name)

    @property
    def fault_class_names(self) -> list[str]:
        return self._env.fault_class_names[: self._k]

    @property
    def fault_class_experts(self) -> list[int]:
        return self._env.fault_class_experts[: self._k]

    @property
    def fault_class_failed_joints(self) -> list[list[int]]:
        return self._env.fault_class_failed_joints[: self._k]

    @property
    def num_fault_classes(self) -> int:
        return self._k


class MirroredPolicy:
    """Runs ``policy`` on each robot in its own frame (as is, or mirrored) and returns the robot's actions.

    ``fault_logits(obs)`` gives the classifier's logits over the *env's* classes in the chosen frame (a mirrored
    robot's "LF" is its "RF"), so accuracy is measured against the robot's true fault.
    """

    def __init__(self, policy, env, num_policy_classes: int, frame: str, rule: str = "side_gate") -> None:
        if frame not in FRAMES[1:]:
            raise ValueError(f"mirror frame must be one of {FRAMES[1:]}, got {frame!r}")
        if rule not in FRAME_RULES:
            raise ValueError(f"mirror rule must be one of {sorted(FRAME_RULES)}, got {rule!r}")
        if frame == "classifier" and getattr(policy, "classifier", None) is None:
            raise ValueError("mirror frame 'classifier' needs a policy with a fault classifier (an MoE actor)")
        names = env.fault_class_names
        self.policy, self.frame, self.num_policy_classes, self.rule = policy, frame, num_policy_classes, rule
        self.classifier = getattr(policy, "classifier", None)
        self.mirror_of = class_mirror(names)
        self.mirror = ObservationMirror(env.observations, [m if m >= 0 else c for c, m in enumerate(self.mirror_of)],
                                        env.device)
        dev = env.device
        # the label frame: a class the policy lacks, whose mirror it has
        self._needs_mirror = torch.tensor([c >= num_policy_classes for c in range(len(names))], device=dev)
        # policy class k of a mirrored robot is env class mirror_of[k] (where that class exists)
        twins = [(k, self.mirror_of[k]) for k in range(num_policy_classes) if self.mirror_of[k] >= 0]
        self._twin_src = torch.tensor([k for k, _ in twins], dtype=torch.long, device=dev)
        self._twin_dst = torch.tensor([m for _, m in twins], dtype=torch.long, device=dev)
        self.num_env_classes = len(names)
        # one-sided classes: their mirror image is another class (or none); no_fail and LH+RH are their own
        self.side_modes = torch.tensor([m != c for c, m in enumerate(self.mirror_of)], device=dev)
        self.side_classes = self.side_modes[:num_policy_classes].float()
        self.frame_counts = torch.zeros(2, dtype=torch.long, device=dev)  # [as is, mirrored] robot-steps
        self._last_obs, self._last_frame = None, None

    def __getattr__(self, name: str):
        return getattr(self.policy, name)

    def _frame(self, obs: TensorDict) -> tuple[torch.Tensor, TensorDict, torch.Tensor | None]:
        """This step's robots to mirror (bool [N]), the observation each robot is run on, and (classifier frame)
        the classifier's logits in that frame.

        ``record_rollout`` asks for the logits and then the actions of the same observation, so the decision of the
        last observation is kept rather than computed again (the classifier frame runs the classifier twice)."""
        if obs is self._last_obs:
            return self._last_frame
        mirrored = self.mirror.observations(obs)
        if self.frame == "label":
            rows = self._needs_mirror[obs["fault_class"].long().reshape(-1)]
            logits = None
        else:
            logits_raw = self.policy.fault_logits(obs)
            logits_mir = self.policy.fault_logits(mirrored)
            p_raw, p_mir = (torch.softmax(x.float(), -1) for x in (logits_raw, logits_mir))
            rows = FRAME_RULES[self.rule](p_raw, p_mir, self.side_classes)
            logits = torch.where(rows[:, None], logits_mir, logits_raw)
        self._last_obs, self._last_frame = obs, (rows, self.mirror.select(rows, mirrored, obs), logits)
        return self._last_frame

    def mirrored_rows(self, obs: TensorDict) -> torch.Tensor:
        """Bool [N]: the robots to run in the mirror this step."""
        return self._frame(obs)[0]

    def fault_logits(self, obs: TensorDict) -> torch.Tensor:
        """Logits [N, env classes]: the policy class k of a mirrored robot is the env class ``mirror(k)``."""
        rows, seen, logits = self._frame(obs)
        if logits is None:
            logits = self.policy.fault_logits(seen)
        out = torch.full((logits.shape[0], self.num_env_classes), float("-inf"), device=logits.device,
                         dtype=logits.dtype)
        out[:, : self.num_policy_classes] = logits
        mirrored = torch.full_like(out, float("-inf"))
        mirrored[:, self._twin_dst] = logits[:, self._twin_src]
        return torch.where(rows[:, None], mirrored, out)

    def __call__(self, obs: TensorDict) -> torch.Tensor:
        rows, seen, _ = self._frame(obs)
        self.frame_counts += torch.stack(((~rows).sum(), rows.sum()))
        return self.mirror.actions(self.policy(seen), rows)

__all__ = ["FRAMES", "FRAME_RULES", "MirroredPolicy", "PolicyClassView", "extend_fault_set", "policy_class_names",
           "with_mirror_images"]
