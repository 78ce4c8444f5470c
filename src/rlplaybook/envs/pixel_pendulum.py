"""PixelPendulum: gymnasium's Pendulum swing-up, seen only through a grey image.

The harder of our two pixel tasks (docs/dreamer.md). The dynamics, reward, start
distribution and 200-step episodes are Pendulum-v1's (through PendulumParamEnv, so its
physical constants can be changed or randomised too): torque u in [-2, 2],
reward -(theta^2 + 0.1 theta'^2 + 0.001 u^2). The agent never sees (cos, sin, theta'), only a
`size` x `size` x 1 uint8 frame: the pole as an anti-aliased bar from the centre of the frame
to its tip (theta = 0 points up). One frame shows the angle but not the speed, so an agent
must infer theta' from several frames: a recurrent world model filters them, a model-free
learner stacks them (`frame_stack=3`). Unlike PixelReach, the task needs momentum: the
torque cannot lift the pole from the bottom, so the policy must swing it up.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces

from rlplaybook.core.errors import EnvError
from rlplaybook.envs import raster
from rlplaybook.envs.pendulum_param import PendulumParamEnv

POLE_LENGTH = 0.8  # world units; the frame spans [-1, 1]^2


class PixelPendulumEnv(PendulumParamEnv):
    metadata: dict[str, Any] = {"render_modes": ["rgb_array"], "render_fps": 20}

    def __init__(self, size: int = 64, pole_radius: float = 0.1, render_mode: str | None = None,
                 **params: float) -> None:
        if not 8 <= int(size) <= 256:
            raise EnvError(f"PixelPendulum size must be in [8, 256] pixels, got {size}")
        if not 0.0 < pole_radius <= 0.5:
            raise EnvError(f"PixelPendulum pole_radius must be in (0, 0.5], got {pole_radius}")
        if render_mode not in (None, "rgb_array"):
            raise EnvError(f"PixelPendulum render_mode must be None or 'rgb_array', got {render_mode!r}")
        super().__init__(**params)
        self.size, self.pole_radius, self.render_mode = int(size), float(pole_radius), render_mode
        self.observation_space = spaces.Box(0, 255, (self.size, self.size, 1), np.uint8)

    def render_frame(self, theta: float) -> np.ndarray:
        tip = POLE_LENGTH * np.array([np.sin(theta), np.cos(theta)])
        pole = raster.capsule(self.size, np.zeros(2), tip, self.pole_radius)
        return np.round(255.0 * pole)[..., None].astype(np.uint8)

    def _obs(self) -> np.ndarray:
        return self.render_frame(self.theta)

    def render(self) -> np.ndarray | None:
        if self.render_mode != "rgb_array":
            return None
        return np.repeat(self.render_frame(self.theta), 3, axis=-1)
