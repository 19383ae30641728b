"""Velocity estimator and fault classifier: layout, causality, and learning a synthetic task on CPU."""

from __future__ import annotations

import time

import pytest
import torch
from tensordict import TensorDict

from faultloco.modules import FaultClassifier, MoEActor, VelocityEstimator

try:
    from tests.toy_env import ToyFaultEnv
except ImportError:
    from toy_env import ToyFaultEnv

OBS_GROUPS = {"actor": ["policy"], "critic": ["critic"]}


def collect(num_envs: int, steps: int, seed: int) -> TensorDict:
    """Observations of the toy env under random actions, flattened to [num_envs * steps]."""
    env = ToyFaultEnv(num_envs=num_envs, seed=seed, max_episode_length=12)
    gen = torch.Generator().manual_seed(seed)
    out = []
    for _ in range(steps):
        obs, *_ = env.step(0.3 * torch.randn(num_envs, 12, generator=gen))
        out.append(obs)
    return torch.cat(out, dim=0)


@pytest.fixture(scope="module")
def data() -> tuple[TensorDict, TensorDict]:
    return collect(256, 20, seed=0), collect(128, 10, seed=1)


def test_history_layout_and_causality() -> None:
    h, f = 5, 48
    net = VelocityEstimator(h * f, type="tcn", history_length=h, channels=16)
    x = torch.randn(2, h * f)
    seq = x.reshape(2, h, f).transpose(1, 2)  # [B, F, H]: feature j of step t = x[b, t * F + j]
    assert torch.equal(seq[:, 7, 3], x[:, 3 * f + 7])
    # causal: outputs of the temporal blocks at step t do not depend on later steps
    full = net.body.blocks(seq)
    changed = seq.clone()
    changed[:, :, 3:] += 10.0
    out2 = net.body.blocks(changed)
    assert torch.allclose(full[:, :, :3], out2[:, :, :3])
    assert not torch.allclose(full[:, :, 3:], out2[:, :, 3:])
    assert net(x).shape == (2, 3) and net(x.reshape(1, 2, -1)).shape == (1, 2, 3)
    cls = FaultClassifier(h * f, 4, type="tcn", history_length=h, channels=16)
    assert cls(x).shape == (2, 4)
    assert VelocityEstimator(h * f, output_scale=2.0)(100 * x).abs().max() <= 2.0
    with pytest.raises(ValueError, match="multiple"):
        VelocityEstimator(241, type="tcn", history_length=5)


@pytest.mark.parametrize("net_type", ["mlp", "tcn"])
def test_estimator_and_classifier_learn(data: tuple[TensorDict, TensorDict], net_type: str) -> None:
    """Trained through actor.aux_losses on toy data: classifier >= 95 % and velocity RMSE < 0.1 m/s (held out),
    in about 1 s (mlp, 300 Adam steps) / 2 s (tcn, 150 steps) on an idle 2-core CPU.

    The toy velocity has an RMS of about 0.45 m/s, so predicting 0 gives RMSE ~0.45.
    """
    torch.manual_seed(0)
    train, test = data
    aux_cfg = {"type": net_type, "hidden_dims": [64, 64, 64], "channels": 16, "fc_dim": 32}
    actor = MoEActor(train[:8], OBS_GROUPS, "actor", 12, num_experts=4, encoder_hidden_dims=[16],
                     expert_hidden_dims=[], estimator_cfg=aux_cfg, classifier_cfg=aux_cfg,
                     aux_obs_normalization=True)  # fmt: skip
    actor.update_normalization(train)
    params = list(actor.estimator.parameters()) + list(actor.classifier.parameters())
    opt = torch.optim.Adam(params, lr=2e-3)
    before = actor.aux_metrics(test)
    t0 = time.time()
    gen = torch.Generator().manual_seed(0)
    for _ in range(300 if net_type == "mlp" else 150):
        idx = torch.randint(0, train.batch_size[0], (256,), generator=gen)
        losses = actor.aux_losses(train[idx])
        opt.zero_grad()
        (losses["vel_est"] + losses["fault_cls"]).backward()
        opt.step()
    elapsed = time.time() - t0
    m = actor.aux_metrics(test)
    print(f"{net_type}: {elapsed:.1f}s before {before} after acc {m['Aux/fault_cls_acc']:.3f} "
          f"rmse {m['Aux/vel_rmse']:.3f}")  # fmt: skip
    assert before["Aux/fault_cls_acc"] < 0.6 and before["Aux/vel_rmse"] > 0.3
    assert m["Aux/fault_cls_acc"] >= 0.95
    assert m["Aux/routing_acc"] >= 0.95
    assert m["Aux/vel_rmse"] < 0.1


def test_masked_columns_hide_those_inputs_only() -> None:
    """A masked column cannot change the output (in forward and in the exports, which copy the module); others can.
    The mask is rebuilt from the config, not stored: a checkpoint without it loads."""
    torch.manual_seed(0)
    net = FaultClassifier(10, 3, history_length=1, masked_columns=[[2, 5], [8, 10]])
    x = torch.randn(4, 10)
    y = net(x)
    hidden = x.clone()
    hidden[:, 2:5] += 5.0
    hidden[:, 8:] -= 3.0
    assert torch.equal(net(hidden), y)
    assert net(x.reshape(2, 2, 10)).shape == (2, 2, 3)  # leading dims are kept
    scripted = torch.jit.script(net)  # the TorchScript export path
    assert torch.allclose(scripted(hidden), y, atol=1e-6)
    shown = x.clone()
    shown[:, 5] += 1.0
    assert not torch.allclose(net(shown), y)
    assert "input_keep" not in net.state_dict()
    plain = FaultClassifier(10, 3, history_length=1)
    plain.load_state_dict(net.state_dict())  # same parameters, strict: the mask adds no key
    with pytest.raises(ValueError, match="outside the input of dim 10"):
        FaultClassifier(10, 3, history_length=1, masked_columns=[[8, 12]])
    with pytest.raises(ValueError, match="build the model through FaultLocoRunner"):
        FaultClassifier(10, 3, history_length=1, masked_terms=["last_action"])


def test_runner_turns_masked_terms_into_every_history_slot(flat_env) -> None:
    """``masked_terms: [last_action]`` becomes the 5 history slots of last_action in the estimator group (per-frame
    offset 36..48 of 48 features); an unknown term is an error that lists the group's terms."""
    from faultloco.runners import fill_model_cfg_from_env

    cls_cfg = {"type": "mlp", "masked_terms": ["last_action"]}
    cfg = {"class_name": "faultloco.modules:MoEActor", "classifier_cfg": cls_cfg}
    filled = fill_model_cfg_from_env(cfg, flat_env)
    assert filled["classifier_cfg"]["masked_columns"] == [[36 + 48 * k, 48 + 48 * k] for k in range(5)]
    assert "masked_columns" not in cfg["classifier_cfg"]  # the caller's config is left alone
    cfg["classifier_cfg"]["masked_terms"] = ["last_actions"]
    with pytest.raises(ValueError, match=r"\['last_actions'\] are not terms of group 'estimator'.*joint_vel"):
        fill_model_cfg_from_env(cfg, flat_env)
