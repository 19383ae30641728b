"""Fault-aware Mixture-of-Experts actor and critic for rsl-rl 5.x.

Both classes honour the rsl-rl 5.x model contract (docs/rsl_rl.md §4.4): they are built as
``Cls(obs, obs_groups, obs_set, output_dim, **cfg)`` and can be named ``"faultloco.modules:MoEActor"`` /
``"faultloco.modules:MoECritic"`` in a train_cfg.

Structure (paper Sec. II-A, reference.md §7.1)::

    o (actor groups, vel slot optionally replaced by the estimator) -> [normalizer] -> encoder z(o)
      -> K expert heads e_k(z) -> one-hot selection by the expert index -> a

Size split. A paper size ``[h1, h2, h3]`` ("Large" [128,128,128], "Medium" [64,64,64], "Small" [32,32,32]) maps to
``encoder_hidden_dims = [h1, h2]`` (Linear-act, Linear-act: the shared latent is ``h2``) and
``expert_hidden_dims = [h3]`` (each expert: Linear(h2, h3)-act-Linear(h3, d_k)). This is the released
``use_shared_layers="backbone"`` split (reference.md §7.1).

Routing (actor). The expert index comes from

- ``"label"``: the ``expert`` observation group (ground truth from the env);
- ``"classifier"``: ``class_to_expert[argmax(FaultClassifier(estimator history))]``;
- ``"scheduled"``: per sample, the classifier with probability p, else the label; p ramps linearly from 0 to 1
  between ``routing_schedule = [start_update, end_update]``. The update count is the registered buffer
  ``update_counter`` (saved in the state_dict), advanced by ``step_schedule()`` once per PPO update. With
  ``schedule_hold_steps = H > 1`` a sample's draw persists over rollout steps (redrawn with probability 1/H per
  step, :func:`held_bernoulli`): the marginal stays p, but the policy then acts on its classifier for stretches of
  about H steps, as it does at deployment, and the classifier sees the gait a wrong expert produces. With
  independent draws per step (H = 1) a misrouted step is undone at the next one with probability 1 - p.

The base velocity slot ``vel_obs_slice`` of the actor input is filled from ``velocity_input``: ``"true"`` (as in
the obs), ``"estimator"`` (the detached VelocityEstimator prediction) or ``"scheduled"`` (``velocity_schedule``).
In eval mode ``eval_routing`` (default ``"classifier"``) and ``eval_velocity_input`` (default ``"estimator"``)
apply; the ONNX export uses them too.

PPO consistency. When the routing or the velocity input is not a deterministic function of the stored
observation (classifier / scheduled / estimator), the actor records its rollout decisions
(``decision_record_spec()`` / ``last_decision_record()``); ``faultloco.runners.FaultPPO`` stores them as extra
observation keys, and in training mode the actor reuses a recorded decision found in the obs. So the update
re-evaluates exactly the distribution that generated the action.

Dispatch. With autograd on (training), ``train_dispatch="dense"`` runs every head on every sample and keeps the
routed head's output (every expert parameter gets a gradient, exactly 0 for unselected experts: DDP-safe); heads
of one hidden layer are evaluated together, in two matmuls (stacked hidden layers, block-diagonal output layers);
``"sparse"`` runs each head on its own samples and touches the parameters of empty experts with a zero term
(also DDP-safe). Without autograd or in eval mode, ``inference_dispatch="sparse"`` (default) groups samples by
expert and runs each head on its subset only (C_active = C_enc + C_k per sample); ``"dense"`` avoids the
per-expert host syncs, which can be faster for huge GPU batches. ``"grouped_mm"`` (either setting; heads of one
hidden layer) is sparse without host syncs: samples sorted by expert, one ``torch._grouped_mm`` per layer with the
group boundaries on the device, unsorted; so it can run inside a captured PPO update (issue 6, experimental).
"""

from __future__ import annotations

import copy

import torch
import torch.nn as nn
import torch.nn.functional as F
from tensordict import TensorDict

from rsl_rl.modules import MLP, EmpiricalNormalization, HiddenState
from rsl_rl.utils import resolve_class, resolve_nn_activation, unpad_trajectories

from .aux import HistoryNet, build_aux_net
from .distribution import MoEGaussianDistribution
from .expert_rows import expert_counts, expert_one_hot, expert_rows

__all__ = [
    "MoEActor", "MoECritic", "ExpertHead", "classifier_route", "make_mlp", "ROUTING_MODES", "VELOCITY_MODES",
]

ROUTING_MODES = ("label", "classifier", "scheduled")
VELOCITY_MODES = ("true", "estimator", "scheduled")

RECORD_EXPERT_KEY = "moe_expert_used"
RECORD_VEL_KEY = "moe_vel_used"


def make_mlp(
    input_dim: int, output_dim: int, hidden_dims: list[int], activation: str, last_activation: str | None = None
) -> nn.Module:
    """rsl_rl ``MLP``, or a single Linear (+ activation) when there are no hidden layers."""
    hidden_dims = list(hidden_dims)
    if hidden_dims:
        return MLP(input_dim, output_dim, hidden_dims, activation, last_activation)
    layers: list[nn.Module] = [nn.Linear(input_dim, output_dim)]
    if last_activation is not None:
        layers.append(resolve_nn_activation(last_activation))
    return nn.Sequential(*layers)


def make_encoder(input_dim: int, hidden_dims: list[int], activation: str) -> tuple[nn.Module, int]:
    """Shared encoder ``input -> h1 -> ... -> h_n`` with an activation after every layer; ``[]`` = identity."""
    hidden_dims = list(hidden_dims)
    if not hidden_dims:
        return nn.Identity(), input_dim
    return make_mlp(input_dim, hidden_dims[-1], hidden_dims[:-1], activation, last_activation=activation), hidden_dims[
        -1
    ]


