"""Auxiliary networks on the estimator history: velocity estimator and fault classifier.

Both read the ``estimator`` observation group: ``history_length`` steps (oldest first) of a per-step feature
vector (48 in the Go2 env: IMU acc 3, ang vel 3, gravity 3, cmd 3, q 12, qd 12, last action 12), flattened to
``[B, history_length * features]``.

Two network types (reference.md §7.3):

- ``"mlp"``: ``E -> 128 -> 128 -> 128 -> out``, ReLU.
- ``"tcn"``: the input is reshaped to ``[B, features, history_length]``; 3 causal dilated temporal blocks
  (128 channels, kernel 3, dilations 1/2/4, two convs each, ReLU, residual with a 1x1 conv where the channel
  count changes); the last time step goes through ``fc 128`` (ReLU) and the output layer.

``VelocityEstimator`` (3 outputs, MSE to the true body-frame base velocity) and ``FaultClassifier``
(``num_classes`` logits, cross entropy) share this trunk. An optional output scaling ``output_scale * tanh(y)``
(the reference used ``2 * tanh`` for the estimator) is available through ``output_scale``.

``masked_columns`` (``[[start, stop], ...]`` of the flat input) zeroes those inputs before the network, in the
exports too. It exists for the classifier: under label routing a reduced-output expert leaves its dead joints'
``last_action`` at the action noise alone (the policy outputs 0 there), so a classifier that sees ``last_action``
learns *which expert drives* rather than *what is broken*, and locks in once it routes itself
(``results/scripts/probe_routing_shortcut.py``).
``masked_terms`` names estimator terms instead; ``FaultLocoRunner`` turns them into columns from the env's
layout. The mask is a non-persistent buffer: checkpoints without it still load, and the config rebuilds it.
"""

from __future__ import annotations

import torch
import torch.nn as nn
import torch.nn.functional as F

from rsl_rl.modules import MLP
from rsl_rl.utils import resolve_nn_activation

__all__ = ["CausalConv1d", "TemporalBlock", "HistoryNet", "VelocityEstimator", "FaultClassifier", "build_aux_net"]


class CausalConv1d(nn.Module):
    """1-D convolution padded on the left only, so output step t sees inputs <= t. Output length = input length."""

    def __init__(self, in_channels: int, out_channels: int, kernel_size: int, dilation: int = 1) -> None:
        super().__init__()
        self.conv = nn.Conv1d(in_channels, out_channels, kernel_size, dilation=dilation)
        self.left_pad = (kernel_size - 1) * dilation

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.conv(F.pad(x, [self.left_pad, 0]))


class TemporalBlock(nn.Module):
    """Two causal dilated convolutions with ReLU and a residual connection (1x1 conv when channels change)."""

    def __init__(self, in_channels: int, out_channels: int, kernel_size: int, dilation: int, activation: str) -> None:
        super().__init__()
        self.conv1 = CausalConv1d(in_channels, out_channels, kernel_size, dilation)
        self.conv2 = CausalConv1d(out_channels, out_channels, kernel_size, dilation)
        self.act = resolve_nn_activation(activation)
        self.downsample = nn.Conv1d(in_channels, out_channels, 1) if in_channels != out_channels else nn.Identity()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.act(self.conv1(x))
        y = self.act(self.conv2(y))
        return self.act(y + self.downsample(x))


class _TCNTrunk(nn.Module):
    """``[B, H*F]`` (oldest first) -> ``[B, F, H]`` -> temporal blocks -> last step -> fc -> out."""

    def __init__(
        self,
        input_dim: int,
        output_dim: int,
        history_length: int,
        channels: int,
        kernel_size: int,
        dilations: list[int],
        fc_dim: int,
        activation: str,
    ) -> None:
        super().__init__()
        if input_dim % history_length != 0:
            raise ValueError(f"tcn: estimator input dim {input_dim} is not a multiple of "
                             f"history_length {history_length}")
        self.history_length = int(history_length)
        self.num_features = input_dim // history_length
        blocks = []
        in_ch = self.num_features
        for d in dilations:
            blocks.append(TemporalBlock(in_ch, channels, kernel_size, int(d), activation))
            in_ch = channels
        self.blocks = nn.Sequential(*blocks)
        self.head = MLP(channels, output_dim, [fc_dim], activation)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        seq = x.reshape(x.shape[0], self.history_length, self.num_features).transpose(1, 2)
        return self.head(self.blocks(seq)[:, :, -1])


