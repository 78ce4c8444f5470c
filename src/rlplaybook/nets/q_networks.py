"""Value networks for off-policy learners.

DQN family: `QNetwork` = an observation encoder (MLP, CNN or Dict trunk, shared) and K heads
of Q-values, [B, K, n_actions] (K = 1 unless Bootstrapped DQN); each head plain or dueling,
its linears plain or NoisyNet. Actor-critic: `TwinQ` evaluates both critics of SAC / TD3 in
one batched matmul per layer, `DeterministicActor` (TD3) and `SquashedGaussianActor` (SAC)
act in the unit box [-1, 1]^d, which the agents map to the env's bounds.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import torch
import torch.nn.functional as F
from gymnasium import spaces
from torch import nn

from rlplaybook.nets.distributions import SquashedGaussian
from rlplaybook.nets.encoders import featurizer, is_flat_float_box, make_encoder
from rlplaybook.nets.mlp import MLP, activation_class
from rlplaybook.nets.numpy_mlp import ACTIVATIONS, activate


# ---- NoisyNets ---------------------------------------------------------------------------
class NoisyLinear(nn.Module):
    """Linear layer with factorised Gaussian weight noise (Fortunato et al. 2018, seed
    cookbook "NoisyNets, sigma0 = 0.4"): w = mu_w + sigma_w * (f(e_out) f(e_in)^T),
    b = mu_b + sigma_b * f(e_out), f(x) = sign(x) sqrt|x|.

    The noise matrix is never formed: x w^T = x mu^T + ((x * f(e_in)) sigma^T) * f(e_out).
    Noise is redrawn by `reset_noise` from the layer's own generator (seeded, saved), and
    `noise_enabled = False` gives the mean network (greedy evaluation).
    """

    def __init__(self, in_dim: int, out_dim: int, sigma0: float = 0.4) -> None:
        super().__init__()
        self.in_dim, self.out_dim = in_dim, out_dim
        bound = 1.0 / math.sqrt(in_dim)
        self.weight_mu = nn.Parameter(torch.empty(out_dim, in_dim).uniform_(-bound, bound))
        self.bias_mu = nn.Parameter(torch.empty(out_dim).uniform_(-bound, bound))
        self.weight_sigma = nn.Parameter(torch.full((out_dim, in_dim), sigma0 * bound))
        self.bias_sigma = nn.Parameter(torch.full((out_dim,), sigma0 * bound))
        self.register_buffer("eps_in", torch.zeros(in_dim))
        self.register_buffer("eps_out", torch.zeros(out_dim))
        self.noise_enabled = True

    @staticmethod
    def _scaled(noise: torch.Tensor) -> torch.Tensor:
        return noise.sign() * noise.abs().sqrt()

    def reset_noise(self, generator: torch.Generator | None = None) -> None:
        with torch.no_grad():
            self.eps_in.copy_(self._scaled(torch.randn(self.in_dim, generator=generator)))
            self.eps_out.copy_(self._scaled(torch.randn(self.out_dim, generator=generator)))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out = F.linear(x, self.weight_mu, self.bias_mu)
        if not self.noise_enabled:
            return out
        noise = F.linear(x * self.eps_in, self.weight_sigma) * self.eps_out
        return out + noise + self.bias_sigma * self.eps_out


def linear(in_dim: int, out_dim: int, noisy: bool, sigma0: float) -> nn.Module:
    return NoisyLinear(in_dim, out_dim, sigma0) if noisy else nn.Linear(in_dim, out_dim)


# ---- DQN family --------------------------------------------------------------------------
class QNetwork(nn.Module):
    """obs -> Q [B, n_heads, n_actions].

    dueling: Q = V + A - mean_a A (Wang et al. 2016), per head. n_heads > 1: Bootstrapped
    DQN's K heads on one shared body; each head's weights are its own rows of one Linear,
    so all heads cost one matmul. noisy: the heads' linears are NoisyLinear.
    """

    def __init__(
        self,
        obs_space: spaces.Space,
        n_actions: int,
        hidden_sizes: Sequence[int] = (64, 64),
        activation: str = "relu",
        dueling: bool = False,
        noisy: bool = False,
        noisy_sigma0: float = 0.4,
        n_heads: int = 1,
        seed: int = 0,
    ) -> None:
        super().__init__()
        self.encoder = make_encoder(obs_space, hidden_sizes, activation)
        self.n_actions, self.n_heads, self.dueling = n_actions, n_heads, dueling
        width = self.encoder.out_dim
        self.advantage = linear(width, n_heads * n_actions, noisy, noisy_sigma0)
        self.value = linear(width, n_heads, noisy, noisy_sigma0) if dueling else None
        self.noisy_layers = [m for m in self.modules() if isinstance(m, NoisyLinear)]
        self.noise_generator = torch.Generator().manual_seed(seed)
        self.reset_noise()

    def forward(self, obs) -> torch.Tensor:
        features = self.encoder(obs)
        out = self.advantage(features).view(-1, self.n_heads, self.n_actions)
        if self.value is None:
            return out
        value = self.value(features).unsqueeze(-1)
        return value + out - out.mean(dim=-1, keepdim=True)  # dueling aggregation

    def reset_noise(self) -> None:
        for layer in self.noisy_layers:
            layer.reset_noise(self.noise_generator)

    def set_noise(self, enabled: bool) -> None:
        for layer in self.noisy_layers:
            layer.noise_enabled = enabled


class NumpyQ:
    """numpy forward pass of a QNetwork, for acting on a few observations per step.

    At batch sizes of one to a few, torch's per-op dispatch costs ~10 us per layer while the
    arithmetic costs well under one; numpy does the same pass several times faster. The
    arrays are *views* of the torch parameters, so optimizer steps and load_state_dict (both
    in place) are seen at once. `NumpyQ.supports(net)` says whether the network qualifies:
    a flat float Box observation, a plain MLP body (relu or tanh, no LayerNorm), no noise.
    """

    def __init__(self, net: QNetwork) -> None:
        self.net = net
        self.hidden = [(lin.weight.detach().numpy().T, lin.bias.detach().numpy())
                       for lin in net.encoder.trunk.linears]
        self.activation = net.encoder.trunk.activation
        self.advantage = (net.advantage.weight.detach().numpy().T, net.advantage.bias.detach().numpy())
        self.value = None if net.value is None else (
            net.value.weight.detach().numpy().T, net.value.bias.detach().numpy())

    @classmethod
    def supports(cls, net: QNetwork, obs_space: spaces.Space) -> bool:
        trunk = net.encoder.trunk
        return (is_flat_float_box(obs_space) and net.encoder.features is None
                and isinstance(trunk, MLP) and not trunk.layer_norm
                and trunk.activation in ACTIVATIONS and not net.noisy_layers)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        x = np.asarray(obs, dtype=np.float32)
        for weight, bias in self.hidden:
            x = activate(x @ weight + bias, self.activation)
        out = (x @ self.advantage[0] + self.advantage[1]).reshape(len(x), self.net.n_heads, -1)
        if self.value is None:
            return out
        value = (x @ self.value[0] + self.value[1])[..., None]
        return value + out - out.mean(axis=-1, keepdims=True)  # dueling aggregation


# ---- actor-critic ------------------------------------------------------------------------
class ObsFlattener(nn.Module):
    """Parameter-free obs -> float vector (flat Box passes through; Dict keys concatenated)."""

    def __init__(self, obs_space: spaces.Space) -> None:
        super().__init__()
        self.features = None if is_flat_float_box(obs_space) else featurizer(obs_space)
        if self.features is not None and any(True for _ in self.features.parameters()):
            raise ValueError(f"{obs_space} needs a learned encoder; actor-critics here take vectors")
        self.out_dim = obs_space.shape[0] if self.features is None else self.features.out_dim

    def forward(self, obs) -> torch.Tensor:
        return obs if self.features is None else self.features(obs)


class EnsembleLinear(nn.Module):
    """`members` independent Linear layers applied as one batched matmul: [M, B, in] -> [M, B, out].
    Initialised like nn.Linear (uniform +-1/sqrt(in)), each member independently."""

    def __init__(self, members: int, in_dim: int, out_dim: int) -> None:
        super().__init__()
        bound = 1.0 / math.sqrt(in_dim)
        self.weight = nn.Parameter(torch.empty(members, in_dim, out_dim).uniform_(-bound, bound))
        self.bias = nn.Parameter(torch.empty(members, 1, out_dim).uniform_(-bound, bound))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.baddbmm(self.bias, x, self.weight)


class TwinQ(nn.Module):
    """Q1(s, a) and Q2(s, a) stacked, [2, B], from one forward (clipped double Q, TD3/SAC)."""

    def __init__(self, obs_space: spaces.Space, action_dim: int, hidden_sizes: Sequence[int] = (256, 256),
                 activation: str = "relu", members: int = 2) -> None:
        super().__init__()
        self.flatten = ObsFlattener(obs_space)
        self.members = members
        widths = [self.flatten.out_dim + action_dim, *hidden_sizes, 1]
        self.layers = nn.ModuleList(EnsembleLinear(members, i, o) for i, o in zip(widths[:-1], widths[1:]))
        self.act = activation_class(activation)()

    def forward(self, obs, action: torch.Tensor) -> torch.Tensor:
        x = torch.cat([self.flatten(obs), action], dim=-1)
        x = x.unsqueeze(0).expand(self.members, *x.shape)
        for layer in self.layers[:-1]:
            x = self.act(layer(x))
        return self.layers[-1](x).squeeze(-1)


def twin_q_with_target(obs_space: spaces.Space, action_dim: int, hidden_sizes: Sequence[int],
                       activation: str, members: int = 2) -> tuple[TwinQ, TwinQ]:
    """A critic and its target: built separately (each draws its own init, which the target then
    overwrites), the target a frozen copy of the critic."""
    critic = TwinQ(obs_space, action_dim, hidden_sizes, activation, members)
    target = TwinQ(obs_space, action_dim, hidden_sizes, activation, members)
    target.load_state_dict(critic.state_dict())
    target.requires_grad_(False)
    return critic, target


class DeterministicActor(nn.Module):
    """mu(s) = tanh(MLP(s)) in [-1, 1]^d (TD3)."""

    def __init__(self, obs_space: spaces.Space, action_dim: int, hidden_sizes: Sequence[int] = (256, 256),
                 activation: str = "relu") -> None:
        super().__init__()
        self.flatten = ObsFlattener(obs_space)
        self.net = MLP(self.flatten.out_dim, hidden_sizes, action_dim, activation)

    def forward(self, obs) -> torch.Tensor:
        return torch.tanh(self.net(self.flatten(obs)))


LOG_STD_MIN, LOG_STD_MAX = -5.0, 2.0  # the std floor and ceiling SAC implementations use


class SquashedGaussianActor(nn.Module):
    """pi(a|s) = tanh(N(mu(s), sigma(s)^2)) in [-1, 1]^d, state-dependent std (SAC)."""

    def __init__(self, obs_space: spaces.Space, action_dim: int, hidden_sizes: Sequence[int] = (256, 256),
                 activation: str = "relu") -> None:
        super().__init__()
        self.flatten = ObsFlattener(obs_space)
        self.trunk = MLP(self.flatten.out_dim, hidden_sizes, None, activation)
        self.mean_and_log_std = nn.Linear(self.trunk.out_dim, 2 * action_dim)
        self.register_buffer("center", torch.zeros(action_dim), persistent=False)
        self.register_buffer("scale", torch.ones(action_dim), persistent=False)

    def forward(self, obs) -> SquashedGaussian:
        mean, log_std = self.mean_and_log_std(self.trunk(self.flatten(obs))).chunk(2, dim=-1)
        # a smooth squash of log-std into [LOG_STD_MIN, LOG_STD_MAX] (keeps its gradient)
        log_std = LOG_STD_MIN + 0.5 * (LOG_STD_MAX - LOG_STD_MIN) * (torch.tanh(log_std) + 1.0)
        return SquashedGaussian(mean, log_std, self.center, self.scale)
