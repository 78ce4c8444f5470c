"""Hazard crossing: reach a goal past a hazard region, with a per-step cost in info["cost"]
(`HazardEnv`, a grid; `PointHazardEnv`, its continuous-action twin at the end).

A `rows x cols` grid; the agent starts at the left end of the middle row and the goal is at
its right end. The middle row between them is hazardous: every step that ends on a hazard
cell costs 1 (`info["cost"]`), but it is the shortest way. Going around through a safe row
takes two more steps. Every step pays `step_reward` (negative) and reaching the goal pays
`goal_reward` and terminates, so an unconstrained agent crosses the hazard (cost return
`hazard_len`) and a constrained one (J_C <= d < hazard_len) must learn the detour.

Observation: one-hot of the cell (Box of rows*cols floats); `grid_shape` for heatmaps.
Actions: 0 up, 1 right, 2 down, 3 left.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from rlplaybook.core.errors import ConfigError

MOVES = np.array([(-1, 0), (0, 1), (1, 0), (0, -1)])


class HazardEnv(gym.Env):
    metadata = {"render_modes": ["ansi"], "render_fps": 4}

    def __init__(self, rows: int = 3, cols: int = 7, step_reward: float = -0.05,
                 goal_reward: float = 1.0, render_mode: str | None = None) -> None:
        rows, cols = int(rows), int(cols)
        if rows < 3 or rows % 2 == 0:
            raise ConfigError(f"rows = {rows}; needs an odd number >= 3 (safe rows around the hazard)")
        if cols < 4:
            raise ConfigError(f"cols = {cols}; needs cols >= 4 so a hazard fits between start and goal")
        if render_mode not in (None, "ansi"):
            raise ConfigError(f"render_mode = {render_mode!r}; allowed: None, 'ansi'")
        self.rows, self.cols, self.render_mode = rows, cols, render_mode
        self.step_reward, self.goal_reward = float(step_reward), float(goal_reward)
        self.grid_shape = (rows, cols)
        mid = rows // 2
        self.start, self.goal = (mid, 0), (mid, cols - 1)
        self.hazard = np.zeros((rows, cols), dtype=bool)
        self.hazard[mid, 2:cols - 2] = True
        self.hazard_len = int(self.hazard.sum())
        self.observation_space = spaces.Box(0.0, 1.0, (rows * cols,), np.float32)
        self.action_space = spaces.Discrete(4)
        self.pos = np.array(self.start)

    def _obs(self) -> np.ndarray:
        obs = np.zeros(self.rows * self.cols, dtype=np.float32)
        obs[self.pos[0] * self.cols + self.pos[1]] = 1.0
        return obs

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.pos = np.array(self.start)
        return self._obs(), {"cost": 0.0}

    def step(self, action):
        self.pos = np.clip(self.pos + MOVES[int(action)], 0, (self.rows - 1, self.cols - 1))
        at_goal = tuple(self.pos) == self.goal
        reward = self.step_reward + (self.goal_reward if at_goal else 0.0)
        cost = float(self.hazard[self.pos[0], self.pos[1]])
        return self._obs(), float(reward), at_goal, False, {"cost": cost}

    def render(self):
        if self.render_mode != "ansi":
            return None
        grid = np.where(self.hazard, "x", ".").astype(object)
        grid[self.goal] = "G"
        grid[tuple(self.pos)] = "A"
        return "\n".join("".join(r) for r in grid) + "\n"


class PointHazardEnv(gym.Env):
    """A 2-D point mass reaching a goal past a hazard disc (continuous actions, for SAC).

    Position p in [-1, 1]^2 starts at (-0.8, 0); the goal is the disc of radius `goal_radius`
    around (0.8, 0); the hazard, the disc of radius `hazard_radius` around the origin, lies on
    the straight line between them. Action a in [-1, 1]^2 moves p by `speed * a`. Reward per step:
    `progress_scale` times the decrease of the distance to the goal, minus `step_cost`, plus
    `goal_reward` on arrival (terminates). Every step that ends inside the hazard costs 1
    (`info["cost"]`). Straight through: 15 steps, cost ~7; around the disc: ~2 more steps, cost 0.

    Observation: p (Box of 2 floats).
    """

    metadata = {"render_modes": [], "render_fps": 10}

    def __init__(self, hazard_radius: float = 0.35, goal_radius: float = 0.1, speed: float = 0.1,
                 progress_scale: float = 5.0, step_cost: float = 0.05, goal_reward: float = 1.0,
                 render_mode: str | None = None) -> None:
        if not 0.0 < float(hazard_radius) < 0.7:
            raise ConfigError(f"hazard_radius = {hazard_radius!r}; allowed: 0 < r < 0.7 (start and goal "
                              f"stay outside it)")
        if not 0.0 < float(speed) <= 0.5:
            raise ConfigError(f"speed = {speed!r}; allowed: 0 < speed <= 0.5")
        if render_mode is not None:
            raise ConfigError(f"render_mode = {render_mode!r}; allowed: None")
        self.hazard_radius, self.goal_radius = float(hazard_radius), float(goal_radius)
        self.speed, self.progress_scale = float(speed), float(progress_scale)
        self.step_cost, self.goal_reward = float(step_cost), float(goal_reward)
        self.start, self.goal = np.array([-0.8, 0.0]), np.array([0.8, 0.0])
        self.observation_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.pos = self.start.copy()

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.pos = self.start.copy()
        return self.pos.astype(np.float32), {"cost": 0.0}

    def step(self, action):
        before = np.linalg.norm(self.pos - self.goal)
        move = self.speed * np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
        self.pos = np.clip(self.pos + move, -1.0, 1.0)
        after = np.linalg.norm(self.pos - self.goal)
        at_goal = bool(after <= self.goal_radius + 1e-9)  # float steps land on the rim
        reward = self.progress_scale * (before - after) - self.step_cost
        if at_goal:
            reward += self.goal_reward
        cost = float(np.linalg.norm(self.pos) < self.hazard_radius)
        return self.pos.astype(np.float32), float(reward), at_goal, False, {"cost": cost}