class HistoryNet(nn.Module):
    """Network on a flattened, oldest-first observation history ``[..., H * F]`` -> ``[..., output_dim]``."""

    def __init__(
        self,
        input_dim: int,
        output_dim: int,
        type: str = "mlp",  # noqa: A002 - config key
        history_length: int = 5,
        hidden_dims: tuple[int, ...] | list[int] = (128, 128, 128),
        activation: str = "relu",
        channels: int = 128,
        kernel_size: int = 3,
        dilations: tuple[int, ...] | list[int] = (1, 2, 4),
        fc_dim: int = 128,
        output_scale: float | None = None,
        masked_columns: list[list[int]] | None = None,
        masked_terms: list[str] | None = None,
    ) -> None:
        super().__init__()
        self.input_dim = int(input_dim)
        self.masked_terms = list(masked_terms or [])
        if self.masked_terms and masked_columns is None:
            raise ValueError(f"masked_terms {self.masked_terms} need the env's estimator layout: build the model "
                             "through FaultLocoRunner, or give masked_columns ([[start, stop], ...])")
        self.masked_columns = [(int(a), int(b)) for a, b in (masked_columns or [])]
        keep = torch.ones(self.input_dim)
        for a, b in self.masked_columns:
            if not 0 <= a < b <= self.input_dim:
                raise ValueError(f"masked column range [{a}, {b}) is outside the input of dim {self.input_dim}")
            keep[a:b] = 0.0
        self.register_buffer("input_keep", keep, persistent=False)
        self.has_mask = bool(self.masked_columns)  # a plain bool for TorchScript (an empty list has no type)
        self.output_dim = int(output_dim)
        self.type = type
        self.history_length = int(history_length)
        self.use_output_scale = output_scale is not None
        self.output_scale = float(output_scale) if output_scale is not None else 1.0
        if type == "mlp":
            self.body: nn.Module = MLP(self.input_dim, self.output_dim, list(hidden_dims), activation)
        elif type == "tcn":
            self.body = _TCNTrunk(
                self.input_dim, self.output_dim, self.history_length, channels, kernel_size, list(dilations), fc_dim,
                activation,
            )  # fmt: skip
        else:
            raise ValueError(f"Unknown aux network type '{type}'. Use 'mlp' or 'tcn'.")

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        flat = x.reshape(-1, self.input_dim)
        if self.has_mask:
            flat = flat * self.input_keep
        y = self.body(flat)
        if self.use_output_scale:
            y = self.output_scale * torch.tanh(y)
        return y.reshape(list(x.shape[:-1]) + [self.output_dim])


class VelocityEstimator(HistoryNet):
    """Base linear velocity (body frame, 3) from the estimator history. Trained with MSE (``loss``)."""

    def __init__(self, input_dim: int, **cfg) -> None:
        super().__init__(input_dim, 3, **cfg)

    @staticmethod
    def loss(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        """Mean squared error over samples and the 3 components."""
        return F.mse_loss(pred, target.to(pred.dtype))


class FaultClassifier(HistoryNet):
    """Fault-class logits from the estimator history. Trained with cross entropy (``loss``)."""

    def __init__(self, input_dim: int, num_classes: int, **cfg) -> None:
        super().__init__(input_dim, num_classes, **cfg)
        self.num_classes = int(num_classes)

    @staticmethod
    def loss(logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        """Cross entropy; ``target`` holds class indices (any integer dtype, any leading shape)."""
        return F.cross_entropy(logits.reshape(-1, logits.shape[-1]), target.reshape(-1).long())


def build_aux_net(kind: str, input_dim: int, cfg: dict | None, num_classes: int | None = None) -> HistoryNet | None:
    """Build the estimator (``kind="velocity"``) or the classifier (``kind="fault"``) from a config dict.

    ``cfg=None`` disables the network (returns None). ``cfg={}`` gives the default MLP.
    """
    if cfg is None:
        return None
    cfg = dict(cfg)
    if kind == "velocity":
        return VelocityEstimator(input_dim, **cfg)
    if kind == "fault":
        if num_classes is None:
            raise ValueError("FaultClassifier needs num_classes")
        return FaultClassifier(input_dim, num_classes, **cfg)
    raise ValueError(f"Unknown aux network kind '{kind}'")
