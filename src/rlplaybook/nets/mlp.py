"""Multi-layer perceptron with the orthogonal initialisation PPO implementations rely on.

Orthogonal weights and zero biases; hidden layers use gain sqrt(2), the output layer a gain
chosen by its role: 0.01 for a policy head (near-uniform first policy), 1.0 for a value head
(Huang et al., "The 37 implementation details of PPO", detail 2).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import torch
import torch.nn.functional as F
from torch import nn

from rlplaybook.core.errors import ConfigError, unknown

ACTIVATIONS: dict[str, type[nn.Module]] = {
    "tanh": nn.Tanh,
    "relu": nn.ReLU,
    "elu": nn.ELU,
    "gelu": nn.GELU,
    "silu": nn.SiLU,
    "leaky_relu": nn.LeakyReLU,
}
# the same activations as plain functions, for MLP.forward's functional loop; in place
# where torch has it (safe: each acts on a fresh Linear/LayerNorm output, which their
# backward passes do not keep)
ACTIVATION_FUNCTIONS: dict[str, Callable[[torch.Tensor], torch.Tensor]] = {
    "tanh": torch.tanh_,
    "relu": torch.relu_,
    "elu": F.elu,
    "gelu": F.gelu,
    "silu": F.silu,
    "leaky_relu": F.leaky_relu,
}

HIDDEN_GAIN = math.sqrt(2.0)
POLICY_GAIN = 0.01
VALUE_GAIN = 1.0


def activation_class(name: str) -> type[nn.Module]:
    if name not in ACTIVATIONS:
        raise ConfigError(unknown("activation", name, ACTIVATIONS))
    return ACTIVATIONS[name]


def orthogonal_init(layer: nn.Module, gain: float = HIDDEN_GAIN) -> nn.Module:
    """Orthogonal weights scaled by `gain`, zero bias; returns the layer for chaining."""
    nn.init.orthogonal_(layer.weight, gain)
    if getattr(layer, "bias", None) is not None:
        nn.init.zeros_(layer.bias)
    return layer


class MLP(nn.Sequential):
    """Linear -> [LayerNorm] -> activation per hidden size, then an optional output Linear.

    `out_dim=None` makes a trunk whose output is the last hidden layer (`self.out_dim` says
    its width either way). The layers sit in an nn.Sequential (state-dict keys, printing),
    but forward runs them as functional calls: with batches of 8, nn.Module.__call__'s
    bookkeeping costs more than the matrix products themselves.
    """

    def __init__(
        self,
        in_dim: int,
        hidden_sizes: Sequence[int],
        out_dim: int | None = None,
        activation: str = "tanh",
        layer_norm: bool = False,
        output_gain: float = 1.0,
    ):
        act = activation_class(activation)
        layers: list[nn.Module] = []
        # (linear, layer_norm or None, activation or None) per layer, read by forward
        plan: list[tuple[nn.Linear, nn.LayerNorm | None, Callable | None]] = []
        width = in_dim
        for size in hidden_sizes:
            linear = orthogonal_init(nn.Linear(width, size), HIDDEN_GAIN)
            norm = nn.LayerNorm(size) if layer_norm else None
            layers += [linear] + ([norm] if norm is not None else []) + [act()]
            plan.append((linear, norm, ACTIVATION_FUNCTIONS[activation]))
            width = size
        if out_dim is not None:
            linear = orthogonal_init(nn.Linear(width, out_dim), output_gain)
            layers.append(linear)
            plan.append((linear, None, None))
            width = out_dim
        super().__init__(*layers)
        self.plan = plan  # a plain list: the modules stay registered once, via Sequential
        self.in_dim, self.out_dim = in_dim, width
        self.activation, self.layer_norm = activation, layer_norm

    @property
    def linears(self) -> list[nn.Linear]:
        return [linear for linear, _norm, _act in self.plan]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        for linear, norm, act in self.plan:
            x = F.linear(x, linear.weight, linear.bias)
            if norm is not None:
                x = F.layer_norm(x, norm.normalized_shape, norm.weight, norm.bias, norm.eps)
            if act is not None:
                x = act(x)
        return x
