"""Refine a trained MoE's fault classifier (and velocity estimator) on the data its own routing produces.

PPO trains the classifier and estimator only on label-routed rollouts, where the right expert always drives.
Deployed, the classifier picks the expert itself, and everything it then sees is driven by its own choices, a
state distribution it has never been trained on (the covariate shift DAgger was made for). Worse, under label
routing the driving expert is a perfect predictor of the label: a classifier can reach full training accuracy by
recognising the expert's action signature instead of the fault, and then confirms whatever expert it picked
(``results/scripts/probe_routing_shortcut.py`` measures this).

Both networks get no PPO gradient (the actor reads their outputs detached), so they can be refined after
training without touching the policy. Each round here drives every env with a router drawn per episode:

- ``classifier``: the classifier routes by the deployment rule (``classifier_route``, with the run's gate);
- ``label``: the true expert drives (the training distribution, so nothing is forgotten);
- ``random``: a uniformly drawn expert, re-drawn with probability ``switch_prob`` per step. The driving expert
  then carries no information about the fault, so only the fault's own signature predicts the label.

The velocity input is the estimator's (deployment). Every step's estimator history is stored with its true fault
class and velocity; after each round both networks train on everything collected so far (DAgger's aggregate).
The classifier's accuracy on a round's fresh data under classifier routing, taken before training on it, is the
honest measure of progress; it is reported per round.
"""

from __future__ import annotations

import copy
from dataclasses import asdict, dataclass, field

import torch

from faultloco.modules.moe import classifier_route

ROUTERS = ("classifier", "label", "random")
NETS = ("classifier", "estimator")


@dataclass
class RefineConfig:
    """Settings of :func:`refine_aux_networks`."""

    rounds: int = 3
    steps_per_round: int = 250
    epochs: int = 5
    batch_size: int = 4096
    learning_rate: float = 1.0e-3
    nets: tuple[str, ...] = NETS
    router_mix: dict[str, float] = field(default_factory=lambda: {"classifier": 0.5, "label": 0.25, "random": 0.25})
    switch_prob: float = 0.01
    seed: int = 0

    def check(self) -> None:
        for name in ("rounds", "steps_per_round", "epochs", "batch_size"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"refine: {name}={getattr(self, name)} must be >= 1")
        if not self.learning_rate > 0:
            raise ValueError(f"refine: learning_rate={self.learning_rate} must be > 0")
        bad = [n for n in self.nets if n not in NETS]
        if bad or not self.nets:
            raise ValueError(f"refine: nets {list(self.nets)} must be a non-empty subset of {list(NETS)}")
        bad = [r for r in self.router_mix if r not in ROUTERS]
        if bad:
            raise ValueError(f"refine: unknown routers {bad} in router_mix; valid: {list(ROUTERS)}")
        if any(w < 0 for w in self.router_mix.values()) or sum(self.router_mix.values()) <= 0:
            raise ValueError(f"refine: router_mix weights {self.router_mix} must be >= 0 with a positive sum")
        if not 0.0 <= self.switch_prob <= 1.0:
            raise ValueError(f"refine: switch_prob={self.switch_prob} must be in [0, 1]")


class _Routers:
    """Per-env router (drawn at every episode start) and the expert each env is driven by."""

    def __init__(self, cfg: RefineConfig, num_envs: int, num_experts: int, device: str) -> None:
        self.names = [r for r in ROUTERS if cfg.router_mix.get(r, 0.0) > 0]
        w = torch.tensor([cfg.router_mix[r] for r in self.names], dtype=torch.float)
        self.probs = (w / w.sum()).to(device)
        self.num_experts, self.switch_prob = num_experts, cfg.switch_prob
        self.gen = torch.Generator(device=device).manual_seed(cfg.seed)
        self.router = torch.zeros(num_envs, dtype=torch.long, device=device)
        self.random_expert = torch.zeros(num_envs, dtype=torch.long, device=device)
        self.redraw(torch.ones(num_envs, dtype=torch.bool, device=device))

    def redraw(self, mask: torch.Tensor) -> None:
        n = mask.shape[0]
        fresh = torch.multinomial(self.probs, n, replacement=True, generator=self.gen)
        self.router = torch.where(mask, fresh, self.router)
        self._redraw_random(mask)

    def _redraw_random(self, mask: torch.Tensor) -> None:
        fresh = torch.randint(self.num_experts, mask.shape, device=mask.device, generator=self.gen)
        self.random_expert = torch.where(mask, fresh, self.random_expert)

    def is_(self, name: str) -> torch.Tensor:
        if name not in self.names:
            return torch.zeros_like(self.router, dtype=torch.bool)
        return self.router == self.names.index(name)

    def expert(self, classifier_expert: torch.Tensor, label_expert: torch.Tensor) -> torch.Tensor:
        switch = torch.rand(self.router.shape, device=self.router.device, generator=self.gen) < self.switch_prob
        self._redraw_random(switch)
        out = torch.where(self.is_("classifier"), classifier_expert, label_expert)
        return torch.where(self.is_("random"), self.random_expert, out)


