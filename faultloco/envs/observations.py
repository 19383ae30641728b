"""Observation terms and the manager that assembles rsl-rl observation groups (docs/observations.md).

A term is `term(s: StepState, **params) -> Tensor[N, D]` (clean, SI units), registered with `@obs_term`.
Label terms (`@label_term`) may return other shapes/dtypes (e.g. int64 [N]); they only form label groups.
The manager concatenates terms into blocks (optionally with a FIFO history), blocks into groups, and adds
per-term Gaussian noise plus a per-episode bias to the groups marked `noise: true`.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable
from dataclasses import dataclass

import torch
from tensordict import TensorDict

from faultloco.envs.inplace import masked_assign
from faultloco.envs.math import terrain_pitch as _terrain_pitch
from faultloco.envs.state import StepState
from faultloco.envs.step_random import StepRandom

ObsFn = Callable[..., torch.Tensor]
OBS_TERMS: dict[str, ObsFn] = {}
LABEL_TERMS: dict[str, ObsFn] = {}


def obs_term(fn: ObsFn) -> ObsFn:
    """Register an [N, D] float observation term under its own name."""
    OBS_TERMS[fn.__name__] = fn
    return fn


def label_term(fn: ObsFn) -> ObsFn:
    """Register a label-only term (any shape or dtype; never noisy, never in a block)."""
    LABEL_TERMS[fn.__name__] = fn
    return fn


# ---------------------------------------------------------------- scanner grids


def grid_points(size: tuple[float, float], resolution: float) -> torch.Tensor:
    """Points [M, 2] of a centred size_x x size_y grid, base-yaw frame, x fastest, back (-x) to front, -y to +y."""
    nx, ny = (int(round(extent / resolution)) + 1 for extent in size)
    xs = torch.linspace(-size[0] / 2, size[0] / 2, nx)
    ys = torch.linspace(-size[1] / 2, size[1] / 2, ny)
    gx, gy = torch.meshgrid(xs, ys, indexing="xy")  # [ny, nx]: row-major flatten keeps x fastest
    return torch.stack((gx, gy), dim=-1).reshape(-1, 2)


def height_scan_points(size: tuple[float, float] = (1.2, 1.2), resolution: float = 0.1) -> torch.Tensor:
    """The policy's heightmap grid (13 x 13 = 169 points by default); the env samples `height_scan_h` on it."""
    return grid_points(tuple(size), resolution)


def pose_scan_points() -> torch.Tensor:
    """The 4 x 4 pose-scan grid (0.6 m at 0.2 m) behind `pose_scan_h`, used by rewards and the critic."""
    return grid_points((0.6, 0.6), 0.2)


def foot_scan_points() -> torch.Tensor:
    """The 3 x 3 grid (0.1 m at 0.05 m) under each foot whose mean is `foot_terrain_h`, as the reference's foot
    scanners: one point would read a step edge as all or nothing."""
    return grid_points((0.1, 0.1), 0.05)


def _scan_relative(base_z: torch.Tensor, hit_z: torch.Tensor, offset: float, clip: float) -> torch.Tensor:
    """base_z - hit_z - offset with nan -> 0, +-inf -> +-clip, clipped to ±clip (reference §3 heightmap)."""
    x = base_z[:, None] - hit_z - offset
    return torch.nan_to_num(x, nan=0.0, posinf=clip, neginf=-clip).clamp(-clip, clip)


# ---------------------------------------------------------------- proprioceptive terms


@obs_term
def base_lin_vel(s: StepState) -> torch.Tensor:
    """True base linear velocity, body frame (the slot the velocity estimator fills at deployment)."""
    return s.base_lin_vel_b


@obs_term
def base_ang_vel(s: StepState) -> torch.Tensor:
    """Base angular velocity, body frame."""
    return s.base_ang_vel_b


@obs_term
def projected_gravity(s: StepState) -> torch.Tensor:
    """Unit gravity in the body frame."""
    return s.projected_gravity_b