class ExpertHead(nn.Module):
    """One expert: ``MLP(latent -> expert_hidden -> d_k)`` mapped back to ``out_dim`` (others exactly 0)."""

    def __init__(
        self, latent_dim: int, hidden_dims: list[int], out_dim: int, joints: list[int] | None, activation: str
    ) -> None:
        super().__init__()
        self.out_dim = int(out_dim)
        if joints is not None:
            joints = [int(j) for j in joints]
            if len(set(joints)) != len(joints) or min(joints) < 0 or max(joints) >= out_dim:
                raise ValueError(f"expert joints {joints} must be distinct indices in [0, {out_dim})")
        self.full = joints is None or joints == list(range(out_dim))
        self.num_outputs = self.out_dim if joints is None else len(joints)
        self.mlp = make_mlp(latent_dim, self.num_outputs, hidden_dims, activation)
        self.register_buffer("joints", torch.tensor(joints if joints is not None else list(range(out_dim))))

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        y = self.mlp(z)
        if self.full:
            return y
        return y.new_zeros(y.shape[0], self.out_dim).index_copy(1, self.joints, y)

    def full_output_layer(self) -> tuple[torch.Tensor, torch.Tensor]:
        """The last layer's weight ``[out_dim, H]`` and bias ``[out_dim]``, zero rows for joints it does not drive."""
        last = self.mlp[-1]
        if self.full:
            return last.weight, last.bias
        weight = last.weight.new_zeros(self.out_dim, last.in_features).index_copy(0, self.joints, last.weight)
        return weight, last.bias.new_zeros(self.out_dim).index_copy(0, self.joints, last.bias)


def classifier_route(
    logits: torch.Tensor, class_to_expert: torch.Tensor, min_prob: float, fallback: int
) -> torch.Tensor:
    """Expert of the classifier's most likely class, ``class_to_expert[argmax logits]``; with ``min_prob > 0``,
    the ``fallback`` expert (the healthy one) wherever that class's probability is below ``min_prob``.

    The plain argmax is the paper's rule. The threshold is for deployment from reset: a standing robot's
    history says nothing about its fault, and an argmax there picks a fault expert whose action signature a
    classifier trained only under label routing then keeps confirming (``docs/results.md``, tenth session;
    ``faultloco-refine`` removes the cause).
    """
    expert = class_to_expert[logits.argmax(dim=-1)]
    if min_prob <= 0.0:
        return expert
    confident = torch.softmax(logits.float(), dim=-1).amax(dim=-1) >= min_prob
    return torch.where(confident, expert, torch.full_like(expert, fallback))


def stacked_heads_dense(
    z: torch.Tensor, expert: torch.Tensor, w1: list[torch.Tensor], b1: list[torch.Tensor], act: nn.Module,
    w2: list[torch.Tensor], b2: list[torch.Tensor], linear=F.linear,
) -> torch.Tensor:  # fmt: skip
    """K one-hidden-layer heads (``w1[k]`` [H, L], ``w2[k]`` [D, H], as nn.Linear holds them) on every sample, in
    two matmuls instead of two per head, then each sample's own head's output.

    The hidden layers are stacked into one ``[K*H, L]`` matmul and the output layers into one block-diagonal
    ``[K*D, K*H]`` matmul whose off-diagonal blocks are exact zeros, so each head's parameters get exactly the
    gradient of a per-head loop; only the float summation order differs. ``linear``: ``F.linear`` or a drop-in
    (:func:`faultloco.modules.bias_grad.linear`)."""
    k, d_out = len(w1), w2[0].shape[0]
    hidden = act(linear(z, torch.cat(w1), torch.cat(b1)))
    y = linear(hidden, torch.block_diag(*w2), torch.cat(b2)).view(z.shape[0], k, d_out)
    return y.gather(1, expert.view(-1, 1, 1).expand(-1, 1, d_out)).squeeze(1)


def stacked_heads_grouped_mm(
    z: torch.Tensor, expert: torch.Tensor, w1: list[torch.Tensor], b1: list[torch.Tensor], act: nn.Module,
    w2: list[torch.Tensor], b2: list[torch.Tensor],
) -> torch.Tensor:  # fmt: skip
    """The same heads, each sample through its own head only, without a host sync: sort the samples by expert,
    one ``torch._grouped_mm`` per layer (group ends as a device tensor), unsort. Every head's parameters stay in
    the autograd graph (an empty group gets a zero gradient)."""
    k, d_out = len(w1), w2[0].shape[0]
    pad = -d_out % 8  # grouped_mm wants 16-byte aligned rows: zero columns up to a multiple of 8
    order = torch.argsort(expert)
    ends = expert_counts(expert, k).cumsum(0).to(torch.int32)
    sorted_expert = expert[order]
    x = z[order]
    hidden = torch._grouped_mm(x, torch.stack(w1).transpose(1, 2).to(x.dtype), offs=ends)
    hidden = act(hidden + expert_rows(torch.stack(b1).to(hidden.dtype), sorted_expert))
    w_out = F.pad(torch.stack(w2), (0, 0, 0, pad)).transpose(1, 2).to(hidden.dtype)
    y = torch._grouped_mm(hidden, w_out, offs=ends)[:, :d_out]
    y = y + expert_rows(torch.stack(b2).to(hidden.dtype), sorted_expert)
    return torch.empty_like(y).index_copy(0, order, y)


DISPATCH_MODES = ("dense", "sparse", "grouped_mm")


def held_bernoulli(prev: torch.Tensor | None, p: torch.Tensor, shape: torch.Size, hold: int) -> torch.Tensor:
    """Bernoulli(p) draws of ``shape`` (on ``p``'s device) that persist: each sample keeps its previous draw and is
    redrawn with probability ``1 / hold``, so a draw lasts ``hold`` calls on average and the fraction of True
    samples stays p (it follows a changing p within about ``hold`` calls). Fresh draws for ``hold = 1``, without a
    previous draw or when the shape changed."""
    fresh = torch.rand(shape, device=p.device) < p
    if hold <= 1 or prev is None or prev.shape != fresh.shape:
        return fresh
    redraw = torch.rand(shape, device=p.device) < 1.0 / hold
    return torch.where(redraw, fresh, prev)


def _grouped_heads(experts: nn.ModuleList) -> bool:
    """True if every head is ``Linear -> activation -> Linear`` with one activation type and one hidden width,
    the shape :func:`stacked_heads_dense` and :func:`stacked_heads_grouped_mm` evaluate."""
    shapes = set()
    for head in experts:
        layers = list(head.mlp)
        if len(layers) != 3 or not isinstance(layers[0], nn.Linear) or not isinstance(layers[2], nn.Linear):
            return False
        if layers[0].bias is None or layers[2].bias is None:
            return False
        shapes.add((type(layers[1]), repr(layers[1]), layers[0].in_features, layers[0].out_features))
    return len(shapes) == 1


def _flatten_lead(x: torch.Tensor, trailing: int = 1) -> tuple[torch.Tensor, torch.Size]:
    lead = x.shape[: x.dim() - trailing]
    return x.reshape(-1, *x.shape[x.dim() - trailing :]), lead


