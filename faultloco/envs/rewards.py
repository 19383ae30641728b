"""Reward terms (reference.md §5, paper Table I) and the manager that weights, gates and sums them.

A term is `term(s: StepState, **params) -> Tensor[N]`, unweighted, registered by name with `@reward_term`.
The manager multiplies each term by weight * regime factor(num_legs_down) * dt (the regime factor holds the
"active only when n legs are down" gates and the x1.5 / x2 tracking boosts, both from config).

Names follow the brief; where the original code name differs it is given in the docstring.
"""

from __future__ import annotations

import inspect
import warnings
from collections.abc import Callable

import torch

from faultloco.envs.math import pose_scan_halves, roll_pitch_from_gravity, rotate_xy, terrain_pitch
from faultloco.envs.saved_state import load_tensor_state, tensor_state
from faultloco.envs.state import NUM_LEGS, StepState

RewardFn = Callable[..., torch.Tensor]
REWARD_TERMS: dict[str, RewardFn] = {}
MAX_LEGS_DOWN = NUM_LEGS


def reward_term(fn: RewardFn) -> RewardFn:
    """Register `fn` under its own name so configs can refer to it."""
    REWARD_TERMS[fn.__name__] = fn
    return fn


# ---------------------------------------------------------------- helpers


def _leg_ok(s: StepState) -> torch.Tensor:
    """Leg health as float [N,4] so it can multiply per-foot values."""
    return s.leg_ok.to(s.base_pos_w.dtype)


def _contact(s: StepState) -> torch.Tensor:
    """Foot contact as float [N,4]."""
    return s.foot_contact.to(s.base_pos_w.dtype)


def _masked_sq_sum(x: torch.Tensor, s: StepState) -> torch.Tensor:
    """Σ (x * health)^2 over joints: failed joints are not the policy's to regularise."""
    return (x * s.joint_health).square().sum(-1)


_CONSTANTS: dict[tuple, torch.Tensor] = {}


def _const(values: tuple, like: torch.Tensor, dtype: torch.dtype | None = None) -> torch.Tensor:
    """A small constant on `like`'s device, built once (no host-to-device copy per step)."""
    dtype = dtype or like.dtype
    key = (values, like.device, dtype)
    if key not in _CONSTANTS:
        _CONSTANTS[key] = torch.tensor(values, dtype=dtype, device=like.device)
    return _CONSTANTS[key]


def _exp_kernel(err_sq: torch.Tensor, scale: float) -> torch.Tensor:
    """exp(-err^2 / scale): the tracking kernel (scale is the denominator itself, as in the reference)."""
    return torch.exp(-err_sq / scale)


# ---------------------------------------------------------------- tracking


@reward_term
def track_lin_vel_xy_exp(s: StepState, scale: float = 0.05) -> torch.Tensor:
    """exp(-||cmd_xy - v_xy||^2 / 0.05), body frame."""
    return _exp_kernel((s.commands[:, :2] - s.base_lin_vel_b[:, :2]).square().sum(-1), scale)


@reward_term
def track_ang_vel_z_exp(s: StepState, scale: float = 0.25) -> torch.Tensor:
    """exp(-(cmd_wz - w_z)^2 / 0.25)."""
    return _exp_kernel((s.commands[:, 2] - s.base_ang_vel_b[:, 2]).square(), scale)


@reward_term
def track_height_exp(s: StepState, target: float = 0.30, scale: float = 0.01) -> torch.Tensor:
    """exp(-(target + mean pose-scan height - base_z)^2 / scale): height above the local terrain."""
    err = target + s.pose_scan_h.mean(-1) - s.base_pos_w[:, 2]
    return _exp_kernel(err.square(), scale)


