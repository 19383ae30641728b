"""Domain randomisation samplers (reference.md §6), pure torch, per env, deterministic for a generator.

The randomizer keeps the raw per-env draws (additive offsets, scale factors, absolute frictions) and
derives the values the env writes into the MuJoCo-Warp model/data from the nominal tensors it was
given. Every term has ``enabled`` and ``mode`` (``startup``: drawn once at construction, the
reference for friction/masses/COM; ``reset``: redrawn for each resetting env). A term that is off
yields the nominal value. ``preset("eval")`` turns everything off.

Frictions are absolute coefficients (sliding). ``per: env`` draws one value per env for all robot
geoms (``body_friction`` = every ``foot_friction``); ``per: foot`` draws the four feet separately and
one value for the other robot geoms. In MuJoCo the contact takes the friction of the geom with the
higher ``priority`` and the max otherwise; every Go2 collider has priority 1 over the floor's 0, so a
contact takes the robot geom's value, which equals the reference's ``multiply`` with a ground friction of 1.0.

The external wrench is in the base frame (IsaacLab's default), constant over the episode: rotate it to
world before writing ``xfrc_applied``. Pushes add ``delta_vel`` [lin x,y,z, ang x,y,z] to the root
velocity in the world frame (IsaacLab's push_by_setting_velocity).
"""

from __future__ import annotations

import copy

import torch

from faultloco.config import merge_defaults as _merge
from faultloco.envs.inplace import masked_assign
from faultloco.envs.step_random import StepRandom

NUM_JOINTS = 12
NUM_FEET = 4

_DEFAULTS = {
    "enabled": True,
    "friction": {"enabled": True, "mode": "startup", "range": [0.2, 1.25], "per": "env"},
    "base_mass": {"enabled": True, "mode": "startup", "add": [-5.0, 5.0]},
    "link_mass": {"enabled": True, "mode": "startup", "scale": [0.9, 1.1]},
    "base_com": {"enabled": True, "mode": "startup", "offset": [-0.03, 0.03]},
    "joint_friction": {"enabled": True, "mode": "reset", "scale": [0.8, 1.2]},
    "joint_damping": {"enabled": True, "mode": "reset", "scale": [0.8, 1.2]},
    "joint_armature": {"enabled": True, "mode": "reset", "scale": [0.8, 1.2]},
    "kp": {"enabled": True, "mode": "reset", "scale": [0.8, 1.2]},
    "kd": {"enabled": True, "mode": "reset", "scale": [0.8, 1.2]},
    "torque_delay": {"enabled": True, "mode": "reset", "steps": [0, 2]},
    "external_wrench": {"enabled": True, "mode": "reset", "force": [-5.0, 5.0], "torque": [-5.0, 5.0]},
    "push": {"enabled": True, "interval_s": [10.0, 15.0], "lin_vel": [-0.5, 0.5], "ang_vel": [-0.5, 0.5]},
    "action_noise": {"enabled": True, "std": 0.05, "bias_std": 0.015},
}

# Terms drawn at startup or reset, in sampling order (fixed, for determinism).
EPISODIC_TERMS = (
    "friction", "base_mass", "link_mass", "base_com", "joint_friction", "joint_damping",
    "joint_armature", "kp", "kd", "torque_delay", "external_wrench",
)

# Terms whose draws are independent U(lo, hi) per column: (draw key, range key) for each of their outputs, which
# is how `_sample_term` draws them. The reset-mode ones among them are drawn together into one packed buffer, whose
# column views the draws become: three kernels per step for all of them instead of four per draw (rand, scale,
# shift, masked write).
UNIFORM_DRAWS = {
    "base_mass": (("base_mass_add", "add"),),
    "link_mass": (("link_mass_scale", "scale"),),
    "base_com": (("base_com_offset", "offset"),),
    "joint_friction": (("joint_friction_scale", "scale"),),
    "joint_damping": (("joint_damping_scale", "scale"),),
    "joint_armature": (("joint_armature_scale", "scale"),),
    "kp": (("kp_scale", "scale"),),
    "kd": (("kd_scale", "scale"),),
    "external_wrench": (("ext_force_b", "force"), ("ext_torque_b", "torque")),
}

NOMINAL_KEYS = (
    "friction", "body_mass", "base_body_index", "base_com", "joint_frictionloss", "joint_damping",
    "joint_armature", "kp", "kd", "torque_delay",
)