@obs_term
def imu_lin_acc(s: StepState) -> torch.Tensor:
    """Accelerometer specific force (the estimator's stand-in for base velocity)."""
    return s.imu_lin_acc_b


@obs_term
def commands(s: StepState) -> torch.Tensor:
    """Velocity command (vx, vy, wz), body frame."""
    return s.commands


@obs_term
def joint_pos_rel(s: StepState) -> torch.Tensor:
    """Joint position minus the default pose, type-major."""
    return s.joint_pos - s.default_joint_pos


@obs_term
def joint_vel(s: StepState) -> torch.Tensor:
    """Joint velocity, type-major."""
    return s.joint_vel


@obs_term
def last_action(s: StepState) -> torch.Tensor:
    """The clipped, unfiltered action applied in the step that produced this state."""
    return s.actions


@obs_term
def height_scan(s: StepState, offset: float = 0.5, clip: float = 1.0) -> torch.Tensor:
    """Heightmap [N, M]: base_z - terrain_h - 0.5 per grid point, clipped to ±1 (0 on flat ground at 0.5 m)."""
    return _scan_relative(s.base_pos_w[:, 2], s.height_scan_h, offset, clip)


# ---------------------------------------------------------------- privileged terms


@obs_term
def joint_health(s: StepState) -> torch.Tensor:
    """1 healthy / 0 failed per joint, type-major."""
    return s.joint_health


@obs_term
def kp_scale(s: StepState) -> torch.Tensor:
    """Kp / Kp_nominal per joint (0 for failed joints)."""
    return s.kp_scale


@obs_term
def kd_scale(s: StepState) -> torch.Tensor:
    """Kd / Kd_nominal per joint (0 for failed joints)."""
    return s.kd_scale


@obs_term
def base_height_error(s: StepState, target: float = 0.30) -> torch.Tensor:
    """|target + mean pose-scan height - base_z| [N, 1]: the error track_height_exp rewards."""
    return (target + s.pose_scan_h.mean(-1, keepdim=True) - s.base_pos_w[:, 2:3]).abs()


@obs_term
def terrain_pitch(s: StepState) -> torch.Tensor:
    """Terrain pitch from the pose scan [N, 1] (the pitch target of track_orientation_l2)."""
    return _terrain_pitch(s.pose_scan_h)[:, None]


@obs_term
def foot_contact(s: StepState) -> torch.Tensor:
    """Foot contact as 0/1 floats [N, 4]."""
    return s.foot_contact.to(s.base_pos_w.dtype)


@obs_term
def foot_air_time(s: StepState, max_time: float = 1.0) -> torch.Tensor:
    """Current air time clipped at 1 s, zero for failed legs."""
    return s.foot_air_time.clamp(max=max_time) * s.leg_ok


@obs_term
def foot_contact_time(s: StepState, max_time: float = 1.0) -> torch.Tensor:
    """Current contact time clipped at 1 s, zero for failed legs."""
    return s.foot_contact_time.clamp(max=max_time) * s.leg_ok


@obs_term
def foot_height_error(s: StepState, target: float = 0.05) -> torch.Tensor:
    """|target + terrain_h - foot_z| per foot, zero for failed legs (the clearance reward's error)."""
    return (target + s.foot_terrain_h - s.foot_pos_w[..., 2]).abs() * s.leg_ok


@obs_term
def pose_scan(s: StepState, offset: float = 0.5, clip: float = 1.0) -> torch.Tensor:
    """4 x 4 terrain scan under the base [N, 16], relative to the base like height_scan."""
    return _scan_relative(s.base_pos_w[:, 2], s.pose_scan_h, offset, clip)


