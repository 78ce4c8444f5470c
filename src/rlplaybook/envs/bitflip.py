"""Bit flipping (Andrychowicz et al. 2017, HER section 3.1): the sparse-reward goal env that plain
DQN cannot solve beyond a few bits and DQN + HER solves easily.

State and goal are n random bits; action i flips bit i. The reward is -1 per step until
the state equals the goal (then 0, and the episode terminates); an episode is truncated
after n steps (always enough: n flips reach any goal). Observations are a Dict of
`observation` (the bits), `achieved_goal` (the same bits) and `desired_goal`, and
`compute_reward` is vectorised over a leading batch axis, as goal envs' is.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces


class BitFlipEnv(gym.Env):
    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(self, n_bits: int = 15, max_steps: int | None = None) -> None:
        if n_bits < 1:
            raise ValueError(f"n_bits must be >= 1, got {n_bits}")
        self.n_bits = int(n_bits)
        self.max_steps = self.n_bits if max_steps is None else int(max_steps)
        bits = spaces.MultiBinary(self.n_bits)
        self.observation_space = spaces.Dict(
            {"observation": bits, "achieved_goal": bits, "desired_goal": bits})
        self.action_space = spaces.Discrete(self.n_bits)
        self.state = np.zeros(self.n_bits, dtype=np.int8)
        self.goal = np.zeros(self.n_bits, dtype=np.int8)
        self.t = 0

    def _obs(self) -> dict[str, np.ndarray]:
        return {"observation": self.state.copy(), "achieved_goal": self.state.copy(),
                "desired_goal": self.goal.copy()}

    def compute_reward(self, achieved_goal, desired_goal, info=None) -> np.ndarray | float:
        """0 where achieved == desired (every bit), else -1; batched over leading axes."""
        diff = np.asarray(achieved_goal) != np.asarray(desired_goal)
        return -diff.any(axis=-1).astype(np.float32)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.state = self.np_random.integers(0, 2, self.n_bits).astype(np.int8)
        self.goal = self.np_random.integers(0, 2, self.n_bits).astype(np.int8)
        while np.array_equal(self.state, self.goal):  # a start on the goal teaches nothing
            self.goal = self.np_random.integers(0, 2, self.n_bits).astype(np.int8)
        self.t = 0
        return self._obs(), {"is_success": False}

    def step(self, action):
        self.state[int(action)] ^= 1
        self.t += 1
        reward = float(self.compute_reward(self.state, self.goal))
        success = reward == 0.0
        truncated = self.t >= self.max_steps and not success
        return self._obs(), reward, success, truncated, {"is_success": success}