@reward_term
def two_legs_track_height_exp(s: StepState, target: float = 0.25, scale: float = 0.01) -> torch.Tensor:
    """Note I: both front hips `target` above the front half of the pose scan (replaces base height, n=2). With
    both front legs down (the front pair of the mirrored set) the rear hips carry the body: they and the rear
    half are tracked instead."""
    rear, front = pose_scan_halves(s.pose_scan_h)
    front_pair_down = ~(s.leg_ok[:, 0] | s.leg_ok[:, 1])
    ground = torch.where(front_pair_down, rear, front)
    hips_z = torch.where(front_pair_down[:, None], s.hip_pos_w[:, 2:, 2], s.hip_pos_w[:, :2, 2])
    err = (target + ground[:, None] - hips_z).square().sum(-1)
    return _exp_kernel(err, scale)


@reward_term
def track_lin_vel_z_l2(s: StepState) -> torch.Tensor:
    """v_z^2 in the body frame."""
    return s.base_lin_vel_b[:, 2].square()


@reward_term
def track_ang_vel_xy_l2(s: StepState) -> torch.Tensor:
    """w_x^2 + w_y^2."""
    return s.base_ang_vel_b[:, :2].square().sum(-1)


def _pitch_offset(s: StepState, offset: float) -> torch.Tensor:
    """Note A: -offset with exactly one front leg down, +offset with exactly one rear leg down, else 0."""
    down = ~s.leg_ok
    one = s.num_legs_down == 1
    front = one & down[:, :2].any(-1)
    rear = one & down[:, 2:].any(-1)
    return offset * (rear.to(s.base_pos_w.dtype) - front.to(s.base_pos_w.dtype))


@reward_term
def track_orientation_l2(s: StepState, pitch_offset: float = 0.05, max_legs_down_pitch: int = 1) -> torch.Tensor:
    """Note A: (terrain pitch + offset - pitch)^2 + roll^2; the pitch part only while n <= 1."""
    roll, pitch = roll_pitch_from_gravity(s.projected_gravity_b)
    target = terrain_pitch(s.pose_scan_h) + _pitch_offset(s, pitch_offset)
    pitch_on = (s.num_legs_down <= max_legs_down_pitch).to(pitch.dtype)
    return pitch_on * (target - pitch).square() + roll.square()


# ---------------------------------------------------------------- contacts


@reward_term
def undesired_contacts(s: StepState, max_legs_down_base: int = 1) -> torch.Tensor:
    """Note B: bodies in contact among base (only while n <= 1), hips, thighs, calves of healthy legs."""
    base_on = (s.num_legs_down <= max_legs_down_base).to(s.base_pos_w.dtype)
    mask = torch.cat((base_on[:, None], _leg_ok(s).repeat(1, 3)), dim=-1)  # [N,13] base, hips, thighs, calves
    return (s.body_contact.to(mask.dtype) * mask).sum(-1)


@reward_term
def feet_vertical_surface_contacts(s: StepState, ratio: float = 4.0, max_tilt: float = 0.7) -> torch.Tensor:
    """Note H: 1 if a healthy foot pushes sideways (|F_xy| > 4 |F_z|), scaled by clamp(-g_z, 0, 0.7) / 0.7."""
    f = s.foot_force_w
    sideways = (f[..., :2].norm(dim=-1) > ratio * f[..., 2].abs()) & s.leg_ok
    upright = (-s.projected_gravity_b[:, 2]).clamp(0.0, max_tilt) / max_tilt
    return sideways.any(-1).to(upright.dtype) * upright


@reward_term
def stance_contact_suggestion(s: StepState) -> torch.Tensor:
    """Σ_healthy contact / 4 while commanded to stand still."""
    still = (~s.should_move).to(s.base_pos_w.dtype)
    return (_contact(s) * _leg_ok(s)).sum(-1) / NUM_LEGS * still


# ---------------------------------------------------------------- actions and joints


@reward_term
def action_rate_l2(s: StepState) -> torch.Tensor:
    """Σ((a_t - a_{t-1}) * health)^2."""
    return _masked_sq_sum(s.actions - s.prev_actions, s)