@obs_term
def fault_onehot(s: StepState, num_classes: int = 4, index: str = "expert") -> torch.Tensor:
    """One-hot float [N, K] of `s.expert` (or `s.fault_class` with index='fault_class'); out-of-range -> zeros."""
    if index not in ("expert", "fault_class"):
        raise ValueError(f"fault_onehot: index must be 'expert' or 'fault_class', got {index!r}")
    idx = getattr(s, index)
    classes = torch.arange(num_classes, device=idx.device)
    return (idx[:, None] == classes).to(s.base_pos_w.dtype)  # comparison, not F.one_hot: no range-check sync


@label_term
def fault_class(s: StepState) -> torch.Tensor:
    """Fault-pattern class index, int64 [N]."""
    return s.fault_class.long()


@label_term
def expert(s: StepState) -> torch.Tensor:
    """Ground-truth expert index, int64 [N]."""
    return s.expert.long()


# ---------------------------------------------------------------- manager


@dataclass
class _Block:
    """Terms concatenated per step; with history > 1 the last `history` frames, oldest first."""

    terms: list[str]
    dims: list[int]
    history: int
    buffer: torch.Tensor | None = None  # [N, H, D]

    @property
    def frame_dim(self) -> int:
        return sum(self.dims)

    @property
    def dim(self) -> int:
        return self.frame_dim * self.history


@dataclass
class _Group:
    """A vector group (blocks) or a label group (one label term)."""

    blocks: list[_Block]
    noise: bool = False
    label: str | None = None
    noise_std: torch.Tensor | None = None  # [D]
    bias_cols: torch.Tensor | None = None  # [D] column of the shared bias buffer


_TOP_KEYS = {"groups", "noise", "params", "height_scan"}
_GROUP_KEYS = {"blocks", "noise"}
_LABEL_KEYS = {"label"}
_BLOCK_KEYS = {"terms", "history"}
_NOISE_KEYS = {"std", "bias_std"}
_SCAN_KEYS = {"enabled", "size", "resolution"}


def _check_keys(where: str, given, valid: set[str]) -> None:
    """ValueError naming the unknown keys of a config mapping."""
    if not isinstance(given, dict):
        raise ValueError(f"{where}: expected a mapping, got {type(given).__name__}")
    unknown = sorted(set(given) - valid)
    if unknown:
        raise ValueError(f"{where}: unknown keys {unknown}; valid: {sorted(valid)}")


def _check_term(where: str, name: str, registry: dict) -> None:
    """ValueError naming an unknown term and listing the valid ones."""
    if name not in registry:
        raise ValueError(f"{where}: unknown observation term '{name}'; valid: {sorted(registry)}")