def preset(name: str) -> dict:
    """Config presets: 'train' (reference.md §6) or 'eval' (every randomisation off)."""
    if name == "train":
        return copy.deepcopy(_DEFAULTS)
    if name == "eval":
        cfg = copy.deepcopy(_DEFAULTS)
        for term in cfg.values():
            if isinstance(term, dict):
                term["enabled"] = False
        return cfg
    raise ValueError(f"unknown randomization preset {name!r}; valid: train, eval")


class DomainRandomizer:
    """Per-env domain randomisation: episodic parameters, push timer and action noise.

    nominal (all optional): friction (float), body_mass [B] (robot bodies), base_body_index (int, index of
    the base in body_mass, default 0), base_com [3], joint_frictionloss / joint_damping /
    joint_armature / kp / kd [12] (type-major), torque_delay (int physics steps, default 0).
    """

    def __init__(
        self,
        cfg: dict | None,
        num_envs: int,
        device: torch.device | str,
        generator: torch.Generator | StepRandom,
        nominal: dict | None = None,
    ):
        self.cfg = _merge(_DEFAULTS, cfg, "randomization")
        self.num_envs = num_envs
        self.device = torch.device(device)
        self.random = StepRandom.wrap(generator, device)
        self._check_modes()
        self.nominal = self._nominal(nominal or {})
        self.draws = self._identity_draws()
        self._packed = self._pack_reset_uniform_draws()
        self.action_bias = torch.zeros(num_envs, NUM_JOINTS, device=self.device)
        # seconds to each env's next push: IsaacLab's interval events count down across episodes (a reset does
        # not restart them), from U(interval_s) at startup and after every push
        self.push_time_left_s = torch.full((num_envs,), float("inf"), device=self.device)
        everyone = torch.ones(num_envs, dtype=torch.bool, device=self.device)
        self._draw_terms(everyone, "startup")
        if self._on("push"):
            self.push_time_left_s.copy_(self._uniform((num_envs,), self.cfg["push"]["interval_s"]))
        self.redraw_reset(everyone)

    # ---------------------------------------------------------------- setup
    def _check_modes(self) -> None:
        """ValueError for bad modes or friction granularity."""
        for name in EPISODIC_TERMS:
            if self.cfg[name]["mode"] not in ("startup", "reset"):
                raise ValueError(f"randomization.{name}.mode must be 'startup' or 'reset'")
        if self.cfg["friction"]["per"] not in ("env", "foot"):
            raise ValueError("randomization.friction.per must be 'env' or 'foot'")

    def enabled(self, name: str) -> bool:
        """Whether randomization term ``name`` is active (the master switch and its own)."""
        return self._on(name)

    def redrawn_at_reset(self, name: str) -> bool:
        """Whether term ``name`` is active and drawn again for every resetting env."""
        return self._on(name) and self.cfg[name].get("mode") == "reset"

    def _on(self, name: str) -> bool:
        """Whether a term is active (master switch and its own)."""
        return bool(self.cfg["enabled"]) and bool(self.cfg[name]["enabled"])

    def _nominal(self, nominal: dict) -> dict:
        """Nominal values as tensors on the device; unknown keys are an error."""
        unknown = set(nominal) - set(NOMINAL_KEYS)
        if unknown:
            raise ValueError(f"unknown nominal keys {sorted(unknown)}; valid: {', '.join(NOMINAL_KEYS)}")
        out = {"friction": float(nominal.get("friction", 1.0)),
               "base_body_index": int(nominal.get("base_body_index", 0)),
               "torque_delay": int(nominal.get("torque_delay", 0))}
        for key in ("body_mass", "base_com", "joint_frictionloss", "joint_damping", "joint_armature", "kp", "kd"):
            if nominal.get(key) is not None:
                out[key] = torch.as_tensor(nominal[key], dtype=torch.float, device=self.device)
        return out

    def _identity_draws(self) -> dict[str, torch.Tensor]:
        """Draws that reproduce the nominal model (every term off)."""
        n, dev, f = self.num_envs, self.device, self.nominal["friction"]
        num_bodies = self.nominal["body_mass"].shape[0] if "body_mass" in self.nominal else 1
        ones12 = torch.ones(n, NUM_JOINTS, device=dev)
        return {
            "body_friction": torch.full((n,), f, device=dev),
            "foot_friction": torch.full((n, NUM_FEET), f, device=dev),
            "base_mass_add": torch.zeros(n, device=dev),
            "link_mass_scale": torch.ones(n, num_bodies, device=dev),
            "base_com_offset": torch.zeros(n, 3, device=dev),
            "joint_friction_scale": ones12.clone(),
            "joint_damping_scale": ones12.clone(),
            "joint_armature_scale": ones12.clone(),
            "kp_scale": ones12.clone(),
            "kd_scale": ones12.clone(),
            "torque_delay": torch.full((n,), self.nominal["torque_delay"], dtype=torch.long, device=dev),
            "ext_force_b": torch.zeros(n, 3, device=dev),
            "ext_torque_b": torch.zeros(n, 3, device=dev),
        }

    def _pack_reset_uniform_draws(self) -> tuple[set[str], torch.Tensor, torch.Tensor, torch.Tensor] | None:
        """(terms, buffer [N, C], lo [C], hi - lo [C]) of the active reset-mode terms of ``UNIFORM_DRAWS``, their
        draws now column views of the buffer (same shapes, initial values kept); None if there are none."""
        terms = [t for t in EPISODIC_TERMS if t in UNIFORM_DRAWS and self._on(t) and self.cfg[t]["mode"] == "reset"]
        if not terms:
            return None
        layout, lo, span = [], [], []
        for term in terms:
            for key, range_key in UNIFORM_DRAWS[term]:
                a, b = (float(x) for x in self.cfg[term][range_key])
                width = self.draws[key][0].numel()
                layout.append((key, width))
                lo += [a] * width
                span += [b - a] * width
        buffer = torch.empty(self.num_envs, len(lo), device=self.device)
        col = 0
        for key, width in layout:
            view = buffer[:, col] if self.draws[key].dim() == 1 else buffer[:, col:col + width]
            view.copy_(self.draws[key])
            self.draws[key] = view
            col += width
        return set(terms), buffer, torch.tensor(lo, device=self.device), torch.tensor(span, device=self.device)

    # ---------------------------------------------------------------- samplers
    def _uniform(self, shape: tuple[int, ...], lo_hi) -> torch.Tensor:
        """U(lo, hi) of the given shape."""
        lo, hi = float(lo_hi[0]), float(lo_hi[1])
        return lo + (hi - lo) * self.random.rand(shape)

    def _sample_term(self, name: str) -> dict[str, torch.Tensor]:
        """Fresh draws of one term for every env (the caller masks)."""
        n, p = self.num_envs, self.cfg[name]
        if name == "friction":
            body = self._uniform((n,), p["range"])
            per_foot = p["per"] == "foot"
            feet = self._uniform((n, NUM_FEET), p["range"]) if per_foot else body[:, None].expand(n, NUM_FEET)
            return {"body_friction": body, "foot_friction": feet}
        if name == "torque_delay":
            lo, hi = (int(x) for x in p["steps"])
            return {"torque_delay": self.random.randint(lo, hi + 1, (n,))}
        return {key: self._uniform(tuple(self.draws[key].shape), p[rng]) for key, rng in UNIFORM_DRAWS[name]}

    def _draw_terms(self, mask: torch.Tensor, mode: str) -> None:
        """Redraw the active terms of this mode for the masked envs (the packed uniform ones in one go)."""
        packed = self._packed if mode == "reset" else None
        if packed is not None:
            _, buffer, lo, span = packed
            u = self.random.rand(buffer.shape)
            masked_assign(buffer, mask[:, None], torch.addcmul(lo, u, span))
        for name in EPISODIC_TERMS:
            if not self._on(name) or self.cfg[name]["mode"] != mode or (packed is not None and name in packed[0]):
                continue
            for key, value in self._sample_term(name).items():
                m = mask.view(-1, *([1] * (value.dim() - 1)))
                masked_assign(self.draws[key], m, value)

    # ---------------------------------------------------------------- public
    def redraw_reset(self, mask: torch.Tensor) -> None:
        """Redraw reset-mode terms and the action bias of masked envs (not the push timer)."""
        mask = mask.to(self.device)
        self._draw_terms(mask, "reset")
        if self._on("action_noise"):
            bias = float(self.cfg["action_noise"]["bias_std"]) * self.random.randn(self.num_envs, NUM_JOINTS)
            masked_assign(self.action_bias, mask[:, None], bias)

    def sample_reset(self, mask: torch.Tensor) -> dict[str, torch.Tensor]:
        """:meth:`redraw_reset`, then ``values()``."""
        self.redraw_reset(mask)
        return self.values()

    def values(self, include_startup: bool = True) -> dict[str, torch.Tensor]:
        """Per-env parameters for the model/data (all envs; absolute values where a nominal exists).

        Always: body_friction [N], foot_friction [N,4], base_com_offset [N,3], kp_scale / kd_scale /
        joint_*_scale [N,12], torque_delay [N] long, ext_force_b / ext_torque_b [N,3].
        With the matching nominal: body_mass [N,B], body_inertia_scale [N,B] (= mass ratio, for the
        inertia), base_com [N,3], joint_frictionloss / joint_damping / joint_armature / kp / kd [N,12].
        ``include_startup=False`` leaves out body_mass, body_inertia_scale and base_com, which the env writes
        into the model only at startup: the per-step resets need not compute them.
        """
        d, nom = self.draws, self.nominal
        out = dict(d)
        if "body_mass" in nom and include_startup:
            add = torch.zeros_like(d["link_mass_scale"])
            add[:, nom["base_body_index"]] = d["base_mass_add"]
            mass = ((nom["body_mass"] + add) * d["link_mass_scale"]).clamp(min=1e-3)
            out["body_mass"] = mass
            out["body_inertia_scale"] = mass / nom["body_mass"].clamp(min=1e-9)
        if "base_com" in nom and include_startup:
            out["base_com"] = nom["base_com"] + d["base_com_offset"]
        for key, scale in (("joint_frictionloss", "joint_friction_scale"), ("joint_damping", "joint_damping_scale"),
                           ("joint_armature", "joint_armature_scale"), ("kp", "kp_scale"), ("kd", "kd_scale")):
            if key in nom:
                out[key] = (nom[key] * d[scale]).clamp(min=0.0)
        return out

    def push_due(self, dt: float) -> tuple[torch.Tensor, torch.Tensor]:
        """(due [N] bool, delta_vel [N,6]) for this step of ``dt`` s; due envs get their next push in U(interval) s.

        As IsaacLab's interval events: every env's timer counts down by ``dt`` per step, whatever its episode
        does, and a push fires when it runs out.
        """
        zeros = torch.zeros(self.num_envs, 6, device=self.device)
        if not self._on("push"):
            return torch.zeros(self.num_envs, dtype=torch.bool, device=self.device), zeros
        p = self.cfg["push"]
        self.push_time_left_s.sub_(dt)
        due = self.push_time_left_s < 1e-6
        n = self.num_envs
        delta = torch.cat([self._uniform((n, 3), p["lin_vel"]), self._uniform((n, 3), p["ang_vel"])], dim=1)
        masked_assign(self.push_time_left_s, due, self._uniform((n,), p["interval_s"]))
        return due, torch.where(due[:, None], delta, zeros)

    def action_noise(self, actions: torch.Tensor) -> torch.Tensor:
        """actions + N(0, std) per step + the episode's bias (reference §1 action pipeline)."""
        if not self._on("action_noise"):
            return actions
        std = float(self.cfg["action_noise"]["std"])
        noise = std * self.random.randn(actions.shape)
        return actions + noise + self.action_bias

    def get_state(self) -> dict[str, torch.Tensor]:
        """Raw draws, action bias and push times, for exact resume."""
        state = {f"draw/{k}": v.clone() for k, v in self.draws.items()}
        state["action_bias"] = self.action_bias.clone()
        state["push_time_left_s"] = self.push_time_left_s.clone()
        return state

    def set_state(self, state: dict[str, torch.Tensor]) -> None:
        """Restore get_state() output."""
        for key, value in state.items():
            value = value.to(self.device).clone()
            if key.startswith("draw/") and key[5:] in self.draws:
                self.draws[key[5:]].copy_(value)  # in place: a captured CUDA graph holds these buffers
            elif key in ("action_bias", "push_time_left_s"):
                getattr(self, key).copy_(value)
            elif key == "next_push_s":  # saved before the timers ran across episodes: read as time left
                self.push_time_left_s.copy_(value)
            else:
                raise ValueError(f"unknown randomizer state key {key!r}")
