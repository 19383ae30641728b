"""An exported faultloco ONNX policy run with onnxruntime, batch 1 (faultloco/runners/export.py).

MoE graphs take ``policy_obs`` [1,P], ``estimator_obs`` [1,E], ``expert_override`` [1] int64 (-1: the fault
classifier routes) and return ``actions``, ``base_lin_vel``, ``fault_logits``, ``expert``. Graphs without the
auxiliary inputs/outputs (an MLP actor) are fed what they declare; missing outputs come back as None.
"""

from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np

__all__ = ["OnnxPolicy", "PolicyOutput"]


@dataclass
class PolicyOutput:
    actions: np.ndarray  # [12] raw network output, type-major
    base_lin_vel: np.ndarray | None  # [3] the estimator's velocity
    fault_logits: np.ndarray | None  # [C]
    expert: int | None  # the expert that produced the actions


class OnnxPolicy:
    """One onnxruntime session; ``policy_dim`` / ``estimator_dim`` / ``num_fault_classes`` from the graph."""

    def __init__(self, path: str, threads: int = 1) -> None:
        import onnxruntime as ort

        opts = ort.SessionOptions()
        opts.intra_op_num_threads = threads
        opts.inter_op_num_threads = 1
        self.path = path
        self.session = ort.InferenceSession(path, sess_options=opts, providers=["CPUExecutionProvider"])
        self.inputs = {i.name: i for i in self.session.get_inputs()}
        self.output_names = [o.name for o in self.session.get_outputs()]
        names = list(self.inputs)
        self._policy_name = "policy_obs" if "policy_obs" in self.inputs else names[0]
        self.policy_dim = int(self.inputs[self._policy_name].shape[-1])
        est = self.inputs.get("estimator_obs")
        self.estimator_dim = int(est.shape[-1]) if est is not None else 0
        self.has_override = "expert_override" in self.inputs
        shapes = {o.name: o.shape for o in self.session.get_outputs()}
        self.num_fault_classes = int(shapes["fault_logits"][-1]) if "fault_logits" in shapes else 0
        meta = self.session.get_modelmeta().custom_metadata_map
        self.metadata = {k: _maybe_json(v) for k, v in meta.items()}
        # A monolithic MLP baseline (rsl-rl MLPModel export) has one input: [policy group, fault one-hot].
        self.is_mlp = "policy_obs" not in self.inputs
        self.proprio_dim = self._proprio_dim()

    def _proprio_dim(self) -> int:
        """Width of the policy group inside the first input (the MLP's input also holds the fault one-hot)."""
        if not self.is_mlp:
            return self.policy_dim
        dims = self.metadata.get("obs_dims")
        if isinstance(dims, dict) and "policy" in dims:
            return int(dims["policy"])
        flat, rough = 216, 385  # docs/observations.md; exports without metadata: the largest that fits
        return rough if self.policy_dim >= rough else flat

    def __call__(self, policy_obs: np.ndarray, estimator_obs: np.ndarray | None = None,
                 override: int = -1) -> PolicyOutput:
        feed = {self._policy_name: policy_obs.reshape(1, -1).astype(np.float32)}
        if self.estimator_dim:
            feed["estimator_obs"] = estimator_obs.reshape(1, -1).astype(np.float32)
        if self.has_override:
            feed["expert_override"] = np.array([override], dtype=np.int64)
        out = dict(zip(self.output_names, self.session.run(None, feed)))
        actions = out.get("actions", next(iter(out.values())))
        vel, logits, expert = out.get("base_lin_vel"), out.get("fault_logits"), out.get("expert")
        return PolicyOutput(
            actions=np.asarray(actions, dtype=np.float64).reshape(-1),
            base_lin_vel=None if vel is None else np.asarray(vel, dtype=np.float64).reshape(-1),
            fault_logits=None if logits is None else np.asarray(logits, dtype=np.float64).reshape(-1),
            expert=None if expert is None else int(np.asarray(expert).reshape(-1)[0]),
        )


def _maybe_json(text: str):
    try:
        return json.loads(text)
    except (TypeError, ValueError):
        return text