class _MoEBase(nn.Module):
    """Shared encoder + K expert heads + dispatch. Subclasses decide the routing."""

    is_recurrent: bool = False
    linear_fn = staticmethod(F.linear)  # of the stacked dense heads; faultloco.modules.bias_grad swaps it

    def _build_trunk(
        self,
        obs: TensorDict,
        obs_groups: dict[str, list[str]],
        obs_set: str,
        output_dim: int,
        num_experts: int,
        encoder_hidden_dims: list[int],
        expert_hidden_dims: list[int],
        activation: str,
        obs_normalization: bool,
        expert_output_joints: list[list[int]] | None,
        train_dispatch: str,
        inference_dispatch: str,
    ) -> None:
        self.obs_groups, self.obs_dim = self._get_obs_dim(obs, obs_groups, obs_set)
        self.output_dim = int(output_dim)
        self.num_experts = int(num_experts)
        if self.num_experts < 1:
            raise ValueError(f"num_experts must be >= 1, got {num_experts}")
        for key, mode in (("train_dispatch", train_dispatch), ("inference_dispatch", inference_dispatch)):
            if mode not in DISPATCH_MODES:
                raise ValueError(f"{key} must be one of {DISPATCH_MODES}, got {mode!r}")
        self.train_dispatch = train_dispatch
        self.inference_dispatch = inference_dispatch
        self.obs_normalization = obs_normalization
        self.obs_normalizer = EmpiricalNormalization(self.obs_dim) if obs_normalization else nn.Identity()
        self.encoder, self.latent_dim = make_encoder(self.obs_dim, encoder_hidden_dims, activation)
        if expert_output_joints is not None and len(expert_output_joints) != self.num_experts:
            raise ValueError(
                f"expert_output_joints has {len(expert_output_joints)} entries but num_experts = {self.num_experts}"
            )
        self.experts = nn.ModuleList(
            ExpertHead(
                self.latent_dim,
                expert_hidden_dims,
                self.output_dim,
                None if expert_output_joints is None else expert_output_joints[k],
                activation,
            )
            for k in range(self.num_experts)
        )
        self._grouped = _grouped_heads(self.experts)  # dense dispatch in two matmuls (fixed by the head shapes)
        if "grouped_mm" in (train_dispatch, inference_dispatch):
            if not self._grouped:
                raise ValueError(f"dispatch 'grouped_mm' needs expert heads of one hidden layer and one shape, got "
                                 f"expert_hidden_dims={list(expert_hidden_dims)}")
            if not hasattr(torch, "_grouped_mm"):
                raise ValueError(f"dispatch 'grouped_mm' needs torch._grouped_mm (torch {torch.__version__} lacks it)")

    # -- observation helpers -------------------------------------------------------------------------------
    @staticmethod
    def _get_obs_dim(obs: TensorDict, obs_groups: dict[str, list[str]], obs_set: str) -> tuple[list[str], int]:
        groups = list(obs_groups[obs_set])
        dim = 0
        for g in groups:
            if obs[g].dim() != 2:
                raise ValueError(f"MoE models only support 1D observation groups, got {tuple(obs[g].shape)} for '{g}'")
            dim += obs[g].shape[-1]
        return groups, dim

    def _concat_obs(self, obs: TensorDict) -> torch.Tensor:
        return torch.cat([obs[g] for g in self.obs_groups], dim=-1)

    @staticmethod
    def _read_index(obs: TensorDict, key: str, lead: torch.Size) -> torch.Tensor:
        return obs[key].reshape(lead).long()

    def pcgrad_shared_module(self) -> nn.Module | None:
        """The module whose parameters every fault condition's loss reaches (FaultPPO's ``use_pcgrad``): the shared
        encoder. Each head, and each expert's std row, sees only the samples routed to it. Its output for a sample
        depends on that sample alone, so PCGrad backpropagates the per-condition gradients through it only."""
        return self.encoder

    # -- dispatch -------------------------------------------------------------------------------------------
    def _dispatch_mode(self) -> str:
        return self.train_dispatch if torch.is_grad_enabled() and self.training else self.inference_dispatch

    def mix_experts(self, z: torch.Tensor, expert: torch.Tensor) -> torch.Tensor:
        """Output of the selected expert per sample. ``z`` [B, L], ``expert`` [B] long -> [B, output_dim]."""
        mode = self._dispatch_mode()
        if mode == "grouped_mm":
            return stacked_heads_grouped_mm(z, expert, *self._stacked_head_params())
        if mode == "dense":
            if self._grouped:
                return stacked_heads_dense(z, expert, *self._stacked_head_params(), linear=self.linear_fn)
            onehot = expert_one_hot(expert, self.num_experts, z.dtype)
            out = None
            for k, head in enumerate(self.experts):
                y = head(z) * onehot[:, k : k + 1]
                out = y if out is None else out + y
            return out  # type: ignore[return-value]
        grad = torch.is_grad_enabled()
        out = z.new_zeros(z.shape[0], self.output_dim)
        for k, head in enumerate(self.experts):
            idx = torch.nonzero(expert == k).squeeze(-1)
            if idx.numel() == 0:
                if grad and self.training:
                    # keep every expert in the autograd graph (zero gradient): DDP buckets stay aligned
                    out = out + 0.0 * sum(p.sum() for p in head.parameters())
                continue
            y = head(z.index_select(0, idx))
            if grad:
                out = out.to(y.dtype).index_copy(0, idx, y)
            else:
                out = out.to(y.dtype)
                out.index_copy_(0, idx, y)
        return out

    def _stacked_head_params(self) -> tuple:
        """The heads' own parameters (checkpoints unchanged) as the ``stacked_heads_*`` functions take them: hidden
        weights and biases, the activation, and the output layers scattered to their joints."""
        first = [h.mlp[0] for h in self.experts]
        w2, b2 = zip(*(h.full_output_layer() for h in self.experts))
        return [lin.weight for lin in first], [lin.bias for lin in first], self.experts[0].mlp[1], list(w2), list(b2)

    # -- rsl-rl contract: recurrent no-ops -----------------------------------------------------------------
    def reset(self, dones: torch.Tensor | None = None, hidden_state: HiddenState = None) -> None:
        pass

    def get_hidden_state(self) -> HiddenState:
        return None

    def detach_hidden_state(self, dones: torch.Tensor | None = None) -> None:
        pass


