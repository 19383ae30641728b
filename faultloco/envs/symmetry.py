"""The Go2's left-right (sagittal-plane) mirror, for observations, actions and fault patterns.

The Go2's geometry is symmetric about its x-z plane (``robots/go2/go2.xml``: every right body is its left twin with
y negated), so a robot with its right front leg down is the mirror image of one with its left front leg down.
A policy trained on LF and LH faults can therefore drive RF and RH robots through the mirror: mirror what the robot
observes, run the policy, mirror its action back (``faultloco.eval.mirror``). The paper evaluates only the left
modes for this reason (paper.tex, "Under standard bilateral symmetry ..."); the authors' MoE code never mirrors
observations (reference.md §2, "Symmetric modes"), so it cannot drive RF or RH at all.

Every mirror here is a signed permutation of columns, ``y[:, i] = sign[i] * x[:, perm[i]]``:
- vectors (velocity, gravity, acceleration): ``(x, y, z) -> (x, -y, z)``;
- angular velocity (a pseudo-vector): ``(x, y, z) -> (-x, y, -z)``;
- the command ``(vx, vy, wz) -> (vx, -vy, -wz)``;
- joints (type-major, legs FL FR RL RR): FL <-> FR and RL <-> RR, hip (abduction) angles negated; thigh and calf
  axes are the body y axis on both sides, so their angles keep their sign;
- per-foot terms: FL <-> FR, RL <-> RR;
- scanner grids: the point at (x, y) takes the value of the point at (x, -y).
Observation terms are mirrored by name (``TERM_MIRRORS``); a term without an entry is an error that names it.
The joints' identified friction, damping and armature differ a little between sides, so a mirrored robot is the
mirror of the real one to within those differences.
"""

from __future__ import annotations

import weakref
from collections.abc import Callable

import torch
from tensordict import TensorDict

from faultloco.envs.faults import CATALOGUE, JOINT_TYPES, LEGS, canonical_name, get_pattern
from faultloco.envs.observations import pose_scan_points

MIRROR_LEG = {"FL": "FR", "FR": "FL", "RL": "RR", "RR": "RL"}

SignedPerm = tuple[list[int], list[float]]


def leg_mirror() -> SignedPerm:
    """Per-leg terms [4]: FL <-> FR, RL <-> RR."""
    return [LEGS.index(MIRROR_LEG[leg]) for leg in LEGS], [1.0] * len(LEGS)


def joint_mirror(angular: bool) -> SignedPerm:
    """Type-major joint terms [12]; ``angular`` (positions, velocities, actions) negates the hips."""
    perm, sign = [], []
    for jt in JOINT_TYPES:
        for leg in LEGS:
            perm.append(JOINT_TYPES.index(jt) * len(LEGS) + LEGS.index(MIRROR_LEG[leg]))
            sign.append(-1.0 if (angular and jt == "hip") else 1.0)
    return perm, sign


def grid_mirror(points: torch.Tensor) -> SignedPerm:
    """A scanner grid [M, 2]: point i takes the value of the point at (x_i, -y_i)."""
    flipped = points * torch.tensor([1.0, -1.0])
    dist = torch.cdist(flipped.double(), points.double())
    perm = dist.argmin(dim=1)
    if not torch.all(dist.gather(1, perm[:, None]).squeeze(1) < 1e-6):
        raise ValueError("scanner grid is not symmetric about y = 0; it has no left-right mirror")
    return perm.tolist(), [1.0] * len(points)


def _fixed(sign: list[float]) -> Callable[..., SignedPerm]:
    return lambda dim, ctx: (list(range(len(sign))), list(sign))


def _identity(dim: int, ctx: dict) -> SignedPerm:
    return list(range(dim)), [1.0] * dim


def _expert_onehot(dim: int, params: dict) -> SignedPerm:
    """Expert indices are side-free (healthy, one front leg, one rear leg, both rear, both front)."""
    if params.get("index", "expert") != "expert":
        raise ValueError("fault_onehot with index='fault_class' has no left-right mirror (class one-hots are not "
                         "mirrored); use index='expert'")
    return _identity(dim, {})