@reward_term
def action_smoothness_l2(s: StepState) -> torch.Tensor:
    """Σ((a_t - 2 a_{t-1} + a_{t-2}) * health)^2."""
    return _masked_sq_sum(s.actions - 2.0 * s.prev_actions + s.prev_prev_actions, s)


def _joint_type_pos_l2(s: StepState, joint_type: int) -> torch.Tensor:
    """Σ((q - q0) * health)^2 over the 4 joints of one type (type-major columns 4t .. 4t+3)."""
    cols = slice(NUM_LEGS * joint_type, NUM_LEGS * (joint_type + 1))
    err = (s.joint_pos - s.default_joint_pos)[:, cols] * s.joint_health[:, cols]
    return err.square().sum(-1)


@reward_term
def joints_hip_pos_l2(s: StepState) -> torch.Tensor:
    """Hip deviation from default (dead in the releases: gated n >= 3)."""
    return _joint_type_pos_l2(s, 0)


@reward_term
def joints_thigh_pos_l2(s: StepState) -> torch.Tensor:
    """Thigh deviation from default (dead in the releases: gated n >= 3)."""
    return _joint_type_pos_l2(s, 1)


@reward_term
def joints_calf_pos_l2(s: StepState) -> torch.Tensor:
    """Calf deviation from default (dead in the releases: gated n >= 3)."""
    return _joint_type_pos_l2(s, 2)


@reward_term
def joints_acc_l2(s: StepState) -> torch.Tensor:
    """Σ(q_ddot * health)^2."""
    return _masked_sq_sum(s.joint_acc, s)


@reward_term
def joints_torques_l2(s: StepState) -> torch.Tensor:
    """Σ(tau * health)^2 (applied torque)."""
    return _masked_sq_sum(s.joint_torque, s)


@reward_term
def joints_energy_l1(s: StepState) -> torch.Tensor:
    """Σ|tau * q_dot * health| (mechanical power)."""
    return (s.joint_torque * s.joint_vel * s.joint_health).abs().sum(-1)


# ---------------------------------------------------------------- feet


@reward_term
def feet_air_time(
    s: StepState, contact_target: float = 0.47, air_target: float = 0.25, max_exponent: float = 20.0
) -> torch.Tensor:
    """Note C: per healthy foot min(t/T, 1) - (exp(min(2 max((t-T)/T, 0), 20)) - 1), clipped ±1, x should_move.

    t is the current phase's duration, T its target (0.47 s in contact, 0.25 s in air). The phase is the timers'
    own (IsaacLab's ``contact_time > 0``: the last physics step), not the contact flag over the contact history.
    """
    in_contact = s.foot_contact_time > 0.0
    t = torch.where(in_contact, s.foot_contact_time, s.foot_air_time)
    target = torch.where(in_contact, contact_target, air_target)
    ratio = t / target
    overshoot = torch.exp((2.0 * (ratio - 1.0).clamp(min=0.0)).clamp(max=max_exponent)) - 1.0
    r = (ratio.clamp(max=1.0) - overshoot).clamp(-1.0, 1.0)
    return (r * _leg_ok(s)).sum(-1) * s.should_move.to(r.dtype)


@reward_term
def feet_air_time_variance(s: StepState, max_time: float = 0.5) -> torch.Tensor:
    """Note D: (Σ(air - mean)^2 + Σ(contact - mean)^2) / max(n_healthy - 1, 1) over healthy feet.

    Inputs are the last completed air and contact phases, clipped at 0.5 s; means are over healthy feet.
    """
    ok = _leg_ok(s)
    n_ok = ok.sum(-1, keepdim=True)

    def sq_dev(x: torch.Tensor) -> torch.Tensor:
        x = x.clamp(max=max_time)
        mean = (x * ok).sum(-1, keepdim=True) / n_ok.clamp(min=1.0)
        return ((x - mean).square() * ok).sum(-1)

    return (sq_dev(s.last_air_time) + sq_dev(s.last_contact_time)) / (n_ok[:, 0] - 1.0).clamp(min=1.0)


