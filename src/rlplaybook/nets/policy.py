"""Actor-critic network for PPO / A2C: an encoder per role (or one shared), an action head
and a value head, optionally a GRU memory.

Per-step cost matters more than anything here (it runs every env step with batches of a
few observations on CPU), so everything that can be decided once is decided in __init__:
the obs-to-tensor converter, whether a featurizer runs, whether the critic has its own trunk.
`act` is the acting fast path: numpy in, numpy out, no autograd.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, NamedTuple

import numpy as np
import torch
import torch.nn.functional as F
from gymnasium import spaces
from torch import nn

from rlplaybook.nets.encoders import make_encoder
from rlplaybook.nets.fast_act import NumpyActor, supports_fast_act
from rlplaybook.nets.heads import make_action_head
from rlplaybook.nets.mlp import POLICY_GAIN, VALUE_GAIN, orthogonal_init


class ActResult(NamedTuple):
    """What the agent stores per step: actions in the distribution's own form (unclipped,
    0-based), their log-probs and V(s); `state` is the GRU state after the step (or None)."""

    actions: np.ndarray
    log_probs: np.ndarray
    values: np.ndarray
    state: torch.Tensor | None


class ObsConverter:
    """numpy (or tensor) batch -> tensor batch: float Boxes as float32 (zero-copy when they
    already are), images keep uint8, discrete obs int64, Dicts per key. A class rather than
    a closure so a whole model pickles (Ray workers, torch.save(model))."""

    def __init__(self, space: spaces.Space):
        self.parts = None
        self.dtype = None
        if isinstance(space, spaces.Dict):
            self.parts = {k: ObsConverter(sub) for k, sub in space.spaces.items()}
        elif isinstance(space, spaces.Box) and np.issubdtype(space.dtype, np.floating):
            self.dtype = torch.float32
        elif isinstance(space, (spaces.Discrete, spaces.MultiDiscrete)):
            self.dtype = torch.long

    def __call__(self, obs):
        if self.parts is not None:
            return {k: convert(obs[k]) for k, convert in self.parts.items()}
        return torch.as_tensor(obs, dtype=self.dtype)


class ActorCritic(nn.Module):
    """pi(a|s) and V(s) for any supported obs space and Discrete / MultiDiscrete / MultiBinary /
    Box actions.

    shared=False gives actor and critic separate trunks (PPO's default for vector obs);
    shared=True one trunk, two heads (the usual choice for images). recurrent=True adds a
    GRUCell after the trunk (one per role when not shared); its state is [B, state_size],
    zeroed where an episode starts. sde=True explores Box actions with gSDE's head
    (heads.StateDependentGaussianHead): noise a function of the actor's features.
    ortho_init=False keeps PyTorch's default initialisation in place of the orthogonal one
    with role gains (RL-Zoo turns it off for gSDE on MountainCarContinuous).
    """

    def __init__(
        self,
        obs_space: spaces.Space,
        action_space: spaces.Space,
        hidden_sizes: Sequence[int] = (64, 64),
        activation: str = "tanh",
        shared: bool = False,
        recurrent: bool = False,
        gru_size: int = 64,
        squash: bool = False,
        layer_norm: bool = False,
        log_std_init: float = 0.0,
        sde: bool = False,
        ortho_init: bool = True,
        seed: int | None = None,
    ):
        super().__init__()
        self.obs_space, self.action_space = obs_space, action_space
        self.shared, self.recurrent, self.gru_size = shared, recurrent, gru_size
        self.to_tensor = ObsConverter(obs_space)
        self.actor_encoder = make_encoder(obs_space, hidden_sizes, activation, layer_norm)
        self.critic_encoder = (
            None if shared else make_encoder(obs_space, hidden_sizes, activation, layer_norm)
        )
        feature_dim = self.actor_encoder.out_dim
        if recurrent:
            self.actor_gru = nn.GRUCell(feature_dim, gru_size)
            self.critic_gru = None if shared else nn.GRUCell(feature_dim, gru_size)
            feature_dim = gru_size
        self.state_size = (gru_size if shared else 2 * gru_size) if recurrent else 0
        self.action_head = make_action_head(
            action_space, feature_dim, POLICY_GAIN, squash, log_std_init, sde
        )
        self.value_head = orthogonal_init(nn.Linear(feature_dim, 1), VALUE_GAIN)
        if not ortho_init:  # PyTorch's default init instead, layer by layer (SB3's ortho_init=False)
            for module in self.modules():
                if isinstance(module, (nn.Linear, nn.Conv2d)):
                    module.reset_parameters()
        # the hot path calls the trunks directly when there is no featurizer to run
        self._actor_trunk = self._direct(self.actor_encoder)
        self._critic_trunk = self._direct(self.critic_encoder) if not shared else None
        # seeded from torch's RNG unless given, so torch.manual_seed fixes acting too
        if seed is None:
            seed = int(torch.randint(0, 2**62, ()).item())
        self.act_rng = np.random.default_rng(seed)
        self.fast_actor = NumpyActor(self) if supports_fast_act(self) else None

    @staticmethod
    def _direct(encoder: nn.Module) -> nn.Module:
        return encoder.trunk if encoder.features is None else encoder

    def as_tensors(self, obs):
        """Convert a numpy batch; tensors (or a dict of them) pass through untouched."""
        if isinstance(obs, torch.Tensor):
            return obs
        if isinstance(obs, dict) and isinstance(next(iter(obs.values())), torch.Tensor):
            return obs
        return self.to_tensor(obs)

    # ---- feed-forward -------------------------------------------------------------------
    def dist_and_value(self, obs, mask: torch.Tensor | None = None):
        """(action distribution, V(s) [B]) for a batch of observations (numpy or tensors)."""
        if self.recurrent:
            raise RuntimeError("recurrent ActorCritic: use step(obs, state, episode_starts)")
        obs = self.as_tensors(obs)
        # .forward directly: these run every env step, and __call__'s hook bookkeeping
        # costs about as much as a tiny layer does
        actor_features = self._actor_trunk.forward(obs)
        if self.shared:
            critic_features = actor_features
        else:
            critic_features = self._critic_trunk.forward(obs)
        if mask is not None and not isinstance(mask, torch.Tensor):
            mask = torch.as_tensor(mask, dtype=torch.bool)
        dist = self.action_head.forward(actor_features, mask)
        return dist, self._value_of(critic_features)

    def _value_of(self, features: torch.Tensor) -> torch.Tensor:
        head = self.value_head
        return F.linear(features, head.weight, head.bias)[:, 0]

    def value(self, obs, state: torch.Tensor | None = None, episode_starts=None) -> torch.Tensor:
        """V(s) [B]; the recurrent form needs the GRU state and episode starts too."""
        if self.recurrent:
            if state is None or episode_starts is None:
                raise ValueError("recurrent ActorCritic.value needs state and episode_starts")
            return self.step(obs, state, episode_starts)[1]
        obs = self.as_tensors(obs)
        trunk = self._actor_trunk if self.shared else self._critic_trunk
        return self._value_of(trunk.forward(obs))

    def act(
        self,
        obs,
        mask=None,
        deterministic: bool = False,
        state: torch.Tensor | None = None,
        episode_starts=None,
        rng: np.random.Generator | None = None,
    ) -> ActResult:
        """Acting fast path: numpy batch in; actions, log-probs, values as numpy out.

        Small flat-obs models run a numpy mirror (see fast_act.py) sampling from
        `self.act_rng`; the rest run `dist_and_value` / `step` under no_grad, sampling from
        torch's RNG. `rng` given (sampled evaluation): samples come from it instead, and
        neither `act_rng` nor torch's RNG moves. (no_grad rather than inference_mode: a
        returned GRU state may later be fed to a step that builds a graph, which inference
        tensors refuse.)
        """
        if self.fast_actor is not None and self.fast_actor.refresh():
            actions, log_probs, values = self.fast_actor(
                obs, mask, deterministic, self.act_rng if rng is None else rng)
            return ActResult(actions, log_probs, values, None)
        with torch.no_grad():
            if self.recurrent:
                dist, value, state = self.step(obs, state, episode_starts, mask)
            else:
                dist, value = self.dist_and_value(obs, mask)
            if deterministic:
                actions = dist.mode()
            elif rng is None:
                actions = dist.sample()
            else:  # a generator of its own, seeded from `rng`: torch's global RNG stays put
                actions = dist.sample(torch.Generator().manual_seed(int(rng.integers(2**63))))
            log_probs = dist.log_prob(actions)
        return ActResult(actions.numpy(), log_probs.numpy(), value.numpy(), state)

    # the acting RNG travels in state_dict (as `_extra_state`), so a resumed run samples
    # the same actions; a dict of ints loads under torch.load(weights_only=True)
    def get_extra_state(self) -> dict[str, Any]:
        return {"act_rng": self.act_rng.bit_generator.state}

    def set_extra_state(self, state: dict[str, Any]) -> None:
        self.act_rng.bit_generator.state = state["act_rng"]

    def env_action(self, actions: np.ndarray) -> np.ndarray:
        """Stored actions -> env actions (Box clipping, Discrete start offset, MultiBinary dtype)."""
        return self.action_head.env_action(actions)

    # ---- recurrent ----------------------------------------------------------------------
    def initial_state(self, batch_size: int) -> torch.Tensor:
        return torch.zeros(batch_size, self.state_size)

    def _memory(self, actor_features, critic_features, state, starts):
        # zero the memory where an episode starts: h_t = GRU(x_t, (1 - start_t) h_{t-1})
        state = state * (1.0 - starts).unsqueeze(-1)
        g = self.gru_size
        actor_h = self.actor_gru(actor_features, state[:, :g])
        if self.shared:
            return actor_h, actor_h, actor_h
        critic_h = self.critic_gru(critic_features, state[:, g:])
        return actor_h, critic_h, torch.cat([actor_h, critic_h], dim=1)

    def _encode_both(self, obs):
        actor_features = self.actor_encoder(obs)
        critic_features = None if self.shared else self.critic_encoder(obs)
        return actor_features, critic_features

    def step(self, obs, state: torch.Tensor, episode_starts, mask=None):
        """One recurrent step -> (dist, V(s) [B], new state [B, state_size])."""
        obs = self.as_tensors(obs)
        starts = torch.as_tensor(episode_starts, dtype=torch.float32)
        actor_h, critic_h, state = self._memory(*self._encode_both(obs), state, starts)
        if mask is not None:
            mask = torch.as_tensor(mask, dtype=torch.bool)
        return self.action_head(actor_h, mask), self._value_of(critic_h), state

    def evaluate_sequence(self, obs, initial_state, episode_starts, mask=None):
        """Replay a [T, B] sequence from `initial_state` -> (dist over T*B, V [T*B]).

        Observations arrive time-major [T, B, ...]; the GRU steps through T in order, resetting
        where `episode_starts[t]` is set, so gradients flow through the whole sequence.
        """
        starts = torch.as_tensor(episode_starts, dtype=torch.float32)
        n_steps, batch = starts.shape
        flat = _flatten_time(self.as_tensors(obs))
        actor_features, critic_features = self._encode_both(flat)
        actor_features = actor_features.view(n_steps, batch, -1)
        if critic_features is not None:
            critic_features = critic_features.view(n_steps, batch, -1)
        state = initial_state
        actor_out, critic_out = [], []
        for t in range(n_steps):
            critic_t = None if critic_features is None else critic_features[t]
            actor_h, critic_h, state = self._memory(actor_features[t], critic_t, state, starts[t])
            actor_out.append(actor_h)
            critic_out.append(critic_h)
        actor_h, critic_h = torch.cat(actor_out), torch.cat(critic_out)
        if mask is not None:
            mask = torch.as_tensor(mask, dtype=torch.bool).reshape(n_steps * batch, -1)
        return self.action_head(actor_h, mask), self._value_of(critic_h)


def _flatten_time(obs):
    """[T, B, ...] -> [T*B, ...] (per key for Dict observations)."""
    if isinstance(obs, dict):
        return {k: v.reshape(-1, *v.shape[2:]) for k, v in obs.items()}
    return obs.reshape(-1, *obs.shape[2:])
