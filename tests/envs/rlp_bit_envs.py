"""A tiny MultiBinary-action env for the Bernoulli policy head's tests.

Importable as `rlp_bit_envs` when tests/envs is on sys.path (pytest puts it there for the
tests in this folder), so a run records it as `rlp_bit_envs:CopyBits` and `load` / `eval`
rebuild it.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces


class CopyBits(gym.Env):
    """Copy the observed bits: each step shows `n_bits` random bits (MultiBinary) and pays the
    fraction of action bits equal to them; episodes last `length` steps.

    The best policy earns `length` per episode (copy every bit), a uniformly random one
    `length / 2`, and a policy that ignores the observation (one fixed pattern) `length / 2`
    too, so a return near `length` needs each bit's logit to follow its own input bit.
    """

    def __init__(self, n_bits: int = 4, length: int = 8):
        self.n_bits, self.length = n_bits, length
        self.observation_space = spaces.MultiBinary(n_bits)
        self.action_space = spaces.MultiBinary(n_bits)
        self.t = 0
        self.bits = np.zeros(n_bits, dtype=np.int8)

    def _draw(self) -> np.ndarray:
        self.bits = self.np_random.integers(0, 2, self.n_bits).astype(np.int8)
        return self.bits.copy()

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return self._draw(), {}

    def step(self, action):
        action = np.asarray(action)
        assert action.shape == (self.n_bits,) and self.action_space.contains(action.astype(np.int8)), action
        reward = float(np.mean(action == self.bits))
        self.t += 1
        return self._draw(), reward, False, self.t >= self.length, {}
