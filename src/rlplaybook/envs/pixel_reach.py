"""PixelReach: a point mass that must reach a goal, seen only through a small RGB image.

The pixel task for world-model agents (Dreamer) that trains on a CPU in minutes. The state
is the mass position p and the goal g, both in [-1, 1]^2; the agent never sees them, only
a `size` x `size` x 3 uint8 frame rendered with numpy: the mass as a red disc, the goal as
a green one, both anti-aliased so sub-pixel positions still change the image.

    action a in [-1, 1]^2 (velocity command),   p' = clip(p + speed * a, -1, 1)
    reward r = -||p' - g||_2                    (dense; 0 only on the goal)

Episodes last 50 steps (the registered time limit; nothing terminates). `info["is_success"]` is
||p' - g|| < goal_radius, so evaluations report how often the final position is on the goal.
Starts are drawn uniformly from [-0.8, 0.8]^2 with the env's seeded generator; the goal is
the centre, or (`random_goal=True`, a harder task: the image must also locate the goal) is
drawn like the start.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from rlplaybook.core.errors import EnvError
from rlplaybook.envs import raster

SPAWN = 0.8  # starts and goals keep clear of the walls, where discs would be cut off


class PixelReachEnv(gym.Env):
    metadata: dict[str, Any] = {"render_modes": ["rgb_array"], "render_fps": 20}

    def __init__(self, size: int = 32, speed: float = 0.1, goal_radius: float = 0.1,
                 disc_radius: float = 0.3, random_goal: bool = False,
                 render_mode: str | None = None) -> None:
        if not 8 <= int(size) <= 256:
            raise EnvError(f"PixelReach size must be in [8, 256] pixels, got {size}")
        if not 0.0 < speed <= 1.0:
            raise EnvError(f"PixelReach speed must be in (0, 1], got {speed}")
        if goal_radius <= 0.0 or disc_radius <= 0.0:
            raise EnvError(f"PixelReach goal_radius and disc_radius must be > 0, "
                           f"got {goal_radius}, {disc_radius}")
        if render_mode not in (None, "rgb_array"):
            raise EnvError(f"PixelReach render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.size, self.speed = int(size), float(speed)
        self.goal_radius, self.render_mode = float(goal_radius), render_mode
        self.random_goal = bool(random_goal)
        self.observation_space = spaces.Box(0, 255, (self.size, self.size, 3), np.uint8)
        self.action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.disc_radius = float(disc_radius)
        self.position = np.zeros(2)
        self.goal = np.zeros(2)

    def render_frame(self, position: np.ndarray, goal: np.ndarray) -> np.ndarray:
        frame = np.zeros((self.size, self.size, 3), dtype=np.uint8)
        frame[..., 0] = np.round(255.0 * raster.disc(self.size, position, self.disc_radius))
        frame[..., 1] = np.round(255.0 * raster.disc(self.size, goal, self.disc_radius))
        return frame

    def render(self) -> np.ndarray | None:
        return self.render_frame(self.position, self.goal) if self.render_mode == "rgb_array" else None

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.position = self.np_random.uniform(-SPAWN, SPAWN, 2)
        self.goal = self.np_random.uniform(-SPAWN, SPAWN, 2) if self.random_goal else np.zeros(2)
        distance = float(np.linalg.norm(self.position - self.goal))
        return self.render_frame(self.position, self.goal), {"is_success": distance < self.goal_radius}

    def step(self, action):
        action = np.clip(np.asarray(action, dtype=np.float64).reshape(2), -1.0, 1.0)
        self.position = np.clip(self.position + self.speed * action, -1.0, 1.0)
        distance = float(np.linalg.norm(self.position - self.goal))
        obs = self.render_frame(self.position, self.goal)
        return obs, -distance, False, False, {"is_success": distance < self.goal_radius}