VECTOR, PSEUDO_VECTOR, COMMAND = [1.0, -1.0, 1.0], [-1.0, 1.0, -1.0], [1.0, -1.0, -1.0]
# term -> (width, context) -> signed permutation of the term's columns. Context: the env's height_scan_points
# and the term's params.
TERM_MIRRORS: dict[str, Callable[[int, dict], SignedPerm]] = {
    "base_lin_vel": _fixed(VECTOR),
    "projected_gravity": _fixed(VECTOR),
    "imu_lin_acc": _fixed(VECTOR),
    "base_ang_vel": _fixed(PSEUDO_VECTOR),
    "commands": _fixed(COMMAND),
    "joint_pos_rel": lambda dim, ctx: joint_mirror(angular=True),
    "joint_vel": lambda dim, ctx: joint_mirror(angular=True),
    "last_action": lambda dim, ctx: joint_mirror(angular=True),
    "joint_health": lambda dim, ctx: joint_mirror(angular=False),
    "kp_scale": lambda dim, ctx: joint_mirror(angular=False),
    "kd_scale": lambda dim, ctx: joint_mirror(angular=False),
    "foot_contact": lambda dim, ctx: leg_mirror(),
    "foot_air_time": lambda dim, ctx: leg_mirror(),
    "foot_contact_time": lambda dim, ctx: leg_mirror(),
    "foot_height_error": lambda dim, ctx: leg_mirror(),
    "height_scan": lambda dim, ctx: grid_mirror(ctx["height_scan_points"]),
    "pose_scan": lambda dim, ctx: grid_mirror(pose_scan_points()),
    "base_height_error": _identity,
    "terrain_pitch": _identity,  # pitch is unchanged by a left-right flip
    "fault_onehot": lambda dim, ctx: _expert_onehot(dim, ctx["params"]),
}
# label terms that are class or expert indices: mirrored through a lookup table, not columns
INDEX_LABELS = ("fault_class", "expert")


def mirror_pattern_name(name: str) -> str:
    """Canonical name of a fault pattern's mirror image (LF -> RF, LH_calf -> RH_calf, LH+RH -> LH+RH)."""
    pattern = get_pattern(name)
    mirrored = {(MIRROR_LEG[leg], jt) for leg, jt in pattern.joints}
    for canon, p in CATALOGUE.items():
        if set(p.joints) == mirrored:
            return canon
    raise ValueError(f"fault pattern {name!r} has no mirror image in the catalogue")  # not reachable for the catalogue


def class_mirror(class_names: list[str]) -> list[int]:
    """Index of every class's mirror image in ``class_names``, or -1 where the mirror is not a class."""
    canon = [canonical_name(n) for n in class_names]
    return [canon.index(m) if (m := mirror_pattern_name(n)) in canon else -1 for n in canon]


