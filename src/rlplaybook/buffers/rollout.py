"""On-policy rollout storage for PPO / A2C: time-major [T, N, ...] numpy arrays, preallocated.

Per step the agent writes one row (`add`); after T steps it computes GAE once
(`compute_returns_and_advantages`, via core.returns.gae) and then draws shuffled, flattened
torch minibatches (`minibatches`), or whole-env sequences for a recurrent policy
(`sequence_minibatches`). Storage is numpy so GAE runs on it directly; minibatches index
zero-copy torch views of it.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any, NamedTuple

import numpy as np
import torch
from gymnasium import spaces

from rlplaybook.core.errors import EnvError
from rlplaybook.core.returns import gae


class RolloutBatch(NamedTuple):
    """One minibatch, all torch tensors with a leading batch axis (obs a dict for Dict obs).

    For `sequence_minibatches` every field is [T, n_envs_in_batch, ...] instead, and
    `initial_state` / `episode_starts` are set.
    """

    obs: Any
    actions: torch.Tensor
    old_log_probs: torch.Tensor
    old_values: torch.Tensor
    advantages: torch.Tensor
    returns: torch.Tensor
    masks: torch.Tensor | None
    initial_state: torch.Tensor | None = None
    episode_starts: torch.Tensor | None = None
    # [B, K] returns of the extra reward streams (`RolloutBuffer.add_streams`), else None
    stream_returns: torch.Tensor | None = None


def _alloc_obs(space: spaces.Space, lead: tuple[int, int]):
    if isinstance(space, spaces.Dict):
        return {k: _alloc_obs(sub, lead) for k, sub in space.spaces.items()}
    if isinstance(space, spaces.Discrete):
        return np.zeros(lead, dtype=np.int64)
    if isinstance(space, (spaces.Box, spaces.MultiDiscrete, spaces.MultiBinary)):
        dtype = np.float32 if np.issubdtype(space.dtype, np.floating) else space.dtype
        return np.zeros(lead + tuple(space.shape), dtype=dtype)
    raise EnvError(f"RolloutBuffer cannot store observation space {space}")


def _alloc_actions(space: spaces.Space, lead: tuple[int, int]) -> np.ndarray:
    if isinstance(space, spaces.Discrete):
        return np.zeros(lead, dtype=np.int64)
    if isinstance(space, spaces.MultiDiscrete):
        return np.zeros(lead + tuple(space.shape), dtype=np.int64)
    if isinstance(space, (spaces.Box, spaces.MultiBinary)):  # bits as the Bernoulli's 0./1.
        return np.zeros(lead + tuple(space.shape), dtype=np.float32)
    raise EnvError(f"RolloutBuffer cannot store action space {space}")


def _flat(x, n: int):
    """[T, N, ...] -> [T*N, ...] views (dicts per key)."""
    if isinstance(x, dict):
        return {k: _flat(v, n) for k, v in x.items()}
    return x.reshape(n, *x.shape[2:])


def _to_torch(x):
    if isinstance(x, dict):
        return {k: _to_torch(v) for k, v in x.items()}
    return torch.from_numpy(x)


def _take(x, index):
    if isinstance(x, dict):
        return {k: v[index] for k, v in x.items()}
    return x[index]


class RolloutBuffer:
    """T steps x N envs of on-policy experience.

    `action_mask_size`: store boolean action masks of that width (None: no masks).
    `state_size`: width of a recurrent policy's state, stored once per rollout (0: none).
    """

    def __init__(
        self,
        n_steps: int,
        n_envs: int,
        obs_space: spaces.Space,
        action_space: spaces.Space,
        action_mask_size: int | None = None,
        state_size: int = 0,
    ):
        self.n_steps, self.n_envs = n_steps, n_envs
        lead = (n_steps, n_envs)
        self.obs = _alloc_obs(obs_space, lead)
        self.actions = _alloc_actions(action_space, lead)
        self.rewards = np.zeros(lead, dtype=np.float32)
        self.terminated = np.zeros(lead, dtype=bool)
        self.truncated = np.zeros(lead, dtype=bool)
        self.values = np.zeros(lead, dtype=np.float32)
        self.log_probs = np.zeros(lead, dtype=np.float32)
        # V(final obs) for steps that were truncated; read only where truncated is set
        self.truncation_values = np.zeros(lead, dtype=np.float32)
        self.action_masks = (
            None if action_mask_size is None else np.ones(lead + (action_mask_size,), dtype=bool)
        )
        self.advantages = np.zeros(lead, dtype=np.float32)
        self.returns = np.zeros(lead, dtype=np.float32)
        self.deltas = np.zeros(lead, dtype=np.float32)  # TD errors, for diagnostics
        self.state_size = state_size
        self.initial_state = np.zeros((n_envs, state_size), dtype=np.float32)
        self.first_episode_starts = np.ones(n_envs, dtype=bool)
        self.pos = 0
        self.ready = False  # advantages computed for the current contents
        self.stream_names: tuple[str, ...] = ()
        self.stream_returns: np.ndarray | None = None

    def add_streams(self, names: tuple[str, ...]) -> None:
        """Extra reward streams with their own value heads (PPO's intrinsic and cost critics),
        stored [T, N, K]. Their rewards are written per step (`add_stream_rewards`), their
        values for the whole rollout at once (`compute_stream_returns`): the network does not
        change during a rollout, so V_k(s_t) then equals its value at acting time."""
        lead = (self.n_steps, self.n_envs, len(names))
        self.stream_names = tuple(names)
        self.stream_rewards = np.zeros(lead, dtype=np.float32)
        self.stream_truncation_values = np.zeros(lead, dtype=np.float32)
        self.stream_values = np.zeros(lead, dtype=np.float32)
        self.stream_advantages = np.zeros(lead, dtype=np.float32)
        self.stream_returns = np.zeros(lead, dtype=np.float32)

    def add_stream_rewards(self, rewards, next_values_if_truncated=None) -> None:
        """Rewards [N, K] of the step just `add`ed; V_k(final obs) [N, K] where it was truncated."""
        t = self.pos - 1
        self.stream_rewards[t] = rewards
        if next_values_if_truncated is not None:
            self.stream_truncation_values[t] = next_values_if_truncated

    def compute_stream_returns(self, values, last_values, gammas, gae_lambda: float, episodic) -> None:
        """GAE per extra stream k from V_k(s_t) [T, N, K] and V_k(s_T) [N, K].

        An episodic stream (cost) bootstraps like the main one: V_k(final obs) on truncation,
        nothing past termination. A non-episodic stream (RND's intrinsic return, Burda et al.
        2018) never stops at an episode end: the env is treated as one continuing stream, so
        the successor of a last step is the next episode's first observation."""
        self.stream_values[:] = values
        next_values = np.empty_like(self.stream_values)
        next_values[:-1] = self.stream_values[1:]
        next_values[-1] = last_values
        no_end = np.zeros((self.n_steps, self.n_envs), dtype=bool)
        for k in range(len(self.stream_names)):
            if episodic[k]:
                next_k = np.where(self.truncated, self.stream_truncation_values[..., k], next_values[..., k])
                ends = (self.terminated, self.terminated | self.truncated)
            else:
                next_k, ends = next_values[..., k], (no_end, no_end)
            adv, ret = gae(self.stream_rewards[..., k], self.stream_values[..., k], next_k, *ends,
                           gammas[k], gae_lambda)
            self.stream_advantages[..., k] = adv
            self.stream_returns[..., k] = ret

    @property
    def full(self) -> bool:
        return self.pos == self.n_steps

    # what a rollout collected elsewhere (a Ray env runner) carries: the rows `add` writes
    ROW_FIELDS = ("obs", "actions", "rewards", "terminated", "truncated", "values", "log_probs",
                  "truncation_values", "action_masks")

    def rows(self) -> dict[str, Any]:
        """Copies of a full rollout's per-step rows ([T, N, ...]; obs a dict for Dict obs)."""
        if not self.full:
            raise RuntimeError(f"RolloutBuffer holds {self.pos} of {self.n_steps} steps")
        out = {}
        for name in self.ROW_FIELDS:
            value = getattr(self, name)
            out[name] = (None if value is None else
                         {k: v.copy() for k, v in value.items()} if isinstance(value, dict) else value.copy())
        return out

    def load_rows(self, rows: dict[str, Any]) -> None:
        """Fill the buffer with a whole rollout (`rows()` of buffers whose envs, side by side
        along axis 1, are this buffer's), as `n_steps` calls to `add` would."""
        for name in self.ROW_FIELDS:
            store, value = getattr(self, name), rows[name]
            if store is None or value is None:
                continue
            if isinstance(store, dict):
                for key, part in store.items():
                    part[:] = value[key]
            else:
                store[:] = value
        self.pos = self.n_steps
        self.ready = False

    def reset(self, initial_state=None, episode_starts=None) -> None:
        """Start a new rollout; a recurrent agent passes its state and which envs start an
        episode at the first step, so training can replay the GRU from the same point."""
        self.pos = 0
        self.ready = False
        if initial_state is not None:
            self.initial_state[:] = np.asarray(initial_state)
        if episode_starts is not None:
            self.first_episode_starts[:] = np.asarray(episode_starts)

    def add(
        self,
        obs,
        action,
        reward,
        terminated,
        truncated,
        value,
        log_prob,
        next_value_if_truncated=None,
        action_mask=None,
    ) -> None:
        """Write one vector step into row `pos` (each argument [N, ...], numpy or CPU tensor).

        `value` and `log_prob` are V(s_t) and log pi(a_t|s_t) at acting time. Where an env
        was truncated, `next_value_if_truncated` holds V(final obs) (other entries ignored);
        it may be None when no env was truncated this step.
        """
        t = self.pos
        if t >= self.n_steps:
            raise RuntimeError(
                f"RolloutBuffer is full ({self.n_steps} steps); call reset() after the update"
            )
        if isinstance(self.obs, dict):
            for key, store in self.obs.items():
                store[t] = obs[key]
        else:
            self.obs[t] = obs
        self.actions[t] = action
        self.rewards[t] = reward
        self.terminated[t] = terminated
        self.truncated[t] = truncated
        self.values[t] = value
        self.log_probs[t] = log_prob
        if next_value_if_truncated is not None:
            self.truncation_values[t] = next_value_if_truncated
        elif self.truncated[t].any():
            raise ValueError("an env was truncated: pass next_value_if_truncated = V(final obs)")
        if self.action_masks is not None and action_mask is not None:
            self.action_masks[t] = action_mask
        self.pos = t + 1
        self.ready = False

    def compute_returns_and_advantages(
        self, last_values, gamma: float, gae_lambda: float
    ) -> None:
        """GAE over the full rollout (Schulman et al. 2016); `last_values` = V(s_T) for the obs after
        the last step. The successor value of step t is V(s_{t+1}), except V(final obs) where
        step t was truncated and nothing where it terminated."""
        if not self.full:
            raise RuntimeError(f"rollout holds {self.pos} of {self.n_steps} steps")
        next_values = np.empty_like(self.values)
        next_values[:-1] = self.values[1:]
        next_values[-1] = np.asarray(last_values, dtype=np.float32)
        np.copyto(next_values, self.truncation_values, where=self.truncated)
        dones = self.terminated | self.truncated
        # delta_t = r_t + gamma (1 - terminated_t) V(s_{t+1}) - V(s_t), kept for the seed's
        # advantage/TD-error diagnostics (gae recomputes it internally)
        np.copyto(self.deltas, self.rewards + gamma * ~self.terminated * next_values - self.values)
        advantages, returns = gae(
            self.rewards, self.values, next_values, self.terminated, dones, gamma, gae_lambda
        )
        self.advantages[:] = advantages
        self.returns[:] = returns
        self.ready = True

    def episode_starts(self) -> np.ndarray:
        """[T, N]: True where step t is the first of an episode (a recurrent reset)."""
        starts = np.empty((self.n_steps, self.n_envs), dtype=bool)
        starts[0] = self.first_episode_starts
        starts[1:] = (self.terminated | self.truncated)[:-1]
        return starts

    def _fields(self) -> dict[str, Any]:
        if not self.ready:
            raise RuntimeError("call compute_returns_and_advantages() before drawing batches")
        return {
            "obs": self.obs,
            "actions": self.actions,
            "old_log_probs": self.log_probs,
            "old_values": self.values,
            "advantages": self.advantages,
            "returns": self.returns,
            "masks": self.action_masks,
            "stream_returns": self.stream_returns,
        }

    def minibatches(self, batch_size: int, rng: np.random.Generator) -> Iterator[RolloutBatch]:
        """One epoch of shuffled minibatches over all T*N samples (the last may be smaller)."""
        n = self.n_steps * self.n_envs
        flat = {k: None if v is None else _to_torch(_flat(v, n)) for k, v in self._fields().items()}
        order = torch.from_numpy(rng.permutation(n))
        for start in range(0, n, batch_size):
            index = order[start : start + batch_size]
            yield RolloutBatch(
                **{k: None if v is None else _take(v, index) for k, v in flat.items()}
            )

    def sequence_minibatches(
        self, n_minibatches: int, rng: np.random.Generator
    ) -> Iterator[RolloutBatch]:
        """Shuffled groups of whole env sequences, time-major [T, n, ...], with each group's
        initial recurrent state and episode starts (for ActorCritic.evaluate_sequence)."""
        if not 1 <= n_minibatches <= self.n_envs:
            raise ValueError(f"n_minibatches must be in [1, {self.n_envs}], got {n_minibatches}")
        fields = {k: None if v is None else _to_torch(v) for k, v in self._fields().items()}
        state = torch.from_numpy(self.initial_state)
        starts = torch.from_numpy(self.episode_starts())
        for envs in np.array_split(rng.permutation(self.n_envs), n_minibatches):
            index = torch.from_numpy(envs)
            batch = {
                k: None if v is None else _take_envs(v, index) for k, v in fields.items()
            }
            yield RolloutBatch(
                **batch, initial_state=state[index], episode_starts=starts[:, index]
            )


def _take_envs(x, index):
    if isinstance(x, dict):
        return {k: v[:, index] for k, v in x.items()}
    return x[:, index]


def explained_variance(predicted, target) -> float:
    """1 - Var[target - predicted] / Var[target] (seed metric `explained_variance`): 1 is a
    perfect critic, 0 no better than a constant, negative worse; nan when target is constant."""
    predicted = np.asarray(predicted, dtype=np.float64).reshape(-1)
    target = np.asarray(target, dtype=np.float64).reshape(-1)
    target_var = target.var()
    if target_var == 0.0:
        return float("nan")
    return float(1.0 - (target - predicted).var() / target_var)
