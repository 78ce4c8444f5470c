"""Observation encoders: raw batched observations -> one feature vector per sample.

`make_encoder` picks by space: Box -> flatten + MLP; Discrete / MultiDiscrete -> one-hot +
MLP; uint8 image Box -> Nature CNN (its 512-unit layer is the trunk, `hidden_sizes` unused);
MultiBinary -> flatten + MLP; Dict -> one featurizer per key, concatenated, then the MLP.
Every encoder takes a batch ([B, ...] tensors, a dict of them for Dict) and has `out_dim`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import torch
import torch.nn.functional as F
from gymnasium import spaces
from torch import nn

from rlplaybook.core.errors import EnvError
from rlplaybook.envs.wrappers import is_image_space
from rlplaybook.nets.cnn import NatureCNN
from rlplaybook.nets.mlp import MLP

SUPPORTED_OBS_SPACES = "Box, Discrete, MultiDiscrete, MultiBinary, Dict of those"


class Flatten(nn.Module):
    """[B, *shape] of any dtype -> [B, prod(shape)] float32."""

    def __init__(self, space: spaces.Box | spaces.MultiBinary):
        super().__init__()
        self.out_dim = math.prod(space.shape)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return obs.reshape(obs.shape[0], -1).float()


class OneHot(nn.Module):
    """Discrete [B] -> [B, n]; MultiDiscrete [B, K] -> [B, sum(nvec)] (one-hots side by side)."""

    def __init__(self, space: spaces.Discrete | spaces.MultiDiscrete):
        super().__init__()
        if isinstance(space, spaces.Discrete):
            self.multi = False
            self.out_dim = int(space.n)
            self.start = int(space.start)
        else:
            if len(space.nvec.shape) != 1:
                raise EnvError(f"MultiDiscrete observations must be 1-D, got nvec {space.nvec}")
            self.multi = True
            nvec = torch.as_tensor(space.nvec, dtype=torch.long)
            self.out_dim = int(nvec.sum())
            # element k of the observation lands at column offsets[k] + value
            offsets = torch.cumsum(nvec, 0) - nvec - torch.as_tensor(space.start, dtype=torch.long)
            self.register_buffer("offsets", offsets, persistent=False)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        idx = obs.long()
        if not self.multi:
            return F.one_hot(idx - self.start if self.start else idx, self.out_dim).float()
        out = torch.zeros(idx.shape[0], self.out_dim, device=idx.device)
        return out.scatter_(1, idx + self.offsets, 1.0)


class DictFeatures(nn.Module):
    """One featurizer per key (sorted, as gymnasium orders Dict spaces), concatenated."""

    def __init__(self, space: spaces.Dict):
        super().__init__()
        self.keys = list(space.spaces)
        self.parts = nn.ModuleDict({k: featurizer(sub, k) for k, sub in space.spaces.items()})
        self.out_dim = sum(p.out_dim for p in self.parts.values())

    def forward(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        return torch.cat([self.parts[k](obs[k]) for k in self.keys], dim=1)


def featurizer(space: spaces.Space, key: str | None = None) -> nn.Module:
    """The parameter-free (CNN aside) module that turns one space's batch into floats."""
    if is_image_space(space):
        return NatureCNN(space.shape)
    if isinstance(space, (spaces.Box, spaces.MultiBinary)):
        return Flatten(space)
    if isinstance(space, (spaces.Discrete, spaces.MultiDiscrete)):
        return OneHot(space)
    if isinstance(space, spaces.Dict) and key is None:
        return DictFeatures(space)
    where = f" (Dict key {key!r})" if key is not None else ""
    raise EnvError(
        f"observation space {space}{where} is not supported (supported: {SUPPORTED_OBS_SPACES})"
    )


class Encoder(nn.Module):
    """featurizer -> MLP trunk; a flat float Box skips the featurizer (the per-step fast path)."""

    def __init__(self, features: nn.Module | None, trunk: nn.Module, out_dim: int):
        super().__init__()
        self.features = features
        self.trunk = trunk
        self.out_dim = out_dim

    def forward(self, obs) -> torch.Tensor:
        if self.features is not None:
            obs = self.features(obs)
        return self.trunk(obs)


def is_flat_float_box(space: spaces.Space) -> bool:
    """1-D float Box: its batches go straight into the MLP, so they must arrive as float32
    tensors (ActorCritic converts numpy input; RolloutBuffer stores float obs as float32)."""
    return (
        isinstance(space, spaces.Box)
        and len(space.shape) == 1
        and np.issubdtype(space.dtype, np.floating)
    )


def make_encoder(
    obs_space: spaces.Space,
    hidden_sizes: Sequence[int] = (64, 64),
    activation: str = "tanh",
    layer_norm: bool = False,
) -> Encoder:
    """An Encoder for `obs_space`; EnvError naming the space when it is not supported."""
    if is_image_space(obs_space):
        cnn = NatureCNN(obs_space.shape)
        return Encoder(None, cnn, cnn.out_dim)
    if is_flat_float_box(obs_space):
        trunk = MLP(obs_space.shape[0], hidden_sizes, None, activation, layer_norm)
        return Encoder(None, trunk, trunk.out_dim)
    features = featurizer(obs_space)
    trunk = MLP(features.out_dim, hidden_sizes, None, activation, layer_norm)
    return Encoder(features, trunk, trunk.out_dim)