class MoEActor(_MoEBase):
    """Fault-aware MoE actor with velocity estimator and fault classifier as submodules."""

    def __init__(
        self,
        obs: TensorDict,
        obs_groups: dict[str, list[str]],
        obs_set: str,
        output_dim: int,
        num_experts: int | str = "auto",
        num_fault_classes: int | str | None = "auto",
        encoder_hidden_dims: tuple[int, ...] | list[int] = (128, 128),
        expert_hidden_dims: tuple[int, ...] | list[int] = (128,),
        activation: str = "elu",
        obs_normalization: bool = False,
        distribution_cfg: dict | None = None,
        expert_output_joints: list[list[int]] | None = None,
        class_to_expert: list[int] | None = None,
        routing: str = "label",
        routing_schedule: tuple[int, int] | list[int] = (0, 1),
        eval_routing: str = "classifier",
        classifier_min_prob: float = 0.0,
        classifier_fallback_expert: int = 0,
        velocity_input: str = "true",
        velocity_schedule: tuple[int, int] | list[int] = (0, 1),
        schedule_hold_steps: int = 1,
        eval_velocity_input: str = "estimator",
        vel_obs_slice: tuple[int, int] | list[int] | None = (0, 3),
        estimator_cfg: dict | str | None = "mlp",
        classifier_cfg: dict | str | None = "mlp",
        history_length: int = 5,
        aux_obs_normalization: bool = False,
        train_dispatch: str = "dense",
        inference_dispatch: str = "sparse",
        estimator_group: str = "estimator",
        expert_group: str = "expert",
        fault_class_group: str = "fault_class",
        vel_label_group: str = "base_lin_vel",
    ) -> None:
        """See the module docstring. ``estimator_cfg`` / ``classifier_cfg``: dict of ``HistoryNet`` kwargs
        (``type: mlp|tcn``, ``hidden_dims``, ``channels``, ...), a type string, or None to disable."""
        super().__init__()
        if num_experts == "auto" or num_experts is None:
            if expert_output_joints is None:
                raise ValueError(
                    "MoEActor: num_experts is 'auto'; set it explicitly or build through FaultLocoRunner, "
                    "which fills it from env.num_experts"
                )
            num_experts = len(expert_output_joints)
        self._build_trunk(
            obs, obs_groups, obs_set, output_dim, int(num_experts), list(encoder_hidden_dims),
            list(expert_hidden_dims), activation, obs_normalization, expert_output_joints, train_dispatch,
            inference_dispatch,
        )  # fmt: skip
        self.estimator_group = estimator_group
        self.expert_group = expert_group
        self.fault_class_group = fault_class_group
        self.vel_label_group = vel_label_group
        self.history_length = int(history_length)

        # -- routing / velocity modes (YAML turns an unquoted true into a bool)
        velocity_input = "true" if velocity_input is True else velocity_input
        eval_velocity_input = "true" if eval_velocity_input is True else eval_velocity_input
        for name, value, allowed in (
            ("routing", routing, ROUTING_MODES),
            ("eval_routing", eval_routing, ROUTING_MODES[:2]),
            ("velocity_input", velocity_input, VELOCITY_MODES),
            ("eval_velocity_input", eval_velocity_input, VELOCITY_MODES[:2]),
        ):
            if value not in allowed:
                raise ValueError(f"MoEActor: {name}='{value}' is not one of {allowed}")
        self.routing, self.eval_routing = routing, eval_routing
        self.velocity_input, self.eval_velocity_input = velocity_input, eval_velocity_input
        if not 0.0 <= float(classifier_min_prob) < 1.0:
            raise ValueError(f"MoEActor: classifier_min_prob={classifier_min_prob} must be in [0, 1)")
        if not 0 <= int(classifier_fallback_expert) < self.num_experts:
            raise ValueError(f"MoEActor: classifier_fallback_expert={classifier_fallback_expert} is not an expert "
                             f"index in [0, {self.num_experts})")
        self.classifier_min_prob = float(classifier_min_prob)
        self.classifier_fallback_expert = int(classifier_fallback_expert)
        self.routing_schedule = (int(routing_schedule[0]), int(routing_schedule[1]))
        self.velocity_schedule = (int(velocity_schedule[0]), int(velocity_schedule[1]))
        if int(schedule_hold_steps) < 1:
            raise ValueError(f"MoEActor: schedule_hold_steps={schedule_hold_steps} must be >= 1")
        self.schedule_hold_steps = int(schedule_hold_steps)
        self._held_draws: dict[tuple, torch.Tensor] = {}  # rollout state of the scheduled draws; not checkpointed
        self.vel_obs_slice = None if vel_obs_slice is None else (int(vel_obs_slice[0]), int(vel_obs_slice[1]))
        if self.vel_obs_slice is not None:
            s0, s1 = self.vel_obs_slice
            if not (0 <= s0 < s1 <= self.obs_dim):
                raise ValueError(f"vel_obs_slice {vel_obs_slice} outside the actor input of dim {self.obs_dim}")
        self.register_buffer("update_counter", torch.zeros((), dtype=torch.long))

        # -- aux networks on the estimator history
        if isinstance(estimator_cfg, str):
            estimator_cfg = {"type": estimator_cfg}
        if isinstance(classifier_cfg, str):
            classifier_cfg = {"type": classifier_cfg}
        needs_est_group = estimator_cfg is not None or classifier_cfg is not None
        if needs_est_group and estimator_group not in obs.keys():
            raise ValueError(f"MoEActor: observation group '{estimator_group}' (estimator history) is missing")
        self.estimator_dim = obs[estimator_group].shape[-1] if needs_est_group else 0
        for cfg in (estimator_cfg, classifier_cfg):
            if cfg is not None:
                cfg.setdefault("history_length", self.history_length)
        self.aux_obs_normalization = aux_obs_normalization
        self.aux_normalizer = (
            EmpiricalNormalization(self.estimator_dim) if aux_obs_normalization and needs_est_group else nn.Identity()
        )
        self.estimator: HistoryNet | None = build_aux_net("velocity", self.estimator_dim, estimator_cfg)
        if class_to_expert is not None:
            class_to_expert = [int(c) for c in class_to_expert]
            if num_fault_classes not in ("auto", None) and int(num_fault_classes) != len(class_to_expert):
                raise ValueError(
                    f"class_to_expert has {len(class_to_expert)} entries but num_fault_classes = {num_fault_classes}"
                )
            num_fault_classes = len(class_to_expert)
        elif num_fault_classes in ("auto", None):
            num_fault_classes = self.num_experts
        self.num_fault_classes = int(num_fault_classes)
        if class_to_expert is None:
            if self.num_fault_classes != self.num_experts:
                raise ValueError(
                    f"num_fault_classes ({self.num_fault_classes}) != num_experts ({self.num_experts}): "
                    "give class_to_expert (expert index of every fault class)"
                )
            class_to_expert = list(range(self.num_experts))
        if min(class_to_expert) < 0 or max(class_to_expert) >= self.num_experts:
            raise ValueError(f"class_to_expert {class_to_expert} has entries outside [0, {self.num_experts})")
        self.register_buffer("class_to_expert", torch.tensor(class_to_expert, dtype=torch.long))
        self.classifier: HistoryNet | None = build_aux_net(
            "fault", self.estimator_dim, classifier_cfg, self.num_fault_classes
        )
        uses_cls = {routing, eval_routing} & {"classifier", "scheduled"}
        if uses_cls and self.classifier is None:
            raise ValueError(f"MoEActor: routing {sorted(uses_cls)} needs the fault classifier (classifier_cfg)")
        uses_est = {velocity_input, eval_velocity_input} & {"estimator", "scheduled"}
        if uses_est and (self.estimator is None or self.vel_obs_slice is None):
            raise ValueError(
                f"MoEActor: velocity input {sorted(uses_est)} needs the velocity estimator and vel_obs_slice"
            )
        if self.vel_obs_slice is not None and self.vel_obs_slice[1] - self.vel_obs_slice[0] != 3 and uses_est:
            raise ValueError("vel_obs_slice must span 3 dims (base linear velocity)")

        # -- distribution (per-expert std, active dims from expert_output_joints)
        self.distribution = self._build_distribution(distribution_cfg)
        self._last_record: dict[str, torch.Tensor] | None = None

    # ------------------------------------------------------------------------------------------------------
    def _build_distribution(self, distribution_cfg: dict | None) -> nn.Module:
        if distribution_cfg is None:
            distribution_cfg = {"class_name": "faultloco.modules.distribution:MoEGaussianDistribution"}
        dist_class, dist_cfg = resolve_class(distribution_cfg)
        if issubclass(dist_class, MoEGaussianDistribution):
            mask = torch.zeros(self.num_experts, self.output_dim)
            for k, head in enumerate(self.experts):
                mask[k, head.joints] = 1.0
            return dist_class(self.output_dim, num_experts=self.num_experts, active_mask=mask, **dist_cfg)
        if any(not h.full for h in self.experts):
            raise ValueError("expert_output_joints needs MoEGaussianDistribution (masked log-prob / entropy / KL)")
        dist = dist_class(self.output_dim, **dist_cfg)
        if dist.input_dim != self.output_dim:
            raise ValueError("MoEActor supports distributions whose MLP input equals the action dim (Gaussian)")
        return dist

    # -- schedules ------------------------------------------------------------------------------------------
    def step_schedule(self) -> None:
        """Advance the update counter (called once per PPO update by FaultPPO)."""
        self.update_counter += 1

    def _ramp(self, schedule: tuple[int, int]) -> torch.Tensor:
        start, end = schedule
        return ((self.update_counter.float() - start) / max(end - start, 1)).clamp(0.0, 1.0)

    def _scheduled_draw(self, name: str, shape: torch.Size, p: torch.Tensor) -> torch.Tensor:
        """Per-sample "use the learned input" draws with probability p, held over rollout steps per
        ``schedule_hold_steps``."""
        key = (name, tuple(shape))  # by shape too: a call on another batch (a whole rollout) keeps the envs' draws
        draw = held_bernoulli(self._held_draws.get(key), p, shape, self.schedule_hold_steps)
        if self.schedule_hold_steps > 1:
            self._held_draws[key] = draw
        return draw

    def schedule_probs(self) -> dict[str, float]:
        """Current probability of classifier routing / estimator velocity in training mode."""
        p_r = {"label": 0.0, "classifier": 1.0}.get(self.routing)
        p_v = {"true": 0.0, "estimator": 1.0}.get(self.velocity_input)
        return {
            "classifier_routing": float(self._ramp(self.routing_schedule)) if p_r is None else p_r,
            "estimator_velocity": float(self._ramp(self.velocity_schedule)) if p_v is None else p_v,
        }

    # -- aux networks ---------------------------------------------------------------------------------------
    def _est_input(self, obs: TensorDict) -> torch.Tensor:
        return self.aux_normalizer(obs[self.estimator_group])

    def estimate_velocity(self, obs: TensorDict, est_input: torch.Tensor | None = None) -> torch.Tensor:
        """Base velocity from the estimator history (``est_input``: that history already normalized)."""
        return self.estimator(self._est_input(obs) if est_input is None else est_input)  # type: ignore[misc]

    def fault_logits(self, obs: TensorDict, est_input: torch.Tensor | None = None) -> torch.Tensor:
        """Fault-class logits from the estimator history (``est_input`` as in :meth:`estimate_velocity`)."""
        return self.classifier(self._est_input(obs) if est_input is None else est_input)  # type: ignore[misc]

    def classifier_expert(self, obs: TensorDict) -> torch.Tensor:
        """Expert chosen by the classifier (:func:`classifier_route`)."""
        return classifier_route(self.fault_logits(obs), self.class_to_expert, self.classifier_min_prob,
                                self.classifier_fallback_expert)  # fmt: skip

    # -- decisions ------------------------------------------------------------------------------------------
    @property
    def _records_expert(self) -> bool:
        return self.routing != "label"

    @property
    def _records_velocity(self) -> bool:
        return self.velocity_input != "true"

    def decision_record_spec(self) -> dict[str, tuple[tuple[int, ...], torch.dtype]]:
        """Per-sample shape and dtype of the rollout decisions FaultPPO must store with the observations."""
        spec: dict[str, tuple[tuple[int, ...], torch.dtype]] = {}
        if self._records_expert:
            spec[RECORD_EXPERT_KEY] = ((), torch.long)
        if self._records_velocity:
            spec[RECORD_VEL_KEY] = ((3,), torch.float32)
        return spec

    def last_decision_record(self) -> dict[str, torch.Tensor] | None:
        """Decisions of the last training-mode forward that computed them (None if none)."""
        return self._last_record

    def _route(self, obs: TensorDict, mode: str, lead: torch.Size) -> torch.Tensor:
        if mode == "label":
            return self._read_index(obs, self.expert_group, lead)
        cls_expert = self.classifier_expert(obs).reshape(lead)
        if mode == "classifier":
            return cls_expert
        label = self._read_index(obs, self.expert_group, lead)
        use_cls = self._scheduled_draw("routing", lead, self._ramp(self.routing_schedule))
        return torch.where(use_cls, cls_expert, label)

    def _velocity(self, obs: TensorDict, x: torch.Tensor, mode: str) -> torch.Tensor | None:
        if mode == "true":
            return None
        est = self.estimate_velocity(obs).detach().reshape(*x.shape[:-1], 3).to(x.dtype)
        if mode == "estimator":
            return est
        s0, s1 = self.vel_obs_slice  # type: ignore[misc]
        use_est = self._scheduled_draw("velocity", x.shape[:-1], self._ramp(self.velocity_schedule))
        return torch.where(use_est.unsqueeze(-1), est, x[..., s0:s1])

    def actor_input(self, obs: TensorDict) -> tuple[torch.Tensor, torch.Tensor]:
        """Actor input (velocity slot filled per the active mode) ``[B, P]`` and expert index ``[B]``."""
        x = self._concat_obs(obs)
        x, lead = _flatten_lead(x)
        routing = self.routing if self.training else self.eval_routing
        vel_mode = self.velocity_input if self.training else self.eval_velocity_input
        record: dict[str, torch.Tensor] = {}
        if self.training and RECORD_EXPERT_KEY in obs.keys():
            expert = obs[RECORD_EXPERT_KEY].reshape(-1).long()
        else:
            expert = self._route(obs, routing, lead).reshape(-1)
            if self.training and self._records_expert:
                record[RECORD_EXPERT_KEY] = expert.detach().reshape(lead)
        if self.training and RECORD_VEL_KEY in obs.keys():
            vel = obs[RECORD_VEL_KEY].reshape(-1, 3).to(x.dtype)
        else:
            vel = self._velocity(obs, x, vel_mode)
            if vel is not None and self.training and self._records_velocity:
                record[RECORD_VEL_KEY] = vel.detach().reshape(*lead, 3)
        if vel is not None:
            s0, s1 = self.vel_obs_slice  # type: ignore[misc]
            x = torch.cat([x[:, :s0], vel, x[:, s1:]], dim=-1)
        if record:
            self._last_record = record
        return x, expert

    # -- forward --------------------------------------------------------------------------------------------
    def forward(
        self,
        obs: TensorDict,
        masks: torch.Tensor | None = None,
        hidden_state: HiddenState = None,
        stochastic_output: bool = False,
    ) -> torch.Tensor:
        obs = unpad_trajectories(obs, masks) if masks is not None and not self.is_recurrent else obs
        lead = obs[self.obs_groups[0]].shape[:-1]
        x, route = self.actor_input(obs)
        z = self.encoder(self.obs_normalizer(x))
        mean = self.compute_mean(z, route).reshape(*lead, self.output_dim)
        if stochastic_output:
            self.update_distribution(mean, route.reshape(lead) if route is not None else None)
            return self.distribution.sample()
        return mean

    def compute_mean(self, z: torch.Tensor, route: torch.Tensor | None) -> torch.Tensor:
        return self.mix_experts(z, route)  # type: ignore[arg-type]

    def update_distribution(self, mean: torch.Tensor, route: torch.Tensor | None) -> None:
        if isinstance(self.distribution, MoEGaussianDistribution):
            self.distribution.update(mean, route)
        else:
            self.distribution.update(mean)

    def get_latent(
        self, obs: TensorDict, masks: torch.Tensor | None = None, hidden_state: HiddenState = None
    ) -> torch.Tensor:
        """Encoder latent ``z(o)`` ``[B, L]``."""
        obs = unpad_trajectories(obs, masks) if masks is not None and not self.is_recurrent else obs
        x, _ = self.actor_input(obs)
        return self.encoder(self.obs_normalizer(x))

    # -- distribution accessors (rsl-rl contract) -----------------------------------------------------------
    @property
    def output_mean(self) -> torch.Tensor:
        return self.distribution.mean

    @property
    def output_std(self) -> torch.Tensor:
        return self.distribution.std

    @property
    def output_entropy(self) -> torch.Tensor:
        return self.distribution.entropy

    @property
    def output_distribution_params(self) -> tuple[torch.Tensor, ...]:
        return self.distribution.params

    def get_output_log_prob(self, outputs: torch.Tensor) -> torch.Tensor:
        return self.distribution.log_prob(outputs)

    def get_kl_divergence(
        self, old_params: tuple[torch.Tensor, ...], new_params: tuple[torch.Tensor, ...]
    ) -> torch.Tensor:
        return self.distribution.kl_divergence(old_params, new_params)

    def expert_action_std(self) -> torch.Tensor:
        """Mean std over the active dims of each expert, ``[K]``."""
        if isinstance(self.distribution, MoEGaussianDistribution):
            std, mask = self.distribution.expert_std(), self.distribution.active_mask
            return (std * mask).sum(-1) / mask.sum(-1).clamp(min=1.0)
        d = self.distribution
        std = d.std_param if d.std_type == "scalar" else d.log_std_param.exp()
        return std.mean().expand(self.num_experts)

    # -- normalization --------------------------------------------------------------------------------------
    def update_normalization(self, obs: TensorDict) -> None:
        if self.obs_normalization:
            self.obs_normalizer.update(self._concat_obs(obs).reshape(-1, self.obs_dim))  # type: ignore[operator]
        if self.aux_obs_normalization and self.estimator_dim:
            self.aux_normalizer.update(obs[self.estimator_group].reshape(-1, self.estimator_dim))  # type: ignore

    # -- auxiliary losses and metrics ----------------------------------------------------------------------
    @property
    def aux_loss_names(self) -> list[str]:
        names = []
        if self.estimator is not None:
            names.append("vel_est")
        if self.classifier is not None:
            names.append("fault_cls")
        return names

    def aux_losses(self, obs: TensorDict, masks: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        """Supervised losses: ``vel_est`` (MSE to ``base_lin_vel``), ``fault_cls`` (CE to ``fault_class``)."""
        obs = unpad_trajectories(obs, masks) if masks is not None else obs
        losses: dict[str, torch.Tensor] = {}
        if self.estimator is None and self.classifier is None:
            return losses
        est_in = self._est_input(obs)  # normalized once for both networks (a pass over the history per mini-batch)
        if self.estimator is not None:
            losses["vel_est"] = self.estimator.loss(self.estimate_velocity(obs, est_in), obs[self.vel_label_group])
        if self.classifier is not None:
            losses["fault_cls"] = self.classifier.loss(self.fault_logits(obs, est_in), obs[self.fault_class_group])
        return losses

    def routed_experts(self, obs: TensorDict) -> torch.Tensor:
        """Expert each sample of ``obs`` was (or would be, in the current mode) routed to, flat ``[B]``."""
        if RECORD_EXPERT_KEY in obs.keys():
            return obs[RECORD_EXPERT_KEY].reshape(-1).long()
        lead = obs[self.obs_groups[0]].shape[:-1]
        with torch.no_grad():
            return self._route(obs, self.routing if self.training else self.eval_routing, lead).reshape(-1)

    @torch.no_grad()
    def aux_metrics(self, obs: TensorDict) -> dict[str, float]:
        """Classifier accuracy, velocity RMSE, classifier-routing accuracy, per-expert counts and action std.

        Computed as device tensors (:meth:`aux_metric_tensors`) and fetched in one transfer: one host sync per
        update, not one per metric.
        """
        t = self.aux_metric_tensors(obs)
        values = torch.stack([v.float() for v in t.values()]).tolist() if t else []
        m: dict[str, float] = dict(zip(t, values))
        for name, p in self.schedule_probs().items():
            m[f"MoE/p_{name}"] = p
        return m

    @torch.no_grad()
    def aux_metric_tensors(self, obs: TensorDict) -> dict[str, torch.Tensor]:
        """The metrics of :meth:`aux_metrics` as 0-d device tensors (subclasses add theirs here)."""
        t: dict[str, torch.Tensor] = {}
        est_in = self._est_input(obs) if self.estimator_dim else None
        if self.estimator is not None and self.vel_label_group in obs.keys():
            err = self.estimate_velocity(obs, est_in) - obs[self.vel_label_group]
            t["Aux/vel_rmse"] = err.pow(2).mean().sqrt()
        if self.classifier is not None and self.fault_class_group in obs.keys():
            logits = self.fault_logits(obs, est_in)
            pred = logits.argmax(-1).reshape(-1)
            t["Aux/fault_cls_acc"] = (pred == obs[self.fault_class_group].reshape(-1).long()).float().mean()
            if self.expert_group in obs.keys():
                label = obs[self.expert_group].reshape(-1).long()
                t["Aux/routing_acc"] = (self.class_to_expert[pred] == label).float().mean()
        counts = expert_counts(self.routed_experts(obs), self.num_experts)
        stds = self.expert_action_std()
        for k in range(self.num_experts):
            t[f"MoE/expert_{k}_count"] = counts[k]
            t[f"MoE/expert_{k}_std"] = stds[k]
        return t

    # -- export ---------------------------------------------------------------------------------------------
    def as_jit(self) -> nn.Module:
        """TorchScript deployment module, routed by the fault classifier (its inputs hold no fault label)."""
        if self.eval_routing == "label":
            raise ValueError("the TorchScript export routes by the fault classifier, but this actor has "
                             "eval_routing='label'; set eval_routing='classifier', or export ONNX (as_onnx), whose "
                             "expert_override input carries the label")
        return _TorchMoEActor(self)

    def as_onnx(self, verbose: bool = False) -> nn.Module:
        return _OnnxMoEActor(self, verbose)


class MoECritic(_MoEBase):
    """MoE value function: same encoder/expert structure, output 1 per expert, always routed by the label."""

    def __init__(
        self,
        obs: TensorDict,
        obs_groups: dict[str, list[str]],
        obs_set: str,
        output_dim: int,
        num_experts: int | str = "auto",
        encoder_hidden_dims: tuple[int, ...] | list[int] = (128, 128),
        expert_hidden_dims: tuple[int, ...] | list[int] = (128,),
        activation: str = "elu",
        obs_normalization: bool = False,
        expert_group: str = "expert",
        train_dispatch: str = "dense",
        inference_dispatch: str = "sparse",
    ) -> None:
        super().__init__()
        if num_experts in ("auto", None):
            raise ValueError(
                "MoECritic: num_experts is 'auto'; set it explicitly or build through FaultLocoRunner, "
                "which fills it from env.num_experts"
            )
        self._build_trunk(
            obs, obs_groups, obs_set, output_dim, int(num_experts), list(encoder_hidden_dims),
            list(expert_hidden_dims), activation, obs_normalization, None, train_dispatch, inference_dispatch,
        )  # fmt: skip
        self.expert_group = expert_group
        self.distribution = None

    def forward(
        self,
        obs: TensorDict,
        masks: torch.Tensor | None = None,
        hidden_state: HiddenState = None,
        stochastic_output: bool = False,
    ) -> torch.Tensor:
        obs = unpad_trajectories(obs, masks) if masks is not None and not self.is_recurrent else obs
        x, lead = _flatten_lead(self._concat_obs(obs))
        expert = self._read_index(obs, self.expert_group, lead).reshape(-1)
        out = self.mix_experts(self.encoder(self.obs_normalizer(x)), expert)
        return out.reshape(*lead, self.output_dim)

    def get_latent(
        self, obs: TensorDict, masks: torch.Tensor | None = None, hidden_state: HiddenState = None
    ) -> torch.Tensor:
        obs = unpad_trajectories(obs, masks) if masks is not None and not self.is_recurrent else obs
        return self.encoder(self.obs_normalizer(self._concat_obs(obs)))

    def update_normalization(self, obs: TensorDict) -> None:
        if self.obs_normalization:
            self.obs_normalizer.update(self._concat_obs(obs).reshape(-1, self.obs_dim))  # type: ignore[operator]

    # A critic has no output distribution (as rsl_rl's MLPModel with distribution_cfg=None).
    def get_output_log_prob(self, outputs: torch.Tensor) -> torch.Tensor:
        raise RuntimeError("MoECritic has no output distribution")

    def get_kl_divergence(self, old_params: tuple, new_params: tuple) -> torch.Tensor:
        raise RuntimeError("MoECritic has no output distribution")

    def as_jit(self) -> nn.Module:
        return _TorchMoECritic(self)

    def as_onnx(self, verbose: bool = False) -> nn.Module:
        raise NotImplementedError("MoECritic is not exported to ONNX (deployment needs only the actor)")


# ==========================================================================================================
# Export wrappers (deep copies of submodules only; see rsl_rl.md §4.4 item 7)
# ==========================================================================================================
class _ExportMoEBase(nn.Module):
    """Deployment graph: estimator -> velocity slot, classifier -> expert, encoder -> active expert only."""

    def __init__(self, model: MoEActor) -> None:
        super().__init__()
        self.obs_normalizer = copy.deepcopy(model.obs_normalizer)
        self.aux_normalizer = copy.deepcopy(model.aux_normalizer)
        self.encoder = copy.deepcopy(model.encoder)
        self.experts = copy.deepcopy(model.experts)
        self.register_buffer("class_to_expert", model.class_to_expert.detach().clone())
        self.has_estimator = model.estimator is not None
        self.has_classifier = model.classifier is not None
        self.estimator = copy.deepcopy(model.estimator) if self.has_estimator else nn.Identity()
        self.classifier = copy.deepcopy(model.classifier) if self.has_classifier else nn.Identity()
        self.replace_velocity = model.eval_velocity_input == "estimator"
        self.route_by_label = model.eval_routing == "label"
        self.min_prob = model.classifier_min_prob
        self.fallback_expert = model.classifier_fallback_expert
        vs = model.vel_obs_slice if model.vel_obs_slice is not None else (0, 3)
        self.s0, self.s1 = int(vs[0]), int(vs[1])
        self.num_experts = model.num_experts
        self.num_fault_classes = model.num_fault_classes
        self.policy_dim = model.obs_dim
        self.estimator_dim = max(model.estimator_dim, 1)
        self.output_dim = model.output_dim

    def _aux(self, policy_obs: torch.Tensor, estimator_obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        est_in = self.aux_normalizer(estimator_obs)
        vel = self.estimator(est_in) if self.has_estimator else policy_obs[:, self.s0 : self.s1]
        if self.has_classifier:
            logits = self.classifier(est_in)
        else:
            logits = torch.zeros(policy_obs.shape[0], self.num_fault_classes, device=policy_obs.device)
        return vel, logits

    def _latent(self, policy_obs: torch.Tensor, vel: torch.Tensor) -> torch.Tensor:
        x = policy_obs
        if self.replace_velocity:
            x = torch.cat([x[:, : self.s0], vel, x[:, self.s1 :]], dim=-1)
        return self.encoder(self.obs_normalizer(x))


class _OnnxMoEActor(_ExportMoEBase):
    """ONNX deployment graph for batch 1. The active expert runs inside nested ``If`` nodes (``torch.cond``).

    Input ``expert_override`` [1] int64: ``-1`` lets the fault classifier route (deployment default); ``k >= 0``
    forces expert ``k`` (a fault known from the robot's own health monitoring, or checking every branch).
    With ``eval_routing: label`` the override is the routing and must be >= 0.
    """

    is_recurrent: bool = False

    def __init__(self, model: MoEActor, verbose: bool = False) -> None:
        super().__init__(model)
        self.verbose = verbose

    def _branch(self, k: int):  # noqa: ANN202
        head = self.experts[k]

        def run(z: torch.Tensor) -> torch.Tensor:
            return head(z)

        return run

    def _select(self, k: int, e: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        if k == self.num_experts - 1:
            return self._branch(k)(z)
        return torch.cond(e == k, self._branch(k), lambda zz: self._select(k + 1, e, zz), (z,))

    def forward(self, policy_obs: torch.Tensor, estimator_obs: torch.Tensor,  # noqa: ANN201
                expert_override: torch.Tensor):
        vel, logits = self._aux(policy_obs, estimator_obs)
        override = expert_override.reshape(1).long()
        if self.route_by_label:
            expert = override
        else:
            routed = classifier_route(logits, self.class_to_expert, self.min_prob, self.fallback_expert)
            expert = torch.where(override >= 0, override, routed)
        z = self._latent(policy_obs, vel)
        actions = self._select(0, expert[0], z)
        return actions, vel, logits, expert

    def get_dummy_inputs(self) -> tuple[torch.Tensor, ...]:
        return (torch.zeros(1, self.policy_dim), torch.zeros(1, self.estimator_dim), torch.full((1,), -1))

    @property
    def input_names(self) -> list[str]:
        return ["policy_obs", "estimator_obs", "expert_override"]

    @property
    def output_names(self) -> list[str]:
        return ["actions", "base_lin_vel", "fault_logits", "expert"]


class _TorchMoEActor(_ExportMoEBase):
    """TorchScript-able deployment module (any batch size); forward returns the actions."""

    def __init__(self, model: MoEActor) -> None:
        super().__init__(model)
        self.dispatch = _SparseDispatch(model.experts, model.output_dim)

    def forward(self, policy_obs: torch.Tensor, estimator_obs: torch.Tensor) -> torch.Tensor:
        vel, logits = self._aux(policy_obs, estimator_obs)
        expert = classifier_route(logits, self.class_to_expert, self.min_prob, self.fallback_expert)
        return self.dispatch(self._latent(policy_obs, vel), expert)

    @torch.jit.export
    def reset(self) -> None:
        pass


class _SparseDispatch(nn.Module):
    """TorchScript-able conditional computation: each expert head runs only on the samples routed to it."""

    def __init__(self, experts: nn.ModuleList, output_dim: int) -> None:
        super().__init__()
        self.experts = copy.deepcopy(experts)
        self.output_dim = output_dim

    def forward(self, z: torch.Tensor, expert: torch.Tensor) -> torch.Tensor:
        out = torch.zeros(z.shape[0], self.output_dim, dtype=z.dtype, device=z.device)
        for k, head in enumerate(self.experts):
            idx = torch.nonzero(expert == k).squeeze(-1)
            if idx.numel() > 0:
                out = out.index_copy(0, idx, head(z.index_select(0, idx)))
        return out


class _TorchMoECritic(nn.Module):
    def __init__(self, model: MoECritic) -> None:
        super().__init__()
        self.obs_normalizer = copy.deepcopy(model.obs_normalizer)
        self.encoder = copy.deepcopy(model.encoder)
        self.dispatch = _SparseDispatch(model.experts, model.output_dim)

    def forward(self, x: torch.Tensor, expert: torch.Tensor) -> torch.Tensor:
        return self.dispatch(self.encoder(self.obs_normalizer(x)), expert)

    @torch.jit.export
    def reset(self) -> None:
        pass
