"""faultloco training pieces on rsl-rl 5.5: FaultPPO (PPO + auxiliary losses), FaultLocoRunner, ONNX export."""

from .export import count_if_nodes, export_policy_onnx, model_report, onnx_latency, verify_onnx
from .ppo import FaultPPO
from .runner import (
    FaultLocoRunner,
    FaultLogger,
    PolicyOnlyCheckpointError,
    check_state_dict_compatible,
    fill_algorithm_cfg_from_env,
    fill_model_cfg_from_env,
    policy_only_checkpoint,
)

__all__ = [
    "FaultLocoRunner",
    "FaultLogger",
    "FaultPPO",
    "PolicyOnlyCheckpointError",
    "check_state_dict_compatible",
    "count_if_nodes",
    "export_policy_onnx",
    "fill_algorithm_cfg_from_env",
    "fill_model_cfg_from_env",
    "model_report",
    "onnx_latency",
    "policy_only_checkpoint",
    "verify_onnx",
]
