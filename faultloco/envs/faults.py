"""Actuator faults: a catalogue of named patterns, per-env sampling, onset, and actuator multipliers.

Joint order is type-major (docs/architecture.md): index = joint_type * 4 + leg, legs FL, FR, RL, RR,
joint types hip, thigh, calf. Pattern names follow the paper (LF, RF, LH, RH = code FL, FR, RL, RR);
the code-style names and the reference's 30 fault-type names are accepted as aliases.

Kinds of fault (reference.md §2 is "zero_torque"; the other two are extensions):
- ``zero_torque``: Kp = Kd = 0, the joint is passive and keeps its engine friction/damping/armature.
- ``locked``: the joint is held at its position at onset by a stiff brake (high PD gains toward the
  onset position with a raised torque limit; gains from config).
- ``weak``: the motor torque is scaled by a factor f drawn per episode. Kp, Kd and the torque limit
  are all multiplied by f, which scales the clipped DC-motor torque exactly by f (the clip is
  proportional to the saturation torque), so the env needs no extra kernel input.

Onset: ``reset`` (fault active from the first physics step, the paper) or ``random`` (per env a
step drawn in [min_s, max_s]; before it the robot is healthy and every label says healthy).

Step contract: call ``step(episode_length, joint_pos)`` once per policy step with the number of steps
completed since reset, before the actuator parameters for the next physics are written. A fault with
onset step ``k`` turns on (labels and multipliers) in the first call with ``episode_length >= k``, and
its lock position is ``joint_pos`` of that call; physics after that call sees it. Onset 0 is applied by
``reset`` itself, so the fault acts from the first physics step (the paper).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import torch
import yaml

from faultloco.config import merge_defaults as _merge
from faultloco.envs.inplace import masked_assign
from faultloco.envs.saved_state import load_tensor_state, tensor_state
from faultloco.envs.step_random import StepRandom

LEGS = ("FL", "FR", "RL", "RR")
JOINT_TYPES = ("hip", "thigh", "calf")
NUM_LEGS = 4
NUM_JOINTS = 12
PAPER_LEG = {"FL": "LF", "FR": "RF", "RL": "LH", "RR": "RH"}
CODE_LEG = {v: k for k, v in PAPER_LEG.items()}
FRONT_LEGS = ("FL", "FR")
REAR_LEGS = ("RL", "RR")

EXPERT_NAMES = ("healthy", "front_leg", "rear_leg", "rear_pair", "front_pair")
FAULT_KINDS = ("zero_torque", "locked", "weak")
HEALTHY = "no_fail"

# Joint subsets of one leg, by suffix; "" = the whole leg.
_LEG_SUBSETS = {
    "": ("hip", "thigh", "calf"),
    "_hip": ("hip",),
    "_thigh": ("thigh",),
    "_calf": ("calf",),
    "_hip_thigh": ("hip", "thigh"),
    "_hip_calf": ("hip", "calf"),
    "_thigh_calf": ("thigh", "calf"),
}

# The reference's 30 fault types in their index order (reference.md §2), as catalogue names.
REFERENCE_FAULT_TYPES = (
    [HEALTHY, "LH+RH"]
    + [f"{PAPER_LEG[leg]}_thigh_calf" for leg in LEGS]
    + [f"{PAPER_LEG[leg]}_hip" for leg in LEGS]
    + [f"{PAPER_LEG[leg]}_thigh" for leg in LEGS]
    + [f"{PAPER_LEG[leg]}_calf" for leg in LEGS]
    + [f"{PAPER_LEG[leg]}_hip_thigh" for leg in LEGS]
    + [f"{PAPER_LEG[leg]}_hip_calf" for leg in LEGS]
    + [PAPER_LEG[leg] for leg in LEGS]
)

DEFAULT_JOINT_POS = (0.0,) * 4 + (0.9,) * 4 + (-1.8,) * 4  # type-major, reference.md §1

_DEFAULTS = {
    "set": "paper",
    "kind": "zero_torque",
    "locked": {"kp": 200.0, "kd": 5.0, "torque_limit": 200.0},
    "weak": {"range": [0.2, 0.6]},
    "onset": {"mode": "reset", "min_s": 1.0, "max_s": 16.0, "probability": 0.5},
    "resample_on_reset": True,
    "num_experts": 1,
}

FAULT_SET_DIR = Path(__file__).resolve().parents[2] / "configs" / "tasks" / "faults"


def joint_index(leg: str, joint_type: str) -> int:
    """Type-major index of one joint (the order of observations and actions)."""
    return JOINT_TYPES.index(joint_type) * NUM_LEGS + LEGS.index(leg)


@dataclass(frozen=True)
class FaultPattern:
    """A set of failed joints, given as (code leg, joint type) pairs."""

    name: str
    joints: tuple[tuple[str, str], ...]

    @property
    def mask(self) -> tuple[bool, ...]:
        """12 flags, type-major, True where the joint has failed."""
        failed = {joint_index(leg, jt) for leg, jt in self.joints}
        return tuple(j in failed for j in range(NUM_JOINTS))

    @property
    def legs_down(self) -> tuple[str, ...]:
        """Legs with at least one failed joint (a leg is down if any of its joints fails)."""
        return tuple(leg for leg in LEGS if any(leg == lg for lg, _ in self.joints))

    @property
    def expert(self) -> int:
        """Expert index: 0 healthy, 1 one front leg, 2 one rear leg, 3 both rear, 4 both front."""
        legs = set(self.legs_down)
        if not legs:
            return 0
        if len(legs) == 1:
            return 1 if legs <= set(FRONT_LEGS) else 2
        if legs == set(REAR_LEGS):
            return 3
        if legs == set(FRONT_LEGS):
            return 4
        raise ValueError(f"fault pattern {self.name!r}: legs {sorted(legs)} have no expert")


def _build_catalogue() -> dict[str, FaultPattern]:
    """Every supported pattern, by canonical (paper-style) name."""
    cat = {HEALTHY: FaultPattern(HEALTHY, ())}
    for leg in LEGS:
        for suffix, types in _LEG_SUBSETS.items():
            name = PAPER_LEG[leg] + suffix
            cat[name] = FaultPattern(name, tuple((leg, jt) for jt in types))
    for pair, legs in (("LH+RH", REAR_LEGS), ("LF+RF", FRONT_LEGS)):
        cat[pair] = FaultPattern(pair, tuple((leg, jt) for leg in legs for jt in JOINT_TYPES))
    return cat


def _build_aliases(catalogue: dict[str, FaultPattern]) -> dict[str, str]:
    """Lower-case alias -> canonical name: code leg names, '_all', reversed pairs, reference names."""
    alias = {name.lower(): name for name in catalogue}
    for extra in ("healthy", "all_fine", "none", "nofail"):
        alias[extra] = HEALTHY
    for leg in LEGS:
        p = PAPER_LEG[leg]
        for suffix in _LEG_SUBSETS:
            alias[(leg + suffix).lower()] = p + suffix
            ref = (suffix[1:] if suffix else "all") + "_failed"
            alias[f"{leg.lower()}_{ref}"] = p + suffix
        alias[f"{p}_all".lower()] = p
        alias[f"{leg}_all".lower()] = p
    for canon, (a, b) in (("LH+RH", ("RL", "RR")), ("LF+RF", ("FL", "FR"))):
        for x, y in ((a, b), (b, a)):
            alias[f"{x}+{y}".lower()] = canon
            alias[f"{PAPER_LEG[x]}+{PAPER_LEG[y]}".lower()] = canon
        alias[f"{a.lower()}_{b.lower()}_all_failed"] = canon
    return alias


CATALOGUE: dict[str, FaultPattern] = _build_catalogue()
_ALIASES: dict[str, str] = _build_aliases(CATALOGUE)


def canonical_name(name: str) -> str:
    """Canonical catalogue name of a pattern name or alias; ValueError listing the valid names."""
    canon = _ALIASES.get(str(name).strip().lower())
    if canon is None:
        raise ValueError(
            f"unknown fault pattern {name!r}; valid patterns: {', '.join(CATALOGUE)} "
            "(code-style leg names FL/FR/RL/RR, '<leg>_all', 'RL+RR', 'FL+FR' and the reference's "
            "'<leg>_<joints>_failed' names are accepted as aliases)"
        )
    return canon


def get_pattern(name: str) -> FaultPattern:
    """The catalogue pattern for a name or alias."""
    return CATALOGUE[canonical_name(name)]


def load_fault_set(name_or_path: str | Path) -> list[dict]:
    """Entries of a fault-set file: a name in configs/tasks/faults/ or a path to a YAML file."""
    path = Path(name_or_path)
    if path.suffix not in (".yaml", ".yml"):
        path = FAULT_SET_DIR / f"{name_or_path}.yaml"
    if not path.is_file():
        known = sorted(p.stem for p in FAULT_SET_DIR.glob("*.yaml"))
        raise ValueError(f"fault set {name_or_path!r} not found ({path}); known sets: {', '.join(known)}")
    with open(path) as f:
        data = yaml.safe_load(f) or {}
    if set(data) != {"faults"} or set(data["faults"] or {}) != {"set"}:
        raise ValueError(f"{path}: a fault-set file holds exactly 'faults: {{set: [...]}}'")
    return data["faults"]["set"]


def resolve_fault_set(spec: str | list) -> list[dict]:
    """Normalised set entries [{pattern (canonical), weight, kind or None}] from a name or a list."""
    entries = load_fault_set(spec) if isinstance(spec, (str, Path)) else spec
    if not entries:
        raise ValueError("empty fault set")
    out, seen = [], set()
    for e in entries:
        if isinstance(e, str):
            e = {"pattern": e}
        unknown = set(e) - {"pattern", "weight", "kind"}
        if unknown or "pattern" not in e:
            raise ValueError(f"fault-set entry {e}: keys are pattern, weight (default 1), kind (optional)")
        name = canonical_name(e["pattern"])
        if name in seen:
            raise ValueError(f"fault pattern {name!r} appears twice in the fault set")
        seen.add(name)
        weight = float(e.get("weight", 1.0))
        if weight < 0:
            raise ValueError(f"fault pattern {name!r}: negative weight {weight}")
        kind = e.get("kind")
        if kind is not None and kind not in FAULT_KINDS:
            raise ValueError(f"fault pattern {name!r}: unknown kind {kind!r}; valid: {', '.join(FAULT_KINDS)}")
        out.append({"pattern": name, "weight": weight, "kind": kind})
    if sum(e["weight"] for e in out) <= 0:
        raise ValueError("fault-set weights sum to zero")
    return out


def _cdf(weights: list[float]) -> list[float]:
    """Cumulative shares, exactly 1.0 from the last positive weight on (so u < 1 never passes it)."""
    total, acc, out = sum(weights), 0.0, []
    last = max(i for i, w in enumerate(weights) if w > 0)
    for i, w in enumerate(weights):
        acc += w
        out.append(1.0 if i >= last else acc / total)
    return out


class FaultManager:
    """Samples a fault pattern per env, applies its onset and exposes labels and actuator multipliers.

    All outputs are tensors allocated once and updated in place, so the env (and StepState) may keep
    references to them. Class label = index of the pattern in the active fault set.
    """

    def __init__(
        self,
        cfg: dict | None,
        num_envs: int,
        device: torch.device | str,
        generator: torch.Generator | StepRandom,
        step_dt: float = 0.02,
        default_joint_pos: torch.Tensor | None = None,
    ):
        self.cfg = _merge(_DEFAULTS, cfg, "faults")
        self.num_envs = num_envs
        self.device = torch.device(device)
        self.random = StepRandom.wrap(generator, device)
        self.step_dt = float(step_dt)
        self._init_onset()
        self._init_tables(resolve_fault_set(self.cfg["set"]))
        self._init_buffers(default_joint_pos)
        self._fixed_class: int | None = None
        self.reset(torch.ones(num_envs, dtype=torch.bool, device=self.device))

    # ---------------------------------------------------------------- construction
    def _init_onset(self) -> None:
        """Onset mode and its step range (policy steps, inclusive)."""
        onset = self.cfg["onset"]
        if onset["mode"] not in ("reset", "random"):
            raise ValueError(f"faults.onset.mode must be 'reset' or 'random', got {onset['mode']!r}")
        self.random_onset = onset["mode"] == "random" and float(onset["probability"]) > 0
        self.onset_probability = float(onset["probability"]) if self.random_onset else 0.0
        self.onset_min_step = max(0, round(float(onset["min_s"]) / self.step_dt))
        self.onset_max_step = max(self.onset_min_step, round(float(onset["max_s"]) / self.step_dt))
        if self.cfg["kind"] not in FAULT_KINDS:
            raise ValueError(f"faults.kind {self.cfg['kind']!r} unknown; valid: {', '.join(FAULT_KINDS)}")
        lo, hi = (float(x) for x in self.cfg["weak"]["range"])
        if not 0 <= lo <= hi:
            raise ValueError(f"faults.weak.range must satisfy 0 <= lo <= hi, got {[lo, hi]}")
        self.weak_range = (lo, hi)

    def _init_tables(self, entries: list[dict]) -> None:
        """Per-class tables (mask, expert, kind, weight) of the active set."""
        if self.random_onset and HEALTHY not in [e["pattern"] for e in entries]:
            # A mid-episode onset needs a healthy label for the time before it: add it as the last
            # class with weight 0, so the classes of the configured set keep their indices.
            entries = entries + [{"pattern": HEALTHY, "weight": 0.0, "kind": None}]
        self.class_names = [e["pattern"] for e in entries]
        pats = [CATALOGUE[n] for n in self.class_names]
        kinds = [e["kind"] or self.cfg["kind"] for e in entries]
        self.class_kinds = kinds
        dev = self.device
        weights = [e["weight"] for e in entries]
        self.class_weights = torch.tensor([w / sum(weights) for w in weights], dtype=torch.float, device=dev)
        self._class_cdf = torch.tensor(_cdf(weights), dtype=torch.float, device=dev)
        self.class_masks = torch.tensor([p.mask for p in pats], dtype=torch.bool, device=dev)
        self.class_experts = torch.tensor([p.expert for p in pats], dtype=torch.long, device=dev)
        self.class_kind_ids = torch.tensor([FAULT_KINDS.index(k) for k in kinds], dtype=torch.long, device=dev)
        self.healthy_class = self.class_names.index(HEALTHY) if HEALTHY in self.class_names else -1
        self._num_experts = max(int(self.cfg["num_experts"]), max(p.expert for p in pats) + 1)
        self.uses_weak = "weak" in [k for k, p in zip(kinds, pats) if p.joints]

    def _init_buffers(self, default_joint_pos: torch.Tensor | None) -> None:
        """State and output tensors, allocated once."""
        n, dev = self.num_envs, self.device
        if default_joint_pos is None:
            default_joint_pos = torch.tensor(DEFAULT_JOINT_POS)
        self.default_joint_pos = torch.as_tensor(default_joint_pos, dtype=torch.float, device=dev).expand(n, NUM_JOINTS)
        # state
        self.pattern = torch.zeros(n, dtype=torch.long, device=dev)
        self.onset_step = torch.zeros(n, dtype=torch.long, device=dev)
        self.started = torch.zeros(n, dtype=torch.bool, device=dev)
        self.lock_pos = self.default_joint_pos.clone()
        self.weak_factor = torch.ones(n, device=dev)
        # outputs
        self.fault_class = torch.zeros(n, dtype=torch.long, device=dev)
        self.expert = torch.zeros(n, dtype=torch.long, device=dev)
        self.episode_expert = torch.zeros(n, dtype=torch.long, device=dev)
        self.joint_health = torch.ones(n, NUM_JOINTS, device=dev)
        self.leg_ok = torch.ones(n, NUM_LEGS, dtype=torch.bool, device=dev)
        self.num_legs_down = torch.zeros(n, dtype=torch.long, device=dev)
        self.kp_mult = torch.ones(n, NUM_JOINTS, device=dev)
        self.kd_mult = torch.ones(n, NUM_JOINTS, device=dev)
        self.torque_mult = torch.ones(n, NUM_JOINTS, device=dev)
        self.lock_mask = torch.zeros(n, NUM_JOINTS, dtype=torch.bool, device=dev)

    # ---------------------------------------------------------------- properties
    @property
    def num_experts(self) -> int:
        """Max expert index in the set + 1, at least faults.num_experts."""
        return self._num_experts

    @property
    def num_fault_classes(self) -> int:
        """Number of classifier classes (the set's patterns)."""
        return len(self.class_names)

    @property
    def expert_names(self) -> list[str]:
        """Names of the expert indices 0 .. num_experts-1."""
        return list(EXPERT_NAMES[: self._num_experts])

    @property
    def expert_scheduled(self) -> torch.Tensor:
        """Alias of ``episode_expert``: expert of the sampled pattern, also before its onset."""
        return self.episode_expert

    @property
    def lock_kp(self) -> float:
        """Brake stiffness of locked joints (Nm/rad)."""
        return float(self.cfg["locked"]["kp"])

    @property
    def lock_kd(self) -> float:
        """Brake damping of locked joints (Nm s/rad)."""
        return float(self.cfg["locked"]["kd"])

    @property
    def lock_torque_limit(self) -> float:
        """Torque limit of the brake on locked joints (Nm)."""
        return float(self.cfg["locked"]["torque_limit"])

    # ---------------------------------------------------------------- sampling
    def _sample_classes(self) -> torch.Tensor:
        """A class per env from the set weights (all envs; the caller masks).

        Inverse-CDF sampling: torch.multinomial checks its input with a host sync.
        """
        u = self.random.rand(self.num_envs)
        cls = torch.searchsorted(self._class_cdf, u, right=True)
        if self._fixed_class is not None:
            cls = torch.full_like(cls, self._fixed_class)
        return cls

    def _sample_onset(self, pattern: torch.Tensor) -> torch.Tensor:
        """Onset step per env: 0, or with onset probability uniform in [min, max] steps."""
        if not self.random_onset:
            return torch.zeros(self.num_envs, dtype=torch.long, device=self.device)
        late = self.random.rand(self.num_envs) < self.onset_probability
        step = self.random.randint(self.onset_min_step, self.onset_max_step + 1, (self.num_envs,))
        faulty = self.class_masks[pattern].any(dim=1)
        return torch.where(late & faulty, step, torch.zeros_like(step))

    def _sample_weak(self) -> torch.Tensor:
        """Weak-motor torque factor per env, U(range)."""
        if not self.uses_weak:
            return torch.ones(self.num_envs, device=self.device)
        lo, hi = self.weak_range
        return lo + (hi - lo) * self.random.rand(self.num_envs)

    # ---------------------------------------------------------------- per-episode / per-step
    def reset(self, mask: torch.Tensor, joint_pos: torch.Tensor | None = None) -> None:
        """New episode for masked envs: (re)sample the fault, its onset and weak factor.

        joint_pos [N,12] (type-major) is the reset pose, used as lock position of faults active from
        the start; by default the default joint pose (the reference resets joints exactly to it).
        """
        mask = mask.to(self.device)
        if self.cfg["resample_on_reset"] or self._fixed_class is not None:
            masked_assign(self.pattern, mask, self._sample_classes())
        onset = self._sample_onset(self.pattern)
        masked_assign(self.onset_step, mask, onset)
        masked_assign(self.weak_factor, mask, self._sample_weak())
        now = mask & (self.onset_step == 0)
        masked_assign(self.started, mask, now)
        pose = self.default_joint_pos if joint_pos is None else joint_pos
        masked_assign(self.lock_pos, now[:, None], pose)
        self._refresh()

    def step(self, episode_length: torch.Tensor, joint_pos: torch.Tensor) -> torch.Tensor:
        """Activate faults whose onset step has come; lock positions = joint_pos now. Returns the onset mask."""
        newly = (~self.started) & (episode_length.to(self.device) >= self.onset_step)
        masked_assign(self.lock_pos, newly[:, None], joint_pos)
        self.started |= newly
        self._refresh()
        return newly

    def _refresh(self) -> None:
        """Recompute labels and actuator multipliers from pattern, onset state and kind."""
        failed = self.class_masks[self.pattern] & self.started[:, None]
        kind = self.class_kind_ids[self.pattern][:, None]
        passive = failed & (kind != FAULT_KINDS.index("weak"))
        weak = failed & (kind == FAULT_KINDS.index("weak"))
        weak_mult = torch.where(weak, self.weak_factor[:, None], 1.0)
        self.joint_health.copy_(~failed)  # copy_ casts to float: no separate conversion kernel
        self.kp_mult.copy_(torch.where(passive, 0.0, weak_mult))
        self.kd_mult.copy_(self.kp_mult)
        self.torque_mult.copy_(weak_mult)
        self.lock_mask.copy_(failed & (kind == FAULT_KINDS.index("locked")))
        self.leg_ok.copy_((~failed).view(-1, len(JOINT_TYPES), NUM_LEGS).all(dim=1))
        self.num_legs_down.copy_((~self.leg_ok).sum(dim=1))
        self.episode_expert.copy_(self.class_experts[self.pattern])
        self.expert.copy_(torch.where(self.started, self.episode_expert, 0))  # scalars: no fill kernels
        self.fault_class.copy_(torch.where(self.started, self.pattern, max(self.healthy_class, 0)))

    # ---------------------------------------------------------------- env helpers
    def apply_actuator(
        self, kp: torch.Tensor, kd: torch.Tensor, target: torch.Tensor, torque_limit: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """Effective (kp, kd, target, torque_limit) [N,12] from the randomised healthy ones.

        Zero-torque joints get zero gains, weak ones gains and limit scaled by their factor (= torque
        scaled by it), locked ones the brake gains and limit toward lock_pos.
        """
        lock = self.lock_mask
        kp = torch.where(lock, self.lock_kp, kp * self.kp_mult)
        kd = torch.where(lock, self.lock_kd, kd * self.kd_mult)
        target = torch.where(lock, self.lock_pos, target)
        torque_limit = torch.where(lock, self.lock_torque_limit, torque_limit * self.torque_mult)
        return kp, kd, target, torque_limit

    def fix_pattern(self, name: str | None) -> None:
        """Evaluation: every later reset uses this pattern (a name in the set); None restores sampling."""
        if name is None:
            self._fixed_class = None
            return
        canon = canonical_name(name)
        if canon not in self.class_names:
            raise ValueError(f"fault pattern {canon!r} is not in the active set {self.class_names}")
        self._fixed_class = self.class_names.index(canon)

    _STATE = ("pattern", "onset_step", "started", "lock_pos", "weak_factor")

    def get_state(self) -> dict[str, torch.Tensor]:
        """Per-env fault state, for exact resume."""
        return tensor_state(self, self._STATE)

    def set_state(self, state: dict[str, torch.Tensor]) -> None:
        """Restore get_state() output and recompute the outputs."""
        load_tensor_state(self, self._STATE, state)
        self._refresh()