class ObservationManager:
    """Builds the observation TensorDict (batch [N]) from a StepState each step.

    cfg: {groups: {name: {noise: bool, blocks: [{terms: [...], history: H}]} | {label: term}},
          noise: {term: {std, bias_std}}, params: {term: {...}}, height_scan: {enabled, size, resolution}}.
    History: FIFO, oldest first, stores clean values; after `reset(mask)` the next `compute` fills every
    slot of those envs with the current frame (no artificial zeros). Noise: fresh N(0, std) per component
    and history slot each step, plus a per-(env, term) bias N(0, bias_std) drawn at reset; only on groups
    with `noise: true`, and only while `noise_enabled`.
    """

    def __init__(
        self,
        cfg: dict,
        num_envs: int,
        device: torch.device | str,
        num_experts: int = 4,
        generator: torch.Generator | StepRandom | None = None,
        noise_enabled: bool = True,
        seed: int = 0,
    ):
        _check_keys("observations", cfg, _TOP_KEYS)
        self.num_envs = num_envs
        self.device = torch.device(device)
        self.num_experts = num_experts
        self.noise_enabled = noise_enabled
        self.random = StepRandom.wrap(
            generator if generator is not None else torch.Generator(device=self.device).manual_seed(seed), self.device)
        self.height_scan_enabled, self.height_scan_size, self.height_scan_resolution = self._parse_scan(cfg)
        self.height_scan_dim = len(self.height_scan_points()) if self.height_scan_enabled else 0
        self._params = self._parse_params(cfg.get("params") or {})
        noise_table = self._parse_noise(cfg.get("noise") or {})
        probe = StepState.zeros(1, self.device, height_scan_dim=self.height_scan_dim)
        self._term_dims: dict[str, int] = {}
        self._blocks: dict[tuple[tuple[str, ...], int], _Block] = {}  # groups with the same block share it
        self.groups = {name: self._parse_group(name, g, probe) for name, g in (cfg.get("groups") or {}).items()}
        self._setup_noise(noise_table)
        self._fill = torch.ones(num_envs, dtype=torch.bool, device=self.device)
        self.dims = {name: self._group_dim(g, probe) for name, g in self.groups.items()}

    # ------------------------------------------------------------ config

    @staticmethod
    def _parse_scan(cfg: dict) -> tuple[bool, tuple[float, float], float]:
        """Height-scan option: flat tasks set enabled: false and every height_scan term disappears."""
        scan = cfg.get("height_scan") or {}
        _check_keys("observations.height_scan", scan, _SCAN_KEYS)
        size = tuple(float(v) for v in scan.get("size", (1.2, 1.2)))
        return bool(scan.get("enabled", True)), size, float(scan.get("resolution", 0.1))

    def _parse_params(self, params: dict) -> dict[str, dict]:
        """Per-term kwargs, checked against the term's signature; fault_onehot defaults to num_experts classes."""
        _check_keys("observations.params", params, set(OBS_TERMS) | set(LABEL_TERMS))
        out = {name: dict(p or {}) for name, p in params.items()}
        out.setdefault("fault_onehot", {}).setdefault("num_classes", self.num_experts)
        for name, p in out.items():
            fn = OBS_TERMS.get(name) or LABEL_TERMS[name]
            valid = [k for k in inspect.signature(fn).parameters if k != "s"]
            unknown = sorted(set(p) - set(valid))
            if unknown:
                raise ValueError(f"observations.params.{name}: unknown params {unknown}; valid: {valid}")
        return out

    @staticmethod
    def _parse_noise(noise: dict) -> dict[str, tuple[float, float]]:
        """Per-term (std, bias_std); terms not listed are noise-free."""
        table = {}
        for name, entry in noise.items():
            _check_term("observations.noise", name, OBS_TERMS)
            _check_keys(f"observations.noise.{name}", entry, _NOISE_KEYS)
            table[name] = (float(entry.get("std", 0.0)), float(entry.get("bias_std", 0.0)))
        return table

    def _parse_group(self, name: str, g: dict, probe: StepState) -> _Group:
        """A label group {label: term} or a vector group {noise, blocks}; drops disabled height_scan terms."""
        where = f"observations.groups.{name}"
        if isinstance(g, dict) and "label" in g:
            _check_keys(where, g, _LABEL_KEYS)
            registry = {**OBS_TERMS, **LABEL_TERMS}
            _check_term(where, g["label"], registry)
            return _Group(blocks=[], label=g["label"])
        _check_keys(where, g, _GROUP_KEYS)
        blocks = []
        for i, b in enumerate(g.get("blocks") or []):
            _check_keys(f"{where}.blocks[{i}]", b, _BLOCK_KEYS)
            terms = list(b.get("terms") or [])
            for t in terms:
                _check_term(f"{where}.blocks[{i}]", t, OBS_TERMS)
            if not self.height_scan_enabled:
                terms = [t for t in terms if t != "height_scan"]
            history = int(b.get("history", 1))
            if history < 1:
                raise ValueError(f"{where}.blocks[{i}]: history must be >= 1, got {history}")
            if terms:
                blocks.append(self._block(terms, history, probe))
        return _Group(blocks=blocks, noise=bool(g.get("noise", False)))

    def _block(self, terms: list[str], history: int, probe: StepState) -> _Block:
        """The block of these terms and history, shared by every group that has it (the policy's and the
        critic's proprioceptive history): one history buffer, pushed once per step."""
        key = (tuple(terms), history)
        if key not in self._blocks:
            blk = _Block(terms, [self._term_dim(t, probe) for t in terms], history)
            if history > 1:
                blk.buffer = torch.zeros(self.num_envs, history, blk.frame_dim, device=self.device)
            self._blocks[key] = blk
        return self._blocks[key]

    def _term_dim(self, name: str, probe: StepState) -> int:
        """Width of a term, found once by evaluating it on a 1-env neutral state."""
        if name not in self._term_dims:
            out = self._eval(name, probe)
            if out.dim() != 2 or not out.is_floating_point():
                raise ValueError(f"observation term '{name}' must return a float [N, D] tensor")
            self._term_dims[name] = out.shape[1]
        return self._term_dims[name]

    def _group_dim(self, g: _Group, probe: StepState) -> int:
        """Vector width of a group (1 for [N]-shaped labels)."""
        if g.label is None:
            return sum(b.dim for b in g.blocks)
        out = self._eval(g.label, probe)
        return 1 if out.dim() == 1 else out.shape[1]

    def _setup_noise(self, table: dict[str, tuple[float, float]]) -> None:
        """Per-group std vectors and a shared bias buffer [N, B + 1] (last column stays 0 for bias-free dims)."""
        noisy_terms = sorted({t for g in self.groups.values() if g.noise for b in g.blocks for t in b.terms})
        bias_terms = [t for t in noisy_terms if table.get(t, (0.0, 0.0))[1] > 0.0]
        offsets, bias_std, col = {}, [], 0
        for t in bias_terms:
            offsets[t] = col
            col += self._term_dims[t]
            bias_std += [table[t][1]] * self._term_dims[t]
        self._bias_std = torch.tensor(bias_std + [0.0], device=self.device)
        self._bias = torch.zeros(self.num_envs, col + 1, device=self.device)
        for g in self.groups.values():
            if not g.noise:
                continue
            std, cols = [], []
            for b in g.blocks:
                frame_std, frame_cols = [], []
                for t, d in zip(b.terms, b.dims):
                    frame_std += [table.get(t, (0.0, 0.0))[0]] * d
                    frame_cols += list(range(offsets[t], offsets[t] + d)) if t in offsets else [col] * d
                std += frame_std * b.history
                cols += frame_cols * b.history
            g.noise_std = torch.tensor(std, device=self.device)
            g.bias_cols = torch.tensor(cols, dtype=torch.long, device=self.device)
        self._redraw_bias(torch.ones(self.num_envs, dtype=torch.bool, device=self.device))

    # ------------------------------------------------------------ per step

    def _eval(self, name: str, s: StepState) -> torch.Tensor:
        """Evaluate one term with its configured params."""
        fn = OBS_TERMS.get(name) or LABEL_TERMS[name]
        return fn(s, **self._params.get(name, {}))

    def _block_value(self, b: _Block, values: dict[str, torch.Tensor]) -> torch.Tensor:
        """This step's block vector; pushes the frame into the history (filled with it right after a reset).
        A one-term block without history is the term itself: the group's concatenation copies it."""
        frame = values[b.terms[0]] if len(b.terms) == 1 else torch.cat([values[t] for t in b.terms], dim=-1)
        if b.buffer is None:
            return frame
        shifted = torch.cat((b.buffer[:, 1:], frame[:, None]), dim=1)
        torch.where(self._fill[:, None, None], frame[:, None].expand_as(shifted), shifted, out=b.buffer)
        return b.buffer.reshape(self.num_envs, -1)

    def _noise(self, g: _Group) -> torch.Tensor:
        """Fresh white noise for every component (and history slot) plus the episode bias."""
        white = self.random.randn(self.num_envs, g.noise_std.numel())
        return torch.addcmul(self._bias[:, g.bias_cols], white, g.noise_std)

    def compute(self, s: StepState) -> TensorDict:
        """All groups for state `s` as a TensorDict with batch size [N]."""
        values: dict[str, torch.Tensor] = {}
        blocks: dict[int, torch.Tensor] = {}  # a shared block is pushed once, then read by every group
        out: dict[str, torch.Tensor] = {}
        for name, g in self.groups.items():
            if g.label is not None:
                out[name] = self._eval(g.label, s).clone()  # labels must not alias env buffers
                continue
            for b in g.blocks:
                for t in b.terms:
                    if t not in values:
                        values[t] = self._eval(t, s)
                if id(b) not in blocks:
                    blocks[id(b)] = self._block_value(b, values)
            vec = torch.cat([blocks[id(b)] for b in g.blocks], dim=-1)
            out[name] = vec + self._noise(g) if (g.noise and self.noise_enabled) else vec
        self._fill.zero_()
        return TensorDict(out, batch_size=[self.num_envs], device=self.device)

    def _redraw_bias(self, mask: torch.Tensor) -> None:
        """New per-episode bias for the envs in mask."""
        fresh = self.random.randn(self._bias.shape) * self._bias_std
        masked_assign(self._bias, mask[:, None], fresh)

    def reset(self, mask: torch.Tensor) -> None:
        """Start new episodes for envs in mask (bool [N]): fresh bias, history refilled at the next compute."""
        self._fill |= mask
        self._redraw_bias(mask)

    def get_state(self) -> dict[str, torch.Tensor]:
        """History buffers, refill flags and episode biases, for exact resume. A block shared by groups is saved
        under each group's key, as when every group had its own buffer, so older saved states still load."""
        state = {"fill": self._fill.clone(), "bias": self._bias.clone()}
        for name, g in self.groups.items():
            for i, b in enumerate(g.blocks):
                if b.buffer is not None:
                    state[f"history/{name}/{i}"] = b.buffer.clone()
        return state

    def set_state(self, state: dict[str, torch.Tensor]) -> None:
        own = self.get_state()
        if set(state) != set(own) or any(state[k].shape != own[k].shape for k in own):
            raise ValueError("observation state does not fit this observation layout: "
                             f"saved {sorted((k, tuple(v.shape)) for k, v in state.items())}, "
                             f"expected {sorted((k, tuple(v.shape)) for k, v in own.items())}")
        self._fill.copy_(state["fill"])
        self._bias.copy_(state["bias"])
        for name, g in self.groups.items():
            for i, b in enumerate(g.blocks):
                if b.buffer is not None:
                    b.buffer.copy_(state[f"history/{name}/{i}"])

    # ------------------------------------------------------------ layout

    def group_layout(self, name: str) -> list[tuple[str, int, int]]:
        """(term, start, stop) of every slice of group `name`; history slots appear as term[t-k], oldest first."""
        g = self.groups[name]
        if g.label is not None:
            return [(g.label, 0, self.dims[name])]
        rows, start = [], 0
        for b in g.blocks:
            for k in range(b.history):
                lag = b.history - 1 - k
                for t, d in zip(b.terms, b.dims):
                    label = t if b.history == 1 else (f"{t}[t-{lag}]" if lag else f"{t}[t]")
                    rows.append((label, start, start + d))
                    start += d
        return rows

    def term_params(self, name: str) -> dict:
        """The configured kwargs of a term (empty if none)."""
        return dict(self._params.get(name, {}))

    def height_scan_points(self) -> torch.Tensor:
        """The heightmap grid [M, 2] (base-yaw frame) the env must sample `height_scan_h` on."""
        return height_scan_points(self.height_scan_size, self.height_scan_resolution).to(self.device)

    def noise_std_of(self, name: str) -> torch.Tensor | None:
        """Per-component white-noise std of a noisy group (None for clean groups); for docs and tests."""
        return self.groups[name].noise_std
