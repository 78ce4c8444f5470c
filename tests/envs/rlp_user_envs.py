"""Envs and wrappers "a user brings", for the env-boundary tests.

Importable as `rlp_user_envs` when tests/envs is on sys.path (pytest puts it there for the
tests in this folder; the subprocess tests put it on PYTHONPATH). Importing it registers
`rlp-test/Tiny-v0`, as a third-party env package would.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces


class TinyEnv(gym.Env):
    """Two actions, a 2-vector observation; action 1 pays 1, episodes last `length` steps."""

    def __init__(self, length: int = 8):
        self.length = length
        self.observation_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.action_space = spaces.Discrete(2)
        self.t = 0

    def _obs(self):
        return np.array([self.t / self.length, 1.0], dtype=np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return self._obs(), {}

    def step(self, action):
        self.t += 1
        return self._obs(), float(action == 1), self.t >= self.length, False, {}


def make_tiny():
    """A zero-argument factory."""
    return TinyEnv(length=6)


class MissionEnv(gym.Env):
    """A MiniGrid-like Dict observation: an image, a direction and a text mission."""

    def __init__(self):
        self.observation_space = spaces.Dict({
            "image": spaces.Box(0, 255, (5, 5, 3), np.uint8),
            "direction": spaces.Discrete(4),
            "mission": spaces.Text(max_length=20, charset="abcdefghijklmnopqrstuvwxyz "),
        })
        self.action_space = spaces.Discrete(3)
        self.t = 0

    def _obs(self):
        image = np.full((5, 5, 3), self.t * 10, dtype=np.uint8)
        return {"image": image, "direction": self.t % 4, "mission": "reach the goal"}

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return self._obs(), {}

    def step(self, action):
        self.t += 1
        return self._obs(), float(action == 2), self.t >= 5, False, {}


class ScaleObs(gym.ObservationWrapper):
    """Multiply observations by `scale` (a wrapper with a keyword argument)."""

    def __init__(self, env: gym.Env, scale: float = 1.0):
        super().__init__(env)
        self.scale = float(scale)
        box = env.observation_space
        self.observation_space = spaces.Box(box.low * abs(self.scale), box.high * abs(self.scale),
                                            box.shape, box.dtype)

    def observation(self, observation):
        return (observation * self.scale).astype(np.float32)


def add_marker(env: gym.Env) -> gym.Env:
    """A wrapper given as a function env -> env."""
    env = gym.wrappers.TransformObservation(env, lambda o: o, env.observation_space)
    env.marked = True
    return env


class NotAWrapper:
    def __init__(self, env):
        self.env = env


NOT_CALLABLE = 3

gym.register(id="rlp-test/Tiny-v0", entry_point=TinyEnv, max_episode_steps=50)