class ObservationMirror:
    """Mirrors an env's observation TensorDict (every group) and its actions, row by row where a mask says so.

    Built from the env's observation layout, so it follows any group and history configuration; the class labels
    are mapped through ``class_map`` (class index in the env -> class index seen through the mirror).
    """

    def __init__(self, manager, class_map: list[int], device: torch.device | str,
                 extra: dict[str, SignedPerm | None] | None = None) -> None:
        """``extra``: keys that are not observation groups (e.g. the MoE's recorded rollout decisions) with their
        signed permutation, or None for side-free values."""
        self.device = torch.device(device)
        self.class_map = torch.tensor(class_map, dtype=torch.long, device=self.device)
        ctx = {"height_scan_points": manager.height_scan_points().cpu()}
        self._cols: dict[str, tuple[torch.Tensor, torch.Tensor]] = {}
        self._labels: dict[str, str] = {}
        for name, group in manager.groups.items():
            if group.label in INDEX_LABELS:
                self._labels[name] = group.label
                continue
            perm, sign = [], []
            for label, start, stop in manager.group_layout(name):
                term = label.split("[")[0]
                if term not in TERM_MIRRORS:
                    raise ValueError(
                        f"observation term {term!r} (group {name!r}) has no left-right mirror; register one in "
                        f"faultloco.envs.symmetry.TERM_MIRRORS (known: {sorted(TERM_MIRRORS)})"
                    )
                p, s = TERM_MIRRORS[term](stop - start, {**ctx, "params": manager.term_params(term)})
                if len(p) != stop - start:
                    raise ValueError(f"mirror of {term!r} has {len(p)} columns but the term has {stop - start}")
                perm += [start + i for i in p]
                sign += s
            self._cols[name] = (torch.tensor(perm, dtype=torch.long, device=self.device),
                                torch.tensor(sign, device=self.device))
        self._identity: set[str] = set()
        for key, sp in (extra or {}).items():
            if sp is None:
                self._identity.add(key)
            else:
                self._cols[key] = (torch.tensor(sp[0], dtype=torch.long, device=self.device),
                                   torch.tensor(sp[1], device=self.device))
        perm, sign = joint_mirror(angular=True)
        self._actions = (torch.tensor(perm, device=self.device), torch.tensor(sign, device=self.device))

    def columns(self, group: str) -> SignedPerm:
        """The signed column permutation of a vector group (for controllers that mirror outside torch)."""
        perm, sign = self._cols[group]
        return perm.tolist(), sign.tolist()

    def observations(self, obs: TensorDict, mask: torch.Tensor | None = None) -> TensorDict:
        """``obs`` with the rows in ``mask`` (bool [N]; None = every row) replaced by their mirror images."""
        out = {}
        for key in obs.keys():
            x = obs[key]
            if key in self._identity:
                out[key] = x
            elif key in self._labels:
                out[key] = self.class_map[x.long()].to(x.dtype) if self._labels[key] == "fault_class" else x
            elif key in self._cols:
                perm, sign = self._cols[key]
                out[key] = x[:, perm] * sign.to(x.dtype)
            else:
                raise KeyError(f"observation group {key!r} is not in the env's layout")
        mirrored = TensorDict(out, batch_size=obs.batch_size, device=obs.device)
        return mirrored if mask is None else self.select(mask, mirrored, obs)

    @staticmethod
    def select(mask: torch.Tensor, mirrored: TensorDict, obs: TensorDict) -> TensorDict:
        """Per row, ``mirrored`` where ``mask`` (bool [N]) is set and ``obs`` elsewhere."""
        out = {k: torch.where(mask.reshape(mask.shape + (1,) * (obs[k].dim() - 1)), mirrored[k], obs[k])
               for k in obs.keys()}
        return TensorDict(out, batch_size=obs.batch_size, device=obs.device)

    def actions(self, actions: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
        """Actions [N, 12] with the rows in ``mask`` (None = every row) mirrored (the policy's mirrored-frame
        action -> the robot's)."""
        perm, sign = self._actions
        mirrored = actions[:, perm] * sign.to(actions.dtype)
        return mirrored if mask is None else torch.where(mask[:, None], mirrored, actions)


_AUGMENTATION_MIRRORS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()  # env -> its ObservationMirror


def mirror_augmentation(env, obs: TensorDict | None = None, actions: torch.Tensor | None = None):
    """rsl-rl's ``symmetry_cfg.data_augmentation_func``: ``[original; mirrored]`` observations and actions.

    For ``algorithm.symmetry_cfg: {use_data_augmentation: true, data_augmentation_func:
    "faultloco.envs.symmetry:mirror_augmentation"}``. The mirror of a sample must be a sample the task can produce,
    so the fault set must hold every class's mirror image (``faults.set=mirrored``); a set that does not is an
    error naming what is missing.
    """
    mirror = _AUGMENTATION_MIRRORS.get(env)
    if mirror is None:
        from faultloco.modules.moe import RECORD_EXPERT_KEY, RECORD_VEL_KEY

        names = env.fault_class_names
        class_map = class_mirror(names)
        missing = [mirror_pattern_name(n) for n, m in zip(names, class_map) if m < 0]
        if missing:
            raise ValueError(f"mirror augmentation: the fault set {names} lacks the mirror images {missing}; its "
                             "mirrored samples would have no label (use faults.set=mirrored, or add them)")
        vec = (list(range(3)), VECTOR)
        mirror = ObservationMirror(env.observations, class_map, env.device,
                                   extra={RECORD_EXPERT_KEY: None, RECORD_VEL_KEY: vec})
        _AUGMENTATION_MIRRORS[env] = mirror
    out_obs = None if obs is None else torch.cat([obs, mirror.observations(obs)], dim=0)
    out_act = None if actions is None else torch.cat([actions, mirror.actions(actions)], dim=0)
    return out_obs, out_act

__all__ = ["MIRROR_LEG", "TERM_MIRRORS", "ObservationMirror", "class_mirror", "grid_mirror", "joint_mirror",
           "leg_mirror", "mirror_augmentation", "mirror_pattern_name"]
