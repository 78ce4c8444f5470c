"""Deep sea (Osband et al. 2019, bsuite): an N x N grid where only a committed explorer wins.

The agent starts in the top-left cell and drops one row every step, moving one column left
or right. It pays `move_cost / N` for every move right and earns 1 only in the bottom-right
cell, which needs N - 1 rights in a row: a dithering policy finds it with probability about
2^-(N-1), while the small cost teaches "always left" (return 0) first. Which action means
"right" is drawn per cell from `mapping_seed`, so no fixed action index solves it; every
copy of the env with the same seed is the same MDP.

Observation: one-hot of the cell (Box of N*N floats), `grid_shape = (N, N)` for heatmaps.
With `obs_noise = sigma > 0` every observation gets N(0, sigma^2) noise on each entry: the
observation is then continuous (no two are equal, so exact visit counts see every state as
new) while still identifying the cell, the case hashed counts (SimHash) are meant for.
Episodes last N - 1 steps (terminated at the bottom row). Optimal return 1 - move_cost * (N - 1) / N.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from rlplaybook.core.errors import ConfigError


class DeepSeaEnv(gym.Env):
    metadata = {"render_modes": ["ansi"], "render_fps": 4}

    def __init__(self, size: int = 10, move_cost: float = 0.01, mapping_seed: int = 0,
                 obs_noise: float = 0.0, render_mode: str | None = None) -> None:
        size = int(size)
        if size < 2:
            raise ConfigError(f"size = {size}; deep sea needs size >= 2")
        if float(move_cost) < 0:
            raise ConfigError(f"move_cost = {move_cost!r} must be >= 0")
        if not float(obs_noise) >= 0:
            raise ConfigError(f"obs_noise = {obs_noise!r} must be >= 0")
        if render_mode not in (None, "ansi"):
            raise ConfigError(f"render_mode = {render_mode!r}; allowed: None, 'ansi'")
        self.size, self.move_cost, self.render_mode = size, float(move_cost), render_mode
        self.grid_shape = (size, size)
        self.obs_noise = float(obs_noise)
        low, high = (0.0, 1.0) if self.obs_noise == 0 else (-np.inf, np.inf)
        self.observation_space = spaces.Box(low, high, (size * size,), np.float32)
        self.action_space = spaces.Discrete(2)
        # right_action[row, col]: the action index that moves right in that cell
        self.right_action = np.random.default_rng(mapping_seed).integers(0, 2, size=(size, size))
        self.row = self.col = 0

    def _obs(self) -> np.ndarray:
        obs = np.zeros(self.size * self.size, dtype=np.float32)
        obs[self.row * self.size + self.col] = 1.0
        if self.obs_noise > 0:
            obs += self.np_random.normal(0.0, self.obs_noise, obs.shape).astype(np.float32)
        return obs

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.row = self.col = 0
        return self._obs(), {}

    def step(self, action):
        right = int(action) == self.right_action[self.row, self.col]
        reward = -self.move_cost / self.size if right else 0.0
        self.col = min(self.col + 1, self.size - 1) if right else max(self.col - 1, 0)
        self.row += 1
        terminated = self.row == self.size - 1
        if terminated and self.col == self.size - 1:
            reward += 1.0
        return self._obs(), float(reward), terminated, False, {}

    def render(self):
        if self.render_mode != "ansi":
            return None
        rows = [["." for _ in range(self.size)] for _ in range(self.size)]
        rows[self.size - 1][self.size - 1] = "$"
        rows[self.row][self.col] = "A"
        return "\n".join("".join(r) for r in rows) + "\n"
