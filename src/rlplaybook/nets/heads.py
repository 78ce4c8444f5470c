"""Action heads: features -> action distribution, one per action-space kind.

Each head also converts its distribution's actions to what the env expects (`env_action`):
Discrete/MultiDiscrete add the space's `start`, MultiBinary bits take the space's dtype, an
unsquashed Gaussian is clipped to the Box (the unclipped action is the one to store, so
log-probs stay exact).
Linears are applied functionally (F.linear) to skip nn.Module call overhead per step.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F
from gymnasium import spaces
from torch import nn

from rlplaybook.core.errors import EnvError
from rlplaybook.nets.distributions import (
    MASKED_LOGIT,
    Bernoulli,
    Categorical,
    DiagGaussian,
    MultiCategorical,
    SquashedGaussian,
    StateDependentGaussian,
)
from rlplaybook.nets.mlp import POLICY_GAIN, orthogonal_init

SUPPORTED_ACTION_SPACES = "Discrete, MultiDiscrete (1-D), MultiBinary (1-D), Box (1-D)"


class CategoricalHead(nn.Module):
    def __init__(self, in_dim: int, space: spaces.Discrete, gain: float = POLICY_GAIN):
        super().__init__()
        self.logits = orthogonal_init(nn.Linear(in_dim, int(space.n)), gain)
        self.start = int(space.start)
        self.mask_size = int(space.n)

    def forward(self, features: torch.Tensor, mask: torch.Tensor | None = None) -> Categorical:
        return Categorical(F.linear(features, self.logits.weight, self.logits.bias), mask)

    def env_action(self, actions: np.ndarray) -> np.ndarray:
        return actions + self.start if self.start else actions


class MultiCategoricalHead(nn.Module):
    """One Linear for all components; logits are laid out [B, K, n_max] for one softmax.

    Masks come flat, [B, sum(nvec)], the components' masks side by side.
    """

    def __init__(self, in_dim: int, space: spaces.MultiDiscrete, gain: float = POLICY_GAIN):
        super().__init__()
        if np.asarray(space.nvec).ndim != 1:
            raise EnvError(f"MultiDiscrete actions must be 1-D, got nvec {space.nvec}")
        nvec = [int(n) for n in space.nvec]
        self.logits = orthogonal_init(nn.Linear(in_dim, sum(nvec)), gain)
        self.n_components, self.n_max = len(nvec), max(nvec)
        self.mask_size = sum(nvec)
        self.start = np.asarray(space.start)
        self.uniform = len(set(nvec)) == 1
        if not self.uniform:
            # index into [logits, MASKED_LOGIT]: column sum(nvec) is the padding slot
            index = torch.full((len(nvec), self.n_max), sum(nvec), dtype=torch.long)
            offset = 0
            for k, n in enumerate(nvec):
                index[k, :n] = torch.arange(offset, offset + n)
                offset += n
            self.register_buffer("pad_index", index, persistent=False)

    def forward(self, features: torch.Tensor, mask: torch.Tensor | None = None) -> MultiCategorical:
        logits = F.linear(features, self.logits.weight, self.logits.bias)
        shape = (logits.shape[0], self.n_components, self.n_max)
        if self.uniform:
            return MultiCategorical(logits.view(shape), None if mask is None else mask.view(shape))
        pad = logits.new_full((logits.shape[0], 1), MASKED_LOGIT)
        logits = torch.cat([logits, pad], dim=1)[:, self.pad_index]
        if mask is not None:
            mask = torch.cat([mask, mask.new_zeros(mask.shape[0], 1)], dim=1)[:, self.pad_index]
        return MultiCategorical(logits, mask)

    def env_action(self, actions: np.ndarray) -> np.ndarray:
        return actions + self.start if self.start.any() else actions


class BernoulliHead(nn.Module):
    """One logit per bit (independent Bernoullis); greedy sets the bits whose logit is > 0."""

    def __init__(self, in_dim: int, space: spaces.MultiBinary, gain: float = POLICY_GAIN):
        super().__init__()
        if len(space.shape) != 1:
            raise EnvError(f"MultiBinary actions must be 1-D, got shape {space.shape} in {space}")
        self.logits = orthogonal_init(nn.Linear(in_dim, int(space.shape[0])), gain)
        self.dtype = space.dtype

    def forward(self, features: torch.Tensor, mask: torch.Tensor | None = None) -> Bernoulli:
        if mask is not None:
            raise ValueError("action masks apply to Discrete and MultiDiscrete actions only")
        return Bernoulli(F.linear(features, self.logits.weight, self.logits.bias))

    def env_action(self, actions: np.ndarray) -> np.ndarray:
        return actions.astype(self.dtype)


class GaussianHead(nn.Module):
    """Mean from a Linear, log-std a free parameter (state-independent, as in PPO).

    squash=True gives a tanh-squashed Gaussian rescaled to the Box bounds; otherwise actions
    are unbounded and `env_action` clips them.
    """

    def __init__(
        self,
        in_dim: int,
        space: spaces.Box,
        gain: float = POLICY_GAIN,
        squash: bool = False,
        log_std_init: float = 0.0,
    ):
        super().__init__()
        if len(space.shape) != 1:
            raise EnvError(f"Box action spaces must be 1-D, got shape {space.shape} in {space}")
        low, high = space.low.astype(np.float64), space.high.astype(np.float64)
        if squash and not (np.isfinite(low).all() and np.isfinite(high).all()):
            raise EnvError(f"squash=True needs finite Box bounds, got {space}")
        dim = space.shape[0]
        self.mean = orthogonal_init(nn.Linear(in_dim, dim), gain)
        self.log_std = nn.Parameter(torch.full((dim,), float(log_std_init)))
        self.squash = squash
        self.low, self.high = low.astype(np.float32), high.astype(np.float32)
        if squash:
            center = torch.as_tensor((high + low) / 2.0, dtype=torch.float32)
            scale = torch.as_tensor((high - low) / 2.0, dtype=torch.float32)
            self.register_buffer("center", center, persistent=False)
            self.register_buffer("scale", scale, persistent=False)

    def forward(self, features: torch.Tensor, mask: torch.Tensor | None = None):
        if mask is not None:
            raise ValueError("action masks apply to discrete action spaces only")
        mean = F.linear(features, self.mean.weight, self.mean.bias)
        if self.squash:
            return SquashedGaussian(mean, self.log_std, self.center, self.scale)
        return DiagGaussian(mean, self.log_std)

    def env_action(self, actions: np.ndarray) -> np.ndarray:
        return actions if self.squash else np.clip(actions, self.low, self.high)


class StateDependentGaussianHead(GaussianHead):
    """gSDE's head (Raffin et al. 2022): the mean as GaussianHead's, a log-std per (feature,
    action) pair, and the exploration matrix's draw, which the agent renews with
    `resample_noise` (every `sde_sample_freq` steps or once a rollout). The draw travels in
    the state dict's extra state, so a resumed run explores with the same matrix."""

    def __init__(self, in_dim: int, space: spaces.Box, gain: float = POLICY_GAIN,
                 log_std_init: float = 0.0):
        super().__init__(in_dim, space, gain, False, log_std_init)
        self.log_std = nn.Parameter(torch.full((in_dim, space.shape[0]), float(log_std_init)))
        self.noise: torch.Tensor | None = None

    def resample_noise(self, n: int, rng: np.random.Generator) -> None:
        shape = (n, *self.log_std.shape)
        self.noise = torch.from_numpy(rng.standard_normal(shape, dtype=np.float32))

    def forward(self, features: torch.Tensor, mask: torch.Tensor | None = None):
        if mask is not None:
            raise ValueError("action masks apply to discrete action spaces only")
        mean = F.linear(features, self.mean.weight, self.mean.bias)
        return StateDependentGaussian(mean, features, self.log_std, self.noise)

    def get_extra_state(self) -> dict:
        return {"noise": self.noise}

    def set_extra_state(self, state: dict) -> None:
        self.noise = state["noise"]


def make_action_head(
    action_space: spaces.Space,
    in_dim: int,
    gain: float = POLICY_GAIN,
    squash: bool = False,
    log_std_init: float = 0.0,
    sde: bool = False,
) -> nn.Module:
    """The head for `action_space` (sde: gSDE's, for Box actions); EnvError naming the space
    and the supported ones."""
    if isinstance(action_space, spaces.Discrete):
        return CategoricalHead(in_dim, action_space, gain)
    if isinstance(action_space, spaces.MultiDiscrete):
        return MultiCategoricalHead(in_dim, action_space, gain)
    if isinstance(action_space, spaces.MultiBinary):
        return BernoulliHead(in_dim, action_space, gain)
    if isinstance(action_space, spaces.Box) and sde:
        return StateDependentGaussianHead(in_dim, action_space, gain, log_std_init)
    if isinstance(action_space, spaces.Box):
        return GaussianHead(in_dim, action_space, gain, squash, log_std_init)
    raise EnvError(
        f"action space {action_space} is not supported (supported: {SUPPORTED_ACTION_SPACES})"
    )
