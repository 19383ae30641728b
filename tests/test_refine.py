"""DAgger refinement of the MoE's aux networks: routers, the training step, and config checks (no env)."""

from __future__ import annotations

import pytest
import torch

from faultloco.modules import FaultClassifier
from faultloco.runners.refine import RefineConfig, _Routers, train_round


def _routers(mix: dict[str, float], n: int = 4000, switch_prob: float = 0.0, experts: int = 4) -> _Routers:
    return _Routers(RefineConfig(router_mix=mix, switch_prob=switch_prob), n, experts, "cpu")


def test_each_router_drives_with_its_own_expert() -> None:
    n = 4000
    cls_expert, label_expert = torch.full((n,), 3), torch.randint(4, (n,))
    assert torch.equal(_routers({"classifier": 1.0}).expert(cls_expert, label_expert), cls_expert)
    assert torch.equal(_routers({"label": 1.0}).expert(cls_expert, label_expert), label_expert)
    rnd = _routers({"random": 1.0}).expert(cls_expert, label_expert)
    # the random router's expert carries no information about the label: every (label, expert) pair is as common
    pairs = torch.bincount(label_expert * 4 + rnd, minlength=16).float() / n
    assert pairs.min() > 0.04 and pairs.max() < 0.09, pairs


def test_router_shares_follow_the_mix_and_redraw_only_where_asked() -> None:
    r = _routers({"classifier": 0.5, "label": 0.25, "random": 0.25}, n=8000)
    shares = [float(r.is_(name).float().mean()) for name in ("classifier", "label", "random")]
    assert shares == pytest.approx([0.5, 0.25, 0.25], abs=0.03)
    before = r.router.clone()
    mask = torch.zeros(8000, dtype=torch.bool)
    mask[:100] = True
    r.redraw(mask)
    assert torch.equal(r.router[100:], before[100:])


def test_random_expert_is_held_unless_switched() -> None:
    held = _routers({"random": 1.0}, switch_prob=0.0)
    dummy = torch.zeros(4000, dtype=torch.long)
    first = held.expert(dummy, dummy)
    assert torch.equal(held.expert(dummy, dummy), first)
    switching = _routers({"random": 1.0}, switch_prob=1.0)
    a, b = switching.expert(dummy, dummy), switching.expert(dummy, dummy)
    assert 0.6 < float((a != b).float().mean()) < 0.9  # a fresh uniform draw differs with probability 3/4


class _Actor(torch.nn.Module):
    def __init__(self) -> None:
        super().__init__()
        self.aux_normalizer = torch.nn.Identity()
        self.classifier = FaultClassifier(6, 2, history_length=1, hidden_dims=[16])
        self.estimator = None


def test_train_round_learns_the_pool_and_touches_only_the_chosen_nets() -> None:
    torch.manual_seed(0)
    hist = torch.randn(2048, 6)
    data = {"history": hist, "fault_class": (hist[:, 0] > 0).long(), "base_lin_vel": torch.zeros(2048, 3)}
    actor = _Actor()
    cfg = RefineConfig(epochs=30, batch_size=256, learning_rate=3e-3, nets=("classifier",))
    first = train_round(actor, data, RefineConfig(epochs=1, batch_size=256, nets=("classifier",)), torch.Generator())
    last = train_round(actor, data, cfg, torch.Generator().manual_seed(1))
    assert last["loss_classifier"] < 0.5 * first["loss_classifier"]
    acc = (actor.classifier(hist).argmax(-1) == data["fault_class"]).float().mean()
    assert acc > 0.95 and not actor.classifier.training


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"rounds": 0}, "rounds=0 must be >= 1"),
        ({"nets": ("policy",)}, "must be a non-empty subset"),
        ({"router_mix": {"classifier": 1.0, "oracle": 1.0}}, "unknown routers ['oracle']"),
        ({"router_mix": {"classifier": 0.0}}, "positive sum"),
        ({"switch_prob": 1.5}, "switch_prob=1.5"),
    ],
)
def test_bad_settings_name_the_problem(kwargs: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message.replace("[", r"\[").replace("]", r"\]")):
        RefineConfig(**kwargs).check()


def test_refine_gives_the_actor_back_with_its_own_deployment_settings(monkeypatch) -> None:
    """Refining routes by label internally; afterwards (also after an error) the caller's actor routes and reads
    its velocity as before, in the mode it was in."""
    import faultloco.runners.refine as refine

    actor = torch.nn.Module()
    actor.class_to_expert = torch.arange(4)
    actor.classifier, actor.estimator = torch.nn.Linear(6, 4), torch.nn.Linear(6, 3)
    actor.eval_routing, actor.eval_velocity_input = "classifier", "true"
    seen = {}

    def rounds(env, a, cfg, log):
        seen.update(routing=a.eval_routing, velocity=a.eval_velocity_input, training=a.training)
        raise RuntimeError("collection failed")

    monkeypatch.setattr(refine, "_refine_rounds", rounds)
    actor.train()
    with pytest.raises(RuntimeError, match="collection failed"):
        refine.refine_aux_networks(None, actor, RefineConfig())
    assert seen == {"routing": "label", "velocity": "estimator", "training": False}
    assert (actor.eval_routing, actor.eval_velocity_input, actor.training) == ("classifier", "true", True)