@torch.no_grad()
def collect_round(env, actor, routers: _Routers, steps: int, obs) -> tuple[dict[str, torch.Tensor], dict, object]:
    """Drive ``env`` for ``steps`` steps under the per-env routers; returns the samples (on the env's device), the
    round's statistics and the last observation (the next round continues from it)."""
    hist, cls, vel = [], [], []
    correct = {r: torch.zeros((), device=env.device) for r in routers.names}
    count = {r: torch.zeros((), device=env.device) for r in routers.names}
    expert_shape = obs[actor.expert_group].shape
    for _ in range(steps):
        logits = actor.fault_logits(obs)
        pred = logits.argmax(-1)
        label = obs[actor.fault_class_group].reshape(-1).long()
        for r in routers.names:
            m = routers.is_(r)
            correct[r] += ((pred == label) & m).sum()
            count[r] += m.sum()
        hist.append(obs[actor.estimator_group].clone())  # the pool stays on the env's device: no sync per step
        cls.append(label.clone())
        vel.append(obs[actor.vel_label_group].clone())
        # the deployment rule itself (argmax, or the confidence gate of classifier_min_prob)
        cls_expert = classifier_route(logits, actor.class_to_expert, actor.classifier_min_prob,
                                      actor.classifier_fallback_expert)
        label_expert = obs[actor.expert_group].reshape(-1).long()
        driven = obs.copy()  # shallow: the expert slot is replaced, the rest shared
        driven[actor.expert_group] = routers.expert(cls_expert, label_expert).reshape(expert_shape).to(
            obs[actor.expert_group].dtype)
        obs, _, dones, _ = env.step(actor(driven))
        routers.redraw(dones.bool())
    stats = {f"cls_acc_{r}_routed": float(correct[r] / count[r].clamp(min=1)) for r in routers.names}
    stats["samples"] = steps * env.num_envs
    data = {"history": torch.cat(hist), "fault_class": torch.cat(cls), "base_lin_vel": torch.cat(vel)}
    return data, stats, obs


def train_round(actor, data: dict[str, torch.Tensor], cfg: RefineConfig, gen: torch.Generator) -> dict[str, float]:
    """Train the chosen aux networks on ``data`` (all rounds so far) for ``cfg.epochs`` epochs; mean losses."""
    nets = {"classifier": actor.classifier, "estimator": actor.estimator}
    params = [p for n in cfg.nets for p in nets[n].parameters()]
    optimizer = torch.optim.Adam(params, lr=cfg.learning_rate)
    device = next(iter(params)).device
    n = data["history"].shape[0]
    sums = {n_: torch.zeros((), device=device) for n_ in cfg.nets}  # on the device: no sync per batch
    batches = 0
    for net in cfg.nets:
        nets[net].train()
    for _ in range(cfg.epochs):
        perm = torch.randperm(n, generator=gen)
        for start in range(0, n, cfg.batch_size):
            idx = perm[start : start + cfg.batch_size].to(data["history"].device)
            hist = data["history"][idx].to(device)
            labels = {"classifier": data["fault_class"][idx].to(device),
                      "estimator": data["base_lin_vel"][idx].to(device)}
            with torch.no_grad():
                est_in = actor.aux_normalizer(hist)  # frozen: the policy's own normalizer stays as trained
            losses = {name: nets[name].loss(nets[name](est_in), labels[name]) for name in cfg.nets}
            optimizer.zero_grad()
            sum(losses.values()).backward()
            optimizer.step()
            for k, v in losses.items():
                sums[k] += v.detach()
            batches += 1
    for net in cfg.nets:
        nets[net].eval()
    return {f"loss_{k}": float(v) / max(batches, 1) for k, v in sums.items()}


def refine_aux_networks(env, actor, cfg: RefineConfig, log=print) -> list[dict]:
    """Run ``cfg.rounds`` DAgger rounds on ``actor`` (a MoEActor, refined in place); returns per-round stats."""
    cfg.check()
    from faultloco.modules.gated import GatedMoEActor

    if isinstance(actor, GatedMoEActor) or not hasattr(actor, "class_to_expert"):
        raise ValueError(f"refine: {type(actor).__name__} is not routed by its classifier (needs a MoEActor)")
    for net in cfg.nets:
        if getattr(actor, net, None) is None:
            raise ValueError(f"refine: the actor has no {net} to refine")
    if "classifier" in cfg.router_mix and cfg.router_mix["classifier"] > 0 and actor.classifier is None:
        raise ValueError("refine: router 'classifier' needs the actor's fault classifier")
    saved = actor.training, actor.eval_routing, actor.eval_velocity_input
    actor.eval()
    actor.eval_routing = "label"  # the expert comes in through the observation's expert slot (see collect_round)
    actor.eval_velocity_input = "estimator" if actor.estimator is not None else "true"
    try:
        return _refine_rounds(env, actor, cfg, log)
    finally:  # the caller's actor keeps its own deployment settings
        actor.train(saved[0])
        actor.eval_routing, actor.eval_velocity_input = saved[1], saved[2]


def _refine_rounds(env, actor, cfg: RefineConfig, log) -> list[dict]:
    routers = _Routers(cfg, env.num_envs, actor.num_experts, str(env.device))
    gen = torch.Generator().manual_seed(cfg.seed)
    obs = env.get_observations()
    pool: dict[str, list[torch.Tensor]] = {"history": [], "fault_class": [], "base_lin_vel": []}
    history = []
    for r in range(cfg.rounds):
        data, stats, obs = collect_round(env, actor, routers, cfg.steps_per_round, obs)
        for k in pool:
            pool[k].append(data[k])
        merged = {k: torch.cat(v) for k, v in pool.items()}
        stats.update(train_round(actor, merged, cfg, gen))
        stats["round"], stats["pool"] = r, int(merged["history"].shape[0])
        history.append(stats)
        log(f"[refine] round {r}: " + ", ".join(f"{k} {v:.4g}" if isinstance(v, float) else f"{k} {v}"
                                               for k, v in stats.items() if k != "round"))
    return history


def settings_of(cfg: RefineConfig) -> dict:
    out = asdict(cfg)
    out["nets"] = list(cfg.nets)
    return copy.deepcopy(out)
