"""Multi-layer perceptron with the orthogonal initialisation PPO implementations rely on.

Orthogonal weights and zero biases; hidden layers use gain sqrt(2), the output layer a gain
chosen by its role: 0.01 for a policy head (near-uniform first policy), 1.0 for a value head
(Huang et al., "The 37 implementation details of PPO", detail 2).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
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
    its width either way). A plain nn.Sequential: the cheapest container to call per step.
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
        width = in_dim
        for size in hidden_sizes:
            layers.append(orthogonal_init(nn.Linear(width, size), HIDDEN_GAIN))
            if layer_norm:
                layers.append(nn.LayerNorm(size))
            layers.append(act())
            width = size
        if out_dim is not None:
            layers.append(orthogonal_init(nn.Linear(width, out_dim), output_gain))
            width = out_dim
        super().__init__(*layers)
        self.in_dim = in_dim
        self.out_dim = width

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        for layer in self:
            x = layer(x)
        return x
