"""Uniform experience replay with n-step returns: preallocated ring storage, numpy throughout.

Storage is time-major per env, [T, n_envs, ...] with T = ceil(capacity / n_envs): every
vector step writes one row, so the n steps after a sampled transition are the next rows of
the same env column and n-step windows are two fancy-indexing gathers. Observations keep
their space's dtype (uint8 images stay uint8, 4x smaller than float32); `next_obs` is the
true successor the Trainer hands over (the final observation where an episode ended).

A sample is drawn as flat slot indices (row * n_envs + env) and turned into one
`ReplayBatch` of torch tensors; `PrioritizedReplayBuffer` and `HerReplayBuffer` change
only how slots are drawn (`sample_slots`) or how a gathered batch is relabelled (`gather`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any, NamedTuple

import numpy as np
import torch
from gymnasium import spaces

from rlplaybook.core.errors import EnvError
from rlplaybook.core.returns import n_step_return


class ReplayBatch(NamedTuple):
    """One minibatch of torch tensors (obs / next_obs dicts for Dict spaces).

    `rewards` is the (n-step) return G and `discounts` gamma^m (1 - terminated), so every
    algorithm's target is `rewards + discounts * V(next_obs)`. `weights` are importance
    weights (ones for uniform replay), `slots` the flat indices priorities are updated at.
    """

    obs: Any
    actions: torch.Tensor
    rewards: torch.Tensor
    next_obs: Any
    discounts: torch.Tensor
    weights: torch.Tensor
    slots: np.ndarray
    extras: dict[str, torch.Tensor]


# ---- storage helpers: one array per space (a dict of them for Dict spaces) ---------------
def storage_dtype(space: spaces.Space) -> np.dtype:
    if isinstance(space, spaces.Discrete):
        return np.dtype(np.int64)
    if isinstance(space, (spaces.Box, spaces.MultiBinary, spaces.MultiDiscrete)):
        return np.dtype(np.float32) if np.issubdtype(space.dtype, np.floating) else np.dtype(space.dtype)
    raise EnvError(f"replay cannot store space {space} (supported: Box, Discrete, MultiDiscrete, "
                   "MultiBinary, Dict of those)")


def allocate(space: spaces.Space, lead: tuple[int, ...]):
    """Zeroed storage for `space` with leading axes `lead` (np.zeros maps pages lazily, so an
    unfilled 1M-slot buffer costs no memory until written)."""
    if isinstance(space, spaces.Dict):
        return {k: allocate(sub, lead) for k, sub in space.spaces.items()}
    shape = () if isinstance(space, spaces.Discrete) else tuple(space.shape)
    return np.zeros(lead + shape, dtype=storage_dtype(space))


def flat_view(store, n_slots: int):
    """[T, E, ...] -> [T*E, ...] views (no copy), so a flat slot index gathers directly."""
    if isinstance(store, dict):
        return {k: flat_view(v, n_slots) for k, v in store.items()}
    return store.reshape(n_slots, *store.shape[2:])


def write_row(store, row: int, value) -> None:
    if isinstance(store, dict):
        for k, part in store.items():
            part[row] = value[k]
    else:
        store[row] = value


def gather(store, index):
    if isinstance(store, dict):
        return {k: v[index] for k, v in store.items()}
    return store[index]


def to_torch(value):
    if isinstance(value, dict):
        return {k: torch.from_numpy(v) for k, v in value.items()}
    return torch.from_numpy(value)


class ReplayBuffer:
    """Ring buffer of transitions from `n_envs` parallel envs, sampled uniformly.

    `extras` names per-transition fields beyond the usual ones, as {name: (shape, dtype)}
    (Bootstrapped DQN stores its Bernoulli head masks this way).
    """

    def __init__(
        self,
        capacity: int,
        n_envs: int,
        obs_space: spaces.Space,
        action_space: spaces.Space,
        gamma: float = 0.99,
        n_step: int = 1,
        extras: Mapping[str, tuple[tuple[int, ...], Any]] | None = None,
        seed: int = 0,
    ) -> None:
        if n_step < 1:
            raise ValueError(f"n_step must be >= 1, got {n_step}")
        self.n_envs = n_envs
        self.rows = max(1, math.ceil(capacity / n_envs))
        self.capacity = self.rows * n_envs
        self.gamma, self.n_step = float(gamma), int(n_step)
        self.obs_space, self.action_space = obs_space, action_space
        lead = (self.rows, n_envs)
        self.obs = allocate(obs_space, lead)
        self.next_obs = allocate(obs_space, lead)
        self.actions = allocate(action_space, lead)
        self.rewards = np.zeros(lead, dtype=np.float32)
        self.terminated = np.zeros(lead, dtype=bool)
        self.dones = np.zeros(lead, dtype=bool)  # terminated or truncated: where windows stop
        self.extras = {name: np.zeros(lead + tuple(shape), dtype=dtype)
                       for name, (shape, dtype) in (extras or {}).items()}
        self.pos = 0  # next row to write
        self.full = False
        self.rows_written = 0  # vector steps ever added (absolute time of the next row)
        self.rng = np.random.default_rng(seed)
        self._last_slots: np.ndarray | None = None
        self._make_views()

    def _make_views(self) -> None:
        n = self.capacity
        self._obs, self._next_obs = flat_view(self.obs, n), flat_view(self.next_obs, n)
        self._actions, self._rewards = flat_view(self.actions, n), flat_view(self.rewards, n)
        self._terminated, self._dones = flat_view(self.terminated, n), flat_view(self.dones, n)
        self._extras = {k: flat_view(v, n) for k, v in self.extras.items()}

    # ---- writing --------------------------------------------------------------------
    @property
    def size(self) -> int:
        """Transitions stored."""
        return self.capacity if self.full else self.pos * self.n_envs

    def __len__(self) -> int:
        return self.size

    def add(self, obs, action, reward, next_obs, terminated, truncated,
            extras: Mapping[str, np.ndarray] | None = None) -> None:
        """Store one vector step (arrays with a leading n_envs axis)."""
        row = self.pos
        write_row(self.obs, row, obs)
        write_row(self.next_obs, row, next_obs)
        self.actions[row] = action
        self.rewards[row] = reward
        self.terminated[row] = terminated
        self.dones[row] = np.logical_or(terminated, truncated)
        for name, value in (extras or {}).items():
            self.extras[name][row] = value
        self.pos = (row + 1) % self.rows
        self.full = self.full or self.pos == 0
        self.rows_written += 1

    # ---- sampling -------------------------------------------------------------------
    def sample(self, batch_size: int, beta: float = 1.0) -> ReplayBatch:
        slots, weights = self.sample_slots(batch_size, beta)
        self._last_slots = slots
        data = self.gather(slots)
        return ReplayBatch(
            obs=to_torch(data["obs"]),
            actions=torch.from_numpy(data["actions"]),
            rewards=torch.from_numpy(data["rewards"].astype(np.float32)),
            next_obs=to_torch(data["next_obs"]),
            discounts=torch.from_numpy(data["discounts"].astype(np.float32)),
            weights=torch.from_numpy(weights),
            slots=slots,
            extras={k: torch.from_numpy(v) for k, v in data["extras"].items()},
        )

    def sample_slots(self, batch_size: int, beta: float) -> tuple[np.ndarray, np.ndarray]:
        """Uniform flat slot indices and their (unit) importance weights."""
        if self.size == 0:
            raise ValueError("cannot sample from an empty replay buffer")
        slots = self.rng.integers(0, self.size, size=batch_size)
        return slots, np.ones(batch_size, dtype=np.float32)

    def row_age(self, rows: np.ndarray) -> np.ndarray:
        """Vector steps since each row was written (0 for the newest)."""
        return (self.pos - 1 - rows) % self.rows

    def gather(self, slots: np.ndarray) -> dict[str, Any]:
        """numpy arrays of the sampled transitions, with n-step returns and discounts."""
        rows, env = np.divmod(slots, self.n_envs)
        data = {
            "obs": gather(self._obs, slots),
            "actions": self._actions[slots],
            "extras": {k: v[slots] for k, v in self._extras.items()},
        }
        if self.n_step == 1:  # one-step TD target r + gamma (1 - terminated) V(s')
            data["rewards"] = self._rewards[slots]
            data["discounts"] = self.gamma * (1.0 - self._terminated[slots])
            data["next_obs"] = gather(self._next_obs, slots)
            data["last_slots"] = slots
            return data
        # the n rows after each sampled one, same env; rows past the newest are not stored yet
        offsets = np.arange(self.n_step)
        window = ((rows[:, None] + offsets) % self.rows) * self.n_envs + env[:, None]
        valid = offsets < (self.row_age(rows) + 1)[:, None]
        returns, discounts, last = n_step_return(
            self._rewards[window], self._terminated[window], self._dones[window], valid, self.gamma
        )
        last_slots = window[np.arange(len(slots)), last]
        data["rewards"], data["discounts"] = returns, discounts
        data["next_obs"] = gather(self._next_obs, last_slots)
        data["last_slots"] = last_slots
        return data

    # ---- health metrics -------------------------------------------------------------
    def metrics(self) -> dict[str, float]:
        """replay/size and replay/age_mean (env steps since the last sampled batch was stored)."""
        out = {"replay/size": float(self.size)}
        if self._last_slots is not None:
            rows = self._last_slots // self.n_envs
            out["replay/age_mean"] = float(self.row_age(rows).mean() * self.n_envs)
        return out

    # ---- persistence ----------------------------------------------------------------
    def state_dict(self, include_contents: bool = False) -> dict[str, Any]:
        """Counters and the sampling rng always; the stored transitions only on request
        (they can be gigabytes). Without contents a reloaded buffer starts empty."""
        state: dict[str, Any] = {"rng": self.rng.bit_generator.state, "capacity": self.capacity}
        if include_contents:
            n = self.rows if self.full else self.pos  # only the rows written so far
            state["contents"] = {
                "pos": self.pos, "full": self.full, "rows_written": self.rows_written,
                **{name: _rows(getattr(self, name), n) for name in
                   ("obs", "next_obs", "actions", "rewards", "terminated", "dones", "extras")},
            }
        return state

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        self.rng.bit_generator.state = state["rng"]
        contents = state.get("contents")
        if contents is None:
            return
        if int(state["capacity"]) != self.capacity:
            raise ValueError(f"replay state holds {state['capacity']} slots, this buffer {self.capacity}")
        self.pos, self.full = int(contents["pos"]), bool(contents["full"])
        self.rows_written = int(contents["rows_written"])
        for name in ("obs", "next_obs", "actions", "rewards", "terminated", "dones", "extras"):
            _copy_into(getattr(self, name), contents[name])


def _rows(store, n: int):
    """The first n rows (views; dicts per key)."""
    if isinstance(store, dict):
        return {k: _rows(v, n) for k, v in store.items()}
    return store[:n]


def _copy_into(target, source) -> None:
    """Copy saved arrays (numpy or torch) into the first rows of preallocated storage,
    keeping views valid (a checkpoint holds only the rows that were written)."""
    if isinstance(target, dict):
        for k in target:
            _copy_into(target[k], source[k])
        return
    source = np.asarray(source.numpy() if isinstance(source, torch.Tensor) else source)
    target[:len(source)] = source