@reward_term
def feet_height_clearance(
    s: StepState, target: float = 0.05, overshoot_factor: float = 0.5, max_error: float = 0.05, scale: float = 0.01
) -> torch.Tensor:
    """Note E (code name feet_height_clearance_aperiodic): Σ_healthy exp(-e / 0.01) x should_move.

    e = target + terrain_h - swing peak; a peak above target is penalised half as much; |e| capped at 0.05.
    """
    e = target + s.foot_terrain_h - s.foot_swing_peak_z
    e = torch.where(e < 0.0, e * overshoot_factor, e).abs().clamp(max=max_error)
    return (torch.exp(-e / scale) * _leg_ok(s)).sum(-1) * s.should_move.to(e.dtype)


@reward_term
def feet_slide(s: StepState) -> torch.Tensor:
    """Σ_healthy |v_foot,xy| while in contact."""
    speed = s.foot_vel_w[..., :2].norm(dim=-1)
    return (speed * _contact(s) * _leg_ok(s)).sum(-1)


@reward_term
def feet_to_hip_distance(s: StepState, offset_y: float = 0.095, offset_x: float = 0.0) -> torch.Tensor:
    """Note F (code name feet_to_hip_distance_l2): -Σ_healthy |foot - hip - target offset|_xy in the yaw frame.

    Target: foot `offset_y` laterally outward of the hip (left legs +y) and `offset_x` outward along x
    (front legs +x). Non-positive by construction, so its positive weight makes it a penalty.
    """
    rel_w = s.foot_pos_w[..., :2] - s.hip_pos_w[..., :2]  # [N,4,2]
    rel = rotate_xy(rel_w, -s.base_yaw[:, None])
    target = _const(((offset_x, offset_y), (offset_x, -offset_y), (-offset_x, offset_y), (-offset_x, -offset_y)), rel)
    err = rel - target
    return -(err.norm(dim=-1) * _leg_ok(s)).sum(-1)


# Vertices of the support triangle when leg i is down: the other three legs.
_TRIANGLES = ((1, 2, 3), (0, 2, 3), (0, 1, 3), (0, 1, 2))


