"""Networks: MLP/CNN trunks, observation encoders, action distributions and heads, and the
actor-critic used by PPO / A2C."""

from rlplaybook.nets.cnn import NatureCNN
from rlplaybook.nets.distributions import (
    Bernoulli,
    Categorical,
    DiagGaussian,
    MultiCategorical,
    SquashedGaussian,
)
from rlplaybook.nets.encoders import Encoder, make_encoder
from rlplaybook.nets.heads import make_action_head
from rlplaybook.nets.mlp import MLP, POLICY_GAIN, VALUE_GAIN, orthogonal_init
from rlplaybook.nets.policy import ActorCritic, ActResult

__all__ = [
    "MLP",
    "POLICY_GAIN",
    "VALUE_GAIN",
    "ActResult",
    "ActorCritic",
    "Bernoulli",
    "Categorical",
    "DiagGaussian",
    "Encoder",
    "MultiCategorical",
    "NatureCNN",
    "SquashedGaussian",
    "make_action_head",
    "make_encoder",
    "orthogonal_init",
]
