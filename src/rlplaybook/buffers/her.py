"""Hindsight experience replay (Andrychowicz et al. 2017) for goal-conditioned envs.

Observations are Dicts with `observation`, `achieved_goal` and `desired_goal`. Transitions
are stored as they happened; relabelling happens when a batch is drawn: a share
k / (k + 1) of the sampled transitions (seed cookbook: "relabel ratio 4:1") whose episode
has finished gets a new desired goal, an achieved goal from the same episode:

  future   the achieved goal after a uniformly drawn step t' in [t, end of episode]
  final    the achieved goal at the end of the episode
  episode  the achieved goal after any step of the episode

and its reward is recomputed with `compute_reward(achieved_goal', new_goal, info)` (the
goal env's vectorised reward). With `terminal_on_success` a relabelled transition whose
next state reaches the new goal is terminal, as in envs that end an episode on success.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any, Literal

import numpy as np
from gymnasium import spaces

from rlplaybook.buffers.replay import ReplayBuffer
from rlplaybook.core.errors import EnvError

GOAL_KEYS = ("observation", "achieved_goal", "desired_goal")
HerStrategy = Literal["future", "final", "episode"]
RewardFn = Callable[[np.ndarray, np.ndarray, Any], np.ndarray]


def check_goal_space(space: spaces.Space) -> None:
    if not isinstance(space, spaces.Dict) or not set(GOAL_KEYS) <= set(space.spaces):
        raise EnvError(
            f"her=true needs a Dict observation space with keys {', '.join(GOAL_KEYS)} "
            f"(a goal-conditioned env), got {space}"
        )


def sparse_goal_reward(threshold: float) -> RewardFn:
    """-1 until ||achieved - desired|| <= threshold, then 0: the reward of the bit-flipping env
    and of gymnasium-robotics' sparse goal envs (threshold 0.05)."""

    def compute_reward(achieved_goal, desired_goal, info=None) -> np.ndarray:
        diff = np.asarray(achieved_goal, dtype=np.float64) - np.asarray(desired_goal, dtype=np.float64)
        distance = np.linalg.norm(diff.reshape(diff.shape[0], -1), axis=-1)
        return -(distance > threshold).astype(np.float32)

    return compute_reward


class HerReplayBuffer(ReplayBuffer):
    def __init__(
        self,
        *args,
        compute_reward: RewardFn,
        strategy: HerStrategy = "future",
        k: int = 4,
        terminal_on_success: bool = True,
        **kwargs,
    ) -> None:
        super().__init__(*args, **kwargs)
        check_goal_space(self.obs_space)
        if self.n_step != 1:
            raise ValueError("hindsight relabelling works with one-step targets only (n_step=1)")
        self.compute_reward = compute_reward
        self.strategy, self.k = strategy, int(k)
        self.terminal_on_success = terminal_on_success
        lead = (self.rows, self.n_envs)
        # absolute vector step at which each slot's episode started / ended (-1: running)
        self.episode_start = np.zeros(lead, dtype=np.int64)
        self.episode_end = np.full(lead, -1, dtype=np.int64)
        self.current_start = np.zeros(self.n_envs, dtype=np.int64)

    def add(self, obs, action, reward, next_obs, terminated, truncated, extras=None) -> None:
        now, row = self.rows_written, self.pos
        self.episode_start[row] = self.current_start
        self.episode_end[row] = -1
        super().add(obs, action, reward, next_obs, terminated, truncated, extras)
        for env in np.flatnonzero(np.logical_or(terminated, truncated)):
            # rows of this episode still in the ring (a long one may have been overwritten)
            first = max(int(self.current_start[env]), now - self.rows + 1)
            self.episode_end[np.arange(first, now + 1) % self.rows, env] = now
            self.current_start[env] = now + 1

    def gather(self, slots: np.ndarray) -> dict[str, Any]:
        data = super().gather(slots)
        rows, env = np.divmod(slots, self.n_envs)
        end = self.episode_end[rows, env]
        relabel = (self.rng.random(len(slots)) < self.k / (self.k + 1)) & (end >= 0)
        if not relabel.any():
            return data
        rows, env, end = rows[relabel], env[relabel], end[relabel]
        now = self.rows_written - 1 - self.row_age(rows)  # absolute step of each sampled row
        if self.strategy == "future":
            first = now
        elif self.strategy == "final":
            first = end
        else:  # episode: any step still stored
            first = np.maximum(self.episode_start[rows, env], self.rows_written - self.rows)
        goal_step = first + np.floor(self.rng.random(len(rows)) * (end - first + 1)).astype(np.int64)
        new_goal = self.next_obs["achieved_goal"][goal_step % self.rows, env]

        obs, next_obs = data["obs"], data["next_obs"]
        obs["desired_goal"][relabel] = new_goal
        next_obs["desired_goal"][relabel] = new_goal
        reward = np.asarray(self.compute_reward(next_obs["achieved_goal"][relabel], new_goal, {}))
        data["rewards"] = data["rewards"].astype(np.float32, copy=True)
        data["rewards"][relabel] = reward
        if self.terminal_on_success:
            # reached = the reward an exactly achieved goal earns (robust to the env's scale)
            at_goal = np.asarray(self.compute_reward(new_goal, new_goal, {}))
            reached = np.isclose(reward, at_goal)
            data["discounts"] = np.array(data["discounts"], dtype=np.float64)
            data["discounts"][relabel] = self.gamma * (1.0 - reached)
        return data

    def state_dict(self, include_contents: bool = False) -> dict[str, Any]:
        state = super().state_dict(include_contents)
        state["current_start"] = self.current_start.copy()
        if include_contents:
            state["contents"]["episode_start"] = self.episode_start
            state["contents"]["episode_end"] = self.episode_end
        return state

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        super().load_state_dict(state)
        contents = state.get("contents")
        if contents is None:  # an empty buffer: every env starts a fresh episode row
            self.current_start[:] = self.rows_written
            return
        self.current_start[:] = np.asarray(state["current_start"])
        self.episode_start[...] = np.asarray(contents["episode_start"])
        self.episode_end[...] = np.asarray(contents["episode_end"])
