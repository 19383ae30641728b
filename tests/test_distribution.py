"""The sync-free Gaussian of the MLP baseline: rsl_rl's distribution, sampled without torch.normal."""

import torch
from tensordict import TensorDict

from rsl_rl.models import MLPModel
from rsl_rl.modules.distribution import GaussianDistribution

from faultloco.modules import SyncFreeGaussianDistribution


def _pair(std_type: str):
    torch.manual_seed(0)
    ours, stock = SyncFreeGaussianDistribution(3, init_std=0.7, std_type=std_type), GaussianDistribution(
        3, init_std=0.7, std_type=std_type)
    mean = torch.tensor([[0.5, -1.0, 2.0]]).expand(20000, 3)
    ours.update(mean)
    stock.update(mean)
    return ours, stock, mean


def test_samples_without_torch_normal(monkeypatch):
    ours, _, _ = _pair("scalar")

    def forbidden(*args, **kwargs):
        raise AssertionError("torch.normal syncs the host")

    monkeypatch.setattr(torch, "normal", forbidden)
    ours.sample()


def test_same_distribution_as_rsl_rl():
    for std_type in ("scalar", "log"):
        ours, stock, mean = _pair(std_type)
        x = ours.sample()
        assert torch.allclose(x.mean(0), mean[0], atol=0.03)
        assert torch.allclose(x.std(0), torch.full((3,), 0.7), atol=0.02)
        assert torch.allclose(ours.log_prob(x), stock.log_prob(x))
        assert torch.allclose(ours.entropy, stock.entropy)


def test_mlp_model_loads_a_stock_gaussian_checkpoint():
    obs = TensorDict({"policy": torch.randn(4, 5)}, batch_size=[4])
    groups = {"actor": ["policy"]}
    stock = MLPModel(obs, groups, "actor", 3, hidden_dims=[8], distribution_cfg={"class_name": "GaussianDistribution"})
    ours = MLPModel(obs, groups, "actor", 3, hidden_dims=[8],
                    distribution_cfg={"class_name": "faultloco.modules:SyncFreeGaussianDistribution"})
    assert isinstance(ours.distribution, SyncFreeGaussianDistribution)
    ours.load_state_dict(stock.state_dict())
    assert torch.equal(ours(obs), stock(obs))  # deterministic output: same weights, same actions
