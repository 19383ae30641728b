"""faultloco models for rsl-rl 5.x: fault-aware MoE actor/critic, learned-gating MoE, auxiliary networks.

Name them in a train_cfg as ``"faultloco.modules:MoEActor"``, ``"faultloco.modules:MoECritic"``,
``"faultloco.modules:GatedMoEActor"``; the monolithic baseline is rsl_rl's own ``MLPModel``
with ``"faultloco.modules:SyncFreeGaussianDistribution"`` (rsl_rl's Gaussian without a host sync per sample).
"""

from .aux import FaultClassifier, HistoryNet, VelocityEstimator, build_aux_net
from .distribution import MoEGaussianDistribution, SyncFreeGaussianDistribution
from .gated import GatedMoEActor
from .moe import ExpertHead, MoEActor, MoECritic, classifier_route

__all__ = [
    "ExpertHead",
    "FaultClassifier",
    "GatedMoEActor",
    "HistoryNet",
    "MoEActor",
    "MoECritic",
    "MoEGaussianDistribution",
    "SyncFreeGaussianDistribution",
    "VelocityEstimator",
    "build_aux_net",
    "classifier_route",
]