def _cross2(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """z of the 2-D cross product a x b."""
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def _edge_distances(p: torch.Tensor, tri: torch.Tensor) -> torch.Tensor:
    """Signed distance [N,3] of p [N,2] to the edge opposite each vertex of triangles tri [N,3,2], positive inside.

    Edge i runs from vertex i+1 to vertex i+2; cross(edge, p - start) is twice the area of the sub-triangle on
    that edge, the three sum to twice the triangle's signed area, and distance = that area / edge length with the
    triangle's orientation divided out. 0 for a degenerate triangle (callers treat that as outside).
    """
    start, end = tri.roll(-1, dims=1), tri.roll(-2, dims=1)
    edge, rel = end - start, p[:, None, :] - start
    cross = _cross2(edge, rel)  # [N,3]
    orientation = cross.sum(-1, keepdim=True).sign()
    return cross * orientation / edge.norm(dim=-1)


@reward_term
def com_support_polygon(s: StepState, margin: float = 0.03) -> torch.Tensor:
    """Note G: 1 if the CoM (xy) is inside the 3 healthy feet's triangle and >= `margin` from every edge.

    Defined only with exactly one leg down; 0 otherwise (and for degenerate triangles).
    """
    down_leg = (~s.leg_ok).to(torch.int8).argmax(-1)  # first failed leg
    tri_idx = _const(_TRIANGLES, down_leg, torch.long)[down_leg]  # [N,3]
    tri = torch.gather(s.foot_pos_w[..., :2], 1, tri_idx[..., None].expand(-1, -1, 2))
    dist = _edge_distances(s.com_pos_w[:, :2], tri)
    degenerate = (dist == 0).all(-1)  # collinear feet: no support triangle
    inside = (dist >= margin).all(-1) & ~degenerate & (s.num_legs_down == 1)  # ~degenerate matters for margin <= 0
    return inside.to(s.base_pos_w.dtype)


# ---------------------------------------------------------------- manager

_TERM_KEYS = {"weight", "params", "legs_down", "legs_down_scale"}


def _check_params(name: str, fn: RewardFn, params: dict) -> None:
    """Reject parameters the term does not take, naming them and the ones it does."""
    valid = [p for p in inspect.signature(fn).parameters if p != "s"]
    unknown = sorted(set(params) - set(valid))
    if unknown:
        raise ValueError(f"reward term '{name}': unknown params {unknown}; valid: {valid}")


def _regime_factors(name: str, term_cfg: dict) -> list[float]:
    """Factor per num_legs_down 0..4: 0 where the term is gated off, the configured scale (default 1) elsewhere."""
    regimes = range(MAX_LEGS_DOWN + 1)
    active = {int(n) for n in term_cfg.get("legs_down", regimes)}
    scales = {int(k): float(v) for k, v in (term_cfg.get("legs_down_scale") or {}).items()}
    bad = sorted((active | set(scales)) - set(regimes))
    if bad:
        raise ValueError(f"reward term '{name}': num_legs_down values {bad} outside 0..{MAX_LEGS_DOWN}")
    return [scales.get(n, 1.0) if n in active else 0.0 for n in regimes]


class RewardManager:
    """Weighted, fault-gated sum of reward terms with per-term episode sums for logging.

    cfg: {term_name: {weight, params: {...}, legs_down: [n, ...], legs_down_scale: {n: factor}}}.
    Per step: r = Σ_terms weight * factor[num_legs_down] * term(s) * dt, non-finite entries zeroed per term.
    """

    def __init__(
        self,
        cfg: dict,
        num_envs: int,
        device: torch.device | str,
        dt: float,
        episode_length_s: float = 20.0,
        compile_terms: bool = False,
        compile_fallback: bool = False,
    ):
        """``compile_terms``: evaluate the weighted terms through ``torch.compile`` (one graph, no breaks allowed),
        which fuses the terms' elementwise ops into a few generated kernels; compiled on the first step.
        ``compile_fallback``: if that compile fails, warn and evaluate them eagerly instead of raising (for the
        default ``auto`` setting, where the user did not ask for the compile)."""
        self.num_envs = num_envs
        self.device = torch.device(device)
        self.dt = float(dt)
        self.episode_length_s = float(episode_length_s)
        self.names, self._fns, self._params, weights, factors = self._parse(cfg)
        self._weights = torch.tensor(weights, device=self.device)  # [T]
        self._factors = torch.tensor(factors, device=self.device).reshape(len(self.names), MAX_LEGS_DOWN + 1)
        self.episode_sums = torch.zeros(num_envs, len(self.names), device=self.device)
        self.step_terms = torch.zeros(num_envs, len(self.names), device=self.device)
        """Weighted, gated, dt-scaled value of each active term at the last step [N, T]."""
        self.nonfinite_count = torch.zeros((), dtype=torch.long, device=self.device)
        """Number of (env, term) entries zeroed because they were NaN/inf, since construction."""
        self.compiled = compile_terms
        """Whether the terms run through torch.compile (False again after a fallback)."""
        self._compile_fallback = compile_fallback
        self._weighted_terms = (
            torch.compile(self._eval_weighted_terms, dynamic=False, fullgraph=True) if compile_terms
            else self._eval_weighted_terms
        )

    @staticmethod
    def _parse(cfg: dict):
        """Validate the config and keep the terms with a non-zero weight."""
        if not isinstance(cfg, dict):
            raise ValueError(f"rewards config must be a mapping of term name -> settings, got {type(cfg).__name__}")
        unknown = sorted(set(cfg) - set(REWARD_TERMS))
        if unknown:
            raise ValueError(f"unknown reward terms {unknown}; valid: {sorted(REWARD_TERMS)}")
        names, fns, params, weights, factors = [], [], [], [], []
        for name, term_cfg in cfg.items():
            term_cfg = term_cfg or {}
            bad_keys = sorted(set(term_cfg) - _TERM_KEYS)
            if bad_keys:
                raise ValueError(f"reward term '{name}': unknown keys {bad_keys}; valid: {sorted(_TERM_KEYS)}")
            if "weight" not in term_cfg:
                raise ValueError(f"reward term '{name}': missing 'weight'")
            fn, p = REWARD_TERMS[name], dict(term_cfg.get("params") or {})
            _check_params(name, fn, p)
            f = _regime_factors(name, term_cfg)
            if float(term_cfg["weight"]) == 0.0:
                continue
            names.append(name)
            fns.append(fn)
            params.append(p)
            weights.append(float(term_cfg["weight"]))
            factors.extend(f)
        return names, fns, params, weights, factors

    def _eval_weighted_terms(self, s: StepState) -> torch.Tensor:
        """Every active term, weighted, gated and dt-scaled, [N, T] (pure: no buffer is written)."""
        regime = s.num_legs_down.clamp(0, MAX_LEGS_DOWN)
        gain = self._factors[:, regime].T * (self._weights * self.dt)  # [N, T]
        # one stack and one multiply for all terms (a per-term scale-and-store is two kernels per term on the GPU)
        return torch.stack([fn(s, **params) for fn, params in zip(self._fns, self._params)], dim=-1) * gain

    def _terms(self, s: StepState) -> torch.Tensor:
        """The weighted terms, compiled or not; a compile that fails under ``compile_fallback`` falls back."""
        if not (self.compiled and self._compile_fallback):
            return self._weighted_terms(s)
        try:
            return self._weighted_terms(s)
        except Exception as e:  # noqa: BLE001 - any compiler failure: the eager terms are the same function
            warnings.warn(f"torch.compile of the reward terms failed ({type(e).__name__}: {e}); evaluating them "
                          f"eagerly (set env.compile_rewards=false to skip the attempt)", stacklevel=2)
            self.compiled, self._weighted_terms = False, self._eval_weighted_terms
            return self._weighted_terms(s)

    def compute(self, s: StepState) -> torch.Tensor:
        """Total reward [N] of this step; updates episode sums and `step_terms`."""
        terms = self._terms(s)
        finite = torch.isfinite(terms)
        self.nonfinite_count += (~finite).sum()
        self.step_terms.copy_(terms.masked_fill_(~finite, 0.0))
        self.episode_sums += self.step_terms
        return self.step_terms.sum(-1)

    _STATE = ("episode_sums", "nonfinite_count")

    def get_state(self) -> dict[str, torch.Tensor]:
        """Episode sums (the logged episode rewards) and the non-finite counter, for exact resume."""
        return tensor_state(self, self._STATE)

    def set_state(self, state: dict[str, torch.Tensor]) -> None:
        if state["episode_sums"].shape != self.episode_sums.shape:
            raise ValueError(f"reward state holds {state['episode_sums'].shape[1]} terms, the task "
                             f"{self.episode_sums.shape[1]} ({self.names})")
        load_tensor_state(self, self._STATE, state)

    def reset(self, mask: torch.Tensor) -> dict[str, torch.Tensor]:
        """Log and clear the episode sums of the envs in `mask` (bool [N]).

        Returns {"Episode_Reward/<term>": mean over masked envs of the episode sum / episode_length_s} as
        0-d tensors (IsaacLab's convention: per second of a full episode), without a host sync.
        """
        m = mask.to(self.episode_sums.dtype)[:, None]
        means = (self.episode_sums * m).sum(0) / m.sum().clamp(min=1.0) / self.episode_length_s
        self.episode_sums.masked_fill_(mask[:, None], 0.0)
        return {f"Episode_Reward/{name}": means[i] for i, name in enumerate(self.names)}
